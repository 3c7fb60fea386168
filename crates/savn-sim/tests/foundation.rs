//! Scenes, navigation, episodes and the batch: behaviour and invariants of the foundation.

use std::sync::Arc;

use proptest::prelude::*;
use savn_sim::batch::{Batch, EpisodeSource};
use savn_sim::config::EnvConfig;
use savn_sim::episode::{sample_episode, ClipPool, Dataset, EpisodeConfig};
use savn_sim::nav::{NavConfig, NavGraph, Pose};
use savn_sim::resources::{ClipBank, SceneEntry};
use savn_sim::scene::generate::{generate, LayoutKind};
use savn_sim::scene::geom;
use savn_sim::scene::sets::SceneSetConfig;
use savn_sim::scene::Scene;
use savn_sim::SimError;

const KINDS: [LayoutKind; 4] = [
    LayoutKind::Apartment,
    LayoutKind::Office,
    LayoutKind::Hotel,
    LayoutKind::Room,
];

fn graph(s: &Scene) -> NavGraph {
    NavGraph::build(s, &NavConfig::default()).unwrap()
}

#[test]
fn generated_scenes_are_valid_sized_and_connected() {
    for kind in KINDS {
        for seed in 0..12 {
            let s = generate(kind, seed, "t").unwrap();
            let area = s.floor_area();
            assert!(
                (20.0..=150.0).contains(&area),
                "{kind:?} seed {seed}: floor area {area} m2"
            );
            if kind != LayoutKind::Room {
                assert!(
                    s.rooms.len() >= 3,
                    "{kind:?} seed {seed}: {} rooms",
                    s.rooms.len()
                );
                assert!(!s.openings.is_empty(), "{kind:?} seed {seed}: no doors");
            }
            assert!(!s.boxes.is_empty(), "{kind:?} seed {seed}: no furniture");
            let g = graph(&s);
            // Nodes cover most of the free floor: furniture and walls take the rest.
            let cell = g.grid_size() * g.grid_size();
            let covered = g.num_nodes() as f64 * cell;
            assert!(
                covered > 0.4 * area,
                "{kind:?} seed {seed}: {covered} of {area} m2 navigable"
            );
            // largest_component: every node reachable from node 0.
            assert!(g.hops_from(0).iter().all(|&h| h != u32::MAX));
            // Every room with a door has nodes (no sealed rooms after furniture placement).
            let reached_rooms: std::collections::HashSet<usize> =
                g.positions().iter().filter_map(|&p| s.room_at(p)).collect();
            assert!(
                reached_rooms.len() * 10 >= s.rooms.len() * 8,
                "{kind:?} seed {seed}: {} of {} rooms reachable",
                reached_rooms.len(),
                s.rooms.len()
            );
        }
    }
}

#[test]
fn generation_is_deterministic_and_json_round_trips() {
    let a = generate(LayoutKind::Apartment, 42, "x").unwrap();
    let b = generate(LayoutKind::Apartment, 42, "x").unwrap();
    assert_eq!(a.to_json(), b.to_json());
    let c = generate(LayoutKind::Apartment, 43, "x").unwrap();
    assert_ne!(a.to_json(), c.to_json());
    let back = Scene::from_json(&a.to_json(), "mem").unwrap();
    assert_eq!(back.to_json(), a.to_json());
    let dir = std::env::temp_dir().join(format!("savn-scene-{}", std::process::id()));
    let path = dir.join("s.json");
    a.save(&path).unwrap();
    assert_eq!(Scene::load(&path).unwrap().to_json(), a.to_json());
    std::fs::remove_dir_all(dir).ok();
}

fn scene_err(text: &str) -> String {
    match Scene::from_json(text, "bad.json") {
        Err(e @ SimError::Scene { .. }) => e.to_string(),
        other => panic!("expected a scene error, got {other:?}"),
    }
}

