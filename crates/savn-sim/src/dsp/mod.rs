//! Signal processing: FFT convolution and the STFT spectrogram (rustfft / realfft), with plans
//! built once and buffers reused.
//!
//! Spectrogram recipe (SoundSpaces' `compute_spectrogram`, which calls librosa 0.7's
//! `stft(n_fft=512, hop_length=160, win_length=400)` and skimage's `block_reduce(.., (4, 4),
//! np.mean)`), per ear of a 16000-sample waveform:
//! 1. centred framing: the signal is padded by n_fft / 2 = 256 samples on each side by
//!    reflection (numpy `pad(mode="reflect")`, librosa 0.7's default), giving 1 + 16000 / 160
//!    = 101 frames of 512 samples starting every 160 samples;
//! 2. window: periodic Hann of 400 (`0.5 - 0.5 cos(2 pi n / 400)`), centred in the 512-sample
//!    frame (56 zeros on each side), no normalisation;
//! 3. |rfft(frame)|: 257 bins x 101 frames (magnitude, not power);
//! 4. 4x4 mean pooling with zero padding to 260 x 104 (block_reduce's `cval=0`), each block
//!    divided by 16 even where it overhangs: 65 x 26;
//! 5. log1p. Output float32 [65, 26] per ear, frequency-major.

use std::sync::Arc;

use realfft::num_complex::Complex32;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};

use crate::error::{Result, SimError};

pub const N_FFT: usize = 512;
pub const HOP: usize = 160;
pub const WIN: usize = 400;
pub const POOL: usize = 4;
/// Samples per step waveform (1 s at 16 kHz).
pub const WAVE_LEN: usize = 16000;
pub const N_BINS: usize = N_FFT / 2 + 1;
pub const N_FRAMES: usize = 1 + WAVE_LEN / HOP;
pub const SPEC_F: usize = N_BINS.div_ceil(POOL);
pub const SPEC_T: usize = N_FRAMES.div_ceil(POOL);
/// Values per ear of the spectrogram.
pub const SPEC_LEN: usize = SPEC_F * SPEC_T;

/// Smallest 2^a 3^b 5^c at least `n` (fast mixed-radix FFT sizes).
pub fn fft_len(n: usize) -> usize {
    let mut best = n.next_power_of_two();
    let mut p5 = 1usize;
    while p5 < 2 * n {
        let mut p35 = p5;
        while p35 < 2 * n {
            let mut v = p35;
            while v < n {
                v *= 2;
            }
            best = best.min(v);
            p35 *= 3;
        }
        p5 *= 5;
    }
    best
}

fn fft_err(e: realfft::FftError) -> SimError {
    SimError::Internal(format!("FFT: {e}"))
}

/// FFT plans and the STFT window, built once and shared by all workers.
pub struct Plans {
    /// Convolution FFT length (>= clip + RIR - 1, so the first second has no wrap-around).
    pub conv_len: usize,
    pub r2c: Arc<dyn RealToComplex<f32>>,
    pub c2r: Arc<dyn ComplexToReal<f32>>,
    pub stft: Arc<dyn RealToComplex<f32>>,
    pub window: Vec<f32>,
}

impl std::fmt::Debug for Plans {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Plans {{ conv_len: {} }}", self.conv_len)
    }
}

/// Per-worker buffers, all sized from the plans. May hold junk between calls.
pub struct DspScratch {
    pub time: Vec<f32>,
    pub spec: Vec<Complex32>,
    pub acc: [Vec<Complex32>; 2],
    conv_scratch: Vec<Complex32>,
    inv_scratch: Vec<Complex32>,
    padded: Vec<f32>,
    frame: Vec<f32>,
    frame_spec: Vec<Complex32>,
    stft_scratch: Vec<Complex32>,
    mag: Vec<f32>,
}

impl Plans {
    /// Plans for convolving `clip_len`-sample clips with `rir_len`-sample RIRs.
    pub fn new(clip_len: usize, rir_len: usize) -> Plans {
        let conv_len = fft_len(clip_len + rir_len.max(1) - 1);
        let mut planner = RealFftPlanner::<f32>::new();
        let r2c = planner.plan_fft_forward(conv_len);
        let c2r = planner.plan_fft_inverse(conv_len);
        let stft = planner.plan_fft_forward(N_FFT);
        let off = (N_FFT - WIN) / 2;
        let mut window = vec![0f32; N_FFT];
        for n in 0..WIN {
            window[off + n] =
                (0.5 - 0.5 * (2.0 * std::f64::consts::PI * n as f64 / WIN as f64).cos()) as f32;
        }
        Plans {
            conv_len,
            r2c,
            c2r,
            stft,
            window,
        }
    }

