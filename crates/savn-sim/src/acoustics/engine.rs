//! The RIR service: per-scene geometry, per-source traces (image tree, diffraction paths and
//! ray-traced histograms to every receiver node at once), per-pair arrival lists and per-pose
//! binaural RIR spectra, all under one LRU byte budget; and the per-step mixing of sources.

use std::sync::{Arc, Mutex, OnceLock, Weak};

use realfft::num_complex::Complex32;

use crate::dsp::{DspScratch, Plans, WAVE_LEN};
use crate::episode::Source;
use crate::error::{Result, SimError};
use crate::nav::heading_angle;
use crate::scene::{Scene, NUM_BANDS};
use crate::sensors::{ClipBank, Resources, SceneEntry};
use crate::util::splitmix;

use super::binaural::{fade_out, render_arrivals, BandKernels, TailNoise};
use super::cache::{CacheStats, LruCache};
use super::ism::{wall_visibility, ImageTree};
use super::paths::{direct_arrivals, Arrival, EdgePaths, Geometry, P3};
use super::raytrace::{trace, Histograms, TraceParams};
use super::{AudioConfig, SPEED_OF_SOUND};

/// Acoustic view of one scene.
#[derive(Debug)]
pub struct SceneAcoustics {
    pub geom: Geometry,
    pub vis: Vec<bool>,
    /// Receiver points: nav nodes at ear height (index = node id).
    pub receivers: Vec<P3>,
}

impl SceneAcoustics {
    pub fn new(scene: &Scene, receivers: Vec<P3>) -> SceneAcoustics {
        let geom = Geometry::new(scene);
        let vis = wall_visibility(&geom);
        SceneAcoustics {
            geom,
            vis,
            receivers,
        }
    }
}

/// Everything that depends only on (scene, source position).
#[derive(Debug)]
pub struct SourceTrace {
    pub tree: ImageTree,
    pub edges: EdgePaths,
    pub hist: Histograms,
}

impl SourceTrace {
    pub fn new(sa: &SceneAcoustics, cfg: &AudioConfig, source: P3) -> SourceTrace {
        let max_dist = SPEED_OF_SOUND * cfg.rir_seconds;
        let tree = ImageTree::new(&sa.geom, &sa.vis, source, cfg.ism_order, max_dist);
        let edges = EdgePaths::new(&sa.geom, source, cfg.ear_height);
        let hist = trace(
            &sa.geom,
            source,
            &sa.receivers,
            &TraceParams {
                rays: cfg.rays,
                radius: cfg.receiver_radius,
                bin_s: cfg.hist_bin,
                max_time: cfg.rir_seconds,
                record_from: cfg.ism_order + 1,
                seed: cfg.seed,
            },
        );
        SourceTrace { tree, edges, hist }
    }

    fn bytes(&self) -> u64 {
        (self.hist.bytes()
            + self.tree.images.len() * std::mem::size_of::<super::ism::Image>()
            + self.edges.dist.len() * 16
            + 256) as u64
    }

    /// All discrete arrivals (direct / transmitted / diffracted, then specular) at `receiver`.
    pub fn arrivals(&self, sa: &SceneAcoustics, receiver: P3) -> Vec<Arrival> {
        let mut out = Vec::new();
        direct_arrivals(&sa.geom, &self.edges, receiver, &mut out);
        self.tree.arrivals(&sa.geom, receiver, &mut out);
        out
    }
}

/// The late tail of one RIR before the fade: `channels` channels (1 omni, 2 binaural: the
/// noise of each ear), heading-independent, so the engine keeps it per (source, receiver).
pub fn render_tail(
    cfg: &AudioConfig,
    noise: &TailNoise,
    hist: &Histograms,
    receiver: usize,
    channels: usize,
    noise_offset: usize,
) -> Vec<Vec<f32>> {
    let fs = f64::from(cfg.sample_rate);
    let mut out = vec![vec![0f32; cfg.rir_len()]; channels];
    let ears: Vec<usize> = (0..channels).collect();
    let mut outs: Vec<&mut [f32]> = out.iter_mut().map(|o| o.as_mut_slice()).collect();
    noise.add_tails(
        hist.receiver(receiver),
        hist,
        fs,
        &ears,
        noise_offset,
        &mut outs,
    );
    out
}