#[test]
fn bad_scene_files_name_the_field() {
    let good: serde_json::Value =
        serde_json::from_str(&Scene::shoebox(4.0, 3.0, 2.5, 0.3, 0.1).unwrap().to_json()).unwrap();
    let mut v = good.clone();
    v.as_object_mut().unwrap().remove("ceiling_height");
    let m = scene_err(&v.to_string());
    assert!(m.contains("ceiling_height"), "{m}");

    let mut v = good.clone();
    v["walls"][0]["b"] = v["walls"][0]["a"].clone();
    let m = scene_err(&v.to_string());
    assert!(m.contains("walls[0]") && m.contains("length"), "{m}");

    let mut v = good.clone();
    v["boxes"] = serde_json::json!([{"label": "sofa", "min": [10.0, 10.0], "max": [11.0, 11.0], "height": 0.8, "material": "fabric"}]);
    let m = scene_err(&v.to_string());
    assert!(m.contains("boxes[0]") && m.contains("plan"), "{m}");

    let mut v = good;
    v["walls"][1]["material"] = serde_json::json!("unobtainium");
    let m = scene_err(&v.to_string());
    assert!(
        m.contains("walls[1].material") && m.contains("unobtainium") && m.contains("plaster"),
        "{m}"
    );

    let m = match Scene::from_json("{\"version\": 1, ", "trunc.json") {
        Err(e) => e.to_string(),
        Ok(_) => panic!("truncated JSON accepted"),
    };
    assert!(m.contains("trunc.json"), "{m}");
}

#[test]
fn graph_edges_are_symmetric_and_collision_free() {
    for kind in KINDS {
        let s = generate(kind, 5, "t").unwrap();
        let g = graph(&s);
        let r = NavConfig::default().agent_radius;
        for n in 0..g.num_nodes() as u32 {
            for h in 0..4u8 {
                if let Some(m) = g.neighbor(n, h) {
                    assert_eq!(
                        g.neighbor(m, (h + 2) % 4),
                        Some(n),
                        "edge {n}->{m} not symmetric"
                    );
                    let (a, b) = (g.position(n), g.position(m));
                    assert!((geom::dist(a, b) - g.grid_size()).abs() < 1e-9);
                    for w in &s.walls {
                        // The swept disc of the move keeps clear of every wall.
                        let d = geom::segment_segment_dist(a, b, w.a, w.b);
                        assert!(d >= r - 1e-9, "move {n}->{m} passes {d} m from a wall");
                    }
                }
            }
        }
    }
}

#[test]
fn optimal_actions_bound_by_hops() {
    let s = generate(LayoutKind::Apartment, 3, "t").unwrap();
    let g = graph(&s);
    let n = g.num_nodes() as u32;
    for k in 0..50u32 {
        let (a, b) = ((k * 7919) % n, (k * 104729 + 13) % n);
        let hops = g.hops_from(b)[a as usize];
        for h in 0..4 {
            let opt = g
                .optimal_actions(
                    Pose {
                        node: a,
                        heading: h,
                    },
                    b,
                )
                .unwrap();
            // At least one forward per hop plus Stop; at most two turns per hop on top.
            assert!(opt > hops && opt <= 3 * hops + 3, "opt {opt} hops {hops}");
        }
        let path = g.shortest_path(a, b).unwrap();
        assert_eq!(path.len() as u32, hops + 1);
    }
}

#[test]
fn spacing_rule_holds_over_thousands_of_episodes() {
    let set = SceneSetConfig::default();
    let pool = ClipPool::uniform(10, 4);
    let mut total = 0;
    for split in ["train", "val", "test"] {
        for (si, s) in set.build(split).unwrap().iter().enumerate() {
            let g = graph(s);
            for k in [2u32, 3] {
                let cfg = EpisodeConfig {
                    num_sources: k,
                    ..EpisodeConfig::default()
                };
                for i in 0..150 {
                    let ep = sample_episode(&g, &s.id, si as u64, 1, i, &cfg, &pool).unwrap();
                    total += 1;
                    assert_eq!(ep.sources.len(), k as usize);
                    let start = g.position(ep.start.node);
                    let mut classes: Vec<u32> = ep.sources.iter().map(|s| s.class_id).collect();
                    classes.sort_unstable();
                    classes.dedup();
                    assert_eq!(classes.len(), k as usize, "classes not distinct");
                    for (a, sa) in ep.sources.iter().enumerate() {
                        let pa = g.position(sa.node);
                        assert!(geom::dist(pa, start) >= 1.5 - 1e-9);
                        assert!(pool.by_class[sa.class_id as usize].contains(&sa.clip_id));
                        for sb in &ep.sources[a + 1..] {
                            assert!(geom::dist(pa, g.position(sb.node)) >= 1.5 - 1e-9);
                        }
                    }
                    let hops = g.hops_from(ep.target_source().node)[ep.start.node as usize];
                    assert!(hops != u32::MAX);
                    assert!((ep.geodesic_distance - f64::from(hops) * 0.5).abs() < 1e-9);
                    assert_eq!(
                        ep.optimal_actions,
                        g.optimal_actions(ep.start, ep.target_source().node)
                            .unwrap()
                    );
                }
            }
        }
    }
    assert!(total >= 5000);
}

