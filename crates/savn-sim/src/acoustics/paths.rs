//! Scene geometry for acoustics (2.5-D: vertical wall quads, lintels over openings, furniture
//! boxes, a flat floor and ceiling) and the non-reflected paths: the direct path with
//! occlusion, the transmitted direct sound through walls, and the shortest diffracted path via
//! openings and free wall ends with a Maekawa edge-diffraction attenuation per vertex.
//!
//! Edges are continuous across their shadow boundary (Kurze & Anderson 1971, the closed form
//! of Maekawa's chart on both sides of it): with N = 2 delta f / c the Fresnel number of the
//! detour delta via the edge, the attenuation is 5 + 20 log10(x / tanh x), x = sqrt(2 pi N), in
//! the shadow and 5 + 20 log10(x / tan x), x = sqrt(2 pi |N|), on the lit side, where it falls
//! from 5 dB at the boundary to 0 dB at |N| ~ 0.19. A path that passes an edge on the lit side
//! (the direct sound, or a leg of a reflection) gets the lit-side term of its nearest edge; a
//! reflection leg cut by a wall just past an edge is kept, bent around the edge, with the
//! shadow-side term (faded out between [`LEG_SHADOW_FADE`] and [`LEG_SHADOW_MAX`] of detour).
//! Detours are measured to the true edge (the jamb or wall end); the points inset from it only
//! serve the visibility tests of the diffracted legs.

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

/// A point along a wall where a specular reflection on it switches: either end (shared with
/// other walls, a jamb, a free end, a convex corner), or the foot of another wall standing on
/// it (a T's stem, which cuts off the paths on its face). A reflection within
/// [`SPOT_HALF_WIDTH`] of one is given a footprint across it (`ImageTree::spot_energy`). At an
/// end with a diffraction edge the reflection also fades across the edge's boundary; the
/// footprint matters where a leg from the reflection point is cut on one side of the end
/// and not on the other (a leg that must pass the same edge again, which a leg bent around
/// one edge cannot), which the edge's fade alone leaves as a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WallSplit {
    /// Where along the wall, as the parameter of `a + u (b - a)`.
    pub u: f64,
    /// The face it applies to: 0 both, otherwise the sign of `cross(b - a, p - a)` of the
    /// points `p` on that face.
    pub face: i8,
    /// From the floor up to this height (the standing wall's top; the wall's own for an end).
    pub top: f64,
}

/// The face of panel `w` the plan point `p` is on: the sign of `cross(b - a, p - a)` (-1 on the
/// line), the convention of [`WallSplit::face`] and [`Geometry::wall_apex`].
pub fn face_of(w: &Panel, p: P2) -> i8 {
    if geom::cross(geom::sub(w.b, w.a), geom::sub(p, w.a)) > 0.0 {
        1
    } else {
        -1
    }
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
    /// Unit plan normal of each panel, `(b - a)` turned a quarter to the left.
    pub normals: Vec<P2>,
    /// Plan bounds of each panel, `[min x, min y, max x, max y]`.
    bounds: Vec<[f64; 4]>,
    /// The panels within [`SPOT_HALF_WIDTH`] of each cell of a plan grid (for the footprint
    /// of floor and ceiling reflections; [`Geometry::panels_near`]).
    spot_grid: PanelGrid,
    pub num_walls: usize,
    pub boxes: Vec<BoxObstacle>,
    pub ceiling: f64,
    pub ceiling_material: usize,
    /// Diffraction points: inset edges of openings and points just past free wall ends (for the
    /// visibility of diffracted legs).
    pub edges: Vec<P2>,
    /// The true edge of each diffraction point (the jamb or the wall end), a vertical edge from
    /// the floor up to `apex_top[k]`: path lengths and detours are measured to it.
    pub apexes: Vec<P2>,
    pub apex_top: Vec<f64>,
    /// For a diffraction point k that is a convex corner (two walls meeting at an angle, seen
    /// from the side where the open angle exceeds a half turn) rather than a jamb or a free end,
    /// the unit bisector of its open angle and the cosine of half that angle: a corner
    /// diffracts only the paths that pass it on its open side.
    pub corner_open: Vec<Option<(P2, f64)>>,
    /// Per wall, the diffraction edge at its end `a` and at its end `b`, if that end is one (a
    /// jamb, a free end, a convex corner), and the face it diffracts for: 0 both (a jamb or a
    /// free end), otherwise the sign of `cross(b - a, p - a)` of the points `p` on the corner's
    /// open side. A reflection near it, on that face, fades across the reflection boundary.
    pub wall_apex: Vec<[Option<(usize, i8)>; 2]>,
    /// Per diffraction edge k (vertical), the walls with k at an end (in `wall_apex`): the
    /// panels whose shadow boundary it carries (a second bend's, [`Geometry::second_bend`]).
    edge_walls: Vec<Vec<usize>>,
    /// Per wall, the walls meeting it at an angle at one of its ends (a corner's two walls:
    /// the image sources keep its two orders of reflection together).
    pub corner_walls: Vec<Vec<u32>>,
    /// Per wall, the points along it where a reflection stops (or starts) without an edge
    /// model to fade it: see [`WallSplit`].
    pub wall_splits: Vec<Vec<WallSplit>>,
    /// Absorption, scattering and transmission loss per band, by material index.
    pub absorption: Vec<[f64; NUM_BANDS]>,
    pub scattering: Vec<[f64; NUM_BANDS]>,
    /// Specular energy reflectance per band, by material index: `(1 - absorption)(1 -
    /// scattering)`.
    reflect: Vec<[f64; NUM_BANDS]>,
    pub transmission_db: Vec<f64>,
    /// Room rectangles and floor material indices.
    pub rooms: Vec<(P2, P2, usize)>,
}

