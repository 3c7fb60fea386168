//! Stochastic ray tracing of the late reverberation: rays leave the source uniformly over the
//! sphere, reflect off walls, lintels, furniture, floor and ceiling (energy x (1 - absorption) per
//! band; with the surface's scattering probability the new direction is Lambertian, otherwise
//! specular) and deposit their track length into per-band histograms of the cells they cross.
//!
//! Hybrid rule (as in pyroomacoustics' hybrid simulator): a ray's energy is recorded only once
//! it has been scattered or has made more specular reflections than the image-source order, so
//! the early specular part is not counted twice.
//!
//! Transmission through walls: a ray hitting a wall or lintel with a room behind it sends, with
//! probability [`TRANSMIT_SPLIT`], a ray straight on through it carrying tau / TRANSMIT_SPLIT of
//! its energy per band (tau = 10^(-R/10), R the wall's sound reduction index per band), and
//! reflects as usual. So the receiving room gets, on average, tau times the power incident on
//! the wall and reverberates it with its own absorption: the diffuse-field level difference
//! D = R + 10 log10(A2 / S) follows, band by band. A transmitted ray sends no further ones
//! (two walls: 2R, 70 dB or more down) and counts from its first reflection on: the image
//! sources hold no path through a wall, and its straight part is the transmitted direct sound.
//!
//! Estimator (track length per cell): every room's box is split evenly into cells with edges of at
//! most 2 x `radius` (1 m by default); a ray of energy E travelling a length l inside a cell of
//! free volume V (the box less the furniture in it) adds 4 pi E l / V, which for the direct sound
//! averages to 1 / d^2 (the energy of an arrival of amplitude 1 / d), so histograms are in
//! squared-sample units of the RIR. A receiver reads the trilinear interpolation of the cell
//! centres of its own room (clamped at the room's faces): continuous in its position, and a
//! cell never reaches through a wall, so no visibility test is needed. Every piece of every
//! recorded segment counts (the receiver spheres this replaced counted the chords through 0.5 m
//! spheres only), so 500 rays give the noise that 2 000 gave the spheres, at a quarter of the
//! cost (issue 10; `examples/cold_source.rs`).

use std::sync::Arc;

use rand::Rng;
use rayon::prelude::*;

use crate::scene::geom;
use crate::scene::NUM_BANDS;
use crate::util::rng_from;
use crate::Result;

use super::paths::{transmission_db, xy, Geometry, P3};
use super::{AIR_DB_PER_M, SPEED_OF_SOUND};
use crate::scene::geom::P2;

/// Rays are traced in this many interleaved chunks (in parallel when threads are free).
const CHUNKS: u32 = 8;

/// Probability that a ray hitting a wall with another room behind it sends a transmitted ray
/// on (carrying tau / TRANSMIT_SPLIT of its energy, so the expected transmitted power is
/// tau times the incident power): the engine's [`TraceParams::transmit_split`]. Lower is
/// cheaper and noisier in the receiving room.
pub const TRANSMIT_SPLIT: f64 = 0.1;

/// Length of the pieces a recorded ray segment is split into for the cell estimate (metres).
const SAMPLE_STEP: f64 = 0.5;

/// One ray in flight.
struct Ray {
    o: P3,
    d: P3,
    energy: [f64; NUM_BANDS],
    /// Dropped once every band is below this energy (-60 dB re its start).
    floor: f64,
    travelled: f64,
    /// Specular reflections so far.
    order: u32,
    scattered: bool,
    /// Sent through a wall (it sends no further transmitted rays).
    transmitted: bool,
}

/// Ray tracing parameters.
#[derive(Clone, Copy, Debug)]
pub struct TraceParams {
    pub rays: u32,
    pub radius: f64,
    pub bin_s: f64,
    pub max_time: f64,
    /// Energy is recorded from this specular order on (image-source order + 1), or once scattered.
    pub record_from: u32,
    pub seed: u64,
    /// Probability of sending a transmitted ray through a wall hit ([`TRANSMIT_SPLIT`]; 0 =
    /// walls transmit nothing of the reverberant field).
    pub transmit_split: f64,
}

impl TraceParams {
    /// Histogram bins of a trace: `max_time / bin_s`, rounded up.
    pub fn bins(&self) -> usize {
        (self.max_time / self.bin_s).ceil() as usize
    }

    /// The tracer settings of an audio config (energy recorded past its image-source order),
    /// with `transmit_split` ([`TRANSMIT_SPLIT`] in the engine).
    pub fn from_config(cfg: &super::AudioConfig, transmit_split: f64) -> TraceParams {
        TraceParams {
            rays: cfg.rays,
            radius: cfg.receiver_radius,
            bin_s: cfg.hist_bin,
            max_time: cfg.rir_seconds,
            record_from: cfg.ism_order + 1,
            seed: cfg.seed,
            transmit_split,
        }
    }
}

