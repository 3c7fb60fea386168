//! Rendering arrivals and tails into sampled RIRs, omni or binaural.
//!
//! - Each discrete arrival becomes a per-band kernel: a sum of seven band-split, windowed-sinc
//!   filters (they telescope to a band-limited delta, so equal gains give a pure fractional delay),
//!   tabulated at [`PHASES`] sub-sample phases (fractional delays to 1/32 sample).
//! - Binaural: the ears sit at +-90 degrees on a rigid sphere of radius a. Each ear's delay is
//!   Woodworth's: -(a/c) cos(theta) on the lit side, (a/c)(theta - pi/2) in the shadow, theta the
//!   angle between the arrival and the ear axis (ITD 0.66 ms at 90 degrees for a = 8.75 cm). Its
//!   level is the magnitude of Brown & Duda's (1998) head-shadow filter
//!   H(w, theta) = (1 + j alpha w / 2w0) / (1 + j w / 2w0), w0 = c/a,
//!   alpha = (1 + alpha_min/2) + (1 - alpha_min/2) cos(theta / theta_min * pi), alpha_min 0.1,
//!   theta_min 150 degrees, taken at the band centres and applied through the band kernel.
//! - The late tail: per-band noise (independent white noise per band through power-complementary
//!   octave masks, flat over the octave with 1/3-octave crossovers at the edges) shaped by the
//!   square root of the histogram energy per sample, interpolated between bin centres; the two
//!   ears use independent noise, so the diffuse tail is decorrelated between them.

use std::f64::consts::PI;
use std::sync::{Arc, Mutex, OnceLock};

use rand::Rng;
use realfft::RealFftPlanner;
use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};
use crate::scene::{BANDS_HZ, NUM_BANDS};
use crate::util::rng_from;

use super::paths::{Arrival, P3};
use super::raytrace::Histograms;
use super::SPEED_OF_SOUND;

/// Kernel length in taps (odd; the centre tap is [`KERNEL_HALF`]).
pub const KERNEL_LEN: usize = 129;
pub const KERNEL_HALF: usize = KERNEL_LEN / 2;
/// Sub-sample phases of the kernel table.
pub const PHASES: usize = 32;

/// Band kernels: `table[(phase * NUM_BANDS + band) * KERNEL_LEN + tap]`.
#[derive(Clone, Debug)]
pub struct BandKernels {
    table: Vec<f32>,
}

fn band_edges(fs: f64) -> [f64; NUM_BANDS + 1] {
    let mut e = [0.0; NUM_BANDS + 1];
    for b in 1..NUM_BANDS {
        e[b] = (BANDS_HZ[b - 1] * BANDS_HZ[b]).sqrt();
    }
    e[NUM_BANDS] = fs / 2.0;
    e
}

impl BandKernels {
    pub fn new(fs: f64) -> BandKernels {
        let edges = band_edges(fs);
        let mut table = vec![0f32; PHASES * NUM_BANDS * KERNEL_LEN];
        let m = (KERNEL_LEN - 1) as f64;
        for ph in 0..PHASES {
            let frac = ph as f64 / PHASES as f64;
            // Lowpass with cutoff fc (Hz) at tap n, centre KERNEL_HALF + frac.
            let lp = |fc: f64, n: usize| -> f64 {
                let x = n as f64 - KERNEL_HALF as f64 - frac;
                let wc = 2.0 * fc / fs;
                let sinc = if x.abs() < 1e-12 {
                    wc
                } else {
                    (PI * wc * x).sin() / (PI * x)
                };
                let u = (n as f64 - frac) / m;
                let w = if (0.0..=1.0).contains(&u) {
                    0.42 - 0.5 * (2.0 * PI * u).cos() + 0.08 * (4.0 * PI * u).cos()
                } else {
                    0.0
                };
                sinc * w
            };
            for b in 0..NUM_BANDS {
                for n in 0..KERNEL_LEN {
                    let lo = if b == 0 { 0.0 } else { lp(edges[b], n) };
                    let v = lp(edges[b + 1], n) - lo;
                    table[(ph * NUM_BANDS + b) * KERNEL_LEN + n] = v as f32;
                }
            }
        }
        BandKernels { table }
    }

