//! The RIR service: per-scene geometry, per-source traces (image tree, diffraction paths and
//! ray-traced histograms to every receiver node at once), per-pair arrival lists and per-pose
//! binaural RIR spectra, all under one LRU byte budget; and the per-step mixing of sources.
//!
//! An [`Engine`] is built by whoever owns it (a batch's sensor group, an `AudioRenderer`) over
//! its own scenes and bank; two engines share nothing, so each cache budget is its own.

use std::sync::{Arc, OnceLock};

use rayon::prelude::*;
use realfft::num_complex::Complex32;

use crate::dsp::{DspScratch, Plans, SPEC_LEN, WAVE_LEN};
use crate::episode::Source;
use crate::error::{Result, SimError};
use crate::nav::heading_angle;
use crate::resources::{ClipBank, SceneEntry};
use crate::scene::{Scene, NUM_BANDS};
use crate::util::splitmix;

use super::bake::BakedScene;
use super::binaural::{
    cos_to_left_ear, fade_out, render_arrivals, woodworth_delay, BandKernels, Head, TailNoise,
};
use super::cache::{CacheStats, LruCache};
use super::ism::{wall_visibility, ImageTree};
use super::paths::{direct_arrivals, Arrival, EdgePaths, Geometry, P3};
use super::raytrace::{trace_in, Cells, Histograms, ReceiverMap, TraceParams, TRANSMIT_SPLIT};
pub use super::scene_acoustics::{ear_receivers, SceneAcoustics};
use super::{AudioConfig, SPEED_OF_SOUND};

/// Everything that depends only on (scene, source position).
#[derive(Debug)]
pub struct SourceTrace {
    pub tree: ImageTree,
    pub edges: EdgePaths,
    pub hist: Histograms,
}

impl SourceTrace {
    /// Image sources, edge paths and the ray-traced tail of `source`; `Err(Interrupted)` when
    /// Ctrl-C arrives during the trace.
    pub fn new(sa: &SceneAcoustics, cfg: &AudioConfig, source: P3) -> Result<SourceTrace> {
        let hist = sa.trace(source, &TraceParams::from_config(cfg, TRANSMIT_SPLIT))?;
        Self::with_histograms(sa, cfg, source, hist)
    }

    /// The image sources and edge paths of `source` beside its late-energy histograms.
    fn with_histograms(
        sa: &SceneAcoustics,
        cfg: &AudioConfig,
        source: P3,
        hist: Histograms,
    ) -> Result<SourceTrace> {
        Self::in_geometry(&sa.geom, &sa.vis, cfg, source, hist)
    }

    /// [`SourceTrace::with_histograms`] over a scene's geometry and wall visibility
    /// ([`ism::wall_visibility`](super::ism::wall_visibility)).
    fn in_geometry(
        geom: &Geometry,
        vis: &[bool],
        cfg: &AudioConfig,
        source: P3,
        hist: Histograms,
    ) -> Result<SourceTrace> {
        let max_dist = SPEED_OF_SOUND * cfg.rir_seconds;
        let tree = ImageTree::new(geom, vis, source, cfg.ism_order, max_dist)?;
        let edges = EdgePaths::new(geom, source, cfg.ear_height);
        Ok(SourceTrace { tree, edges, hist })
    }

    /// [`SourceTrace::new`] with the histograms of source `index` of a bake of this scene
    /// (image sources and edge paths are computed: they cost well under a millisecond).
    pub fn from_bake(
        sa: &SceneAcoustics,
        cfg: &AudioConfig,
        source: P3,
        store: Arc<BakedScene>,
        index: usize,
    ) -> Result<SourceTrace> {
        let p = TraceParams::from_config(cfg, TRANSMIT_SPLIT);
        let hist = Histograms::baked(p.bins(), p.bin_s, sa.receiver_map(p.radius), store, index);
        Self::with_histograms(sa, cfg, source, hist)
    }

    fn bytes(&self) -> u64 {
        (self.hist.bytes()
            + self.tree.images.len() * std::mem::size_of::<super::ism::Image>()
            + self.edges.dist.len() * 16
            + 256) as u64
    }

    /// All discrete arrivals (direct / transmitted / diffracted, then specular) at `receiver`.
    pub fn arrivals(&self, sa: &SceneAcoustics, receiver: P3) -> Vec<Arrival> {
        self.arrivals_in(&sa.geom, receiver)
    }