/// Which cells each receiver's estimate reads and the histogram row each of those cells
/// keeps: a function of the scene's cells and the receivers only (not of the source), built
/// once per scene and shared by every trace of it. Receivers stand at ear height, so most
/// cells are never read and keep no row.
#[derive(Debug)]
pub struct ReceiverMap {
    /// Per receiver: (row, weight) of the cells its trilinear stencil reads with weight > 0,
    /// in stencil order (the order the interpolation adds them in).
    stencils: Vec<Vec<(u32, f64)>>,
    /// Per cell: its row, or `NO_ROW`.
    row_of_cell: Vec<u32>,
    rows: usize,
}

const NO_ROW: u32 = u32::MAX;

impl ReceiverMap {
    pub fn new(cells: &Cells, receivers: &[P3]) -> ReceiverMap {
        let mut row_of_cell = vec![NO_ROW; cells.len()];
        let mut rows = 0u32;
        let stencils = receivers
            .iter()
            .map(|&r| {
                let mut st = Vec::new();
                for &(c, w) in cells.stencil(r).iter().flatten() {
                    if w > 0.0 {
                        if row_of_cell[c] == NO_ROW {
                            row_of_cell[c] = rows;
                            rows += 1;
                        }
                        st.push((row_of_cell[c], w));
                    }
                }
                st
            })
            .collect();
        ReceiverMap {
            stencils,
            row_of_cell,
            rows: rows as usize,
        }
    }

    /// Histogram rows one trace keeps (cells read by some receiver).
    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn num_receivers(&self) -> usize {
        self.stencils.len()
    }
}

/// How histogram values are stored: `q = round(512 * (log2(e) + 64))` in a `u16` (0 = no
/// energy), i.e. energies from 2^-64 to 2^64 with a relative step of 2^(1/512) (at most 0.07 %
/// off), half the bytes of f32. Every trace is stored so, computed or baked, so a baked trace
/// reads exactly what the tracer would have computed. log2 comes from the float's exponent and
/// a table over the top 16 bits of its mantissa (a trace quantizes ~10^5-10^6 values; libm's
/// log2 made that a tenth of the trace's time).
pub fn quantize(e: f32) -> u16 {
    static LOG2_MANTISSA: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    // NaN, zero, negatives; subnormals (< 2^-126) are far below 2^-64.
    let bits = e.to_bits();
    let exp = (bits >> 23) & 0xff;
    if e.is_nan() || e <= 0.0 || exp == 0 {
        return 0;
    }
    if exp == 0xff {
        return u16::MAX;
    }
    let t = LOG2_MANTISSA.get_or_init(|| {
        (0..1u32 << 16)
            .map(|i| (1.0 + (f64::from(i) + 0.5) / 65536.0).log2() as f32)
            .collect()
    });
    let lg = f64::from(exp as i32 - 127) + f64::from(t[((bits >> 7) & 0xffff) as usize]);
    if lg < -64.0 {
        return 0;
    }
    ((lg + 64.0) * 512.0).round().clamp(1.0, 65535.0) as u16
}

/// The energy a stored value stands for (table lookup).
#[inline]
pub fn dequantize(q: u16) -> f32 {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| {
        (0..=u16::MAX)
            .map(|q| {
                if q == 0 {
                    0.0
                } else {
                    (f64::from(q) / 512.0 - 64.0).exp2() as f32
                }
            })
            .collect()
    });
    t[q as usize]
}

/// Where a trace's rows live.
#[derive(Debug)]
enum Rows {
    /// Computed in this process.
    Owned(Vec<u16>),
    /// A source's rows in a memory-mapped bake (`super::bake`).
    Baked {
        store: Arc<super::bake::BakedScene>,
        source: usize,
    },
}

/// The late-energy histograms of one source: per cell row, `bins x NUM_BANDS` values
/// (`[(row * bins + bin) * NUM_BANDS + band]`, quantized: [`quantize`]); a receiver reads the
/// interpolation of its stencil's rows ([`Histograms::receiver`]).
#[derive(Debug)]
pub struct Histograms {
    pub bins: usize,
    pub bin_s: f64,
    map: Arc<ReceiverMap>,
    rows: Rows,
}

impl Histograms {
    /// Histograms over `map` from stored rows (`map.rows() * bins * NUM_BANDS` values).
    pub(crate) fn baked(
        bins: usize,
        bin_s: f64,
        map: Arc<ReceiverMap>,
        store: Arc<super::bake::BakedScene>,
        source: usize,
    ) -> Histograms {
        Histograms {
            bins,
            bin_s,
            map,
            rows: Rows::Baked { store, source },
        }
    }

    /// All rows of this source, quantized.
    pub fn rows(&self) -> &[u16] {
        match &self.rows {
            Rows::Owned(v) => v,
            Rows::Baked { store, source } => store.source_rows(*source),
        }
    }

    /// Receiver `r`'s histogram, `bins x NUM_BANDS` energies (`[bin * NUM_BANDS + band]`).
    pub fn receiver(&self, r: usize) -> Vec<f32> {
        let n = self.bins * NUM_BANDS;
        let rows = self.rows();
        let mut out = vec![0f32; n];
        for &(row, w) in &self.map.stencils[r] {
            let src = &rows[row as usize * n..][..n];
            for (o, &q) in out.iter_mut().zip(src) {
                *o += (w * f64::from(dequantize(q))) as f32;
            }
        }
        out
    }

