//! Specular early reflections by the image-source method over walls (two-sided vertical quads),
//! the floor and the ceiling. The image tree depends only on the source; every path is
//! validated per receiver by backtracing: each reflection point must lie on its surface and
//! every segment of the path must be free of walls and lintels (or bent around an edge);
//! furniture attenuates a segment by its edges and takes it away only deep in its shadow.
//!
//! Pruning: a wall is reflected first only if the source reaches some sample point of it by a
//! leg (`Geometry::leg`: straight, or bent around an edge past a jamb or over a lintel), and a
//! wall follows another only if some sample points of the two see each other past walls and
//! lintels (furniture does not prune: a leg past it is attenuated, not cut); floor and
//! ceiling reflections in between leave the path's plan straight, so the test is the same
//! whichever order the commuting reflections come in (a path C-W and its twin W-C through a
//! wall's top corner are kept or pruned together). Images farther than the RIR length are
//! dropped. Wall-to-wall sight is straight: a necessary condition for straight legs only (a
//! bent leg between two walls can be lost; see docs/acoustics.md).

use crate::scene::geom::{self, P2};
use crate::scene::NUM_BANDS;

use super::paths::{
    air_gain, apply_edge, dist3, face_of, sub3, unit, xy, Arrival, Geometry, LegWalls, Panel,
    JUNCTION_NUDGE, LEG_SHADOW_MAX, ON_PANEL_EPS, P3, SPOT_HALF_WIDTH,
};

use super::{MIN_DISTANCE, SPEED_OF_SOUND};

#[cfg(doc)]
use super::paths::WallSplit;

/// A reflecting surface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reflector {
    Wall(u32),
    Floor,
    Ceiling,
}

/// One image source: its position, the reflector that made it and its parent image.
#[derive(Clone, Debug)]
pub struct Image {
    pub pos: P3,
    pub refl: Reflector,
    /// Parent image index (u32::MAX = the source itself).
    pub parent: u32,
    /// Taken only for a corner (its wall out of the pruning's sight from the chain's last
    /// one): no arrival of its own, only its chain on to the wall at that corner.
    pub silent: bool,
}

/// All image sources of one source up to the configured order.
#[derive(Clone, Debug)]
pub struct ImageTree {
    pub source: P3,
    pub images: Vec<Image>,
}

/// Wall-to-wall visibility (symmetric, row-major over walls) from sample points every
/// ~0.5 m along each wall at three heights (see `wall_samples`).
pub fn wall_visibility(g: &Geometry) -> Vec<bool> {
    let n = g.num_walls;
    let samples: Vec<Vec<P3>> = (0..n).map(|i| wall_samples(g, i)).collect();
    let mut vis = vec![false; n * n];
    for i in 0..n {
        for j in i + 1..n {
            let seen = samples[i]
                .iter()
                .any(|&p| samples[j].iter().any(|&q| !g.panel_blocks(p, q)));
            vis[i * n + j] = seen;
            vis[j * n + i] = seen;
        }
    }
    vis
}

/// Sample points of wall `i` for the pruning: every ~0.5 m along it, each at mid-height and
/// 5 cm above its foot and below its top, so a wall seen only low or high (past a piece of
/// furniture, or where a path meets it at its corner with the floor or the ceiling) is not
/// pruned.
fn wall_samples(g: &Geometry, i: usize) -> Vec<P3> {
    let w = &g.panels[i];
    let len = geom::dist(w.a, w.b);
    let k = ((len / 0.5).ceil() as usize).max(3);
    let zs = [w.z0 + 0.05, 0.5 * (w.z0 + w.z1), w.z1 - 0.05];
    (0..k)
        .flat_map(|s| {
            let t = (s as f64 + 0.5) / k as f64;
            let p = geom::add(w.a, geom::scale(geom::sub(w.b, w.a), t));
            zs.map(|z| [p[0], p[1], z])
        })
        .collect()
}

fn reflect_wall(p: P3, a: P2, b: P2) -> P3 {
    let d = geom::sub(b, a);
    let n = [-d[1], d[0]];
    let nn = geom::dot(n, n);
    let k = 2.0 * geom::dot(geom::sub(xy(p), a), n) / nn;
    [p[0] - k * n[0], p[1] - k * n[1], p[2]]
}

/// A point of a path being traced (`ImageTree::path_energy`): where it is, its step in the
/// image chain (`usize::MAX` for the receiver and the source), and what the walls make of the
/// leg to it from the point before (None for the receiver and for a repeated point).
type PathPoint = (P3, usize, Option<LegWalls>);

