//! Baked traces: the ray-traced late-energy histograms of a source on every node of a scene,
//! computed ahead of time (`savn acoustics bake`) and memory-mapped by the engine, so a source
//! the process has never heard costs its image sources and edge paths (well under a
//! millisecond) instead of a trace.
//!
//! One file per (scene, everything a trace depends on): the name holds a 128-bit key hashed
//! from the crate version, the source text of the tracer and of what it reads (geometry,
//! materials, this file), the scene's JSON, the receivers, the tracer settings of the audio
//! config and the sources' height above the floor. A bake made by other code, for another
//! scene or other settings, is therefore never found, and one that is found holds exactly what
//! the tracer computes (traces are stored quantized either way: `raytrace::quantize`).
//!
//! Layout (little-endian): a 64-byte header — magic `SAVNBAKE`, format, bins, bands, rows,
//! sources, receivers (u32), bin width and source height (f64), the key (2 x u64) — then, per
//! source node in node order, its `rows x bins x bands` u16 histogram rows. Files are written
//! to a temporary name beside the final one and renamed when complete, so a reader sees a
//! whole bake or none.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;

use crate::error::{Result, SimError};
use crate::resources::SceneEntry;
use crate::scene::NUM_BANDS;
use crate::util::splitmix;

use super::paths::P3;
use super::raytrace::{Histograms, TraceParams, TRANSMIT_SPLIT};
use super::scene_acoustics::SceneAcoustics;
use super::AudioConfig;

const MAGIC: &[u8; 8] = b"SAVNBAKE";
const FORMAT: u32 = 1;
const HEADER: usize = 64;
/// File name suffix of a bake.
pub const SUFFIX: &str = "savnbake";

/// The source text a trace depends on: any change to it gives new keys.
const ENGINE_SOURCES: [&str; 8] = [
    include_str!("raytrace.rs"),
    include_str!("paths.rs"),
    include_str!("scene_acoustics.rs"),
    include_str!("mod.rs"),
    include_str!("bake.rs"),
    include_str!("../scene/materials.rs"),
    include_str!("../scene/geom.rs"),
    include_str!("../scene/mod.rs"),
];

/// What a bake file must hold to serve a scene: its header.
#[derive(Clone, Debug, PartialEq)]
struct Header {
    bins: u32,
    bands: u32,
    rows: u32,
    sources: u32,
    receivers: u32,
    bin_s: f64,
    source_height: f64,
    key: [u64; 2],
}

impl Header {
    fn encode(&self) -> [u8; HEADER] {
        let mut b = [0u8; HEADER];
        b[..8].copy_from_slice(MAGIC);
        let words = [
            FORMAT,
            self.bins,
            self.bands,
            self.rows,
            self.sources,
            self.receivers,
        ];
        for (k, w) in words.iter().enumerate() {
            b[8 + 4 * k..12 + 4 * k].copy_from_slice(&w.to_le_bytes());
        }
        b[32..40].copy_from_slice(&self.bin_s.to_le_bytes());
        b[40..48].copy_from_slice(&self.source_height.to_le_bytes());
        b[48..56].copy_from_slice(&self.key[0].to_le_bytes());
        b[56..64].copy_from_slice(&self.key[1].to_le_bytes());
        b
    }

    /// Values per source.
    fn per_source(&self) -> usize {
        self.rows as usize * self.bins as usize * self.bands as usize
    }

    fn file_len(&self) -> u64 {
        HEADER as u64 + 2 * self.sources as u64 * self.per_source() as u64
    }
}

/// Two independent 64-bit lanes over a stream of words (not cryptographic: it only has to make
/// an accidental match of two different inputs implausible).
struct KeyHasher([u64; 2]);

impl KeyHasher {
    fn new() -> Self {
        KeyHasher([0x5341_564e_4241_4b45, 0x9e37_79b9_7f4a_7c15])
    }
    fn word(&mut self, w: u64) {
        self.0[0] = splitmix(self.0[0] ^ w);
        self.0[1] = splitmix(self.0[1].rotate_left(17) ^ w ^ 0xa5a5_a5a5_a5a5_a5a5);
    }
    fn bytes(&mut self, b: &[u8]) {
        self.word(b.len() as u64);
        for c in b.chunks(8) {
            let mut w = [0u8; 8];
            w[..c.len()].copy_from_slice(c);
            self.word(u64::from_le_bytes(w));
        }
    }
}