    pub fn num_bins(&self) -> usize {
        self.conv_len / 2 + 1
    }

    pub fn scratch(&self) -> DspScratch {
        DspScratch {
            time: self.r2c.make_input_vec(),
            spec: self.r2c.make_output_vec(),
            acc: [self.r2c.make_output_vec(), self.r2c.make_output_vec()],
            conv_scratch: self.r2c.make_scratch_vec(),
            inv_scratch: self.c2r.make_scratch_vec(),
            padded: vec![0.0; WAVE_LEN + N_FFT],
            frame: self.stft.make_input_vec(),
            frame_spec: self.stft.make_output_vec(),
            stft_scratch: self.stft.make_scratch_vec(),
            mag: vec![0.0; SPEC_LEN],
        }
    }

    /// Spectrum of `x` zero-padded to the convolution length, into `out` (num_bins values).
    pub fn spectrum(&self, x: &[f32], out: &mut [Complex32], s: &mut DspScratch) -> Result<()> {
        let n = x.len().min(self.conv_len);
        s.time[..n].copy_from_slice(&x[..n]);
        s.time[n..].fill(0.0);
        self.r2c
            .process_with_scratch(&mut s.time, out, &mut s.conv_scratch)
            .map_err(fft_err)
    }

    /// Inverse of `s.acc[ch]` (clobbered) into the first `out.len()` samples of the signal.
    pub fn inverse_into(&self, ch: usize, out: &mut [f32], s: &mut DspScratch) -> Result<()> {
        self.inverse_scaled(ch, out, 1.0, s)
    }

    /// As [`Plans::inverse_into`], with the output multiplied by `gain`.
    pub fn inverse_scaled(
        &self,
        ch: usize,
        out: &mut [f32],
        gain: f32,
        s: &mut DspScratch,
    ) -> Result<()> {
        let acc = &mut s.acc[ch];
        acc[0].im = 0.0;
        if let Some(last) = acc.last_mut() {
            last.im = 0.0;
        }
        self.c2r
            .process_with_scratch(acc, &mut s.time, &mut s.inv_scratch)
            .map_err(fft_err)?;
        let scale = gain / self.conv_len as f32;
        for (o, &v) in out.iter_mut().zip(s.time.iter()) {
            *o = v * scale;
        }
        Ok(())
    }

    /// The spectrogram of every channel of `waves` (`[channels * 16000]` finite samples):
    /// `[channels * SPEC_LEN]`.
    pub fn spectrograms(&self, waves: &[f32], s: &mut DspScratch) -> Result<Vec<f32>> {
        if waves.is_empty() || !waves.len().is_multiple_of(WAVE_LEN) {
            return Err(SimError::audio(
                "waveform",
                format!(
                    "expected [channels, {WAVE_LEN}] samples (1 s at 16 kHz), got {} values",
                    waves.len()
                ),
            ));
        }
        if let Some(i) = waves.iter().position(|v| !v.is_finite()) {
            return Err(SimError::audio(
                "waveform",
                format!("expected finite samples, got {} at {i}", waves[i]),
            ));
        }
        let mut out = vec![0f32; waves.len() / WAVE_LEN * SPEC_LEN];
        for (w, o) in waves.chunks(WAVE_LEN).zip(out.chunks_mut(SPEC_LEN)) {
            self.spectrogram(w, o, s)?;
        }
        Ok(out)
    }

