//! Small geometric predicates for placement checks (not for rendering).

/// A 3D point or vector in `f64`.
pub type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Whether triangle `t` touches the closed axis-aligned box with centre `c`
/// and half extents `h`, by the separating-axis theorem (box axes, triangle
/// normal, and the nine edge cross products).
pub fn tri_box_overlap(t: [V3; 3], c: V3, h: V3) -> bool {
    let v = [sub(t[0], c), sub(t[1], c), sub(t[2], c)];
    let e = [sub(v[1], v[0]), sub(v[2], v[1]), sub(v[0], v[2])];
    let unit = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let separated = |a: V3| -> bool {
        if a == [0.0; 3] {
            return false;
        }
        let p = [dot(v[0], a), dot(v[1], a), dot(v[2], a)];
        let lo = p[0].min(p[1]).min(p[2]);
        let hi = p[0].max(p[1]).max(p[2]);
        let r = h[0] * a[0].abs() + h[1] * a[1].abs() + h[2] * a[2].abs();
        lo > r || hi < -r
    };
    if unit.iter().any(|&a| separated(a)) {
        return false;
    }
    if separated(cross(e[0], e[1])) {
        return false;
    }
    for u in unit {
        for ed in e {
            if separated(cross(u, ed)) {
                return false;
            }
        }
    }
    true
}

/// Distance in the plane from point `p` to segment `a b`.
pub fn point_segment_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let s = if len2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + s * d[0] - p[0], a[1] + s * d[1] - p[1]];
    (q[0] * q[0] + q[1] * q[1]).sqrt()
}

fn point_rect_dist(p: [f64; 2], lo: [f64; 2], hi: [f64; 2]) -> f64 {
    let dx = (lo[0] - p[0]).max(p[0] - hi[0]).max(0.0);
    let dy = (lo[1] - p[1]).max(p[1] - hi[1]).max(0.0);
    (dx * dx + dy * dy).sqrt()
}

fn segments_cross(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let orient = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| {
        (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    };
    let (o1, o2) = (orient(a, b, c), orient(a, b, d));
    let (o3, o4) = (orient(c, d, a), orient(c, d, b));
    o1 * o2 < 0.0 && o3 * o4 < 0.0
}

/// Distance in the plane from segment `a b` to the rectangle `[lo, hi]`
/// (zero if they meet).
pub fn segment_rect_dist(a: [f64; 2], b: [f64; 2], lo: [f64; 2], hi: [f64; 2]) -> f64 {
    let corners = [lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]];
    for k in 0..4 {
        if segments_cross(a, b, corners[k], corners[(k + 1) % 4]) {
            return 0.0;
        }
    }
    let mut d = point_rect_dist(a, lo, hi).min(point_rect_dist(b, lo, hi));
    for c in corners {
        d = d.min(point_segment_dist(c, a, b));
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tri_box_matches_dense_sampling() {
        // Brute force: a triangle meets the box if any of many points on it
        // lies inside (dense barycentric sampling, conservative the other way).
        let tris = [
            [[-2.0, 0.2, 0.1], [2.0, 0.3, -0.2], [0.1, 0.25, 3.0]],
            [[1.2, 1.2, 1.2], [3.0, 1.5, 1.1], [1.5, 3.0, 1.3]],
            [[0.9, -3.0, 0.0], [0.9, 3.0, 0.0], [3.0, 0.0, 3.0]],
            [[1.05, 1.05, -5.0], [5.0, 1.05, 5.0], [1.05, 5.0, 0.0]],
        ];
        for t in tris {
            let n = 300;
            let mut inside = false;
            for i in 0..=n {
                for j in 0..=(n - i) {
                    let (u, w) = (i as f64 / n as f64, j as f64 / n as f64);
                    let p: V3 = std::array::from_fn(|k| {
                        t[0][k] + u * (t[1][k] - t[0][k]) + w * (t[2][k] - t[0][k])
                    });
                    inside |= p.iter().all(|x| x.abs() <= 1.0);
                }
            }
            assert_eq!(tri_box_overlap(t, [0.0; 3], [1.0; 3]), inside, "{t:?}");
        }
    }

    #[test]
    fn segment_rect_distance() {
        let (lo, hi) = ([0.0, 0.0], [1.0, 1.0]);
        assert_eq!(segment_rect_dist([-1.0, 0.5], [2.0, 0.5], lo, hi), 0.0);
        assert!((segment_rect_dist([-1.0, 2.0], [2.0, 2.0], lo, hi) - 1.0).abs() < 1e-12);
        assert!((segment_rect_dist([2.0, 0.5], [3.0, 0.5], lo, hi) - 1.0).abs() < 1e-12);
        let d = segment_rect_dist([2.0, 0.0], [0.0, 2.0], lo, hi);
        assert!((d - 0.0).abs() < 1e-12, "{d}");
        let d = segment_rect_dist([3.0, 0.0], [0.0, 3.0], lo, hi);
        assert!((d - 0.5f64.sqrt()).abs() < 1e-12, "{d}");
    }
}