    /// [`SourceTrace::arrivals`] in the geometry the trace was made in.
    fn arrivals_in(&self, geom: &Geometry, receiver: P3) -> Vec<Arrival> {
        let mut out = Vec::new();
        direct_arrivals(geom, &self.edges, receiver, &mut out);
        self.tree.arrivals(geom, receiver, &mut out);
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
        &hist.receiver(receiver),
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
    head: &Head,
    arrivals: &[Arrival],
    tail: &[Vec<f32>],
    heading: Option<f64>,
) -> Vec<Vec<f32>> {
    let fs = f64::from(cfg.sample_rate);
    let mut out = tail.to_vec();
    // Causal: nothing before the first arrival (the tail's cell estimate reaches a little
    // closer to the source than the receiver stands; `raytrace::Cells::support`).
    if let Some(first) = arrivals.iter().map(|a| a.delay).reduce(f64::min) {
        let k = ((first * fs).floor().max(0.0) as usize).min(cfg.rir_len());
        for o in out.iter_mut() {
            let k = k.min(o.len());
            o[..k].fill(0.0);
        }
    }
    render_arrivals(kernels, arrivals, heading, head, fs, &mut out);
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
    render_rir_with_tail(cfg, kernels, &cfg.head(), arrivals, &tail, heading)
}

/// Band kernels and tail noise for one (sample rate, RIR length, seed): pure functions of those
/// three, shared by every user of them through [`tables`].
#[derive(Debug)]
pub struct Tables {
    pub kernels: BandKernels,
    pub noise: TailNoise,
}

impl Tables {
    fn bytes(&self) -> usize {
        self.kernels.bytes() + self.noise.bytes()
    }
}

/// Bytes of [`Tables`] kept for later calls (the most recently used first; the one just asked
/// for is kept even when it alone is larger). Those of a 1 s RIR at 16 kHz take 1.6 MB.
pub const TABLES_BUDGET: usize = 32 << 20;

/// (sample rate, RIR length in samples, seed): what [`Tables`] depend on.
type TablesKey = (u32, usize, u64);

static TABLES: std::sync::Mutex<Vec<(TablesKey, Arc<Tables>)>> = std::sync::Mutex::new(Vec::new());

/// The band kernels and tail noise of a config, built on its first use in the process and then
/// shared (under [`TABLES_BUDGET`]): building them took 98 % of a one-off direct-sound RIR (the
/// tail noise alone, 24 FFTs of twice the RIR length and its Gaussian deviates, 89 %).
pub fn tables(cfg: &AudioConfig) -> Result<Arc<Tables>> {
    let key: TablesKey = (cfg.sample_rate, cfg.rir_len(), cfg.seed);
    let lock = || TABLES.lock().unwrap_or_else(|e| e.into_inner());
    {
        let mut kept = lock();
        if let Some(i) = kept.iter().position(|(k, _)| *k == key) {
            let e = kept.remove(i);
            let t = e.1.clone();
            kept.insert(0, e);
            return Ok(t);
        }
    }
    // Built outside the lock: a call of another config need not wait for this one.
    let fs = f64::from(cfg.sample_rate);
    let t = Arc::new(Tables {
        kernels: BandKernels::new(fs),
        noise: TailNoise::new(2 * cfg.rir_len(), fs, cfg.seed)?,
    });
    let mut kept = lock();
    kept.retain(|(k, _)| *k != key);
    kept.insert(0, (key, t.clone()));
    let mut used = 0;
    let keep = kept
        .iter()
        .take_while(|(_, v)| {
            used += v.bytes();
            used <= TABLES_BUDGET
        })
        .count()
        .max(1);
    kept.truncate(keep);
    Ok(t)
}

/// Where the RIR of a (source, receiver) pair starts reading its tail noise, in `0..span`
/// (`span`: the noise's length less the RIR's).
pub fn pair_offset(source: P3, receiver: P3, span: usize) -> usize {
    let mut h = 0x1234_5678u64;
    for v in source.iter().chain(receiver.iter()) {
        h = splitmix(h ^ v.to_bits());
    }
    (h % span.max(1) as u64) as usize
}

/// Receiver radii whose cells a [`PointAcoustics`] keeps (the most recently used first).
const CELL_RADII: usize = 4;

/// What the point queries of one scene ([`PointAcoustics::rir`], [`PointAcoustics::mix`]) share
/// from call to call: its geometry, the visibility between its walls and the ray tracer's cells
/// (per receiver radius). Built once per scene (the Python `Scene` keeps one), so a query's own
/// work is its paths, its trace and the length of its RIR; results are those of a state built
/// for the query alone, bit for bit.
#[derive(Debug)]
pub struct PointAcoustics {
    geom: Geometry,
    vis: Vec<bool>,
    cells: std::sync::Mutex<Vec<Arc<Cells>>>,
}

impl PointAcoustics {
    pub fn new(scene: &Scene) -> PointAcoustics {
        let geom = Geometry::new(scene);
        let vis = wall_visibility(&geom);
        PointAcoustics {
            geom,
            vis,
            cells: Default::default(),
        }
    }