impl ImageTree {
    /// Image sources of `source` up to `order`, within `max_dist` metres of it;
    /// `Err(Interrupted)` on Ctrl-C (checked once per parent image).
    pub fn new(
        g: &Geometry,
        vis: &[bool],
        source: P3,
        order: u32,
        max_dist: f64,
    ) -> crate::Result<ImageTree> {
        let n = g.num_walls;
        let seen_by_source: Vec<bool> = (0..n)
            .map(|i| {
                let samples = wall_samples(g, i);
                samples.iter().any(|&q| !g.blocked(source, q))
                    || samples
                        .iter()
                        .any(|&q| g.leg(source, q, [usize::MAX; 4], &mut [1.0; NUM_BANDS]))
            })
            .collect();
        // A corner's two orders of reflection are kept together. On either side of the
        // corner's diagonal only one order is valid; a path reaching the corner by bent legs,
        // past no straight sight line between the sample points, kept only the order whose
        // first wall the pruning saw (apartment 69: W9-W15-W0 without W9-W0-W15, the pair's
        // early energy -18.7 dB in 1.3 mm). A wall the pruning does not see from the chain's
        // last one is still taken when a wall at its corner (`Geometry::corner_walls`) is
        // seen, its chain then going on only to that wall.
        let sees = |i: u32, j: usize| match i {
            u32::MAX => seen_by_source[j],
            i => vis[i as usize * n + j],
        };
        let mut images: Vec<Image> = Vec::new();
        // Per image, the last wall of its chain (u32::MAX: none, only the floor and ceiling).
        let mut last_wall: Vec<u32> = Vec::new();
        // Per image taken only for a corner, the walls its chain may go on to.
        let mut only: Vec<Option<Vec<u32>>> = Vec::new();
        let mut level: Vec<u32> = Vec::new();
        let reflectors: Vec<Reflector> = (0..n as u32)
            .map(Reflector::Wall)
            .chain([Reflector::Floor, Reflector::Ceiling])
            .collect();
        for o in 0..order {
            let parents: Vec<u32> = if o == 0 {
                vec![u32::MAX]
            } else {
                std::mem::take(&mut level)
            };
            for &par in &parents {
                crate::util::check_interrupt()?;
                let (ppos, prefl, pwall) = if par == u32::MAX {
                    (source, None, u32::MAX)
                } else {
                    let im = &images[par as usize];
                    (im.pos, Some(im.refl), last_wall[par as usize])
                };
                let allowed = if par == u32::MAX {
                    None
                } else {
                    only[par as usize].clone()
                };
                for &r in &reflectors {
                    if Some(r) == prefl {
                        continue;
                    }
                    let mut next = None;
                    let pos = match r {
                        Reflector::Wall(j) => {
                            if allowed.as_ref().is_some_and(|ks| !ks.contains(&j)) {
                                continue;
                            }
                            let j = j as usize;
                            // Floor and ceiling reflections leave a path's plan straight: the
                            // wall before them (or the source) must see this one, whichever
                            // order the commuting reflections come in.
                            if !sees(pwall, j) {
                                let ks: Vec<u32> = g.corner_walls[j]
                                    .iter()
                                    .copied()
                                    .filter(|&k| k != pwall && sees(pwall, k as usize))
                                    .collect();
                                if ks.is_empty() {
                                    continue;
                                }
                                next = Some(ks);
                            }
                            reflect_wall(ppos, g.panels[j].a, g.panels[j].b)
                        }
                        _ if allowed.is_some() => continue,
                        Reflector::Floor => [ppos[0], ppos[1], -ppos[2]],
                        Reflector::Ceiling => [ppos[0], ppos[1], 2.0 * g.ceiling - ppos[2]],
                    };
                    if dist3(pos, source) > max_dist {
                        continue;
                    }
                    level.push(images.len() as u32);
                    last_wall.push(match r {
                        Reflector::Wall(j) => j,
                        _ => pwall,
                    });
                    let silent = next.is_some();
                    only.push(next);
                    images.push(Image {
                        pos,
                        refl: r,
                        parent: par,
                        silent,
                    });
                }
            }
        }
        Ok(ImageTree { source, images })
    }

