//! The column renderer (see the module docs of `vision`).

use crate::error::{Result, SimError};
use crate::scene::geom::{self, P2};

use super::scene::{Band, Surface, VisionScene, CLASS_CEILING, CLASS_FLOOR, CLASS_VOID};
use super::VisionConfig;

/// Near clipping distance along the view axis (metres).
const NEAR: f64 = 1e-4;

/// A camera pose: plan position, height above the floor, heading (0 faces +y, counter-clockwise).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub position: P2,
    pub z: f64,
    pub heading: f64,
}

/// An owned frame: `rgb` [H, W, 3], `depth` [H, W] planar metres (unclipped; +inf where a
/// pixel sees nothing), `semantic` and `material` [H, W] ids.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
    pub depth: Vec<f32>,
    pub semantic: Vec<u8>,
    pub material: Vec<u8>,
}

impl Frame {
    pub fn new(width: usize, height: usize) -> Frame {
        let n = width * height;
        Frame {
            width,
            height,
            rgb: vec![0; 3 * n],
            depth: vec![0.0; n],
            semantic: vec![0; n],
            material: vec![0; n],
        }
    }
    pub fn view_mut(&mut self) -> FrameMut<'_> {
        FrameMut {
            rgb: &mut self.rgb,
            depth: &mut self.depth,
            semantic: &mut self.semantic,
            material: &mut self.material,
        }
    }
}

/// Borrowed output buffers of one frame (row-major, row 0 at the top, column 0 at the left).
pub struct FrameMut<'a> {
    pub rgb: &'a mut [u8],
    pub depth: &'a mut [f32],
    pub semantic: &'a mut [u8],
    pub material: &'a mut [u8],
}

/// One hit of a column's ray, before sorting.
#[derive(Clone, Copy, Debug)]
enum Hit {
    /// A vertical panel at planar depth `t`; `s` is the position along the panel in metres.
    Panel { t: f64, s: f32, panel: u32 },
    /// A box top under the camera, crossed by the ray from `ta` to `tb`.
    Top { ta: f64, tb: f64, b: u32 },
}

impl Hit {
    #[inline]
    fn key(&self) -> f64 {
        match *self {
            Hit::Panel { t, .. } => t,
            Hit::Top { ta, .. } => ta,
        }
    }
}

/// Per-worker buffers, reused frame after frame (they may hold junk on entry).
#[derive(Debug, Default)]
pub struct RenderScratch {
    cols: Vec<Vec<Hit>>,
    open: Vec<(usize, usize)>,
    next: Vec<(usize, usize)>,
    tops: Vec<(f64, f64, u32)>,
    rooms: Vec<(f64, f64, u16)>,
    /// Per row: planar depth of the floor (below the horizon) or ceiling, and its brightness.
    plane: Vec<(f64, f32)>,
}

/// Per-resolution tables of a camera; render any [`VisionScene`] with [`Renderer::render`].
#[derive(Clone, Debug)]
pub struct Renderer {
    cfg: VisionConfig,
    /// Focal length in pixels (square pixels).
    f: f64,
    cy: f64,
    /// Per column: the right-component of the ray direction (forward component 1).
    col_a: Vec<f64>,
    /// Per row: the vertical slope of the pixel's ray (z rise per metre of planar depth).
    row_s: Vec<f64>,
}

impl Renderer {
    /// Checks `cfg` and builds the tables.
    pub fn new(cfg: &VisionConfig) -> Result<Renderer> {
        cfg.check()?;
        let (w, h) = (cfg.width, cfg.height);
        let cx = w as f64 / 2.0;
        let cy = h as f64 / 2.0;
        let f = cx / (cfg.hfov_deg.to_radians() / 2.0).tan();
        Ok(Renderer {
            cfg: cfg.clone(),
            f,
            cy,
            col_a: (0..w).map(|i| (i as f64 + 0.5 - cx) / f).collect(),
            row_s: (0..h).map(|j| (cy - (j as f64 + 0.5)) / f).collect(),
        })
    }

