//! Criterion benchmarks of the audio path: one env's step audio (2 sources, warm cache), the
//! spectrogram alone, and a cold shoebox RIR with the full tail.
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use savn_sim::acoustics::binaural::{BandKernels, TailNoise};
use savn_sim::acoustics::engine::{render_rir, rir_points, SceneAcoustics, SourceTrace};
use savn_sim::acoustics::paths::Geometry;
use savn_sim::acoustics::raytrace::{trace, TraceParams, TRANSMIT_SPLIT};
use savn_sim::acoustics::{ear_receivers, AudioConfig, AudioOutput, Engine, Listener, Mixture};
use savn_sim::dsp::{Plans, SPEC_LEN, WAVE_LEN};
use savn_sim::episode::Source;
use savn_sim::nav::{NavConfig, NavGraph};
use savn_sim::resources::{ClipBank, SceneEntry};
use savn_sim::scene::generate::{generate, LayoutKind};
use savn_sim::scene::Scene;

fn bench_audio(c: &mut Criterion) {
    let scene = generate(LayoutKind::Apartment, 0, "bench").unwrap();
    let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
    let entry = Arc::new(SceneEntry { scene, graph });
    let clips: Vec<f32> = (0..2 * WAVE_LEN)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
        .collect();
    let bank = Arc::new(ClipBank::new(clips, WAVE_LEN, &[0, 1], 2, 16000).unwrap());
    let engine = Engine::new(&AudioConfig::default(), vec![entry.clone()], bank).unwrap();
    let src = |node: u32, clip: u32| Source::on_node(&entry.graph, node, 1.5, clip, clip);
    let sources = vec![src(3, 0), src(40, 1)];
    let listener = Listener {
        scene: 0,
        sources: &sources,
        target: 0,
        node: 20,
        heading: 1,
    };
    let mut scratch = engine.scratch();
    let mut spec = vec![0f32; 2 * SPEC_LEN];
    let spectrogram = AudioOutput::Spectrogram(Mixture::All);
    let mut step = |spec: &mut Vec<f32>| {
        engine
            .render(&listener, spectrogram, &mut scratch, spec)
            .unwrap()
    };
    step(&mut spec); // warm the cache
    c.bench_function("step_audio_2_sources_cached", |b| {
        b.iter(|| step(&mut spec))
    });
    let wave = vec![0.25f32; WAVE_LEN];
    let plans = Plans::new(WAVE_LEN, 8000);
    let mut s = plans.scratch();
    let mut out = vec![0f32; SPEC_LEN];
    c.bench_function("spectrogram_one_ear", |b| {
        b.iter(|| plans.spectrogram(&wave, &mut out, &mut s).unwrap())
    });
    let room = Scene::shoebox(6.0, 5.0, 3.0, 0.2, 0.0).unwrap();
    let cfg = AudioConfig {
        rir_seconds: 1.0,
        ..AudioConfig::default()
    };
    let mut g = c.benchmark_group("rir");
    g.sample_size(10);
    g.bench_function("shoebox_full_tail_binaural", |b| {
        b.iter(|| rir_points(&room, &cfg, [2.0, 1.5, 1.5], [4.5, 3.5, 1.2], Some(0.0)).unwrap())
    });
    g.finish();
}