/// One RIR from its discrete arrivals and its tail (from [`render_tail`] with one channel per
/// output channel): `heading = None` -> omni (one channel), else binaural (left, right).
pub fn render_rir_with_tail(
    cfg: &AudioConfig,
    kernels: &BandKernels,
    arrivals: &[Arrival],
    tail: &[Vec<f32>],
    heading: Option<f64>,
) -> Vec<Vec<f32>> {
    let fs = f64::from(cfg.sample_rate);
    let mut out = tail.to_vec();
    render_arrivals(kernels, arrivals, heading, cfg.head_radius, fs, &mut out);
    for o in out.iter_mut() {
        fade_out(o, 0.1);
    }
    out
}

/// Renders one RIR: `heading = None` -> omni (one channel), else binaural (left, right).
#[allow(clippy::too_many_arguments)]
pub fn render_rir(
    cfg: &AudioConfig,
    kernels: &BandKernels,
    noise: &TailNoise,
    arrivals: &[Arrival],
    hist: &Histograms,
    receiver: usize,
    heading: Option<f64>,
    noise_offset: usize,
) -> Vec<Vec<f32>> {
    let ch = if heading.is_some() { 2 } else { 1 };
    let tail = render_tail(cfg, noise, hist, receiver, ch, noise_offset);
    render_rir_with_tail(cfg, kernels, arrivals, &tail, heading)
}

type Tables = (Arc<BandKernels>, Arc<TailNoise>);
type TableKey = (u32, usize, u64);
static TABLES: OnceLock<Mutex<Vec<(TableKey, Tables)>>> = OnceLock::new();

/// Band kernels and tail noise for a config, built once per (rate, RIR length, seed) in the
/// process (they are pure functions of those).
fn shared_tables(cfg: &AudioConfig) -> Result<Tables> {
    let key = (cfg.sample_rate, cfg.rir_len(), cfg.seed);
    let reg = TABLES.get_or_init(|| Mutex::new(Vec::new()));
    let mut reg = reg.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, t)) = reg.iter().find(|(k, _)| *k == key) {
        return Ok(t.clone());
    }
    let fs = f64::from(cfg.sample_rate);
    let t = (
        Arc::new(BandKernels::new(fs)),
        Arc::new(TailNoise::new(2 * cfg.rir_len(), fs, cfg.seed)?),
    );
    if reg.len() >= 8 {
        reg.remove(0);
    }
    reg.push((key, t.clone()));
    Ok(t)
}

fn pair_offset(source: P3, receiver: P3, span: usize) -> usize {
    let mut h = 0x1234_5678u64;
    for v in source.iter().chain(receiver.iter()) {
        h = splitmix(h ^ v.to_bits());
    }
    (h % span.max(1) as u64) as usize
}

/// A one-off RIR between two points (no cache): what `savn.acoustics.rir` computes.
pub fn rir_points(
    scene: &Scene,
    cfg: &AudioConfig,
    source: P3,
    receiver: P3,
    heading: Option<f64>,
) -> Result<Vec<Vec<f32>>> {
    cfg.check()?;
    let sa = SceneAcoustics::new(scene, vec![receiver]);
    for (name, p) in [("source_xyz", source), ("receiver_xyz", receiver)] {
        if !sa.geom.contains(p) {
            return Err(SimError::argument(
                name,
                format!(
                    "expected a point inside a room, above the floor and below the ceiling, got {p:?}"
                ),
            ));
        }
    }
    let (kernels, noise) = shared_tables(cfg)?;
    let tr = SourceTrace::new(&sa, cfg, source);
    let arr = tr.arrivals(&sa, receiver);
    Ok(render_rir(
        cfg,
        &kernels,
        &noise,
        &arr,
        &tr.hist,
        0,
        heading,
        pair_offset(source, receiver, noise.len - cfg.rir_len()),
    ))
}

