//! Scene geometry for acoustics (2.5-D: vertical wall quads, lintels over openings, furniture
//! boxes, a flat floor and ceiling) and the non-reflected paths: the direct path with
//! occlusion, the transmitted direct sound through walls, and the shortest diffracted path via
//! openings and free wall ends with a Maekawa edge-diffraction attenuation per vertex.

use crate::scene::geom::{self, P2};
use crate::scene::{Scene, BANDS_HZ, NUM_BANDS};

use super::{AIR_DB_PER_M, MIN_DISTANCE, SPEED_OF_SOUND};

/// A point in metres (x, y, z).
pub type P3 = [f64; 3];

#[inline]
pub fn dist3(a: P3, b: P3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[inline]
pub fn xy(p: P3) -> P2 {
    [p[0], p[1]]
}

/// A vertical blocking quad: plan segment `a`-`b`, spanning z in [`z0`, `z1`].
#[derive(Clone, Debug)]
pub struct Panel {
    pub a: P2,
    pub b: P2,
    pub z0: f64,
    pub z1: f64,
    /// Index into the scene's material table.
    pub material: usize,
}

/// A furniture box (footprint and height) and its material index.
#[derive(Clone, Debug)]
pub struct BoxObstacle {
    pub min: P2,
    pub max: P2,
    pub height: f64,
    pub material: usize,
}

/// One discrete arrival at a receiver.
#[derive(Clone, Debug, PartialEq)]
pub struct Arrival {
    /// Propagation time in seconds.
    pub delay: f64,
    /// Amplitude per octave band (spreading, absorption, air, diffraction, transmission).
    pub gain: [f64; NUM_BANDS],
    /// Unit vector from the receiver towards where the sound comes from (world frame).
    pub dir: P3,
}

/// The acoustic view of one scene, built once per scene.
#[derive(Clone, Debug)]
pub struct Geometry {
    /// Walls (index i = scene wall i) followed by lintels above openings.
    pub panels: Vec<Panel>,
    pub num_walls: usize,
    pub boxes: Vec<BoxObstacle>,
    pub ceiling: f64,
    pub ceiling_material: usize,
    /// Diffraction points: inset edges of openings and points just past free wall ends.
    pub edges: Vec<P2>,
    /// Absorption, scattering and transmission loss per band, by material index.
    pub absorption: Vec<[f64; NUM_BANDS]>,
    pub scattering: Vec<[f64; NUM_BANDS]>,
    pub transmission_db: Vec<f64>,
    /// Room rectangles and floor material indices.
    pub rooms: Vec<(P2, P2, usize)>,
}

/// Offset of diffraction points from the wall or opening edge (metres).
const EDGE_INSET: f64 = 0.05;
/// Cap of the Maekawa attenuation per diffracting edge (dB).
const MAX_DIFFRACTION_DB: f64 = 25.0;
/// Parametric tolerance excluding a segment's own end points from occlusion tests.
const T_EPS: f64 = 1e-6;

impl Geometry {
    pub fn new(scene: &Scene) -> Geometry {
        let table = scene.material_table();
        let mut panels: Vec<Panel> = scene
            .walls
            .iter()
            .enumerate()
            .map(|(i, w)| Panel {
                a: w.a,
                b: w.b,
                z0: 0.0,
                z1: w.height,
                material: scene.wall_material_index(i),
            })
            .collect();
        let num_walls = panels.len();
        let mat_index = |name: &str| table.iter().position(|m| m.name == name).unwrap_or(0);
        for o in &scene.openings {
            if o.height < scene.ceiling_height - 1e-6 {
                panels.push(Panel {
                    a: o.a,
                    b: o.b,
                    z0: o.height,
                    z1: scene.ceiling_height,
                    material: mat_index(&o.material),
                });
            }
        }
        let boxes = scene
            .boxes
            .iter()
            .enumerate()
            .map(|(i, b)| BoxObstacle {
                min: b.min,
                max: b.max,
                height: b.height,
                material: scene.box_material_index(i),
            })
            .collect();
        // Diffraction points: both edges of every opening, inset towards its middle.
        let mut edges = Vec::new();
        for o in &scene.openings {
            let len = geom::dist(o.a, o.b);
            let inset = EDGE_INSET.min(len / 4.0);
            let u = geom::scale(geom::sub(o.b, o.a), 1.0 / len);
            edges.push(geom::add(o.a, geom::scale(u, inset)));
            edges.push(geom::sub(o.b, geom::scale(u, inset)));
        }
        // Free wall ends (not shared with another wall nor with an opening edge).
        let near = |p: P2, q: P2| geom::dist(p, q) < 1e-3;
        for (i, w) in scene.walls.iter().enumerate() {
            for (end, other) in [(w.a, w.b), (w.b, w.a)] {
                let shared = scene.walls.iter().enumerate().any(|(j, v)| {
                    j != i
                        && (near(end, v.a)
                            || near(end, v.b)
                            || geom::point_segment_dist(end, v.a, v.b) < 1e-3)
                }) || scene
                    .openings
                    .iter()
                    .any(|o| near(end, o.a) || near(end, o.b));
                if !shared {
                    let len = geom::dist(end, other);
                    let u = geom::scale(geom::sub(end, other), 1.0 / len);
                    edges.push(geom::add(end, geom::scale(u, EDGE_INSET)));
                }
            }
        }
        let rooms = scene
            .rooms
            .iter()
            .enumerate()
            .map(|(i, r)| (r.min, r.max, scene.room_floor_material_index(i)))
            .collect();
        Geometry {
            panels,
            num_walls,
            boxes,
            ceiling: scene.ceiling_height,
            ceiling_material: scene.ceiling_material_index(),
            edges,
            absorption: table.iter().map(|m| m.absorption).collect(),
            scattering: table.iter().map(|m| m.scattering).collect(),
            transmission_db: table.iter().map(|m| m.transmission_db).collect(),
            rooms,
        }
    }

    /// Floor material at plan point `p` (the first room containing it), if inside a room.
    pub fn floor_material(&self, p: P2) -> Option<usize> {
        self.rooms
            .iter()
            .find(|(lo, hi, _)| geom::point_in_rect(p, *lo, *hi))
            .map(|r| r.2)
    }

    /// Whether `p` lies inside the scene volume (a room, between floor and ceiling).
    pub fn contains(&self, p: P3) -> bool {
        p.iter().all(|v| v.is_finite())
            && p[2] > 0.0
            && p[2] < self.ceiling
            && self.floor_material(xy(p)).is_some()
    }

    /// Panels crossed by the open segment p-q (indices into `panels`).
    pub fn crossed_panels(&self, p: P3, q: P3, out: &mut Vec<usize>) {
        out.clear();
        for (i, w) in self.panels.iter().enumerate() {
            if let Some((t, _)) = geom::segment_intersection(xy(p), xy(q), w.a, w.b) {
                if t > T_EPS && t < 1.0 - T_EPS {
                    let z = p[2] + t * (q[2] - p[2]);
                    if z >= w.z0 && z <= w.z1 {
                        out.push(i);
                    }
                }
            }
        }
    }

    /// Whether any furniture box blocks the open segment p-q.
    pub fn box_blocks(&self, p: P3, q: P3) -> bool {
        let d = geom::sub(xy(q), xy(p));
        self.boxes.iter().any(|b| {
            let (t0, t1) = if geom::norm(d) < 1e-12 {
                if geom::point_in_rect(xy(p), b.min, b.max) {
                    (0.0, 1.0)
                } else {
                    return false;
                }
            } else {
                match geom::ray_rect(xy(p), d, b.min, b.max) {
                    Some((a, c)) => (a.max(T_EPS), c.min(1.0 - T_EPS)),
                    None => return false,
                }
            };
            if t0 >= t1 {
                return false;
            }
            let z0 = p[2] + t0 * (q[2] - p[2]);
            let z1 = p[2] + t1 * (q[2] - p[2]);
            z0.min(z1) < b.height
        })
    }

    /// Whether anything (panel or box) blocks the open segment p-q.
    pub fn blocked(&self, p: P3, q: P3) -> bool {
        for w in &self.panels {
            if let Some((t, _)) = geom::segment_intersection(xy(p), xy(q), w.a, w.b) {
                if t > T_EPS && t < 1.0 - T_EPS {
                    let z = p[2] + t * (q[2] - p[2]);
                    if z >= w.z0 && z <= w.z1 {
                        return true;
                    }
                }
            }
        }
        self.box_blocks(p, q)
    }

    /// Highest box top crossed by the segment p-q (for the over-the-top diffraction), if any.
    fn box_top(&self, p: P3, q: P3) -> Option<(f64, f64)> {
        let d = geom::sub(xy(q), xy(p));
        let mut best: Option<(f64, f64)> = None;
        for b in &self.boxes {
            if let Some((t0, t1)) = geom::ray_rect(xy(p), d, b.min, b.max) {
                let (t0, t1) = (t0.max(0.0), t1.min(1.0));
                if t0 < t1 && best.is_none_or(|(h, _)| b.height > h) {
                    best = Some((b.height, 0.5 * (t0 + t1)));
                }
            }
        }
        best
    }
}

/// Amplitude factor of air absorption over `d` metres, per band.
pub fn air_gain(d: f64) -> [f64; NUM_BANDS] {
    std::array::from_fn(|b| 10f64.powf(-AIR_DB_PER_M[b] * d / 20.0))
}

/// Maekawa's barrier attenuation (dB) for path-length difference `delta` at frequency `f`,
/// using the Kurze-Anderson closed form of his chart; capped at [`MAX_DIFFRACTION_DB`].
pub fn maekawa_db(delta: f64, f: f64) -> f64 {
    let n = 2.0 * delta.max(0.0) * f / SPEED_OF_SOUND;
    let x = (2.0 * std::f64::consts::PI * n).sqrt();
    let att = if x < 1e-6 {
        5.0
    } else {
        5.0 + 20.0 * (x / x.tanh()).log10()
    };
    att.min(MAX_DIFFRACTION_DB)
}

/// Wall transmission loss in dB per band: the material's mean value, tilted by the mass law's
/// ~4.5 dB per octave around 500 Hz, never below 0.
pub fn transmission_db(mean_db: f64) -> [f64; NUM_BANDS] {
    std::array::from_fn(|b| (mean_db + 4.5 * (BANDS_HZ[b] / 500.0).log2()).max(0.0))
}

/// Per-source shortest paths to every diffraction point (Dijkstra over the visibility graph
/// of the edges), computed once per source position.
#[derive(Clone, Debug)]
pub struct EdgePaths {
    pub source: P3,
    /// Vertex height used for the diffraction legs.
    pub z: f64,
    /// Plan path length source -> edge k (infinite if unreachable).
    pub dist: Vec<f64>,
    /// Previous edge on the path (usize::MAX = straight from the source).
    pub prev: Vec<usize>,
}

impl EdgePaths {
    #[allow(clippy::needless_range_loop)]
    pub fn new(g: &Geometry, source: P3, ear_height: f64) -> EdgePaths {
        let z = 0.5 * (source[2] + ear_height);
        let n = g.edges.len();
        let at = |k: usize| [g.edges[k][0], g.edges[k][1], z];
        let mut dist = vec![f64::INFINITY; n];
        let mut prev = vec![usize::MAX; n];
        let mut done = vec![false; n];
        let s = [source[0], source[1], z];
        for k in 0..n {
            if !g.blocked(s, at(k)) {
                dist[k] = geom::dist(xy(source), g.edges[k]);
            }
        }
        // Dense Dijkstra: the edge count is small (two per opening plus free wall ends).
        for _ in 0..n {
            let mut u = usize::MAX;
            for k in 0..n {
                if !done[k] && dist[k].is_finite() && (u == usize::MAX || dist[k] < dist[u]) {
                    u = k;
                }
            }
            if u == usize::MAX {
                break;
            }
            done[u] = true;
            for v in 0..n {
                if done[v] || v == u {
                    continue;
                }
                let nd = dist[u] + geom::dist(g.edges[u], g.edges[v]);
                if nd < dist[v] && !g.blocked(at(u), at(v)) {
                    dist[v] = nd;
                    prev[v] = u;
                }
            }
        }
        EdgePaths {
            source,
            z,
            dist,
            prev,
        }
    }

    /// Plan vertices of the path source -> ... -> edge k (edge points only).
    fn chain(&self, g: &Geometry, k: usize) -> Vec<P2> {
        let mut v = vec![g.edges[k]];
        let mut c = self.prev[k];
        while c != usize::MAX && v.len() <= g.edges.len() {
            v.push(g.edges[c]);
            c = self.prev[c];
        }
        v.reverse();
        v
    }
}

/// The non-reflected arrivals at `receiver`: the direct sound when unoccluded (furniture only
/// occluding: diffraction over its top); otherwise the direct sound through the walls it
/// crosses (transmission loss) and the shortest diffracted path through openings.
pub fn direct_arrivals(g: &Geometry, ep: &EdgePaths, receiver: P3, out: &mut Vec<Arrival>) {
    let s = ep.source;
    let d = dist3(s, receiver).max(MIN_DISTANCE);
    let dir = unit(sub3(s, receiver));
    let air = air_gain(d);
    let mut crossed = Vec::new();
    g.crossed_panels(s, receiver, &mut crossed);
    if crossed.is_empty() {
        let mut gain: [f64; NUM_BANDS] = std::array::from_fn(|b| air[b] / d);
        if g.box_blocks(s, receiver) {
            // Over the top of the highest box on the way.
            if let Some((h, t)) = g.box_top(s, receiver) {
                let top = [
                    s[0] + t * (receiver[0] - s[0]),
                    s[1] + t * (receiver[1] - s[1]),
                    h,
                ];
                let delta = dist3(s, top) + dist3(top, receiver) - dist3(s, receiver);
                for (b, v) in gain.iter_mut().enumerate() {
                    *v *= db_to_gain(-maekawa_db(delta, BANDS_HZ[b]));
                }
            }
        }
        out.push(Arrival {
            delay: dist3(s, receiver) / SPEED_OF_SOUND,
            gain,
            dir,
        });
        return;
    }
    // Transmitted direct sound.
    let mut tl = [0.0; NUM_BANDS];
    for &i in &crossed {
        let t = transmission_db(g.transmission_db[g.panels[i].material]);
        for b in 0..NUM_BANDS {
            tl[b] += t[b];
        }
    }
    out.push(Arrival {
        delay: dist3(s, receiver) / SPEED_OF_SOUND,
        gain: std::array::from_fn(|b| air[b] / d * db_to_gain(-tl[b])),
        dir,
    });
    // Shortest diffracted path: best visible last edge.
    let r_at = [receiver[0], receiver[1], ep.z];
    let mut best = (f64::INFINITY, usize::MAX);
    for k in 0..g.edges.len() {
        if !ep.dist[k].is_finite() {
            continue;
        }
        let total = ep.dist[k] + geom::dist(g.edges[k], xy(receiver));
        if total < best.0 && !g.blocked([g.edges[k][0], g.edges[k][1], ep.z], r_at) {
            best = (total, k);
        }
    }
    if best.1 == usize::MAX {
        return;
    }
    let chain = ep.chain(g, best.1);
    let mut pts = Vec::with_capacity(chain.len() + 2);
    pts.push(xy(s));
    pts.extend_from_slice(&chain);
    pts.push(xy(receiver));
    let plan_len = best.0;
    let len = (plan_len * plan_len + (receiver[2] - s[2]).powi(2))
        .sqrt()
        .max(MIN_DISTANCE);
    let air = air_gain(len);
    let mut gain: [f64; NUM_BANDS] = std::array::from_fn(|b| air[b] / len);
    for w in pts.windows(3) {
        let delta = geom::dist(w[0], w[1]) + geom::dist(w[1], w[2]) - geom::dist(w[0], w[2]);
        for (b, v) in gain.iter_mut().enumerate() {
            *v *= db_to_gain(-maekawa_db(delta, BANDS_HZ[b]));
        }
    }
    let last = chain[chain.len() - 1];
    out.push(Arrival {
        delay: len / SPEED_OF_SOUND,
        gain,
        dir: unit([
            last[0] - receiver[0],
            last[1] - receiver[1],
            ep.z - receiver[2],
        ]),
    });
}

#[inline]
pub fn db_to_gain(db: f64) -> f64 {
    10f64.powf(db / 20.0)
}

#[inline]
pub fn sub3(a: P3, b: P3) -> P3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub fn unit(v: P3) -> P3 {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n < 1e-12 {
        [0.0, 1.0, 0.0]
    } else {
        [v[0] / n, v[1] / n, v[2] / n]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maekawa_grows_with_path_difference_and_frequency() {
        assert!((maekawa_db(0.0, 1000.0) - 5.0).abs() < 1e-9);
        assert!(maekawa_db(0.1, 1000.0) > maekawa_db(0.01, 1000.0));
        assert!(maekawa_db(0.1, 4000.0) > maekawa_db(0.1, 250.0));
        assert!(maekawa_db(100.0, 8000.0) <= MAX_DIFFRACTION_DB);
    }

    #[test]
    fn shoebox_geometry_blocks_only_outside() {
        let s = Scene::shoebox(6.0, 5.0, 3.0, 0.2, 0.0).unwrap();
        let g = Geometry::new(&s);
        assert!(!g.blocked([1.0, 1.0, 1.5], [5.0, 4.0, 1.5]));
        assert!(g.blocked([1.0, 1.0, 1.5], [7.0, 1.0, 1.5]));
        assert!(g.contains([1.0, 1.0, 1.5]));
        assert!(!g.contains([1.0, 1.0, 3.5]));
        assert!(g.edges.is_empty());
    }
}