    /// The cells of `radius` (built on its first use).
    fn cells(&self, radius: f64) -> Arc<Cells> {
        let lock = || self.cells.lock().unwrap_or_else(|e| e.into_inner());
        {
            let mut kept = lock();
            if let Some(i) = kept.iter().position(|c| c.radius() == radius) {
                let c = kept.remove(i);
                kept.insert(0, c.clone());
                return c;
            }
        }
        let c = Arc::new(Cells::new(&self.geom, radius));
        let mut kept = lock();
        kept.insert(0, c.clone());
        kept.truncate(CELL_RADII);
        c
    }

    fn check_inside(&self, name: &str, p: P3) -> Result<()> {
        if self.geom.contains(p) {
            return Ok(());
        }
        Err(SimError::argument(
            name,
            format!(
                "expected a point inside a room, above the floor and below the ceiling, got {p:?}"
            ),
        ))
    }

    /// A one-off RIR between two points (no cache of paths): what `savn.acoustics.rir`
    /// computes. `heading = None` -> omni (one channel), else binaural (left, right).
    pub fn rir(
        &self,
        cfg: &AudioConfig,
        source: P3,
        receiver: P3,
        heading: Option<f64>,
    ) -> Result<Vec<Vec<f32>>> {
        cfg.check()?;
        self.check_inside("source_xyz", source)?;
        self.check_inside("receiver_xyz", receiver)?;
        let t = tables(cfg)?;
        // The trace of a scene whose only receiver is `receiver` (`SceneAcoustics::trace`).
        let p = TraceParams::from_config(cfg, TRANSMIT_SPLIT);
        let cells = self.cells(p.radius);
        let map = Arc::new(ReceiverMap::new(&cells, &[receiver]));
        let hist = trace_in(&self.geom, &cells, &map, source, &p)?;
        let tr = SourceTrace::in_geometry(&self.geom, &self.vis, cfg, source, hist)?;
        let arr = tr.arrivals_in(&self.geom, receiver);
        Ok(render_rir(
            cfg,
            &t.kernels,
            &t.noise,
            &arr,
            &tr.hist,
            0,
            heading,
            pair_offset(source, receiver, t.noise.len - cfg.rir_len()),
        ))
    }