/// The bake of one scene at one source height for one audio config: where it lives and what
/// it must hold.
struct Spec {
    path: PathBuf,
    header: Header,
}

/// The key of everything a bake depends on but the scene and settings: crate version,
/// format and the engine's source, hashed once per process.
fn engine_key() -> &'static KeyHasher {
    static KEY: std::sync::OnceLock<KeyHasher> = std::sync::OnceLock::new();
    KEY.get_or_init(|| {
        let mut h = KeyHasher::new();
        h.bytes(env!("CARGO_PKG_VERSION").as_bytes());
        h.word(u64::from(FORMAT));
        for s in ENGINE_SOURCES {
            h.bytes(s.as_bytes());
        }
        h
    })
}

/// The path and key of the bake of `entry` with these receivers, settings and source height.
fn bake_file(
    entry: &SceneEntry,
    receivers: &[P3],
    cfg: &AudioConfig,
    source_height: f64,
    dir: &Path,
) -> (PathBuf, [u64; 2]) {
    let mut h = KeyHasher(engine_key().0);
    h.bytes(entry.scene.to_json().as_bytes());
    h.word(receivers.len() as u64);
    for r in receivers {
        for v in r {
            h.word(v.to_bits());
        }
    }
    for w in [
        u64::from(cfg.sample_rate),
        cfg.rir_seconds.to_bits(),
        u64::from(cfg.ism_order),
        u64::from(cfg.rays),
        cfg.receiver_radius.to_bits(),
        cfg.hist_bin.to_bits(),
        cfg.seed,
        TRANSMIT_SPLIT.to_bits(),
        source_height.to_bits(),
    ] {
        h.word(w);
    }
    let key = h.0;
    let name: String = entry
        .scene
        .id
        .chars()
        .take(64)
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let path = dir.join(format!("{name}-{:016x}{:016x}.{SUFFIX}", key[0], key[1]));
    (path, key)
}

fn spec(
    entry: &SceneEntry,
    sa: &SceneAcoustics,
    cfg: &AudioConfig,
    source_height: f64,
    dir: &Path,
) -> Spec {
    let p = TraceParams::from_config(cfg, TRANSMIT_SPLIT);
    let (path, key) = bake_file(entry, &sa.receivers, cfg, source_height, dir);
    Spec {
        path,
        header: Header {
            bins: p.bins() as u32,
            bands: NUM_BANDS as u32,
            rows: sa.receiver_map(p.radius).rows() as u32,
            sources: entry.graph.num_nodes() as u32,
            receivers: sa.receivers.len() as u32,
            bin_s: p.bin_s,
            source_height,
            key,
        },
    }
}

fn invalid(path: &Path, why: String) -> SimError {
    SimError::io(
        path,
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{why}; delete it or bake again (`savn acoustics bake`)"),
        ),
    )
}

/// Where the bake of `entry` for these settings lives under `dir`, and whether a file is
/// there (not opened: a damaged one is reported when an engine opens it).
pub fn bake_path(
    entry: &SceneEntry,
    cfg: &AudioConfig,
    source_height: f64,
    dir: &Path,
) -> Result<(PathBuf, bool)> {
    cfg.check()?;
    let receivers = super::ear_receivers(&entry.graph, cfg.ear_height);
    let (path, _) = bake_file(entry, &receivers, cfg, source_height, dir);
    let there = path.is_file();
    Ok((path, there))
}

/// One scene's bake, memory-mapped.
#[derive(Debug)]
pub struct BakedScene {
    path: PathBuf,
    map: memmap2::Mmap,
    per_source: usize,
    source_height: f64,
    /// Node of each source position (plan coordinates' bits).
    node_of: HashMap<[u64; 2], u32>,
}