    /// Heap bytes of the table.
    pub fn bytes(&self) -> usize {
        self.table.len() * 4
    }

    /// Adds an arrival of per-band amplitude `gain` at `t` samples into `out`.
    pub fn add(&self, out: &mut [f32], t: f64, gain: &[f64; NUM_BANDS]) {
        if !t.is_finite() || t < -(KERNEL_HALF as f64) {
            return;
        }
        let mut i0 = t.floor();
        let mut ph = ((t - i0) * PHASES as f64).round() as usize;
        if ph == PHASES {
            ph = 0;
            i0 += 1.0;
        }
        let start = i0 as i64 - KERNEL_HALF as i64;
        let mut k = [0f32; KERNEL_LEN];
        for (b, &g) in gain.iter().enumerate() {
            let g = g as f32;
            let row = &self.table[(ph * NUM_BANDS + b) * KERNEL_LEN..][..KERNEL_LEN];
            for (kv, &rv) in k.iter_mut().zip(row) {
                *kv += g * rv;
            }
        }
        let len = out.len() as i64;
        for (n, &kv) in k.iter().enumerate() {
            let i = start + n as i64;
            if i >= 0 && i < len {
                out[i as usize] += kv;
            }
        }
    }
}

/// Direction geometry of an arrival in the agent's frame at `heading` (0 faces +y, left
/// turns positive): cosine of the angle to the left-ear axis.
pub fn cos_to_left_ear(dir: P3, heading: f64) -> f64 {
    let left = [-heading.cos(), -heading.sin()];
    dir[0] * left[0] + dir[1] * left[1]
}

/// Woodworth's delay (seconds, relative to the head centre) of an ear at angle `theta` (radians)
/// from the arrival direction.
pub fn woodworth_delay(theta: f64, head_radius: f64) -> f64 {
    let k = head_radius / SPEED_OF_SOUND;
    if theta < PI / 2.0 {
        -k * theta.cos()
    } else {
        k * (theta - PI / 2.0)
    }
}

/// Magnitude of Brown & Duda's head-shadow filter at frequency `f` (Hz) for incidence angle
/// `theta` (radians from the ear axis).
pub fn head_shadow(f: f64, theta: f64, head_radius: f64) -> f64 {
    let alpha_min = 0.1;
    let theta_min = 150f64.to_radians();
    let alpha = (1.0 + alpha_min / 2.0) + (1.0 - alpha_min / 2.0) * (theta / theta_min * PI).cos();
    let w0 = SPEED_OF_SOUND / head_radius;
    let x = 2.0 * PI * f / (2.0 * w0);
    ((1.0 + (alpha * x).powi(2)) / (1.0 + x * x)).sqrt()
}

/// A measured head (e.g. the MIT KEMAR set, loaded by `savn.hrtf`): per measured direction,
/// each ear's delay re the head centre and its gain per octave band (diffuse-field
/// equalised, so the mean over directions is 1 in every band).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HrtfTable {
    /// Where the table comes from (for people).
    pub name: String,
    /// Directions in the head frame, degrees: [azimuth (0 front, 90 left), elevation (up)].
    pub directions: Vec<[f64; 2]>,
    /// Per direction: [left, right] ear delay re the head centre (seconds).
    pub delays: Vec<[f64; 2]>,
    /// Per direction: [left, right] ear amplitude gain per octave band (125 Hz - 8 kHz).
    pub gains: Vec<[[f64; NUM_BANDS]; 2]>,
}

