//! Criterion benchmarks of the audio path: one env's step audio (2 sources, warm cache), the
//! spectrogram alone, and a cold shoebox RIR with the full tail.
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use savn_sim::acoustics::engine::{rir_points, Engine, Mixture};
use savn_sim::acoustics::AudioConfig;
use savn_sim::dsp::{Plans, SPEC_LEN, WAVE_LEN};
use savn_sim::episode::Source;
use savn_sim::nav::{NavConfig, NavGraph};
use savn_sim::scene::generate::{generate, LayoutKind};
use savn_sim::scene::Scene;
use savn_sim::sensors::{ClipBank, SceneEntry};

fn bench_audio(c: &mut Criterion) {
    let scene = generate(LayoutKind::Apartment, 0, "bench").unwrap();
    let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
    let entry = SceneEntry { scene, graph };
    let clips: Vec<f32> = (0..2 * WAVE_LEN)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
        .collect();
    let bank = Arc::new(ClipBank {
        clips,
        clip_len: WAVE_LEN,
        class_of_clip: vec![0, 1],
        num_classes: 2,
        sample_rate: 16000,
    });
    let engine = Engine::new(&AudioConfig::default(), 1, bank).unwrap();
    let src = |node: u32, clip: u32| {
        let p = entry.graph.position(node);
        Source {
            node,
            position: [p[0], p[1], 1.5],
            class_id: clip,
            clip_id: clip,
        }
    };
    let sources = vec![src(3, 0), src(40, 1)];
    let mut dsp = engine.plans.scratch();
    let mut wave = vec![0f32; 2 * WAVE_LEN];
    let mut spec = vec![0f32; 2 * SPEC_LEN];
    let step = |dsp: &mut _, wave: &mut Vec<f32>, spec: &mut Vec<f32>| {
        engine
            .step_waveform(0, &entry, &sources, 0, 20, 1, Mixture::All, dsp, wave)
            .unwrap();
        for ear in 0..2 {
            engine
                .plans
                .spectrogram(
                    &wave[ear * WAVE_LEN..(ear + 1) * WAVE_LEN],
                    &mut spec[ear * SPEC_LEN..(ear + 1) * SPEC_LEN],
                    dsp,
                )
                .unwrap();
        }
    };
    step(&mut dsp, &mut wave, &mut spec); // warm the cache
    c.bench_function("step_audio_2_sources_cached", |b| {
        b.iter(|| step(&mut dsp, &mut wave, &mut spec))
    });
    let plans = Plans::new(WAVE_LEN, 8000);
    let mut s = plans.scratch();
    let mut out = vec![0f32; SPEC_LEN];
    c.bench_function("spectrogram_one_ear", |b| {
        b.iter(|| {
            plans
                .spectrogram(&wave[..WAVE_LEN], &mut out, &mut s)
                .unwrap()
        })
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

criterion_group!(benches, bench_audio);
criterion_main!(benches);
