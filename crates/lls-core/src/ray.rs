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
    pub(crate) ox: f64,
    pub(crate) oy: f64,
    pub(crate) oz: f64,
    /// Index of the dominant axis of `d` (the new z axis) and the other two.
    pub(crate) kx: usize,
    pub(crate) ky: usize,
    pub(crate) kz: usize,
    /// Shear constants: `-d[kx]/d[kz]`, `-d[ky]/d[kz]`, `1/d[kz]`.
    pub(crate) sx: f64,
    pub(crate) sy: f64,
    pub(crate) sz: f64,
    /// The same origin and shear in `f32`, for the edge test.
    pub(crate) o32: [f32; 3],
    pub(crate) sx32: f32,
    pub(crate) sy32: f32,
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
        // Plain arrays: indexing glam's vectors by a runtime axis costs a
        // match per access.
        let (o, d) = (o.to_array(), d.to_array());
        let a = d.map(f32::abs);
        let kz = if a[0] > a[1] {
            if a[0] > a[2] { 0 } else { 2 }
        } else if a[1] > a[2] {
            1
        } else {
            2
        };
        // A permutation table keeps every index provably in range.
        let [kx, ky] = [[1, 2], [2, 0], [0, 1]][kz];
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
    if !edge_test_f32(&tri.v, r) {
        return None;
    }
    // A zero-area triangle has no normal; pbrt rejects it up front. Doing
    // it only for candidate hits keeps the common path lean; the result
    // depends on the triangle alone, so it does not break watertightness.
    intersect_candidate(&tri.v, r, t_max).filter(|_| !is_degenerate(tri))
}

/// The `f32` edge test of [`intersect_pre`]: false when the ray certainly
/// misses (the edge functions have mixed signs, or all are zero). The
/// BVH's four-wide version (`crate::bvh`) computes the same operations lane
/// by lane and must stay in step with this one.
#[inline(always)]
pub(crate) fn edge_test_f32(v: &[[f32; 3]; 3], r: &RayPre) -> bool {
    let [v0, v1, v2] = *v;
    let (kx, ky, kz) = (r.kx, r.ky, r.kz);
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
        return false;
    }
    e0 + e1 + e2 != 0.0
}