    /// What the agent hears for one step from `sources` (clip `i` of `clips` at source `i`):
    /// the mean over sources of clip (*) RIR, first second kept (`savn.acoustics.mix`).
    pub fn mix(
        &self,
        cfg: &AudioConfig,
        sources: &[P3],
        clips: &ClipBank,
        receiver: P3,
        heading: Option<f64>,
    ) -> Result<Vec<f32>> {
        if sources.is_empty() || sources.len() != clips.num_clips() || !clips.has_samples() {
            return Err(SimError::argument(
                "sources",
                format!(
                    "expected one clip per source and at least one source, got {} sources and {} clips",
                    sources.len(),
                    clips.num_clips()
                ),
            ));
        }
        let plans = Plans::new(WAVE_LEN, cfg.rir_len());
        let mut s = plans.scratch();
        let ch = if heading.is_some() { 2 } else { 1 };
        let nb = plans.num_bins();
        let mut spectra = Vec::with_capacity(sources.len());
        for (i, src) in sources.iter().enumerate() {
            let mut cs = vec![Complex32::new(0.0, 0.0); nb];
            let clip = clips
                .clip(i as u32)
                .ok_or_else(|| SimError::Internal("mix_points: clip".into()))?;
            plans.spectrum(clip, &mut cs, &mut s)?;
            let mut rs = vec![Complex32::new(0.0, 0.0); ch * nb];
            let rir = self.rir(cfg, *src, receiver, heading)?;
            for (ear, r) in rir.iter().enumerate() {
                plans.spectrum(r, &mut rs[ear * nb..(ear + 1) * nb], &mut s)?;
            }
            spectra.push((cs, rs));
        }
        let pairs: Vec<(&[Complex32], &[Complex32])> = spectra
            .iter()
            .map(|(c, r)| (c.as_slice(), r.as_slice()))
            .collect();
        let mut out = vec![0f32; ch * WAVE_LEN];
        mix_spectra(&plans, &pairs, ch, &mut s, &mut out)?;
        Ok(out)
    }
}

/// A one-off RIR between two points (no cache): [`PointAcoustics::rir`] with the scene's state
/// built for this call alone.
pub fn rir_points(
    scene: &Scene,
    cfg: &AudioConfig,
    source: P3,
    receiver: P3,
    heading: Option<f64>,
) -> Result<Vec<Vec<f32>>> {
    PointAcoustics::new(scene).rir(cfg, source, receiver, heading)
}

/// Energy (sum of squared omni RIR samples, band average) at every node of `entry` for a
/// source at `source`, from one trace: the audio-field map.
pub fn energy_field(entry: &SceneEntry, cfg: &AudioConfig, source: P3) -> Result<Vec<f64>> {
    cfg.check()?;
    let receivers = ear_receivers(&entry.graph, cfg.ear_height);
    let sa = SceneAcoustics::new(&entry.scene, receivers);
    if !sa.geom.contains(source) {
        return Err(SimError::argument(
            "source",
            format!("expected a point inside a room, got {source:?}"),
        ));
    }
    let tr = SourceTrace::new(&sa, cfg, source)?;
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

/// The kinds of value the RIR cache keeps: per-source traces (image sources, edge paths,
/// late-energy histograms), per (source, receiver) arrivals and tails, per (source, receiver,
/// heading) RIR spectra, per clip spectra, per pose rendered observations.
pub const CACHE_KINDS: [&str; 5] = [
    "trace",
    "pair",
    "rir_spectrum",
    "clip_spectrum",
    "observation",
];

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
    /// A rendered observation: the sources it mixes (position bits, clip), the pose and the
    /// output ([`AudioOutput::code`]).
    Observation {
        scene: usize,
        rcv: u32,
        heading: u8,
        output: u8,
        sources: Vec<([u64; 3], u32)>,
    },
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
    RirSpectrum(Pooled),
    Observation(Vec<f32>),
}

/// RIR spectrum buffers (all the same length) the cache let go, kept for the next spectra:
/// a cache that churns through 256 KiB spectra beside 13.5 KB observations otherwise splits
/// the freed spectra for the small values and grows the heap for the next spectra (anonymous
/// RSS rose 9 % in the first minutes of `savn bench soak` before the pool, and stayed flat
/// without the observations). At most [`POOL_CAP`] buffers wait here, outside the budget.
#[derive(Debug, Default)]
struct BufferPool {
    free: std::sync::Mutex<Vec<Vec<Complex32>>>,
}

const POOL_CAP: usize = 64;

impl BufferPool {
    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Vec<Complex32>>> {
        self.free.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A buffer of `len` values (junk: the caller overwrites every one).
    fn take(&self, len: usize) -> Vec<Complex32> {
        match self.lock().pop() {
            Some(v) if v.len() == len => v,
            _ => vec![Complex32::new(0.0, 0.0); len],
        }
    }

    fn put(&self, v: Vec<Complex32>) {
        let mut free = self.lock();
        if free.len() < POOL_CAP {
            free.push(v);
        }
    }
}

/// A spectrum whose buffer goes back to its pool when the last reference goes.
struct Pooled {
    v: Vec<Complex32>,
    pool: Arc<BufferPool>,
}

impl Drop for Pooled {
    fn drop(&mut self) {
        self.pool.put(std::mem::take(&mut self.v));
    }
}

/// Which sources a step's audio contains.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mixture {
    /// The mean over all sources of the episode.
    All,
    /// The target source alone.
    Target,
}

/// What one audio rendering outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AudioOutput {
    /// `[2, 65, 26]` log1p spectrogram of the chosen sources' binaural mixture.
    Spectrogram(Mixture),
    /// `[2, 16000]` binaural mixture of all sources.
    Waveform,
}

impl AudioOutput {
    /// `audio`, `audio_target` or `waveform` (the sensor names).
    pub fn parse(name: &str) -> Option<AudioOutput> {
        match name {
            "audio" => Some(AudioOutput::Spectrogram(Mixture::All)),
            "audio_target" => Some(AudioOutput::Spectrogram(Mixture::Target)),
            "waveform" => Some(AudioOutput::Waveform),
            _ => None,
        }
    }
    /// A small id per output (cache keys).
    fn code(self) -> u8 {
        match self {
            AudioOutput::Spectrogram(Mixture::All) => 0,
            AudioOutput::Spectrogram(Mixture::Target) => 1,
            AudioOutput::Waveform => 2,
        }
    }
    /// Floats per rendering: `2 * 65 * 26` or `2 * 16000`.
    pub fn floats(self) -> usize {
        match self {
            AudioOutput::Spectrogram(_) => 2 * SPEC_LEN,
            AudioOutput::Waveform => 2 * WAVE_LEN,
        }
    }
}

/// A request for one node-to-node RIR.
#[derive(Clone, Copy, Debug)]
pub struct RirRequest {
    pub scene: usize,
    pub source: P3,
    pub receiver_node: u32,
    pub heading: u8,
}