impl HrtfTable {
    /// Checks sizes and values; errors name `field` (e.g. `audio.hrtf`) and the entry.
    pub fn check(&self, field: &str) -> Result<()> {
        let bad = |f: String, r: String| Err(SimError::config(format!("{field}.{f}"), r));
        let n = self.directions.len();
        if n < 3 {
            return bad(
                "directions".into(),
                format!("expected at least 3 directions, got {n}"),
            );
        }
        for (name, len) in [("delays", self.delays.len()), ("gains", self.gains.len())] {
            if len != n {
                return bad(
                    name.into(),
                    format!("expected one entry per direction ({n}), got {len}"),
                );
            }
        }
        for (i, d) in self.directions.iter().enumerate() {
            if !(d[0].is_finite() && d[1].is_finite() && d[1].abs() <= 90.0) {
                return bad(
                    format!("directions[{i}]"),
                    format!("expected [azimuth, elevation in [-90, 90]] degrees, got {d:?}"),
                );
            }
        }
        for (i, d) in self.delays.iter().enumerate() {
            if !d.iter().all(|v| v.is_finite() && v.abs() < 0.005) {
                return bad(
                    format!("delays[{i}]"),
                    format!("expected delays within 5 ms of the head centre, got {d:?}"),
                );
            }
        }
        for (i, g) in self.gains.iter().enumerate() {
            if !g
                .iter()
                .flatten()
                .all(|v| v.is_finite() && *v >= 0.0 && *v < 100.0)
            {
                return bad(format!("gains[{i}]"), "expected gains in [0, 100)".into());
            }
        }
        Ok(())
    }

    /// Unit vectors of the directions in the head frame [front, left, up].
    fn units(&self) -> Vec<P3> {
        self.directions
            .iter()
            .map(|d| {
                let (az, el) = (d[0].to_radians(), d[1].to_radians());
                [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()]
            })
            .collect()
    }
}

/// The head model of binaural rendering.
#[derive(Clone, Debug)]
pub enum Head {
    /// A rigid sphere of this radius (m): Woodworth delays, Brown & Duda shadow.
    Sphere(f64),
    /// A measured head: delays and gains blended from the three nearest measured directions
    /// (weights 1 / angle), so they change continuously with the direction.
    Measured { table: HrtfTable, units: Vec<P3> },
}

/// Directions closer than this (radians) to a measured one take it alone.
const HRTF_SNAP: f64 = 1e-6;

impl Head {
    pub fn measured(table: HrtfTable) -> Head {
        let units = table.units();
        Head::Measured { table, units }
    }

    /// Delay (s) and band gains of the (left, right) ears for an arrival from world direction
    /// `dir` (unit, receiver to source) for a head facing `heading` (radians).
    pub fn ears(&self, dir: P3, heading: f64) -> [(f64, [f64; NUM_BANDS]); 2] {
        match self {
            Head::Sphere(radius) => {
                let c = cos_to_left_ear(dir, heading).clamp(-1.0, 1.0);
                [c, -c].map(|cos_t| {
                    let theta = cos_t.acos();
                    (
                        woodworth_delay(theta, *radius),
                        std::array::from_fn(|b| head_shadow(BANDS_HZ[b], theta, *radius)),
                    )
                })
            }
            Head::Measured { table, units } => {
                let front = [-heading.sin(), heading.cos()];
                let left = [-heading.cos(), -heading.sin()];
                let v = [
                    dir[0] * front[0] + dir[1] * front[1],
                    dir[0] * left[0] + dir[1] * left[1],
                    dir[2],
                ];
                // The three nearest directions by angle.
                let mut best = [(f64::INFINITY, 0usize); 3];
                for (i, u) in units.iter().enumerate() {
                    let dot = (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]).clamp(-1.0, 1.0);
                    let ang = dot.acos();
                    if ang < best[2].0 {
                        best[2] = (ang, i);
                        best.sort_by(|a, b| a.0.total_cmp(&b.0));
                    }
                }
                let w: [f64; 3] = if best[0].0 < HRTF_SNAP {
                    [1.0, 0.0, 0.0]
                } else {
                    best.map(|(a, _)| 1.0 / a)
                };
                let wsum: f64 = w.iter().sum();
                let ear = |e: usize| {
                    let mut delay = 0.0;
                    let mut g = [0.0; NUM_BANDS];
                    for (&(_, i), &wi) in best.iter().zip(&w) {
                        delay += wi / wsum * table.delays[i][e];
                        for (gb, tb) in g.iter_mut().zip(&table.gains[i][e]) {
                            *gb += wi / wsum * tb;
                        }
                    }
                    (delay, g)
                };
                [ear(0), ear(1)]
            }
        }
    }
}

