//! Watertight ray–triangle intersection, floating-point error bounds and
//! robust ray spawning.
//!
//! The intersection test is the one of Woop, Benthin and Wald, "Watertight
//! Ray/Triangle Intersection" (JCGT 2013), as written in pbrt-v4's
//! `Triangle::Intersect`, including its conservative test that the hit lies
//! in front of the origin. The edge test runs in `f32`; the distance and
//! the conservative `t > 0` test of the few candidates run in `f64`, which
//! keeps pbrt's bound from rejecting real hits near the origin; see
//! `intersect_pre`.
//!
//! Spawning follows pbrt-v4: a point carries a per-axis bound on its
//! absolute error, and rays leave it from a point offset along the normal
//! by that bound ([`offset_ray_origin`]), so they cannot re-hit the surface
//! they start on.
// Comparisons are written `!(x > y)` where a NaN must take the rejecting
// branch; `partial_cmp` would obscure that.
#![allow(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "negated comparisons deliberately send NaN to the rejecting branch"
)]

use glam::{DVec3, Vec3};

use crate::records::Triangle;

/// pbrt's `gamma(n) = n*eps / (1 - n*eps)` with `eps = f32::EPSILON / 2`:
/// the bound on the relative error of `n` successive rounded operations.
#[inline]
pub fn gamma(n: i32) -> f32 {
    let ne = n as f32 * (f32::EPSILON * 0.5);
    ne / (1.0 - ne)
}

/// The smallest `f32` greater than `x` (`-0.0` and `0.0` both step to the
/// smallest positive subnormal; `+inf` and NaN are returned unchanged).
#[inline]
pub fn next_float_up(x: f32) -> f32 {
    x.next_up()
}

/// The largest `f32` less than `x` (`0.0` and `-0.0` both step to the
/// largest negative subnormal; `-inf` and NaN are returned unchanged).
#[inline]
pub fn next_float_down(x: f32) -> f32 {
    x.next_down()
}

/// A ray–triangle hit: the ray parameter and the barycentric coordinates of
/// the hit point (`p = b0 v0 + b1 v1 + b2 v2`, `b0 + b1 + b2 = 1`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriHit {
    /// Ray parameter of the hit, in units of the ray direction.
    pub t: f32,
    /// Barycentric weight of vertex 0.
    pub b0: f32,
    /// Barycentric weight of vertex 1.
    pub b1: f32,
    /// Barycentric weight of vertex 2.
    pub b2: f32,
}

/// pbrt's `gamma(n)` for `f64` arithmetic (`eps = f64::EPSILON / 2`).
#[inline(always)]
fn gamma64(n: i32) -> f64 {
    let ne = n as f64 * (f64::EPSILON * 0.5);
    ne / (1.0 - ne)
}

/// Per-ray data of the watertight test (permutation and shear), computed
/// once per ray and shared by every triangle the ray is tested against.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RayPre {
    /// Ray origin, permuted so that the dominant axis of `d` is last.
    ox: f64,
    oy: f64,
    oz: f64,
    /// Index of the dominant axis of `d` (the new z axis) and the other two.
    kx: usize,
    ky: usize,
    kz: usize,
    /// Shear constants: `-d[kx]/d[kz]`, `-d[ky]/d[kz]`, `1/d[kz]`.
    sx: f64,
    sy: f64,
    sz: f64,
    /// The same origin and shear in `f32`, for the edge test.
    o32: [f32; 3],
    sx32: f32,
    sy32: f32,
}

impl RayPre {
    /// Precomputes the permutation and shear for the ray `o + t d`. Returns
    /// `None` when `d` is zero or `o` or `d` is not finite (such a ray hits
    /// nothing).
    #[inline]
    pub(crate) fn new(o: Vec3, d: Vec3) -> Option<RayPre> {
        if !(o.is_finite() && d.is_finite()) {
            return None;
        }
        let a = d.abs();
        let kz = if a.x > a.y {
            if a.x > a.z { 0 } else { 2 }
        } else if a.y > a.z {
            1
        } else {
            2
        };
        let kx = if kz == 2 { 0 } else { kz + 1 };
        let ky = if kx == 2 { 0 } else { kx + 1 };
        let dz = d[kz] as f64;
        if dz == 0.0 {
            return None;
        }
        let sz = 1.0 / dz;
        Some(RayPre {
            ox: o[kx] as f64,
            oy: o[ky] as f64,
            oz: o[kz] as f64,
            kx,
            ky,
            kz,
            sx: -(d[kx] as f64) * sz,
            sy: -(d[ky] as f64) * sz,
            sz,
            o32: [o[kx], o[ky], o[kz]],
            sx32: -d[kx] / d[kz],
            sy32: -d[ky] / d[kz],
        })
    }
}