/// What the agent hears at one pose: the sources of its episode, which of them is the target,
/// and where it stands.
#[derive(Clone, Copy, Debug)]
pub struct Listener<'a> {
    pub scene: usize,
    pub sources: &'a [Source],
    pub target: usize,
    pub node: u32,
    pub heading: u8,
}

/// A pose to render in [`Engine::render_many`]: sources given by node and clip, at
/// `source_height` above the floor.
#[derive(Clone, Debug)]
pub struct PoseRequest {
    pub scene: usize,
    pub receiver_node: u32,
    pub heading: u8,
    /// (node, clip id) of every source.
    pub sources: Vec<(u32, u32)>,
    pub target: usize,
}

/// Per-worker buffers of [`Engine::render`]; may hold junk between calls.
pub struct AudioScratch {
    pub dsp: DspScratch,
    wave: Vec<f32>,
}

/// A scene's bakes looked up so far: (source height bits, the bake if there is one).
type OpenBakes = Vec<(u64, Option<Arc<BakedScene>>)>;

/// The acoustic engine: RIRs and per-step audio over its own scenes and clip bank, under its
/// own cache budget. `Sync`: one engine serves every worker of its owner.
pub struct Engine {
    pub cfg: AudioConfig,
    head: Head,
    tables: Arc<Tables>,
    pub plans: Plans,
    entries: Vec<Arc<SceneEntry>>,
    scenes: Vec<OnceLock<SceneAcoustics>>,
    cache: LruCache<Key, Value>,
    bank: Arc<ClipBank>,
    /// Per scene, the bakes opened so far.
    bakes: Vec<std::sync::Mutex<OpenBakes>>,
    baked_traces: std::sync::atomic::AtomicU64,
    pool: Arc<BufferPool>,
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

impl Engine {
    /// An engine over `scenes` and the clip bank `bank` (which must hold samples).
    pub fn new(
        cfg: &AudioConfig,
        scenes: Vec<Arc<SceneEntry>>,
        bank: Arc<ClipBank>,
    ) -> Result<Engine> {
        cfg.check()?;
        if !bank.has_samples() {
            return Err(SimError::audio(
                "clips",
                "audio needs a sound bank with at least one clip of samples",
            ));
        }
        if scenes.is_empty() {
            return Err(SimError::argument("scenes", "expected at least one scene"));
        }
        Ok(Engine {
            cfg: cfg.clone(),
            head: cfg.head(),
            tables: tables(cfg)?,
            plans: Plans::new(WAVE_LEN, cfg.rir_len()),
            scenes: scenes.iter().map(|_| OnceLock::new()).collect(),
            bakes: scenes.iter().map(|_| Default::default()).collect(),
            baked_traces: Default::default(),
            pool: Default::default(),
            entries: scenes,
            cache: LruCache::new(cfg.cache_bytes),
            bank,
        })
    }

    pub fn cache_stats(&self) -> CacheStats {
        self.cache.stats()
    }

    /// Traces read from a bake instead of traced (`audio.bake_dir`).
    pub fn baked_traces(&self) -> u64 {
        self.baked_traces.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The bake of scene `idx` holding `src`, with the source's index in it, if there is one.
    fn baked_source(
        &self,
        idx: usize,
        entry: &SceneEntry,
        sa: &SceneAcoustics,
        src: P3,
    ) -> Result<Option<(Arc<BakedScene>, usize)>> {
        let Some(dir) = &self.cfg.bake_dir else {
            return Ok(None);
        };
        let height = src[2].to_bits();
        let mut open = self.bakes[idx].lock().unwrap_or_else(|e| e.into_inner());
        let store = match open.iter().find(|(h, _)| *h == height) {
            Some((_, s)) => s.clone(),
            None => {
                let s = BakedScene::open(entry, sa, &self.cfg, src[2], dir)?.map(Arc::new);
                open.push((height, s.clone()));
                s
            }
        };
        Ok(store.and_then(|s| s.source_index(src).map(|i| (s, i))))
    }

    /// (entries, bytes) the cache holds per kind of value, in the order of [`CACHE_KINDS`].
    pub fn cache_usage(&self) -> Vec<(u64, u64)> {
        self.cache.usage_by(CACHE_KINDS.len(), |k| match k {
            Key::Trace { .. } => 0,
            Key::Arrivals { .. } => 1,
            Key::Spectrum { .. } => 2,
            Key::Clip(_) => 3,
            Key::Observation { .. } => 4,
        })
    }

    /// Buffers for [`Engine::render`], one per worker or env.
    pub fn scratch(&self) -> AudioScratch {
        AudioScratch {
            dsp: self.plans.scratch(),
            wave: vec![0.0; 2 * WAVE_LEN],
        }
    }

    fn entry(&self, idx: usize) -> Result<&SceneEntry> {
        self.entries.get(idx).map(|e| &**e).ok_or_else(|| {
            SimError::argument(
                "scene",
                format!("expected a scene index < {}, got {idx}", self.entries.len()),
            )
        })
    }

    fn scene(&self, idx: usize) -> Result<(&SceneEntry, &SceneAcoustics)> {
        let entry = self.entry(idx)?;
        let sa = self.scenes[idx].get_or_init(|| {
            SceneAcoustics::new(
                &entry.scene,
                ear_receivers(&entry.graph, self.cfg.ear_height),
            )
        });
        Ok((entry, sa))
    }

    fn trace(&self, idx: usize, src: P3) -> Result<(Arc<Value>, &SceneAcoustics)> {
        let (entry, sa) = self.scene(idx)?;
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
            let t = match self.baked_source(idx, entry, sa, src)? {
                Some((store, i)) => {
                    let t = SourceTrace::from_bake(sa, &self.cfg, src, store, i)?;
                    self.baked_traces
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    t
                }
                None => SourceTrace::new(sa, &self.cfg, src)?,
            };
            let b = t.bytes();
            Ok((Value::Trace(t), b))
        })?;
        Ok((v, sa))
    }