    pub fn config(&self) -> &VisionConfig {
        &self.cfg
    }

    /// The unit ray direction in camera coordinates (right, up, forward) of pixel (col, row)
    /// centre, scaled so that its forward component is 1.
    pub fn pixel_ray(&self, col: usize, row: usize) -> [f64; 3] {
        [self.col_a[col], self.row_s[row], 1.0]
    }

    pub fn new_scratch(&self) -> RenderScratch {
        RenderScratch::default()
    }

    /// Renders `scene` from `cam` into `out` (each buffer sized for this renderer's resolution).
    pub fn render(
        &self,
        scene: &VisionScene,
        cam: &Camera,
        scratch: &mut RenderScratch,
        out: &mut FrameMut<'_>,
    ) -> Result<()> {
        let (w, h) = (self.cfg.width, self.cfg.height);
        let n = w * h;
        if out.rgb.len() != 3 * n
            || out.depth.len() != n
            || out.semantic.len() != n
            || out.material.len() != n
        {
            return Err(SimError::Internal(format!(
                "render buffers sized {}/{}/{}/{} for a {w}x{h} frame",
                out.rgb.len(),
                out.depth.len(),
                out.semantic.len(),
                out.material.len()
            )));
        }
        if !(cam.position.iter().all(|v| v.is_finite())) {
            return Err(SimError::vision(
                "position",
                format!("expected finite coordinates, got {:?}", cam.position),
            ));
        }
        if !cam.heading.is_finite() {
            return Err(SimError::vision(
                "heading",
                format!("expected a finite angle in radians, got {}", cam.heading),
            ));
        }
        if !(cam.z.is_finite() && cam.z > 0.0 && cam.z < scene.ceiling_height) {
            return Err(SimError::vision(
                "camera_height",
                format!(
                    "expected a camera between the floor and the ceiling (0 < z < {} m), got {} m",
                    scene.ceiling_height, cam.z
                ),
            ));
        }
        let fwd = [-cam.heading.sin(), cam.heading.cos()];
        let right = [cam.heading.cos(), cam.heading.sin()];
        let c = cam.position;
        let to_cam = |p: P2| {
            let d = [p[0] - c[0], p[1] - c[1]];
            (
                d[0] * right[0] + d[1] * right[1],
                d[0] * fwd[0] + d[1] * fwd[1],
            )
        };

        scratch.cols.resize_with(w, Vec::new);
        for col in &mut scratch.cols {
            col.clear();
        }
        let half_w = w as f64 / 2.0;
        // Column range [i0, i1] whose pixel centres lie between screen x `ua` and `ub`.
        let col_range = |ua: f64, ub: f64| -> Option<(usize, usize)> {
            let (lo, hi) = if ua <= ub { (ua, ub) } else { (ub, ua) };
            let i0 = (lo - 0.5).ceil().max(0.0);
            let i1 = (hi - 0.5).floor().min(w as f64 - 1.0);
            (i0 <= i1).then_some((i0 as usize, i1 as usize))
        };

        // 1. Vertical panels: project, then solve each covered column exactly.
        for (pi, p) in scene.panels.iter().enumerate() {
            if let Some((bi, n)) = p.outward {
                let b = &scene.boxes[bi as usize];
                let inside =
                    c[0] > b.min[0] && c[0] < b.max[0] && c[1] > b.min[1] && c[1] < b.max[1];
                let facing = (c[0] - p.a[0]) * n[0] + (c[1] - p.a[1]) * n[1] > 0.0;
                if !facing && !inside {
                    continue;
                }
            }
            let (xa, za) = to_cam(p.a);
            let (xb, zb) = to_cam(p.b);
            if za < NEAR && zb < NEAR {
                continue;
            }
            // Clip to the near plane (in the segment's parameter), then project.
            let (dx, dz) = (xb - xa, zb - za);
            let (mut s0, mut s1) = (0.0f64, 1.0f64);
            if za < NEAR {
                s0 = (NEAR - za) / dz;
            } else if zb < NEAR {
                s1 = (NEAR - za) / dz;
            }
            let proj = |s: f64| {
                let (x, z) = (xa + s * dx, za + s * dz);
                half_w + self.f * x / z
            };
            let Some((i0, i1)) = col_range(proj(s0), proj(s1)) else {
                continue;
            };
            let (slo, shi) = (s0.min(s1), s0.max(s1));
            for (i, col) in scratch.cols[i0..=i1].iter_mut().enumerate() {
                let a = self.col_a[i0 + i];
                let den = dx - a * dz;
                if den.abs() < 1e-12 {
                    continue;
                }
                let s = ((a * za - xa) / den).clamp(slo, shi);
                let t = za + s * dz;
                if t >= NEAR {
                    col.push(Hit::Panel {
                        t,
                        s: (s as f32) * p.len,
                        panel: pi as u32,
                    });
                }
            }
        }

        // 2. Box tops below the camera: the ray's interval over the footprint, per column.
        for (bi, b) in scene.boxes.iter().enumerate() {
            if b.height >= cam.z {
                continue;
            }
            let corners = [b.min, [b.max[0], b.min[1]], b.max, [b.min[0], b.max[1]]];
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            let mut behind = 0;
            for q in corners {
                let (x, z) = to_cam(q);
                if z < NEAR {
                    behind += 1;
                    continue;
                }
                let u = half_w + self.f * x / z;
                lo = lo.min(u);
                hi = hi.max(u);
            }
            if behind == 4 {
                continue;
            }
            if behind > 0 {
                // Part of the footprint is behind the camera: test every column.
                lo = f64::NEG_INFINITY;
                hi = f64::INFINITY;
            }
            let Some((i0, i1)) = col_range(lo.max(-1.0), hi.min(w as f64 + 1.0)) else {
                continue;
            };
            for (i, col) in scratch.cols[i0..=i1].iter_mut().enumerate() {
                let a = self.col_a[i0 + i];
                let d = [fwd[0] + a * right[0], fwd[1] + a * right[1]];
                if let Some((ta, tb)) = slab(c, d, b.min, b.max) {
                    col.push(Hit::Top {
                        ta: ta.max(0.0),
                        tb,
                        b: bi as u32,
                    });
                }
            }
        }

        // 3. Per column: front to back into the empty rows; then floor and ceiling.
        let zc = cam.z;
        scratch.plane.clear();
        scratch.plane.extend(self.row_s.iter().map(|&s| {
            if s < 0.0 {
                let t = -zc / s;
                (t, 0.92 * fog(t))
            } else if s > 0.0 {
                let t = (scene.ceiling_height - zc) / s;
                (t, 0.97 * fog(t))
            } else {
                (f64::INFINITY, 0.0)
            }
        }));
        for (i, &a) in self.col_a.iter().enumerate() {
            let d = [fwd[0] + a * right[0], fwd[1] + a * right[1]];
            let mut col = std::mem::take(&mut scratch.cols[i]);
            sort_hits(&mut col);
            scratch.open.clear();
            scratch.open.push((0, h));
            scratch.tops.clear();
            let mut px = Pixels {
                r: self,
                out: &mut *out,
                col: i,
                w,
                scene,
                cam: c,
                d,
                zc,
            };
            for hit in &col {
                if scratch.open.is_empty() {
                    break;
                }
                match *hit {
                    Hit::Top { ta, tb, b } => scratch.tops.push((ta, tb, b)),
                    Hit::Panel { t, s, panel } => {
                        // Tops crossed before this panel come first.
                        let mut k = 0;
                        while k < scratch.tops.len() {
                            let (ta, tb, b) = scratch.tops[k];
                            if ta < t {
                                let rows = self.top_rows(scene, b, ta, tb.min(t), zc);
                                fill(&mut scratch.open, &mut scratch.next, rows, |j0, j1| {
                                    px.top(b, j0, j1)
                                });
                                if tb > t {
                                    scratch.tops[k].0 = t;
                                } else {
                                    scratch.tops.swap_remove(k);
                                    continue;
                                }
                            }
                            k += 1;
                        }
                        let p = &scene.panels[panel as usize];
                        let rows = self.span_rows(p.z0 - zc, p.z1 - zc, t);
                        fill(&mut scratch.open, &mut scratch.next, rows, |j0, j1| {
                            px.panel(panel, t, s, j0, j1)
                        });
                    }
                }
            }
            for &(ta, tb, b) in &scratch.tops {
                let rows = self.top_rows(scene, b, ta, tb, zc);
                fill(&mut scratch.open, &mut scratch.next, rows, |j0, j1| {
                    px.top(b, j0, j1)
                });
            }
            if !scratch.open.is_empty() {
                // Rooms along this column's ray, for floor colours (first room wins, as
                // `Scene::room_at`).
                scratch.rooms.clear();
                for r in &scene.rooms {
                    if let Some((ta, tb)) = slab(c, d, r.min, r.max) {
                        scratch.rooms.push((ta, tb, r.surface));
                    }
                }
                for &(j0, j1) in &scratch.open {
                    for j in j0..j1 {
                        px.floor_or_ceiling(j, &scratch.rooms, &scratch.plane);
                    }
                }
            }
            scratch.cols[i] = col;
        }
        Ok(())
    }

