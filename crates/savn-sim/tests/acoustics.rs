//! Acoustics integration tests: textbook checks on RIRs and determinism of the audio sensors.

use std::sync::Arc;

use savn_sim::acoustics::engine::rir_points;
use savn_sim::acoustics::{AudioConfig, AudioOutput, Engine, Listener, SPEED_OF_SOUND};
use savn_sim::dsp::WAVE_LEN;
use savn_sim::episode::Source;
use savn_sim::nav::{NavConfig, NavGraph};
use savn_sim::resources::{ClipBank, SceneEntry};
use savn_sim::scene::generate::{generate, LayoutKind};
use savn_sim::scene::Scene;

fn energy(x: &[f32]) -> f64 {
    x.iter().map(|&v| f64::from(v).powi(2)).sum()
}

#[test]
fn direct_delay_is_distance_over_c_and_amplitude_inverse_distance() {
    let room = Scene::shoebox(30.0, 30.0, 30.0, 1.0, 0.0).unwrap();
    let cfg = AudioConfig {
        rays: 0,
        rir_seconds: 0.1,
        ..AudioConfig::default()
    };
    let src = [15.0, 15.0, 15.0];
    let mut lv = Vec::new();
    for d in [1.5, 3.0, 6.0] {
        let h = rir_points(&room, &cfg, src, [15.0, 15.0 + d, 15.0], None).unwrap();
        let peak = h[0]
            .iter()
            .enumerate()
            .fold(
                (0, 0f32),
                |b, (i, &v)| if v.abs() > b.1 { (i, v.abs()) } else { b },
            )
            .0;
        let want = d / SPEED_OF_SOUND * 16000.0;
        assert!((peak as f64 - want).abs() <= 1.0, "{d}: {peak} vs {want}");
        lv.push(energy(&h[0]).sqrt());
    }
    assert!((lv[0] / lv[1] - 2.0).abs() < 0.06, "{lv:?}");
    assert!((lv[0] / lv[2] - 4.0).abs() < 0.2, "{lv:?}");
}

#[test]
fn itd_sign_follows_the_side() {
    let room = Scene::shoebox(30.0, 30.0, 30.0, 1.0, 0.0).unwrap();
    let cfg = AudioConfig {
        rays: 0,
        rir_seconds: 0.1,
        ..AudioConfig::default()
    };
    let rcv = [15.0, 15.0, 1.5];
    let onset = |x: &[f32]| {
        let m = x.iter().fold(0f32, |a, &v| a.max(v.abs()));
        x.iter().position(|&v| v.abs() > 0.5 * m).unwrap()
    };
    // Facing +y: a source at -x is on the left.
    let h = rir_points(&room, &cfg, [12.0, 15.0, 1.5], rcv, Some(0.0)).unwrap();
    let (l, r) = (onset(&h[0]), onset(&h[1]));
    assert!(r > l + 8 && r < l + 12, "{l} {r}");
    assert!(energy(&h[0]) > energy(&h[1]));
    // Facing -y the same source is on the right.
    let h = rir_points(
        &room,
        &cfg,
        [12.0, 15.0, 1.5],
        rcv,
        Some(std::f64::consts::PI),
    )
    .unwrap();
    assert!(onset(&h[0]) > onset(&h[1]) + 8);
}

#[test]
fn reverberant_energy_matches_the_diffuse_field() {
    // Sabine/Eyring diffuse field: integral of h^2 after the direct sound ~ 16 pi (1 - a) / (S a)
    // in 1/r^2 units (within the ray-tracing noise and the geometric model's spread).
    let (w, d, h, a) = (8.0, 6.0, 3.0, 0.3);
    let room = Scene::shoebox(w, d, h, a, 0.0).unwrap();
    let cfg = AudioConfig {
        rir_seconds: 1.0,
        ..AudioConfig::default()
    };
    let rir = rir_points(&room, &cfg, [2.0, 3.0, 1.5], [4.0, 3.0, 1.5], None).unwrap();
    let rev = energy(&rir[0][110..]);
    let s = 2.0 * (w * d + w * h + d * h);
    let theory = 16.0 * std::f64::consts::PI * (1.0 - a) / (s * a);
    assert!(
        rev > 0.6 * theory && rev < 1.6 * theory,
        "{rev} vs {theory}"
    );
}