/// The watertight test against one triangle with a precomputed ray. Accepts
/// hits with `t <= t_max` (the callers apply their own strict or tie-broken
/// upper bound) and `t` conservatively greater than zero.
///
/// The inside/outside decision is pbrt-v4's edge test in `f32` (plain
/// products and differences, no FMA: the edge function of an edge shared by
/// two triangles is then exactly negated between them, which is what makes
/// the test watertight). The distance, the barycentrics and pbrt's
/// conservative `t > 0` test are then computed for the few candidates in
/// `f64`. That matters: pbrt's bound on the error of `t` scales with the
/// size of the triangle relative to the origin, and in `f32` it rejects
/// real hits within about 1e-5 of the triangle's size from the origin (a
/// ray leaving a point near a corner of a big room then passes through the
/// adjacent wall); in `f64` that band is 2^29 times narrower, far below
/// what an `f32` origin can resolve.
#[inline(always)]
pub(crate) fn intersect_pre(tri: &Triangle, r: &RayPre, t_max: f32) -> Option<TriHit> {
    let [v0, v1, v2] = tri.v;
    let (kx, ky, kz) = (r.kx, r.ky, r.kz);
    {
        // Translate to the ray origin, permute so that the dominant
        // direction axis is z, and shear so that the direction becomes +z.
        let [ox, oy, oz] = r.o32;
        let (q0z, q1z, q2z) = (v0[kz] - oz, v1[kz] - oz, v2[kz] - oz);
        let q0x = (v0[kx] - ox) + r.sx32 * q0z;
        let q0y = (v0[ky] - oy) + r.sy32 * q0z;
        let q1x = (v1[kx] - ox) + r.sx32 * q1z;
        let q1y = (v1[ky] - oy) + r.sy32 * q1z;
        let q2x = (v2[kx] - ox) + r.sx32 * q2z;
        let q2y = (v2[ky] - oy) + r.sy32 * q2z;
        let e0 = q1x * q2y - q1y * q2x;
        let e1 = q2x * q0y - q2y * q0x;
        let e2 = q0x * q1y - q0y * q1x;
        if (e0 < 0.0 || e1 < 0.0 || e2 < 0.0) && (e0 > 0.0 || e1 > 0.0 || e2 > 0.0) {
            return None;
        }
        if e0 + e1 + e2 == 0.0 {
            return None;
        }
    }

    // The candidate, again in f64.
    let p0z = v0[kz] as f64 - r.oz;
    let p1z = v1[kz] as f64 - r.oz;
    let p2z = v2[kz] as f64 - r.oz;
    let p0x = (v0[kx] as f64 - r.ox) + r.sx * p0z;
    let p0y = (v0[ky] as f64 - r.oy) + r.sy * p0z;
    let p1x = (v1[kx] as f64 - r.ox) + r.sx * p1z;
    let p1y = (v1[ky] as f64 - r.oy) + r.sy * p1z;
    let p2x = (v2[kx] as f64 - r.ox) + r.sx * p2z;
    let p2y = (v2[ky] as f64 - r.oy) + r.sy * p2z;
    let e0 = p1x * p2y - p1y * p2x;
    let e1 = p2x * p0y - p2y * p0x;
    let e2 = p0x * p1y - p0y * p1x;
    let det = e0 + e1 + e2;
    if det == 0.0 {
        return None;
    }

    // Largest |z| before the scaling by 1/d_z: the x and y shears round
    // with an error relative to it (pbrt uses the scaled z here, which is
    // only right for unit directions: with |d| << 1 it inflates delta_t
    // past t and the test misses).
    let max_z_unscaled = p0z.abs().max(p1z.abs()).max(p2z.abs());
    let p0z = p0z * r.sz;
    let p1z = p1z * r.sz;
    let p2z = p2z * r.sz;
    let t_scaled = e0 * p0z + e1 * p1z + e2 * p2z;
    // pbrt also rejects `t_scaled` beyond `t_max * det` here; that rounded
    // product can disagree with the final `t <= t_max`, which would make
    // the result depend on the current `t_max` (and so on the traversal
    // order), so only the sign is tested early.
    if det < 0.0 {
        if t_scaled >= 0.0 {
            return None;
        }
    } else if det > 0.0 {
        if t_scaled <= 0.0 {
            return None;
        }
    } else {
        // NaN: a non-finite vertex.
        return None;
    }
    let inv_det = 1.0 / det;
    let t = t_scaled * inv_det;

    // Conservatively ensure that t is greater than zero (pbrt-v4, after
    // Woop et al. and pbrt-v3 section 3.9.6), with f64 error terms.
    let max_zt = p0z.abs().max(p1z.abs()).max(p2z.abs());
    let delta_z = gamma64(3) * max_zt;
    let max_xt = p0x.abs().max(p1x.abs()).max(p2x.abs());
    let max_yt = p0y.abs().max(p1y.abs()).max(p2y.abs());
    let delta_x = gamma64(5) * (max_xt + max_z_unscaled);
    let delta_y = gamma64(5) * (max_yt + max_z_unscaled);
    let delta_e = 2.0 * (gamma64(2) * max_xt * max_yt + delta_y * max_xt + delta_x * max_yt);
    let max_e = e0.abs().max(e1.abs()).max(e2.abs());
    let delta_t =
        3.0 * (gamma64(3) * max_e * max_zt + delta_e * max_zt + delta_z * max_e) * inv_det.abs();
    // Written so that a NaN t fails.
    if !(t > delta_t) {
        return None;
    }
    let t32 = t as f32;
    if !(t32 > 0.0 && t32 <= t_max) {
        return None;
    }
    let (b0, b1, b2) = (
        (e0 * inv_det) as f32,
        (e1 * inv_det) as f32,
        (e2 * inv_det) as f32,
    );
    if !(b0.is_finite() && b1.is_finite() && b2.is_finite()) {
        return None;
    }
    // A zero-area triangle has no normal; pbrt rejects it up front. Doing
    // it only for candidate hits keeps the common path lean; the result
    // depends on the triangle alone, so it does not break watertightness.
    if is_degenerate(tri) {
        return None;
    }
    Some(TriHit { t: t32, b0, b1, b2 })
}