    /// Rows [j0, j1) covered by a vertical span from `dz0` to `dz1` (relative to the camera)
    /// at planar depth `t`: row j is covered when its centre's slope is in [dz0/t, dz1/t).
    #[inline]
    fn span_rows(&self, dz0: f64, dz1: f64, t: f64) -> (usize, usize) {
        let v_top = self.cy - self.f * dz1 / t;
        let v_bot = self.cy - self.f * dz0 / t;
        self.rows_between(v_top, v_bot)
    }

    /// Rows covered by the top of box `b` (below the camera) between planar depths ta < tb.
    #[inline]
    fn top_rows(&self, scene: &VisionScene, b: u32, ta: f64, tb: f64, zc: f64) -> (usize, usize) {
        if tb <= ta {
            return (0, 0);
        }
        let dz = scene.boxes[b as usize].height - zc; // < 0
        let v_top = self.cy - self.f * dz / tb;
        let v_bot = if ta > 0.0 {
            self.cy - self.f * dz / ta
        } else {
            f64::INFINITY
        };
        self.rows_between(v_top, v_bot)
    }

    /// Rows whose centre j + 0.5 lies in [v_top, v_bot).
    #[inline]
    fn rows_between(&self, v_top: f64, v_bot: f64) -> (usize, usize) {
        let h = self.cfg.height as f64;
        let j0 = (v_top - 0.5).ceil().clamp(0.0, h);
        let j1 = (v_bot - 0.5).ceil().clamp(0.0, h);
        (j0 as usize, j1 as usize)
    }
}

