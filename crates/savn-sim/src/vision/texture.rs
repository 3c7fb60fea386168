//! Procedural surface patterns: a brightness multiplier from surface coordinates in metres.
//! Pure functions of (pattern, u, v), so renders are deterministic on every thread.

/// A texture pattern, chosen from the material name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Pattern {
    /// Blocky value noise with cells of `cell` metres and relative amplitude `amp`.
    Noise { cell: f32, amp: f32 },
    /// Courses of bricks with mortar joints.
    Brick,
    /// Square tiles of side `size` with grout lines.
    Tile { size: f32 },
    /// Planks `width` wide and `length` long, staggered (floors and wood panelling).
    Planks { width: f32, length: f32 },
    /// Wood grain stripes (furniture).
    Grain,
    /// Fine woven check (fabric).
    Weave,
    /// Glazing with mullions.
    Glass,
    /// Brushed metal streaks.
    Brushed,
    /// Suspended-ceiling grid.
    CeilingGrid,
}

impl Pattern {
    /// The pattern of a material, by its name (unknown names get plain noise).
    pub(crate) fn for_material(name: &str) -> Pattern {
        match name {
            "plaster" | "drywall" | "ceiling_plaster" => Pattern::Noise {
                cell: 0.3,
                amp: 0.06,
            },
            "concrete" => Pattern::Noise {
                cell: 0.15,
                amp: 0.14,
            },
            "brick" => Pattern::Brick,
            "glass" => Pattern::Glass,
            "wood_panel" => Pattern::Planks {
                width: 0.15,
                length: 2.4,
            },
            "wood_floor" => Pattern::Planks {
                width: 0.2,
                length: 1.2,
            },
            "tile" => Pattern::Tile { size: 0.3 },
            "ceramic" => Pattern::Tile { size: 0.15 },
            "carpet" => Pattern::Noise {
                cell: 0.06,
                amp: 0.16,
            },
            "acoustic_tile" => Pattern::CeilingGrid,
            "fabric" => Pattern::Weave,
            "wood" => Pattern::Grain,
            "metal" => Pattern::Brushed,
            _ => Pattern::Noise {
                cell: 0.2,
                amp: 0.1,
            },
        }
    }

    /// Brightness multiplier (around 1) at surface coordinates (u, v) metres.
    #[inline]
    pub(crate) fn shade(self, u: f32, v: f32) -> f32 {
        match self {
            Pattern::Noise { cell, amp } => {
                let n = hash2(cell_of(u, cell), cell_of(v, cell), 11);
                1.0 - amp * 0.5 + amp * n
            }
            Pattern::Brick => {
                let (h, l) = (0.25, 0.5);
                let row = cell_of(v, h);
                let shift = if row & 1 == 0 { 0.0 } else { 0.5 * l };
                let us = u + shift;
                let (fu, fv) = (fract(us / l), fract(v / h));
                if fv < 0.1 || fu < 0.05 {
                    0.72
                } else {
                    0.88 + 0.2 * hash2(cell_of(us, l), row, 3)
                }
            }
            Pattern::Tile { size } => {
                let (fu, fv) = (fract(u / size), fract(v / size));
                if fu < 0.07 || fv < 0.07 {
                    0.78
                } else {
                    0.96 + 0.06 * hash2(cell_of(u, size), cell_of(v, size), 5)
                }
            }
            Pattern::Planks { width, length } => {
                let lane = cell_of(u, width);
                let shift = hash2(lane, 0, 7) * length;
                let piece = cell_of(v + shift, length);
                let (fu, fv) = (fract(u / width), fract((v + shift) / length));
                if fu < 0.06 || fv < 0.02 {
                    0.7
                } else {
                    0.8 + 0.3 * hash2(lane, piece, 9)
                }
            }
            Pattern::Grain => {
                let w = fract(v * 9.0 + 0.35 * hash2(cell_of(u, 0.4), 0, 13));
                0.88 + 0.16 * tri(w)
            }
            Pattern::Weave => {
                let (a, b) = (cell_of(u, 0.08), cell_of(v, 0.08));
                let check = if (a + b) & 1 == 0 { 1.0 } else { 0.9 };
                check * (0.95 + 0.08 * hash2(cell_of(u, 0.3), cell_of(v, 0.3), 17))
            }
            Pattern::Glass => {
                let fu = fract(u / 1.2);
                if fu < 0.04 {
                    0.45
                } else {
                    0.9 + 0.15 * fract(v * 0.45 + u * 0.2)
                }
            }
            Pattern::Brushed => 0.9 + 0.14 * hash2(cell_of(u, 0.5), cell_of(v, 0.03), 19),
            Pattern::CeilingGrid => {
                let (fu, fv) = (fract(u / 0.6), fract(v / 0.6));
                if fu < 0.04 || fv < 0.04 {
                    0.75
                } else {
                    0.96 + 0.06 * hash2(cell_of(u, 0.05), cell_of(v, 0.05), 23)
                }
            }
        }
    }
}

#[inline]
fn fract(x: f32) -> f32 {
    x - x.floor()
}

/// Triangle wave on [0, 1): 0 at the ends, 1 in the middle.
#[inline]
fn tri(x: f32) -> f32 {
    1.0 - (2.0 * x - 1.0).abs()
}

#[inline]
fn cell_of(x: f32, size: f32) -> i32 {
    (x / size).floor() as i32
}

/// A hash of a lattice cell to [0, 1).
#[inline]
pub(crate) fn hash2(x: i32, y: i32, seed: u32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_vary_and_stay_in_range() {
        for name in [
            "plaster",
            "concrete",
            "brick",
            "glass",
            "wood_panel",
            "wood_floor",
            "tile",
            "ceramic",
            "carpet",
            "acoustic_tile",
            "fabric",
            "wood",
            "metal",
            "custom",
        ] {
            let p = Pattern::for_material(name);
            let mut lo = f32::INFINITY;
            let mut hi = f32::NEG_INFINITY;
            for i in 0..400 {
                let (u, v) = (i as f32 * 0.037 - 3.0, (i * 7 % 100) as f32 * 0.029);
                let s = p.shade(u, v);
                lo = lo.min(s);
                hi = hi.max(s);
            }
            assert!(lo > 0.3 && hi < 1.3, "{name}: {lo} {hi}");
            assert!(hi - lo > 0.02, "{name} is flat: {lo} {hi}");
        }
    }
}
