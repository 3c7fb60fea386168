//! Acoustics integration tests: textbook checks on RIRs and determinism of the audio sensors.

use std::sync::Arc;

use savn_sim::acoustics::engine::rir_points;
use savn_sim::acoustics::{
    ear_receivers, AudioConfig, AudioOutput, Engine, Listener, SPEED_OF_SOUND,
};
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
    // in 1/r^2 units (within the ray-tracing noise and the geometric model's spread). The upper
    // bound is 2x: the source and receiver sit at mid-height on one line, so several image paths
    // meet floor-wall edges exactly; they used to be dropped there (a 1 mm move of the receiver
    // took this value from 0.95 to 1.18 on the old engine) and now count once (1.18).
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
        rev > 0.6 * theory && rev < 2.0 * theory,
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

// ------------------------------------------------------------------ no sound through walls

use savn_sim::acoustics::binaural::{BandKernels, TailNoise};
use savn_sim::acoustics::engine::{render_rir, render_rir_with_tail, SceneAcoustics, SourceTrace};
use savn_sim::acoustics::paths::{air_gain, transmission_db, Geometry};
use savn_sim::acoustics::MIN_DISTANCE;
use savn_sim::scene::{builtin_materials, Material, Opening, Room, RoomType, Wall, NUM_BANDS};

fn wall(a: [f64; 2], b: [f64; 2], h: f64, m: &str) -> Wall {
    Wall {
        a,
        b,
        height: h,
        material: m.into(),
    }
}

fn room(name: &str, min: [f64; 2], max: [f64; 2]) -> Room {
    Room {
        name: name.into(),
        kind: RoomType::LivingRoom,
        min,
        max,
        floor_material: "wood_floor".into(),
    }
}

/// Two 4 x 4 m rooms side by side, separated by a solid plaster wall at x = 4 from y = 0 to 4.
/// `split_outer`: the outer walls end at the junctions with the divider (three walls meet at
/// an end point) instead of running past them (a T junction in the middle of a wall).
fn closed_divider(split_outer: bool) -> Scene {
    let h = 2.8;
    let mut walls = vec![
        wall([8.0, 0.0], [8.0, 4.0], h, "plaster"),
        wall([0.0, 4.0], [0.0, 0.0], h, "plaster"),
        wall([4.0, 0.0], [4.0, 4.0], h, "plaster"),
    ];
    if split_outer {
        walls.push(wall([0.0, 0.0], [4.0, 0.0], h, "plaster"));
        walls.push(wall([4.0, 0.0], [8.0, 0.0], h, "plaster"));
        walls.push(wall([8.0, 4.0], [4.0, 4.0], h, "plaster"));
        walls.push(wall([4.0, 4.0], [0.0, 4.0], h, "plaster"));
    } else {
        walls.push(wall([0.0, 0.0], [8.0, 0.0], h, "plaster"));
        walls.push(wall([8.0, 4.0], [0.0, 4.0], h, "plaster"));
    }
    Scene::new(
        "closed-divider",
        "custom",
        h,
        "ceiling_plaster",
        walls,
        vec![],
        vec![],
        vec![
            room("a", [0.0, 0.0], [4.0, 4.0]),
            room("b", [4.0, 0.0], [8.0, 4.0]),
        ],
        vec![],
    )
    .unwrap()
}

/// The built-in plaster's mean sound reduction index (dB).
fn plaster_tl() -> f64 {
    builtin_materials()
        .iter()
        .find(|m| m.name == "plaster")
        .unwrap()
        .transmission_db
}

/// Energy of the transmission-only RIR: the straight path through one wall of `tl_mean` dB
/// (the mass-law tilt of `transmission_db`), 1/r spreading and air absorption, rendered with
/// the engine's band kernels (so the prediction and the RIR share their band split).
fn transmitted_energy(src: [f64; 3], rcv: [f64; 3], tl_mean: f64) -> f64 {
    let d =
        ((src[0] - rcv[0]).powi(2) + (src[1] - rcv[1]).powi(2) + (src[2] - rcv[2]).powi(2)).sqrt();
    let r = d.max(MIN_DISTANCE);
    let (air, tl) = (air_gain(r), transmission_db(tl_mean));
    let g: [f64; NUM_BANDS] = std::array::from_fn(|b| air[b] / r * 10f64.powf(-tl[b] / 20.0));
    let k = BandKernels::new(16000.0);
    let mut out = vec![0f32; 2000];
    k.add(&mut out, 1000.0, &g);
    energy(&out)
}

/// Energies of the RIRs from `src` to each of `rcvs` (omni, the engine's rendering): (the
/// discrete arrivals alone, the whole RIR).
fn rir_energies(
    scene: &Scene,
    cfg: &AudioConfig,
    src: [f64; 3],
    rcvs: &[[f64; 3]],
) -> Vec<(f64, f64)> {
    let sa = SceneAcoustics::new(scene, rcvs.to_vec());
    let tr = SourceTrace::new(&sa, cfg, src).unwrap();
    let kernels = BandKernels::new(16000.0);
    let noise = TailNoise::new(2 * cfg.rir_len(), 16000.0, cfg.seed).unwrap();
    let none = vec![vec![0f32; cfg.rir_len()]];
    rcvs.iter()
        .enumerate()
        .map(|(i, &r)| {
            let arr = tr.arrivals(&sa, r);
            let disc = render_rir_with_tail(cfg, &kernels, &cfg.head(), &arr, &none, None);
            let all = render_rir(cfg, &kernels, &noise, &arr, &tr.hist, i, None, 0);
            (energy(&disc[0]), energy(&all[0]))
        })
        .collect()
}

#[test]
fn closed_divider_passes_only_the_transmitted_sound() {
    // Behind a solid wall a receiver hears the direct sound through it (the straight ray,
    // `transmitted_energy`) and the reverberant field sent through it (issue 9, defect 5),
    // which is diffuse in the receiving room: about the same at every receiver of it. A leak
    // (defects 1 and 2) shows near the wall, at the source's mirror image and at the
    // junctions as tens of dB more. Discrete arrivals (direct, diffracted, image sources) are
    // held to the straight ray alone; the whole RIR to the straight ray plus the reverberant
    // transmitted energy measured at reference receivers >= 1 m from every wall of room b.
    let tl = plaster_tl();
    let cfg = AudioConfig::default();
    // (source, receiver): receivers 0.05 .. 1 m behind the wall, at the source's mirror image,
    // and at the junctions of the divider with the outer walls.
    let mut cases: Vec<([f64; 3], [f64; 3])> = Vec::new();
    for d in [0.05, 0.1, 0.25, 0.4, 0.6, 1.0] {
        cases.push(([3.25, 1.75, 1.5], [4.0 + d, 2.25, 1.5]));
        cases.push(([4.0 - d, 2.0, 1.5], [4.0 + d, 2.0, 1.5])); // mirror image
    }
    for (dx, dy) in [(0.1, 0.1), (0.25, 0.25), (0.25, 0.75), (0.05, 0.3)] {
        cases.push(([4.0 - dx, dy, 1.5], [4.0 + dx, dy, 1.5]));
        cases.push(([4.0 - dx, 4.0 - dy, 1.5], [4.0 + dx, 4.0 - dy, 1.5]));
        cases.push(([4.0 - dy, dx, 1.5], [4.0 + dx, dy, 1.5]));
    }
    let refs = [
        [5.0, 1.0, 1.5],
        [7.0, 1.0, 1.5],
        [5.0, 3.0, 1.5],
        [7.0, 3.0, 1.5],
        [6.0, 2.0, 1.5],
    ];
    let mut bad = Vec::new();
    for split in [false, true] {
        let scene = closed_divider(split);
        for &(s, r) in &cases {
            let mut rcvs = vec![r];
            rcvs.extend(refs);
            let e = rir_energies(&scene, &cfg, s, &rcvs);
            let mut diffuse: Vec<f64> = refs
                .iter()
                .zip(&e[1..])
                .map(|(&q, &(_, all))| all - transmitted_energy(s, q, tl))
                .collect();
            diffuse.sort_by(f64::total_cmp);
            let want = transmitted_energy(s, r, tl);
            let early = 10.0 * (e[0].0 / want).log10();
            let total = 10.0 * (e[0].1 / (want + diffuse[2].max(0.0))).log10();
            if early.abs() > 3.0 || total.abs() > 3.0 {
                bad.push(format!(
                    "split {split} src {s:?} rcv {r:?}: discrete {early:+.1} dB re the straight \
                     ray, total {total:+.1} dB re straight + diffuse"
                ));
            }
        }
    }
    assert!(bad.is_empty(), "re transmission only:\n{}", bad.join("\n"));
}