/// The interval (t_enter, t_exit) of ray o + t d inside the rectangle, t_exit > 0; grazing
/// touches (t_enter == t_exit) are not hits.
#[inline]
fn slab(o: P2, d: P2, min: P2, max: P2) -> Option<(f64, f64)> {
    geom::ray_rect(o, d, min, max).filter(|&(t0, t1)| t1 > t0)
}

/// Insertion sort by depth (lists are short and mostly sorted); ties keep insertion order.
fn sort_hits(v: &mut [Hit]) {
    for i in 1..v.len() {
        let x = v[i];
        let k = x.key();
        let mut j = i;
        while j > 0 && v[j - 1].key() > k {
            v[j] = v[j - 1];
            j -= 1;
        }
        v[j] = x;
    }
}

/// Fills the still-open rows of `rows` with `shade` and removes them from `open`.
#[inline]
fn fill(
    open: &mut Vec<(usize, usize)>,
    next: &mut Vec<(usize, usize)>,
    rows: (usize, usize),
    mut shade: impl FnMut(usize, usize),
) {
    let (r0, r1) = rows;
    if r0 >= r1 {
        return;
    }
    next.clear();
    let mut changed = false;
    for &(a, b) in open.iter() {
        let (lo, hi) = (a.max(r0), b.min(r1));
        if lo >= hi {
            next.push((a, b));
            continue;
        }
        changed = true;
        shade(lo, hi);
        if a < lo {
            next.push((a, lo));
        }
        if hi < b {
            next.push((hi, b));
        }
    }
    if changed {
        std::mem::swap(open, next);
    }
}