/// Renders the discrete arrivals. `heading = None` -> one omni channel in `out[0]`; otherwise
/// `out[0]` left and `out[1]` right ear, through `head`.
pub fn render_arrivals(
    k: &BandKernels,
    arrivals: &[Arrival],
    heading: Option<f64>,
    head: &Head,
    fs: f64,
    out: &mut [Vec<f32>],
) {
    for a in arrivals {
        match heading {
            None => k.add(&mut out[0], a.delay * fs, &a.gain),
            Some(h) => {
                for (ear, (delay, shadow)) in head.ears(a.dir, h).into_iter().enumerate() {
                    let g: [f64; NUM_BANDS] = std::array::from_fn(|b| a.gain[b] * shadow[b]);
                    k.add(&mut out[ear], (a.delay + delay) * fs, &g);
                }
            }
        }
    }
}

/// Half-width (octaves) of the crossover between adjacent tail bands at their common edge.
pub const TAIL_CROSSOVER: f64 = 1.0 / 6.0;

/// Octave-band noises whose variances sum to 1 (independent per band and ear).
#[derive(Clone, Debug)]
pub struct TailNoise {
    pub len: usize,
    /// `data[(ear * NUM_BANDS + band) * len + n]`.
    data: Vec<f32>,
}

impl TailNoise {
    pub fn new(len: usize, fs: f64, seed: u64) -> Result<TailNoise> {
        let len = len.max(2) & !1;
        let mut planner = RealFftPlanner::<f64>::new();
        let fwd = planner.plan_fft_forward(len);
        let inv = planner.plan_fft_inverse(len);
        let mut data = vec![0f32; 2 * NUM_BANDS * len];
        // Band b spans the octave between the edges (geometric means of adjacent centres);
        // neighbours cross over power-complementarily within +-TAIL_CROSSOVER octave of each
        // edge, so a band's decay stays in its own octave.
        let log_edges: Vec<f64> = (1..NUM_BANDS)
            .map(|b| 0.5 * (BANDS_HZ[b - 1].log2() + BANDS_HZ[b].log2()))
            .collect();
        let w = TAIL_CROSSOVER;
        // Share of the band above edge k at log-frequency lf (0 below, 1 above the crossover).
        let above = |k: usize, lf: f64| -> f64 {
            let s = ((lf - (log_edges[k] - w)) / (2.0 * w)).clamp(0.0, 1.0);
            (0.5 * PI * s).sin()
        };
        let below = |k: usize, lf: f64| -> f64 {
            let s = ((lf - (log_edges[k] - w)) / (2.0 * w)).clamp(0.0, 1.0);
            (0.5 * PI * s).cos()
        };
        let mask = |b: usize, f: f64| -> f64 {
            let lf = f.max(1e-3).log2();
            let lo = if b == 0 { 1.0 } else { above(b - 1, lf) };
            let hi = if b + 1 == NUM_BANDS {
                1.0
            } else {
                below(b, lf)
            };
            lo * hi
        };
        let err = |e: realfft::FftError| SimError::Internal(format!("tail noise FFT: {e}"));
        for ear in 0..2 {
            for b in 0..NUM_BANDS {
                // Independent unit white noise per ear and band, so bands add in energy.
                let mut rng = rng_from(&[seed, 0x7A11, ear as u64, b as u64]);
                let mut x = fwd.make_input_vec();
                for v in x.iter_mut() {
                    // Box-Muller normal deviate.
                    let u1: f64 = rng.random_range(1e-12..1.0);
                    let u2: f64 = rng.random();
                    *v = (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos();
                }
                let var = x.iter().map(|v| v * v).sum::<f64>() / len as f64;
                let mean = x.iter().sum::<f64>() / len as f64;
                let sd = (var - mean * mean).max(1e-30).sqrt();
                for v in x.iter_mut() {
                    *v = (*v - mean) / sd;
                }
                let mut s = fwd.make_output_vec();
                fwd.process(&mut x, &mut s).map_err(err)?;
                for (i, c) in s.iter_mut().enumerate() {
                    *c *= mask(b, i as f64 * fs / len as f64);
                }
                s[0].im = 0.0;
                if let Some(last) = s.last_mut() {
                    last.im = 0.0;
                }
                let mut y = inv.make_output_vec();
                inv.process(&mut s, &mut y).map_err(err)?;
                // Power-complementary masks: the bands' variances are their shares of the
                // spectrum and sum to 1 (equal band energies E give a white tail of energy E).
                let norm = 1.0 / len as f64;
                let dst = &mut data[(ear * NUM_BANDS + b) * len..][..len];
                for (d, v) in dst.iter_mut().zip(&y) {
                    *d = (v * norm) as f32;
                }
            }
        }
        Ok(TailNoise { len, data })
    }

    /// Heap bytes of the noise.
    pub fn bytes(&self) -> usize {
        self.data.len() * 4
    }

    fn band(&self, ear: usize, b: usize) -> &[f32] {
        &self.data[(ear * NUM_BANDS + b) * self.len..][..self.len]
    }

    /// Adds the tail of one receiver's histogram (`hist`: bins x bands) to `out` using the
    /// noise of `ear`, read from `offset` (wrapping).
    pub fn add_tail(
        &self,
        hist: &[f32],
        h: &Histograms,
        fs: f64,
        ear: usize,
        offset: usize,
        out: &mut [f32],
    ) {
        self.add_tails(hist, h, fs, &[ear], offset, &mut [out]);
    }

    /// As [`TailNoise::add_tail`] for several ears at once: `outs[k]` gets the tail with the
    /// noise of `ears[k]` (the envelope is computed once for all of them).
    pub fn add_tails(
        &self,
        hist: &[f32],
        h: &Histograms,
        fs: f64,
        ears: &[usize],
        offset: usize,
        outs: &mut [&mut [f32]],
    ) {
        let spb = h.bin_s * fs;
        let bins = h.bins;
        if bins == 0 || outs.is_empty() {
            return;
        }
        let len = outs.iter().map(|o| o.len()).max().unwrap_or(0);
        // Amplitude envelope per bin centre.
        let amp: Vec<f64> = hist
            .iter()
            .map(|&e| (f64::from(e).max(0.0) / spb).sqrt())
            .collect();
        let mut env = vec![0f32; len];
        for b in 0..NUM_BANDS {
            if (0..bins).all(|i| amp[i * NUM_BANDS + b] == 0.0) {
                continue;
            }
            band_envelope(&amp, b, bins, spb, &mut env);
            for (&ear, o) in ears.iter().zip(outs.iter_mut()) {
                let noise = self.band(ear, b);
                let n0 = offset % self.len;
                let first = (self.len - n0).min(o.len());
                let (head, tail) = o.split_at_mut(first);
                for ((o, &e), &v) in head.iter_mut().zip(&env).zip(&noise[n0..]) {
                    *o += e * v;
                }
                // Wrapped part (only when the offset runs past the end of the noise).
                for (k, o) in tail.iter_mut().enumerate() {
                    *o += env[first + k] * noise[k % self.len];
                }
            }
        }
    }
}

/// Amplitude of band `b` at bin centre `j` of `amp` (bins x bands): the first bin's before
/// the first centre, zero past the last.
fn bin_amplitude(amp: &[f64], b: usize, bins: usize, j: i64) -> f64 {
    if j < 0 {
        amp[b]
    } else if j as usize >= bins {
        0.0
    } else {
        amp[j as usize * NUM_BANDS + b]
    }
}

/// The amplitude envelope of band `b` of `amp` (bins x bands, per bin centre) at every sample
/// of `env`: linear between bin centres (centre of bin i at sample (i + 0.5) spb), held before
/// the first centre, ramping to zero over the half bin past the last. Computed per segment
/// between two centres (a start value and a step), in f32 like the samples it scales.
fn band_envelope(amp: &[f64], b: usize, bins: usize, spb: f64, env: &mut [f32]) {
    let at = |j: i64| bin_amplitude(amp, b, bins, j);
    let len = env.len();
    let mut n = 0usize;
    let mut i = -1i64;
    while n < len {
        // Segment i: samples with x = n / spb - 0.5 in [i, i + 1).
        let end = (((i + 1) as f64 + 0.5) * spb).ceil().max(0.0) as usize;
        let end = end.min(len);
        let (a0, a1) = (at(i), at(i + 1));
        if n < end {
            let slope = ((a1 - a0) / spb) as f32;
            let x0 = n as f64 / spb - 0.5 - i as f64;
            let start = (a0 + (a1 - a0) * x0) as f32;
            for (k, e) in env[n..end].iter_mut().enumerate() {
                *e = start + slope * k as f32;
            }
            n = end;
        }
        i += 1;
        if i as usize > bins + 1 && n < len {
            env[n..].fill(0.0);
            break;
        }
    }
}

/// Raised-cosine fade over the last `frac` of the signal.
pub fn fade_out(x: &mut [f32], frac: f64) {
    let n = x.len();
    let w = fade_window(n, frac);
    for (v, &g) in x[n - w.len()..].iter_mut().zip(w.iter()) {
        *v *= g;
    }
}

type Fades = Mutex<Vec<((usize, u64), Arc<[f32]>)>>;
static FADES: OnceLock<Fades> = OnceLock::new();

/// The gains of [`fade_out`] for a signal of `n` samples, tabulated once per (n, frac).
fn fade_window(n: usize, frac: f64) -> Arc<[f32]> {
    let key = (n, frac.to_bits());
    let reg = FADES.get_or_init(|| Mutex::new(Vec::new()));
    let mut reg = reg.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, w)) = reg.iter().find(|(k, _)| *k == key) {
        return w.clone();
    }
    let m = ((n as f64 * frac) as usize).max(1).min(n);
    let w: Arc<[f32]> = (0..m)
        .map(|i| {
            let u = (i as f64 + 1.0) / m as f64;
            (0.5 * (1.0 + (PI * u).cos())) as f32
        })
        .collect();
    if reg.len() >= 8 {
        reg.remove(0);
    }
    reg.push((key, w.clone()));
    w
}