/// Offset of diffraction points from the wall or opening edge (metres).
const EDGE_INSET: f64 = 0.05;
/// Cap of the Maekawa attenuation per diffracting edge (dB).
const MAX_DIFFRACTION_DB: f64 = 25.0;
/// Lit-side detours beyond this (metres) attenuate by 0 dB in every band (|N| > 0.19 at 125 Hz).
const LIT_MAX: f64 = 0.27;
/// A reflection leg cut by a wall is bent around an edge up to this detour (metres) ...
pub const LEG_SHADOW_MAX: f64 = 0.5;
/// ... with full weight up to this detour, then a raised-cosine fade to nothing at the maximum.
pub const LEG_SHADOW_FADE: f64 = 0.25;
/// A reflection leg cut by furniture is kept, over or around it, up to this detour (metres),
/// faded out from [`BOX_SHADOW_FADE`]: the shadow of a piece of furniture is shallow next to a
/// wall's (it is the floor-standing obstacle a path grazes), and a path through it deeper
/// than this is 15 dB down at 1 kHz already.
pub const BOX_SHADOW_MAX: f64 = 0.15;
/// ... with full weight up to this detour.
pub const BOX_SHADOW_FADE: f64 = 0.05;
/// Parametric tolerance excluding a segment's own end points from occlusion tests.
const T_EPS: f64 = 1e-6;
/// Distance (metres) within which a path vertex counts as lying on a panel (0.1 mm): above the
/// gap the open-segment tests leave at a leg's end (`T_EPS` times the leg's length, up to some
/// 30 um), so no vertex slips between the two tests, and well below any detail of a scene.
pub const ON_PANEL_EPS: f64 = 1e-4;
/// Distance (metres, 1 mm) from the panels through a junction at which a reflection point is
/// put to stand for one side of it ([`Geometry::junction_sectors`]): well clear of
/// [`ON_PANEL_EPS`], and about where a receiver moved by 1-2 mm puts the reflection point.
pub const JUNCTION_NUDGE: f64 = 1e-3;
/// Half-width (metres) of the band around a junction of panels over which a panel ending
/// there blends into the transmission loss of the direct sound (see
/// [`Geometry::transmission_loss`]).
const JUNCTION_BLEND: f64 = 0.1;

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
        let mut apexes = Vec::new();
        let mut apex_top = Vec::new();
        for o in &scene.openings {
            let len = geom::dist(o.a, o.b);
            let inset = EDGE_INSET.min(len / 4.0);
            let u = geom::scale(geom::sub(o.b, o.a), 1.0 / len);
            edges.push(geom::add(o.a, geom::scale(u, inset)));
            edges.push(geom::sub(o.b, geom::scale(u, inset)));
            apexes.extend([o.a, o.b]);
            apex_top.extend([o.height, o.height]);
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
                    apexes.push(end);
                    apex_top.push(w.height);
                }
            }
        }
        let rooms: Vec<(P2, P2, usize)> = scene
            .rooms
            .iter()
            .enumerate()
            .map(|(i, r)| (r.min, r.max, scene.room_floor_material_index(i)))
            .collect();
        let mut corner_open: Vec<Option<(P2, f64)>> = vec![None; apexes.len()];
        for (p, mid, half, top) in convex_corners(scene) {
            let at = geom::add(p, geom::scale(mid, EDGE_INSET));
            // A corner seen only from outside the scene (the shell's) diffracts nothing.
            if !rooms
                .iter()
                .any(|(lo, hi, _)| geom::point_in_rect(at, *lo, *hi))
            {
                continue;
            }
            edges.push(at);
            apexes.push(p);
            apex_top.push(top);
            corner_open.push(Some((mid, half.cos())));
        }
        let wall_apex: Vec<[Option<(usize, i8)>; 2]> = scene
            .walls
            .iter()
            .map(|w| {
                [w.a, w.b].map(|end| {
                    let k = apexes.iter().position(|&e| near(e, end))?;
                    let Some((mid, _)) = corner_open[k] else {
                        return Some((k, 0));
                    };
                    let side = geom::cross(geom::sub(w.b, w.a), mid);
                    Some((k, if side > 0.0 { 1 } else { -1 }))
                })
            })
            .collect();
        let mut edge_walls = vec![Vec::new(); apexes.len()];
        for (j, ends) in wall_apex.iter().enumerate() {
            for &(k, _) in ends.iter().flatten() {
                edge_walls[k].push(j);
            }
        }
        let corner_walls = corner_walls(&panels[..scene.walls.len()]);
        let wall_splits = wall_splits(scene);
        let normals = panels
            .iter()
            .map(|w| {
                let d = geom::sub(w.b, w.a);
                let len = geom::norm(d).max(1e-12);
                [-d[1] / len, d[0] / len]
            })
            .collect();
        let bounds: Vec<[f64; 4]> = panels
            .iter()
            .map(|w| {
                [
                    w.a[0].min(w.b[0]),
                    w.a[1].min(w.b[1]),
                    w.a[0].max(w.b[0]),
                    w.a[1].max(w.b[1]),
                ]
            })
            .collect();
        let spot_grid = PanelGrid::new(&bounds, SPOT_HALF_WIDTH);
        Geometry {
            spot_grid,
            bounds,
            normals,
            panels,
            num_walls,
            boxes,
            ceiling: scene.ceiling_height,
            ceiling_material: scene.ceiling_material_index(),
            edges,
            apexes,
            apex_top,
            corner_open,
            wall_apex,
            edge_walls,
            corner_walls,
            wall_splits,
            absorption: table.iter().map(|m| m.absorption).collect(),
            scattering: table.iter().map(|m| m.scattering).collect(),
            reflect: table
                .iter()
                .map(|m| {
                    let (a, s) = (m.absorption, m.scattering);
                    std::array::from_fn(|b| ((1.0 - a[b]) * (1.0 - s[b])).max(0.0))
                })
                .collect(),
            transmission_db: table.iter().map(|m| m.transmission_db).collect(),
            rooms,
        }
    }

    /// Indices of the panels that may lie within [`SPOT_HALF_WIDTH`] of the plan point `p`
    /// (a superset: every panel that does is among them).
    pub fn panels_near(&self, p: P2) -> &[u32] {
        self.spot_grid.near(p)
    }

    /// Floor material at plan point `p` (the first room containing it), if inside a room.
    pub fn floor_material(&self, p: P2) -> Option<usize> {
        self.room_at(p).map(|r| r.2)
    }

    /// The first room containing `p`.
    fn room_at(&self, p: P2) -> Option<&(P2, P2, usize)> {
        self.rooms
            .iter()
            .find(|(lo, hi, _)| geom::point_in_rect(p, *lo, *hi))
    }

    /// [`Geometry::floor_material`], counting a point up to 1 nm outside a room (a reflection
    /// point on a room's edge, up to rounding) as in it.
    pub fn floor_material_near(&self, p: P2) -> Option<usize> {
        self.room_near(p).map(|r| r.2)
    }

    /// The room of [`Geometry::floor_material_near`]: the first containing `p`, else the first
    /// within 1 nm of it.
    fn room_near(&self, p: P2) -> Option<&(P2, P2, usize)> {
        let e = 1e-9;
        self.room_at(p).or_else(|| {
            self.rooms.iter().find(|(lo, hi, _)| {
                geom::point_in_rect(p, [lo[0] - e, lo[1] - e], [hi[0] + e, hi[1] + e])
            })
        })
    }

    /// Specular energy reflectance per band of material `mat`: `(1 - absorption)(1 -
    /// scattering)`.
    pub fn reflectance(&self, mat: usize) -> [f64; NUM_BANDS] {
        self.reflect[mat]
    }

    /// [`Geometry::reflectance`] of the floor at plan point `p` (None outside the rooms,
    /// as [`Geometry::floor_material_near`]), with a footprint across a room's edge: where
    /// the room beyond the nearest edge within [`SPOT_HALF_WIDTH`] has another floor (a door's
    /// threshold from carpet to tiles), a uniform spot of that half-width puts the share
    /// (w - s) / 2w of the reflection on it, s the point's distance from the edge (as
    /// `ImageTree::spot_energy` does across a wall's line). The two floors' reflectances so
    /// meet at their mean on the edge, and a millimetre no longer decides between them.
    pub fn floor_reflectance(&self, p: P2) -> Option<[f64; NUM_BANDS]> {
        let (lo, hi, here) = *self.room_near(p)?;
        let mut out = self.reflectance(here);
        let sides = [
            (p[0] - lo[0], [-1.0, 0.0]),
            (hi[0] - p[0], [1.0, 0.0]),
            (p[1] - lo[1], [0.0, -1.0]),
            (hi[1] - p[1], [0.0, 1.0]),
        ];
        let (s, dir) = sides
            .into_iter()
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .map(|(s, d)| (s.max(0.0), d))?;
        if s >= SPOT_HALF_WIDTH {
            return Some(out);
        }
        // The mirror image across the edge (just past it for a point on it).
        let there = geom::add(p, geom::scale(dir, (2.0 * s).max(1e-6)));
        match self.floor_material(there) {
            Some(m) if m != here => {
                let share = 0.5 + s / (2.0 * SPOT_HALF_WIDTH);
                let r = self.reflectance(m);
                for (o, r) in out.iter_mut().zip(r) {
                    *o = share * *o + (1.0 - share) * r;
                }
                Some(out)
            }
            _ => Some(out),
        }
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
        self.boxes.iter().any(|b| box_cut(b, p, q).is_some())
    }

    /// Whether anything (panel or box) blocks the open segment p-q.
    pub fn blocked(&self, p: P3, q: P3) -> bool {
        self.panel_blocks(p, q) || self.box_blocks(p, q)
    }

    /// Whether a wall or lintel cuts the open segment p-q (furniture left out).
    pub fn panel_blocks(&self, p: P3, q: P3) -> bool {
        let (lo, hi) = plan_bounds(p, q);
        self.panels
            .iter()
            .zip(&self.bounds)
            .any(|(w, r)| crosses(w, r, p, q, lo, hi))
    }

    /// Whether panel `j` cuts the open segment p-q.
    fn panel_cuts(&self, j: usize, p: P3, q: P3) -> bool {
        let (lo, hi) = plan_bounds(p, q);
        crosses(&self.panels[j], &self.bounds[j], p, q, lo, hi)
    }

    /// Whether a path bending at `v` (a reflection point) from `prev` to `next` passes through
    /// panels at `v` itself. The open-segment tests of [`Geometry::blocked`] exclude a
    /// segment's end points, so this closes that gap: a floor reflection exactly below a wall
    /// or a wall junction, or a wall reflection at a T junction, no longer leaks into the next
    /// room.
    ///
    /// In plan, each panel through `v` leaves it in one direction (`v` at its end) or two (`v`
    /// inside it). The two legs split the directions around `v` into two arcs; the path is cut
    /// off when both arcs hold a panel direction (the legs lie in different sectors between
    /// walls). A wall that only touches the path at its free end (a jamb) leaves one arc free:
    /// the edge terms of the legs handle that graze, continuously on both sides. A panel on
    /// which `prev` or `next` lies too does not count (the leg runs along it, into a wall
    /// reflection beside a floor or ceiling point at the wall's foot or top). The image
    /// sources give a path cut here the mean of the junction's sides
    /// ([`Geometry::junction_sectors`]).
    pub fn vertex_blocked(&self, prev: P3, v: P3, next: P3) -> bool {
        let tol = ON_PANEL_EPS;
        let (a, b) = (geom::sub(xy(prev), xy(v)), geom::sub(xy(next), xy(v)));
        if geom::norm(a) < tol || geom::norm(b) < tol {
            return false;
        }
        // Most points lie on no panel: the panel directions first (on the stack, up to 8: a
        // junction of four walls has four; more are looked up again).
        let ends = [xy(prev), xy(next)];
        let (mut dirs, mut n) = ([[0.0; 2]; 8], 0);
        self.for_panel_dirs(v, &ends, |d| {
            if n < dirs.len() {
                dirs[n] = d;
            }
            n += 1;
        });
        if n == 0 {
            return false;
        }
        // The legs' directions cut the circle into the arc from `r1` counter-clockwise to `r2`,
        // at most a half turn, and the rest; a panel direction counts in one when it lies
        // inside it by more than 1e-9 (the sine of its angle to either leg).
        let eps = 1e-9;
        let (r1, r2) = if geom::cross(a, b) >= 0.0 {
            (a, b)
        } else {
            (b, a)
        };
        let (n1, n2) = (geom::norm(r1), geom::norm(r2));
        let (mut in_first, mut in_second) = (false, false);
        let mut side = |dir: P2| {
            let nd = geom::norm(dir);
            let (s1, s2) = (
                geom::cross(r1, dir) / (n1 * nd),
                geom::cross(dir, r2) / (n2 * nd),
            );
            if s1 > eps && s2 > eps {
                in_first = true;
            } else if s1 < -eps || s2 < -eps {
                in_second = true;
            }
        };
        if n <= dirs.len() {
            dirs[..n].iter().for_each(|&d| side(d));
        } else {
            self.for_panel_dirs(v, &ends, side);
        }
        in_first && in_second
    }

    /// Calls `f` with the plan direction of every panel leaving the point `v` (within
    /// [`ON_PANEL_EPS`]): one for a panel that ends at `v`, two for one that runs through it.
    /// A panel on which one of the legs' far ends `ends` lies too is left out: that leg runs
    /// along it (into a reflection on that wall right beside a floor or ceiling point at its
    /// foot or top), so it cannot cross it.
    fn for_panel_dirs(&self, v: P3, ends: &[P2], mut f: impl FnMut(P2)) {
        let tol = ON_PANEL_EPS;
        for &i in self.panels_near(xy(v)) {
            let w = &self.panels[i as usize];
            if v[2] < w.z0 - tol || v[2] > w.z1 + tol {
                continue;
            }
            if geom::point_segment_dist(xy(v), w.a, w.b) > tol {
                continue;
            }
            if ends
                .iter()
                .any(|&e| geom::point_segment_dist(e, w.a, w.b) <= tol)
            {
                continue;
            }
            let d = geom::sub(w.b, w.a);
            let at_a = geom::dist(xy(v), w.a) <= tol;
            let at_b = geom::dist(xy(v), w.b) <= tol;
            match (at_a, at_b) {
                (true, false) => f(d),
                (false, true) => f([-d[0], -d[1]]),
                (false, false) => {
                    f(d);
                    f([-d[0], -d[1]]);
                }
                (true, true) => {}
            }
        }
    }

    /// The sides of a junction of panels at a floor or ceiling reflection point `v`: for each
    /// sector between the panels leaving `v` (within [`ON_PANEL_EPS`]), a plan offset that moves
    /// `v` into it, along its bisector and [`JUNCTION_NUDGE`] clear of the panels bounding it,
    /// and the sector's share of the full turn. None when fewer than two panel directions
    /// leave `v` (no panel, or a free end: nothing to split).
    ///
    /// A receiver moved by a millimetre in any direction moves the reflection point into one
    /// of the sectors, about in proportion to their angles, where the path is the one whose
    /// legs across the panels are cut and bent around an edge (or lost); the mean over the
    /// sectors so weighted is what the level at the junction is given.
    pub fn junction_sectors(&self, v: P3) -> Option<Vec<(P2, f64)>> {
        use std::f64::consts::{PI, TAU};
        let mut angles: Vec<f64> = Vec::with_capacity(6);
        self.for_panel_dirs(v, &[], |d| angles.push(d[1].atan2(d[0])));
        angles.sort_by(f64::total_cmp);
        angles.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        if angles.len() > 1 && angles[0] + TAU - angles[angles.len() - 1] < 1e-9 {
            angles.pop();
        }
        if angles.len() < 2 {
            return None;
        }
        let n = angles.len();
        Some(
            (0..n)
                .map(|i| {
                    let (lo, hi) = (
                        angles[i],
                        if i + 1 < n {
                            angles[i + 1]
                        } else {
                            angles[0] + TAU
                        },
                    );
                    let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
                    let r = JUNCTION_NUDGE / half.min(0.5 * PI).sin().max(1e-3);
                    ([r * mid.cos(), r * mid.sin()], (hi - lo) / TAU)
                })
                .collect(),
        )
    }

    /// Whether a panel other than panel `own` and spanning height `z` passes through the plan
    /// point `p` (within [`ON_PANEL_EPS`]).
    pub fn panel_through(&self, p: P2, z: f64, own: usize) -> bool {
        let tol = ON_PANEL_EPS;
        self.panels.iter().enumerate().any(|(i, w)| {
            i != own
                && z >= w.z0 - tol
                && z <= w.z1 + tol
                && geom::point_segment_dist(p, w.a, w.b) <= tol
        })
    }

    /// Transmission loss (dB per band) of the direct sound along the segment p-q: the sum of
    /// the losses of the panels it crosses. Where it passes a junction of panels (a T, a
    /// corner, two collinear walls meeting), a millimetre decides which panels it crosses, and
    /// a panel that ends there counts in proportion to how far it reaches past the segment:
    /// half when the segment runs through the junction, rising (falling) linearly to all (none)
    /// of its loss `JUNCTION_BLEND` past (short of) it. A wall through a junction so counts
    /// once on either side, a T's stem from none to all, and the level is continuous there.
    /// Free ends (jambs, free wall ends) stay sharp when the segment crosses nothing else:
    /// their edges carry the shadow boundary (the diffracted path around them). When it
    /// crosses other panels too, the path around the end would have to cross them as well,
    /// which no diffracted path here does, so a free end blends as a junction does.
    pub fn transmission_loss(&self, p: P3, q: P3) -> [f64; NUM_BANDS] {
        let mut tl = [0.0; NUM_BANDS];
        let (p2, r) = (xy(p), geom::sub(xy(q), xy(p)));
        let len = geom::norm(r);
        if len < 1e-12 {
            return tl;
        }
        let mut crossed = Vec::new();
        self.crossed_panels(p, q, &mut crossed);
        let n = [-r[1] / len, r[0] / len];
        for (i, w) in self.panels.iter().enumerate() {
            let sv = geom::sub(w.b, w.a);
            let den = geom::cross(r, sv);
            if den.abs() < 1e-12 {
                continue;
            }
            let qp = geom::sub(w.a, p2);
            let (t, u) = (geom::cross(qp, sv) / den, geom::cross(qp, r) / den);
            if t <= T_EPS || t >= 1.0 - T_EPS {
                continue;
            }
            let z = p[2] + t * (q[2] - p[2]);
            if z < w.z0 || z > w.z1 {
                continue;
            }
            // Signed distances of the panel's ends from the line p-q.
            let (sa, sb) = (
                geom::dot(n, geom::sub(w.a, p2)),
                geom::dot(n, geom::sub(w.b, p2)),
            );
            let share = |end: P2, s_end: f64, s_other: f64, past: bool| {
                let others = crossed.iter().any(|&j| j != i);
                if s_end.abs() < JUNCTION_BLEND && (others || self.panel_through(end, z, i)) {
                    // How far this end lies past the line, seen from the panel's other end:
                    // the panel's reach past the line on this end's side (the end farther
                    // out on it), or how far short of the line it stays (the nearer end).
                    // Ordered by the two ends, not by the other end's side alone, so that
                    // a short panel with its other end on the line does not flip.
                    let reach = if s_end >= s_other { s_end } else { -s_end };
                    (0.5 + reach / (2.0 * JUNCTION_BLEND)).clamp(0.0, 1.0)
                } else {
                    f64::from(u8::from(past))
                }
            };
            let eps = 1e-9;
            let f = share(w.a, sa, sb, u >= -eps).min(share(w.b, sb, sa, u <= 1.0 + eps));
            if f > 0.0 {
                let t = transmission_db(self.transmission_db[w.material]);
                for b in 0..NUM_BANDS {
                    tl[b] += f * t[b];
                }
            }
        }
        tl
    }

    /// Detour (metres) of the path p -> vertical edge k -> q over the straight p-q, and the
    /// point on the edge the detour passes (the edge runs from the floor to `apex_top[k]`).
    pub fn edge_detour(&self, p: P3, q: P3, k: usize) -> (f64, P3) {
        vertical_edge_detour(p, q, self.apexes[k], self.apex_top[k])
    }

    /// The bottom edge of the lintel of panel `j` when the segment p-q may pass it within the
    /// detour `reach` was built for: the detour, the point of the edge passed and the
    /// diffraction point, inset [`EDGE_INSET`] down into the opening and along the edge away
    /// from the jambs (for the visibility of bent legs). Its edge index is `apexes.len() + j -
    /// num_walls`, past the vertical edges'.
    fn lintel_edge(&self, j: usize, p: P3, q: P3, reach: &EdgeReach) -> Option<(f64, P3, P3)> {
        // A way from p to q through a point at height z0 above both is at least as long as
        // the straight line from p to q mirrored in the plane z = z0: a lintel's edge that
        // high is out of reach when that already exceeds the detour (and below both, the
        // same with the floor's side).
        let limit = reach.len + reach.max;
        let (w, r) = (&self.panels[j], &self.bounds[j]);
        let (min, max) = ([r[0], r[1]], [r[2], r[3]]);
        let rise = (2.0 * w.z0 - p[2] - q[2]).abs();
        let beyond = w.z0 > p[2].max(q[2]) || w.z0 < p[2].min(q[2]);
        if !reach.overlaps(min, max)
            || (beyond && reach.dd + rise * rise >= limit * limit)
            || reach.line_clear(min, max)
        {
            return None;
        }
        let len = geom::dist(w.a, w.b);
        // Along the panel: its normal turned back a quarter.
        let u2 = [self.normals[j][1], -self.normals[j][0]];
        let (a, u) = ([w.a[0], w.a[1], w.z0], [u2[0], u2[1], 0.0]);
        let (delta, v) = line_edge_detour(p, q, a, u, len);
        let inset = EDGE_INSET.min(len / 4.0);
        let s = geom::dot(geom::sub(xy(v), w.a), u2).clamp(inset, len - inset);
        let at = [w.a[0] + s * u2[0], w.a[1] + s * u2[1], w.z0 - EDGE_INSET];
        Some((delta, v, at))
    }

    /// The edge the segment p-q bends around with the least attenuation ([`bend_rank`]),
    /// vertical or a lintel's bottom edge, its total detour below `max`, leaving out the edges
    /// in `skip`: one whose diffraction point is in sight of both ends and not ruled out by
    /// `behind_p` / `behind_q` (the leg leaving p / q on the wrong side of a panel there), or
    /// one whose diffraction point is out of sight of one end, the part to that end bent
    /// around a second edge ([`Geometry::second_bend`]). The second bend keeps a leg whose
    /// part past the first edge grazes another edge continuous: on the lit side that part
    /// passes it (its lit term, [`Geometry::lit_edge`]), on the shadow side it bends round it,
    /// both 5 dB at the boundary; before, the first edge was dropped there and the leg
    /// switched to another edge (10 dB against 14 dB at 1 kHz).
    fn nearest_edge(
        &self,
        p: P3,
        q: P3,
        skip: [usize; 4],
        max: f64,
        behind_p: impl Fn(P3) -> bool,
        behind_q: impl Fn(P3) -> bool,
    ) -> Option<Bend> {
        let reach = EdgeReach::new(p, q, max);
        let vertical = (0..self.apexes.len())
            .filter(|&k| !skip.contains(&k) && reach.near(self.apexes[k]))
            .map(|k| {
                let (delta, v) = self.edge_detour(p, q, k);
                (delta, k, v, [self.edges[k][0], self.edges[k][1], v[2]])
            });
        let base = self.apexes.len();
        let lintels = (self.num_walls..self.panels.len()).filter_map(|j| {
            let k = base + j - self.num_walls;
            if skip.contains(&k) {
                return None;
            }
            let (delta, v, at) = self.lintel_edge(j, p, q, &reach)?;
            Some((delta, k, v, at))
        });
        // (On the stack up to CANDS: a leg has a handful within reach. Per candidate, whether
        // p's / q's side hides it; None: the walls leave that side free, its vertex test not
        // yet made.)
        const CANDS: usize = 8;
        let mut buf = [(f64::INFINITY, usize::MAX, [0.0; 3], [0.0; 3], None, None); CANDS];
        let (mut n, mut spill) = (0, Vec::new());
        for (delta, k, v, at) in vertical.chain(lintels) {
            if delta < max {
                if n < CANDS {
                    buf[n] = (delta, k, v, at, None, None);
                    n += 1;
                } else {
                    spill.push((delta, k, v, at, None, None));
                }
            }
        }
        let cands = if spill.is_empty() {
            &mut buf[..n]
        } else {
            spill.splice(0..0, buf.iter().copied());
            &mut spill[..]
        };
        // By detour (stable: of two edges at the same detour the first stays first). The bend
        // terms fall with the detour, and a second bend costs at least the boundary's 5 dB:
        // the first edge in sight of both ends is the best single bend, and only edges before
        // it may give a better double one.
        cands.sort_by(|x, y| x.0.total_cmp(&y.0));
        // The first in sight of both ends (walls only: furniture under a bent part attenuates
        // by its edges, it does not take the edge away; a box grazing the part to the edge
        // switched the leg), the walls' tests before the dearer vertex tests.
        let first = cands.iter_mut().position(|c| {
            let (bp, bq) = (self.panel_blocks(p, c.3), self.panel_blocks(c.3, q));
            (c.4, c.5) = (bp.then_some(true), bq.then_some(true));
            if bp || bq {
                return false;
            }
            let hp = behind_p(c.3);
            c.4 = Some(hp);
            if hp {
                return false;
            }
            let hq = behind_q(c.3);
            c.5 = Some(hq);
            !hq
        });
        let mut best = first.map(|i| Bend {
            k: cands[i].1,
            delta: cands[i].0,
            v: cands[i].2,
            second: None,
        });
        // Bends are ranked with the lit-side terms the leg then takes from the candidates it
        // does not bend round (`lit_rank`, over the straight leg): a leg cut by a hair by two
        // edges (a lintel's bottom and a jamb beyond it, apartment 54) bends under the one and
        // round the other at 5 dB each, as the free leg beside it passes both, rather than
        // round a third edge in sight 5 cm away and past both grazed edges' 5 dB on top (the
        // pair's early energy +3.23 dB in 1.5 mm). The common factor of every candidate's
        // term cancels: a single bend's rank over its own edge's lit term, a double one's over
        // both. A double bend's second costs at least the boundary's 5 dB against the lit
        // term of the nearest other candidate, the most it can spare.
        // Only the candidates before the first in sight may give a double bend.
        if first == Some(0) {
            return best;
        }
        let lit_min = cands.first().map_or(1.0, |c| lit_rank(c.0));
        let single = |d: f64| bend_rank(d, None) / lit_rank(d);
        let mut best_rank = best.map_or(0.0, |b| single(b.delta));
        if cands
            .first()
            .is_none_or(|c| single(c.0) * AT_BOUNDARY / lit_min <= best_rank)
        {
            return best;
        }
        for (i, &(delta, k, v, at, hp, hq)) in
            cands[..first.unwrap_or(cands.len())].iter().enumerate()
        {
            let other = cands[usize::from(i == 0)..].first().filter(|c| c.1 != k);
            let spare = other.map_or(1.0, |c| lit_rank(c.0));
            if single(delta) * AT_BOUNDARY / spare <= best_rank {
                continue;
            }
            // Not in sight of both: where p's side does not hide it, q's does.
            let hp = hp.unwrap_or_else(|| behind_p(at));
            let hq = !hp || hq.unwrap_or_else(|| behind_q(at));
            let others = cands.iter().map(|c| c.1).filter(|&c| c != k);
            let second = match (hp, hq) {
                (true, false) => self.second_bend((p, v), (p, at), others, max - delta, &behind_p),
                (false, true) => self.second_bend((v, q), (q, at), others, max - delta, &behind_q),
                _ => None,
            };
            let Some((k2, d2)) = second else {
                continue;
            };
            let d_k2 = cands
                .iter()
                .find(|c| c.1 == k2)
                .map_or(f64::INFINITY, |c| c.0);
            let rank = bend_rank(delta, Some(d2)) / (lit_rank(delta) * lit_rank(d_k2));
            if rank > best_rank {
                best_rank = rank;
                best = Some(Bend {
                    k,
                    delta,
                    v,
                    second: Some((k2, d2)),
                });
            }
        }
        best
    }

    /// The second bend of a leg whose first bend, at `v` (diffraction point `at`), is out of
    /// sight of the leg's end `end`: of the leg's other candidate edges `cands` (by edge
    /// index), the one ending a panel that cuts the part from `at` to `end` (at
    /// the second edge's shadow boundary the panel ending there is what cuts it) with the
    /// smallest detour below `max` over the part `a`-`b` (`v` and `end`, in the leg's order),
    /// its diffraction point in sight of `at` and of `end` and not ruled out there by `behind`.
    /// Only the leg's candidates: the twice bent leg is at least as long as the leg bent round
    /// the second edge alone, so that edge's detour over the whole leg is below the leg's
    /// limit too.
    fn second_bend(
        &self,
        (a, b): (P3, P3),
        (end, at): (P3, P3),
        cands: impl Iterator<Item = usize>,
        max: f64,
        behind: impl Fn(P3) -> bool,
    ) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        let base = self.apexes.len();
        for k in cands {
            let (delta, at2) = if k < base {
                if !self.edge_walls[k]
                    .iter()
                    .any(|&j| self.panel_cuts(j, at, end))
                {
                    continue;
                }
                let (delta, v2) = self.edge_detour(a, b, k);
                (delta, [self.edges[k][0], self.edges[k][1], v2[2]])
            } else {
                let j = self.num_walls + k - base;
                if !self.panel_cuts(j, at, end) {
                    continue;
                }
                let reach = EdgeReach::new(a, b, max);
                match self.lintel_edge(j, a, b, &reach) {
                    Some((delta, _, at2)) => (delta, at2),
                    None => continue,
                }
            };
            if delta >= max || best.is_some_and(|b| delta >= b.1) {
                continue;
            }
            if self.panel_blocks(at, at2) || self.panel_blocks(at2, end) || behind(at2) {
                continue;
            }
            best = Some((k, delta));
        }
        best
    }

    /// Edge and furniture attenuation of a segment p-q that no wall cuts, multiplied into
    /// `gain` (amplitude per band): the lit-side terms of the vertical wall edges it passes
    /// (`Geometry::lit_edge`) and the furniture's terms ([`Geometry::box_term`]; `leg`: a
    /// reflection leg, whose way around furniture fades out). False when furniture takes a
    /// leg away. For the direct and the diffracted sound, which are not bent under lintels
    /// and so pass them on neither side (reflection legs do: [`Geometry::leg_walls`]).
    pub fn lit_attenuation(
        &self,
        p: P3,
        q: P3,
        skip: [usize; 2],
        leg: bool,
        gain: &mut [f64; NUM_BANDS],
    ) -> bool {
        let none = usize::MAX;
        self.lit_edge(
            p,
            q,
            None,
            [skip[0], skip[1], none, none, none, none],
            false,
            gain,
        );
        self.box_term(p, q, leg, gain)
    }

    /// The lit-side terms of every wall edge the segment p-q passes within [`LIT_MAX`]
    /// (farther ones attenuate nothing), multiplied into `gain`, leaving out the edges in
    /// `skip`. A convex corner counts only when the segment passes it on its open side
    /// ([`Geometry::corner_side`]: a segment inside the corner's room, on the walls' closed side,
    /// passes no edge there). Every edge, not only the nearest: a line
    /// through the jambs of two doors in a row meets, at one jamb's shadow boundary, the path
    /// bent around that jamb, which passes the other jamb on its lit side. With `lintels`
    /// (reflection legs) the lintels' bottom edges too: a leg through an opening just below
    /// its lintel meets there the leg bent under it ([`Geometry::leg_walls`]).
    ///
    /// A leg bent at `via` takes each edge's smaller detour over the straight p-q and over its
    /// two parts p-via and via-q: at the bend's boundary the parts lie on the straight line
    /// (whose detour is the smaller, so the free leg's terms are met), and a part grazing an
    /// edge takes its 5 dB there, as the leg bent round it too takes ([`Geometry::second_bend`]).
    fn lit_edge(
        &self,
        p: P3,
        q: P3,
        via: Option<P3>,
        skip: [usize; 6],
        lintels: bool,
        gain: &mut [f64; NUM_BANDS],
    ) {
        let reach = EdgeReach::new(p, q, LIT_MAX);
        let parts = via.map(|v| {
            [
                (p, v, EdgeReach::new(p, v, LIT_MAX)),
                (v, q, EdgeReach::new(v, q, LIT_MAX)),
            ]
        });
        let mut segs = [(p, q, &reach); 3];
        let mut n = 1;
        if let Some(ps) = &parts {
            segs[1] = (ps[0].0, ps[0].1, &ps[0].2);
            segs[2] = (ps[1].0, ps[1].1, &ps[1].2);
            n = 3;
        }
        let segments = &segs[..n];
        self.lit_over(segments, |k| skip.contains(&k), gain);
        if lintels {
            // The segments' grown plan bounds together, a cheap first test per lintel.
            let (mut lo, mut hi) = (reach.lo, reach.hi);
            for &(_, _, r) in segments {
                lo = [lo[0].min(r.lo[0]), lo[1].min(r.lo[1])];
                hi = [hi[0].max(r.hi[0]), hi[1].max(r.hi[1])];
            }
            let base = self.apexes.len();
            for j in self.num_walls..self.panels.len() {
                let b = &self.bounds[j];
                if b[0] > hi[0] || b[2] < lo[0] || b[1] > hi[1] || b[3] < lo[1] {
                    continue;
                }
                if skip.contains(&(base + j - self.num_walls)) {
                    continue;
                }
                let delta = segments
                    .iter()
                    .filter_map(|&(a, b, r)| self.lintel_edge(j, a, b, r).map(|x| x.0))
                    .fold(f64::INFINITY, f64::min);
                if delta < LIT_MAX {
                    apply_edge(delta, false, gain);
                }
            }
        }
    }

    /// The lit-side term of every wall edge (but those `skip` names) passed within
    /// [`LIT_MAX`] by any of `segments`, each edge once, by its smallest detour over them,
    /// multiplied into `gain`. A convex corner counts only when that segment passes it on its
    /// open side ([`Geometry::corner_side`]).
    #[inline]
    fn lit_over(
        &self,
        segments: &[(P3, P3, &EdgeReach)],
        skip: impl Fn(usize) -> bool,
        gain: &mut [f64; NUM_BANDS],
    ) {
        for k in 0..self.apexes.len() {
            if skip(k) {
                continue;
            }
            // The smallest detour over the segments, and that segment's ends.
            let mut near: Option<(f64, P3, P3, f64)> = None;
            for &(a, b, r) in segments {
                if !r.near(self.apexes[k]) {
                    continue;
                }
                let (delta, v) = self.edge_detour(a, b, k);
                if delta < LIT_MAX && near.is_none_or(|n| delta < n.0) {
                    near = Some((delta, a, b, v[2]));
                }
            }
            let Some((delta, a, b, z)) = near else {
                continue;
            };
            let Some(shadow) = self.corner_side(k, a, b, z) else {
                continue;
            };
            apply_edge(delta, shadow, gain);
        }
    }

    /// How the segment a-b passes edge k: on a side it diffracts for (`Some(false)`, any side
    /// of a jamb or a free end; a convex corner's open side), cutting through a convex corner
    /// (`Some(true)`: its shadow side, the segment's ends on the open side and its point
    /// nearest the corner inside the walls' closed angle, which a diffracted path's last leg
    /// may do by a hair, its visibility judged from the inset diffraction points), or not at
    /// all (None: inside the corner's room, or the corner's diffraction point out of sight of
    /// the segment's nearest point, at height `z`). Judged at the corner, not from the
    /// segment's ends: sight lines from the ends sweep across every other edge the segment
    /// grazes (hotel 55: a leg grazing a jamb at (4, 1.5) and the corner (5, 4) beyond it lost
    /// the corner's 5 dB 0.2 mm from where it had it, the pair's early energy +1.79 dB in
    /// 2 mm).
    fn corner_side(&self, k: usize, a: P3, b: P3, z: f64) -> Option<bool> {
        let Some((mid, cos_half)) = self.corner_open[k] else {
            return Some(false);
        };
        let c = self.apexes[k];
        let open = |p: P2| {
            let off = geom::sub(p, c);
            let r = geom::norm(off);
            r <= 1e-9 || geom::dot(off, mid) >= (cos_half - 1e-9) * r
        };
        let n = geom::closest_on_segment(c, xy(a), xy(b));
        if !open(n) {
            return (open(xy(a)) && open(xy(b))).then_some(true);
        }
        let at = [self.edges[k][0], self.edges[k][1], z];
        (!self.panel_blocks([n[0], n[1], z], at)).then_some(false)
    }

    /// The furniture's edge terms for the segment p-q, multiplied into `gain`: per box, when it
    /// cuts the segment, the shadow-side term of the shortest way over its top or around its
    /// side (`box_detour`); otherwise the lit-side term of the nearer of its vertical edges
    /// and the rim of its top where the segment crosses the footprint in plan, nothing beyond
    /// `LIT_MAX`. The two meet at the box's shadow boundary, past a vertical edge as over the
    /// top, so a segment that starts to graze a box loses no step. (A segment above the top
    /// leaving the footprint through a side, away from a corner, still drops the rim's term:
    /// the top's horizontal edges are not traced along.) For a reflection leg (`leg`) the
    /// shadow term fades out from [`BOX_SHADOW_FADE`] and the leg is lost (false) at
    /// [`BOX_SHADOW_MAX`]; the direct sound keeps the unfaded term.
    pub fn box_term(&self, p: P3, q: P3, leg: bool, gain: &mut [f64; NUM_BANDS]) -> bool {
        // Only edges within the detour ellipsoid's semi-minor axis of the segment can be
        // passed within LIT_MAX (see `EdgeReach`); a box that cuts it is within that too.
        let near = EdgeReach::new(p, q, LIT_MAX);
        for b in &self.boxes {
            match self.box_edge(b, p, q, &near) {
                Some((delta, true)) if !leg => apply_shadow(delta, gain),
                Some((delta, true)) if delta >= BOX_SHADOW_MAX => return false,
                Some((delta, true)) => apply_faded(delta, BOX_SHADOW_FADE, BOX_SHADOW_MAX, gain),
                Some((delta, false)) => apply_edge(delta, false, gain),
                None => {}
            }
        }
        true
    }

    /// What box `b` makes of the segment p-q (`near`: its reach for `LIT_MAX`): the detour and
    /// whether the box cuts it (a shadow-side detour, else a lit-side one; [`Geometry::box_term`]),
    /// None when it is out of the lit side's reach.
    #[inline(always)]
    fn box_edge(&self, b: &BoxObstacle, p: P3, q: P3, near: &EdgeReach) -> Option<(f64, bool)> {
        let low = p[2].min(q[2]);
        if low > b.height + near.radius
            || !near.overlaps(b.min, b.max)
            || near.line_clear(b.min, b.max)
        {
            return None;
        }
        let crossing = footprint_crossing(b, p, q);
        let cut = if low < b.height {
            box_cut_in(b, p, q, crossing)
        } else {
            None
        };
        if let Some(cut) = cut {
            return Some((box_detour(b, p, q, cut), true));
        }
        // Over the top: the rim where the segment crosses the footprint lowest; past the side:
        // the vertical edges within reach.
        let mut delta = match crossing {
            Some((t0, t1)) if t0.max(0.0) < t1.min(1.0) => {
                let rim = rim_point(b, p, q, (t0.max(0.0), t1.min(1.0)));
                dist3(p, rim) + dist3(rim, q) - near.len
            }
            _ => f64::INFINITY,
        };
        for c in geom::rect_corners(b.min, b.max) {
            if near.near(c) {
                delta = delta.min(vertical_edge_detour(p, q, c, b.height).0);
            }
        }
        Some((delta, false))
    }

    /// One leg p-q of a reflected path: its edge attenuation multiplied into `gain`; false if
    /// the leg is blocked. A leg no wall cuts gets the lit-side terms of
    /// [`Geometry::lit_attenuation`]; a leg cut by walls is bent around the nearest edge with a
    /// detour below [`LEG_SHADOW_MAX`] around which both parts of the bent leg are free of
    /// walls (shadow-side term, faded). Furniture attenuates either by its edge terms
    /// ([`Geometry::box_term`] on the straight p-q) and takes the leg away only deep in its
    /// shadow ([`BOX_SHADOW_MAX`]).
    /// Edges in `skip` (those whose reflection boundary an end point's reflection already
    /// accounts for; `usize::MAX` for none) are left out.
    pub fn leg(&self, p: P3, q: P3, skip: [usize; 4], gain: &mut [f64; NUM_BANDS]) -> bool {
        // Furniture attenuates the bent leg as it does the free one: at the shadow boundary
        // the two are the same leg.
        self.leg_walls(p, q, skip, gain) && self.box_term(p, q, true, gain)
    }

    /// [`Geometry::leg`] without the furniture's terms (`Geometry::box_term`, which a caller
    /// validating a whole path applies once every leg has passed the walls: most paths are
    /// lost to a wall, and the furniture's terms cost more than the walls' tests).
    pub fn leg_walls(&self, p: P3, q: P3, skip: [usize; 4], gain: &mut [f64; NUM_BANDS]) -> bool {
        let Some(walls) = self.leg_bend(p, q, skip) else {
            return false;
        };
        self.leg_terms(p, q, &walls, gain);
        true
    }

    /// What the walls make of the leg p-q ([`Geometry::leg_walls`] in two steps): None when
    /// they take it away, else whether and round what it bends. Its terms follow from that
    /// ([`Geometry::leg_terms`]), which a caller validating a whole path applies once every
    /// leg has passed: most paths are lost to a wall, most of them after other legs passed.
    pub fn leg_bend(&self, p: P3, q: P3, skip: [usize; 4]) -> Option<LegWalls> {
        let [a, b, c, d] = skip;
        if !self.panel_blocks(p, q) {
            let skip = [a, b, c, d, usize::MAX, usize::MAX];
            return Some(LegWalls { bend: None, skip });
        }
        // The edge the leg bends around with the least attenuation (both parts free, or one
        // bent round a second edge): with two edges at about the same detour (the two jambs of
        // a door), a millimetre must not switch the leg from one it can bend around to one it
        // cannot.
        // A leg that starts on a reflecting panel leaves it on the reflecting face, the
        // face its other end is on: an edge past the panel's back (a corner where the
        // reflecting wall meets another) is out of reach, though the part of the leg to it
        // crosses the panel only at its own end point.
        let bend = self.nearest_edge(
            p,
            q,
            skip,
            LEG_SHADOW_MAX,
            |at| self.vertex_blocked(at, p, q),
            |at| self.vertex_blocked(at, q, p),
        )?;
        // The other edges it passes, as the straight leg does at the bent one's boundary.
        let k2 = bend.second.map_or(usize::MAX, |s| s.0);
        let skip = [a, b, c, d, bend.k, k2];
        Some(LegWalls {
            bend: Some(bend),
            skip,
        })
    }

    /// Multiplies the wall edges' terms of the leg p-q into `gain`, as [`Geometry::leg_bend`]
    /// found it (`walls`): a bent leg's shadow-side terms and the lit-side terms of every other
    /// edge it passes.
    pub fn leg_terms(&self, p: P3, q: P3, walls: &LegWalls, gain: &mut [f64; NUM_BANDS]) {
        if let Some(bend) = walls.bend {
            apply_bend(bend.delta, bend.second.map(|s| s.1), gain);
        }
        let via = walls.bend.map(|b| b.v);
        self.lit_edge(p, q, via, walls.skip, true, gain);
    }
}

