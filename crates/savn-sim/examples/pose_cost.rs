//! Where a new pose's audio time goes once the traces are at hand (baked or warm): per
//! (source, receiver) pair the arrivals and the tail, per (pair, heading) the binaural RIR and
//! its two spectra, per step the mixing of three sources, the inverse FFTs and the
//! spectrograms. Means over many pairs of a generated apartment, on one core.
//!
//! `cargo run --release -p savn-sim --example pose_cost [SEED] [PAIRS]`
use std::time::Instant;

use realfft::num_complex::Complex32;
use savn_sim::acoustics::binaural::{BandKernels, TailNoise};
use savn_sim::acoustics::engine::{render_rir_with_tail, render_tail, SceneAcoustics, SourceTrace};
use savn_sim::acoustics::{ear_receivers, AudioConfig};
use savn_sim::dsp::{Plans, SPEC_LEN, WAVE_LEN};
use savn_sim::episode::Source;
use savn_sim::nav::{heading_angle, NavConfig, NavGraph};
use savn_sim::scene::generate::{generate, LayoutKind};

fn main() {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("usage: pose_cost [SEED] [PAIRS]"))
        .collect();
    let seed = args.first().copied().unwrap_or(0);
    let pairs = args.get(1).copied().unwrap_or(200) as u32;
    let scene = generate(LayoutKind::Apartment, seed, "pose").expect("scene");
    let graph = NavGraph::build(&scene, &NavConfig::default()).expect("graph");
    let cfg = AudioConfig::default();
    let n = graph.num_nodes() as u32;
    let sa = SceneAcoustics::new(&scene, ear_receivers(&graph, cfg.ear_height));
    let fs = f64::from(cfg.sample_rate);
    let kernels = BandKernels::new(fs);
    let noise = TailNoise::new(2 * cfg.rir_len(), fs, cfg.seed).expect("noise");
    let head = cfg.head();
    let plans = Plans::new(WAVE_LEN, cfg.rir_len());
    let mut s = plans.scratch();
    let nb = plans.num_bins();
    let traces: Vec<SourceTrace> = (0..3)
        .map(|k| {
            let src = Source::on_node(&graph, (k * n / 3 + 1) % n, 1.5, 0, 0).position;
            SourceTrace::new(&sa, &cfg, src).expect("trace")
        })
        .collect();
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let mut hist_ms = 0.0;
    let (mut arr_ms, mut tail_ms, mut rir_ms, mut fft_ms, mut n_arr) = (0.0, 0.0, 0.0, 0.0, 0);
    let mut spectra = Vec::new();
    for k in 0..pairs {
        let tr = &traces[(k % 3) as usize];
        let r = ((k * 7919 + 11) % n) as usize;
        let t = Instant::now();
        let arrivals = tr.arrivals(&sa, sa.receivers[r]);
        arr_ms += ms(t);
        n_arr += arrivals.len();
        let t = Instant::now();
        std::hint::black_box(tr.hist.receiver(r));
        hist_ms += ms(t);
        let t = Instant::now();
        let tail = render_tail(&cfg, &noise, &tr.hist, r, 2, 1234);
        tail_ms += ms(t);
        let t = Instant::now();
        let rir = render_rir_with_tail(
            &cfg,
            &kernels,
            &head,
            &arrivals,
            &tail,
            Some(heading_angle((k % 4) as u8)),
        );
        rir_ms += ms(t);
        let t = Instant::now();
        let mut spec = vec![Complex32::new(0.0, 0.0); 2 * nb];
        for (ear, x) in rir.iter().enumerate() {
            plans
                .spectrum(x, &mut spec[ear * nb..(ear + 1) * nb], &mut s)
                .expect("fft");
        }
        fft_ms += ms(t);
        if spectra.len() < 3 {
            spectra.push(spec);
        }
    }
    let clip: Vec<f32> = (0..WAVE_LEN)
        .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01)
        .collect();
    let mut clip_spec = vec![Complex32::new(0.0, 0.0); nb];
    plans.spectrum(&clip, &mut clip_spec, &mut s).expect("fft");
    let steps = 200;
    let (mut mix_ms, mut inv_ms, mut stft_ms) = (0.0, 0.0, 0.0);
    let mut wave = vec![0f32; 2 * WAVE_LEN];
    let mut out = vec![0f32; 2 * SPEC_LEN];
    for _ in 0..steps {
        let t = Instant::now();
        for acc in s.acc.iter_mut() {
            acc.fill(Complex32::new(0.0, 0.0));
        }
        for rs in &spectra {
            for ear in 0..2 {
                let re = &rs[ear * nb..(ear + 1) * nb];
                for ((a, &x), &y) in s.acc[ear].iter_mut().zip(clip_spec.iter()).zip(re) {
                    *a += x * y;
                }
            }
        }
        mix_ms += ms(t);
        let t = Instant::now();
        for (ear, o) in wave.chunks_mut(WAVE_LEN).enumerate() {
            plans
                .inverse_scaled(ear, o, 1.0 / 3.0, &mut s)
                .expect("ifft");
        }
        inv_ms += ms(t);
        let t = Instant::now();
        for ear in 0..2 {
            plans
                .spectrogram(
                    &wave[ear * WAVE_LEN..(ear + 1) * WAVE_LEN],
                    &mut out[ear * SPEC_LEN..(ear + 1) * SPEC_LEN],
                    &mut s,
                )
                .expect("stft");
        }
        stft_ms += ms(t);
        std::hint::black_box(&out);
    }
    let p = f64::from(pairs);
    let st = f64::from(steps);
    println!(
        "apartment seed {seed}, {pairs} pairs ({:.0} arrivals each): arrivals {:.3} ms, tail {:.3} ms \
         (its histogram {:.3} ms) per pair; binaural RIR {:.3} ms, its two spectra {:.3} ms per pose",
        n_arr as f64 / p,
        arr_ms / p,
        tail_ms / p,
        hist_ms / p,
        rir_ms / p,
        fft_ms / p
    );
    println!(
        "per step (3 sources): mixing {:.3} ms, two inverse FFTs {:.3} ms, two spectrograms {:.3} ms",
        mix_ms / st,
        inv_ms / st,
        stft_ms / st
    );
}