#[test]
fn a_reflection_does_not_leave_its_wall_around_the_back_of_a_corner() {
    // A closed room [4, 8] x [0, 4] in the corner of an 8 x 8 m box; its walls x = 4 and y = 4
    // meet at (4, 4), a corner that is convex seen from the L-shaped room around it. The
    // source's reflection on the inside of x = 4 heads for receivers north of y = 4 through
    // points just below the corner; the leg from there to the receiver cannot bend around
    // the corner's edge, which is behind the reflecting face. A receiver there hears only what
    // goes through the wall.
    let tl = plaster_tl();
    let h = 2.8;
    let walls = vec![
        wall([0.0, 0.0], [8.0, 0.0], h, "plaster"),
        wall([8.0, 0.0], [8.0, 8.0], h, "plaster"),
        wall([8.0, 8.0], [0.0, 8.0], h, "plaster"),
        wall([0.0, 8.0], [0.0, 0.0], h, "plaster"),
        wall([4.0, 0.0], [4.0, 4.0], h, "plaster"),
        wall([4.0, 4.0], [8.0, 4.0], h, "plaster"),
    ];
    let rooms = vec![
        room("closed", [4.0, 0.0], [8.0, 4.0]),
        room("west", [0.0, 0.0], [4.0, 8.0]),
        room("north", [4.0, 4.0], [8.0, 8.0]),
    ];
    let scene = custom_scene("corner-back", h, walls, vec![], rooms);
    let cfg = AudioConfig::default();
    // The image of (6, 3) in x = 4 is (2, 3); towards (6, 5 - s) it meets x = 4 at 4 - s / 2.
    let src = [6.0, 3.0, 1.5];
    let rcvs: Vec<[f64; 3]> = [0.002, 0.01, 0.05, 0.1, 0.2]
        .iter()
        .map(|s| [6.0, 5.0 - s, 1.5])
        .collect();
    let e = rir_energies(&scene, &cfg, src, &rcvs);
    let bad: Vec<String> = rcvs
        .iter()
        .zip(&e)
        .filter_map(|(&r, &(disc, _))| {
            let early = 10.0 * (disc / transmitted_energy(src, r, tl)).log10();
            (early.abs() > 3.0).then(|| format!("rcv {r:?}: discrete {early:+.1} dB"))
        })
        .collect();
    assert!(
        bad.is_empty(),
        "re the straight ray through the wall:\n{}",
        bad.join("\n")
    );
}

// ------------------------------------------------------------------ sound into the next room

/// Two closed rooms, a (4 x 4 m) and b (5 x 4 m), 2.8 m high, sharing one wall at x = 4 of
/// area S = 11.2 m2 and sound reduction index R (`transmission_db` of a 40 dB mean). Every
/// surface absorbs 0.2 and scatters 0.5, so both fields are diffuse.
fn two_closed_rooms() -> Scene {
    let h = 2.8;
    let m = Material {
        name: "diffuse".into(),
        absorption: [0.2; NUM_BANDS],
        scattering: [0.5; NUM_BANDS],
        transmission_db: 40.0,
        color: [200, 200, 200],
    };
    let walls = vec![
        wall([0.0, 0.0], [9.0, 0.0], h, "diffuse"),
        wall([9.0, 0.0], [9.0, 4.0], h, "diffuse"),
        wall([9.0, 4.0], [0.0, 4.0], h, "diffuse"),
        wall([0.0, 4.0], [0.0, 0.0], h, "diffuse"),
        wall([4.0, 0.0], [4.0, 4.0], h, "diffuse"),
    ];
    let mut rooms = vec![
        room("a", [0.0, 0.0], [4.0, 4.0]),
        room("b", [4.0, 0.0], [9.0, 4.0]),
    ];
    for r in &mut rooms {
        r.floor_material = "diffuse".into();
    }
    Scene::new(
        "two-rooms",
        "custom",
        h,
        "diffuse",
        walls,
        vec![],
        vec![],
        rooms,
        vec![m],
    )
    .unwrap()
}

/// Per band, the mean energy (discrete arrivals plus ray-traced tail, squared-sample units)
/// over `rcvs`, and the mean energy decay per histogram bin.
fn band_energies(
    sa: &SceneAcoustics,
    tr: &SourceTrace,
    rcvs: std::ops::Range<usize>,
) -> ([f64; NUM_BANDS], Vec<[f64; NUM_BANDS]>) {
    let n = rcvs.len() as f64;
    let mut decay = vec![[0.0; NUM_BANDS]; tr.hist.bins];
    for i in rcvs {
        let h = tr.hist.receiver(i);
        for (d, hk) in decay.iter_mut().zip(h.chunks(NUM_BANDS)) {
            for (db, &hb) in d.iter_mut().zip(hk) {
                *db += f64::from(hb) / n;
            }
        }
        for a in tr.arrivals(sa, sa.receivers[i]) {
            let k = ((a.delay / tr.hist.bin_s) as usize).min(tr.hist.bins - 1);
            for (db, g) in decay[k].iter_mut().zip(&a.gain) {
                *db += g * g / n;
            }
        }
    }
    let total = std::array::from_fn(|b| decay.iter().map(|d| d[b]).sum());
    (total, decay)
}

#[test]
fn level_difference_between_closed_rooms_follows_the_diffuse_field_formula() {
    // D = L1 - L2 = R + 10 log10(A2 / S) (the diffuse-field level difference, e.g. ISO 12354-1
    // for the direct path; ISO 16283-1 measures it this way): L1, L2 the space-averaged levels
    // in the source and receiving rooms, A2 = 0.161 V2 / T2 the receiving room's equivalent
    // absorption area from its own decay (Sabine's relation, which is the energy balance of
    // the steady state whatever the decay law). Within 3 dB at 500 Hz - 2 kHz.
    let scene = two_closed_rooms();
    let cfg = AudioConfig {
        rays: 20000,
        rir_seconds: 1.0,
        ..AudioConfig::default()
    };
    let grid = |x0: f64, x1: f64| -> Vec<[f64; 3]> {
        let mut v = Vec::new();
        for i in 0..4 {
            for j in 0..3 {
                for z in [1.2, 1.6] {
                    v.push([
                        x0 + (x1 - x0) * (f64::from(i) + 0.5) / 4.0,
                        0.9 + 1.1 * f64::from(j),
                        z,
                    ]);
                }
            }
        }
        v
    };
    let src = [1.0, 1.2, 1.5];
    let in_a: Vec<[f64; 3]> = grid(0.8, 3.2)
        .into_iter()
        .filter(|p| ((p[0] - src[0]).powi(2) + (p[1] - src[1]).powi(2)).sqrt() >= 1.2)
        .collect();
    let in_b = grid(4.8, 8.2);
    let na = in_a.len();
    let mut rcvs = in_a.clone();
    rcvs.extend(&in_b);
    let sa = SceneAcoustics::new(&scene, rcvs.clone());
    let tr = SourceTrace::new(&sa, &cfg, src).unwrap();
    let (l1, _) = band_energies(&sa, &tr, 0..na);
    let (l2, _) = band_energies(&sa, &tr, na..rcvs.len());
    // The receiving room's own decay: a source in room b, the same receivers.
    let tr_b = SourceTrace::new(&sa, &cfg, [6.8, 2.9, 1.4]).unwrap();
    let (_, decay_b) = band_energies(&sa, &tr_b, na..rcvs.len());
    let r = transmission_db(40.0);
    let (s_wall, v2) = (4.0 * 2.8, 5.0 * 4.0 * 2.8);
    let mut report = Vec::new();
    let mut ok = true;
    for b in 2..=4 {
        let e: Vec<f64> = decay_b.iter().map(|d| d[b]).collect();
        let t2 = band_t30(&e, tr_b.hist.bin_s).unwrap();
        let a2 = 24.0 * std::f64::consts::LN_10 * v2 / (SPEED_OF_SOUND * t2);
        let want = r[b] + 10.0 * (a2 / s_wall).log10();
        let got = 10.0 * (l1[b] / l2[b]).log10();
        ok &= (got - want).abs() <= 3.0;
        report.push(format!(
            "{} Hz: D {got:.1} dB, formula {want:.1} dB (R {:.1}, T2 {t2:.2} s, A2 {a2:.1} m2)",
            [125, 250, 500, 1000, 2000, 4000, 8000][b],
            r[b]
        ));
    }
    eprintln!("{}", report.join("\n"));
    assert!(ok, "{}", report.join("; "));
}

/// Energy (band mean, squared-sample units) of the discrete arrivals and of the ray-traced
/// tail at receiver `i` of a trace.
fn pair_energies(sa: &SceneAcoustics, tr: &SourceTrace, i: usize) -> (f64, f64) {
    let early: f64 = tr
        .arrivals(sa, sa.receivers[i])
        .iter()
        .map(|a| a.gain.iter().map(|g| g * g).sum::<f64>() / NUM_BANDS as f64)
        .sum();
    let tail: f64 = tr
        .hist
        .receiver(i)
        .iter()
        .map(|&v| f64::from(v))
        .sum::<f64>()
        / NUM_BANDS as f64;
    (early, early + tail)
}