/// A reflection leg as the walls leave it ([`Geometry::leg_bend`]): free or bent, and the
/// edges left out of its lit-side terms.
#[derive(Clone, Copy, Debug)]
pub struct LegWalls {
    bend: Option<Bend>,
    skip: [usize; 6],
}

/// A reflection leg's bend ([`Geometry::nearest_edge`]): the edge, its detour over the
/// straight leg and the point of it the leg passes, and a second bend on one part of the leg
/// (edge, detour over that part) when the first edge's diffraction point is out of sight of
/// that part's end.
#[derive(Clone, Copy, Debug)]
struct Bend {
    k: usize,
    delta: f64,
    v: P3,
    second: Option<(usize, f64)>,
}

/// The amplitude factor at 1 kHz of a leg bent by detours `d1` (and `d2`, a second bend), as
/// [`apply_bend`] multiplies it in: what [`Geometry::nearest_edge`] ranks bends by (one band:
/// the bend terms' bands fall together; a single bend's rank falls with its detour).
fn bend_rank(d1: f64, d2: Option<f64>) -> f64 {
    fade_weight(d1 + d2.unwrap_or(0.0), LEG_SHADOW_FADE, LEG_SHADOW_MAX)
        * edge_gain(d1, true, RANK_HZ)
        * d2.map_or(1.0, |d| edge_gain(d, true, RANK_HZ))
}