    /// Validated specular arrivals at `receiver`, appended to `out`.
    ///
    /// Each path is backtraced from the receiver through the images (last reflection first).
    /// A reflection point must lie on its surface; every leg must be free of walls, lintels and
    /// furniture, and the path may not pass through a panel at a reflection point itself
    /// ([`Geometry::vertex_blocked`]).
    ///
    /// Junctions, where a millimetre decides between different paths, are given the mean of
    /// their sides, so the level there lies between its neighbours' instead of off both:
    /// - a reflection point cut off at a junction of panels (a floor or ceiling point right
    ///   under or over a wall or a wall junction, a wall point at a T junction) is evaluated
    ///   on each side of it, moved there by [`JUNCTION_NUDGE`] (along the wall for a wall
    ///   point, into each sector between the panels for a floor or ceiling point,
    ///   [`Geometry::junction_sectors`]): each side's path, its leg across the junction bent
    ///   around an edge or lost, weighted by that side's share (half, or the sector's angle);
    /// - a wall reflection exactly at a wall end that is not a diffracting edge (an end shared
    ///   with a collinear wall, which reflects the other half, or a corner past which nothing
    ///   reflects) counts at half the energy;
    /// - a reflection point at a wall's floor or ceiling corner, or on a room's edge, up to
    ///   rounding, is on the wall and in the room.
    pub fn arrivals(&self, g: &Geometry, receiver: P3, out: &mut Vec<Arrival>) {
        let mut chain: Vec<u32> = Vec::with_capacity(8);
        let mut pts: Vec<PathPoint> = Vec::with_capacity(10);
        let mut unfolded: Vec<P3> = Vec::with_capacity(10);
        for k in 0..self.images.len() {
            if self.images[k].silent {
                continue;
            }
            chain.clear();
            let mut c = k as u32;
            while c != u32::MAX {
                chain.push(c);
                c = self.images[c as usize].parent;
            }
            let Some(energy) = self.spot_energy(g, &chain, receiver, &mut pts, &mut unfolded)
            else {
                continue;
            };
            let last = &self.images[k];
            let len = dist3(receiver, last.pos).max(MIN_DISTANCE);
            let air = air_gain(len);
            out.push(Arrival {
                delay: dist3(receiver, last.pos) / SPEED_OF_SOUND,
                gain: std::array::from_fn(|b| energy[b].sqrt() * air[b] / len),
                dir: unit(sub3(last.pos, receiver)),
            });
        }
    }

    /// The energy of the path of `chain` at `receiver` (as [`ImageTree::path_energy`]), with a
    /// floor or ceiling reflection point near a wall that runs between its two legs given a
    /// footprint: the point model would switch the path at the wall's line (on one side the
    /// leg towards the source crosses the wall, on the other the leg towards the receiver,
    /// each bent around a different edge, or lost), so a millimetre would decide between two
    /// levels. A uniform spot of half-width [`SPOT_HALF_WIDTH`] across the line puts the share
    /// (w - s) / 2w of it on the far side, s the point's distance from the line: the energy is
    /// that mix of the path here and the path with the point mirrored across the line. At the
    /// line itself (s -> 0) this is the mean of the two sides; a point on the line (within
    /// [`ON_PANEL_EPS`], where a leg runs along the wall) is traced [`JUNCTION_NUDGE`] to
    /// either side of it, half each, as a junction is. At s = w the path alone. Only the
    /// nearest such wall of the first such point counts; a point on two panels (a T, a corner)
    /// is left to the junction rule of [`ImageTree::path_energy`]. A wall reflection point
    /// near a [`WallSplit`] of its wall (either end, a T's foot) gets the same footprint
    /// across the split, along the wall: past an end without an edge the mirrored point
    /// reflects nothing, so the path fades out over the footprint; past a jamb, a free end or
    /// a convex corner it is the path faded by the edge (`spot_split`).
    fn spot_energy(
        &self,
        g: &Geometry,
        chain: &[u32],
        receiver: P3,
        pts: &mut Vec<PathPoint>,
        unfolded: &mut Vec<P3>,
    ) -> Option<[f64; NUM_BANDS]> {
        let Some((step, [here_at, there_at], here_share)) =
            self.spot_split(g, chain, receiver, unfolded)
        else {
            return self.path_energy(g, chain, receiver, &[], pts);
        };
        let mut moved: Vec<P2> = vec![[0.0, 0.0]; chain.len()];
        moved[step] = here_at;
        let here = self.path_energy(g, chain, receiver, &moved, pts);
        moved[step] = there_at;
        let there = self.path_energy(g, chain, receiver, &moved, pts);
        if here.is_none() && there.is_none() {
            return None;
        }
        let (h, t) = (here.unwrap_or_default(), there.unwrap_or_default());
        Some(std::array::from_fn(|b| {
            here_share * h[b] + (1.0 - here_share) * t[b]
        }))
    }