/// The uncached per-pose path for an already-traced source: distinct (node, heading) poses,
/// split by stage (arrival list, RIR synthesis, RIR spectrum) and end to end through the engine.
fn bench_uncached_pose(c: &mut Criterion) {
    let scene = generate(LayoutKind::Apartment, 0, "bench").unwrap();
    let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
    let entry = Arc::new(SceneEntry { scene, graph });
    let cfg = AudioConfig::default();
    let n = entry.graph.num_nodes() as u32;
    let receivers = ear_receivers(&entry.graph, cfg.ear_height);
    let sp = entry.graph.position(3);
    let source = [sp[0], sp[1], 1.5];
    let sa = SceneAcoustics::new(&entry.scene, receivers.clone());
    let tr = SourceTrace::new(&sa, &cfg, source).expect("not interrupted");
    let fs = f64::from(cfg.sample_rate);
    let kernels = BandKernels::new(fs);
    let noise = TailNoise::new(2 * cfg.rir_len(), fs, cfg.seed).unwrap();
    let arrs: Vec<_> = receivers.iter().map(|&r| tr.arrivals(&sa, r)).collect();
    let mean_arr = arrs.iter().map(Vec::len).sum::<usize>() as f64 / arrs.len() as f64;
    eprintln!(
        "apartment: {n} nodes, {} images, {mean_arr:.1} arrivals per receiver",
        tr.tree.images.len()
    );
    let plans = Plans::new(WAVE_LEN, cfg.rir_len());
    let mut s = plans.scratch();
    let mut g = c.benchmark_group("uncached_pose");
    let mut k = 0u32;
    g.bench_function("arrivals", |b| {
        b.iter(|| {
            k = (k + 1) % n;
            tr.arrivals(&sa, receivers[k as usize])
        })
    });
    g.bench_function("render_rir_binaural", |b| {
        b.iter(|| {
            k = (k + 1) % n;
            let h = f64::from(k % 4) * std::f64::consts::FRAC_PI_2;
            render_rir(
                &cfg,
                &kernels,
                &noise,
                &arrs[k as usize],
                &tr.hist,
                k as usize,
                Some(h),
                17,
            )
        })
    });
    let rir = render_rir(&cfg, &kernels, &noise, &arrs[5], &tr.hist, 5, Some(0.0), 17);
    let mut spec = vec![realfft::num_complex::Complex32::new(0.0, 0.0); 2 * plans.num_bins()];
    let nb = plans.num_bins();
    g.bench_function("rir_spectrum_2_ears", |b| {
        b.iter(|| {
            for (ear, r) in rir.iter().enumerate() {
                plans
                    .spectrum(r, &mut spec[ear * nb..(ear + 1) * nb], &mut s)
                    .unwrap();
            }
        })
    });
    // End to end: one source, every iteration a pose the engine has not seen (the trace is warm).
    let clips: Vec<f32> = (0..WAVE_LEN)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
        .collect();
    let bank = Arc::new(ClipBank::new(clips, WAVE_LEN, &[0], 1, 16000).unwrap());
    let sources = vec![Source {
        node: 3,
        position: source,
        class_id: 0,
        clip_id: 0,
    }];
    let mut out = vec![0f32; 2 * SPEC_LEN];
    let spectrogram = AudioOutput::Spectrogram(Mixture::All);
    let at = |node: u32, heading: u8| Listener {
        scene: 0,
        sources: &sources,
        target: 0,
        node,
        heading,
    };
    let fresh = || {
        let e = Engine::new(&cfg, vec![entry.clone()], bank.clone()).unwrap();
        let mut d = e.scratch();
        let mut o = vec![0f32; 2 * SPEC_LEN];
        e.render(&at(0, 0), spectrogram, &mut d, &mut o).unwrap();
        (e, d)
    };
    let (mut e, mut d) = fresh();
    let mut pose = 1u32;
    for (name, headings) in [
        ("engine_step_new_node", false),
        ("engine_step_new_heading", true),
    ] {
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    if pose >= 4 * n {
                        (e, d) = fresh();
                        pose = 1;
                    }
                    // New node: each node once at heading 0 then the next node; new heading:
                    // the arrivals of the node are cached, only the heading changes.
                    let (node, heading) = if headings {
                        (pose / 4, (pose % 4) as u8)
                    } else {
                        (pose % n, (pose / n) as u8)
                    };
                    pose += 1;
                    if headings && heading == 0 {
                        // Untimed: brings the node's arrivals into the cache.
                        e.render(&at(node, 0), spectrogram, &mut d, &mut out)
                            .unwrap();
                        pose += 1;
                    }
                    let heading = if headings && heading == 0 { 1 } else { heading };
                    let t0 = std::time::Instant::now();
                    e.render(&at(node, heading), spectrogram, &mut d, &mut out)
                        .unwrap();
                    total += t0.elapsed();
                }
                total
            })
        });
        (e, d) = fresh();
        pose = 1;
    }
    g.finish();
}

/// What issue 9's second pass costs, each against its same-run reference: the per-source
/// trace of a generated apartment with and without rays sent through walls (defect 5), and one
/// env's cached step audio at the old (0.5 s) and the current default RIR length (defect 8),
/// whose convolution length it sets.
fn bench_issue9_cost(c: &mut Criterion) {
    let scene = generate(LayoutKind::Apartment, 0, "bench").unwrap();
    let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
    let cfg = AudioConfig::default();
    let receivers = ear_receivers(&graph, cfg.ear_height);
    let g = Geometry::new(&scene);
    let source = Source::on_node(&graph, 3, 1.5, 0, 0).position;
    let mut grp = c.benchmark_group("issue9_cost");
    grp.sample_size(10);
    for split in [0.0, TRANSMIT_SPLIT] {
        let p = TraceParams::from_config(&cfg, split);
        grp.bench_function(format!("trace_apartment_split_{split}"), |b| {
            b.iter(|| trace(&g, source, &receivers, &p).expect("not interrupted"))
        });
    }
    let entry = Arc::new(SceneEntry { scene, graph });
    let clips: Vec<f32> = (0..2 * WAVE_LEN)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
        .collect();
    let bank = Arc::new(ClipBank::new(clips, WAVE_LEN, &[0, 1], 2, 16000).unwrap());
    for rir_seconds in [0.5, cfg.rir_seconds] {
        let c2 = AudioConfig {
            rir_seconds,
            ..AudioConfig::default()
        };
        let engine = Engine::new(&c2, vec![entry.clone()], bank.clone()).unwrap();
        let src = |node: u32, clip: u32| Source::on_node(&entry.graph, node, 1.5, clip, clip);
        let sources = vec![src(3, 0), src(40, 1)];
        let listener = Listener {
            scene: 0,
            sources: &sources,
            target: 0,
            node: 20,
            heading: 1,
        };
        let mut scratch = engine.scratch();
        let mut spec = vec![0f32; 2 * SPEC_LEN];
        let out = AudioOutput::Spectrogram(Mixture::All);
        engine
            .render(&listener, out, &mut scratch, &mut spec)
            .unwrap();
        grp.bench_function(
            format!("step_audio_2_sources_cached_rir_{rir_seconds}s"),
            |b| {
                b.iter(|| {
                    engine
                        .render(&listener, out, &mut scratch, &mut spec)
                        .unwrap()
                })
            },
        );
    }
    grp.finish();
}

criterion_group!(benches, bench_audio, bench_uncached_pose, bench_issue9_cost);
criterion_main!(benches);