/// The band [`bend_rank`] ranks by.
const RANK_HZ: f64 = 1000.0;

/// The lit-side term at [`RANK_HZ`] of an edge a leg passes at detour `d` ([`apply_edge`]'s).
fn lit_rank(d: f64) -> f64 {
    if d < LIT_MAX {
        edge_gain(d, false, RANK_HZ).min(1.0)
    } else {
        1.0
    }
}

/// Multiplies the shadow-side terms of a bent leg's detours `d1` (and `d2`) into `gain`,
/// faded out by their sum between [`LEG_SHADOW_FADE`] and [`LEG_SHADOW_MAX`].
fn apply_bend(d1: f64, d2: Option<f64>, gain: &mut [f64; NUM_BANDS]) {
    let fade = fade_weight(d1 + d2.unwrap_or(0.0), LEG_SHADOW_FADE, LEG_SHADOW_MAX);
    for (b, g) in gain.iter_mut().enumerate() {
        let f = BANDS_HZ[b];
        *g *= fade * edge_gain(d1, true, f) * d2.map_or(1.0, |d| edge_gain(d, true, f));
    }
}

/// The plan bounds of the segment p-q grown by 1 um (the intersection test's tolerance along
/// a panel), for the panels' bounds-first tests.
fn plan_bounds(p: P3, q: P3) -> (P2, P2) {
    let m = 1e-6;
    (
        [p[0].min(q[0]) - m, p[1].min(q[1]) - m],
        [p[0].max(q[0]) + m, p[1].max(q[1]) + m],
    )
}