#[test]
fn occluded_pairs_do_not_change_when_shifted_by_a_millimetre() {
    let cfg = AudioConfig::default();
    let mut next = savn_sim::util::xorshift_unit(0x9E37_79B9_7F4A_7C15);
    let (mut pairs, mut bad, mut early_1db, mut early_3db) = (0, Vec::new(), 0, 0);
    for seed in 0..8u64 {
        let kind = [LayoutKind::Apartment, LayoutKind::Hotel][(seed % 4 == 3) as usize];
        let scene = generate(kind, seed, "shift").unwrap();
        let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
        let n = graph.num_nodes() as u32;
        let at = |k: u32| {
            let p = graph.position(k);
            [p[0], p[1], cfg.ear_height]
        };
        let nodes: Vec<[f64; 3]> = (0..n).map(at).collect();
        let shifted: Vec<[f64; 3]> = nodes
            .iter()
            .map(|p| {
                let (r, phi) = (0.001 + 0.001 * next(), std::f64::consts::TAU * next());
                [p[0] + r * phi.cos(), p[1] + r * phi.sin(), p[2]]
            })
            .collect();
        let receivers: Vec<[f64; 3]> = nodes.iter().chain(&shifted).copied().collect();
        let sa = SceneAcoustics::new(&scene, receivers);
        let g = Geometry::new(&scene);
        let mut crossed = Vec::new();
        for s in (0..n).step_by((n as usize / 6).max(1)) {
            let src = Source::on_node(&graph, s, 1.5, 0, 0).position;
            let tr = SourceTrace::new(&sa, &cfg, src).unwrap();
            for (k, &node) in nodes.iter().enumerate().take(n as usize) {
                g.crossed_panels(src, node, &mut crossed);
                if crossed.is_empty() {
                    continue;
                }
                pairs += 1;
                let (e0, t0) = pair_energies(&sa, &tr, k);
                let (e1, t1) = pair_energies(&sa, &tr, n as usize + k);
                let de = 10.0 * (e1 / e0).log10();
                let dt = 10.0 * (t1 / t0).log10();
                early_1db += usize::from(de.abs() >= 1.0);
                early_3db += usize::from(de.abs() >= 3.0);
                if dt.abs() >= 1.0 {
                    bad.push(format!(
                        "seed {seed} src {s} rcv {k}: early {de:+.2} dB, total {dt:+.2} dB"
                    ));
                }
            }
        }
    }
    assert!(pairs > 1000, "{pairs} occluded pairs");
    let (f1, f3) = (
        early_1db as f64 / pairs as f64,
        early_3db as f64 / pairs as f64,
    );
    eprintln!("{pairs} occluded pairs: early >= 1 dB {f1:.4}, >= 3 dB {f3:.4}");
    assert!(
        bad.is_empty(),
        "{} of {pairs} occluded pairs differ by >= 1 dB in total energy:\n{}",
        bad.len(),
        bad[..bad.len().min(20)].join("\n")
    );
    // Early energy: the leaks are gone; junctions (a reflection point right under a wall or at
    // a T, a reflection at a wall end, a direct path through a junction) read the mean of their
    // sides; floor and ceiling points next to a wall between their legs, and wall points next
    // to either end or a T's foot, have a 5 cm footprint; convex corners diffract; a leg bends
    // around the nearest edge it can (walls decide), vertical or a lintel's bottom edge, and
    // passes every other edge on its lit side; it passes furniture by the edges of the box,
    // over its top or around its side; the source's first walls are those it reaches by a
    // leg, bent or not; a free end on the way through other walls blends; a floor point on a
    // threshold reflects the mean of the two floors. Measured on these 8 scenes: none of
    // 7 993 pairs >= 1 dB (2 >= 1 dB, the largest 2.5 dB, before the lintel edges and the
    // threshold footprint; 0.14 % / 0 >= 1 / 3 dB with furniture cutting legs and no
    // footprint at ends with an edge, 0.55 % / 0.21 % before the wall footprint and the bent
    // pruning, 0.98 % / 0.40 % before the floor footprint and corners, 2.1 % / 1.0 % before
    // the junction rules; issue 9 found 18.6 % > 3 dB on the old engine).
    assert!(
        early_1db == 0,
        "early energy of {pairs} occluded pairs: {f1:.4} differ by >= 1 dB, {f3:.4} by >= 3 dB"
    );
}

/// Two 4 x 4 m rooms joined by a 1 m door at x = 4, y in [1.5, 2.5]; `split` false puts the
/// door on one unsplit divider wall (the wall must then be split around it).
fn door_scene(split: bool) -> Scene {
    let h = 2.8;
    let mut walls = vec![
        wall([0.0, 0.0], [8.0, 0.0], h, "plaster"),
        wall([8.0, 0.0], [8.0, 4.0], h, "plaster"),
        wall([8.0, 4.0], [0.0, 4.0], h, "plaster"),
        wall([0.0, 4.0], [0.0, 0.0], h, "plaster"),
    ];
    if split {
        walls.push(wall([4.0, 0.0], [4.0, 1.5], h, "plaster"));
        walls.push(wall([4.0, 2.5], [4.0, 4.0], h, "plaster"));
    } else {
        walls.push(wall([4.0, 0.0], [4.0, 4.0], h, "plaster"));
    }
    Scene::new(
        "door",
        "custom",
        h,
        "ceiling_plaster",
        walls,
        vec![Opening {
            a: [4.0, 1.5],
            b: [4.0, 2.5],
            height: 2.1,
            material: "wood".into(),
        }],
        vec![],
        vec![
            room("a", [0.0, 0.0], [4.0, 4.0]),
            room("b", [4.0, 0.0], [8.0, 4.0]),
        ],
        vec![],
    )
    .unwrap()
}

#[test]
fn a_path_is_cut_at_a_junction_only_where_panels_leave_it_on_both_sides_of_its_legs() {
    // The closed divider's two rooms (a wall at x = 4) and a 1 m stem from (4, 2) into the
    // east one: at v = (4, 2) panels leave towards north, south (the divider) and east (the
    // stem).
    let mut scene = closed_divider(false);
    let h = scene.ceiling_height;
    scene.walls.push(wall([4.0, 2.0], [5.0, 2.0], h, "plaster"));
    let scene = rebuilt("stem", scene);
    let g = Geometry::new(&scene);
    let v = [4.0, 2.0, 1.5];
    let at = |x: f64, y: f64| [x, y, 1.5];
    // Across the divider, straight through the junction too: cut.
    assert!(g.vertex_blocked(at(2.0, 3.0), v, at(6.0, 3.0)));
    assert!(g.vertex_blocked(at(2.0, 2.0), v, at(6.0, 2.0)));
    // Both legs in the west room: free.
    assert!(!g.vertex_blocked(at(2.0, 3.0), v, at(2.0, 1.0)));
    // North of the stem to south of it (the leg 1e-6 rad below its line): cut; to north of
    // it (1e-6 rad above): free.
    assert!(g.vertex_blocked(at(6.0, 3.0), v, at(7.0, 2.0 - 3e-6)));
    assert!(!g.vertex_blocked(at(6.0, 3.0), v, at(7.0, 2.0 + 3e-6)));
    // A leg within 1e-9 rad of a panel's direction runs along it: that panel sides with
    // neither arc (1e-10 rad below the stem's line, the path stays free).
    assert!(!g.vertex_blocked(at(6.0, 3.0), v, at(7.0, 2.0 - 3e-10)));
    // Away from any panel nothing is cut.
    assert!(!g.vertex_blocked(at(2.0, 3.0), at(3.0, 2.0), at(6.0, 3.0)));
}

/// `scene` (one of these tests' scenes with fields changed) built again under `name`, so
/// that its materials resolve anew.
fn rebuilt(name: &str, scene: Scene) -> Scene {
    Scene::new(
        name,
        "custom",
        scene.ceiling_height,
        "ceiling_plaster",
        scene.walls,
        scene.openings,
        scene.boxes,
        scene.rooms,
        vec![],
    )
    .unwrap()
}