    pub fn num_receivers(&self) -> usize {
        self.map.num_receivers()
    }

    /// Heap bytes of this trace's rows (a baked trace's rows are mapped from its file: 0).
    pub fn bytes(&self) -> usize {
        match &self.rows {
            Rows::Owned(v) => v.len() * 2,
            Rows::Baked { .. } => 0,
        }
    }
}

/// The cells of the late-energy estimate: each room's box split evenly into cells with edges of
/// at most `2 * radius` (`TraceParams::radius`), so a cell never reaches through a wall.
#[derive(Clone, Debug)]
pub struct Cells {
    /// The `TraceParams::radius` they were built for.
    radius: f64,
    rooms: Vec<RoomCells>,
    /// Per cell: the estimator constant 4 pi / (free volume in m^3).
    k_est: Vec<f64>,
}

#[derive(Clone, Debug)]
struct RoomCells {
    min: P2,
    max: P2,
    n: [usize; 3],
    size: [f64; 3],
    offset: usize,
}

impl Cells {
    pub fn new(g: &Geometry, radius: f64) -> Cells {
        let edge = 2.0 * radius;
        let mut rooms = Vec::with_capacity(g.rooms.len());
        let mut offset = 0;
        for &(min, max, _) in &g.rooms {
            let ext = [max[0] - min[0], max[1] - min[1], g.ceiling];
            let n: [usize; 3] =
                std::array::from_fn(|k| ((ext[k] / edge).ceil() as usize).clamp(1, 4096));
            let size = std::array::from_fn(|k| ext[k] / n[k] as f64);
            rooms.push(RoomCells {
                min,
                max,
                n,
                size,
                offset,
            });
            offset += n[0] * n[1] * n[2];
        }
        let mut k_est = vec![0.0; offset];
        for r in &rooms {
            for iz in 0..r.n[2] {
                for iy in 0..r.n[1] {
                    for ix in 0..r.n[0] {
                        let lo = [
                            r.min[0] + ix as f64 * r.size[0],
                            r.min[1] + iy as f64 * r.size[1],
                            iz as f64 * r.size[2],
                        ];
                        let full = r.size[0] * r.size[1] * r.size[2];
                        // Furniture takes part of the cell's volume.
                        let taken: f64 = g
                            .boxes
                            .iter()
                            .map(|b| {
                                let o = |a0: f64, a1: f64, b0: f64, b1: f64| {
                                    (a1.min(b1) - a0.max(b0)).max(0.0)
                                };
                                o(lo[0], lo[0] + r.size[0], b.min[0], b.max[0])
                                    * o(lo[1], lo[1] + r.size[1], b.min[1], b.max[1])
                                    * o(lo[2], lo[2] + r.size[2], 0.0, b.height)
                            })
                            .sum();
                        let free = (full - taken).max(0.05 * full);
                        k_est[r.offset + (iz * r.n[1] + iy) * r.n[0] + ix] =
                            4.0 * std::f64::consts::PI / free;
                    }
                }
            }
        }
        Cells {
            radius,
            rooms,
            k_est,
        }
    }