/// Whether panel `w` (plan bounds `r`) cuts the open segment p-q, given the segment's
/// [`plan_bounds`] `lo`, `hi`: the bounds first (a crossing lies in both boxes).
#[inline]
fn crosses(w: &Panel, r: &[f64; 4], p: P3, q: P3, lo: P2, hi: P2) -> bool {
    if r[2] < lo[0] || r[0] > hi[0] || r[3] < lo[1] || r[1] > hi[1] {
        return false;
    }
    let Some((t, _)) = geom::segment_intersection(xy(p), xy(q), w.a, w.b) else {
        return false;
    };
    let z = p[2] + t * (q[2] - p[2]);
    t > T_EPS && t < 1.0 - T_EPS && z >= w.z0 && z <= w.z1
}

/// Where furniture box `b` cuts the open segment p-q: the segment's parameters of entry and
/// exit of the footprint (within [0, 1]), None when it misses the box or passes over it.
fn box_cut(b: &BoxObstacle, p: P3, q: P3) -> Option<(f64, f64)> {
    // The segment runs above the box.
    if p[2].min(q[2]) >= b.height {
        return None;
    }
    box_cut_in(b, p, q, footprint_crossing(b, p, q))
}

/// [`box_cut`] from the segment's [`footprint_crossing`] of box `b`.
fn box_cut_in(b: &BoxObstacle, p: P3, q: P3, crossing: Option<(f64, f64)>) -> Option<(f64, f64)> {
    let (a, c) = crossing?;
    let (t0, t1) = (a.max(T_EPS), c.min(1.0 - T_EPS));
    if t0 >= t1 {
        return None;
    }
    let z0 = p[2] + t0 * (q[2] - p[2]);
    let z1 = p[2] + t1 * (q[2] - p[2]);
    (z0.min(z1) < b.height).then_some((t0, t1))
}

/// Where the segment p-q's plan crosses box `b`'s footprint: the ray parameters of entry and
/// exit (unclamped; (0, 1) for a vertical segment standing in it), None when it misses it.
fn footprint_crossing(b: &BoxObstacle, p: P3, q: P3) -> Option<(f64, f64)> {
    // Its plan bounds miss the footprint.
    if p[0].max(q[0]) < b.min[0]
        || p[0].min(q[0]) > b.max[0]
        || p[1].max(q[1]) < b.min[1]
        || p[1].min(q[1]) > b.max[1]
    {
        return None;
    }
    let d = geom::sub(xy(q), xy(p));
    if geom::norm(d) < 1e-12 {
        return geom::point_in_rect(xy(p), b.min, b.max).then_some((0.0, 1.0));
    }
    geom::ray_rect(xy(p), d, b.min, b.max)
}

/// The point of box `b`'s top rim above where the segment p-q is lowest in the footprint, which
/// it enters and leaves at the parameters `t0`, `t1`.
fn rim_point(b: &BoxObstacle, p: P3, q: P3, (t0, t1): (f64, f64)) -> P3 {
    let t = if q[2] < p[2] { t1 } else { t0 };
    [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]), b.height]
}

/// Detour (metres) of the path p -> vertical edge -> q over the straight p-q for the edge at
/// plan point `e` from the floor up to `top`, and the point on the edge the detour passes.
/// (The case of [`line_edge_detour`] for a vertical edge, written out: the plan distances are
/// the arms and the height the parameter; the hot loops call it for every edge near a leg, and
/// the general form costs 3.6 % more of the arrivals' instructions.)
fn vertical_edge_detour(p: P3, q: P3, e: P2, top: f64) -> (f64, P3) {
    let (dp, dq) = (geom::dist(xy(p), e), geom::dist(xy(q), e));
    let z = if dp + dq > 1e-12 {
        p[2] + (q[2] - p[2]) * dp / (dp + dq)
    } else {
        p[2]
    };
    let v = [e[0], e[1], z.clamp(0.0, top)];
    (dist3(p, v) + dist3(v, q) - dist3(p, q), v)
}