    /// Arrivals and tail from `src` to node `rcv`.
    fn arrivals(&self, idx: usize, src: P3, rcv: u32) -> Result<Arc<Value>> {
        self.entry(idx)?.graph.check_node(rcv, "receiver_node")?;
        let key = Key::Arrivals {
            scene: idx,
            src: bits(src),
            rcv,
        };
        self.cache.get_or_try_insert::<SimError>(&key, || {
            let (t, sa) = self.trace(idx, src)?;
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
                &self.tables.noise,
                &t.hist,
                rcv as usize,
                ch,
                pair_offset(src, r, self.tables.noise.len - self.cfg.rir_len()),
            );
            let b = (arrivals.len() * std::mem::size_of::<Arrival>()
                + tail.iter().map(|c| c.len() * 4).sum::<usize>()
                + 64) as u64;
            Ok((Value::Arrivals(Pair { arrivals, tail }), b))
        })
    }

    /// The time-domain RIR for a request (omni when `binaural` is false in the config).
    pub fn rir(&self, req: &RirRequest) -> Result<Vec<Vec<f32>>> {
        let pair = self.arrivals(req.scene, req.source, req.receiver_node)?;
        let Value::Arrivals(pair) = &*pair else {
            return Err(SimError::Internal("cache: unexpected value kind".into()));
        };
        let heading = self.cfg.binaural.then(|| heading_angle(req.heading));
        let mut out = render_rir_with_tail(
            &self.cfg,
            &self.tables.kernels,
            &self.head,
            &pair.arrivals,
            &pair.tail,
            heading,
        );
        if out.len() == 1 {
            out.push(out[0].clone());
        }
        Ok(out)
    }

    /// The RIR from a source `source_height` above node `source_node` to node `receiver_node`.
    pub fn rir_between_nodes(
        &self,
        scene: usize,
        source_node: u32,
        receiver_node: u32,
        heading: u8,
        source_height: f64,
    ) -> Result<Vec<Vec<f32>>> {
        let graph = &self.entry(scene)?.graph;
        graph.check_node(source_node, "source_node")?;
        let p = graph.position(source_node);
        self.rir(&RirRequest {
            scene,
            source: [p[0], p[1], source_height],
            receiver_node,
            heading,
        })
    }

    /// The cached spectrum (left bins then right bins) of a request's binaural RIR.
    fn spectrum(&self, req: &RirRequest, s: &mut DspScratch) -> Result<Arc<Value>> {
        let key = Key::Spectrum {
            scene: req.scene,
            src: bits(req.source),
            rcv: req.receiver_node,
            heading: req.heading % 4,
        };
        self.cache.get_or_try_insert::<SimError>(&key, || {
            let rir = self.rir(req)?;
            let nb = self.plans.num_bins();
            let mut spec = Pooled {
                v: self.pool.take(2 * nb),
                pool: self.pool.clone(),
            };
            for (ear, r) in rir.iter().enumerate() {
                self.plans
                    .spectrum(r, &mut spec.v[ear * nb..(ear + 1) * nb], s)?;
            }
            let b = (spec.v.len() * 8) as u64;
            Ok((Value::RirSpectrum(spec), b))
        })
    }

    fn clip_spectrum(&self, clip: u32, s: &mut DspScratch) -> Result<Arc<Value>> {
        let samples = self.bank.clip(clip).ok_or_else(|| {
            SimError::argument(
                "clip_id",
                format!("expected a clip id < {}, got {clip}", self.bank.num_clips()),
            )
        })?;
        self.cache
            .get_or_try_insert::<SimError>(&Key::Clip(clip), || {
                let mut spec = vec![Complex32::new(0.0, 0.0); self.plans.num_bins()];
                self.plans.spectrum(samples, &mut spec, s)?;
                let b = (spec.len() * 8) as u64;
                Ok((Value::Spectrum(spec), b))
            })
    }

    /// One step's binaural waveform [left 16000, right 16000] into `wave`: the mean over the
    /// chosen sources of clip (*) binaural RIR, first second kept.
    fn waveform(
        &self,
        l: &Listener<'_>,
        mixture: Mixture,
        s: &mut DspScratch,
        wave: &mut [f32],
    ) -> Result<()> {
        let chosen = chosen(l, mixture)?;
        let mut spectra = Vec::with_capacity(chosen.len());
        for src in chosen {
            let req = RirRequest {
                scene: l.scene,
                source: src.position,
                receiver_node: l.node,
                heading: l.heading,
            };
            spectra.push((self.clip_spectrum(src.clip_id, s)?, self.spectrum(&req, s)?));
        }
        let pairs = spectra
            .iter()
            .map(|(c, r)| match (&**c, &**r) {
                (Value::Spectrum(c), Value::RirSpectrum(r)) => Ok((c.as_slice(), r.v.as_slice())),
                _ => Err(SimError::Internal("cache: unexpected value kind".into())),
            })
            .collect::<Result<Vec<_>>>()?;
        mix_spectra(&self.plans, &pairs, 2, s, wave)
    }

    /// What the listener hears, as `output` asks, into `out` (`output.floats()` floats);
    /// from the cache when this pose was rendered before (`audio.cache_observations`).
    pub fn render(
        &self,
        l: &Listener<'_>,
        output: AudioOutput,
        s: &mut AudioScratch,
        out: &mut [f32],
    ) -> Result<()> {
        if out.len() != output.floats() {
            return Err(SimError::Internal(format!(
                "audio output buffer of {} floats, expected {}",
                out.len(),
                output.floats()
            )));
        }
        if !self.cfg.cache_observations {
            return self.render_uncached(l, output, s, out);
        }
        let sources: Vec<([u64; 3], u32)> = chosen(l, output_mixture(output))?
            .iter()
            .map(|src| (bits(src.position), src.clip_id))
            .collect();
        let key_bytes = 64 + std::mem::size_of_val(sources.as_slice());
        let key = Key::Observation {
            scene: l.scene,
            rcv: l.node,
            heading: l.heading % 4,
            output: output.code(),
            sources,
        };
        let v = self.cache.get_or_try_insert::<SimError>(&key, || {
            let mut obs = vec![0f32; output.floats()];
            self.render_uncached(l, output, s, &mut obs)?;
            let b = (obs.len() * 4 + key_bytes) as u64;
            Ok((Value::Observation(obs), b))
        })?;
        let Value::Observation(obs) = &*v else {
            return Err(SimError::Internal("cache: unexpected value kind".into()));
        };
        out.copy_from_slice(obs);
        Ok(())
    }

    fn render_uncached(
        &self,
        l: &Listener<'_>,
        output: AudioOutput,
        s: &mut AudioScratch,
        out: &mut [f32],
    ) -> Result<()> {
        let mixture = output_mixture(output);
        match output {
            AudioOutput::Waveform => self.waveform(l, mixture, &mut s.dsp, out),
            AudioOutput::Spectrogram(_) => {
                self.waveform(l, mixture, &mut s.dsp, &mut s.wave)?;
                for ear in 0..2 {
                    self.plans.spectrogram(
                        &s.wave[ear * WAVE_LEN..(ear + 1) * WAVE_LEN],
                        &mut out[ear * SPEC_LEN..(ear + 1) * SPEC_LEN],
                        &mut s.dsp,
                    )?;
                }
                Ok(())
            }
        }
    }

    /// Renders every pose of `poses` (in parallel on the current rayon pool) into consecutive
    /// `output.floats()`-float rows of `out`. Every request is checked before any work starts.
    pub fn render_many(
        &self,
        poses: &[PoseRequest],
        source_height: f64,
        output: AudioOutput,
        out: &mut [f32],
    ) -> Result<()> {
        let per = output.floats();
        if out.len() != poses.len() * per {
            return Err(SimError::Internal(format!(
                "render_many: {} floats for {} poses",
                out.len(),
                poses.len()
            )));
        }
        let mut listeners = Vec::with_capacity(poses.len());
        for p in poses {
            let graph = &self.entry(p.scene)?.graph;
            graph.check_node(p.receiver_node, "receiver")?;
            let sources = p
                .sources
                .iter()
                .map(|&(node, clip)| {
                    graph.check_node(node, "source_nodes")?;
                    Ok(Source::on_node(graph, node, source_height, 0, clip))
                })
                .collect::<Result<Vec<_>>>()?;
            listeners.push(sources);
        }
        out.par_chunks_mut(per)
            .zip(poses.par_iter().zip(&listeners))
            .try_for_each_init(
                || self.scratch(),
                |s, (o, (p, sources))| {
                    let l = Listener {
                        scene: p.scene,
                        sources,
                        target: p.target,
                        node: p.receiver_node,
                        heading: p.heading,
                    };
                    crate::util::check_interrupt()?; // Ctrl-C: stop between poses
                    self.render(&l, output, s, o)
                },
            )
    }
}