/// Writes pixels of one column.
struct Pixels<'r, 'o, 'b> {
    r: &'r Renderer,
    out: &'o mut FrameMut<'b>,
    col: usize,
    w: usize,
    scene: &'r VisionScene,
    cam: P2,
    d: P2,
    zc: f64,
}

/// Distance attenuation of brightness.
#[inline]
fn fog(t: f64) -> f32 {
    1.0 / (1.0 + 0.07 * t as f32)
}

impl Pixels<'_, '_, '_> {
    #[inline]
    fn put(&mut self, j: usize, surf: &Surface, k: f32, t: f64, class: u8) {
        let idx = j * self.w + self.col;
        let px = &mut self.out.rgb[3 * idx..3 * idx + 3];
        // Float-to-int casts saturate: no clamp needed.
        px[0] = (surf.color[0] * k) as u8;
        px[1] = (surf.color[1] * k) as u8;
        px[2] = (surf.color[2] * k) as u8;
        self.out.depth[idx] = t as f32;
        self.out.semantic[idx] = class;
        self.out.material[idx] = surf.material;
    }

    /// Rows [j0, j1) of a panel at planar depth t; `s` metres along it.
    #[inline]
    fn panel(&mut self, panel: u32, t: f64, s: f32, j0: usize, j1: usize) {
        let scene = self.scene;
        let p = &scene.panels[panel as usize];
        let surf = &scene.surfaces[p.surface as usize];
        let k0 = p.light * fog(t);
        let band_top = match p.band {
            Band::Skirting => 0.08,
            Band::Frame => p.z0 + 0.06,
            Band::Contact => 0.03,
        };
        for j in j0..j1 {
            let z = self.zc + self.r.row_s[j] * t;
            let mut k = surf.pattern.shade(s, z as f32) * k0;
            if z < band_top {
                k *= 0.55;
            }
            self.put(j, surf, k, t, p.class);
        }
    }

    /// Rows [j0, j1) of the top of box `b`.
    #[inline]
    fn top(&mut self, b: u32, j0: usize, j1: usize) {
        let scene = self.scene;
        let bx = &scene.boxes[b as usize];
        let surf = &scene.surfaces[bx.surface as usize];
        let dz = bx.height - self.zc;
        for j in j0..j1 {
            let t = dz / self.r.row_s[j];
            let (x, y) = (self.cam[0] + t * self.d[0], self.cam[1] + t * self.d[1]);
            let k = surf.pattern.shade(x as f32, y as f32) * 1.08 * fog(t);
            self.put(j, surf, k, t, bx.class);
        }
    }

    #[inline]
    fn floor_or_ceiling(&mut self, j: usize, rooms: &[(f64, f64, u16)], plane: &[(f64, f32)]) {
        let s = self.r.row_s[j];
        let (t, k0) = plane[j];
        if s == 0.0 {
            let idx = j * self.w + self.col;
            self.out.rgb[3 * idx..3 * idx + 3].fill(0);
            self.out.depth[idx] = f32::INFINITY;
            self.out.semantic[idx] = CLASS_VOID;
            self.out.material[idx] = 255;
            return;
        }
        let (surface, class) = if s < 0.0 {
            let surface = rooms
                .iter()
                .find(|r| t >= r.0 && t <= r.1)
                .map_or(self.scene.void_floor_surface, |r| r.2);
            (surface, CLASS_FLOOR)
        } else {
            (self.scene.ceiling_surface, CLASS_CEILING)
        };
        let (x, y) = (self.cam[0] + t * self.d[0], self.cam[1] + t * self.d[1]);
        let surf = &self.scene.surfaces[surface as usize];
        let k = surf.pattern.shade(x as f32, y as f32) * k0;
        self.put(j, surf, k, t, class);
    }
}