#[test]
fn a_leg_over_a_box_is_continuous_across_the_shadow_boundary_of_a_jamb() {
    // A reflection's leg from (2, 1) towards x = 6 passes the door's jamb at (4, 1.5) and, in
    // room b, 0.3 m over a box: the box top attenuates the leg on its lit side. Across the
    // jamb's shadow boundary (y = 2 at x = 6) the free leg and the leg bent around the jamb are
    // the same leg, so the box's term must apply to both.
    let mut scene = door_scene(true);
    scene.boxes.push(savn_sim::scene::FurnitureBox {
        label: "table".into(),
        min: [4.6, 1.2],
        max: [5.4, 2.4],
        height: 1.2,
        material: "wood".into(),
    });
    let scene = rebuilt("door-box", scene);
    let (g, no_box) = (Geometry::new(&scene), Geometry::new(&door_scene(true)));
    let p = [2.0, 1.0, 1.5];
    let leg_db = |g: &Geometry, y: f64, b: usize| {
        let mut gain = [1.0; NUM_BANDS];
        assert!(g.leg(p, [6.0, y, 1.5], [usize::MAX; 4], &mut gain));
        20.0 * gain[b].log10()
    };
    let ys: Vec<f64> = (0..=40).map(|i| 1.98 + 0.001 * f64::from(i)).collect();
    for b in [0, 3, 6] {
        let (worst, at, _) = worst_step(&ys, |y| leg_db(&g, y, b));
        assert!(
            worst < 0.5,
            "band {b}: the leg's gain jumps {worst:.2} dB between y = {at:.3} and {:.3} m",
            at + 0.001
        );
    }
    // The box is there: at 125 Hz, on both sides, it takes a few dB off the leg.
    for y in [1.98, 2.02] {
        let (with, without) = (leg_db(&g, y, 0), leg_db(&no_box, y, 0));
        assert!(
            with < without - 1.0,
            "y = {y}: {with:.2} vs {without:.2} dB"
        );
    }
}

#[test]
fn a_leg_through_a_door_is_continuous_across_the_shadow_boundary_of_its_lintel() {
    // A ceiling reflection at (2, 2, 2.8) in room a sends a leg through the door (lintel's
    // bottom edge at z = 2.1 over x = 4, y 1.5-2.5) to (4.5, 2, z): the line grazes the edge
    // at z = 1.925. Below, the leg passes under the lintel (lit side); above, the lintel cuts
    // it and it bends under the edge, 1.5 m from either jamb, so no vertical edge could take
    // it: the lintel's edge must carry it, continuously, into a shadow.
    let g = Geometry::new(&door_scene(true));
    let p = [2.0, 2.0, 2.8];
    let leg_db = |z: f64, b: usize| {
        let mut gain = [1.0; NUM_BANDS];
        if g.leg(p, [4.5, 2.0, z], [usize::MAX; 4], &mut gain) {
            20.0 * gain[b].log10()
        } else {
            f64::NEG_INFINITY
        }
    };
    let zs: Vec<f64> = (0..=250).map(|i| 1.8 + 0.001 * f64::from(i)).collect();
    for b in [0, 3, 6] {
        let (worst, at, _) = worst_step(&zs, |z| leg_db(z, b));
        assert!(
            worst < 0.5,
            "band {b}: the leg's gain jumps {worst:.2} dB between z = {at:.3} and {:.3} m",
            at + 0.001
        );
    }
    // Deep under the lintel's shadow (detour 0.24 m) the leg is well down at 1 kHz; far on
    // the lit side it is not attenuated.
    let (lit, shadow) = (leg_db(1.6, 3), leg_db(2.5, 3));
    assert!(lit > -0.5, "lit side {lit:.2} dB");
    assert!(shadow < lit - 10.0, "{shadow:.2} vs {lit:.2} dB");
}

#[test]
fn a_floor_reflection_on_a_threshold_meets_both_floors_at_their_mean() {
    // The door scene with tiles in room b: the floor's reflectance across the threshold
    // x = 4 blends over the 5 cm footprint from room a's wood to room b's tiles.
    let mut s = door_scene(true);
    s.rooms[1].floor_material = "tile".into();
    let scene = rebuilt("threshold", s);
    let g = Geometry::new(&scene);
    let (wood, tile) = (
        g.floor_reflectance([3.0, 2.0]).unwrap(),
        g.floor_reflectance([5.0, 2.0]).unwrap(),
    );
    assert!(wood.iter().zip(&tile).any(|(a, b)| (a - b).abs() > 0.05));
    for x in [3.9, 3.94] {
        assert_eq!(g.floor_reflectance([x, 2.0]).unwrap(), wood, "x = {x}");
    }
    for x in [4.06, 4.1] {
        assert_eq!(g.floor_reflectance([x, 2.0]).unwrap(), tile, "x = {x}");
    }
    for b in 0..NUM_BANDS {
        let mean = 0.5 * (wood[b] + tile[b]);
        for x in [4.0 - 1e-7, 4.0, 4.0 + 1e-7] {
            let r = g.floor_reflectance([x, 2.0]).unwrap()[b];
            assert!(
                (r - mean).abs() < 1e-5,
                "band {b} x = {x}: {r} vs mean {mean}"
            );
        }
        // Linear across the footprint: a quarter of the way in, 3/4 of the near floor.
        let r = g.floor_reflectance([3.975, 2.0]).unwrap()[b];
        let want = 0.75 * wood[b] + 0.25 * tile[b];
        assert!((r - want).abs() < 1e-9, "band {b}: {r} vs {want}");
    }
    // A floor next to an outer wall (nothing beyond) keeps its own reflectance.
    assert_eq!(g.floor_reflectance([0.01, 2.0]).unwrap(), wood);
}

#[test]
fn transmission_through_a_short_wall_ending_on_the_line_is_continuous() {
    // Hotel 19: the line from (2.75, 3.25) to (9.25, 3.75) crosses four walls and runs
    // through the end (6, 3.5) of a 0.5 m wall, whose other end is 3.8 cm from the line. Both
    // ends lie within the junction blend; moving the receiver 1 mm used to flip which side
    // the far end's share was measured from (7.7 dB at 125 Hz).
    let scene = generate(LayoutKind::Hotel, 19, "shift").unwrap();
    let g = Geometry::new(&scene);
    let src = [2.75, 3.25, 1.5];
    let a = g.transmission_loss(src, [9.25, 3.75, 1.5]);
    for rcv in [
        [9.2507, 3.7509, 1.5],
        [9.2493, 3.7491, 1.5],
        [9.25, 3.751, 1.5],
    ] {
        let b = g.transmission_loss(src, rcv);
        for band in 0..NUM_BANDS {
            assert!(
                a[band] > 60.0,
                "band {band}: {} dB through four walls",
                a[band]
            );
            assert!(
                (a[band] - b[band]).abs() < 0.5,
                "band {band}, receiver {rcv:?}: {:.2} vs {:.2} dB",
                a[band],
                b[band]
            );
        }
    }
}

/// Asserts that the early energy at each of `moved` is within `tol_db` of that at `rcv` (ear
/// height), from `src`, in generated scene `seed` of the shifted-pair test's kinds (a hotel
/// where `seed % 4 == 3`, else an apartment).
fn assert_early_steady(seed: u64, src: [f64; 3], rcv: [f64; 2], moved: &[[f64; 2]], tol_db: f64) {
    let kind = [LayoutKind::Apartment, LayoutKind::Hotel][(seed % 4 == 3) as usize];
    let scene = generate(kind, seed, "shift").unwrap();
    let cfg = AudioConfig {
        rays: 0,
        ..AudioConfig::default()
    };
    let at = |p: [f64; 2]| [p[0], p[1], cfg.ear_height];
    let rcvs: Vec<[f64; 3]> = std::iter::once(rcv)
        .chain(moved.iter().copied())
        .map(at)
        .collect();
    let sa = SceneAcoustics::new(&scene, rcvs);
    let tr = SourceTrace::new(&sa, &cfg, src).unwrap();
    let e0 = pair_energies(&sa, &tr, 0).0;
    for (i, p) in moved.iter().enumerate() {
        let de = 10.0 * (pair_energies(&sa, &tr, i + 1).0 / e0).log10();
        assert!(
            de.abs() < tol_db,
            "receiver {p:?}: early energy {de:+.2} dB"
        );
    }
}

#[test]
fn a_reflection_off_a_short_wall_feels_both_of_its_ends() {
    // Apartment 17: a 0.5 m wall at x = 9, y 3-3.5, between a junction (no edge) and a
    // door's jamb. From the source (0.25, 5.75) the receiver (0.25, 0.75) hears its first
    // reflection exactly at the wall's middle, 17 m of unfolded path from either end, well
    // inside the jamb's reflection boundary in detour. Only the nearer end's edge used to
    // count: 1 mm across the middle switched the jamb's term on (the pair's early energy
    // -1.25 dB).
    let moved = [[0.2492, 0.7509], [0.2508, 0.7491]];
    assert_early_steady(17, [0.25, 5.75, 1.5], [0.25, 0.75], &moved, 0.5);
}

