//! Stochastic ray tracing of the late reverberation: rays leave the source uniformly over the
//! sphere, reflect off walls, lintels, furniture, floor and ceiling (energy x (1 - absorption) per
//! band; with the surface's scattering probability the new direction is Lambertian, otherwise
//! specular) and deposit energy into per-band histograms of every receiver sphere they cross.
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
//! Estimator: a ray of energy E crossing a sphere of radius R along a chord of length l adds
//! E * l / V * 4 pi = 3 E l / R^3, which for the direct sound averages to 1 / d^2 (the energy
//! of an arrival of amplitude 1 / d): histograms are in squared-sample units of the RIR.
//!
//! Receivers next to a wall: a sphere may reach through a wall (nodes stand 0.25 m from walls,
//! the sphere's radius is 0.5 m). A chord counts only if its midpoint sees the receiver (no
//! panel between them), so no energy from the far side of a wall is recorded; the estimator is
//! then divided by the fraction of the sphere's volume that rays on the receiver's side can
//! reach (not behind a panel, not inside furniture, between floor and ceiling), which keeps
//! the diffuse-field level of such receivers unbiased.

use rand::Rng;
use rayon::prelude::*;

use crate::scene::geom;
use crate::scene::NUM_BANDS;
use crate::util::rng_from;

use super::paths::{transmission_db, xy, Geometry, P3};
use super::{AIR_DB_PER_M, SPEED_OF_SOUND};

/// Rays are traced in this many interleaved chunks (in parallel when threads are free).
const CHUNKS: u32 = 8;

/// Probability that a ray hitting a wall with another room behind it sends a transmitted ray
/// on (carrying tau / TRANSMIT_SPLIT of its energy, so the expected transmitted power is
/// tau times the incident power): the engine's [`TraceParams::transmit_split`]. Lower is
/// cheaper and noisier in the receiving room.
pub const TRANSMIT_SPLIT: f64 = 0.1;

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

/// Energy histograms: `data[(receiver * bins + bin) * NUM_BANDS + band]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Histograms {
    pub bins: usize,
    pub bin_s: f64,
    pub data: Vec<f32>,
}

impl Histograms {
    pub fn receiver(&self, r: usize) -> &[f32] {
        let n = self.bins * NUM_BANDS;
        &self.data[r * n..(r + 1) * n]
    }
    pub fn bytes(&self) -> usize {
        self.data.len() * 4
    }
}

/// A uniform grid over the receivers' plan positions for segment queries.
struct ReceiverGrid {
    origin: [f64; 2],
    cell: f64,
    cols: usize,
    rows: usize,
    cells: Vec<Vec<u32>>,
}