/// Energy (sum of squared omni RIR samples, band average) at every node of `entry` for a
/// source at `source`, from one trace: the audio-field map.
pub fn energy_field(entry: &SceneEntry, cfg: &AudioConfig, source: P3) -> Result<Vec<f64>> {
    cfg.check()?;
    let receivers = node_receivers(entry, cfg);
    let sa = SceneAcoustics::new(&entry.scene, receivers);
    if !sa.geom.contains(source) {
        return Err(SimError::argument(
            "source",
            format!("expected a point inside a room, got {source:?}"),
        ));
    }
    let tr = SourceTrace::new(&sa, cfg, source);
    Ok(sa
        .receivers
        .iter()
        .enumerate()
        .map(|(i, &r)| {
            let disc: f64 = tr
                .arrivals(&sa, r)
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
            disc + tail
        })
        .collect())
}

fn node_receivers(entry: &SceneEntry, cfg: &AudioConfig) -> Vec<P3> {
    entry
        .graph
        .positions()
        .iter()
        .map(|p| [p[0], p[1], cfg.ear_height])
        .collect()
}

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
enum Key {
    Trace {
        scene: usize,
        src: [u64; 3],
    },
    Arrivals {
        scene: usize,
        src: [u64; 3],
        rcv: u32,
    },
    Spectrum {
        scene: usize,
        src: [u64; 3],
        rcv: u32,
        heading: u8,
    },
    Clip(u32),
}

/// What the engine keeps per (source, receiver): everything of a RIR but the heading.
struct Pair {
    arrivals: Vec<Arrival>,
    /// The tail before the fade, one channel per output channel.
    tail: Vec<Vec<f32>>,
}

enum Value {
    Trace(SourceTrace),
    Arrivals(Pair),
    Spectrum(Vec<Complex32>),
}

/// Which sources a step's audio contains.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mixture {
    /// The mean over all sources of the episode.
    All,
    /// The target source alone.
    Target,
}

/// A request for one node-to-node RIR.
#[derive(Clone, Copy, Debug)]
pub struct RirRequest {
    pub scene: usize,
    pub source: P3,
    pub receiver_node: u32,
    pub heading: u8,
}

/// The acoustic engine of a batch: shared (Arc) by its audio sensors and all workers.
pub struct Engine {
    pub cfg: AudioConfig,
    kernels: Arc<BandKernels>,
    noise: Arc<TailNoise>,
    pub plans: Plans,
    scenes: Vec<OnceLock<SceneAcoustics>>,
    cache: LruCache<Key, Value>,
    bank: Arc<ClipBank>,
    keep_alive: Vec<Arc<SceneEntry>>,
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Engine {{ scenes: {}, cache: {:?} }}",
            self.scenes.len(),
            self.cache.stats()
        )
    }
}

type Registry = Mutex<Vec<(Vec<usize>, String, Weak<Engine>)>>;
static ENGINES: OnceLock<Registry> = OnceLock::new();