    /// The first reflection point of `chain`'s path at `receiver` that lies within
    /// [`SPOT_HALF_WIDTH`] of a line that switches the path: for a floor or ceiling point, a
    /// panel whose line runs between the point's two neighbours on the path (the nearest
    /// such); for a wall point, a [`WallSplit`] of its wall on the face the path meets (an end,
    /// the foot of a wall standing on it; the nearest). Its chain step, the
    /// plan offsets of the point's two traces (none and the mirror image across that line; on
    /// the line, either side of it) and the share of the first. Pure geometry, no visibility
    /// tests; `pts` is scratch space.
    fn spot_split(
        &self,
        g: &Geometry,
        chain: &[u32],
        receiver: P3,
        pts: &mut Vec<P3>,
    ) -> Option<(usize, [P2; 2], f64)> {
        pts.clear();
        pts.push(receiver);
        let mut cur = receiver;
        // Whether the previous reflection was on a wall (the receiver counts as one).
        let mut prev_wall = true;
        for &m in chain {
            let im = &self.images[m as usize];
            let (t, u) = crossing(g, im, cur)?;
            // Outside its leg, or a wall point beyond an end with no edge to fade it by more
            // than a footprint: path_energy rejects it, no footprint to give. Except a wall
            // point next to a floor or ceiling point (either order) just outside its leg, by
            // less than a footprint's width: moving an earlier point to a side of its split
            // can bring it in (past a wall's top corner at the ceiling the two reflections'
            // order switches with the side, each side's path has one order, and only the
            // moved points' path_energy can tell). Two walls keep the strict test: a corner
            // of two walls is the rank rule's and the half weights' of path_energy (relaxed
            // there too, with the corner's halves taken back, it moved more pairs than it
            // mended: 11 against 7 on scene seeds 24..40).
            let wall = matches!(im.refl, Reflector::Wall(_));
            if !(-1e-9..1.0 - 1e-9).contains(&t)
                && (wall == prev_wall || {
                    let reach = 2.0 * SPOT_HALF_WIDTH / dist3(cur, im.pos);
                    !(-reach..1.0 - 1e-9 + reach).contains(&t)
                })
            {
                return None;
            }
            prev_wall = wall;
            if let Reflector::Wall(j) = im.refl {
                let w = &g.panels[j as usize];
                let over = SPOT_HALF_WIDTH / geom::dist(w.a, w.b);
                let end = match u {
                    u if u < -over => 0,
                    u if u > 1.0 + over => 1,
                    _ => 2,
                };
                if end < 2 && g.wall_apex[j as usize][end].is_none() {
                    return None;
                }
            }
            cur = lerp3(cur, im.pos, t);
            pts.push(cur);
        }
        pts.push(self.source);
        for (step, &m) in chain.iter().enumerate() {
            let (prev, p, next) = (pts[step], pts[step + 1], pts[step + 2]);
            // Two reflections at one point (a corner) are the rank rule's, not a footprint's.
            if dist3(prev, p) <= 1e-9 || dist3(p, next) <= 1e-9 {
                continue;
            }
            let split = match self.images[m as usize].refl {
                Reflector::Wall(j) => wall_split(g, j as usize, prev, p),
                _ => floor_split(g, xy(prev), p, xy(next)),
            };
            let Some((s, dir)) = split else {
                continue;
            };
            // `dir` points from the line to the point; `s` its distance.
            if s > ON_PANEL_EPS {
                let there = geom::scale(dir, -2.0 * s);
                let share = 0.5 + s / (2.0 * SPOT_HALF_WIDTH);
                return Some((step, [[0.0, 0.0], there], share));
            }
            let at = |x: f64| geom::scale(dir, x - s);
            return Some((step, [at(JUNCTION_NUDGE), at(-JUNCTION_NUDGE)], 0.5));
        }
        None
    }