impl ReceiverGrid {
    fn new(receivers: &[P3], cell: f64) -> ReceiverGrid {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in receivers {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if receivers.is_empty() {
            lo = [0.0; 2];
            hi = [0.0; 2];
        }
        let cols = ((hi[0] - lo[0]) / cell).floor() as usize + 1;
        let rows = ((hi[1] - lo[1]) / cell).floor() as usize + 1;
        let mut cells = vec![Vec::new(); cols * rows];
        for (i, p) in receivers.iter().enumerate() {
            let c = ((p[0] - lo[0]) / cell).floor() as usize;
            let r = ((p[1] - lo[1]) / cell).floor() as usize;
            cells[r.min(rows - 1) * cols + c.min(cols - 1)].push(i as u32);
        }
        ReceiverGrid {
            origin: lo,
            cell,
            cols,
            rows,
            cells,
        }
    }

    /// Calls `f` for every receiver in a cell within `r` of the plan segment a-b (a superset of
    /// the receivers whose sphere the segment can cross), row by row.
    fn for_each_near(&self, a: [f64; 2], b: [f64; 2], r: f64, mut f: impl FnMut(u32)) {
        let cy = |y: f64| ((y - self.origin[1]) / self.cell).floor();
        let y_lo = a[1].min(b[1]) - r;
        let y_hi = a[1].max(b[1]) + r;
        let r0 = cy(y_lo).max(0.0);
        let r1 = cy(y_hi).min(self.rows as f64 - 1.0);
        if r1 < r0 {
            return;
        }
        let dy = b[1] - a[1];
        for row in r0 as usize..=r1 as usize {
            // Part of the segment whose y lies in this row's band widened by r.
            let band_lo = self.origin[1] + row as f64 * self.cell - r;
            let band_hi = band_lo + self.cell + 2.0 * r;
            let (t0, t1) = if dy.abs() < 1e-12 {
                (0.0, 1.0)
            } else {
                let (u, v) = ((band_lo - a[1]) / dy, (band_hi - a[1]) / dy);
                (u.min(v).max(0.0), u.max(v).min(1.0))
            };
            if t1 < t0 {
                continue;
            }
            let xa = a[0] + t0 * (b[0] - a[0]);
            let xb = a[0] + t1 * (b[0] - a[0]);
            let cx = |x: f64| ((x - self.origin[0]) / self.cell).floor();
            let c0 = cx(xa.min(xb) - r).max(0.0);
            let c1 = cx(xa.max(xb) + r).min(self.cols as f64 - 1.0);
            if c1 < c0 {
                continue;
            }
            for c in c0 as usize..=c1 as usize {
                for &i in &self.cells[row * self.cols + c] {
                    f(i);
                }
            }
        }
    }
}

/// Per receiver: the panels that cut its sphere, and the estimator constant divided by the
/// reachable fraction of the sphere's volume.
struct ReceiverVis {
    near: Vec<Vec<u32>>,
    k_est: Vec<f64>,
}

/// Whether the segment p-q crosses panel `w` (the open segment, as in `Geometry::blocked`).
#[inline]
fn crosses_panel(w: &super::paths::Panel, p: P3, q: P3) -> bool {
    match geom::segment_intersection(xy(p), xy(q), w.a, w.b) {
        Some((t, _)) if t > 1e-9 && t < 1.0 - 1e-9 => {
            let z = p[2] + t * (q[2] - p[2]);
            z >= w.z0 && z <= w.z1
        }
        _ => false,
    }
}

impl ReceiverVis {
    fn new(g: &Geometry, receivers: &[P3], r: f64) -> ReceiverVis {
        // Sample points of the sphere: cell centres of an 11^3 grid over its bounding cube.
        const N: usize = 11;
        let offsets: Vec<P3> = (0..N * N * N)
            .filter_map(|i| {
                let f = |k: usize| ((k as f64 + 0.5) / N as f64 * 2.0 - 1.0) * r;
                let p = [f(i % N), f(i / N % N), f(i / (N * N))];
                (p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= r * r).then_some(p)
            })
            .collect();
        let k0 = 3.0 / (r * r * r);
        let mut near = Vec::with_capacity(receivers.len());
        let mut k_est = Vec::with_capacity(receivers.len());
        for &c in receivers {
            let panels: Vec<u32> = g
                .panels
                .iter()
                .enumerate()
                .filter(|(_, w)| {
                    geom::point_segment_dist(xy(c), w.a, w.b) < r
                        && w.z0 < c[2] + r
                        && w.z1 > c[2] - r
                })
                .map(|(i, _)| i as u32)
                .collect();
            let boxes: Vec<usize> = (0..g.boxes.len())
                .filter(|&b| {
                    let bx = &g.boxes[b];
                    let q = [
                        c[0].clamp(bx.min[0], bx.max[0]),
                        c[1].clamp(bx.min[1], bx.max[1]),
                    ];
                    geom::dist(q, xy(c)) < r && bx.height > c[2] - r
                })
                .collect();
            let open = c[2] - r > 0.0 && c[2] + r < g.ceiling;
            let frac = if panels.is_empty() && boxes.is_empty() && open {
                1.0
            } else {
                let seen = offsets
                    .iter()
                    .filter(|o| {
                        let p = [c[0] + o[0], c[1] + o[1], c[2] + o[2]];
                        p[2] > 0.0
                            && p[2] < g.ceiling
                            && !boxes.iter().any(|&b| {
                                let bx = &g.boxes[b];
                                geom::point_in_rect(xy(p), bx.min, bx.max) && p[2] < bx.height
                            })
                            && !panels
                                .iter()
                                .any(|&i| crosses_panel(&g.panels[i as usize], c, p))
                    })
                    .count();
                (seen as f64 / offsets.len() as f64).max(0.05)
            };
            near.push(panels);
            k_est.push(k0 / frac);
        }
        ReceiverVis { near, k_est }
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

/// Traces `p.rays` rays from `source` and returns the energy histograms of all `receivers`.
pub fn trace(g: &Geometry, source: P3, receivers: &[P3], p: &TraceParams) -> Histograms {
    let bins = (p.max_time / p.bin_s).ceil() as usize;
    let mut data = vec![0f32; receivers.len() * bins * NUM_BANDS];
    if p.rays == 0 || receivers.is_empty() {
        return Histograms {
            bins,
            bin_s: p.bin_s,
            data,
        };
    }
    let grid = ReceiverGrid::new(receivers, p.radius.max(0.25));
    let accel = Accel::new(g);
    let r = p.radius;
    let r2 = r * r;
    let vis = ReceiverVis::new(g, receivers, r);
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
    let trace_chunk = |chunk: u32, data: &mut [f32]| {
        let mut pending: Vec<Ray> = Vec::new();
        for ray in (chunk..p.rays).step_by(CHUNKS as usize) {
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
                        let q = [o[0] + seg * d[0], o[1] + seg * d[1], o[2] + seg * d[2]];
                        let travelled = ray.travelled;
                        let energy = &ray.energy;
                        grid.for_each_near(xy(o), xy(q), r, |i| {
                            let c = receivers[i as usize];
                            let w = [c[0] - o[0], c[1] - o[1], c[2] - o[2]];
                            let tc = w[0] * d[0] + w[1] * d[1] + w[2] * d[2];
                            let dd = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - tc * tc;
                            if dd >= r2 {
                                return;
                            }
                            let half = (r2 - dd).sqrt();
                            let (a, b) = ((tc - half).max(0.0), (tc + half).min(seg));
                            if b <= a {
                                return;
                            }
                            let at = travelled + 0.5 * (a + b);
                            let bin = (at / SPEED_OF_SOUND / p.bin_s) as usize;
                            if bin >= bins {
                                return;
                            }
                            let near = &vis.near[i as usize];
                            if !near.is_empty() {
                                let tm = 0.5 * (a + b);
                                let m = [o[0] + tm * d[0], o[1] + tm * d[1], o[2] + tm * d[2]];
                                if near
                                    .iter()
                                    .any(|&w| crosses_panel(&g.panels[w as usize], m, c))
                                {
                                    return;
                                }
                            }
                            let base = ((i as usize) * bins + bin) * NUM_BANDS;
                            let l = (b - a) * vis.k_est[i as usize];
                            let a = &air[bin];
                            for k in 0..NUM_BANDS {
                                data[base + k] += (energy[k] * l * a[k]) as f32;
                            }
                        });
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
                            let top = energy.iter().fold(0.0f64, |m, &e| m.max(e));
                            pending.push(Ray {
                                o: [hit[0] - 1e-7 * n[0], hit[1] - 1e-7 * n[1], hit[2]],
                                d,
                                energy,
                                floor: top * 1e-6,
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
    };
    // Fixed chunks (independent of the thread count), summed in chunk order: deterministic.
    let parts: Vec<Vec<f32>> = (0..CHUNKS)
        .into_par_iter()
        .map(|c| {
            let mut d = vec![0f32; data.len()];
            trace_chunk(c, &mut d);
            d
        })
        .collect();
    for part in &parts {
        for (a, b) in data.iter_mut().zip(part) {
            *a += b;
        }
    }
    Histograms {
        bins,
        bin_s: p.bin_s,
        data,
    }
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
    fn direct_energy_matches_inverse_square_in_free_field() {
        let s = Scene::shoebox(40.0, 40.0, 40.0, 1.0, 0.0).unwrap();
        let g = Geometry::new(&s);
        let src = [20.0, 20.0, 20.0];
        let rec = [[23.0, 20.0, 20.0], [26.0, 20.0, 20.0]];
        let mut p = params(0);
        p.rays = 40000;
        let h = trace(&g, src, &rec, &p);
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
        // Arrival bin = distance / c.
        let first = h.receiver(0).iter().position(|&v| v > 0.0).unwrap() / NUM_BANDS;
        assert_eq!(first, (3.0 / SPEED_OF_SOUND / 0.004) as usize);
        // The hybrid rule: from order 1 on, the fully absorbing room records nothing.
        p.record_from = 1;
        assert!(trace(&g, src, &rec, &p).data.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn reverberant_energy_decays_and_respects_absorption() {
        let rec = [[4.0, 3.0, 1.5]];
        let src = [2.0, 2.0, 1.5];
        let tot = |a: f64| {
            let s = Scene::shoebox(6.0, 5.0, 3.0, a, 0.0).unwrap();
            let g = Geometry::new(&s);
            let h = trace(&g, src, &rec, &params(1));
            let band = |lo: usize, hi: usize| -> f64 {
                (lo..hi).map(|b| f64::from(h.data[b * NUM_BANDS + 3])).sum()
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
