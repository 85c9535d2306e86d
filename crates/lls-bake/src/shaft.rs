//! Shaft queries: which triangles come near the segment between a cell and
//! a VPL.
//!
//! Every shadow ray from a cell's sample points to one VPL lies inside the
//! capsule around the segment SSP → VPL whose radius is the cell's radius
//! (Haines & Wallace's shaft culling, with a capsule as the shaft). One walk
//! of the BVH collects the triangles whose boxes reach into that capsule;
//! the cell's rays are then tested against those few triangles only, with
//! the same watertight intersection the BVH queries use, so the verdicts are
//! those of tracing every ray through the whole BVH — found without one
//! traversal per ray.
//!
//! The capsule is bounded by a box per axis (the segment swept by a cube of
//! the capsule's radius), which contains it: the query is conservative.

use glam::Vec3;
use lls_core::bvh::Tracer;

/// A BVH with its triangles, for shaft queries.
#[derive(Clone, Copy)]
pub struct ShaftQuery<'a> {
    tracer: Tracer<'a>,
}

/// Does the segment `a + t (b - a)`, `t` in `[0, 1]`, meet the box
/// `[lo, hi]`? Written so that an axis-parallel segment and NaN are safe:
/// comparisons with NaN fail toward "meets" only where the segment lies in
/// the slab.
#[cfg(test)]
fn segment_meets_box(a: Vec3, b: Vec3, lo: Vec3, hi: Vec3) -> bool {
    Segment3::new(a, b).meets_box(lo, hi)
}

/// A segment with its direction's reciprocals, for many box tests.
#[cfg(test)]
#[derive(Clone, Copy)]
struct Segment3 {
    a: Vec3,
    d: Vec3,
    inv: Vec3,
}

#[cfg(test)]
impl Segment3 {
    #[inline]
    fn new(a: Vec3, b: Vec3) -> Segment3 {
        let d = b - a;
        Segment3 {
            a,
            d,
            inv: Vec3::ONE / d,
        }
    }

    /// [`segment_meets_box`], with the reciprocals computed once.
    #[inline]
    fn meets_box(&self, lo: Vec3, hi: Vec3) -> bool {
        let (a, d) = (self.a, self.d);
        let mut t0 = 0.0f32;
        let mut t1 = 1.0f32;
        for k in 0..3 {
            if d[k] == 0.0 {
                if a[k] < lo[k] || a[k] > hi[k] {
                    return false;
                }
                continue;
            }
            let inv = self.inv[k];
            let (mut ta, mut tb) = ((lo[k] - a[k]) * inv, (hi[k] - a[k]) * inv);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            // Widen by a few ulps: the box test must never cut a touching box.
            t0 = t0.max(ta - ta.abs() * 1e-6);
            t1 = t1.min(tb + tb.abs() * 1e-6);
            if !(t0 <= t1) {
                return false;
            }
        }
        true
    }
}

impl<'a> ShaftQuery<'a> {
    /// A query over `tracer`'s BVH.
    pub fn new(tracer: Tracer<'a>) -> Self {
        ShaftQuery { tracer }
    }

    /// Collects into `out` every triangle whose bounding box comes within
    /// `radius` (per axis) of the segment `a`–`b`. Returns false, with `out`
    /// incomplete, as soon as more than `limit` are found.
    pub fn collect(&self, a: Vec3, b: Vec3, radius: f32, limit: usize, out: &mut Vec<u32>) -> bool {
        self.collect_with(a, b, radius, limit, out, &mut Vec::new())
    }

    /// [`ShaftQuery::collect`] with the caller's traversal stack (cleared
    /// first), so that many queries allocate nothing: the BVH's own
    /// [`Tracer::triangles_near_segment`].
    pub fn collect_with(
        &self,
        a: Vec3,
        b: Vec3,
        radius: f32,
        limit: usize,
        out: &mut Vec<u32>,
        stack: &mut Vec<u32>,
    ) -> bool {
        self.tracer
            .triangles_near_segment(a, b, radius, limit, out, stack)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lls_core::bvh::build_bvh;
    use lls_core::records::Triangle;

    fn splitmix(x: &mut u64) -> f32 {
        *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }

    #[test]
    fn shaft_query_matches_brute_force_over_all_triangles() {
        let mut s = 5u64;
        let mut tris = Vec::new();
        for _ in 0..3000 {
            let c = Vec3::new(splitmix(&mut s), splitmix(&mut s), splitmix(&mut s)) * 10.0;
            let e = |s: &mut u64| Vec3::new(splitmix(s), splitmix(s), splitmix(s)) * 0.4;
            tris.push(Triangle {
                v: [
                    c.to_array(),
                    (c + e(&mut s)).to_array(),
                    (c + e(&mut s)).to_array(),
                ],
            });
        }
        let bvh = build_bvh(&tris);
        let q = ShaftQuery::new(Tracer::new(&bvh.nodes, &bvh.packs, &tris).unwrap());
        let mut out = Vec::new();
        for _ in 0..300 {
            let a = Vec3::new(splitmix(&mut s), splitmix(&mut s), splitmix(&mut s)) * 10.0;
            let b = Vec3::new(splitmix(&mut s), splitmix(&mut s), splitmix(&mut s)) * 10.0;
            let r = splitmix(&mut s) * 0.5;
            assert!(q.collect(a, b, r, usize::MAX, &mut out));
            out.sort();
            let rv = Vec3::splat(r);
            let brute: Vec<u32> = (0..tris.len() as u32)
                .filter(|&i| {
                    let v = tris[i as usize].v.map(Vec3::from);
                    segment_meets_box(
                        a,
                        b,
                        v[0].min(v[1]).min(v[2]) - rv,
                        v[0].max(v[1]).max(v[2]) + rv,
                    )
                })
                .collect();
            assert_eq!(out, brute);
        }
    }

    #[test]
    fn segment_box_cases() {
        let lo = Vec3::ZERO;
        let hi = Vec3::ONE;
        assert!(segment_meets_box(
            Vec3::splat(-1.0),
            Vec3::splat(2.0),
            lo,
            hi
        ));
        assert!(!segment_meets_box(
            Vec3::new(-1.0, 2.0, 0.5),
            Vec3::new(2.0, 2.0, 0.5),
            lo,
            hi
        ));
        // Axis-parallel, inside the slab and outside it.
        assert!(segment_meets_box(
            Vec3::new(0.5, -1.0, 0.5),
            Vec3::new(0.5, 2.0, 0.5),
            lo,
            hi
        ));
        assert!(!segment_meets_box(
            Vec3::new(1.5, -1.0, 0.5),
            Vec3::new(1.5, 2.0, 0.5),
            lo,
            hi
        ));
        // Short of the box.
        assert!(!segment_meets_box(
            Vec3::new(-3.0, 0.5, 0.5),
            Vec3::new(-0.5, 0.5, 0.5),
            lo,
            hi
        ));
        // A point segment inside.
        assert!(segment_meets_box(
            Vec3::splat(0.5),
            Vec3::splat(0.5),
            lo,
            hi
        ));
    }
}