#[test]
fn infeasible_spacing_is_an_error_not_a_hang() {
    let s = Scene::shoebox(2.0, 2.0, 2.5, 0.2, 0.0).unwrap();
    let g = graph(&s);
    let cfg = EpisodeConfig {
        num_sources: 3,
        min_spacing: 1.5,
        ..EpisodeConfig::default()
    };
    match sample_episode(&g, "tiny", 0, 0, 0, &cfg, &ClipPool::uniform(10, 1)) {
        Err(SimError::Infeasible { reason, .. }) => {
            assert!(reason.contains("min_spacing"), "{reason}")
        }
        other => panic!("expected Infeasible, got {other:?}"),
    }
}

#[test]
fn scene_sets_are_disjoint() {
    let set = SceneSetConfig::default();
    let ids: Vec<String> = ["train", "val", "test"]
        .iter()
        .flat_map(|s| set.split_ids(s).unwrap().into_iter().map(|(_, id)| id))
        .collect();
    assert_eq!(ids.len(), 18);
    let mut uniq = ids.clone();
    uniq.sort();
    uniq.dedup();
    assert_eq!(uniq.len(), 18);
    let jsons: Vec<String> = ["train", "val", "test"]
        .iter()
        .flat_map(|s| set.build(s).unwrap().into_iter().map(|s| s.to_json()))
        .collect();
    for i in 0..jsons.len() {
        for j in i + 1..jsons.len() {
            assert_ne!(jsons[i], jsons[j]);
        }
    }
}

#[test]
fn train_shards_partition_the_train_split_only() {
    let full = SceneSetConfig::default();
    let ids = |c: &SceneSetConfig, s: &str| c.split_ids(s).unwrap();
    let mut seen = Vec::new();
    for shard in 0..3 {
        let c = SceneSetConfig {
            num_shards: 3,
            shard,
            ..SceneSetConfig::default()
        };
        c.check().unwrap();
        assert_eq!(ids(&c, "train").len(), 3);
        assert_eq!(ids(&c, "val"), ids(&full, "val"));
        assert_eq!(ids(&c, "test"), ids(&full, "test"));
        seen.extend(ids(&c, "train"));
    }
    seen.sort();
    assert_eq!(seen, ids(&full, "train"));
    let bad = |num_shards, shard| SceneSetConfig {
        num_shards,
        shard,
        ..SceneSetConfig::default()
    };
    for (c, field) in [
        (bad(0, 0), "scenes.num_shards"),
        (bad(10, 0), "scenes.num_shards"),
        (bad(2, 2), "scenes.shard"),
    ] {
        let e = c.check().unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
}

#[test]
fn dataset_bytes_are_deterministic_and_truncation_is_reported() {
    let s = generate(LayoutKind::Apartment, 1, "a").unwrap();
    let g = graph(&s);
    let cfg = EpisodeConfig::default();
    let make = || Dataset {
        version: 1,
        scene_set: "procedural".into(),
        scene_seed: 0,
        split: "train".into(),
        sound_bank: "synth".into(),
        sound_split: "heard".into(),
        seed: 3,
        num_sources: 2,
        min_spacing: 1.5,
        grid_size: Some(0.5),
        scene_fingerprint: None,
        episodes: (0..100)
            .map(|i| sample_episode(&g, "a", 0, 3, i, &cfg, &ClipPool::uniform(10, 4)).unwrap())
            .collect(),
    };
    let (a, b) = (make().to_gzip().unwrap(), make().to_gzip().unwrap());
    assert_eq!(a, b);
    let dir = std::env::temp_dir().join(format!("savn-ds-{}", std::process::id()));
    let p = dir.join("d.json.gz");
    make().save(&p).unwrap();
    assert_eq!(Dataset::load(&p).unwrap(), make());
    std::fs::write(&p, &a[..a.len() / 2]).unwrap();
    let e = Dataset::load(&p).unwrap_err().to_string();
    assert!(e.contains("d.json.gz") && e.contains("truncated"), "{e}");
    let e = Dataset::load(&dir.join("missing.json.gz")).unwrap_err();
    assert!(matches!(e, SimError::Io { .. }));
    std::fs::remove_dir_all(dir).ok();
}

fn batch(threads: usize, n: usize, max_steps: u32) -> Batch {
    let cfg = EnvConfig {
        num_threads: threads,
        seed: 11,
        max_steps,
        sensors: vec!["pose".into()],
        ..EnvConfig::default()
    };
    let scenes = cfg
        .scenes
        .build("train")
        .unwrap()
        .into_iter()
        .map(|s| {
            let graph = NavGraph::build(&s, &cfg.nav).unwrap();
            Arc::new(SceneEntry { scene: s, graph })
        })
        .collect();
    let bank = Arc::new(ClipBank::default());
    Batch::new(
        cfg,
        scenes,
        bank,
        EpisodeSource::Sample(ClipPool::uniform(10, 4)),
        n,
    )
    .unwrap()
}

fn trace(threads: usize) -> Vec<u8> {
    let mut b = batch(threads, 8, 40);
    b.reset(Some(11)).unwrap();
    let mut out = Vec::new();
    let mut x = 12345u64;
    for _ in 0..200 {
        let acts: Vec<i64> = (0..8)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((x >> 33) % 4) as i64
            })
            .collect();
        b.step(&acts).unwrap();
        if let savn_sim::batch::ObsBuf::F32(v) = &b.observations()[0] {
            out.extend(v.iter().flat_map(|f| f.to_le_bytes()));
        }
        let i = b.info();
        out.extend(i.reward.iter().flat_map(|f| f.to_le_bytes()));
        out.extend(i.spl.iter().flat_map(|f| f.to_le_bytes()));
        out.extend(i.terminated.iter().map(|&t| t as u8));
    }
    out
}