    /// The receiver radius these cells were built for.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    pub fn len(&self) -> usize {
        self.k_est.len()
    }

    pub fn is_empty(&self) -> bool {
        self.k_est.is_empty()
    }

    /// The room whose box holds the plan point `p`, trying `hint` first (the first room in
    /// scene order otherwise, as `Geometry::floor_material`).
    #[inline]
    fn room_of(&self, p: P2, hint: usize) -> Option<usize> {
        let inside = |r: &RoomCells| {
            p[0] >= r.min[0] && p[0] <= r.max[0] && p[1] >= r.min[1] && p[1] <= r.max[1]
        };
        if self.rooms.get(hint).is_some_and(inside) {
            return Some(hint);
        }
        self.rooms.iter().position(inside)
    }

    /// The cell of point `p` inside room `room`.
    #[inline]
    fn cell_in(&self, room: usize, p: P3) -> usize {
        let r = &self.rooms[room];
        let i = |v: f64, lo: f64, k: usize| (((v - lo) / r.size[k]) as usize).min(r.n[k] - 1);
        let (ix, iy, iz) = (
            i(p[0].max(r.min[0]), r.min[0], 0),
            i(p[1].max(r.min[1]), r.min[1], 1),
            i(p[2].max(0.0), 0.0, 2),
        );
        r.offset + (iz * r.n[1] + iy) * r.n[0] + ix
    }

    /// The largest distance between a receiver and a point of a cell its stencil reads
    /// (1.5 cell diagonals of the largest cell).
    pub fn support(&self) -> f64 {
        self.rooms
            .iter()
            .map(|r| 1.5 * (r.size[0].powi(2) + r.size[1].powi(2) + r.size[2].powi(2)).sqrt())
            .fold(0.0, f64::max)
    }

    /// The cell of `p`, if it lies in a room.
    pub fn cell_of(&self, p: P3) -> Option<usize> {
        self.room_of(xy(p), 0).map(|room| self.cell_in(room, p))
    }

    /// Trilinear interpolation between the centres of the cells of `p`'s room (clamped at
    /// the room's faces, so no weight crosses a wall): eight (cell, weight) pairs, or none
    /// outside every room. The estimate then varies continuously with the receiver's place.
    pub fn stencil(&self, p: P3) -> Option<[(usize, f64); 8]> {
        let room = self.room_of(xy(p), 0)?;
        let r = &self.rooms[room];
        let lo = [r.min[0], r.min[1], 0.0];
        let axis = |k: usize| {
            let f = ((p[k] - lo[k]) / r.size[k] - 0.5).clamp(0.0, (r.n[k] - 1) as f64);
            let i0 = (f as usize).min(r.n[k] - 1);
            let i1 = (i0 + 1).min(r.n[k] - 1);
            (i0, i1, f - i0 as f64)
        };
        let (x, y, z) = (axis(0), axis(1), axis(2));
        let id = |ix: usize, iy: usize, iz: usize| r.offset + (iz * r.n[1] + iy) * r.n[0] + ix;
        let mut out = [(0, 0.0); 8];
        for (k, o) in out.iter_mut().enumerate() {
            let (bx, by, bz) = (k & 1 == 1, k & 2 == 2, k & 4 == 4);
            let w = if bx { x.2 } else { 1.0 - x.2 }
                * if by { y.2 } else { 1.0 - y.2 }
                * if bz { z.2 } else { 1.0 - z.2 };
            *o = (
                id(
                    if bx { x.1 } else { x.0 },
                    if by { y.1 } else { y.0 },
                    if bz { z.1 } else { z.0 },
                ),
                w,
            );
        }
        Some(out)
    }
}

/// A uniform plan grid over the surfaces (panels and boxes) for ray queries.
struct Accel {
    origin: [f64; 2],
    cell: f64,
    cols: usize,
    rows: usize,
    /// Item ids per cell: `i < panels` is panel i, otherwise box `i - panels`.
    cells: Vec<Vec<u32>>,
    panels: usize,
    /// Total items; few enough (`small`) and testing them all beats the traversal.
    items: u32,
    small: bool,
}

impl Accel {
    fn new(g: &Geometry) -> Accel {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut grow = |p: [f64; 2]| {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        };
        for (rmin, rmax, _) in &g.rooms {
            grow(*rmin);
            grow(*rmax);
        }
        for w in &g.panels {
            grow(w.a);
            grow(w.b);
        }
        let cell = 1.0;
        lo = [lo[0] - 0.5, lo[1] - 0.5];
        hi = [hi[0] + 0.5, hi[1] + 0.5];
        let cols = ((hi[0] - lo[0]) / cell).ceil().max(1.0) as usize;
        let rows = ((hi[1] - lo[1]) / cell).ceil().max(1.0) as usize;
        let mut cells = vec![Vec::new(); cols * rows];
        let cidx = |x: f64, y: f64| -> (usize, usize) {
            (
                (((x - lo[0]) / cell).floor().max(0.0) as usize).min(cols - 1),
                (((y - lo[1]) / cell).floor().max(0.0) as usize).min(rows - 1),
            )
        };
        let add_box = |min: [f64; 2], max: [f64; 2], id: u32, cells: &mut Vec<Vec<u32>>| {
            let (c0, r0) = cidx(min[0] - 1e-6, min[1] - 1e-6);
            let (c1, r1) = cidx(max[0] + 1e-6, max[1] + 1e-6);
            for r in r0..=r1 {
                for c in c0..=c1 {
                    cells[r * cols + c].push(id);
                }
            }
        };
        // Panels: conservatively, every cell of the segment's bounding box that the segment
        // passes within half a diagonal of.
        for (i, w) in g.panels.iter().enumerate() {
            let (c0, r0) = cidx(w.a[0].min(w.b[0]) - 1e-6, w.a[1].min(w.b[1]) - 1e-6);
            let (c1, r1) = cidx(w.a[0].max(w.b[0]) + 1e-6, w.a[1].max(w.b[1]) + 1e-6);
            for r in r0..=r1 {
                for c in c0..=c1 {
                    let centre = [
                        lo[0] + (c as f64 + 0.5) * cell,
                        lo[1] + (r as f64 + 0.5) * cell,
                    ];
                    if geom::point_segment_dist(centre, w.a, w.b) <= cell * 0.7072 {
                        cells[r * cols + c].push(i as u32);
                    }
                }
            }
        }
        let np = g.panels.len();
        for (b, bx) in g.boxes.iter().enumerate() {
            add_box(bx.min, bx.max, (np + b) as u32, &mut cells);
        }
        Accel {
            origin: lo,
            cell,
            cols,
            rows,
            cells,
            panels: np,
            items: (np + g.boxes.len()) as u32,
            small: np + g.boxes.len() <= 12,
        }
    }
}