fn clip_samples() -> Vec<f32> {
    (0..3 * WAVE_LEN)
        .map(|i| (((i * 7919) % 1000) as f32 / 1000.0 - 0.5) * ((i / WAVE_LEN) as f32 + 1.0))
        .collect()
}

fn bank() -> Arc<ClipBank> {
    Arc::new(ClipBank::new(clip_samples(), WAVE_LEN, &[0, 1, 2], 3, 16000).unwrap())
}

#[test]
fn step_audio_is_deterministic_across_threads_and_cache_states() {
    let scene = generate(LayoutKind::Apartment, 5, "apt").unwrap();
    let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
    let entry = Arc::new(SceneEntry { scene, graph });
    let n = entry.graph.num_nodes() as u32;
    let cfg = AudioConfig {
        rays: 300,
        cache_bytes: 2_000_000,
        ..AudioConfig::default()
    };
    let src = |node: u32, clip: u32| Source::on_node(&entry.graph, node, 1.5, clip, clip);
    let poses: Vec<(Vec<Source>, u32, u8)> = (0..8u32)
        .map(|i| {
            (
                vec![src(i * 7 % n, 0), src((i * 13 + 5) % n, 2)],
                (i * 31 + 3) % n,
                (i % 4) as u8,
            )
        })
        .collect();
    let run = |threads: usize| -> Vec<Vec<f32>> {
        let engine = Engine::new(&cfg, vec![entry.clone()], bank()).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let out = pool.install(|| {
            use rayon::prelude::*;
            poses
                .par_iter()
                .map(|(s, r, h)| {
                    let mut scratch = engine.scratch();
                    let mut w = vec![0f32; 2 * WAVE_LEN];
                    let l = Listener {
                        scene: 0,
                        sources: s,
                        target: 0,
                        node: *r,
                        heading: *h,
                    };
                    engine
                        .render(&l, AudioOutput::Waveform, &mut scratch, &mut w)
                        .unwrap();
                    w
                })
                .collect::<Vec<_>>()
        });
        let st = engine.cache_stats();
        assert!(st.peak_bytes <= st.budget_bytes);
        out
    };
    let a = run(1);
    let b = run(3);
    assert_eq!(a, b);
    assert!(a
        .iter()
        .all(|w| w.iter().all(|v| v.is_finite()) && energy(w) > 0.0));
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let room = Scene::shoebox(6.0, 5.0, 3.0, 0.2, 0.0).unwrap();
    let cfg = AudioConfig::default();
    let e = rir_points(&room, &cfg, [7.0, 1.0, 1.5], [2.0, 2.0, 1.5], None).unwrap_err();
    assert!(e.to_string().contains("source_xyz"), "{e}");
    let zero = AudioConfig {
        cache_bytes: 0,
        ..AudioConfig::default()
    };
    let graph = NavGraph::build(&room, &NavConfig::default()).unwrap();
    let scenes = vec![Arc::new(SceneEntry { scene: room, graph })];
    let e = Engine::new(&zero, scenes.clone(), bank()).unwrap_err();
    assert!(e.to_string().contains("audio.cache_bytes"), "{e}");
    let labels = ClipBank::labels(&[0], 1).unwrap();
    let e = Engine::new(&cfg, scenes.clone(), Arc::new(labels)).unwrap_err();
    assert!(e.to_string().contains("clips"), "{e}");
    let e = Engine::new(&cfg, Vec::new(), bank()).unwrap_err();
    assert!(e.to_string().contains("scenes"), "{e}");
    // Bank errors (NaN samples, short clips) are caught once, by `ClipBank::new`.
    let mut nan = clip_samples();
    nan[5] = f32::NAN;
    let e = ClipBank::new(nan, WAVE_LEN, &[0, 1, 2], 3, 16000).unwrap_err();
    assert!(e.to_string().contains("clips"), "{e}");
    let e = ClipBank::new(vec![0.0; 800], 800, &[0], 1, 16000).unwrap_err();
    assert!(e.to_string().contains("clip_len"), "{e}");
}