#[test]
fn a_leg_bent_past_a_jamb_and_grazing_another_is_continuous() {
    // Apartment 20: from the source (0.25, 0.25) the reflection W0-W1-W0 reaches the receiver
    // (12.25, 6.25) by a leg cut by walls and bent around the jamb at (5, 3); the part from
    // there to the wall point (0, 2.05) passes exactly through the jamb at (2.5, 2.5). The
    // first jamb used to be dropped when that part was blocked (the leg switched to a jamb
    // at (8, 3.5), 14.5 dB instead of 10.4 dB at 1 kHz; the pair +1.85 dB in 1.8 mm): now the
    // part is bent round the second jamb on one side and passes it on its lit side on the
    // other, 5 dB both at the boundary.
    let moved = [[12.2482, 6.2508], [12.2518, 6.2492]];
    assert_early_steady(20, [0.25, 0.25, 1.5], [12.25, 6.25], &moved, 0.5);
}

#[test]
fn the_diffracted_sound_is_continuous_where_its_chain_drops_an_edge_passed_straight() {
    // Apartment 20: from the source (0.25, 0.25) the diffracted path to the receiver
    // (11.25, 0.75) bends at the jamb (2.5, 2.5) and passes the jamb (5, 2) exactly in line
    // with the receiver. 1 mm to one side the best chain is [(2.5, 2.5), (5, 2)], bent at
    // (5, 2) by a zero detour, to the other [(2.5, 2.5)], passing (5, 2) on its lit side: both
    // 5 dB there, but the first bend's detour was taken over its neighbours, (5, 2) in one
    // chain and the receiver in the other (the pair's early energy -2.5 dB). Left: -0.61 dB,
    // within the 1 dB of issue 9; not traced (likeliest: the other edges' lit-side terms,
    // taken over the chain's legs, two meeting at (5, 2) in one chain, one in the other).
    let moved = [[11.2501, 0.7512], [11.2499, 0.7488]];
    assert_early_steady(20, [0.25, 0.25, 1.5], [11.25, 0.75], &moved, 1.0);
}

#[test]
fn a_reflection_at_a_shared_wall_end_keeps_both_orders_of_a_ceiling_corner_after_it() {
    // Apartment 36: from the source (10.75, 9.25) the receiver (6.75, 9.25) hears a path that
    // meets the line x = 4 exactly where the collinear walls y 4-6.5 and y 6.5-9.5 meet, then
    // the wall y = 4.5 at its top corner with the ceiling. The point at the shared end is
    // traced 1 mm to either side, and the two sides meet the corner in opposite orders (wall
    // then ceiling on one, ceiling then wall on the other). With the receiver moved 0.07 mm
    // the path traced unmoved meets the ceiling 0.03 mm past that wall's line, its corner
    // outside its leg in the first order, and that side was dropped untraced: half of the
    // pair's strongest reflection lost (-1.36 dB in early energy).
    let moved = [[6.7495, 9.2487], [6.7505, 9.2513], [6.74998, 9.24993]];
    assert_early_steady(36, [10.75, 9.25, 1.5], [6.75, 9.25], &moved, 0.5);
}

#[test]
fn two_reflections_at_one_point_need_a_corner_on_the_paths_side() {
    // Apartment 32: from the source (10.75, 5.25) the receiver (5.25, 5.25) hears a path off
    // the wall x = 8 that meets the line x = 5 exactly at (5, 2.5), where the walls y 2-2.5
    // and y 2.5-4 meet and the wall y = 2.5, x 0-5, ends behind them. Two reflections at
    // that point counted (on x = 5's east face, then on the wall behind it, at a quarter for
    // each of the collinear walls); 1.4 mm away the path misses the wall behind (-1.05 dB).
    let moved = [[5.2514, 5.2504], [5.2486, 5.2496]];
    assert_early_steady(32, [10.75, 5.25, 1.5], [5.25, 5.25], &moved, 0.5);
}

#[test]
fn a_corner_reflection_exactly_at_the_corner_meets_both_sides() {
    // Apartment 33: from the source (6.25, 3.75) the receiver (3.75, 2.25) hears the room
    // corner (0, 0) of the walls x = 0 and y = 0 exactly at it: its two reflections at one
    // point. On either side one order of the pair is valid, faded to half at the corner by
    // the footprint of its wall's end; at the corner both walls' ends halved it, a quarter
    // (the pair +1.18 dB 1.2 mm away).
    let moved = [[3.7511, 2.2494], [3.7489, 2.2506]];
    assert_early_steady(33, [6.25, 3.75, 1.5], [3.75, 2.25], &moved, 0.5);
}

#[test]
fn two_reflections_at_one_point_need_the_corner_to_open_towards_the_path() {
    // Apartment 34: from the source (9.25, 8.75) the receiver (5.75, 8.75) had a path off
    // x = 7.5 that met (5, 4) exactly, where the stem x = 5, y 0-4 ends below the collinear
    // walls y = 4, x 4.5-5 and 5-5.5, and reflected there off the stem and then y = 4 (x
    // 5-5.5): the stem runs from the point on the side of the path's wall (east), but the
    // corner they make opens south, away from the path, which comes from the north. Only at
    // the node (-0.57 dB 1.2 mm away; -1.26 dB with the corner halved once). Left: 0.3 dB
    // between the node's two sides (the corner of x = 3 and y = 4, x 3-3.5, heard on one
    // side only; not traced).
    let moved = [[5.7488, 8.7502], [5.7512, 8.7498]];
    assert_early_steady(34, [9.25, 8.75, 1.5], [5.75, 8.75], &moved, 0.5);
}

#[test]
fn a_leg_grazing_a_jamb_keeps_the_corner_beyond_it() {
    // Hotel 55: from the source (6.25, 7.25) the receiver (2.75, 1.75) hears the wall y = 0,
    // its leg to the source grazing the jamb (4, 1.5) and the convex corner (5, 4) beyond it.
    // The corner's lit term counted only with its diffraction point in sight of the leg's
    // ends, and the sight line from the wall point swept across the grazed jamb: 1.8 mm from
    // the node the corner's 5 dB went (the pair's early energy +1.79 dB).
    let moved = [[2.7480, 1.7501], [2.7520, 1.7499]];
    assert_early_steady(55, [6.25, 7.25, 1.5], [2.75, 1.75], &moved, 0.5);
}

#[test]
fn a_leg_cut_by_a_hair_by_two_edges_bends_round_both() {
    // Apartment 54: from the source (8.75, 3.75) the receiver (1.75, 3.25) hears the ceiling
    // and the wall y = 0, the leg from the ceiling point to the source passing exactly
    // under the lintel of the door at x = 7 (2.1 m) and through the jamb (8, 3). On one side
    // it passes both at their boundary (5 dB each); on the other, cut by both, it bent round
    // the jamb (7, 1.5) in sight 5 cm of detour away and took both grazed edges' 5 dB on top
    // (the pair's early energy +3.23 dB in 1.5 mm). Now it bends under the lintel and round
    // the jamb beyond.
    let moved = [[1.7495, 3.2514], [1.7505, 3.2486]];
    assert_early_steady(54, [8.75, 3.75, 1.5], [1.75, 3.25], &moved, 0.5);
}

#[test]
fn a_corner_reached_by_bent_legs_keeps_both_orders() {
    // Apartment 69: from the source (9.25, 2.25) the receiver (3.25, 3.75) hears the wall
    // y = 0 and then the room corner (0, 7) of y = 7 and x = 0, both legs bent round jambs.
    // No straight line joins y = 0's and x = 0's sample points, so the pruning left out
    // every chain from y = 0 to x = 0, and with it the corner's second order: past the
    // corner's diagonal the path was lost (the pair's early energy -18.7 dB in 1.3 mm).
    let moved = [[3.2510, 3.7509], [3.2490, 3.7491]];
    assert_early_steady(69, [9.25, 2.25, 1.5], [3.25, 3.75], &moved, 0.5);
}

#[test]
fn a_diffracted_path_through_a_jamb_it_passes_straight_is_continuous() {
    // Apartments 24 and 36: the receiver stands exactly on the line on from two jambs of the
    // shortest diffracted path ((8, 6.5) and (9.5, 5) to (11.75, 2.75) on 24; (6.5, 4) and
    // (4, 3.5) to (0.25, 2.75) on 36), so 1 mm away the path's last edge switches between
    // the second jamb (grazed, a zero detour) and the first (passing the second on its lit
    // side). The other edges' and the furniture's terms were taken per leg: over the part
    // after the grazed jamb on one side, over the whole leg on the other (on 24 the jamb at
    // (10.5, 5), 0.39 against 0.19 m of detour; on 36 a box on the way: -1.24 and -1.46 dB).
    let moved = [[11.7486, 2.7499], [11.7514, 2.7501]];
    assert_early_steady(24, [4.25, 5.25, 1.5], [11.75, 2.75], &moved, 0.5);
    let moved = [[0.2511, 2.7493], [0.2489, 2.7507]];
    assert_early_steady(36, [10.75, 9.25, 1.5], [0.25, 2.75], &moved, 0.5);
}