    /// Energy factor per band (squared amplitude of absorption, scattering, edge terms and
    /// junction weights; spreading and air left out) of the path of image `chain[0]` (its
    /// chain of images, last reflection first) at `receiver`, None when no path is valid.
    /// `nudge[i]`, where given, moves the i-th reflection point in plan (a side of a junction).
    /// `pts` is scratch space.
    fn path_energy(
        &self,
        g: &Geometry,
        chain: &[u32],
        receiver: P3,
        nudge: &[P2],
        pts: &mut Vec<PathPoint>,
    ) -> Option<[f64; NUM_BANDS]> {
        pts.clear();
        let mut cur = receiver;
        // Where the straight unfolded path into the current leg starts: `cur`, or, after floor
        // and ceiling reflections, the point before them mirrored through them (they leave the
        // plan and the vertical edges as they are). A wall's edge term is measured from there:
        // a floor point right at the wall's foot makes a leg of a millimetre, from which the
        // edge's detour would say nothing of the path's (the corner's two orders of
        // reflection then read 12 dB apart).
        let mut origin = receiver;
        // Each point with what the walls make of the leg to it from the one before; the legs'
        // terms are applied once every leg has passed (most paths are lost to a wall).
        pts.push((receiver, usize::MAX, None));
        let mut gain = [1.0f64; NUM_BANDS];
        let mut weight = 1.0;
        let mut prev_rank = usize::MAX;
        // The edges at the ends of the previous / current reflection's wall: their reflection
        // boundaries that reflection accounts for, and no leg at it bends round them.
        let mut prev_edges = [usize::MAX; 2];
        // Whether the previous reflection was a wall's, halved at its end.
        let mut prev_halved = false;
        for (step, &m) in chain.iter().enumerate() {
            let im = &self.images[m as usize];
            // Two reflections at one point (the path meets a floor-wall or wall-wall corner
            // exactly): that point starts the next segment (t = 0), and of the two orders of
            // the pair only the one with increasing reflector rank counts.
            let rank = match im.refl {
                Reflector::Wall(j) => j as usize,
                Reflector::Floor => g.num_walls,
                Reflector::Ceiling => g.num_walls + 1,
            };
            let t_ok =
                |t: f64| t < 1.0 - 1e-9 && (t > 1e-9 || (t.abs() <= 1e-9 && prev_rank < rank));
            let shift = |h: P3| match nudge.get(step) {
                Some(d) => [h[0] + d[0], h[1] + d[1], h[2]],
                None => h,
            };
            let mut hit_edges = [usize::MAX; 2];
            let mut halved = false;
            let (hit, refl) = match im.refl {
                Reflector::Wall(j) => {
                    let w = &g.panels[j as usize];
                    let sv = geom::sub(w.b, w.a);
                    let (t, u) = crossing(g, im, cur)?;
                    if !t_ok(t) {
                        return None;
                    }
                    let h = lerp3(cur, im.pos, t);
                    // A point moved along the wall (a side of a split or a junction) is
                    // judged where it is.
                    let moved = nudge.get(step).filter(|d| **d != [0.0, 0.0]);
                    let u = u + moved.map_or(0.0, |d| geom::dot(*d, sv) / geom::dot(sv, sv));
                    // A point at the wall's floor or ceiling corner, up to rounding, is on it.
                    let dz = 1e-9;
                    if h[2] < w.z0 - dz || h[2] > w.z1 + dz {
                        return None;
                    }
                    // Two wall reflections at one point count only where the two walls make
                    // a corner on the path's side: each wall runs on from the point on the
                    // side of the other's line the path comes from. A wall standing at the
                    // back of the other (a T's stem behind its bar, a wall ending at the shared
                    // end of two collinear ones) is not met there, nor are two walls whose
                    // corner opens away from the path (a T's bar and stem met from the bar's
                    // other face, apartment 34's W6-W2-W14): a millimetre away the path misses
                    // one of them.
                    if t.abs() <= 1e-9 && prev_rank < g.num_walls {
                        let pw = &g.panels[prev_rank];
                        let at = xy(cur);
                        let before = pts
                            .iter()
                            .rev()
                            .map(|x| xy(x.0))
                            .find(|&q| geom::dist(q, at) > 1e-9);
                        // Whether wall `x` runs from the point to the side of `line` where q is.
                        let runs_to = |x: &Panel, line: &Panel, q: P2| {
                            let d = geom::sub(line.b, line.a);
                            let side = |p: P2| geom::cross(d, geom::sub(p, line.a)) / geom::norm(d);
                            let sq = side(q);
                            [x.a, x.b].into_iter().any(|e| {
                                let se = side(e);
                                se.abs() > 1e-9 && se * sq > 0.0
                            })
                        };
                        if before.is_some_and(|q| !runs_to(w, pw, q) || !runs_to(pw, w, q)) {
                            return None;
                        }
                    }
                    let du = 1e-9;
                    // The face the path meets (a convex corner diffracts for its open face).
                    let face = face_of(w, xy(cur));
                    for (end, apex) in g.wall_apex[j as usize].iter().enumerate() {
                        let beyond = if end == 0 { u < -du } else { u > 1.0 + du };
                        // Neither leg at the point bends round an edge at either end of its
                        // own wall, whichever face or height: the part from that edge to the
                        // point would run along the wall's line (grazing, met or missed by
                        // rounding: apartment 35's W22-W4-W12, a leg bent round the corner at
                        // the far end of the wall it reflects on, appeared 1 mm from its node).
                        if let Some((e, _)) = *apex {
                            hit_edges[end] = e;
                        }
                        match *apex {
                            // A jamb, a free end or a convex corner (on its open face) at
                            // either end: the reflection fades across its boundary (lit side
                            // inside the wall, shadow side past its end). Both ends, not only
                            // the nearer: on a long path the far end's boundary is as close
                            // (in detour) as the near one's, and a short wall between a
                            // junction and a jamb switched the term off at its middle.
                            Some((e, side))
                                if h[2] <= g.apex_top[e] && (side == 0 || side == face) =>
                            {
                                let (delta, _) = g.edge_detour(origin, im.pos, e);
                                if beyond && delta >= LEG_SHADOW_MAX {
                                    return None;
                                }
                                apply_edge(delta, beyond, &mut gain);
                            }
                            _ => {
                                if beyond {
                                    return None;
                                }
                                // Exactly at the end: half of it reflects (the other half on
                                // a collinear neighbour, or nowhere past a corner); a moved
                                // point stands for one side.
                                // A corner's two reflections at one point, each at its wall's
                                // end, are halved once: on either side of the corner one order
                                // of the pair is valid, faded to half at the corner by its
                                // footprint (`spot_split`), and the corner meets that level
                                // (halved twice, apartment 33's pair read +1.18 dB 1 mm away;
                                // not halved, -1.57 dB).
                                let at_end = if end == 0 { u.abs() } else { (u - 1.0).abs() };
                                if moved.is_none() && at_end <= du {
                                    if !(t.abs() <= 1e-9 && prev_halved) {
                                        weight *= 0.5;
                                    }
                                    halved = true;
                                }
                            }
                        }
                    }
                    (shift(h), g.reflectance(w.material))
                }
                Reflector::Floor | Reflector::Ceiling => {
                    let (t, _) = crossing(g, im, cur)?;
                    if !t_ok(t) {
                        return None;
                    }
                    let h = shift(lerp3(cur, im.pos, t));
                    let refl = if im.refl == Reflector::Floor {
                        g.floor_reflectance(xy(h))?
                    } else {
                        g.floor_material_near(xy(h))?;
                        g.reflectance(g.ceiling_material)
                    };
                    (h, refl)
                }
            };
            let fresh = dist3(cur, hit) > 1e-9;
            let skip = [prev_edges[0], prev_edges[1], hit_edges[0], hit_edges[1]];
            let leg = if fresh {
                Some(g.leg_bend(cur, hit, skip)?)
            } else {
                None
            };
            for b in 0..NUM_BANDS {
                gain[b] *= refl[b].sqrt();
            }
            origin = match im.refl {
                Reflector::Wall(_) => hit,
                Reflector::Floor => [origin[0], origin[1], -origin[2]],
                Reflector::Ceiling => [origin[0], origin[1], 2.0 * g.ceiling - origin[2]],
            };
            cur = hit;
            prev_rank = rank;
            prev_edges = hit_edges;
            prev_halved = halved;
            if fresh {
                pts.push((hit, step, leg));
            }
        }
        let skip = [prev_edges[0], prev_edges[1], usize::MAX, usize::MAX];
        let leg = g.leg_bend(cur, self.source, skip)?;
        pts.push((self.source, usize::MAX, Some(leg)));
        if let Some(i) = pts
            .windows(3)
            .position(|w| g.vertex_blocked(w[0].0, w[1].0, w[2].0))
        {
            let (v, step, _) = pts[i + 1];
            return self.junction_energy(g, chain, receiver, nudge, v, step);
        }
        // The legs' edge terms once the walls let every leg through, and furniture last.
        for w in pts.windows(2) {
            if let Some(leg) = &w[1].2 {
                g.leg_terms(w[0].0, w[1].0, leg, &mut gain);
            }
        }
        if !pts
            .windows(2)
            .all(|w| g.box_term(w[0].0, w[1].0, true, &mut gain))
        {
            return None;
        }
        if gain.iter().all(|&v| v <= 0.0) {
            return None;
        }
        Some(std::array::from_fn(|b| weight * gain[b] * gain[b]))
    }

