//! Specular early reflections by the image-source method over walls (two-sided vertical quads),
//! the floor and the ceiling. The image tree depends only on the source; every path is
//! validated per receiver by backtracing: each reflection point must lie on its surface and
//! every segment of the path must be free of walls, lintels and furniture.
//!
//! Pruning (necessary conditions only, so no valid path is lost): a wall is reflected first only
//! if the source sees some sample point of it, and a wall follows another only if some sample
//! points of the two see each other; images farther than the RIR length are dropped.

use crate::scene::geom::{self, P2};
use crate::scene::NUM_BANDS;

use super::paths::{
    air_gain, apply_edge, dist3, sub3, unit, xy, Arrival, Geometry, LEG_SHADOW_MAX, P3,
};
use super::{MIN_DISTANCE, SPEED_OF_SOUND};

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
}

/// All image sources of one source up to the configured order.
#[derive(Clone, Debug)]
pub struct ImageTree {
    pub source: P3,
    pub images: Vec<Image>,
}

/// Wall-to-wall visibility (symmetric, row-major over walls) from sample points every
/// ~0.5 m along each wall at mid-height.
pub fn wall_visibility(g: &Geometry) -> Vec<bool> {
    let n = g.num_walls;
    let samples: Vec<Vec<P3>> = (0..n).map(|i| wall_samples(g, i)).collect();
    let mut vis = vec![false; n * n];
    for i in 0..n {
        for j in i + 1..n {
            let seen = samples[i]
                .iter()
                .any(|&p| samples[j].iter().any(|&q| !g.blocked(p, q)));
            vis[i * n + j] = seen;
            vis[j * n + i] = seen;
        }
    }
    vis
}