/// Watertight ray–triangle test (Woop, Benthin, Wald 2013, as in pbrt-v4
/// `Triangle::Intersect`, including its conservative test that `t > 0`).
///
/// `d` need not be unit; the returned `t` is in units of `d` and lies in
/// `(0, t_max)`. Rays that graze an edge or a vertex hit every triangle
/// sharing it, so a closed mesh has no cracks. Zero-area triangles and
/// non-finite input never hit.
#[inline]
pub fn intersect_triangle(tri: &Triangle, o: Vec3, d: Vec3, t_max: f32) -> Option<TriHit> {
    let r = RayPre::new(o, d)?;
    intersect_pre(tri, &r, t_max).filter(|h| h.t < t_max)
}

/// The unit normal `(v1-v0) x (v2-v0)` computed in `f64` (the edge
/// differences and products are exact there, so a triangle is reported
/// degenerate exactly when its vertices are collinear), or `None` for a
/// zero-area or non-finite triangle.
#[inline]
fn geometric_normal_f64(tri: &Triangle) -> Option<Vec3> {
    let n = normal_f64(tri);
    let l2 = n.length_squared();
    if l2 > 0.0 && l2.is_finite() {
        // l2 < 2^512 for finite f32 vertices, so this is finite and unit.
        return Some((n / l2.sqrt()).as_vec3());
    }
    None
}

/// The unnormalised normal in `f64` (exact up to the last subtraction).
#[inline(always)]
fn normal_f64(tri: &Triangle) -> DVec3 {
    let [v0, v1, v2] = tri
        .v
        .map(|v| DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64));
    (v1 - v0).cross(v2 - v0)
}

/// Is the triangle of zero area (or non-finite)? Agrees exactly with
/// [`geometric_normal_f64`] returning `None`.
#[inline(always)]
fn is_degenerate(tri: &Triangle) -> bool {
    let l2 = normal_f64(tri).length_squared();
    !(l2 > 0.0 && l2.is_finite())
}