    /// The mean energy over the sides of the junction of panels that cuts the path of `chain`
    /// at its reflection point `v` (chain step `step`): the path traced again with that point
    /// moved to each side. A wall reflection point on another panel (a T junction, a corner)
    /// moves by [`JUNCTION_NUDGE`] either way along its wall, each side at half the energy (a
    /// side past the wall's end reflects nothing, which is what the half weight of a
    /// reflection exactly at a wall end stands for); a floor or ceiling point moves into each
    /// sector between the panels, weighted by its angle ([`Geometry::junction_sectors`]).
    /// None when the point was moved already, is on no junction, or no side has a valid path.
    fn junction_energy(
        &self,
        g: &Geometry,
        chain: &[u32],
        receiver: P3,
        nudge: &[P2],
        v: P3,
        step: usize,
    ) -> Option<[f64; NUM_BANDS]> {
        if step == usize::MAX || nudge.get(step).is_some_and(|d| d != &[0.0, 0.0]) {
            return None;
        }
        let sides: Vec<(P2, f64)> = match self.images[chain[step] as usize].refl {
            Reflector::Wall(j) => {
                if !g.panel_through(xy(v), v[2], j as usize) {
                    return None;
                }
                let p = &g.panels[j as usize];
                let d = geom::sub(p.b, p.a);
                let len2 = geom::dot(d, d);
                let u = geom::dot(geom::sub(xy(v), p.a), d) / len2;
                let du = JUNCTION_NUDGE / len2.sqrt();
                [1.0, -1.0]
                    .into_iter()
                    .filter(|&sign| (0.0..=1.0).contains(&(u + sign * du)))
                    .map(|sign| (geom::scale(d, sign * du), 0.5))
                    .collect()
            }
            _ => g.junction_sectors(v)?,
        };
        let mut moved: Vec<P2> = vec![[0.0, 0.0]; chain.len()];
        moved[..nudge.len()].copy_from_slice(nudge);
        let mut pts = Vec::with_capacity(chain.len() + 2);
        let mut sum = [0.0; NUM_BANDS];
        let mut any = false;
        for (d, weight) in sides {
            moved[step] = d;
            if let Some(e) = self.path_energy(g, chain, receiver, &moved, &mut pts) {
                any = true;
                for b in 0..NUM_BANDS {
                    sum[b] += weight * e[b];
                }
            }
        }
        any.then_some(sum)
    }
}