#[test]
fn a_leg_does_not_bend_round_an_end_of_the_wall_it_reflects_on() {
    // Hotel 35: from the source (0.75, 3.25) the receiver (1.25, 1.25) had a path off
    // the wall y = 0, the foot of x = 4 and the short wall y = 4, x 1.5-2, whose leg into the
    // last bent round the corner at that wall's own far end (2, 4), its part from there to
    // the reflection point running along the wall's face: rounding let it through 0.9 mm
    // from the node and not at it (+1.26 dB, a third of the pair's early energy).
    let moved = [[1.2486, 1.2511], [1.2514, 1.2489]];
    assert_early_steady(35, [0.75, 3.25, 1.5], [1.25, 1.25], &moved, 0.5);
}

#[test]
fn a_corner_reflection_past_a_jamb_reads_the_same_in_either_order() {
    // Apartment 17: from the source (9.25, 4.25) to the receiver (9.25, 0.25) a path meets
    // the floor and the wall x = 5.5 exactly at their corner, just past the wall's end at a
    // jamb (y = 2). Moving the receiver 1.5 mm turns it from floor-then-wall into
    // wall-then-floor with a floor point 0.5 mm from the wall: the jamb's shadow term must
    // not be measured from that point (a detour of 0.35 m instead of 0.011 m, 12 dB).
    let moved = [[9.2510, 0.2485], [9.2490, 0.2515]];
    assert_early_steady(17, [9.25, 4.25, 1.5], [9.25, 0.25], &moved, 0.5);
}

#[test]
fn level_is_continuous_across_the_vertical_edge_of_a_tall_box() {
    // A wardrobe [3, 4] x [1, 3], 2 m tall, in an empty 8 x 6 m room; from the source at
    // (1, 3.5) its corner (4, 3) bounds its shadow, whose edge meets x = 6 at y = 2.67. A
    // receiver walking along x = 6 crosses the box's shadow boundary below its top: past the
    // vertical edge, the sound bends around it (and over the top), so neither the direct sound
    // nor a reflection leg may switch there between unobstructed and blocked.
    let h = 3.0;
    let walls = vec![
        wall([0.0, 0.0], [8.0, 0.0], h, "plaster"),
        wall([8.0, 0.0], [8.0, 6.0], h, "plaster"),
        wall([8.0, 6.0], [0.0, 6.0], h, "plaster"),
        wall([0.0, 6.0], [0.0, 0.0], h, "plaster"),
    ];
    let rooms = vec![room("a", [0.0, 0.0], [8.0, 6.0])];
    let wardrobe = savn_sim::scene::FurnitureBox {
        label: "wardrobe".into(),
        min: [3.0, 1.0],
        max: [4.0, 3.0],
        height: 2.0,
        material: "wood".into(),
    };
    let scene = |boxes: Vec<savn_sim::scene::FurnitureBox>| {
        Scene::new(
            "wardrobe",
            "custom",
            h,
            "ceiling_plaster",
            walls.clone(),
            vec![],
            boxes,
            rooms.clone(),
            vec![],
        )
        .unwrap()
    };
    let (with, without) = (scene(vec![wardrobe]), scene(vec![]));
    let src = [1.0, 3.5, 1.5];
    let ys: Vec<f64> = (0..=60).map(|i| 2.37 + 0.01 * f64::from(i)).collect();
    let (worst, at, lv) = worst_step(&ys, |y| direct_level_db(&with, src, [6.0, y, 1.5]));
    assert!(
        worst < 1.0,
        "direct sound jumps {worst:.2} dB between y = {at:.2} and {:.2} m",
        at + 0.01
    );
    // The box is there: 0.3 m into its shadow the level is below free field.
    let free = direct_level_db(&without, src, [6.0, 2.37, 1.5]);
    assert!(
        lv[0] < free - 3.0,
        "{:.1} vs free field {free:.1} dB",
        lv[0]
    );
    // A reflection leg along the same line: kept on both sides, its gain continuous.
    let g = Geometry::new(&with);
    for b in [0, 3, 6] {
        let (worst, at, _) = worst_step(&ys, |y| {
            let mut gain = [1.0; NUM_BANDS];
            assert!(
                g.leg(src, [6.0, y, 1.5], [usize::MAX; 4], &mut gain),
                "y = {y}"
            );
            20.0 * gain[b].log10()
        });
        assert!(
            worst < 1.0,
            "band {b}: the leg's gain jumps {worst:.2} dB between y = {at:.2} and {:.2} m",
            at + 0.01
        );
    }
}

#[test]
fn level_is_continuous_across_the_shadow_boundary_of_a_jamb() {
    // Source in room a; the receiver walks along x = 6 across the shadow boundary of the jamb
    // at (4, 1.5) (the line from the source through the jamb meets x = 6 at y = 1.0).
    let scene = door_scene(true);
    let src = [2.0, 2.0, 1.5];
    let ys: Vec<f64> = (0..=60).map(|i| 0.7 + 0.01 * f64::from(i)).collect();
    let (worst, at, lv) = worst_step(&ys, |y| direct_level_db(&scene, src, [6.0, y, 1.5]));
    assert!(
        worst < 1.0,
        "level jumps {worst:.2} dB between y = {at:.2} and {:.2} m",
        at + 0.01
    );
    // And it still falls into the shadow: well below the lit side.
    assert!(lv[0] < lv[60] - 6.0, "{:.1} vs {:.1} dB", lv[0], lv[60]);
}

#[test]
fn an_opening_on_an_unsplit_wall_splits_it() {
    let split = door_scene(true);
    let unsplit = door_scene(false);
    // The wall is split around the opening: same walls as the hand-split scene.
    let key = |s: &Scene| {
        let mut w: Vec<String> = s
            .walls
            .iter()
            .map(|w| {
                let (a, b) = if (w.a[0], w.a[1]) < (w.b[0], w.b[1]) {
                    (w.a, w.b)
                } else {
                    (w.b, w.a)
                };
                format!("{a:?}-{b:?}")
            })
            .collect();
        w.sort();
        w
    };
    assert_eq!(key(&unsplit), key(&split));
    // The graph passes through the door ...
    let graph = NavGraph::build(&unsplit, &NavConfig::default()).unwrap();
    let (na, nb) = (
        graph.nearest_node([1.25, 2.25]),
        graph.nearest_node([6.75, 2.25]),
    );
    assert!(graph.geodesic_from(nb)[na as usize].is_finite());
    // ... and so does sound: far above what the wall alone transmits.
    let cfg = AudioConfig {
        rays: 0,
        ism_order: 0,
        rir_seconds: 0.1,
        ..AudioConfig::default()
    };
    let (s, r) = ([2.0, 3.5, 1.5], [6.0, 3.5, 1.5]);
    let h = rir_points(&unsplit, &cfg, s, r, None).unwrap();
    let tl = plaster_tl();
    let gain_db = 10.0 * (energy(&h[0]) / transmitted_energy(s, r, tl)).log10();
    assert!(gain_db > 20.0, "{gain_db:.1} dB over transmission");
    // The split walls survive a JSON round trip unchanged.
    let again = Scene::from_json(&unsplit.to_json(), "again").unwrap();
    assert_eq!(again.walls, unsplit.walls);
}

// ------------------------------------------------------------------ furnished rooms

/// T30 (s) of a per-band energy decay sampled every `bin` s: a line fitted to the Schroeder
/// curve between -5 and -35 dB.
fn band_t30(e: &[f64], bin: f64) -> Option<f64> {
    let mut edc = e.to_vec();
    for i in (0..edc.len().saturating_sub(1)).rev() {
        edc[i] += edc[i + 1];
    }
    let total = *edc.first()?;
    if total <= 0.0 {
        return None;
    }
    let db: Vec<f64> = edc
        .iter()
        .map(|v| 10.0 * (v / total).max(1e-30).log10())
        .collect();
    let i0 = db.iter().position(|&d| d <= -5.0)?;
    let i1 = db.iter().position(|&d| d <= -35.0)?;
    if i1 <= i0 + 2 {
        return None;
    }
    let n = (i1 - i0) as f64;
    let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
    for (i, &y) in db.iter().enumerate().take(i1).skip(i0) {
        let x = i as f64 * bin;
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
    }
    Some(-60.0 / ((n * sxy - sx * sy) / (n * sxx - sx * sx)))
}