/// Tests one item against the ray; updates `best`.
#[inline]
fn test_item(g: &Geometry, acc: &Accel, id: u32, o: P3, d: P3, best: &mut Option<Hit>) {
    let mut take = |t: f64, n: P3, m: usize, panel: bool| {
        if t > 1e-9 && best.is_none_or(|b| t < b.0) {
            *best = Some((t, n, m, panel));
        }
    };
    let dp = xy(d);
    let face_normal = |a: [f64; 2], b: [f64; 2]| {
        let s = geom::sub(b, a);
        let l = geom::norm(s);
        let mut n = [-s[1] / l, s[0] / l, 0.0];
        if n[0] * d[0] + n[1] * d[1] > 0.0 {
            n = [-n[0], -n[1], 0.0];
        }
        n
    };
    let id = id as usize;
    if id < acc.panels {
        let w = &g.panels[id];
        if let Some((t, _)) = geom::ray_segment(xy(o), dp, w.a, w.b) {
            let z = o[2] + t * d[2];
            if z >= w.z0 && z <= w.z1 {
                take(t, face_normal(w.a, w.b), w.material, true);
            }
        }
        return;
    }
    let b = &g.boxes[id - acc.panels];
    for (a, c) in geom::rect_edges(b.min, b.max) {
        if let Some((t, _)) = geom::ray_segment(xy(o), dp, a, c) {
            let z = o[2] + t * d[2];
            if (0.0..=b.height).contains(&z) {
                take(t, face_normal(a, c), b.material, false);
            }
        }
    }
    if d[2] < 0.0 && o[2] > b.height {
        let t = (b.height - o[2]) / d[2];
        let p = [o[0] + t * d[0], o[1] + t * d[1]];
        if geom::point_in_rect(p, b.min, b.max) {
            take(t, [0.0, 0.0, 1.0], b.material, false);
        }
    }
}

/// A ray's hit: (t, unit normal facing the ray, material index (`usize::MAX` when the ray
/// leaves the scene through a missing floor), whether the surface is a panel (wall or lintel)).
type Hit = (f64, P3, usize, bool);

/// First surface hit by the ray o + t d (t > 0).
fn first_hit(g: &Geometry, acc: &Accel, o: P3, d: P3) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    // Floor and ceiling bound the plan traversal.
    if d[2] < 0.0 {
        let t = -o[2] / d[2];
        let p = [o[0] + t * d[0], o[1] + t * d[1]];
        best = Some((
            t,
            [0.0, 0.0, 1.0],
            g.floor_material(p).unwrap_or(usize::MAX),
            false,
        ));
    } else if d[2] > 0.0 {
        best = Some((
            (g.ceiling - o[2]) / d[2],
            [0.0, 0.0, -1.0],
            g.ceiling_material,
            false,
        ));
    }
    if acc.small {
        for id in 0..acc.items {
            test_item(g, acc, id, o, d, &mut best);
        }
        return best;
    }
    // Amanatides-Woo traversal of the plan grid.
    let fx = (o[0] - acc.origin[0]) / acc.cell;
    let fy = (o[1] - acc.origin[1]) / acc.cell;
    if fx < 0.0 || fy < 0.0 || fx >= acc.cols as f64 || fy >= acc.rows as f64 {
        return best;
    }
    let (mut cx, mut cy) = (fx as i64, fy as i64);
    let step = |v: f64| if v > 0.0 { 1i64 } else { -1 };
    let (sx, sy) = (step(d[0]), step(d[1]));
    let inf = f64::INFINITY;
    let tdx = if d[0].abs() > 1e-15 {
        acc.cell / d[0].abs()
    } else {
        inf
    };
    let tdy = if d[1].abs() > 1e-15 {
        acc.cell / d[1].abs()
    } else {
        inf
    };
    let next = |f: f64, c: i64, s: i64, dv: f64| -> f64 {
        if dv.abs() <= 1e-15 {
            inf
        } else {
            let edge = if s > 0 { (c + 1) as f64 } else { c as f64 };
            (edge - f) * acc.cell / dv
        }
    };
    let mut tx = next(fx, cx, sx, d[0]);
    let mut ty = next(fy, cy, sy, d[1]);
    loop {
        for &id in &acc.cells[cy as usize * acc.cols + cx as usize] {
            test_item(g, acc, id, o, d, &mut best);
        }
        let t_exit = tx.min(ty);
        if best.is_some_and(|b| b.0 <= t_exit) || t_exit == inf {
            return best;
        }
        if tx < ty {
            cx += sx;
            tx += tdx;
        } else {
            cy += sy;
            ty += tdy;
        }
        if cx < 0 || cy < 0 || cx >= acc.cols as i64 || cy >= acc.rows as i64 {
            return best;
        }
    }
}

fn random_unit(rng: &mut impl Rng) -> P3 {
    let z: f64 = rng.random_range(-1.0..1.0);
    let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    [r * phi.cos(), r * phi.sin(), z]
}