/// A point on a surface with a bound on its floating-point error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// The computed position.
    pub p: Vec3,
    /// Per-axis bound on the absolute error of `p`.
    pub p_err: Vec3,
    /// Unit geometric normal `(p1-p0) x (p2-p0)` (the front side); zero for
    /// a zero-area triangle.
    pub ng: Vec3,
    /// Index of the triangle the point lies on.
    pub triangle: u32,
}

impl SurfacePoint {
    /// The point `p = b0 v0 + b1 v1 + b2 v2` with pbrt's error bound
    /// `gamma(7) * (|b0 v0| + |b1 v1| + |b2 v2|)`. Used both for ray hits and
    /// for points sampled on triangles.
    #[inline]
    pub fn from_barycentric(
        tri: &Triangle,
        triangle: u32,
        b0: f32,
        b1: f32,
        b2: f32,
    ) -> SurfacePoint {
        let [v0, v1, v2] = tri.v.map(Vec3::from);
        let (a, b, c) = (b0 * v0, b1 * v1, b2 * v2);
        let p = a + b + c;
        let p_err = gamma(7) * (a.abs() + b.abs() + c.abs());
        let ng = geometric_normal_f64(tri).unwrap_or(Vec3::ZERO);
        SurfacePoint {
            p,
            p_err,
            ng,
            triangle,
        }
    }
}

/// pbrt-v4 `OffsetRayOrigin`: offsets `p` along `n` by `dot(|n|, p_err)`
/// to the side of `w`, then rounds each offset component away from `p`
/// (`next_float_up`/`next_float_down`), so that the result is on `w`'s side
/// of the surface despite the error of `p`. `n` need not face `w`.
#[inline]
pub fn offset_ray_origin(p: Vec3, p_err: Vec3, n: Vec3, w: Vec3) -> Vec3 {
    let dist = n.abs().dot(p_err);
    let mut offset = dist * n;
    if w.dot(n) < 0.0 {
        offset = -offset;
    }
    let mut po = p + offset;
    for i in 0..3 {
        if offset[i] > 0.0 {
            po[i] = next_float_up(po[i]);
        } else if offset[i] < 0.0 {
            po[i] = next_float_down(po[i]);
        }
    }
    po
}

/// pbrt's `ShadowEpsilon`: the relative part of a shadow segment left out
/// at its far end.
pub const SHADOW_EPSILON: f32 = 0.0001;

/// The segment for a shadow ray between two surface points, both ends
/// offset (pbrt-v4 `SpawnRayTo(pFrom, nFrom, pTo, nTo)`).
///
/// Returns `(origin, d, t_max)`: the ray `origin + t d` for `t` in
/// `(0, t_max)` with `t_max = 1 - SHADOW_EPSILON` runs from just off the
/// first surface to just before the offset second point.
#[inline]
pub fn shadow_segment(
    from_p: Vec3,
    from_err: Vec3,
    from_n: Vec3,
    to_p: Vec3,
    to_err: Vec3,
    to_n: Vec3,
) -> (Vec3, Vec3, f32) {
    let pf = offset_ray_origin(from_p, from_err, from_n, to_p - from_p);
    let pt = offset_ray_origin(to_p, to_err, to_n, pf - to_p);
    (pf, pt - pf, 1.0 - SHADOW_EPSILON)
}

/// A shadow segment prepared once for many triangle tests: the ray of
/// [`shadow_segment`] with the watertight test's per-ray setup done, so a
/// caller that tests it against a few known triangles (a cache of recent
/// occluders, the triangles of a shaft) gets exactly the verdict the BVH
/// queries would give for those triangles.
#[derive(Clone, Copy, Debug)]
pub struct Segment {
    pub(crate) pre: RayPre,
    /// Origin, just off the first surface.
    pub o: Vec3,
    /// Direction: the segment runs over `t` in `(0, t_max)`.
    pub d: Vec3,
    /// End of the segment, just before the second point.
    pub t_max: f32,
}