#[cfg(test)]
mod tests {

    /// The segment-wise envelope equals linear interpolation between bin centres sample by
    /// sample (held before the first centre, zero half a bin past the last), for bins of a
    /// non-integer number of samples too.
    #[test]
    fn band_envelope_interpolates_between_bin_centres() {
        for spb in [128.0, 100.3, 7.5] {
            let bins = 9;
            let amp: Vec<f64> = (0..bins * NUM_BANDS)
                .map(|k| ((k * 7919) % 97) as f64 / 10.0)
                .collect();
            let len = (bins as f64 * spb) as usize + 40;
            let mut env = vec![f32::NAN; len];
            for b in [0, 3, NUM_BANDS - 1] {
                band_envelope(&amp, b, bins, spb, &mut env);
                for (n, &e) in env.iter().enumerate() {
                    let x = n as f64 / spb - 0.5;
                    let i = x.floor();
                    let at = |j: f64| bin_amplitude(&amp, b, bins, j as i64);
                    let want = at(i) * (1.0 - (x - i)) + at(i + 1.0) * (x - i);
                    assert!(
                        (f64::from(e) - want).abs() <= 1e-5 * (1.0 + want.abs()),
                        "spb {spb} band {b} sample {n}: {e} vs {want}"
                    );
                }
            }
        }
    }
    use super::*;