/// A cosine-weighted direction around the unit normal `n`.
fn lambert(rng: &mut impl Rng, n: P3) -> P3 {
    let v = random_unit(rng);
    let s = [n[0] + v[0], n[1] + v[1], n[2] + v[2]];
    let l = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
    if l < 1e-9 {
        n
    } else {
        [s[0] / l, s[1] / l, s[2] / l]
    }
}

/// Traces `p.rays` rays from `source` and returns the late-energy histograms of the cells of
/// all `receivers` (building the scene's cells first: `SceneAcoustics` keeps them instead).
/// `Err(Interrupted)` when an interrupt is requested (Ctrl-C: `util::check_interrupt`, polled
/// once per ray), so a partial trace never reaches a cache.
pub fn trace(g: &Geometry, source: P3, receivers: &[P3], p: &TraceParams) -> Result<Histograms> {
    let cells = Cells::new(g, p.radius);
    let map = Arc::new(ReceiverMap::new(&cells, receivers));
    trace_in(g, &cells, &map, source, p)
}

/// [`trace`] with the scene's cells (built by `Cells::new(g, p.radius)`) and its receivers'
/// map over them given.
pub fn trace_in(
    g: &Geometry,
    cells: &Cells,
    map: &Arc<ReceiverMap>,
    source: P3,
    p: &TraceParams,
) -> Result<Histograms> {
    debug_assert_eq!(cells.radius, p.radius, "cells built for another radius");
    debug_assert_eq!(
        cells.len(),
        map.row_of_cell.len(),
        "map built over other cells"
    );
    let bins = p.bins();
    let row = &map.row_of_cell;
    let rows = map.rows;
    if p.rays == 0 || rows == 0 {
        return Ok(Histograms {
            bins,
            bin_s: p.bin_s,
            map: map.clone(),
            rows: Rows::Owned(vec![0; rows * bins * NUM_BANDS]),
        });
    }
    let accel = Accel::new(g);
    let max_len = p.max_time * SPEED_OF_SOUND;
    let e0 = 1.0 / f64::from(p.rays);
    // Air absorption (energy) at each bin's centre time, per band.
    let air: Vec<[f64; NUM_BANDS]> = (0..bins)
        .map(|i| {
            let dist = (i as f64 + 0.5) * p.bin_s * SPEED_OF_SOUND;
            std::array::from_fn(|b| {
                (-AIR_DB_PER_M[b] * std::f64::consts::LN_10 / 10.0 * dist).exp()
            })
        })
        .collect();
    let key = [
        source[0].to_bits(),
        source[1].to_bits(),
        source[2].to_bits(),
    ];
    // Per material, the energy transmission coefficient per band of a panel made of it.
    let tau: Vec<[f64; NUM_BANDS]> = g
        .transmission_db
        .iter()
        .map(|&m| {
            let r = transmission_db(m);
            std::array::from_fn(|b| 10f64.powf(-r[b] / 10.0))
        })
        .collect();
    let trace_chunk = |chunk: u32, data: &mut [f32]| -> Result<()> {
        let mut pending: Vec<Ray> = Vec::new();
        for ray in (chunk..p.rays).step_by(CHUNKS as usize) {
            crate::util::check_interrupt()?;
            let mut rng = rng_from(&[p.seed, 0xACu64, key[0], key[1], key[2], u64::from(ray)]);
            pending.push(Ray {
                o: source,
                d: random_unit(&mut rng),
                energy: [e0; NUM_BANDS],
                floor: e0 * 1e-6,
                travelled: 0.0,
                order: 0,
                scattered: false,
                transmitted: false,
            });
            // The ray, then the rays it sent through walls (in order: deterministic).
            while let Some(mut ray) = pending.pop() {
                while ray.travelled < max_len {
                    let Some((t, n, mat, panel)) = first_hit(g, &accel, ray.o, ray.d) else {
                        break;
                    };
                    let (o, d) = (ray.o, ray.d);
                    let seg = t.min(max_len - ray.travelled);
                    // The image sources hold the specular paths up to their order, but none
                    // through a wall: a transmitted ray counts from its first reflection on (its
                    // straight part is the transmitted direct sound of `direct_arrivals`).
                    if ray.scattered
                        || ray.order >= p.record_from
                        || (ray.transmitted && ray.order >= 1)
                    {
                        // Track-length estimate of the energy density per cell: the segment
                        // is split into `k` equal pieces, each deposited at a point drawn
                        // uniformly within it (an unbiased estimate of the integral of the
                        // segment's path length over cells and time bins).
                        let k = (seg / SAMPLE_STEP).ceil().max(1.0);
                        let piece = seg / k;
                        let u: f64 = rng.random();
                        let mut room = usize::MAX;
                        for j in 0..k as usize {
                            let s = (j as f64 + u) * piece;
                            let at = [o[0] + s * d[0], o[1] + s * d[1], o[2] + s * d[2]];
                            let Some(rm) = cells.room_of(xy(at), room) else {
                                continue;
                            };
                            room = rm;
                            let bin = ((ray.travelled + s) / SPEED_OF_SOUND / p.bin_s) as usize;
                            if bin >= bins {
                                break;
                            }
                            let c = cells.cell_in(rm, at);
                            if row[c] == NO_ROW {
                                continue;
                            }
                            let base = (row[c] as usize * bins + bin) * NUM_BANDS;
                            let l = piece * cells.k_est[c];
                            let a = &air[bin];
                            for b in 0..NUM_BANDS {
                                data[base + b] += (ray.energy[b] * l * a[b]) as f32;
                            }
                        }
                    }
                    if seg < t || mat == usize::MAX {
                        break;
                    }
                    ray.travelled += t;
                    let hit = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                    // Through a wall into another room: with probability TRANSMIT_SPLIT a
                    // transmitted ray carries tau / TRANSMIT_SPLIT of the incident energy on
                    // (an unbiased estimate of the transmitted power); it sends none further.
                    if panel && !ray.transmitted {
                        let beyond = [hit[0] - 1e-6 * n[0], hit[1] - 1e-6 * n[1], hit[2]];
                        if p.transmit_split > 0.0
                            && g.contains(beyond)
                            && rng.random::<f64>() < p.transmit_split
                        {
                            let energy: [f64; NUM_BANDS] = std::array::from_fn(|k| {
                                ray.energy[k] * tau[mat][k] / p.transmit_split
                            });
                            // Dropped, like the ray that sent it, 60 dB below where the
                            // receiving room starts: the energy this wall would pass at the
                            // ray's start (a floor relative to its own, already decayed,
                            // energy kept late transmissions alive 60 dB below anything heard
                            // in that room and tripled the cost of a trace).
                            let tau_top = tau[mat].iter().fold(0.0f64, |m, &t| m.max(t));
                            pending.push(Ray {
                                o: [hit[0] - 1e-7 * n[0], hit[1] - 1e-7 * n[1], hit[2]],
                                d,
                                energy,
                                floor: ray.floor * tau_top / p.transmit_split,
                                travelled: ray.travelled,
                                order: ray.order,
                                scattered: ray.scattered,
                                transmitted: true,
                            });
                        }
                    }
                    let a = &g.absorption[mat];
                    let s = &g.scattering[mat];
                    for (e, a) in ray.energy.iter_mut().zip(a) {
                        *e *= 1.0 - a;
                    }
                    // Below -60 dB in every band (the usual RIR dynamic range) the ray is dropped.
                    if ray.energy.iter().all(|&e| e < ray.floor) {
                        break;
                    }
                    let s_mean = s.iter().sum::<f64>() / NUM_BANDS as f64;
                    if s_mean > 0.0 && rng.random::<f64>() < s_mean {
                        ray.d = lambert(&mut rng, n);
                        ray.scattered = true;
                    } else {
                        let dn = d[0] * n[0] + d[1] * n[1] + d[2] * n[2];
                        ray.d = [
                            d[0] - 2.0 * dn * n[0],
                            d[1] - 2.0 * dn * n[1],
                            d[2] - 2.0 * dn * n[2],
                        ];
                    }
                    ray.order += 1;
                    ray.o = [
                        hit[0] + 1e-7 * n[0],
                        hit[1] + 1e-7 * n[1],
                        hit[2] + 1e-7 * n[2],
                    ];
                }
            }
        }
        Ok(())
    };
    // Fixed chunks (independent of the thread count), summed in chunk order: deterministic.
    let parts: Vec<Vec<f32>> = (0..CHUNKS)
        .into_par_iter()
        .map(|c| {
            let mut d = vec![0f32; rows * bins * NUM_BANDS];
            trace_chunk(c, &mut d)?;
            Ok(d)
        })
        .collect::<Result<_>>()?;
    let mut cdata = vec![0f32; rows * bins * NUM_BANDS];
    for part in &parts {
        for (a, b) in cdata.iter_mut().zip(part) {
            *a += b;
        }
    }
    // The stencil reaches up to 1.5 cells from the receiver, so energy can show up to
    // `Cells::support` / c before it would at a point (the RIR drops what comes before the
    // first arrival: `render_rir_with_tail`).
    Ok(Histograms {
        bins,
        bin_s: p.bin_s,
        map: map.clone(),
        rows: Rows::Owned(cdata.into_iter().map(quantize).collect()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Scene;

    fn params(record_from: u32) -> TraceParams {
        TraceParams {
            rays: 3000,
            radius: 0.5,
            bin_s: 0.004,
            max_time: 0.3,
            record_from,
            seed: 1,
            transmit_split: TRANSMIT_SPLIT,
        }
    }

    #[test]
    fn grid_traversal_finds_the_same_first_hit_as_brute_force() {
        use crate::scene::generate::{generate, LayoutKind};
        let s = generate(LayoutKind::Apartment, 2, "a").unwrap();
        let g = Geometry::new(&s);
        let acc = Accel::new(&g);
        let n_items = (acc.panels + g.boxes.len()) as u32;
        let (lo, hi) = s.bounds();
        let mut rng = rng_from(&[7]);
        let mut hits = 0;
        for _ in 0..3000 {
            let o = [
                rng.random_range(lo[0]..hi[0]),
                rng.random_range(lo[1]..hi[1]),
                rng.random_range(0.1..s.ceiling_height - 0.1),
            ];
            let d = random_unit(&mut rng);
            let fast = first_hit(&g, &acc, o, d);
            let mut slow = None;
            if d[2] < 0.0 {
                let t = -o[2] / d[2];
                let p = [o[0] + t * d[0], o[1] + t * d[1]];
                slow = Some((
                    t,
                    [0.0, 0.0, 1.0],
                    g.floor_material(p).unwrap_or(usize::MAX),
                    false,
                ));
            } else if d[2] > 0.0 {
                slow = Some((
                    (g.ceiling - o[2]) / d[2],
                    [0.0, 0.0, -1.0],
                    g.ceiling_material,
                    false,
                ));
            }
            for id in 0..n_items {
                test_item(&g, &acc, id, o, d, &mut slow);
            }
            let (f, sl) = (fast.unwrap(), slow.unwrap());
            assert!(
                (f.0 - sl.0).abs() < 1e-9,
                "{o:?} {d:?}: {} vs {}",
                f.0,
                sl.0
            );
            assert_eq!((f.2, f.3), (sl.2, sl.3));
            hits += 1;
        }
        assert_eq!(hits, 3000);
    }

    #[test]
    fn quantized_energies_stay_within_their_step() {
        assert_eq!(quantize(0.0), 0);
        assert_eq!(quantize(-1.0), 0);
        assert_eq!(dequantize(0), 0.0);
        assert_eq!(quantize(2f32.powi(-70)), 0, "below the range: no energy");
        let mut worst = 0f64;
        for k in 0..20000 {
            let e = (f64::from(k) / 20000.0 * 100.0 - 63.0).exp2() as f32;
            let back = dequantize(quantize(e));
            worst = worst.max((f64::from(back) / f64::from(e) - 1.0).abs());
        }
        // Half a step of 2^(1/512) (6.77e-4), plus half a mantissa bucket of 2^-16 and f32
        // rounding.
        assert!(worst < 7.0e-4, "{worst}");
        assert!(worst > 5e-4, "{worst}: the step is coarser than that");
    }

    #[test]
    fn direct_energy_matches_inverse_square_in_free_field() {
        let s = Scene::shoebox(40.0, 40.0, 40.0, 1.0, 0.0).unwrap();
        let g = Geometry::new(&s);
        let src = [20.0, 20.0, 20.0];
        let rec = [[23.0, 20.0, 20.0], [26.0, 20.0, 20.0]];
        let mut p = params(0);
        p.rays = 40000;
        let h = trace(&g, src, &rec, &p).unwrap();
        let e: Vec<f64> = (0..2)
            .map(|i| {
                h.receiver(i)
                    .iter()
                    .step_by(NUM_BANDS)
                    .map(|&v| f64::from(v))
                    .sum()
            })
            .collect();
        assert!((e[0] * 9.0 - 1.0).abs() < 0.15, "{e:?}");
        assert!((e[1] * 36.0 - 1.0).abs() < 0.3, "{e:?}");
        // The direct sound reaches the cells around the receiver from (distance - support) / c
        // on, and no earlier (a point receiver: distance / c).
        let first = h.receiver(0).iter().position(|&v| v > 0.0).unwrap() / NUM_BANDS;
        let support = Cells::new(&g, p.radius).support();
        let bin = |d: f64| (d / SPEED_OF_SOUND / 0.004) as usize;
        assert!(
            first >= bin(3.0 - support) && first <= bin(3.0),
            "first bin {first}, support {support} m"
        );
        // The hybrid rule: from order 1 on, the fully absorbing room records nothing.
        p.record_from = 1;
        assert!(trace(&g, src, &rec, &p)
            .unwrap()
            .rows()
            .iter()
            .all(|&v| v == 0));
    }

    #[test]
    fn reverberant_energy_decays_and_respects_absorption() {
        let rec = [[4.0, 3.0, 1.5]];
        let src = [2.0, 2.0, 1.5];
        let tot = |a: f64| {
            let s = Scene::shoebox(6.0, 5.0, 3.0, a, 0.0).unwrap();
            let g = Geometry::new(&s);
            let h = trace(&g, src, &rec, &params(1)).unwrap();
            let r0 = h.receiver(0);
            let band = |lo: usize, hi: usize| -> f64 {
                (lo..hi).map(|b| f64::from(r0[b * NUM_BANDS + 3])).sum()
            };
            (band(10, 30), band(50, 70))
        };
        let (early, late) = tot(0.2);
        assert!(early > late * 2.0, "early {early} late {late}");
        let (early_hi, _) = tot(0.6);
        assert!(
            early_hi < early,
            "more absorption must lower the reverberant energy"
        );
    }
}