#[test]
fn generated_rooms_reverberate_like_furnished_rooms() {
    // T30 at 1 kHz of the engine's energy decay (discrete arrivals plus the ray-traced tail) for
    // source-receiver pairs >= 1.5 m apart in one room, averaged per room; per room type the
    // median must lie in the measured range of docs/acoustics.md: furnished dwelling rooms and
    // offices 0.3-0.8 s, bathrooms about 1 s (0.6-1.4 s).
    use std::collections::BTreeMap;
    let cfg = AudioConfig {
        rir_seconds: 2.5,
        ..AudioConfig::default()
    };
    let band = 3;
    let mut per: BTreeMap<&'static str, Vec<f64>> = BTreeMap::new();
    let runs = [
        (LayoutKind::Apartment, 0..5u64),
        (LayoutKind::Office, 0..2),
        (LayoutKind::Hotel, 0..2),
    ];
    for (kind, seeds) in runs {
        for seed in seeds {
            let scene = generate(kind, seed, "t30").unwrap();
            let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
            let n = graph.num_nodes() as u32;
            let pos = ear_receivers(&graph, cfg.ear_height);
            let room_of = |p: [f64; 3]| scene.room_at([p[0], p[1]]).map(|r| &scene.rooms[r]);
            let sa = SceneAcoustics::new(&scene, pos.clone());
            let mut done = Vec::new();
            for k in 0..n as usize {
                let Some(room) = room_of(pos[k]) else {
                    continue;
                };
                if done.contains(&room.name) {
                    continue;
                }
                done.push(room.name.clone());
                let src = Source::on_node(&graph, k as u32, 1.5, 0, 0).position;
                let tr = SourceTrace::new(&sa, &cfg, src).unwrap();
                let mut t = Vec::new();
                for (j, &p) in pos.iter().enumerate().take(n as usize) {
                    let d = ((p[0] - src[0]).powi(2) + (p[1] - src[1]).powi(2)).sqrt();
                    if d < 1.5 || room_of(p).map(|r| &r.name) != Some(&room.name) {
                        continue;
                    }
                    let h = tr.hist.receiver(j);
                    let mut e: Vec<f64> = (0..tr.hist.bins)
                        .map(|i| f64::from(h[i * NUM_BANDS + band]))
                        .collect();
                    for a in tr.arrivals(&sa, p) {
                        let i = (a.delay / tr.hist.bin_s) as usize;
                        if i < e.len() {
                            e[i] += a.gain[band] * a.gain[band];
                        }
                    }
                    t.extend(band_t30(&e, tr.hist.bin_s));
                    if t.len() == 4 {
                        break;
                    }
                }
                if !t.is_empty() {
                    let name = match room.kind {
                        RoomType::Bathroom => "bathroom",
                        RoomType::Corridor | RoomType::Lobby => continue,
                        RoomType::Office | RoomType::MeetingRoom => "office",
                        _ => "dwelling",
                    };
                    let mean = t.iter().sum::<f64>() / t.len() as f64;
                    per.entry(name).or_default().push(mean);
                    if room.kind == RoomType::LivingRoom {
                        per.entry("living room").or_default().push(mean);
                    }
                }
            }
        }
    }
    // Living rooms alone too (Everest & Pohlmann's living rooms: 0.35-0.69 s).
    let ranges = [
        ("dwelling", 0.3, 0.8),
        ("living room", 0.3, 0.8),
        ("office", 0.3, 0.8),
        ("bathroom", 0.6, 1.4),
    ];
    let mut report = Vec::new();
    let mut ok = true;
    for (name, lo, hi) in ranges {
        let mut v = per.get(name).cloned().unwrap_or_default();
        assert!(v.len() >= 2, "{name}: {} rooms measured", v.len());
        v.sort_by(f64::total_cmp);
        let med = v[v.len() / 2];
        ok &= (lo..=hi).contains(&med);
        report.push(format!(
            "{name}: median {med:.2} s in [{lo}, {hi}]? ({} rooms, {:.2}-{:.2} s)",
            v.len(),
            v[0],
            v[v.len() - 1]
        ));
    }
    eprintln!("T30(1 kHz): {}", report.join("; "));
    assert!(ok, "T30(1 kHz): {}", report.join("; "));
}

#[test]
fn default_rir_length_keeps_the_decay_down_to_minus_30_db() {
    // Issue 9, defect 8: the default RIR length is chosen from the decay. For node pairs of
    // generated scenes (sources on a spread of nodes, every node a receiver), the energy of
    // the engine's decay (discrete arrivals plus ray-traced tail, band mean) past the start
    // of the default RIR's fade-out (the last 10 %, counted as lost) is compared with the
    // whole decay of a 2.5 s RIR: the 95th percentile of that cut-off must lie below -30 dB.
    let long = AudioConfig {
        rir_seconds: 2.5,
        ..AudioConfig::default()
    };
    let lengths = [0.5, 0.75, 1.0, 1.25, 1.5, 2.0];
    let default = AudioConfig::default().rir_seconds;
    let mut cut_db: Vec<Vec<f64>> = vec![Vec::new(); lengths.len() + 1];
    let runs = [
        (LayoutKind::Apartment, 0..4u64),
        (LayoutKind::Office, 0..1),
        (LayoutKind::Hotel, 0..1),
    ];
    for (kind, seeds) in runs {
        for seed in seeds {
            let scene = generate(kind, seed, "rir-length").unwrap();
            let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
            let n = graph.num_nodes() as u32;
            let pos = ear_receivers(&graph, long.ear_height);
            let sa = SceneAcoustics::new(&scene, pos.clone());
            for s in (0..n).step_by((n as usize / 4).max(1)) {
                let src = Source::on_node(&graph, s, 1.5, 0, 0).position;
                let tr = SourceTrace::new(&sa, &long, src).unwrap();
                for (j, &p) in pos.iter().enumerate() {
                    let h = tr.hist.receiver(j);
                    let mut e: Vec<f64> = (0..tr.hist.bins)
                        .map(|i| {
                            (0..NUM_BANDS)
                                .map(|b| f64::from(h[i * NUM_BANDS + b]))
                                .sum::<f64>()
                        })
                        .collect();
                    for a in tr.arrivals(&sa, p) {
                        let i = ((a.delay / tr.hist.bin_s) as usize).min(e.len() - 1);
                        e[i] += a.gain.iter().map(|g| g * g).sum::<f64>();
                    }
                    let total: f64 = e.iter().sum();
                    if total <= 0.0 {
                        continue;
                    }
                    for (k, &l) in lengths.iter().chain([default].iter()).enumerate() {
                        let k0 = (0.9 * l / tr.hist.bin_s).floor() as usize;
                        let cut: f64 = e[k0.min(e.len())..].iter().sum();
                        cut_db[k].push(10.0 * (cut / total).max(1e-12).log10());
                    }
                }
            }
        }
    }
    let mut report = String::new();
    let mut q95 = 0.0;
    for (k, &l) in lengths.iter().chain([default].iter()).enumerate() {
        let v = &mut cut_db[k];
        v.sort_by(f64::total_cmp);
        let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
        report += &format!(
            "\n{l} s: {} pairs, cut-off energy re total: median {:.1} dB, 95 % {:.1} dB, \
             99 % {:.1} dB, max {:.1} dB",
            v.len(),
            q(0.5),
            q(0.95),
            q(0.99),
            q(1.0)
        );
        q95 = q(0.95);
    }
    eprintln!("{report}");
    assert!(q95 < -30.0, "default {default} s:{report}");
}

/// Energy (dB) of the direct part of the RIR from `src` at `rcv`: the direct, transmitted and
/// diffracted sound, no image sources, no tail.
fn direct_level_db(scene: &Scene, src: [f64; 3], rcv: [f64; 3]) -> f64 {
    let cfg = AudioConfig {
        rays: 0,
        ism_order: 0,
        rir_seconds: 0.1,
        ..AudioConfig::default()
    };
    let h = rir_points(scene, &cfg, src, rcv, None).unwrap();
    10.0 * energy(&h[0]).log10()
}

/// A scene of plaster walls under a plaster ceiling, no furniture.
fn custom_scene(
    name: &str,
    h: f64,
    walls: Vec<Wall>,
    openings: Vec<Opening>,
    rooms: Vec<Room>,
) -> Scene {
    Scene::new(
        name,
        "custom",
        h,
        "ceiling_plaster",
        walls,
        openings,
        vec![],
        rooms,
        vec![],
    )
    .unwrap()
}

/// The largest change of `level` (dB) between neighbouring points of `ys`, and where.
fn worst_step(ys: &[f64], level: impl Fn(f64) -> f64) -> (f64, f64, Vec<f64>) {
    let lv: Vec<f64> = ys.iter().map(|&y| level(y)).collect();
    let (d, y) = lv
        .windows(2)
        .zip(ys)
        .map(|(w, &y)| ((w[1] - w[0]).abs(), y))
        .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
    (d, y, lv)
}