impl BakedScene {
    /// The bake of `entry` for sources `source_height` above the floor under `dir`, if one
    /// has been made; an error names a file that is there but unreadable or not a whole bake.
    pub fn open(
        entry: &SceneEntry,
        sa: &SceneAcoustics,
        cfg: &AudioConfig,
        source_height: f64,
        dir: &Path,
    ) -> Result<Option<BakedScene>> {
        Self::open_spec(entry, &spec(entry, sa, cfg, source_height, dir))
    }

    fn open_spec(entry: &SceneEntry, s: &Spec) -> Result<Option<BakedScene>> {
        let file = match File::open(&s.path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(SimError::io(&s.path, e)),
        };
        if cfg!(target_endian = "big") {
            return Err(invalid(
                &s.path,
                "bakes are read on little-endian machines only".into(),
            ));
        }
        // SAFETY: the file is only ever written under a temporary name and renamed into place
        // when complete; nothing in savn writes to a bake after that. Another program changing
        // it while mapped is outside what this reader guards against (as for any mapped file).
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| SimError::io(&s.path, e))?;
        let want = s.header.encode();
        if map.len() < HEADER || map[..8] != want[..8] {
            return Err(invalid(&s.path, "not a savn bake".into()));
        }
        if map[..HEADER] != want[..] {
            return Err(invalid(
                &s.path,
                "its header does not match this scene and audio config".into(),
            ));
        }
        if map.len() as u64 != s.header.file_len() {
            return Err(invalid(
                &s.path,
                format!(
                    "expected {} bytes, found {} (truncated?)",
                    s.header.file_len(),
                    map.len()
                ),
            ));
        }
        let node_of = entry
            .graph
            .positions()
            .iter()
            .enumerate()
            .map(|(i, p)| ([p[0].to_bits(), p[1].to_bits()], i as u32))
            .collect();
        Ok(Some(BakedScene {
            path: s.path.clone(),
            map,
            per_source: s.header.per_source(),
            source_height: s.header.source_height,
            node_of,
        }))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The source index of a source at `src` (a node at this bake's height), if baked.
    pub fn source_index(&self, src: P3) -> Option<usize> {
        if src[2].to_bits() != self.source_height.to_bits() {
            return None;
        }
        self.node_of
            .get(&[src[0].to_bits(), src[1].to_bits()])
            .map(|&n| n as usize)
    }

    /// The stored rows of source `i`.
    pub(crate) fn source_rows(&self, i: usize) -> &[u16] {
        let bytes = &self.map[HEADER + 2 * i * self.per_source..][..2 * self.per_source];
        // SAFETY: the map is page-aligned and HEADER and every row offset are even, so the
        // slice is aligned for u16; the length was checked at open; the values are
        // little-endian u16 and this is a little-endian machine (checked at open).
        unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast::<u16>(), self.per_source) }
    }
}

/// Writes the bake of one scene, a few sources at a time (the caller reports progress between
/// calls): traces every node as a source `source_height` above the floor. Until
/// [`BakeWriter::finish`] the data lives in a temporary file beside the final one, removed if
/// the writer is dropped unfinished (an error, Ctrl-C).
pub struct BakeWriter {
    entry: Arc<SceneEntry>,
    sa: SceneAcoustics,
    cfg: AudioConfig,
    header: Header,
    path: PathBuf,
    tmp: PathBuf,
    out: Option<BufWriter<File>>,
    done: usize,
    existed: bool,
}