/// The floor or ceiling point `p` (path neighbours `prev`, `next`) within [`SPOT_HALF_WIDTH`]
/// of a panel whose line runs between `prev` and `next`: its distance from the nearest such
/// line and the unit plan normal from the line towards it. None also when the point is on two
/// such lines (a T, a corner: left to the junction rule of `ImageTree::path_energy`).
fn floor_split(g: &Geometry, prev: P2, p: P3, next: P2) -> Option<(f64, P2)> {
    let (mut best, mut on_line): (Option<(f64, P2)>, usize) = (None, 0);
    for &i in g.panels_near(xy(p)) {
        let (w, n) = (&g.panels[i as usize], g.normals[i as usize]);
        if p[2] < w.z0 - ON_PANEL_EPS || p[2] > w.z1 + ON_PANEL_EPS {
            continue;
        }
        let side = |q: P2| geom::dot(geom::sub(q, w.a), n);
        let sp = side(xy(p));
        if sp.abs() >= SPOT_HALF_WIDTH {
            continue;
        }
        let d = geom::sub(w.b, w.a);
        let u = geom::dot(geom::sub(xy(p), w.a), d) / geom::dot(d, d);
        if !(0.0..=1.0).contains(&u) {
            continue;
        }
        on_line += usize::from(sp.abs() <= ON_PANEL_EPS);
        if best.is_some_and(|(b, _)| sp.abs() >= b.abs().max(ON_PANEL_EPS)) {
            continue;
        }
        let (a, b) = (side(prev), side(next));
        if a.abs() <= ON_PANEL_EPS || b.abs() <= ON_PANEL_EPS || (a > 0.0) == (b > 0.0) {
            continue;
        }
        best = Some((sp, n));
    }
    match best {
        Some((sp, n)) if sp.abs() > ON_PANEL_EPS || on_line == 1 => {
            Some((sp.abs(), geom::scale(n, sp.signum())))
        }
        _ => None,
    }
}