#[test]
fn level_is_continuous_around_a_convex_corner() {
    // An L of two corridors, [0, 8] x [0, 2] and [6, 8] x [2, 8], whose inner corner at (6, 2)
    // is convex seen from inside. Source in the first corridor; the receiver walks along
    // x = 7 across the corner's shadow boundary (the line from the source through the corner
    // meets x = 7 at y = 2.25). The direct sound must bend around the corner, not switch from
    // free field to transmission through two walls.
    let h = 2.6;
    let walls = vec![
        wall([0.0, 0.0], [8.0, 0.0], h, "plaster"),
        wall([8.0, 0.0], [8.0, 8.0], h, "plaster"),
        wall([8.0, 8.0], [6.0, 8.0], h, "plaster"),
        wall([6.0, 8.0], [6.0, 2.0], h, "plaster"),
        wall([6.0, 2.0], [0.0, 2.0], h, "plaster"),
        wall([0.0, 2.0], [0.0, 0.0], h, "plaster"),
    ];
    let rooms = vec![
        room("a", [0.0, 0.0], [8.0, 2.0]),
        room("b", [6.0, 2.0], [8.0, 8.0]),
    ];
    let scene = custom_scene("ell", h, walls, vec![], rooms);
    let src = [2.0, 1.0, 1.5];
    let ys: Vec<f64> = (0..=60).map(|i| 1.95 + 0.01 * f64::from(i)).collect();
    let (worst, at, lv) = worst_step(&ys, |y| direct_level_db(&scene, src, [7.0, y, 1.5]));
    assert!(
        worst < 1.0,
        "level jumps {worst:.2} dB between y = {at:.2} and {:.2} m",
        at + 0.01
    );
    // It falls into the corner's shadow: 0.3 m past the boundary well below the lit side,
    // and far above transmission through the walls (40 dB).
    assert!(lv[0] > lv[60] + 6.0, "{:.1} vs {:.1} dB", lv[0], lv[60]);
    assert!(lv[60] > lv[0] - 30.0, "{:.1} vs {:.1} dB", lv[0], lv[60]);
}

#[test]
fn transmitted_sound_is_continuous_past_a_jamb_on_its_way_through_a_wall() {
    // Three rooms in a row: a door in the divider at x = 4 (y in [1.5, 2.5]), a solid divider
    // at x = 8. The line from the source through the jamb at (4, 1.5) goes on through the
    // solid wall; 1 mm either side of the jamb it crosses one wall or two, and no diffracted
    // path carries that boundary (the way around the jamb is through the solid wall too).
    let h = 2.8;
    let walls = vec![
        wall([0.0, 0.0], [12.0, 0.0], h, "plaster"),
        wall([12.0, 0.0], [12.0, 4.0], h, "plaster"),
        wall([12.0, 4.0], [0.0, 4.0], h, "plaster"),
        wall([0.0, 4.0], [0.0, 0.0], h, "plaster"),
        wall([4.0, 0.0], [4.0, 1.5], h, "plaster"),
        wall([4.0, 2.5], [4.0, 4.0], h, "plaster"),
        wall([8.0, 0.0], [8.0, 4.0], h, "plaster"),
    ];
    let scene = custom_scene(
        "row",
        h,
        walls,
        vec![Opening {
            a: [4.0, 1.5],
            b: [4.0, 2.5],
            height: 2.1,
            material: "wood".into(),
        }],
        vec![
            room("a", [0.0, 0.0], [4.0, 4.0]),
            room("b", [4.0, 0.0], [8.0, 4.0]),
            room("c", [8.0, 0.0], [12.0, 4.0]),
        ],
    );
    // Source (2, 1), jamb (4, 1.5): the line meets x = 10 at y = 3.
    let src = [2.0, 1.0, 1.5];
    let ys: Vec<f64> = (0..=20).map(|i| 2.99 + 0.001 * f64::from(i)).collect();
    let (worst, at, _) = worst_step(&ys, |y| direct_level_db(&scene, src, [10.0, y, 1.5]));
    assert!(
        worst < 1.0,
        "level jumps {worst:.2} dB between y = {at:.3} and {:.3} m",
        at + 0.001
    );
}

/// A one-off RIR with everything built for it alone: the scene's geometry, wall visibility,
/// cells and receiver map (`SceneAcoustics` with the receiver as its only one), band kernels
/// and tail noise. What `rir_points` computed on every call before issue 36.
fn rir_built_for_the_call(
    scene: &Scene,
    cfg: &AudioConfig,
    source: [f64; 3],
    receiver: [f64; 3],
    heading: Option<f64>,
) -> Vec<Vec<f32>> {
    use savn_sim::acoustics::binaural::{BandKernels, TailNoise};
    use savn_sim::acoustics::engine::{pair_offset, render_rir, SceneAcoustics, SourceTrace};
    let sa = SceneAcoustics::new(scene, vec![receiver]);
    let fs = f64::from(cfg.sample_rate);
    let kernels = BandKernels::new(fs);
    let noise = TailNoise::new(2 * cfg.rir_len(), fs, cfg.seed).unwrap();
    let tr = SourceTrace::new(&sa, cfg, source).unwrap();
    let arrivals = tr.arrivals(&sa, receiver);
    let offset = pair_offset(source, receiver, noise.len - cfg.rir_len());
    render_rir(
        cfg, &kernels, &noise, &arrivals, &tr.hist, 0, heading, offset,
    )
}

#[test]
fn point_rirs_reuse_the_scene_state_bit_for_bit() {
    // Issue 36: `savn.acoustics.rir` keeps a scene's geometry, wall visibility and cells per
    // `Scene` object (`PointAcoustics`), and band kernels and tail noise per (rate, length,
    // seed) in the process. Calls of several configs, interleaved so each cache is met warm,
    // cold and after evicting (five receiver radii of four kept; 4 s RIRs of six seeds, 6 MB
    // of tables each, past the 32 MB budget), return the RIR of a state built for the call
    // alone, bit for bit.
    use savn_sim::acoustics::engine::PointAcoustics;
    let apt = generate(LayoutKind::Apartment, 5, "apt").unwrap();
    let graph = NavGraph::build(&apt, &NavConfig::default()).unwrap();
    let at = |node: u32, z: f64| {
        let p = graph.position(node);
        [p[0], p[1], z]
    };
    let n = graph.num_nodes() as u32;
    let shoebox = Scene::shoebox(6.0, 5.0, 3.0, 0.2, 0.0).unwrap();
    let base = AudioConfig::default();
    let with = |f: &dyn Fn(&mut AudioConfig)| {
        let mut c = base.clone();
        f(&mut c);
        c
    };
    let mut configs = vec![
        base.clone(),
        with(&|c| c.rays = 0),
        with(&|c| {
            c.rays = 0;
            c.ism_order = 0
        }),
        with(&|c| c.rir_seconds = 0.5),
        with(&|c| c.seed = 3),
    ];
    for r in [0.3, 0.2, 0.7, 1.0] {
        configs.push(with(&|c| {
            c.receiver_radius = r;
            c.rays = 200
        }));
    }
    for seed in 10..16 {
        configs.push(with(&|c| {
            c.rir_seconds = 4.0;
            c.rays = 50;
            c.seed = seed
        }));
    }
    let mut queries = Vec::new();
    for (i, cfg) in configs.iter().enumerate() {
        let i = i as u32;
        let heading = (i % 3 != 2).then_some(0.4 * f64::from(i));
        queries.push((0, cfg, [2.0, 1.5, 1.5], [4.5, 3.5, 1.2], heading));
        queries.push((
            1,
            cfg,
            at(i * 7 % n, 1.5),
            at((i * 13 + 5) % n, 1.5),
            heading,
        ));
    }
    let scenes = [&shoebox, &apt];
    let states = [PointAcoustics::new(&shoebox), PointAcoustics::new(&apt)];
    let want: Vec<Vec<Vec<f32>>> = queries
        .iter()
        .map(|&(s, cfg, src, rcv, h)| rir_built_for_the_call(scenes[s], cfg, src, rcv, h))
        .collect();
    // Forwards, then backwards (the caches' most recent entries are then the last asked for).
    let order: Vec<usize> = (0..queries.len()).chain((0..queries.len()).rev()).collect();
    for (pass, &q) in order.iter().enumerate() {
        let (s, cfg, src, rcv, h) = queries[q];
        let got = states[s].rir(cfg, src, rcv, h).unwrap();
        assert!(
            got == want[q],
            "query {q} (pass {}): the shared state's RIR differs from one built for the call",
            pass / queries.len()
        );
        assert_eq!(got.len(), if h.is_some() { 2 } else { 1 });
    }
    // The one-off entry point gives the same.
    let (s, cfg, src, rcv, h) = queries[3];
    assert!(rir_points(scenes[s], cfg, src, rcv, h).unwrap() == want[3]);
}