#[test]
fn batch_is_deterministic_across_thread_counts() {
    assert_eq!(trace(1), trace(2));
}

#[test]
fn batch_autoresets_on_the_next_step() {
    let mut b = batch(1, 2, 3);
    b.reset(Some(5)).unwrap();
    assert!(b.info().is_first.iter().all(|&f| f));
    let ep0 = b.episode(0).unwrap().clone();
    b.step(&[0, 2]).unwrap(); // env 0 stops, env 1 turns
    assert!(b.info().terminated[0] && !b.info().truncated[0]);
    assert_eq!(b.info().num_actions[0], 1);
    assert!(!b.info().terminated[1]);
    b.step(&[1, 2]).unwrap(); // env 0's action is ignored: it resets
    assert!(b.info().is_first[0]);
    assert_eq!(b.info().reward[0], 0.0);
    assert_ne!(b.episode(0).unwrap(), &ep0);
    b.step(&[2, 2]).unwrap(); // env 1 reaches the 3-step limit
    assert!(b.info().truncated[1] && !b.info().terminated[1]);
    let e = b.step(&[0]).unwrap_err().to_string();
    assert!(e.contains("expected 2 actions"), "{e}");
    let e = b.step(&[0, 7]).unwrap_err().to_string();
    assert!(e.contains("got 7 at env 1"), "{e}");
}

#[test]
fn unknown_config_keys_are_named() {
    let e = EnvConfig::from_json(r#"{"episode": {"num_source": 2}}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("episode") && e.contains("num_source"), "{e}");
    let e = EnvConfig::from_json(r#"{"split": "dev"}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("split"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn any_generated_scene_builds_a_connected_graph(seed in 0u64..1_000_000, k in 0usize..4) {
        let s = generate(KINDS[k], seed, "p").unwrap();
        let g = graph(&s);
        prop_assert!(g.num_nodes() >= 40);
        let d = g.geodesic_from(0);
        prop_assert!(d.iter().all(|x| x.is_finite()));
        // Geodesic is a metric on the graph: triangle inequality through node 1.
        let d1 = g.geodesic_from(1);
        for j in 0..g.num_nodes() {
            prop_assert!(d[j] <= d[1] + d1[j] + 1e-9);
        }
    }
}

#[test]
fn reset_with_seed_replays_and_without_continues() {
    let mut b = batch(2, 3, 500);
    b.reset(Some(9)).unwrap();
    let first: Vec<_> = (0..3).map(|i| b.episode(i).unwrap().clone()).collect();
    b.reset(None).unwrap();
    let second: Vec<_> = (0..3).map(|i| b.episode(i).unwrap().clone()).collect();
    assert_ne!(first, second);
    b.reset(Some(9)).unwrap();
    let again: Vec<_> = (0..3).map(|i| b.episode(i).unwrap().clone()).collect();
    assert_eq!(first, again);
}