/// The `f64` part of [`intersect_pre`] for a triangle that passed
/// [`edge_test_f32`] and is not degenerate (the caller checks both; the BVH
/// stores only non-degenerate triangles).
#[inline(always)]
pub(crate) fn intersect_candidate(v: &[[f32; 3]; 3], r: &RayPre, t_max: f32) -> Option<TriHit> {
    let [v0, v1, v2] = *v;
    let (kx, ky, kz) = (r.kx, r.ky, r.kz);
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
    // A hit certainly beyond `t_max` is rejected before the division and
    // the error bound: `|t_scaled| > |det| t_max (1 + 1e-6)` (two f64
    // roundings) makes `t = t_scaled / det` exceed `t_max` by a relative
    // 9.8e-7 or more, which survives the rounding to f32, so the final test
    // below would reject it too; the verdict is unchanged.
    if t_scaled.abs() > det.abs() * (f64::from(t_max) * (1.0 + 1e-6)) {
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
pub(crate) fn is_degenerate(tri: &Triangle) -> bool {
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

/// The unit roundoff of `f32` arithmetic, `2^-24`.
const U32: f64 = f32::EPSILON as f64 * 0.5;

/// A bound on how far [`offset_ray_origin`]`(p, p_err, n, w)` can move `p`
/// (Euclidean distance, any `w`): the offset `dot(|n|, p_err) * |n_i|` per
/// axis, its rounding, the rounding of `p + offset` and the one-ulp step
/// away from `p`, each bounded with room to spare. Infinite or NaN for
/// non-finite input.
#[inline]
fn offset_bound(p: Vec3, p_err: Vec3, n: Vec3) -> f64 {
    let na = n.as_dvec3().abs();
    let dist = na.dot(p_err.as_dvec3()) * (1.0 + 8.0 * U32);
    let off = dist * na.max_element() * (1.0 + 4.0 * U32);
    let per_axis = off + 4.0 * U32 * (p.as_dvec3().abs().max_element() + off) + 1e-44;
    3f64.sqrt() * per_axis * (1.0 + 1e-9)
}

/// The first ends of shadow rays toward [`Fan`]s: a set of surface points
/// (a cell's samples), with a ball that holds them and a bound on how far
/// their rays' offset origins lie from them.
#[derive(Clone, Debug, Default)]
pub struct FanOrigins {
    p: Vec<DVec3>,
    center: DVec3,
    /// Radius of the ball around `center` that holds every point.
    radius: f64,
    /// Bound on every point's ray-origin offset.
    r_o: f64,
    ok: bool,
}

impl FanOrigins {
    /// The origin data of the shadow rays [`Segment::between`] makes from
    /// `points` (index `i` of a [`Fan::ray`] is the `i`-th point).
    pub fn new<'p>(points: impl IntoIterator<Item = &'p SurfacePoint>) -> FanOrigins {
        let mut p = Vec::new();
        let mut r_o = 0.0f64;
        let mut ok = true;
        for x in points {
            ok &= x.p.is_finite() && x.p_err.is_finite() && x.ng.is_finite();
            r_o = r_o.max(offset_bound(x.p, x.p_err, x.ng));
            p.push(x.p.as_dvec3());
        }
        let center = p.first().copied().unwrap_or(DVec3::ZERO);
        let radius = p
            .iter()
            .map(|x| (*x - center).length())
            .fold(0.0f64, f64::max)
            * (1.0 + 1e-9);
        FanOrigins {
            p,
            center,
            radius,
            r_o,
            ok: ok && r_o.is_finite() && radius.is_finite(),
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.p.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.p.is_empty()
    }

    /// The bound on the distance between any of the points and the origin
    /// of a shadow ray leaving it (infinite for non-finite input).
    pub fn offset_bound(&self) -> f64 {
        if self.ok { self.r_o } else { f64::INFINITY }
    }
}

/// Shadow rays from a set of [`FanOrigins`] that all end at one point (the
/// *apex*, a VPL), for deciding most of their triangle tests without
/// building the rays.
///
/// Every ray [`Segment::between`]`(from, to_p, to_err, to_n)` from one of
/// the origins runs, up to its end offsets, along the line from the point to
/// the apex. Per triangle, [`Fan::triangle`] precomputes the planes through
/// the apex and each edge, and the triangle's plane; a ray then needs four
/// dot products ([`FanTriangle::blocks`]), and a verdict is returned only
/// where the exact test provably agrees (see there).
#[derive(Clone, Copy, Debug)]
pub struct Fan<'a> {
    origins: &'a FanOrigins,
    /// The apex, `to_p`, and a bound on its distance to the origins' centre.
    a: DVec3,
    a_c: f64,
    /// Bound on the distance from the apex to `o + d`, the line point the
    /// ray's (rounded) direction `d` reaches from its origin `o`: the end's
    /// offset and the rounding of `d`.
    rho_q: f64,
    /// Bound on the distance from a ray's point to the apex, and the square
    /// of the shortest distance admitted.
    d_hi: f64,
    d_lo2: f64,
    /// Bound on the coordinates' magnitude of the apex and the points.
    scale: f64,
    ok: bool,
}

/// A ray of a [`Fan`]: the vector from its point to the apex.
#[derive(Clone, Copy, Debug)]
pub struct FanRay {
    d: DVec3,
    /// `|d|^2`.
    l2: f64,
}

/// A triangle prepared for the rays of one [`Fan`].
#[derive(Clone, Copy, Debug)]
pub struct FanTriangle {
    /// Edge-plane normals `(v_k - apex) x (v_{k+1} - v_k)` and their bounds.
    n: [DVec3; 3],
    b: [f64; 3],
    /// Unit normal oriented so that the apex is on its negative side, and
    /// the apex's signed distance (`<= 0`).
    hm: DVec3,
    ga: f64,
    /// A ray's point is clearly beyond the plane when its signed distance
    /// exceeds `sx_lo`, clearly on the apex's side below `-sx_lo`, and the
    /// plane is crossed before the segment's end (`t < t_max`) when it is
    /// at most `sx_hi` and the ray's squared length at least `hit_l2`.
    sx_lo: f64,
    sx_hi: f64,
    hit_l2: f64,
    /// A zero-area (or non-finite) triangle: the exact test never hits.
    never: bool,
    /// Whether the apex lies clearly on one side of the plane (no plane
    /// verdict otherwise).
    a_clear: bool,
}

/// Bound factor of the `f32` edge functions' rounding: `40 * 2^-24 =
/// 2.4e-6` suffices (see [`FanTriangle::blocks`]); this is ten times that
/// (the rays it leaves undecided cost no measurable time).
const FAN_EDGE_K: f64 = 2.4e-5;

/// Plane margin relative to the coordinates' magnitude (the one of the
/// bake's side tests): far above any `f64` rounding of the plane values and
/// of the distance along the ray.
const FAN_PLANE_REL: f64 = 1e-5;

impl<'a> Fan<'a> {
    /// The rays from `origins` toward `to_p` (error bound `to_err`, normal
    /// `to_n`). Points too close to `to_p` get no [`FanRay`].
    pub fn new(origins: &'a FanOrigins, to_p: Vec3, to_err: Vec3, to_n: Vec3) -> Fan<'a> {
        let a = to_p.as_dvec3();
        let r_o = origins.r_o;
        let rho_v = offset_bound(to_p, to_err, to_n);
        let a_c = (a - origins.center).length() * (1.0 + 1e-9);
        let d_hi = (a_c + origins.radius) * (1.0 + 1e-9);
        // The direction d = fl(end - o) misses the true end by half an ulp
        // per axis.
        let rho_q = rho_v + 2.0 * U32 * (d_hi + r_o + rho_v);
        let scale = a.abs().max_element() + d_hi + r_o;
        // A ray must be longer than both offsets together, so that its
        // direction cannot be zero (nor the ray spawn fail).
        let d_lo = 2.0 * (r_o + rho_q) + 1e-30;
        let ok = origins.ok && to_p.is_finite() && rho_v.is_finite() && scale <= 1e15;
        Fan {
            origins,
            a,
            a_c,
            rho_q,
            d_hi,
            d_lo2: d_lo * d_lo,
            scale,
            ok,
        }
    }

    /// The ray from origin `i` to the apex, or `None` when it cannot be
    /// decided here (the point is too close to the apex, or the bounds are
    /// not valid). When it is `Some`, `Segment::between` for the same point
    /// and end is `Some` too.
    #[inline]
    pub fn ray(&self, i: usize) -> Option<FanRay> {
        let d = self.a - *self.origins.p.get(i)?;
        let l2 = d.length_squared();
        (self.ok && l2 >= self.d_lo2).then_some(FanRay { d, l2 })
    }

    /// `tri` prepared for this fan's rays; `None` when the bounds cannot be
    /// guaranteed (huge coordinates, or a fan without valid bounds).
    pub fn triangle(&self, tri: &Triangle) -> Option<FanTriangle> {
        self.prepare(&self.origins.triangle(tri))
    }

    /// [`Fan::triangle`] from the part that depends on the origins only.
    /// `None` also when `base` was made for other origins than this fan's.
    pub fn prepare(&self, base: &FanBase) -> Option<FanTriangle> {
        if !(self.ok && base.ok) || base.ball != (self.origins.center, self.origins.radius) {
            return None;
        }
        if base.never {
            return Some(FanTriangle {
                n: [DVec3::ZERO; 3],
                b: [0.0; 3],
                hm: DVec3::ZERO,
                ga: 0.0,
                sx_lo: 0.0,
                sx_hi: 0.0,
                hit_l2: 0.0,
                never: true,
                a_clear: false,
            });
        }
        let scale = base.scale.max(self.scale);
        if !(scale <= 1e15) {
            return None;
        }
        let (v, l) = (&base.v, &base.l);
        let (r_o, rho_q) = (self.origins.r_o, self.rho_q);
        let mu = FAN_PLANE_REL * scale;
        let g = base.m.dot(self.a - v[0]);
        let (hm, ga) = if g > 0.0 { (-base.m, -g) } else { (base.m, g) };
        let a_clear = ga < -(rho_q + mu);
        // Bounds on |d - (apex - point)| and on |d|.
        let dd = rho_q + r_o;
        let dmax = self.d_hi + dd;
        let mut n = [DVec3::ZERO; 3];
        let mut b = [0.0; 3];
        for k in 0..3 {
            let w = v[k] - self.a;
            // A bound on |w| without a square root.
            let lw = (base.lc[k] + self.a_c) * (1.0 + 1e-9);
            let (e, le) = (base.e[k], base.le[k]);
            n[k] = w.cross(e);
            b[k] = (le * (rho_q * dmax + lw * dd)
                + dmax * (FAN_EDGE_K * l[k] * l[(k + 1) % 3] + 1e-37)
                + 1e-14 * lw * le * dmax)
                * (1.0 + 1e-6);
        }
        // The crossing must come before t_max = 1 - SHADOW_EPSILON with room
        // for the f64 rounding of t. That t is the barycentric interpolation
        // of the vertices' depths |z'_k| <= sqrt(3) l_k / |d|, with weights
        // e_k / sum(e) whose relative error is below 2e-9 (the f64 edge
        // functions' error, about 6e-15 l_k l_{k+1}, against the margin
        // |E_k| >= 2.4e-5 l_k l_{k+1}): below 3.5e-9 lmax / |d|. Hits are
        // decided only for rays at least 2e-3 lmax long, where that is below
        // 1.75e-6, and t must stay below t_max - 4e-6.
        let lmax = l[0].max(l[1]).max(l[2]);
        let hit_len = dd + 2e-3 * lmax;
        let tau = f64::from(1.0 - SHADOW_EPSILON) - 4e-6;
        let kappa = (1.0 - tau) / tau * (1.0 + 1e-6);
        let sx_lo = r_o + mu;
        let sx_hi = (-ga - rho_q - mu) / kappa - r_o - mu;
        Some(FanTriangle {
            n,
            b,
            hm,
            ga,
            sx_lo,
            sx_hi,
            hit_l2: hit_len * hit_len,
            never: false,
            a_clear,
        })
    }
}

/// The part of a [`FanTriangle`] that depends on the triangle and the
/// [`FanOrigins`] only, made once for all the fans from those origins
/// ([`FanOrigins::triangle`]).
#[derive(Clone, Copy, Debug)]
pub struct FanBase {
    /// Vertices, edges `v_{k+1} - v_k` and their lengths.
    v: [DVec3; 3],
    e: [DVec3; 3],
    le: [f64; 3],
    /// Unit normal.
    m: DVec3,
    /// Bounds on the distance from each vertex to the origins' centre and
    /// to any ray origin.
    lc: [f64; 3],
    l: [f64; 3],
    /// Largest coordinate magnitude of the vertices.
    scale: f64,
    /// The origins' ball the bounds are for.
    ball: (DVec3, f64),
    never: bool,
    ok: bool,
}

impl FanOrigins {
    /// The part of `tri`'s preparation for fans from these origins that
    /// does not depend on the apex.
    pub fn triangle(&self, tri: &Triangle) -> FanBase {
        let v = tri
            .v
            .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
        let never = is_degenerate(tri);
        let e = [v[1] - v[0], v[2] - v[1], v[0] - v[2]];
        let nrm = (v[1] - v[0]).cross(v[2] - v[0]);
        // Bounds on |v_k - o|: the origins lie in the ball.
        let lc = v.map(|vk| (vk - self.center).length() * (1.0 + 1e-9));
        let l = lc.map(|x| (x + self.radius + self.r_o) * (1.0 + 1e-9));
        FanBase {
            v,
            lc,
            e,
            le: e.map(|x| x.length()),
            m: nrm / nrm.length(),
            l,
            scale: v[0].abs().max(v[1].abs()).max(v[2].abs()).max_element(),
            ball: (self.center, self.radius),
            never,
            ok: self.ok,
        }
    }
}

impl FanTriangle {
    /// The verdict of `Segment::between(from, ..).blocked_by(tri)` for the
    /// fan's ray from `from` where it is certain, else `None`.
    ///
    /// Why it is certain. Let `o` be the ray's origin, `d` its direction and
    /// `q = o + d`; `|o - x| <= r_o` and `|q - apex| <= rho_q`. The
    /// watertight test's edge function for the edge `v_k v_{k+1}` is, in
    /// exact arithmetic, `E_k = det[v_k - q, v_{k+1} - v_k, d] / d_z` (the
    /// shear has determinant one; `d_z` is the dominant component), and its
    /// `f32` evaluation differs from it by at most
    /// `40 u |v_k - o| |v_{k+1} - o|` with `u = 2^-24`: with
    /// `M = |v_x - o_x| + |v_z - o_z| <= sqrt(2) |v - o|`, each sheared
    /// coordinate is off by `gamma(4) M`, and the products and the
    /// difference add `gamma(2)`, so the error is below
    /// `10 u (M_1x M_2y + M_1y M_2x)`. Here `F_k = n_k . (apex - x)` with
    /// `n_k = (v_k - apex) x (v_{k+1} - v_k)` differs from `E_k d_z` by at
    /// most `|e_k| (rho_q |d| + |v_k - apex| |d - (apex - x)|)`; `b_k` adds
    /// both bounds (and the `f64` rounding of `F_k`). So `F_k > b_k` for all
    /// `k` (or `< -b_k` for all) makes the `f32` edge test pass, and the
    /// `f64` one too, whose rounding is `2^29` times smaller; one
    /// `F_k > b_k` with another `F_j < -b_j` makes it fail.
    ///
    /// The plane: the point `x` and the apex lie clearly (by the offsets
    /// plus `1e-5` of the coordinates' magnitude) on opposite sides, so the
    /// line crosses the plane between `o` and `q`, far from `o` compared to
    /// the `f64` error bound of `t` of the `t > 0` test, and (`sx_hi`) at
    /// `t <= t_max - 4e-6`, which is more than the `f64` error of `t`
    /// below `t_max`; with the edge test passed, the hit is reported. Both
    /// clearly on the same side: the segment cannot cross the plane and no
    /// hit is reported. Zero-area triangles never hit.
    #[inline]
    pub fn blocks(&self, r: &FanRay) -> Option<bool> {
        match self.code(r.d.x, r.d.y, r.d.z, r.l2) {
            FAN_MISS => Some(false),
            FAN_HIT => Some(true),
            _ => None,
        }
    }

    /// The verdict code for the ray `d = apex - x` with `l2 = |d|^2`.
    #[inline(always)]
    fn code(&self, dx: f64, dy: f64, dz: f64, l2: f64) -> u8 {
        let [n0, n1, n2] = self.n;
        let [b0, b1, b2] = self.b;
        let f0 = n0.x * dx + n0.y * dy + n0.z * dz;
        let f1 = n1.x * dx + n1.y * dy + n1.z * dz;
        let f2 = n2.x * dx + n2.y * dy + n2.z * dz;
        let (p0, p1, p2) = (f0 > b0, f1 > b1, f2 > b2);
        let (m0, m1, m2) = (f0 < -b0, f1 < -b1, f2 < -b2);
        // The point's signed distance: g(x) = g(apex) - m . (apex - x).
        let sx = self.ga - (self.hm.x * dx + self.hm.y * dy + self.hm.z * dz);
        let miss =
            self.never | ((p0 | p1 | p2) & (m0 | m1 | m2)) | (self.a_clear & (sx < -self.sx_lo));
        let inside = (p0 & p1 & p2) | (m0 & m1 & m2);
        let hit =
            self.a_clear & inside & (sx > self.sx_lo) & (sx <= self.sx_hi) & (l2 >= self.hit_l2);
        // A miss is never a hit: a miss has mixed edge signs (so it is not
        // inside), or sx < -sx_lo <= sx_lo; a zero-area triangle has
        // a_clear false.
        FAN_UNKNOWN - 2 * u8::from(miss) - u8::from(hit)
    }
}

/// Verdict codes of [`FanTriangle::blocks`]: no hit, a hit, undecided.
const FAN_MISS: u8 = 0;
const FAN_HIT: u8 = 1;
const FAN_UNKNOWN: u8 = 2;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::Rng;

    fn tri(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Triangle {
        Triangle { v: [a, b, c] }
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
        let mut rng = Rng::new(7, 0, 0);
        for _ in 0..2000 {
            let c = [
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
                rng.next_f32() * 0.1,
            ];
            let n = 5 + (rng.next_u64() % 4) as usize;
            let ring: Vec<[f32; 3]> = (0..n)
                .map(|i| {
                    let a = i as f32 / n as f32 * std::f32::consts::TAU + rng.next_f32() * 0.3;
                    [c[0] + a.cos(), c[1] + a.sin(), rng.next_f32() * 0.2]
                })
                .collect();
            let tris: Vec<Triangle> = (0..n).map(|i| tri(c, ring[i], ring[(i + 1) % n])).collect();
            let o = Vec3::new(
                rng.next_f32() * 4.0 - 2.0,
                rng.next_f32() * 4.0 - 2.0,
                3.0 + rng.next_f32(),
            );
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
        let mut rng = Rng::new(3, 0, 0);
        for _ in 0..10000 {
            let s = 10f32.powi((rng.next_u64() % 10) as i32 - 5);
            let off = 10f32.powi((rng.next_u64() % 6) as i32);
            let v: [[f32; 3]; 3] =
                std::array::from_fn(|_| std::array::from_fn(|_| (rng.next_f32() - 0.5) * s + off));
            let t = Triangle { v };
            let (u, w) = (rng.next_f32(), rng.next_f32());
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
        let mut rng = Rng::new(11, 0, 0);
        for _ in 0..10000 {
            let scale = 10f32.powi((rng.next_u64() % 12) as i32 - 6);
            let off = Vec3::splat(10f32.powi((rng.next_u64() % 6) as i32));
            let v: [[f32; 3]; 3] = std::array::from_fn(|_| {
                (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * scale + off).to_array()
            });
            let t = Triangle { v };
            let sp = SurfacePoint::from_barycentric(&t, 0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0);
            if sp.ng == Vec3::ZERO {
                continue;
            }
            let w = if rng.next_f32() < 0.5 { sp.ng } else { -sp.ng };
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

    /// A random unit vector.
    fn unit(rng: &mut Rng) -> Vec3 {
        loop {
            let v = Vec3::new(
                rng.next_f32() * 2.0 - 1.0,
                rng.next_f32() * 2.0 - 1.0,
                rng.next_f32() * 2.0 - 1.0,
            );
            if v.length_squared() > 0.05 && v.length_squared() <= 1.0 {
                return v.normalize();
            }
        }
    }

    /// A point on a random small triangle around `c` (so that it carries
    /// the error bound and normal of a real surface point).
    fn surface_point(rng: &mut Rng, c: Vec3, size: f32) -> SurfacePoint {
        let e1 = unit(rng) * size;
        let e2 = unit(rng) * size;
        let t = Triangle {
            v: [
                (c - e1 - e2).to_array(),
                (c + e1).to_array(),
                (c + e2).to_array(),
            ],
        };
        let (u, w) = (rng.next_f32(), rng.next_f32());
        let (b1, b2) = if u + w > 1.0 {
            (1.0 - u, 1.0 - w)
        } else {
            (u, w)
        };
        SurfacePoint::from_barycentric(&t, 0, 1.0 - b1 - b2, b1, b2)
    }

    /// Checks every decided verdict of the fan against the exact test and
    /// returns (decided, total).
    fn check_fan(origins: &[SurfacePoint], apex: &SurfacePoint, tris: &[Triangle]) -> (u64, u64) {
        let fo = FanOrigins::new(origins);
        let fan = Fan::new(&fo, apex.p, apex.p_err, apex.ng);
        let (mut decided, mut total) = (0, 0);
        for t in tris {
            let Some(ft) = fan.triangle(t) else {
                continue;
            };
            for (i, o) in origins.iter().enumerate() {
                let Some(r) = fan.ray(i) else {
                    continue;
                };
                let seg = Segment::between(o, apex.p, apex.p_err, apex.ng)
                    .expect("a fan ray's segment exists");
                total += 1;
                if let Some(v) = ft.blocks(&r) {
                    decided += 1;
                    assert_eq!(
                        v,
                        seg.blocked_by(t),
                        "fan verdict differs: {t:?} from {:?} to {:?}",
                        o.p,
                        apex.p
                    );
                }
            }
        }
        (decided, total)
    }

    #[test]
    fn fan_verdicts_agree_with_the_exact_test_on_random_rays() {
        let mut rng = Rng::new(21, 0, 0);
        let (mut decided, mut total) = (0, 0);
        for _ in 0..400 {
            let s = 10f32.powi((rng.next_u64() % 7) as i32 - 3);
            let off = Vec3::splat(10f32.powi((rng.next_u64() % 5) as i32) * (rng.next_f32() - 0.5));
            let ac = off + unit(&mut rng) * s;
            let apex = surface_point(&mut rng, ac, s * 0.1);
            let cell = off + unit(&mut rng) * s;
            let origins: Vec<SurfacePoint> = (0..24)
                .map(|_| {
                    let c = cell + unit(&mut rng) * s * 0.1 * rng.next_f32();
                    surface_point(&mut rng, c, s * 0.05)
                })
                .collect();
            let tris: Vec<Triangle> = (0..40)
                .map(|_| {
                    // Between the cell and the apex, of random size.
                    let c = cell.lerp(apex.p, rng.next_f32())
                        + unit(&mut rng) * s * 0.2 * rng.next_f32();
                    let r = s * 0.5 * rng.next_f32();
                    Triangle {
                        v: [
                            (c + unit(&mut rng) * r).to_array(),
                            (c + unit(&mut rng) * r).to_array(),
                            (c + unit(&mut rng) * r).to_array(),
                        ],
                    }
                })
                .collect();
            let (d, t) = check_fan(&origins, &apex, &tris);
            // Where the geometry is not much smaller than its coordinates,
            // nearly every test is decided.
            if s >= 1e-2 * off.x.abs() {
                decided += d;
                total += t;
            }
        }
        assert!(total > 100_000, "{total} rays tested");
        assert!(
            decided as f64 > 0.98 * total as f64,
            "{decided} of {total} decided"
        );
    }

    #[test]
    fn fan_verdicts_agree_with_the_exact_test_near_edges_planes_and_ends() {
        let mut rng = Rng::new(5, 0, 0);
        let (mut decided, mut total) = (0, 0);
        for trial in 0..4000 {
            let s = 10f32.powi((rng.next_u64() % 5) as i32 - 2);
            let off = Vec3::splat(10f32.powi((rng.next_u64() % 4) as i32) * (rng.next_f32() - 0.5));
            // Every other trial with exact points (no error bound, so no
            // offsets): then only the margins for rounding separate the
            // verdicts from the exact test's.
            let exact = |mut p: SurfacePoint| {
                if trial % 2 == 1 {
                    p.p_err = Vec3::ZERO;
                }
                p
            };
            let ac = off + unit(&mut rng) * s;
            let apex = exact(surface_point(&mut rng, ac, s * 0.1));
            let cell = off + unit(&mut rng) * s;
            let origins: Vec<SurfacePoint> = (0..8)
                .map(|_| {
                    let c = cell + unit(&mut rng) * s * 0.05 * rng.next_f32();
                    exact(surface_point(&mut rng, c, s * 0.05))
                })
                .collect();
            let mut tris = Vec::new();
            for o in &origins {
                let (x, a) = (o.p, apex.p);
                let len = (a - x).length();
                let side = unit(&mut rng).cross(a - x).normalize_or_zero();
                let side2 = side.cross(a - x).normalize_or_zero();
                let eps = len * 10f32.powi(-((rng.next_u64() % 12) as i32));
                let sgn = if rng.next_f32() < 0.5 { -1.0 } else { 1.0 };
                // An edge passing at eps from the line, a vertex at eps from
                // it, and shared edges through a point of the line.
                let lam = rng.next_f32();
                let p = x.lerp(a, lam);
                let big = len * (0.01 + rng.next_f32());
                let q = p + side * eps * sgn;
                tris.push(Triangle {
                    v: [
                        (q - side2 * big).to_array(),
                        (q + side2 * big).to_array(),
                        (q + side * big + (a - x) * 0.1 * rng.next_f32()).to_array(),
                    ],
                });
                tris.push(Triangle {
                    v: [
                        q.to_array(),
                        (q + side * big + side2 * big).to_array(),
                        (q + side * big - side2 * big).to_array(),
                    ],
                });
                tris.push(Triangle {
                    v: [
                        p.to_array(),
                        (p + side * big).to_array(),
                        (p + side2 * big).to_array(),
                    ],
                });
                tris.push(Triangle {
                    v: [
                        p.to_array(),
                        (p + side2 * big).to_array(),
                        (p - side * big).to_array(),
                    ],
                });
                // A plane through (or eps from) either end, and a crossing
                // near the segment's end (t_max = 1 - 1e-4).
                for end in [
                    x,
                    a,
                    x.lerp(a, 1.0 - 1e-4),
                    x.lerp(a, 1.0 - 1e-4 * rng.next_f32()),
                ] {
                    let c = end + (a - x).normalize() * eps * sgn;
                    tris.push(Triangle {
                        v: [
                            (c + side * big * 3.0).to_array(),
                            (c - side * big + side2 * big * 2.0).to_array(),
                            (c - side * big - side2 * big * 2.0).to_array(),
                        ],
                    });
                }
            }
            // Degenerate ones never hit.
            let p = cell.lerp(apex.p, 0.5);
            tris.push(Triangle {
                v: [
                    p.to_array(),
                    (p + Vec3::X).to_array(),
                    (p + 2.0 * Vec3::X).to_array(),
                ],
            });
            let (d, t) = check_fan(&origins, &apex, &tris);
            decided += d;
            total += t;
        }
        assert!(total > 50_000, "{total} rays tested");
        assert!(decided > total / 2, "{decided} of {total} decided");
    }

    #[test]
    fn fan_rays_outside_the_bounds_are_refused() {
        let mut rng = Rng::new(9, 0, 0);
        let apex = surface_point(&mut rng, Vec3::new(1.0, 2.0, 3.0), 0.1);
        let o = surface_point(&mut rng, Vec3::new(-1.0, 0.0, 0.5), 0.1);
        let fo = FanOrigins::new([&o, &apex]);
        assert_eq!(fo.len(), 2);
        assert!(fo.offset_bound() > 0.0 && fo.offset_bound() < 1e-5);
        let fan = Fan::new(&fo, apex.p, apex.p_err, apex.ng);
        assert!(fan.ray(0).is_some());
        // The point at the apex, and one that does not exist: no ray.
        assert!(fan.ray(1).is_none());
        assert!(fan.ray(2).is_none());
        // Non-finite input: no rays, no triangles.
        let bad = SurfacePoint {
            p: Vec3::new(f32::NAN, 0.0, 0.0),
            ..o
        };
        let fb = FanOrigins::new([&o, &bad]);
        assert_eq!(fb.offset_bound(), f64::INFINITY);
        assert!(Fan::new(&fb, apex.p, apex.p_err, apex.ng).ray(0).is_none());
        let t = tri([0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        assert!(
            Fan::new(&fb, apex.p, apex.p_err, apex.ng)
                .triangle(&t)
                .is_none()
        );
        let inf = Vec3::splat(f32::INFINITY);
        assert!(
            Fan::new(&fo, inf, apex.p_err, apex.ng)
                .triangle(&t)
                .is_none()
        );
        assert!(FanOrigins::new([]).is_empty());
    }
}