impl Engine {
    /// An engine for `num_scenes` scenes and the clip bank `bank` (clips of 1 s at 16 kHz).
    pub fn new(cfg: &AudioConfig, num_scenes: usize, bank: Arc<ClipBank>) -> Result<Engine> {
        cfg.check()?;
        if bank.num_clips() > 0 {
            bank.validate()?;
            if bank.clip_len != WAVE_LEN {
                return Err(SimError::audio(
                    "clip_len",
                    format!(
                        "expected clips of {WAVE_LEN} samples (1 s at 16 kHz), got {}",
                        bank.clip_len
                    ),
                ));
            }
            if bank.sample_rate != cfg.sample_rate {
                return Err(SimError::audio(
                    "sample_rate",
                    format!(
                        "expected clips at {} Hz, got {}",
                        cfg.sample_rate, bank.sample_rate
                    ),
                ));
            }
        }
        let (kernels, noise) = shared_tables(cfg)?;
        Ok(Engine {
            cfg: cfg.clone(),
            kernels,
            noise,
            plans: Plans::new(WAVE_LEN, cfg.rir_len()),
            scenes: (0..num_scenes).map(|_| OnceLock::new()).collect(),
            cache: LruCache::new(cfg.cache_bytes),
            bank,
            keep_alive: Vec::new(),
        })
    }

    /// The engine shared by all sensors built over the same resources (the same scene and
    /// bank allocations) and audio config. The engine keeps those scenes alive, so their
    /// addresses identify them for as long as it exists.
    pub fn shared(cfg: &AudioConfig, res: &Resources) -> Result<Arc<Engine>> {
        let mut key: Vec<usize> = res.scenes.iter().map(|s| Arc::as_ptr(s) as usize).collect();
        key.push(Arc::as_ptr(&res.bank) as usize);
        let cfg_key = format!("{cfg:?}");
        let reg = ENGINES.get_or_init(|| Mutex::new(Vec::new()));
        let mut reg = reg.lock().unwrap_or_else(|e| e.into_inner());
        reg.retain(|(_, _, w)| w.strong_count() > 0);
        for (k, c, w) in reg.iter() {
            if *k == key && *c == cfg_key {
                if let Some(e) = w.upgrade() {
                    return Ok(e);
                }
            }
        }
        let mut e = Engine::new(cfg, res.scenes.len(), res.bank.clone())?;
        e.keep_alive = res.scenes.clone();
        let e = Arc::new(e);
        reg.push((key, cfg_key, Arc::downgrade(&e)));
        Ok(e)
    }

    pub fn cache_stats(&self) -> CacheStats {
        self.cache.stats()
    }

    fn scene(&self, idx: usize, entry: &SceneEntry) -> Result<&SceneAcoustics> {
        let slot = self.scenes.get(idx).ok_or_else(|| {
            SimError::argument(
                "scene",
                format!("expected a scene index < {}, got {idx}", self.scenes.len()),
            )
        })?;
        Ok(
            slot.get_or_init(|| {
                SceneAcoustics::new(&entry.scene, node_receivers(entry, &self.cfg))
            }),
        )
    }

    fn trace(
        &self,
        idx: usize,
        entry: &SceneEntry,
        src: P3,
    ) -> Result<(Arc<Value>, &SceneAcoustics)> {
        let sa = self.scene(idx, entry)?;
        if !sa.geom.contains(src) {
            return Err(SimError::argument(
                "source",
                format!(
                    "expected a source inside a room of scene {}, got {src:?}",
                    entry.scene.id
                ),
            ));
        }
        let key = Key::Trace {
            scene: idx,
            src: bits(src),
        };
        let v = self.cache.get_or_try_insert::<SimError>(&key, || {
            let t = SourceTrace::new(sa, &self.cfg, src);
            let b = t.bytes();
            Ok((Value::Trace(t), b))
        })?;
        Ok((v, sa))
    }