impl BakeWriter {
    /// A writer for `entry`'s bake under `dir` (created if missing). If a complete bake of the
    /// same key is there already, [`BakeWriter::existed`] is true and there is nothing to do.
    pub fn new(
        entry: Arc<SceneEntry>,
        cfg: &AudioConfig,
        source_height: f64,
        dir: &Path,
    ) -> Result<BakeWriter> {
        cfg.check()?;
        if cfg!(target_endian = "big") {
            return Err(SimError::argument(
                "bake",
                "bakes are written on little-endian machines only",
            ));
        }
        let sa = SceneAcoustics::new(
            &entry.scene,
            super::ear_receivers(&entry.graph, cfg.ear_height),
        );
        if let Some(p) = entry.graph.positions().first() {
            if !sa.geom.contains([p[0], p[1], source_height]) {
                return Err(SimError::config(
                    "episode.source_height",
                    format!(
                        "expected a height inside the rooms of scene {}, got {source_height}",
                        entry.scene.id
                    ),
                ));
            }
        }
        let s = spec(&entry, &sa, cfg, source_height, dir);
        let existed = BakedScene::open_spec(&entry, &s)?.is_some();
        static WRITERS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = WRITERS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = s
            .path
            .with_extension(format!("{SUFFIX}.tmp{}-{n}", std::process::id()));
        let mut w = BakeWriter {
            entry,
            sa,
            cfg: cfg.clone(),
            header: s.header,
            path: s.path,
            tmp,
            out: None,
            done: 0,
            existed,
        };
        if !existed {
            std::fs::create_dir_all(dir).map_err(|e| SimError::io(dir, e))?;
            let f = File::create(&w.tmp).map_err(|e| SimError::io(&w.tmp, e))?;
            let mut out = BufWriter::with_capacity(1 << 20, f);
            out.write_all(&w.header.encode())
                .map_err(|e| SimError::io(&w.tmp, e))?;
            w.out = Some(out);
        }
        Ok(w)
    }

    /// The final path of the bake.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A complete bake of this key was there when the writer was made.
    pub fn existed(&self) -> bool {
        self.existed
    }

    /// Sources to trace in all.
    pub fn total(&self) -> usize {
        if self.existed {
            0
        } else {
            self.header.sources as usize
        }
    }

    /// Sources traced and written so far.
    pub fn done(&self) -> usize {
        self.done
    }

    /// Bytes of the complete file.
    pub fn file_bytes(&self) -> u64 {
        self.header.file_len()
    }

    /// Traces and writes the next `k` sources (fewer at the end; in parallel on the current
    /// rayon pool); returns how many were written.
    pub fn step(&mut self, k: usize) -> Result<usize> {
        let (lo, hi) = (self.done, (self.done + k).min(self.total()));
        if lo >= hi {
            return Ok(0);
        }
        let p = TraceParams::from_config(&self.cfg, TRANSMIT_SPLIT);
        let traces: Vec<Histograms> = (lo..hi)
            .into_par_iter()
            .map(|node| {
                let q = self.entry.graph.position(node as u32);
                self.sa.trace([q[0], q[1], self.header.source_height], &p)
            })
            .collect::<Result<_>>()?;
        let out = self
            .out
            .as_mut()
            .ok_or_else(|| SimError::Internal("bake writer already finished".into()))?;
        let mut buf = Vec::with_capacity(2 * self.header.per_source());
        for t in &traces {
            let rows = t.rows();
            if rows.len() != self.header.per_source() {
                return Err(SimError::Internal(format!(
                    "bake: a trace has {} values, the header says {}",
                    rows.len(),
                    self.header.per_source()
                )));
            }
            buf.clear();
            for v in rows {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            out.write_all(&buf)
                .map_err(|e| SimError::io(&self.tmp, e))?;
        }
        self.done = hi;
        Ok(hi - lo)
    }

    /// Flushes, syncs and renames the complete bake into place; returns its path.
    pub fn finish(mut self) -> Result<PathBuf> {
        if self.existed {
            return Ok(self.path.clone());
        }
        if self.done != self.total() {
            return Err(SimError::argument(
                "bake",
                format!(
                    "{} of {} sources traced; call step until all are",
                    self.done,
                    self.total()
                ),
            ));
        }
        let out = self
            .out
            .take()
            .ok_or_else(|| SimError::Internal("bake writer already finished".into()))?;
        let f = out
            .into_inner()
            .map_err(|e| SimError::io(&self.tmp, e.into_error()))?;
        f.sync_all().map_err(|e| SimError::io(&self.tmp, e))?;
        drop(f);
        std::fs::rename(&self.tmp, &self.path).map_err(|e| SimError::io(&self.path, e))?;
        self.existed = true;
        Ok(self.path.clone())
    }
}

impl Drop for BakeWriter {
    fn drop(&mut self) {
        if !self.existed {
            self.out = None;
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}