/// Which sources of `l` a mixture holds.
fn chosen<'a>(l: &Listener<'a>, mixture: Mixture) -> Result<&'a [Source]> {
    match mixture {
        Mixture::All => Ok(l.sources),
        Mixture::Target => l.sources.get(l.target..l.target + 1).ok_or_else(|| {
            SimError::argument(
                "target",
                format!(
                    "expected a source index < {}, got {}",
                    l.sources.len(),
                    l.target
                ),
            )
        }),
    }
}

/// The mixture an output renders (a waveform holds every source).
fn output_mixture(output: AudioOutput) -> Mixture {
    match output {
        AudioOutput::Spectrogram(m) => m,
        AudioOutput::Waveform => Mixture::All,
    }
}

fn bits(p: P3) -> [u64; 3] {
    [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()]
}

/// The one mixer: the mean over `pairs` of (clip spectrum x RIR spectrum), back in the time
/// domain, first second kept, into `out` ([`channels` * 16000]). Each RIR spectrum holds
/// `channels` blocks of `plans.num_bins()` bins (left, then right).
fn mix_spectra(
    plans: &Plans,
    pairs: &[(&[Complex32], &[Complex32])],
    channels: usize,
    s: &mut DspScratch,
    out: &mut [f32],
) -> Result<()> {
    if pairs.is_empty() {
        return Err(SimError::argument(
            "sources",
            "expected at least one source",
        ));
    }
    if out.len() != channels * WAVE_LEN || channels > s.acc.len() {
        return Err(SimError::Internal("mix buffer size".into()));
    }
    let nb = plans.num_bins();
    for acc in s.acc.iter_mut() {
        acc.fill(Complex32::new(0.0, 0.0));
    }
    for (clip, rir) in pairs {
        for ear in 0..channels {
            let re = &rir[ear * nb..(ear + 1) * nb];
            for ((a, &x), &y) in s.acc[ear].iter_mut().zip(clip.iter()).zip(re) {
                *a += x * y;
            }
        }
    }
    let w = 1.0 / pairs.len() as f32;
    for (ear, o) in out.chunks_mut(WAVE_LEN).enumerate() {
        plans.inverse_scaled(ear, o, w, s)?;
    }
    Ok(())
}