fn wall_samples(g: &Geometry, i: usize) -> Vec<P3> {
    let w = &g.panels[i];
    let len = geom::dist(w.a, w.b);
    let k = ((len / 0.5).ceil() as usize).max(3);
    let z = 0.5 * (w.z0 + w.z1);
    (0..k)
        .map(|s| {
            let t = (s as f64 + 0.5) / k as f64;
            let p = geom::add(w.a, geom::scale(geom::sub(w.b, w.a), t));
            [p[0], p[1], z]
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
            .map(|i| wall_samples(g, i).iter().any(|&q| !g.blocked(source, q)))
            .collect();
        let mut images: Vec<Image> = Vec::new();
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
                let (ppos, prefl) = if par == u32::MAX {
                    (source, None)
                } else {
                    let im = &images[par as usize];
                    (im.pos, Some(im.refl))
                };
                for &r in &reflectors {
                    if Some(r) == prefl {
                        continue;
                    }
                    let pos = match r {
                        Reflector::Wall(j) => {
                            let j = j as usize;
                            let ok = match prefl {
                                None => seen_by_source[j],
                                Some(Reflector::Wall(i)) => vis[i as usize * n + j],
                                Some(_) => true,
                            };
                            if !ok {
                                continue;
                            }
                            reflect_wall(ppos, g.panels[j].a, g.panels[j].b)
                        }
                        Reflector::Floor => [ppos[0], ppos[1], -ppos[2]],
                        Reflector::Ceiling => [ppos[0], ppos[1], 2.0 * g.ceiling - ppos[2]],
                    };
                    if dist3(pos, source) > max_dist {
                        continue;
                    }
                    level.push(images.len() as u32);
                    images.push(Image {
                        pos,
                        refl: r,
                        parent: par,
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
    /// ([`Geometry::vertex_blocked`]). A reflection point exactly at the shared end of two
    /// collinear walls belongs to one of them only (the wall for which it is the
    /// lexicographically smaller end point), so it is not counted twice.
    pub fn arrivals(&self, g: &Geometry, receiver: P3, out: &mut Vec<Arrival>) {
        let mut chain: Vec<u32> = Vec::with_capacity(8);
        let mut pts: Vec<P3> = Vec::with_capacity(10);
        'images: for k in 0..self.images.len() {
            chain.clear();
            pts.clear();
            let mut c = k as u32;
            while c != u32::MAX {
                chain.push(c);
                c = self.images[c as usize].parent;
            }
            let mut cur = receiver;
            pts.push(receiver);
            let mut gain = [1.0f64; NUM_BANDS];
            let mut prev_rank = usize::MAX;
            // The edge whose reflection boundary the previous / current reflection accounts for.
            let mut prev_edge = usize::MAX;
            for &m in chain.iter() {
                let im = &self.images[m as usize];
                // Two reflections at one point (the path meets a floor-wall or wall-wall corner
                // exactly): that point starts the next segment (t = 0), and of the two orders of
                // the pair only the one with increasing reflector rank counts.
                let rank = match im.refl {
                    Reflector::Wall(j) => j as usize,
                    Reflector::Floor => g.num_walls,
                    Reflector::Ceiling => g.num_walls + 1,
                };
                let t_ok = |t: f64| {
                    t < 1.0 - 1e-9
                        && (t > 1e-9
                            || (std::env::var("NOT0").is_err()
                                && t.abs() <= 1e-9
                                && prev_rank < rank))
                };
                let mut hit_edge = usize::MAX;
                let (hit, mat) = match im.refl {
                    Reflector::Wall(j) => {
                        let w = &g.panels[j as usize];
                        // Crossing of the backtraced segment with the wall's line.
                        let (r, sv) = (geom::sub(xy(im.pos), xy(cur)), geom::sub(w.b, w.a));
                        let den = geom::cross(r, sv);
                        if den.abs() < 1e-12 {
                            continue 'images;
                        }
                        let qp = geom::sub(w.a, xy(cur));
                        let (t, u) = (geom::cross(qp, sv) / den, geom::cross(qp, r) / den);
                        if !t_ok(t) {
                            continue 'images;
                        }
                        let h = lerp3(cur, im.pos, t);
                        if h[2] < w.z0 || h[2] > w.z1 {
                            continue 'images;
                        }
                        let du = 1e-9;
                        let inside = (-du..=1.0 + du).contains(&u);
                        let end = usize::from(u > 0.5);
                        hit_edge = usize::MAX;
                        match g.wall_apex[j as usize][end] {
                            // Near a jamb or free end: the reflection fades across its
                            // boundary (lit side inside the wall, shadow side past its end).
                            Some(e) if h[2] <= g.apex_top[e] => {
                                hit_edge = e;
                                let (delta, _) = g.edge_detour(cur, im.pos, e);
                                if !inside && delta >= LEG_SHADOW_MAX {
                                    continue 'images;
                                }
                                apply_edge(delta, !inside, &mut gain);
                            }
                            _ => {
                                if !inside {
                                    continue 'images;
                                }
                                // The end shared with a collinear neighbour belongs to one wall.
                                let lex_less = |p: P2, q: P2| (p[0], p[1]) < (q[0], q[1]);
                                let hi_end = if lex_less(w.a, w.b) { 1.0 } else { 0.0 };
                                if (u - hi_end).abs() <= du {
                                    continue 'images;
                                }
                            }
                        }
                        (h, w.material)
                    }
                    Reflector::Floor | Reflector::Ceiling => {
                        let plane = if im.refl == Reflector::Floor {
                            0.0
                        } else {
                            g.ceiling
                        };
                        let den = im.pos[2] - cur[2];
                        if den.abs() < 1e-12 {
                            continue 'images;
                        }
                        let t = (plane - cur[2]) / den;
                        if !t_ok(t) {
                            continue 'images;
                        }
                        let h = lerp3(cur, im.pos, t);
                        let mat = if im.refl == Reflector::Floor {
                            match g.floor_material(xy(h)) {
                                Some(m) => m,
                                None => continue 'images,
                            }
                        } else {
                            if g.floor_material(xy(h)).is_none() {
                                continue 'images;
                            }
                            g.ceiling_material
                        };
                        (h, mat)
                    }
                };
                let fresh = dist3(cur, hit) > 1e-9;
                if fresh && !g.leg(cur, hit, [prev_edge, hit_edge], &mut gain) {
                    continue 'images;
                }
                let (a, s) = (&g.absorption[mat], &g.scattering[mat]);
                for b in 0..NUM_BANDS {
                    gain[b] *= ((1.0 - a[b]) * (1.0 - s[b])).max(0.0).sqrt();
                }
                cur = hit;
                prev_rank = rank;
                prev_edge = hit_edge;
                if fresh {
                    pts.push(hit);
                }
            }
            if !g.leg(cur, self.source, [prev_edge, usize::MAX], &mut gain) {
                continue;
            }
            pts.push(self.source);
            if pts.windows(3).any(|w| g.vertex_blocked(w[0], w[1], w[2])) {
                continue;
            }
            let last = &self.images[k];
            let len = dist3(receiver, last.pos).max(MIN_DISTANCE);
            let air = air_gain(len);
            if gain.iter().all(|&v| v <= 0.0) {
                continue;
            }
            out.push(Arrival {
                delay: dist3(receiver, last.pos) / SPEED_OF_SOUND,
                gain: std::array::from_fn(|b| gain[b] * air[b] / len),
                dir: unit(sub3(last.pos, receiver)),
            });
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