impl Segment {
    /// The shadow segment from surface point `from` to the point `to_p`
    /// (error bound `to_err`, normal `to_n`), both ends offset; `None` when
    /// the two coincide or are not finite (such a segment meets nothing).
    #[inline]
    pub fn between(from: &SurfacePoint, to_p: Vec3, to_err: Vec3, to_n: Vec3) -> Option<Segment> {
        let (o, d, t_max) = shadow_segment(from.p, from.p_err, from.ng, to_p, to_err, to_n);
        Some(Segment {
            pre: RayPre::new(o, d)?,
            o,
            d,
            t_max,
        })
    }

    /// Does `tri` cross the segment?
    #[inline]
    pub fn blocked_by(&self, tri: &Triangle) -> bool {
        intersect_pre(tri, &self.pre, self.t_max).is_some_and(|h| h.t < self.t_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tri(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Triangle {
        Triangle { v: [a, b, c] }
    }

    struct SplitMix(u64);
    impl SplitMix {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        fn f(&mut self) -> f32 {
            (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    #[test]
    fn gamma_and_next_float() {
        assert_eq!(gamma(0), 0.0);
        let e = f32::EPSILON * 0.5;
        assert!((gamma(3) - 3.0 * e / (1.0 - 3.0 * e)).abs() <= f32::EPSILON * gamma(3));
        assert!(gamma(3) > 3.0 * e);
        assert_eq!(next_float_up(1.0), 1.0 + f32::EPSILON);
        assert_eq!(next_float_down(1.0), 1.0 - f32::EPSILON / 2.0);
        assert!(next_float_up(-0.0) > 0.0);
        assert!(next_float_down(0.0) < 0.0);
        assert_eq!(next_float_up(f32::INFINITY), f32::INFINITY);
    }

    #[test]
    fn hits_and_misses_basic() {
        let t = tri([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let h = intersect_triangle(
            &t,
            Vec3::new(0.25, 0.25, 2.0),
            Vec3::new(0.0, 0.0, -2.0),
            f32::INFINITY,
        )
        .expect("hit");
        assert_eq!(h.t, 1.0);
        assert_eq!((h.b0, h.b1, h.b2), (0.5, 0.25, 0.25));
        // From the back side too.
        let h = intersect_triangle(&t, Vec3::new(0.25, 0.25, -1.0), Vec3::Z, f32::INFINITY)
            .expect("hit");
        assert_eq!(h.t, 1.0);
        // Behind the origin, beyond t_max, outside, and exactly at t_max.
        assert!(
            intersect_triangle(&t, Vec3::new(0.25, 0.25, 1.0), Vec3::Z, f32::INFINITY).is_none()
        );
        assert!(intersect_triangle(&t, Vec3::new(0.25, 0.25, 1.0), -Vec3::Z, 0.5).is_none());
        assert!(intersect_triangle(&t, Vec3::new(0.25, 0.25, 1.0), -Vec3::Z, 1.0).is_none());
        assert!(
            intersect_triangle(&t, Vec3::new(0.75, 0.75, 1.0), -Vec3::Z, f32::INFINITY).is_none()
        );
        // Degenerate and non-finite input never hits.
        let deg = tri([0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 2.0, 0.0]);
        assert!(
            intersect_triangle(&deg, Vec3::new(1.0, 1.0, 1.0), -Vec3::Z, f32::INFINITY).is_none()
        );
        let nan = tri([f32::NAN, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        assert!(
            intersect_triangle(&nan, Vec3::new(0.25, 0.25, 1.0), -Vec3::Z, f32::INFINITY).is_none()
        );
        assert!(
            intersect_triangle(&t, Vec3::new(0.25, 0.25, 1.0), Vec3::ZERO, f32::INFINITY).is_none()
        );
        // Ray in the triangle's plane.
        assert!(
            intersect_triangle(&t, Vec3::new(-1.0, 0.25, 0.0), Vec3::X, f32::INFINITY).is_none()
        );
    }

    #[test]
    fn shared_edges_and_vertices_are_watertight() {
        // A fan of triangles around a centre vertex: rays aimed exactly at
        // the centre and at edge midpoints must hit at least one triangle.
        let mut rng = SplitMix(7);
        for _ in 0..2000 {
            let c = [rng.f() - 0.5, rng.f() - 0.5, rng.f() * 0.1];
            let n = 5 + (rng.next_u64() % 4) as usize;
            let ring: Vec<[f32; 3]> = (0..n)
                .map(|i| {
                    let a = i as f32 / n as f32 * std::f32::consts::TAU + rng.f() * 0.3;
                    [c[0] + a.cos(), c[1] + a.sin(), rng.f() * 0.2]
                })
                .collect();
            let tris: Vec<Triangle> = (0..n).map(|i| tri(c, ring[i], ring[(i + 1) % n])).collect();
            let o = Vec3::new(rng.f() * 4.0 - 2.0, rng.f() * 4.0 - 2.0, 3.0 + rng.f());
            let mut targets = vec![Vec3::from(c)];
            for r in &ring {
                targets.push((Vec3::from(c) + Vec3::from(*r)) * 0.5);
            }
            for tgt in targets {
                let d = tgt - o;
                let hits = tris
                    .iter()
                    .filter(|t| intersect_triangle(t, o, d, f32::INFINITY).is_some())
                    .count();
                assert!(hits >= 1, "ray from {o} to {tgt} leaked");
            }
        }
    }

    #[test]
    fn from_barycentric_error_bound_holds() {
        let mut rng = SplitMix(3);
        for _ in 0..10000 {
            let s = 10f32.powi((rng.next_u64() % 10) as i32 - 5);
            let off = 10f32.powi((rng.next_u64() % 6) as i32);
            let v: [[f32; 3]; 3] =
                std::array::from_fn(|_| std::array::from_fn(|_| (rng.f() - 0.5) * s + off));
            let t = Triangle { v };
            let (u, w) = (rng.f(), rng.f());
            let (b1, b2) = if u + w > 1.0 {
                (1.0 - u, 1.0 - w)
            } else {
                (u, w)
            };
            let b0 = 1.0 - b1 - b2;
            let sp = SurfacePoint::from_barycentric(&t, 0, b0, b1, b2);
            let exact: [f64; 3] = std::array::from_fn(|i| {
                b0 as f64 * v[0][i] as f64 + b1 as f64 * v[1][i] as f64 + b2 as f64 * v[2][i] as f64
            });
            for (i, x) in exact.iter().enumerate() {
                assert!((sp.p[i] as f64 - x).abs() <= sp.p_err[i] as f64);
            }
            if sp.ng != Vec3::ZERO {
                assert!((sp.ng.length() - 1.0).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn offset_origin_is_on_the_side_of_w() {
        let mut rng = SplitMix(11);
        for _ in 0..10000 {
            let scale = 10f32.powi((rng.next_u64() % 12) as i32 - 6);
            let off = Vec3::splat(10f32.powi((rng.next_u64() % 6) as i32));
            let v: [[f32; 3]; 3] = std::array::from_fn(|_| {
                (Vec3::new(rng.f(), rng.f(), rng.f()) * scale + off).to_array()
            });
            let t = Triangle { v };
            let sp = SurfacePoint::from_barycentric(&t, 0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0);
            if sp.ng == Vec3::ZERO {
                continue;
            }
            let w = if rng.f() < 0.5 { sp.ng } else { -sp.ng };
            let po = offset_ray_origin(sp.p, sp.p_err, sp.ng, w);
            // Signed distance of the offset point from the exact plane, in f64.
            let n = {
                let [a, b, c] = v.map(|x| DVec3::new(x[0] as f64, x[1] as f64, x[2] as f64));
                ((b - a).cross(c - a).normalize(), a)
            };
            let dist = (po.as_dvec3() - n.1).dot(n.0);
            assert!(
                dist * w.as_dvec3().dot(n.0) > 0.0,
                "offset point on the wrong side"
            );
        }
    }

    #[test]
    fn shadow_segment_spans_the_offset_points() {
        let a = Vec3::new(1.0, 2.0, 3.0);
        let b = Vec3::new(-4.0, 5.0, 0.5);
        let err = Vec3::splat(1e-6);
        let (o, d, tmax) = shadow_segment(a, err, Vec3::Y, b, err, Vec3::X);
        assert!(tmax < 1.0 && tmax > 0.99);
        assert!(o.y > a.y, "origin offset toward b along +y");
        assert!((o + d).x > b.x, "end offset toward a along +x");
        assert!((o - a).length() < 1e-4 && (o + d - b).length() < 1e-4);
    }
}