/// One-off mixture between points (no cache): the mean over sources of clip (*) RIR, first
/// second kept; `[channels * 16000]` (channels 2 when `heading` is given, else 1). `clips` is
/// a bank with one clip per source (clip i plays at `sources[i]`).
pub fn mix_points(
    scene: &Scene,
    cfg: &AudioConfig,
    sources: &[P3],
    clips: &ClipBank,
    receiver: P3,
    heading: Option<f64>,
) -> Result<Vec<f32>> {
    PointAcoustics::new(scene).mix(cfg, sources, clips, receiver, heading)
}

/// Woodworth's interaural time difference (seconds, right ear behind left) of sound arriving
/// along the straight line from `source` to a head at `receiver` facing `heading` (radians):
/// the delay model of every discrete arrival, without walls.
pub fn line_of_sight_itd(source: P3, receiver: P3, heading: f64, head_radius: f64) -> Result<f64> {
    let d = [
        source[0] - receiver[0],
        source[1] - receiver[1],
        source[2] - receiver[2],
    ];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if !(n.is_finite() && n > 0.0) {
        return Err(SimError::argument(
            "source_xyz",
            format!("expected a source apart from the receiver, got {source:?} and {receiver:?}"),
        ));
    }
    if !(head_radius.is_finite() && head_radius > 0.0) {
        return Err(SimError::argument(
            "head_radius",
            format!("expected a radius > 0 m, got {head_radius}"),
        ));
    }
    let dir = [d[0] / n, d[1] / n, d[2] / n];
    let c = cos_to_left_ear(dir, heading).clamp(-1.0, 1.0);
    Ok(woodworth_delay((-c).acos(), head_radius) - woodworth_delay(c.acos(), head_radius))
}