#[test]
fn audio_sensors_are_registered_and_observe() {
    use savn_sim::episode::Episode;
    use savn_sim::nav::Pose;
    use savn_sim::resources::Resources;
    use savn_sim::sensors::{SensorContext, SensorGroup, SensorOut, SENSOR_NAMES};
    use savn_sim::EnvConfig;

    let scene = Scene::shoebox(6.0, 5.0, 3.0, 0.3, 0.1).unwrap();
    let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
    let entry = Arc::new(SceneEntry { scene, graph });
    let res = Resources {
        scenes: vec![entry.clone()],
        bank: bank(),
    };
    let names = ["audio", "audio_target", "waveform"];
    let mut cfg = EnvConfig {
        sensors: names.iter().map(|s| s.to_string()).collect(),
        ..EnvConfig::default()
    };
    cfg.audio.rays = 300;
    let source = |node: u32, class: u32| Source::on_node(&entry.graph, node, 1.5, class, class);
    let episode = Episode {
        episode_id: 0,
        scene_id: "s".into(),
        start: Pose {
            node: 0,
            heading: 0,
        },
        sources: vec![source(3, 0), source(60, 1)],
        target: 1,
        geodesic_distance: 0.0,
        optimal_actions: 0,
    };
    let ctx = SensorContext {
        scene_index: 0,
        scene: &entry,
        episode: &episode,
        pose: Pose {
            node: 30,
            heading: 2,
        },
        step: 0,
    };
    let group = SensorGroup::new(&cfg, &res).unwrap();
    let shapes: Vec<Vec<usize>> = group.specs().map(|s| s.shape.clone()).collect();
    assert_eq!(
        shapes,
        vec![vec![2, 65, 26], vec![2, 65, 26], vec![2, WAVE_LEN]]
    );
    let mut outs: Vec<Vec<f32>> = group.specs().map(|s| vec![f32::NAN; s.len()]).collect();
    group
        .observe(
            &ctx,
            &mut group.new_scratch(),
            outs.iter_mut().map(|o| SensorOut::F32(o)),
        )
        .unwrap();
    for (name, o) in names.iter().zip(&outs) {
        assert!(SENSOR_NAMES.contains(name));
        assert!(o.iter().all(|v| v.is_finite()), "{name}");
    }
    assert!(outs[0].iter().all(|&v| v >= 0.0) && outs[0].iter().any(|&v| v > 0.0));
    assert_ne!(outs[0], outs[1], "target-only differs from the mixture");
    // A bank without samples is an error naming the clips and the sensor, not a panic.
    let empty = Resources {
        scenes: vec![entry.clone()],
        bank: Arc::new(ClipBank::labels(&[0, 1], 2).unwrap()),
    };
    let e = SensorGroup::new(&cfg, &empty).err().unwrap();
    assert!(
        e.to_string().contains("clips") && e.to_string().contains("audio"),
        "{e}"
    );
}

#[test]
fn two_batches_share_no_cache() {
    use savn_sim::batch::{Batch, EpisodeSource};
    use savn_sim::EnvConfig;

    let scene = Scene::shoebox(6.0, 5.0, 3.0, 0.3, 0.0).unwrap();
    let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
    let scenes = vec![Arc::new(SceneEntry { scene, graph })];
    let mut cfg = EnvConfig {
        sensors: vec!["audio".into(), "audio_target".into()],
        ..EnvConfig::default()
    };
    cfg.audio.rays = 100;
    cfg.episode.num_sources = 2;
    let b = bank();
    let pool = b.pool(&[true, true, true]).unwrap();
    let mk = || {
        Batch::new(
            cfg.clone(),
            scenes.clone(),
            b.clone(),
            EpisodeSource::Sample(pool.clone()),
            2,
        )
        .unwrap()
    };
    // Same scenes, bank and config: still two engines, each under its own budget.
    let mut train = mk();
    let eval = mk();
    let before = eval.sensors().engine().unwrap().cache_stats();
    for _ in 0..3 {
        train.step(&[1, 2]).unwrap();
    }
    let after = eval.sensors().engine().unwrap().cache_stats();
    assert_eq!(
        before, after,
        "stepping one batch touched the other's cache"
    );
    let t = train.sensors().engine().unwrap().cache_stats();
    assert!(t.misses > before.misses && t.budget_bytes == cfg.audio.cache_bytes);
}