    /// Arrivals and tail from `src` to node `rcv`.
    fn arrivals(&self, idx: usize, entry: &SceneEntry, src: P3, rcv: u32) -> Result<Arc<Value>> {
        entry.graph.check_node(rcv, "receiver_node")?;
        let key = Key::Arrivals {
            scene: idx,
            src: bits(src),
            rcv,
        };
        self.cache.get_or_try_insert::<SimError>(&key, || {
            let (t, sa) = self.trace(idx, entry, src)?;
            let Value::Trace(t) = &*t else {
                return Err(SimError::Internal(
                    "cache: trace key holds another value".into(),
                ));
            };
            let r = sa.receivers[rcv as usize];
            let arrivals = t.arrivals(sa, r);
            let ch = if self.cfg.binaural { 2 } else { 1 };
            let tail = render_tail(
                &self.cfg,
                &self.noise,
                &t.hist,
                rcv as usize,
                ch,
                pair_offset(src, r, self.noise.len - self.cfg.rir_len()),
            );
            let b = (arrivals.len() * std::mem::size_of::<Arrival>()
                + tail.iter().map(|c| c.len() * 4).sum::<usize>()
                + 64) as u64;
            Ok((Value::Arrivals(Pair { arrivals, tail }), b))
        })
    }

    /// The time-domain RIR for a request (omni when `binaural` is false in the config).
    pub fn rir(&self, entry: &SceneEntry, req: &RirRequest) -> Result<Vec<Vec<f32>>> {
        let pair = self.arrivals(req.scene, entry, req.source, req.receiver_node)?;
        let Value::Arrivals(pair) = &*pair else {
            return Err(SimError::Internal("cache: unexpected value kind".into()));
        };
        let heading = self.cfg.binaural.then(|| heading_angle(req.heading));
        let mut out = render_rir_with_tail(
            &self.cfg,
            &self.kernels,
            &pair.arrivals,
            &pair.tail,
            heading,
        );
        if out.len() == 1 {
            out.push(out[0].clone());
        }
        Ok(out)
    }

    /// The cached spectrum (left bins then right bins) of a request's binaural RIR.
    fn spectrum(
        &self,
        entry: &SceneEntry,
        req: &RirRequest,
        s: &mut DspScratch,
    ) -> Result<Arc<Value>> {
        let key = Key::Spectrum {
            scene: req.scene,
            src: bits(req.source),
            rcv: req.receiver_node,
            heading: req.heading % 4,
        };
        self.cache.get_or_try_insert::<SimError>(&key, || {
            let rir = self.rir(entry, req)?;
            let nb = self.plans.num_bins();
            let mut spec = vec![Complex32::new(0.0, 0.0); 2 * nb];
            for (ear, r) in rir.iter().enumerate() {
                self.plans
                    .spectrum(r, &mut spec[ear * nb..(ear + 1) * nb], s)?;
            }
            let b = (spec.len() * 8) as u64;
            Ok((Value::Spectrum(spec), b))
        })
    }

    fn clip_spectrum(&self, clip: u32, s: &mut DspScratch) -> Result<Arc<Value>> {
        if clip as usize >= self.bank.num_clips() {
            return Err(SimError::argument(
                "clip_id",
                format!("expected a clip id < {}, got {clip}", self.bank.num_clips()),
            ));
        }
        self.cache
            .get_or_try_insert::<SimError>(&Key::Clip(clip), || {
                let mut spec = vec![Complex32::new(0.0, 0.0); self.plans.num_bins()];
                self.plans.spectrum(self.bank.clip(clip), &mut spec, s)?;
                let b = (spec.len() * 8) as u64;
                Ok((Value::Spectrum(spec), b))
            })
    }

