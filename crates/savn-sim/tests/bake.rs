//! Baked traces (`acoustics::bake`): a bake serves exactly what the tracer computes, is found
//! only for its own scene and settings, is written whole or not at all, and a damaged one is
//! reported with its path.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use savn_sim::acoustics::bake::BakeWriter;
use savn_sim::acoustics::{AudioConfig, Engine, RirRequest};
use savn_sim::dsp::WAVE_LEN;
use savn_sim::episode::Source;
use savn_sim::nav::{NavConfig, NavGraph};
use savn_sim::resources::{ClipBank, SceneEntry};
use savn_sim::scene::generate::{generate, LayoutKind};

fn bank() -> Arc<ClipBank> {
    let clips: Vec<f32> = (0..WAVE_LEN)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
        .collect();
    Arc::new(ClipBank::new(clips, WAVE_LEN, &[0], 1, 16000).unwrap())
}

fn room(seed: u64) -> Arc<SceneEntry> {
    let scene = generate(LayoutKind::Room, seed, "bake").unwrap();
    let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
    Arc::new(SceneEntry { scene, graph })
}

fn scratch_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("savn-bake-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// RIRs of a few (source node, receiver node, heading) requests, and how many traces the
/// engine read from a bake.
fn rirs(cfg: &AudioConfig, entry: &Arc<SceneEntry>, height: f64) -> (Vec<Vec<Vec<f32>>>, u64) {
    let engine = Engine::new(cfg, vec![entry.clone()], bank()).unwrap();
    let n = entry.graph.num_nodes() as u32;
    let out = (0..6u32)
        .map(|i| {
            let src = Source::on_node(&entry.graph, (i * 37) % n, height, 0, 0).position;
            engine
                .rir(&RirRequest {
                    scene: 0,
                    source: src,
                    receiver_node: (i * 53 + 11) % n,
                    heading: (i % 4) as u8,
                })
                .unwrap()
        })
        .collect();
    (out, engine.baked_traces())
}

fn bake(entry: &Arc<SceneEntry>, cfg: &AudioConfig, height: f64, dir: &Path) -> PathBuf {
    let mut w = BakeWriter::new(entry.clone(), cfg, height, dir).unwrap();
    assert!(!w.existed());
    assert_eq!(w.total(), entry.graph.num_nodes());
    while w.step(16).unwrap() > 0 {}
    assert_eq!(w.done(), w.total());
    let bytes = w.file_bytes();
    let path = w.finish().unwrap();
    assert_eq!(std::fs::metadata(&path).unwrap().len(), bytes);
    path
}

#[test]
fn a_bake_serves_exactly_what_the_tracer_computes() {
    let entry = room(3);
    let dir = scratch_dir("exact");
    let cfg = AudioConfig {
        rays: 60,
        bake_dir: Some(dir.clone()),
        ..AudioConfig::default()
    };
    let (traced, from_bake) = rirs(&cfg, &entry, 1.5);
    assert_eq!(from_bake, 0, "no bake yet");
    let path = bake(&entry, &cfg, 1.5, &dir);
    // Nothing but the finished bake is left in the folder.
    assert_eq!(
        files(&dir),
        vec![path.file_name().unwrap().to_string_lossy().into_owned()]
    );
    let (baked, from_bake) = rirs(&cfg, &entry, 1.5);
    assert_eq!(from_bake, 6, "every source read from the bake");
    assert_eq!(
        traced, baked,
        "a baked trace is the traced one, bit for bit"
    );
    assert!(BakeWriter::new(entry.clone(), &cfg, 1.5, &dir)
        .unwrap()
        .existed());

    // Only its own settings find it: another source height, other rays, no bake_dir.
    assert_eq!(rirs(&cfg, &entry, 1.2).1, 0);
    let more_rays = AudioConfig {
        rays: 61,
        ..cfg.clone()
    };
    assert_eq!(rirs(&more_rays, &entry, 1.5).1, 0);
    let off = AudioConfig {
        bake_dir: None,
        ..cfg.clone()
    };
    let (off_rirs, n) = rirs(&off, &entry, 1.5);
    assert_eq!(n, 0);
    assert_eq!(off_rirs, traced);

    // A damaged bake is an error that names the file.
    let data = std::fs::read(&path).unwrap();
    std::fs::write(&path, &data[..data.len() - 2]).unwrap();
    // The error of a fresh engine's first trace from the bake.
    let first_error = || {
        Engine::new(&cfg, vec![entry.clone()], bank())
            .unwrap()
            .rir(&RirRequest {
                scene: 0,
                source: Source::on_node(&entry.graph, 0, 1.5, 0, 0).position,
                receiver_node: 1,
                heading: 0,
            })
            .unwrap_err()
            .to_string()
    };
    let err = first_error();
    assert!(
        err.contains(&*path.to_string_lossy()) && err.contains("truncated"),
        "{err}"
    );
    let mut other = data.clone();
    other[60] ^= 1;
    std::fs::write(&path, &other).unwrap();
    let err = first_error();
    assert!(err.contains("does not match"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unfinished_bake_leaves_nothing_behind() {
    let entry = room(4);
    let dir = scratch_dir("unfinished");
    let cfg = AudioConfig {
        rays: 20,
        ..AudioConfig::default()
    };
    let mut w = BakeWriter::new(entry.clone(), &cfg, 1.5, &dir).unwrap();
    assert_eq!(w.step(3).unwrap(), 3);
    assert_eq!(files(&dir).len(), 1, "the temporary file while writing");
    let second = BakeWriter::new(entry.clone(), &cfg, 1.5, &dir).unwrap();
    assert!(!second.existed(), "a temporary file is not a bake");
    assert_eq!(
        files(&dir).len(),
        2,
        "each writer has its own temporary file"
    );
    drop(second);
    assert_eq!(files(&dir).len(), 1);
    let finish_early = w.finish().unwrap_err().to_string();
    assert!(finish_early.contains("sources traced"), "{finish_early}");
    // finish consumed the writer: its temporary file is gone, and no bake appeared.
    assert!(files(&dir).is_empty(), "{:?}", files(&dir));
    let bad = BakeWriter::new(entry, &cfg, 40.0, &dir)
        .err()
        .unwrap()
        .to_string();
    assert!(bad.contains("episode.source_height"), "{bad}");
    let _ = std::fs::remove_dir_all(&dir);
}
