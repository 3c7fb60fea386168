//! Hostile input (issue 14): bounded sizes and checked datasets, at the core's own API.

use std::sync::Arc;

use savn_sim::batch::{
    build_scenes, generate_dataset, scene_fingerprint, verify_episode, Batch, EpisodeSource,
    MAX_NUM_ENVS,
};
use savn_sim::config::EnvConfig;
use savn_sim::episode::ClipPool;
use savn_sim::nav::{NavConfig, NavGraph};
use savn_sim::resources::ClipBank;
use savn_sim::scene::Scene;
use savn_sim::SimError;

fn shoebox_json() -> serde_json::Value {
    serde_json::from_str(&Scene::shoebox(4.0, 3.0, 2.5, 0.2, 0.0).unwrap().to_json()).unwrap()
}

fn scene_err(doc: &serde_json::Value) -> String {
    match Scene::from_json(&doc.to_string(), "t.json") {
        Err(e @ SimError::Scene { .. }) => e.to_string(),
        other => panic!("expected a scene error, got {other:?}"),
    }
}

#[test]
fn scene_sizes_are_bounded() {
    let e = Scene::shoebox(1e5, 1e5, 3.0, 0.2, 0.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("at most 200"), "{e}");
    let mut doc = shoebox_json();
    let wall = doc["walls"][0].clone();
    doc["walls"] = serde_json::Value::Array(vec![wall; 5000]);
    assert!(scene_err(&doc).contains("walls"));
    // A fine grid over a large (allowed) scene: refused before allocating the cells.
    let big = Scene::shoebox(190.0, 190.0, 3.0, 0.2, 0.0).unwrap();
    let nav = NavConfig {
        grid_size: 0.05,
        agent_radius: 0.02,
        ..NavConfig::default()
    };
    let e = NavGraph::build(&big, &nav).unwrap_err();
    assert!(
        matches!(e, SimError::Config { ref field, .. } if field == "nav.grid_size"),
        "{e}"
    );
}

#[test]
fn scene_semantics_are_checked() {
    let mut doc = shoebox_json();
    doc["openings"] =
        serde_json::json!([{"a": [1.0, 1.0], "b": [2.0, 1.0], "height": 2.0, "material": "wood"}]);
    assert!(scene_err(&doc).contains("openings[0]"));
    let mut doc = shoebox_json();
    let m = doc["materials"][0].clone();
    doc["materials"].as_array_mut().unwrap().push(m);
    assert!(scene_err(&doc).contains("materials[1].name"));
    let mut doc = shoebox_json();
    let mut r = doc["rooms"][0].clone();
    r["min"] = serde_json::json!([1.0, 1.0]);
    doc["rooms"].as_array_mut().unwrap().push(r);
    assert!(scene_err(&doc).contains("overlaps rooms[0]"));
    let dir = std::env::temp_dir().join(format!("savn-hard-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("binary.json");
    std::fs::write(&p, [0xffu8, 0xfe, 0x00, 0x81]).unwrap();
    assert!(matches!(Scene::load(&p), Err(SimError::Scene { .. })));
    std::fs::remove_dir_all(dir).ok();
}

fn small_cfg() -> EnvConfig {
    let mut cfg = EnvConfig {
        sensors: vec!["pose".into()],
        split: "val".into(),
        ..EnvConfig::default()
    };
    cfg.scenes.val = 2.into();
    cfg
}

#[test]
fn datasets_record_and_verify_their_graph() {
    let cfg = small_cfg();
    let pool = ClipPool::uniform(10, 4);
    let ds = generate_dataset(&cfg, "val", 20, 1, &pool, "synth", "heard").unwrap();
    let scenes = build_scenes(&cfg, "val").unwrap();
    assert_eq!(ds.grid_size, Some(0.5));
    assert_eq!(ds.scene_fingerprint, Some(scene_fingerprint(&scenes)));
    assert_eq!(
        scene_fingerprint(&build_scenes(&cfg, "val").unwrap()),
        scene_fingerprint(&scenes)
    );
    let mut other = cfg.clone();
    other.nav.agent_radius = 0.24;
    assert_ne!(
        scene_fingerprint(&build_scenes(&other, "val").unwrap()),
        scene_fingerprint(&scenes)
    );
    let entry = |id: &str| scenes.iter().find(|s| s.scene.id == id).unwrap().clone();
    for ep in &ds.episodes {
        verify_episode(ep, &entry(&ep.scene_id)).unwrap();
    }
    let mut ep = ds.episodes[3].clone();
    ep.geodesic_distance += 0.5;
    assert!(verify_episode(&ep, &entry(&ep.scene_id))
        .unwrap_err()
        .contains("geodesic_distance"));
    let mut ep = ds.episodes[3].clone();
    ep.optimal_actions = 1;
    assert!(verify_episode(&ep, &entry(&ep.scene_id))
        .unwrap_err()
        .contains("optimal_actions"));
    let mut ep = ds.episodes[3].clone();
    ep.sources[0].position[0] += 3.7;
    assert!(verify_episode(&ep, &entry(&ep.scene_id))
        .unwrap_err()
        .contains("sources[0]"));
}

#[test]
fn batch_sizes_and_heights_are_bounded() {
    let cfg = small_cfg();
    let scenes = build_scenes(&cfg, "val").unwrap();
    let bank = Arc::new(ClipBank::default());
    let mk = |cfg: EnvConfig, n: usize| {
        Batch::new(
            cfg,
            scenes.clone(),
            bank.clone(),
            EpisodeSource::Sample(ClipPool::uniform(10, 4)),
            n,
        )
    };
    let e = mk(cfg.clone(), MAX_NUM_ENVS + 1).err().unwrap();
    assert!(matches!(e, SimError::Argument { ref field, .. } if field == "num_envs"));
    let mut high = cfg.clone();
    high.episode.source_height = 10.0;
    let e = mk(high, 1).err().unwrap();
    assert!(e.to_string().contains("episode.source_height"), "{e}");
    assert!(mk(cfg, 2).is_ok());
}