    /// One step's binaural waveform [left 16000, right 16000] into `wave`: the mean over the
    /// chosen sources of clip (*) binaural RIR, first second kept.
    #[allow(clippy::too_many_arguments)]
    pub fn step_waveform(
        &self,
        scene: usize,
        entry: &SceneEntry,
        sources: &[Source],
        target: usize,
        receiver_node: u32,
        heading: u8,
        mixture: Mixture,
        s: &mut DspScratch,
        wave: &mut [f32],
    ) -> Result<()> {
        if wave.len() != 2 * WAVE_LEN {
            return Err(SimError::Internal("step waveform buffer size".into()));
        }
        let chosen: &[Source] = match mixture {
            Mixture::All => sources,
            Mixture::Target => sources.get(target..target + 1).ok_or_else(|| {
                SimError::argument(
                    "target",
                    format!("expected a source index < {}, got {target}", sources.len()),
                )
            })?,
        };
        if chosen.is_empty() {
            return Err(SimError::argument(
                "sources",
                "expected at least one source",
            ));
        }
        let nb = self.plans.num_bins();
        let w = 1.0 / chosen.len() as f32;
        for acc in s.acc.iter_mut() {
            acc.fill(Complex32::new(0.0, 0.0));
        }
        for src in chosen {
            let req = RirRequest {
                scene,
                source: src.position,
                receiver_node,
                heading,
            };
            let r = self.spectrum(entry, &req, s)?;
            let c = self.clip_spectrum(src.clip_id, s)?;
            let (Value::Spectrum(r), Value::Spectrum(c)) = (&*r, &*c) else {
                return Err(SimError::Internal("cache: unexpected value kind".into()));
            };
            for ear in 0..2 {
                let re = &r[ear * nb..(ear + 1) * nb];
                for ((a, &x), &y) in s.acc[ear].iter_mut().zip(c.iter()).zip(re) {
                    *a += x * y;
                }
            }
        }
        let (l, r) = wave.split_at_mut(WAVE_LEN);
        self.plans.inverse_scaled(0, l, w, s)?;
        self.plans.inverse_scaled(1, r, w, s)?;
        Ok(())
    }
}

fn bits(p: P3) -> [u64; 3] {
    [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()]
}

/// One-off mixture between points (no cache): the mean over sources of clip (*) RIR, first
/// second kept; `[channels * 16000]` (channels 2 when `heading` is given, else 1).
pub fn mix_points(
    scene: &Scene,
    cfg: &AudioConfig,
    sources: &[P3],
    clips: &[&[f32]],
    receiver: P3,
    heading: Option<f64>,
) -> Result<Vec<f32>> {
    if sources.is_empty() || sources.len() != clips.len() {
        return Err(SimError::argument(
            "sources",
            format!(
                "expected one clip per source and at least one source, got {} sources and {} clips",
                sources.len(),
                clips.len()
            ),
        ));
    }
    for (i, c) in clips.iter().enumerate() {
        if c.len() != WAVE_LEN {
            return Err(SimError::audio(
                "clips",
                format!(
                    "expected clips of {WAVE_LEN} samples, clip {i} has {}",
                    c.len()
                ),
            ));
        }
        if let Some(j) = c.iter().position(|v| !v.is_finite()) {
            return Err(SimError::audio(
                "clips",
                format!("expected finite samples, clip {i} has {} at {j}", c[j]),
            ));
        }
    }
    let plans = Plans::new(WAVE_LEN, cfg.rir_len());
    let mut s = plans.scratch();
    let ch = if heading.is_some() { 2 } else { 1 };
    let nb = plans.num_bins();
    for acc in s.acc.iter_mut() {
        acc.fill(Complex32::new(0.0, 0.0));
    }
    let w = 1.0 / sources.len() as f32;
    let mut cs = vec![Complex32::new(0.0, 0.0); nb];
    let mut rs = vec![Complex32::new(0.0, 0.0); nb];
    for (src, clip) in sources.iter().zip(clips) {
        let rir = rir_points(scene, cfg, *src, receiver, heading)?;
        plans.spectrum(clip, &mut cs, &mut s)?;
        for (ear, r) in rir.iter().enumerate() {
            plans.spectrum(r, &mut rs, &mut s)?;
            for ((a, &x), &y) in s.acc[ear].iter_mut().zip(&cs).zip(&rs) {
                *a += x * y * w;
            }
        }
    }
    let mut out = vec![0f32; ch * WAVE_LEN];
    for ear in 0..ch {
        plans.inverse_into(ear, &mut out[ear * WAVE_LEN..(ear + 1) * WAVE_LEN], &mut s)?;
    }
    Ok(out)
}