    /// The spectrogram of one ear's 16000-sample waveform into `out` ([`SPEC_LEN`] values).
    pub fn spectrogram(&self, wave: &[f32], out: &mut [f32], s: &mut DspScratch) -> Result<()> {
        if wave.len() != WAVE_LEN || out.len() != SPEC_LEN {
            return Err(SimError::audio(
                "waveform",
                format!("expected {WAVE_LEN} samples, got {}", wave.len()),
            ));
        }
        let half = N_FFT / 2;
        let n = WAVE_LEN;
        // Reflect padding (numpy mode="reflect": the edge sample is not repeated).
        for i in 0..half {
            s.padded[half - 1 - i] = wave[i + 1];
            s.padded[half + n + i] = wave[n - 2 - i];
        }
        s.padded[half..half + n].copy_from_slice(wave);
        // Pool while framing: mag[i][j] sums |X_k(t)| over k in 4i..4i+4, t in 4j..4j+4,
        // gathered per block of frames in `pooled` (contiguous) and stored once per block.
        let mut row = [0f32; N_BINS];
        let mut pooled = [0f32; SPEC_F];
        for t in 0..N_FRAMES {
            let src = &s.padded[t * HOP..t * HOP + N_FFT];
            for ((f, &x), &w) in s.frame.iter_mut().zip(src).zip(&self.window) {
                *f = x * w;
            }
            self.stft
                .process_with_scratch(&mut s.frame, &mut s.frame_spec, &mut s.stft_scratch)
                .map_err(fft_err)?;
            for (m, c) in row.iter_mut().zip(s.frame_spec.iter()) {
                *m = (c.re * c.re + c.im * c.im).sqrt();
            }
            for (p, chunk) in pooled.iter_mut().zip(row.chunks(POOL)) {
                *p += chunk.iter().sum::<f32>();
            }
            if t % POOL == POOL - 1 || t + 1 == N_FRAMES {
                let j = t / POOL;
                for (i, p) in pooled.iter_mut().enumerate() {
                    s.mag[i * SPEC_T + j] = *p;
                    *p = 0.0;
                }
            }
        }
        let norm = 1.0 / (POOL * POOL) as f32;
        for (o, &v) in out.iter_mut().zip(s.mag.iter()) {
            *o = (v * norm).ln_1p();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn fft_len_is_smooth_and_large_enough() {
        assert_eq!(fft_len(23999), 24000);
        assert_eq!(fft_len(512), 512);
        assert_eq!(fft_len(1025), 1080);
    }

    #[test]
    fn fft_convolution_matches_direct_with_dirty_scratch() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let a: Vec<f32> = (0..300).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..77).map(|_| rng.random_range(-1.0..1.0)).collect();
        let p = Plans::new(a.len(), b.len());
        let mut s = p.scratch();
        for v in s.time.iter_mut() {
            *v = 1e9;
        }
        let mut sa = p.r2c.make_output_vec();
        let mut sb = p.r2c.make_output_vec();
        p.spectrum(&a, &mut sa, &mut s).unwrap();
        p.spectrum(&b, &mut sb, &mut s).unwrap();
        for (i, acc) in s.acc[0].iter_mut().enumerate() {
            *acc = sa[i] * sb[i];
        }
        let mut y = vec![0f32; a.len() + b.len() - 1];
        p.inverse_into(0, &mut y, &mut s).unwrap();
        for (n, &yn) in y.iter().enumerate() {
            let want: f32 = (0..b.len())
                .filter(|&k| n >= k && n - k < a.len())
                .map(|k| a[n - k] * b[k])
                .sum();
            assert!((yn - want).abs() < 1e-4, "{n}: {yn} vs {want}");
        }
    }

    #[test]
    fn spectrogram_matches_naive_dft() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let w: Vec<f32> = (0..WAVE_LEN).map(|_| rng.random_range(-0.5..0.5)).collect();
        let p = Plans::new(WAVE_LEN, 10);
        let mut s = p.scratch();
        let mut out = vec![0f32; SPEC_LEN];
        p.spectrogram(&w, &mut out, &mut s).unwrap();
        // Naive: block (i, j) = (0, 25) and (64, 3) from a direct DFT of the reflected frames.
        let padded = |i: i64| -> f64 {
            let n = WAVE_LEN as i64;
            let j = i - 256;
            let j = if j < 0 {
                -j
            } else if j >= n {
                2 * (n - 1) - j
            } else {
                j
            };
            f64::from(w[j as usize])
        };
        let mag = |k: usize, t: usize| -> f64 {
            let (mut re, mut im) = (0.0, 0.0);
            for m in 0..N_FFT {
                let win = if (56..456).contains(&m) {
                    0.5 - 0.5 * (2.0 * std::f64::consts::PI * (m - 56) as f64 / 400.0).cos()
                } else {
                    0.0
                };
                let x = padded((t * HOP + m) as i64) * win;
                let ph = -2.0 * std::f64::consts::PI * (k * m) as f64 / N_FFT as f64;
                re += x * ph.cos();
                im += x * ph.sin();
            }
            (re * re + im * im).sqrt()
        };
        for (i, j) in [(0usize, 25usize), (64, 3), (10, 0)] {
            let mut acc = 0.0;
            for k in 4 * i..(4 * i + 4).min(N_BINS) {
                for t in 4 * j..(4 * j + 4).min(N_FRAMES) {
                    acc += mag(k, t);
                }
            }
            let want = (acc / 16.0).ln_1p();
            let got = f64::from(out[i * SPEC_T + j]);
            assert!((got - want).abs() < 1e-4, "({i},{j}) {got} vs {want}");
        }
        assert_eq!((SPEC_F, SPEC_T), (65, 26));
    }
}