/// Detour (metres) of the path p -> edge -> q over the straight p-q for the straight edge from
/// `a` along the unit vector `u` for `len` metres (a lintel's bottom edge; a vertical edge is
/// the one from the floor up), and the point of the edge it passes: where the path unfolded
/// about the edge's line crosses it, clamped to the edge.
fn line_edge_detour(p: P3, q: P3, a: P3, u: P3, len: f64) -> (f64, P3) {
    let along = |x: P3| {
        let w = [x[0] - a[0], x[1] - a[1], x[2] - a[2]];
        let s = w[0] * u[0] + w[1] * u[1] + w[2] * u[2];
        let r = [w[0] - s * u[0], w[1] - s * u[1], w[2] - s * u[2]];
        (s, (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt())
    };
    let ((sp, rp), (sq, rq)) = (along(p), along(q));
    let s = if rp + rq > 1e-12 {
        sp + (sq - sp) * rp / (rp + rq)
    } else {
        sp
    }
    .clamp(0.0, len);
    let v = [a[0] + s * u[0], a[1] + s * u[1], a[2] + s * u[2]];
    (dist3(p, v) + dist3(v, q) - dist3(p, q), v)
}

/// Detour (metres) of the shortest way over or around box `b` for the segment p-q it cuts
/// (footprint entered and left at `cut`): over the top, through the point of the top's rim
/// above where the segment is lowest in the footprint; around the side, along the shorter
/// of the two chains of the convex hull of p, q and the footprint's corners (the taut string
/// past the vertical edges, its height rising evenly along it), when both ends lie outside the
/// footprint. At a vertical edge or the rim the detour falls to 0 as the cut vanishes.
fn box_detour(b: &BoxObstacle, p: P3, q: P3, (t0, t1): (f64, f64)) -> f64 {
    let straight = dist3(p, q);
    let top = rim_point(b, p, q, (t0, t1));
    let mut best = dist3(p, top) + dist3(top, q) - straight;
    let inside = |v: P2| geom::point_in_rect(v, b.min, b.max);
    if !inside(xy(p)) && !inside(xy(q)) {
        if let Some(routes) = hull_routes(xy(p), xy(q), geom::rect_corners(b.min, b.max)) {
            let dz = q[2] - p[2];
            for plan in routes {
                best = best.min((plan * plan + dz * dz).sqrt() - straight);
            }
        }
    }
    best.max(0.0)
}

/// The plan lengths of the two ways from `p` to `q` around the convex polygon `corners` (p and
/// q outside it, the segment between them crossing it): the two chains between p and q of the
/// convex hull of all the points (Andrew's monotone chain). None when p or q is not a hull
/// vertex.
fn hull_routes(p: P2, q: P2, corners: [P2; 4]) -> Option<[f64; 2]> {
    let mut pts = [p, q, corners[0], corners[1], corners[2], corners[3]];
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let turn = |o: P2, a: P2, b: P2| geom::cross(geom::sub(a, o), geom::sub(b, o));
    let mut hull = [[0.0; 2]; 12];
    let mut n = 0;
    for &v in &pts {
        while n >= 2 && turn(hull[n - 2], hull[n - 1], v) <= 0.0 {
            n -= 1;
        }
        hull[n] = v;
        n += 1;
    }
    let lower = n + 1;
    for &v in pts[..5].iter().rev() {
        while n >= lower && turn(hull[n - 2], hull[n - 1], v) <= 0.0 {
            n -= 1;
        }
        hull[n] = v;
        n += 1;
    }
    // The last point closes the loop at the first.
    n -= 1;
    let hull = &hull[..n];
    let ip = hull.iter().position(|&v| v == p)?;
    let iq = hull.iter().position(|&v| v == q)?;
    let walk = |from: usize, to: usize| {
        let (mut len, mut i) = (0.0, from);
        while i != to {
            let j = (i + 1) % n;
            len += geom::dist(hull[i], hull[j]);
            i = j;
        }
        len
    };
    Some([walk(ip, iq), walk(iq, ip)])
}

/// Half-width (metres) of the footprint given a floor or ceiling reflection next to a wall that
/// runs between its two legs (see `ImageTree::spot_energy`). A reflection's footprint is at
/// least its first Fresnel zone, sqrt(lambda d1 d2 / (d1 + d2)): over 0.25 m at 8 kHz for legs
/// of 3 m, 0.1 m for legs of 0.5 m. 5 cm understates it in every band and for every path in a
/// room, so the blend only smooths what the point model makes a step.
pub const SPOT_HALF_WIDTH: f64 = 0.05;

/// Panels binned by a uniform plan grid of 0.5 m cells: each cell lists the panels whose plan
/// bounds, grown by a margin, overlap it.
#[derive(Clone, Debug)]
struct PanelGrid {
    origin: P2,
    nx: usize,
    ny: usize,
    cells: Vec<Vec<u32>>,
}

const GRID_CELL: f64 = 0.5;

impl PanelGrid {
    /// From the panels' plan bounds (`[min x, min y, max x, max y]` each).
    fn new(bounds: &[[f64; 4]], margin: f64) -> PanelGrid {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for r in bounds {
            for k in 0..2 {
                lo[k] = lo[k].min(r[k] - margin);
                hi[k] = hi[k].max(r[k + 2] + margin);
            }
        }
        if bounds.is_empty() {
            (lo, hi) = ([0.0; 2], [0.0; 2]);
        }
        let n = |k: usize| (((hi[k] - lo[k]) / GRID_CELL).floor() as usize + 1).min(4096);
        let (nx, ny) = (n(0), n(1));
        let mut cells = vec![Vec::new(); nx * ny];
        let cell = |v: f64, k: usize, n: usize| {
            (((v - lo[k]) / GRID_CELL).floor().max(0.0) as usize).min(n - 1)
        };
        for (i, r) in bounds.iter().enumerate() {
            let (x0, x1) = (r[0] - margin, r[2] + margin);
            let (y0, y1) = (r[1] - margin, r[3] + margin);
            for cy in cell(y0, 1, ny)..=cell(y1, 1, ny) {
                for cx in cell(x0, 0, nx)..=cell(x1, 0, nx) {
                    cells[cy * nx + cx].push(i as u32);
                }
            }
        }
        PanelGrid {
            origin: lo,
            nx,
            ny,
            cells,
        }
    }

    fn near(&self, p: P2) -> &[u32] {
        let (fx, fy) = (
            (p[0] - self.origin[0]) / GRID_CELL,
            (p[1] - self.origin[1]) / GRID_CELL,
        );
        if !(fx >= 0.0 && fy >= 0.0) {
            return &[];
        }
        let (cx, cy) = (fx as usize, fy as usize);
        if cx >= self.nx || cy >= self.ny {
            return &[];
        }
        &self.cells[cy * self.nx + cx]
    }
}

/// Cheap necessary tests for an edge's detour to stay below `max` on the segment p-q: the
/// points with |p v| + |v q| < |p q| + max fill an ellipsoid of semi-minor axis
/// b = sqrt(max (2 |p q| + max)) / 2 around the segment, none farther than b from it, and a
/// point's plan distance from the segment's plan is at most its 3-D distance.
struct EdgeReach {
    /// |p q|.
    len: f64,
    /// The detour it was built for.
    max: f64,
    /// b, with 1e-9 of slack for rounding at the boundary.
    radius: f64,
    a: P2,
    d: P2,
    dd: f64,
    /// The segment's plan bounds grown by b.
    lo: P2,
    hi: P2,
}

impl EdgeReach {
    fn new(p: P3, q: P3, max: f64) -> EdgeReach {
        let len = dist3(p, q);
        let (a, d) = (xy(p), geom::sub(xy(q), xy(p)));
        let radius = (max * (2.0 * len + max) / 4.0 * (1.0 + 1e-9) + 1e-12).sqrt();
        EdgeReach {
            len,
            max,
            radius,
            a,
            d,
            dd: geom::dot(d, d),
            lo: [p[0].min(q[0]) - radius, p[1].min(q[1]) - radius],
            hi: [p[0].max(q[0]) + radius, p[1].max(q[1]) + radius],
        }
    }

    /// Whether the plan rectangle [min, max] lies wholly farther than b from the segment's
    /// line (its centre farther than b plus its half-diagonal).
    fn line_clear(&self, min: P2, max: P2) -> bool {
        if self.dd <= 0.0 {
            return false;
        }
        let c = [0.5 * (min[0] + max[0]), 0.5 * (min[1] + max[1])];
        let half = 0.5 * geom::dist(min, max);
        let off = geom::cross(self.d, geom::sub(c, self.a)).abs() / self.dd.sqrt();
        off > self.radius + half
    }

    /// Whether the plan rectangle [min, max] overlaps the segment's plan bounds grown by b.
    fn overlaps(&self, min: P2, max: P2) -> bool {
        self.hi[0] >= min[0] && self.lo[0] <= max[0] && self.hi[1] >= min[1] && self.lo[1] <= max[1]
    }

    /// Whether the plan point `e` (a vertical edge's) lies within b of the segment's plan
    /// (true: the detour may be below `max`).
    fn near(&self, e: P2) -> bool {
        // The grown plan bounds first: most edges are far from most segments.
        if e[0] < self.lo[0] || e[0] > self.hi[0] || e[1] < self.lo[1] || e[1] > self.hi[1] {
            return false;
        }
        let w = geom::sub(e, self.a);
        let t = if self.dd > 0.0 {
            (geom::dot(w, self.d) / self.dd).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let r = geom::sub(w, geom::scale(self.d, t));
        geom::dot(r, r) <= self.radius * self.radius
    }
}

/// The [`WallSplit`]s of every wall: its two ends, on both faces, and the feet of the walls
/// that end on it away from its ends, on the face each stands on.
fn wall_splits(scene: &Scene) -> Vec<Vec<WallSplit>> {
    scene
        .walls
        .iter()
        .enumerate()
        .map(|(i, w)| {
            let sv = geom::sub(w.b, w.a);
            let len2 = geom::dot(sv, sv).max(1e-12);
            let mut out = Vec::new();
            for u in [0.0, 1.0] {
                out.push(WallSplit {
                    u,
                    face: 0,
                    top: w.height,
                });
            }
            for (j, v) in scene.walls.iter().enumerate() {
                if j == i {
                    continue;
                }
                for (foot, other) in [(v.a, v.b), (v.b, v.a)] {
                    let u = geom::dot(geom::sub(foot, w.a), sv) / len2;
                    let off = geom::cross(sv, geom::sub(foot, w.a)).abs() / len2.sqrt();
                    let along = u * len2.sqrt();
                    if off > 1e-3 || along < 1e-3 || along > len2.sqrt() - 1e-3 {
                        continue;
                    }
                    let side = geom::cross(sv, geom::sub(other, w.a));
                    if side.abs() / len2.sqrt() < 1e-3 {
                        continue;
                    }
                    out.push(WallSplit {
                        u,
                        face: if side > 0.0 { 1 } else { -1 },
                        top: v.height,
                    });
                }
            }
            out
        })
        .collect()
}

/// Per wall of `walls`, the others meeting it at an angle at one of its ends.
fn corner_walls(walls: &[Panel]) -> Vec<Vec<u32>> {
    let meets = |a: &Panel, b: &Panel| {
        [a.a, a.b]
            .iter()
            .any(|&e| geom::dist(e, b.a) < 1e-6 || geom::dist(e, b.b) < 1e-6)
            && geom::cross(geom::sub(a.b, a.a), geom::sub(b.b, b.a)).abs() > 1e-9
    };
    walls
        .iter()
        .enumerate()
        .map(|(j, a)| {
            (0..walls.len())
                .filter(|&k| k != j && meets(a, &walls[k]))
                .map(|k| k as u32)
                .collect()
        })
        .collect()
}

/// The convex corners of a scene's walls: wall end points where walls meet (no opening edge
/// there) and the largest angle between the walls leaving the point exceeds a half turn. Per
/// corner: the point, the unit bisector of that open angle, half the angle, and the lowest
/// height of the walls there. Free ends (one wall) are left out: they are diffraction edges
/// of their own.
fn convex_corners(scene: &Scene) -> Vec<(P2, P2, f64, f64)> {
    use std::f64::consts::{PI, TAU};
    let near = |p: P2, q: P2| geom::dist(p, q) < 1e-3;
    let mut points: Vec<P2> = Vec::new();
    for w in &scene.walls {
        for end in [w.a, w.b] {
            if !points.iter().any(|&q| near(q, end)) {
                points.push(end);
            }
        }
    }
    let mut out = Vec::new();
    for p in points {
        if scene.openings.iter().any(|o| near(p, o.a) || near(p, o.b)) {
            continue;
        }
        let (mut angles, mut top) = (Vec::new(), f64::INFINITY);
        for w in &scene.walls {
            let d = geom::sub(w.b, w.a);
            let dirs: &[P2] = if near(p, w.a) {
                &[d]
            } else if near(p, w.b) {
                &[[-d[0], -d[1]]]
            } else if geom::point_segment_dist(p, w.a, w.b) < 1e-3 {
                &[d, [-d[0], -d[1]]]
            } else {
                continue;
            };
            angles.extend(dirs.iter().map(|v| v[1].atan2(v[0])));
            top = top.min(w.height);
        }
        if angles.len() < 2 {
            continue;
        }
        angles.sort_by(f64::total_cmp);
        let n = angles.len();
        let (gap, lo) = (0..n)
            .map(|i| {
                let hi = if i + 1 < n {
                    angles[i + 1]
                } else {
                    angles[0] + TAU
                };
                (hi - angles[i], angles[i])
            })
            .fold((0.0, 0.0), |b, g| if g.0 > b.0 { g } else { b });
        if gap > PI + 1e-6 {
            let mid = lo + 0.5 * gap;
            out.push((p, [mid.cos(), mid.sin()], 0.5 * gap, top));
        }
    }
    out
}

/// Multiplies the edge attenuation of a detour `delta` into `gain`: lit side (`shadow` false)
/// as [`edge_db`]; shadow side as [`edge_db`] faded out (raised cosine in energy) between
/// [`LEG_SHADOW_FADE`] and [`LEG_SHADOW_MAX`], for bent reflection legs and reflections past a
/// wall's end. The caller drops the path when `delta >= LEG_SHADOW_MAX`.
pub fn apply_edge(delta: f64, shadow: bool, gain: &mut [f64; NUM_BANDS]) {
    if shadow {
        apply_faded(delta, LEG_SHADOW_FADE, LEG_SHADOW_MAX, gain);
    } else if delta < LIT_MAX {
        // The lit term rises with frequency to 1 (`edge_gain`) and the bands ascend: the
        // first band at 1 ends it.
        for (b, g) in gain.iter_mut().enumerate() {
            let e = edge_gain(delta, false, BANDS_HZ[b]);
            if e >= 1.0 {
                break;
            }
            *g *= e;
        }
    }
}

/// Multiplies the shadow-side term of a detour `delta` into `gain`, faded out (raised cosine
/// in energy) from full weight at `from` to nothing at `max`.
fn apply_faded(delta: f64, from: f64, max: f64, gain: &mut [f64; NUM_BANDS]) {
    let fade = fade_weight(delta, from, max);
    for (b, g) in gain.iter_mut().enumerate() {
        *g *= fade * edge_gain(delta, true, BANDS_HZ[b]);
    }
}

/// The amplitude weight of a raised-cosine fade (in energy) from 1 at `from` to 0 at `max`.
fn fade_weight(delta: f64, from: f64, max: f64) -> f64 {
    if delta <= from {
        1.0
    } else {
        let u = ((delta - from) / (max - from)).min(1.0);
        (0.5 * (1.0 + (std::f64::consts::PI * u).cos())).sqrt()
    }
}

/// Multiplies `gain` by the shadow-side edge term of a detour `delta` per band, unfaded (the
/// direct sound's diffracted path and a box top it goes over).
fn apply_shadow(delta: f64, gain: &mut [f64; NUM_BANDS]) {
    for (b, v) in gain.iter_mut().enumerate() {
        *v *= edge_gain(delta, true, BANDS_HZ[b]);
    }
}

/// Amplitude factor of air absorption over `d` metres, per band.
pub fn air_gain(d: f64) -> [f64; NUM_BANDS] {
    std::array::from_fn(|b| 10f64.powf(-AIR_DB_PER_M[b] * d / 20.0))
}

/// 10^(-5/20): the edge term's 5 dB of both sides at the shadow boundary.
const AT_BOUNDARY: f64 = 0.562_341_325_190_349_1;

/// Edge attenuation (dB) for a detour `delta` (metres, >= 0) at frequency `f`: in the shadow
/// (`shadow` true) Maekawa's [`maekawa_db`]; on the lit side Kurze & Anderson's
/// 5 + 20 log10(x / tan x), x = sqrt(2 pi N), from 5 dB at the boundary down to 0 dB. Both sides
/// meet at 5 dB for delta = 0, so the level is continuous across the shadow boundary.
pub fn edge_db(delta: f64, shadow: bool, f: f64) -> f64 {
    if shadow {
        return maekawa_db(delta, f);
    }
    let n = 2.0 * delta.max(0.0) * f / SPEED_OF_SOUND;
    let x = (2.0 * std::f64::consts::PI * n).sqrt();
    if x < 1e-6 {
        5.0
    } else if x >= 1.2 {
        0.0
    } else {
        (5.0 + 20.0 * (x / x.tan()).log10()).max(0.0)
    }
}

/// The amplitude factor of [`edge_db`], 10^(-edge_db / 20), without its logarithm and power:
/// 10^(-1/4) tanh(x) / x in the shadow (at least the cap's 10^(-25/20)), 10^(-1/4) tan(x) / x on
/// the lit side (at most 1). The hot loop of the image sources calls it per band and leg.
pub fn edge_gain(delta: f64, shadow: bool, f: f64) -> f64 {
    // 10^(-MAX_DIFFRACTION_DB / 20), the 25 dB cap.
    const AT_CAP: f64 = 0.056_234_132_519_034_91;
    let n = 2.0 * delta.max(0.0) * f / SPEED_OF_SOUND;
    let x = (2.0 * std::f64::consts::PI * n).sqrt();
    if x < 1e-6 {
        return AT_BOUNDARY;
    }
    if shadow {
        // tanh <= 1: from x = 10 on (AT_BOUNDARY / 10 = AT_CAP) the cap holds.
        if x >= 10.0 {
            return AT_CAP;
        }
        (AT_BOUNDARY * x.tanh() / x).max(AT_CAP)
    } else if x >= 1.2 {
        1.0
    } else {
        (AT_BOUNDARY * x.tan() / x).min(1.0)
    }
}

/// Maekawa's barrier attenuation (dB) for path-length difference `delta` at frequency `f`,
/// using the Kurze-Anderson closed form of his chart; capped at `MAX_DIFFRACTION_DB` (25 dB).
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
    /// Plan path length source -> (true) edge k (infinite if unreachable).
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
        // Furniture does not cut a route from edge to edge: a leg over a box is attenuated
        // by its top (`direct_arrivals`), as the direct sound over it is.
        for k in 0..n {
            if !g.panel_blocks(s, at(k)) {
                dist[k] = geom::dist(xy(source), g.apexes[k]);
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
                let nd = dist[u] + geom::dist(g.apexes[u], g.apexes[v]);
                if nd < dist[v] && !g.panel_blocks(at(u), at(v)) {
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

    /// Edges of the path source -> ... -> edge k, in order.
    fn chain(&self, k: usize) -> Vec<usize> {
        let mut v = vec![k];
        let mut c = self.prev[k];
        while c != usize::MAX && v.len() <= self.prev.len() {
            v.push(c);
            c = self.prev[c];
        }
        v.reverse();
        v
    }
}

/// The non-reflected arrivals at `receiver`: the direct sound when no wall is in the way (with
/// the lit-side terms of the nearest edge and box top, or the over-the-top diffraction of the
/// box in the way); otherwise the direct sound through the walls it crosses (transmission
/// loss) and the shortest diffracted path through openings and around free wall ends.
pub fn direct_arrivals(g: &Geometry, ep: &EdgePaths, receiver: P3, out: &mut Vec<Arrival>) {
    let s = ep.source;
    let d = dist3(s, receiver).max(MIN_DISTANCE);
    let dir = unit(sub3(s, receiver));
    let air = air_gain(d);
    let mut crossed = Vec::new();
    g.crossed_panels(s, receiver, &mut crossed);
    if crossed.is_empty() {
        let mut gain: [f64; NUM_BANDS] = std::array::from_fn(|b| air[b] / d);
        // Edges passed on their lit side, and over the top of a box on the way (its shadow
        // side when it cuts the line): the edge term whether or not a box is in the way, so
        // the line meets the path bent around the edge at its shadow boundary.
        g.lit_attenuation(s, receiver, [usize::MAX; 2], false, &mut gain);
        out.push(Arrival {
            delay: dist3(s, receiver) / SPEED_OF_SOUND,
            gain,
            dir,
        });
        return;
    }
    // Transmitted direct sound.
    let tl = g.transmission_loss(s, receiver);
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
        let total = ep.dist[k] + geom::dist(g.apexes[k], xy(receiver));
        if total < best.0 && !g.panel_blocks([g.edges[k][0], g.edges[k][1], ep.z], r_at) {
            best = (total, k);
        }
    }
    if best.1 == usize::MAX {
        return;
    }
    let ids = ep.chain(best.1);
    let chain: Vec<P2> = ids.iter().map(|&k| g.apexes[k]).collect();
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
    let rows = chain_rows(&pts);
    for delta in chain_detours(&pts, &rows) {
        apply_shadow(delta, &mut gain);
    }
    // The legs pass other edges on their lit side (a leg that grazes the next edge is at that
    // edge's shadow boundary, where its level must meet the path bent around it), each edge
    // once, by its smallest detour over the legs. Through an edge the path passes straight a
    // leg runs on, both ways, to where the neighbour leg's run ends (weighted by the
    // straightness, as the arms are): a chain with an edge passed exactly straight and the
    // chain without it (the best last edge switches between the two where the receiver
    // crosses that edge's shadow boundary) then pass the other edges over the same segments,
    // not over parts of them (-1.24 and -1.46 dB in 1.4 mm on apartments 24 and 36: a jamb
    // at a detour of 0.19 m over the segment and 0.39 m over its part; a box).
    let n = pts.len();
    let node = |i: usize| -> P3 {
        match i {
            0 => s,
            _ if i == n - 1 => receiver,
            _ => [pts[i][0], pts[i][1], ep.z],
        }
    };
    let lerp = |p: P3, q: P3, w: f64| -> P3 { std::array::from_fn(|c| p[c] + w * (q[c] - p[c])) };
    let (mut starts, mut ends) = (vec![s; n - 1], vec![receiver; n - 1]);
    for i in 1..n - 1 {
        starts[i] = lerp(node(i), starts[i - 1], rows[i][0]);
    }
    for i in (0..n - 2).rev() {
        ends[i] = lerp(node(i + 1), ends[i + 1], rows[i + 1][0]);
    }
    let reach: Vec<EdgeReach> = (0..n - 1)
        .map(|i| EdgeReach::new(starts[i], ends[i], LIT_MAX))
        .collect();
    let runs: Vec<(P3, P3, &EdgeReach)> = (0..n - 1)
        .map(|i| (starts[i], ends[i], &reach[i]))
        .collect();
    // (The chain's own edges take their shadow terms above.)
    g.lit_over(&runs, |k| ids.contains(&k), &mut gain);
    // The furniture likewise, each box once, by its strongest term over the runs (a box
    // cut by one, the unfaded shadow term over its top or round its side, as the direct
    // sound takes: furniture does not cut an edge route).
    for b in &g.boxes {
        let mut term = [1.0_f64; NUM_BANDS];
        for &(p, q, reach) in &runs {
            let mut t = [1.0; NUM_BANDS];
            match g.box_edge(b, p, q, reach) {
                Some((delta, true)) => apply_shadow(delta, &mut t),
                Some((delta, false)) => apply_edge(delta, false, &mut t),
                None => continue,
            }
            for (m, v) in term.iter_mut().zip(t) {
                *m = m.min(v);
            }
        }
        for (v, m) in gain.iter_mut().zip(term) {
            *v *= m;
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

/// How sharply an edge passed almost straight stops counting as straight for the arms of its
/// neighbours' detours ([`chain_detours`]): the weight cos^(2 STRAIGHT_POWER)(turn / 2) is
/// 0.68 at a 5 degree turn, 0.22 at 10 and 0.002 at 20.
const STRAIGHT_POWER: i32 = 200;

/// Per vertex of the plan path `pts`: how straight the path runs through it (the end points
/// 0), its arm back towards the source and its arm on to the receiver ([`chain_detours`]; one
/// allocation, each weight computed once).
fn chain_rows(pts: &[P2]) -> Vec<[f64; 3]> {
    let n = pts.len();
    let leg = |i: usize| geom::dist(pts[i], pts[i + 1]);
    let mut rows = vec![[0.0; 3]; n];
    for (i, row) in rows
        .iter_mut()
        .enumerate()
        .take(n.saturating_sub(1))
        .skip(1)
    {
        let (a, b) = (geom::sub(pts[i], pts[i - 1]), geom::sub(pts[i + 1], pts[i]));
        let (na, nb) = (geom::norm(a), geom::norm(b));
        row[0] = if na < 1e-12 || nb < 1e-12 {
            1.0
        } else {
            (0.5 * (1.0 + geom::dot(a, b) / (na * nb))).powi(STRAIGHT_POWER)
        };
    }
    // (The end points' weight stays 0: an arm stops at the source and at the receiver.)
    for i in 1..n {
        rows[i][1] = leg(i - 1) + rows[i - 1][0] * rows[i - 1][1];
    }
    for i in (0..n.saturating_sub(1)).rev() {
        rows[i][2] = leg(i) + rows[i + 1][0] * rows[i + 1][2];
    }
    rows
}

/// The Maekawa detour of each interior vertex of the plan path `pts` (source, edges,
/// receiver). Each bend's detour is taken over a triangle of arms along its two legs: an arm
/// is the leg to its neighbour plus, weighted by how straight the path runs through that
/// neighbour, the neighbour's own arm onwards. Past a sharp bend that is the neighbour
/// (Maekawa per edge over its neighbours on the path); through an edge passed straight it is
/// the path onwards, so a chain with an edge it grazes (a zero detour there) and the chain
/// without it (which passes that edge on its lit side) give the other bends the same detours:
/// the best chain switches between the two where the receiver crosses that edge's shadow
/// boundary (2.5 dB in 1.2 mm, when only the neighbours counted). `rows`: [`chain_rows`].
fn chain_detours<'a>(pts: &'a [P2], rows: &'a [[f64; 3]]) -> impl Iterator<Item = f64> + 'a {
    let n = pts.len();
    (1..n.saturating_sub(1)).map(move |i| {
        let v = pts[i];
        let end = |to: P2, arm: f64| {
            let d = geom::sub(to, v);
            let l = geom::norm(d);
            if l < 1e-12 {
                v
            } else {
                geom::add(v, geom::scale(d, arm / l))
            }
        };
        let [_, before, after] = rows[i];
        let (a, b) = (end(pts[i - 1], before), end(pts[i + 1], after));
        (before + after - geom::dist(a, b)).max(0.0)
    })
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
    fn a_chain_bend_takes_its_neighbours_past_sharp_bends_and_the_path_onwards_past_straight_ones()
    {
        let neighbours =
            |w: &[P2]| geom::dist(w[0], w[1]) + geom::dist(w[1], w[2]) - geom::dist(w[0], w[2]);
        // Two right-angle bends: each bend's detour over its neighbours, to 1e-6 m (the
        // weight of a quarter turn is 0.5^200).
        let sharp = [[0.0, 0.0], [2.0, 0.0], [2.0, 3.0], [5.0, 3.0]];
        let d: Vec<f64> = chain_detours(&sharp, &chain_rows(&sharp)).collect();
        for (i, w) in sharp.windows(3).enumerate() {
            assert!(
                (d[i] - neighbours(w)).abs() < 1e-6,
                "bend {i}: {} vs {}",
                d[i],
                neighbours(w)
            );
        }
        // An edge passed exactly straight (at (4, 2), on the line from (2.5, 2.5) to the
        // receiver): no detour of its own, and the first bend's detour is the one without it.
        let with = [[0.25, 0.25], [2.5, 2.5], [4.0, 2.2], [11.25, 0.75]];
        let without = [with[0], with[1], with[3]];
        let (a, b): (Vec<f64>, Vec<f64>) = (
            chain_detours(&with, &chain_rows(&with)).collect(),
            chain_detours(&without, &chain_rows(&without)).collect(),
        );
        assert!(a[1].abs() < 1e-12, "straight edge's detour {}", a[1]);
        assert!(
            (a[0] - b[0]).abs() < 1e-12,
            "first bend {} vs {}",
            a[0],
            b[0]
        );
        assert!((b[0] - neighbours(&without)).abs() < 1e-12);
    }

    #[test]
    fn maekawa_grows_with_path_difference_and_frequency() {
        assert!((maekawa_db(0.0, 1000.0) - 5.0).abs() < 1e-9);
        assert!(maekawa_db(0.1, 1000.0) > maekawa_db(0.01, 1000.0));
        assert!(maekawa_db(0.1, 4000.0) > maekawa_db(0.1, 250.0));
        assert!(maekawa_db(100.0, 8000.0) <= MAX_DIFFRACTION_DB);
    }

    #[test]
    fn edge_gain_is_the_gain_of_edge_db() {
        for shadow in [false, true] {
            for i in 0..4000 {
                let delta = 1e-7 * 1.005f64.powi(i);
                for f in BANDS_HZ {
                    let (a, b) = (
                        edge_gain(delta, shadow, f),
                        db_to_gain(-edge_db(delta, shadow, f)),
                    );
                    assert!(
                        (a - b).abs() <= 1e-12 * b,
                        "{delta} {shadow} {f}: {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_way_around_a_box_is_the_shorter_of_over_and_around() {
        let b = BoxObstacle {
            min: [0.0, 0.0],
            max: [1.0, 1.0],
            height: 2.0,
            material: 0,
        };
        // Through the middle at 1 m: over the top (0.65 m) or around a side past two corners,
        // sqrt(1.25) + 1 + sqrt(1.25) - 3 = sqrt(5) - 2.
        let (p, q) = ([-1.0, 0.5, 1.0], [2.0, 0.5, 1.0]);
        let cut = box_cut(&b, p, q).expect("cuts");
        assert!((box_detour(&b, p, q, cut) - (5f64.sqrt() - 2.0)).abs() < 1e-12);
        // Clipping a corner: the way round that corner alone, a few millimetres.
        let (p, q) = ([0.0, 1.9, 1.0], [1.9, 0.0, 1.0]);
        let cut = box_cut(&b, p, q).expect("cuts");
        let want = 2.0 * (1.0f64 + 0.81).sqrt() - 1.9 * 2f64.sqrt();
        assert!((box_detour(&b, p, q, cut) - want).abs() < 1e-12);
        // Just past the corner it does not cut; over the top it does not either.
        assert!(box_cut(&b, [0.0, 2.1, 1.0], [2.1, 0.0, 1.0]).is_none());
        assert!(box_cut(&b, [-1.0, 0.5, 2.1], [2.0, 0.5, 2.1]).is_none());
    }

    #[test]
    fn edge_reach_never_rejects_a_short_detour() {
        // Any point v whose detour |p v| + |v q| - |p q| is below `max` must pass the plan test
        // (pseudo-random segments, points and heights, many near the boundary).
        let mut rnd = crate::util::xorshift_unit(0x2545_F491_4F6C_DD1D);
        let (mut short, mut rejected) = (0, 0);
        for _ in 0..200_000 {
            let p = [8.0 * rnd(), 8.0 * rnd(), 3.0 * rnd()];
            let q = [8.0 * rnd(), 8.0 * rnd(), 3.0 * rnd()];
            let max = [LIT_MAX, LEG_SHADOW_MAX][usize::from(rnd() < 0.5)];
            let t = rnd();
            let mid = [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
            let r = 2.0 * rnd();
            let phi = std::f64::consts::TAU * rnd();
            let v = [mid[0] + r * phi.cos(), mid[1] + r * phi.sin(), 3.0 * rnd()];
            let delta = dist3(p, v) + dist3(v, q) - dist3(p, q);
            let reach = EdgeReach::new(p, q, max).near(xy(v));
            if delta < max {
                short += 1;
                assert!(
                    reach,
                    "p {p:?} q {q:?} v {v:?}: detour {delta} < {max} rejected"
                );
            } else if !reach {
                rejected += 1;
            }
        }
        // And it rejects something: the test is not vacuous.
        assert!(
            short > 10_000 && rejected > 10_000,
            "{short} short, {rejected} rejected"
        );
    }

    #[test]
    fn panel_grid_lists_every_panel_near_a_point() {
        let s = Scene::shoebox(6.0, 5.0, 3.0, 0.2, 0.0).unwrap();
        let g = Geometry::new(&s);
        for i in 0..=120 {
            for j in 0..=100 {
                let p = [-0.1 + 0.05 * f64::from(i), -0.1 + 0.05 * f64::from(j)];
                for (k, w) in g.panels.iter().enumerate() {
                    if geom::point_segment_dist(p, w.a, w.b) < SPOT_HALF_WIDTH {
                        assert!(g.panels_near(p).contains(&(k as u32)), "{p:?} panel {k}");
                    }
                }
            }
        }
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
