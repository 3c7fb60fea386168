//! 2-D geometry helpers shared by navigation, acoustics and vision.

/// A point or vector in the plan (metres).
pub type P2 = [f64; 2];

#[inline]
pub fn sub(a: P2, b: P2) -> P2 {
    [a[0] - b[0], a[1] - b[1]]
}
#[inline]
pub fn add(a: P2, b: P2) -> P2 {
    [a[0] + b[0], a[1] + b[1]]
}
#[inline]
pub fn scale(a: P2, s: f64) -> P2 {
    [a[0] * s, a[1] * s]
}
#[inline]
pub fn dot(a: P2, b: P2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
#[inline]
pub fn cross(a: P2, b: P2) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
#[inline]
pub fn norm(a: P2) -> f64 {
    dot(a, a).sqrt()
}
#[inline]
pub fn dist(a: P2, b: P2) -> f64 {
    norm(sub(a, b))
}

/// Distance from point `p` to segment `a`-`b`.
pub fn point_segment_dist(p: P2, a: P2, b: P2) -> f64 {
    dist(p, closest_on_segment(p, a, b))
}

/// The point of segment a-b nearest to `p`.
pub fn closest_on_segment(p: P2, a: P2, b: P2) -> P2 {
    let ab = sub(b, a);
    let l2 = dot(ab, ab);
    let t = if l2 > 0.0 {
        (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    add(a, scale(ab, t))
}

/// Proper or touching intersection of segments p1-p2 and q1-q2.
pub fn segments_intersect(p1: P2, p2: P2, q1: P2, q2: P2) -> bool {
    segment_intersection(p1, p2, q1, q2).is_some()
}

/// Parameters (t, u) in [0, 1]^2 with p1 + t (p2 - p1) = q1 + u (q2 - q1), if the segments
/// intersect (parallel overlapping segments report no crossing).
pub fn segment_intersection(p1: P2, p2: P2, q1: P2, q2: P2) -> Option<(f64, f64)> {
    let r = sub(p2, p1);
    let s = sub(q2, q1);
    let den = cross(r, s);
    if den.abs() < 1e-12 {
        return None;
    }
    let qp = sub(q1, p1);
    let t = cross(qp, s) / den;
    let u = cross(qp, r) / den;
    let eps = 1e-9;
    if (-eps..=1.0 + eps).contains(&t) && (-eps..=1.0 + eps).contains(&u) {
        Some((t, u))
    } else {
        None
    }
}

/// Distance between segments a1-a2 and b1-b2 (0 when they intersect).
pub fn segment_segment_dist(a1: P2, a2: P2, b1: P2, b2: P2) -> f64 {
    if segments_intersect(a1, a2, b1, b2) {
        return 0.0;
    }
    point_segment_dist(a1, b1, b2)
        .min(point_segment_dist(a2, b1, b2))
        .min(point_segment_dist(b1, a1, a2))
        .min(point_segment_dist(b2, a1, a2))
}

/// The four corners of an axis-aligned rectangle, counter-clockwise from `min`.
pub fn rect_corners(min: P2, max: P2) -> [P2; 4] {
    [min, [max[0], min[1]], max, [min[0], max[1]]]
}

/// The four edges of an axis-aligned rectangle, counter-clockwise from `min`.
pub fn rect_edges(min: P2, max: P2) -> [(P2, P2); 4] {
    let c = rect_corners(min, max);
    [(c[0], c[1]), (c[1], c[2]), (c[2], c[3]), (c[3], c[0])]
}

#[inline]
pub fn point_in_rect(p: P2, min: P2, max: P2) -> bool {
    p[0] >= min[0] && p[0] <= max[0] && p[1] >= min[1] && p[1] <= max[1]
}

/// Distance from segment a-b to an axis-aligned rectangle (0 if it touches or enters it).
pub fn segment_rect_dist(a: P2, b: P2, min: P2, max: P2) -> f64 {
    if point_in_rect(a, min, max) || point_in_rect(b, min, max) {
        return 0.0;
    }
    rect_edges(min, max)
        .iter()
        .map(|&(c, d)| segment_segment_dist(a, b, c, d))
        .fold(f64::INFINITY, f64::min)
}

/// Ray (origin `o`, direction `d`, not necessarily unit) against segment a-b: the ray
/// parameter t > 0 of the hit and the segment parameter u in [0, 1].
pub fn ray_segment(o: P2, d: P2, a: P2, b: P2) -> Option<(f64, f64)> {
    let s = sub(b, a);
    let den = cross(d, s);
    if den.abs() < 1e-12 {
        return None;
    }
    let ao = sub(a, o);
    let t = cross(ao, s) / den;
    let u = cross(ao, d) / den;
    if t > 1e-12 && (0.0..=1.0).contains(&u) {
        Some((t, u))
    } else {
        None
    }
}

/// Slab test of a ray against an axis-aligned rectangle: (t_enter, t_exit) if hit with t_exit > 0.
#[inline]
pub fn ray_rect(o: P2, d: P2, min: P2, max: P2) -> Option<(f64, f64)> {
    let mut t0 = f64::NEG_INFINITY;
    let mut t1 = f64::INFINITY;
    for k in 0..2 {
        if d[k].abs() < 1e-15 {
            if o[k] < min[k] || o[k] > max[k] {
                return None;
            }
        } else {
            let inv = 1.0 / d[k];
            let (mut a, mut b) = ((min[k] - o[k]) * inv, (max[k] - o[k]) * inv);
            if a > b {
                std::mem::swap(&mut a, &mut b);
            }
            t0 = t0.max(a);
            t1 = t1.min(b);
        }
    }
    if t1 >= t0 && t1 > 0.0 {
        Some((t0, t1))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn crossing_segments() {
        assert!(segments_intersect(
            [0.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [1.0, 0.0]
        ));
        assert!(!segments_intersect(
            [0.0, 0.0],
            [1.0, 0.0],
            [0.0, 1.0],
            [1.0, 1.0]
        ));
        assert!((point_segment_dist([0.5, 1.0], [0.0, 0.0], [1.0, 0.0]) - 1.0).abs() < 1e-12);
        assert!((point_segment_dist([2.0, 0.0], [0.0, 0.0], [1.0, 0.0]) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn ray_hits() {
        let (t, u) = ray_segment([0.0, 0.0], [0.0, 1.0], [-1.0, 2.0], [1.0, 2.0]).unwrap();
        assert!((t - 2.0).abs() < 1e-12 && (u - 0.5).abs() < 1e-12);
        let (t0, t1) = ray_rect([0.0, 0.0], [1.0, 0.0], [1.0, -1.0], [2.0, 1.0]).unwrap();
        assert!((t0 - 1.0).abs() < 1e-12 && (t1 - 2.0).abs() < 1e-12);
        assert!(ray_rect([0.0, 0.0], [-1.0, 0.0], [1.0, -1.0], [2.0, 1.0]).is_none());
    }

    proptest! {
        #[test]
        fn segment_distance_is_symmetric_and_bounded(
            a in prop::array::uniform4(-5.0f64..5.0), b in prop::array::uniform4(-5.0f64..5.0)
        ) {
            let (a1, a2, b1, b2) = ([a[0], a[1]], [a[2], a[3]], [b[0], b[1]], [b[2], b[3]]);
            let d1 = segment_segment_dist(a1, a2, b1, b2);
            let d2 = segment_segment_dist(b1, b2, a1, a2);
            prop_assert!((d1 - d2).abs() < 1e-9);
            prop_assert!(d1 <= dist(a1, b1) + 1e-9);
            // An intersection point lies on both segments.
            if let Some((t, u)) = segment_intersection(a1, a2, b1, b2) {
                let p = add(a1, scale(sub(a2, a1), t));
                let q = add(b1, scale(sub(b2, b1), u));
                prop_assert!(dist(p, q) < 1e-6);
                prop_assert!(d1 == 0.0);
            }
        }
    }
}