    #[test]
    fn kernels_telescope_to_a_fractional_delay() {
        let k = BandKernels::new(16000.0);
        let mut out = vec![0f32; 400];
        k.add(&mut out, 200.25, &[1.0; NUM_BANDS]);
        // Peak at 200, the next sample carries the fraction; energy ~ 1.
        let peak = out
            .iter()
            .enumerate()
            .fold((0, 0f32), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
        assert_eq!(peak.0, 200);
        assert!(out[201] > out[199]);
        let e: f32 = out.iter().map(|v| v * v).sum();
        assert!((e - 1.0).abs() < 0.1, "{e}");
        // Integer delay: (almost) a delta.
        let mut d = vec![0f32; 400];
        k.add(&mut d, 100.0, &[0.5; NUM_BANDS]);
        assert!((d[100] - 0.5).abs() < 1e-3 && d[99].abs() < 1e-3);
    }

    /// A table sampling the sphere itself every `step` degrees (azimuth and elevation).
    fn sphere_table(step: f64) -> HrtfTable {
        let sphere = Head::Sphere(0.0875);
        let mut t = HrtfTable {
            name: "sphere".into(),
            directions: vec![],
            delays: vec![],
            gains: vec![],
        };
        let mut el = -90.0;
        while el <= 90.0 {
            let mut az = 0.0;
            while az < 360.0 {
                let (a, e) = (f64::to_radians(az), f64::to_radians(el));
                // Head frame [front, left, up] -> world at heading 0 (front +y, left -x).
                let dir = [-e.cos() * a.sin(), e.cos() * a.cos(), e.sin()];
                let ears = sphere.ears(dir, 0.0);
                t.directions.push([az, el]);
                t.delays.push([ears[0].0, ears[1].0]);
                t.gains.push([ears[0].1, ears[1].1]);
                az += step;
            }
            el += step;
        }
        t
    }

    #[test]
    fn a_measured_head_reproduces_the_head_it_measured() {
        // A table of the sphere every 5 degrees, looked up anywhere (any heading): delays
        // within 10 us and band gains within 1.5 dB of the sphere's own (the blend of the three
        // nearest directions is continuous, its error that of interpolating over 5 degrees).
        let table = sphere_table(5.0);
        assert!(table.check("audio.hrtf").is_ok());
        let (sphere, measured) = (Head::Sphere(0.0875), Head::measured(table));
        let mut rng = rng_from(&[11]);
        for _ in 0..500 {
            let z: f64 = rng.random_range(-1.0..1.0);
            let phi: f64 = rng.random_range(0.0..2.0 * PI);
            let r = (1.0 - z * z).sqrt();
            let dir = [r * phi.cos(), r * phi.sin(), z];
            let h: f64 = rng.random_range(0.0..2.0 * PI);
            let (a, b) = (sphere.ears(dir, h), measured.ears(dir, h));
            for ear in 0..2 {
                assert!(
                    (a[ear].0 - b[ear].0).abs() < 10e-6,
                    "{dir:?} {h}: {a:?} {b:?}"
                );
                for band in 0..NUM_BANDS {
                    let db = 20.0 * (b[ear].1[band] / a[ear].1[band]).log10();
                    assert!(db.abs() < 1.5, "{dir:?} {h} band {band}: {db} dB");
                }
            }
        }
    }

    #[test]
    fn a_bad_table_names_its_field() {
        let mut t = sphere_table(30.0);
        t.delays.pop();
        let e = t.check("audio.hrtf").unwrap_err().to_string();
        assert!(e.contains("audio.hrtf.delays"), "{e}");
        let mut t = sphere_table(30.0);
        t.gains[3][1][2] = f64::NAN;
        let e = t.check("audio.hrtf").unwrap_err().to_string();
        assert!(e.contains("audio.hrtf.gains[3]"), "{e}");
    }

    #[test]
    fn woodworth_and_head_shadow() {
        let a = 0.0875;
        let itd = woodworth_delay(PI, a) - woodworth_delay(0.0, a);
        assert!((itd - a / SPEED_OF_SOUND * (1.0 + PI / 2.0)).abs() < 1e-12);
        assert!(itd > 0.6e-3 && itd < 0.7e-3);
        assert!(head_shadow(4000.0, 0.0, a) > 1.5);
        assert!(head_shadow(4000.0, PI * 0.83, a) < 0.4);
        assert!(head_shadow(8000.0, PI * 0.83, a) < 0.2);
        assert!((head_shadow(125.0, PI, a) - 1.0).abs() < 0.1);
        // Facing +y, a source at -x (the left) is on the left ear's axis.
        assert!((cos_to_left_ear([-1.0, 0.0, 0.0], 0.0) - 1.0).abs() < 1e-12);
        // Turned to face -x, that source is straight ahead.
        assert!(cos_to_left_ear([-1.0, 0.0, 0.0], PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn tail_noise_bands_stay_in_their_octave() {
        // The share of each band's energy outside its octave (between the geometric means of
        // adjacent centres): the 1/3-octave crossovers leave about 6 %; masks spanning from
        // one centre to the next (the old design) leave about 19 % outside.
        let fs = 16000.0;
        let n = TailNoise::new(16000, fs, 5).unwrap();
        let edges = band_edges(fs);
        let mut planner = RealFftPlanner::<f64>::new();
        let fwd = planner.plan_fft_forward(n.len);
        for b in 1..NUM_BANDS - 1 {
            let mut x: Vec<f64> = n.band(0, b).iter().map(|&v| f64::from(v)).collect();
            let mut spec = fwd.make_output_vec();
            fwd.process(&mut x, &mut spec).unwrap();
            let (mut inside, mut total) = (0.0, 0.0);
            for (i, c) in spec.iter().enumerate() {
                let f = i as f64 * fs / n.len as f64;
                let e = c.norm_sqr();
                total += e;
                if f >= edges[b] && f <= edges[b + 1] {
                    inside += e;
                }
            }
            let outside = 1.0 - inside / total;
            assert!(
                outside < 0.12,
                "band {b}: {outside:.3} of its energy outside its octave"
            );
        }
    }

    #[test]
    fn tail_noise_bands_split_unit_white_noise_and_ears_decorrelated() {
        let n = TailNoise::new(16000, 16000.0, 3).unwrap();
        let var = |x: &[f32]| x.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>() / x.len() as f64;
        let v: Vec<f64> = (0..NUM_BANDS).map(|b| var(n.band(0, b))).collect();
        // Shares grow with the octaves' bandwidth; the top band (above 8 kHz / sqrt 2 ...) is wide.
        assert!(v[0] < v[3] && v[3] < v[5], "{v:?}");
        let sum: Vec<f32> = (0..n.len)
            .map(|i| (0..NUM_BANDS).map(|b| n.band(0, b)[i]).sum())
            .collect();
        let total: f64 = v.iter().sum();
        assert!((total - 1.0).abs() < 0.02, "{total}");
        assert!((var(&sum) - 1.0).abs() < 0.05, "{}", var(&sum));
        let (l, r) = (n.band(0, 5), n.band(1, 5));
        let c: f64 = l
            .iter()
            .zip(r)
            .map(|(&a, &b)| f64::from(a * b))
            .sum::<f64>()
            / l.len() as f64;
        assert!(c.abs() < 0.1 * v[5], "{c}");
    }
}