/// The wall point `p` of wall `j` (reached from `prev`) within [`SPOT_HALF_WIDTH`] of one of
/// the wall's [`WallSplit`]s on that face: its distance from the nearest and the unit
/// direction along the wall from the split towards it.
fn wall_split(g: &Geometry, j: usize, prev: P3, p: P3) -> Option<(f64, P2)> {
    let splits = &g.wall_splits[j];
    if splits.is_empty() {
        return None;
    }
    let w = &g.panels[j];
    let sv = geom::sub(w.b, w.a);
    let len = geom::norm(sv);
    let u = geom::dot(geom::sub(xy(p), w.a), sv) / (len * len);
    let face = face_of(w, xy(prev));
    let mut best: Option<f64> = None;
    for sp in splits {
        if (sp.face != 0 && sp.face != face) || p[2] > sp.top + ON_PANEL_EPS {
            continue;
        }
        let s = (u - sp.u) * len;
        if s.abs() < SPOT_HALF_WIDTH && best.is_none_or(|b| s.abs() < b.abs()) {
            best = Some(s);
        }
    }
    let s = best?;
    let dir = geom::scale(sv, if s >= 0.0 { 1.0 } else { -1.0 } / len);
    Some((s.abs(), dir))
}

/// Where the backtraced segment from `cur` towards image `im` meets its reflector: the
/// segment's parameter t and, for a wall, the parameter u along the wall from `a` to `b` (0
/// for the floor and the ceiling); None when the segment runs parallel to it.
fn crossing(g: &Geometry, im: &Image, cur: P3) -> Option<(f64, f64)> {
    match im.refl {
        Reflector::Wall(j) => {
            let w = &g.panels[j as usize];
            let (r, sv) = (geom::sub(xy(im.pos), xy(cur)), geom::sub(w.b, w.a));
            let den = geom::cross(r, sv);
            if den.abs() < 1e-12 {
                return None;
            }
            let qp = geom::sub(w.a, xy(cur));
            Some((geom::cross(qp, sv) / den, geom::cross(qp, r) / den))
        }
        Reflector::Floor | Reflector::Ceiling => {
            let plane = if im.refl == Reflector::Floor {
                0.0
            } else {
                g.ceiling
            };
            let den = im.pos[2] - cur[2];
            if den.abs() < 1e-12 {
                return None;
            }
            Some(((plane - cur[2]) / den, 0.0))
        }
    }
}

#[inline]
fn lerp3(a: P3, b: P3, t: f64) -> P3 {
    [
        a[0] + t * (b[0] - a[0]),
        a[1] + t * (b[1] - a[1]),
        a[2] + t * (b[2] - a[2]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Scene;

    #[test]
    fn shoebox_first_order_images_are_all_valid() {
        let s = Scene::shoebox(6.0, 5.0, 3.0, 0.2, 0.0).unwrap();
        let g = Geometry::new(&s);
        let vis = wall_visibility(&g);
        let src = [2.0, 2.0, 1.5];
        let t = ImageTree::new(&g, &vis, src, 1, 1e9).unwrap();
        assert_eq!(t.images.len(), 6);
        let mut out = Vec::new();
        t.arrivals(&g, [4.0, 3.0, 1.2], &mut out);
        assert_eq!(out.len(), 6);
        // Floor image: path length via z-mirror.
        let want = dist3([4.0, 3.0, 1.2], [2.0, 2.0, -1.5]) / SPEED_OF_SOUND;
        assert!(out.iter().any(|a| (a.delay - want).abs() < 1e-12));
        // Energy reflection factor 0.8 -> amplitude sqrt(0.8).
        let a = &out[0];
        let len = a.delay * SPEED_OF_SOUND;
        assert!((a.gain[0] * len / air_gain(len)[0] - 0.8f64.sqrt()).abs() < 1e-9);
        // Second order: 6 + 6 * 5 reflection sequences, but a corner image is reached by two
        // sequences of which exactly one is geometrically valid: 6 + 18 distinct images
        // (4k^2 + 2 of order k in a rectangular room).
        let t2 = ImageTree::new(&g, &vis, src, 2, 1e9).unwrap();
        assert_eq!(t2.images.len(), 36);
        out.clear();
        t2.arrivals(&g, [4.0, 3.0, 1.2], &mut out);
        assert_eq!(out.len(), 24);
    }
}
