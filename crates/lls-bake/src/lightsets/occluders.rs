//! What a cell knows of the triangles that may block its shadow rays: the
//! occluder cache (its last few occluders, tried first ray by ray and, as
//! ball-to-ball [`Blocker`]s, for whole VPLs and clusters), and the cheap
//! side tests that skip a shaft candidate without a triangle test.
//!
//! None of it changes a verdict: a cached occluder that crosses a ray blocks
//! it (by the watertight test itself, or by a fan test that answers only
//! where that one provably agrees), and the side and ball tests are
//! conservative with margins far above the rounding of the ray tests.

use super::patches::Patch;
use glam::{DVec3, Vec3};
use lls_core::ray::{Fan, FanBase, FanOrigins, FanRay, FanTriangle, SHADOW_EPSILON, Segment};
use lls_core::records::Triangle;

/// Size of the per-cell occluder cache.
pub(super) const OCCLUDER_CACHE: usize = 8;

/// Occluders tried ray by ray (the first few of the cache).
pub(super) const RAY_CACHE: usize = 4;

/// Are all three vertices of `tri` behind or on the plane through `p` with
/// normal `n`? (Computed in f64: the products of f32 inputs are exact.)
#[inline]
pub(super) fn behind_or_on(tri: &Triangle, p: Vec3, n: Vec3) -> bool {
    tri.v.iter().all(|v| {
        let d = (f64::from(v[0]) - f64::from(p.x)) * f64::from(n.x)
            + (f64::from(v[1]) - f64::from(p.y)) * f64::from(n.y)
            + (f64::from(v[2]) - f64::from(p.z)) * f64::from(n.z);
        d <= 0.0
    })
}

/// The triangle's vertices in f64.
#[inline]
fn vertices(t: &Triangle) -> [DVec3; 3] {
    t.v.map(|p| DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
}

/// A candidate occluder's plane, for a cheap conservative side test.
pub(super) struct Plane {
    /// The triangle's index.
    pub tri: u32,
    /// The (unnormalised) normal `(v1 - v0) x (v2 - v0)`.
    normal: DVec3,
    /// `normal . v0`: the plane is `normal . x = offset`.
    offset: f64,
    /// 1e-5 times the normal's length.
    margin: f64,
    /// Largest coordinate magnitude of the triangle.
    scale: f64,
}

impl Plane {
    /// The plane of triangle `tri` (`t`).
    pub fn of(tri: u32, t: &Triangle) -> Plane {
        let v = vertices(t);
        let normal = (v[1] - v[0]).cross(v[2] - v[0]);
        let scale = v[0].abs().max(v[1].abs()).max(v[2].abs()).max_element();
        Plane {
            tri,
            normal,
            offset: normal.dot(v[0]),
            margin: 1e-5 * normal.length(),
            scale,
        }
    }

    /// Are `a` and `b` both clearly on the same side of the plane? "Clearly"
    /// is 1e-5 of the coordinates' magnitude (`scale` bounds those of `a`
    /// and `b`): far above the offsets that turn the points into a ray's
    /// ends (a few ulps) and the rounding of these products.
    #[inline]
    pub fn one_side(&self, a: DVec3, b: DVec3, scale: f64) -> bool {
        let m = self.margin * self.scale.max(scale).max(f64::MIN_POSITIVE);
        let sa = self.normal.dot(a) - self.offset;
        let sb = self.normal.dot(b) - self.offset;
        (sa > m && sb > m) || (sa < -m && sb < -m)
    }

    /// Are the balls `a` and `b` both clearly on the same side of the plane
    /// ([`Plane::one_side`] for every pair of their points)?
    #[inline]
    pub fn balls_one_side(&self, a: &Ball, b: &Ball, scale: f64) -> bool {
        let len = self.normal.length();
        let m = self.margin * self.scale.max(scale).max(f64::MIN_POSITIVE);
        let sa = self.normal.dot(a.center) - self.offset;
        let sb = self.normal.dot(b.center) - self.offset;
        let (ra, rb) = (len * a.radius + m, len * b.radius + m);
        (sa > ra && sb > rb) || (sa < -ra && sb < -rb)
    }
}

/// A ball: every point within `radius` of `center`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Ball {
    /// The centre.
    pub center: DVec3,
    /// The radius.
    pub radius: f64,
}

/// A cached occluder with its plane and edges, for the ball-to-ball test,
/// and the planar patch it is part of, if any.
#[derive(Clone, Copy, Debug)]
pub(super) struct Blocker<'a> {
    /// The triangle's index.
    tri: u32,
    /// Unit normal of the plane.
    normal: DVec3,
    /// `normal . v0`: the plane is `normal . x = offset`.
    offset: f64,
    /// Signed distance of the centre of the cell's ball to the plane.
    cell_dist: f64,
    /// Inward unit normals of the edges, in the plane.
    edge_normals: [DVec3; 3],
    /// The edges' offsets: edge `i` is `edge_normals[i] . x = edge_offsets[i]`.
    edge_offsets: [f64; 3],
    /// Largest coordinate magnitude of the vertices.
    scale: f64,
    /// The plane and the edges are well defined (a triangle of positive,
    /// finite area); a degenerate triangle never blocks balls.
    valid: bool,
    /// The triangle prepared for the cell's fans.
    fan_base: FanBase,
    /// The triangle prepared for the rays of pair `fan_pair` (0: none yet).
    fan_tri: Option<FanTriangle>,
    fan_pair: u64,
    /// The triangle's planar patch, and the centre of the cell's ball's
    /// signed distance to its plane.
    patch: Option<(&'a Patch, f64)>,
}

impl<'a> Blocker<'a> {
    /// The occluder `tri` (triangle `t`, in `patch`) of the cell whose
    /// shadow rays start in `cell_ball`, from `origins`.
    pub fn new(
        tri: u32,
        t: &Triangle,
        patch: Option<&'a Patch>,
        cell_ball: &Ball,
        origins: &FanOrigins,
    ) -> Blocker<'a> {
        let v = vertices(t);
        let n = (v[1] - v[0]).cross(v[2] - v[0]);
        let len = n.length();
        let normal = n / len;
        let mut edge_normals = [DVec3::ZERO; 3];
        let mut edge_offsets = [0.0; 3];
        let mut valid = len > 0.0 && len.is_finite();
        for i in 0..3 {
            let e = v[(i + 1) % 3] - v[i];
            let g = normal.cross(e);
            let gl = g.length();
            valid &= gl > 0.0;
            edge_normals[i] = g / gl;
            edge_offsets[i] = edge_normals[i].dot(v[i]);
        }
        let offset = normal.dot(v[0]);
        Blocker {
            tri,
            normal,
            offset,
            cell_dist: normal.dot(cell_ball.center) - offset,
            edge_normals,
            edge_offsets,
            scale: v[0].abs().max(v[1].abs()).max(v[2].abs()).max_element(),
            valid,
            fan_base: origins.triangle(t),
            fan_tri: None,
            fan_pair: 0,
            patch: patch.map(|p| (p, p.dist(cell_ball.center))),
        }
    }

    /// Does the triangle cross every shadow segment from a point of `a` to a
    /// point of `b` (which stops `SHADOW_EPSILON` of its length short of
    /// `b`)? Conservative: the two balls lie strictly on opposite sides of
    /// the plane, and the region where such segments can cross it lies
    /// inside the triangle: a segment from `a.center + u` to `b.center + w`
    /// crossing at ratio `l` does so within `(1-l)|u| + l|w|` of the centre
    /// line's point at `l`, and `l` is bounded by the balls' distances to
    /// the plane. Every margin is 1e-5 of the coordinates' magnitude (far
    /// above the rounding of the ray tests). Where the triangle is part of
    /// a planar patch, the whole patch's test
    /// ([`super::patches::Patch::blocks_balls`]) stands in for it. `a` must
    /// be the cell's ball the occluder was made for.
    #[inline]
    pub fn blocks_balls(&self, a: &Ball, b: &Ball, scale: f64) -> bool {
        match self.patch {
            Some((p, fa)) => p.blocks_balls(fa, a, b, scale),
            None => self.blocks_balls_at(self.cell_dist, a, b, scale),
        }
    }

    /// [`Blocker::blocks_balls`] for any ball `a` (not only the cell's).
    #[inline]
    pub fn blocks_from(&self, a: &Ball, b: &Ball, scale: f64) -> bool {
        match self.patch {
            Some((p, _)) => p.blocks_balls(p.dist(a.center), a, b, scale),
            None => self.blocks_balls_at(self.normal.dot(a.center) - self.offset, a, b, scale),
        }
    }

    /// [`Blocker::blocks_balls`] with `a`'s signed distance to the plane.
    #[inline]
    fn blocks_balls_at(&self, fa: f64, a: &Ball, b: &Ball, scale: f64) -> bool {
        if !self.valid {
            return false;
        }
        let eps = 1e-5 * self.scale.max(scale).max(f64::MIN_POSITIVE);
        let fb = self.normal.dot(b.center) - self.offset;
        // Orient so that `a` is on the positive side.
        let (fa, fb) = if fa > 0.0 { (fa, -fb) } else { (-fa, fb) };
        // Now both fa and fb must be positive: a above, b below.
        let (ra, rb) = (a.radius + eps, b.radius + eps);
        if !(fa > ra && fb > rb) {
            return false;
        }
        self.covers(a, b, fa, fb, ra, rb, eps)
    }

    /// The rest of [`Blocker::blocks_balls`], for balls on opposite sides
    /// (most occluders fail before, cheaply, so this is kept out of line).
    #[inline(never)]
    #[allow(
        clippy::too_many_arguments,
        reason = "the values blocks_balls already computed"
    )]
    fn covers(&self, a: &Ball, b: &Ball, fa: f64, fb: f64, ra: f64, rb: f64, eps: f64) -> bool {
        // Crossing ratio along a -> b for x in a, y in b: fx / (fx + fy).
        let lmin = (fa - ra) / ((fa - ra) + (fb + rb));
        let lmax = (fa + ra) / ((fa + ra) + (fb - rb));
        // A shadow ray stops short of its VPL by SHADOW_EPSILON of its
        // length: every crossing must come before that, with the room the
        // fans leave for rounding.
        if !(lmax < f64::from(1.0 - SHADOW_EPSILON) - 4e-6) {
            return false;
        }
        for l in [lmin, lmax] {
            // Segments with crossing ratio l cross within (1-l) r_a + l r_b
            // of the centre line's point at l; the region is the hull of
            // the two extreme discs, and the triangle is convex.
            let r = (1.0 - l) * a.radius + l * b.radius + eps;
            let q = a.center + (b.center - a.center) * l;
            let q = q - self.normal * (self.normal.dot(q) - self.offset);
            for i in 0..3 {
                if !(self.edge_normals[i].dot(q) - self.edge_offsets[i] >= r) {
                    return false;
                }
            }
        }
        true
    }
}

/// The last few triangles that blocked a ray of one cell, most recent
/// first. Which triangles it holds changes only how fast a verdict is found,
/// never the verdict: a triangle that crosses a ray blocks it.
#[derive(Default)]
pub(super) struct OccluderCache<'a> {
    /// The occluders, in no particular order (they stay in place).
    slots: Vec<Blocker<'a>>,
    /// Indices into `slots`, most recent first.
    order: Vec<u8>,
}

impl<'a> OccluderCache<'a> {
    /// Is the cache empty?
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// How many occluders a ray is tested against (at most [`RAY_CACHE`]).
    pub fn len(&self) -> usize {
        self.order.len().min(RAY_CACHE)
    }

    /// The `i`-th most recent occluder.
    #[inline]
    fn item(&mut self, i: usize) -> &mut Blocker<'a> {
        &mut self.slots[usize::from(self.order[i])]
    }

    /// Makes the `i`-th most recent occluder the most recent.
    #[inline]
    fn bump(&mut self, i: usize) {
        // `rotate_right` on a few bytes, without its call and memmove.
        let x = self.order[i];
        for j in (0..i).rev() {
            self.order[j + 1] = self.order[j];
        }
        self.order[0] = x;
    }

    /// Does one of the first [`RAY_CACHE`] occluders block `seg`?
    pub fn blocks(&mut self, seg: &Segment, tris: &[Triangle]) -> bool {
        for i in 0..self.len() {
            let t = self.item(i).tri;
            if tris.get(t as usize).is_some_and(|tri| seg.blocked_by(tri)) {
                self.bump(i);
                return true;
            }
        }
        false
    }

    /// [`OccluderCache::blocks`] for a ray of the fan of pair `pair` (a
    /// number no other pair of the cell uses): the same verdicts, in the
    /// same order, with the same reordering, decided by the fan's test
    /// where it is certain and by the exact test on `seg()` elsewhere.
    pub fn blocks_fan(
        &mut self,
        ray: &FanRay,
        fan: &Fan,
        pair: u64,
        tris: &[Triangle],
        seg: &mut dyn FnMut() -> Option<Segment>,
    ) -> bool {
        for i in 0..self.len() {
            let b = self.item(i);
            let Some(tri) = tris.get(b.tri as usize) else {
                continue;
            };
            if b.fan_pair != pair {
                b.fan_tri = fan.prepare(&b.fan_base);
                b.fan_pair = pair;
            }
            let hit = match b.fan_tri.as_ref().and_then(|f| f.blocks(ray)) {
                Some(hit) => hit,
                None => seg().is_some_and(|sg| sg.blocked_by(tri)),
            };
            if hit {
                self.bump(i);
                return true;
            }
        }
        false
    }

    /// Does one occluder block every segment from `a` to `b`?
    pub fn blocks_balls(&mut self, a: &Ball, b: &Ball, scale: f64) -> bool {
        for i in 0..self.order.len() {
            if self.item(i).blocks_balls(a, b, scale) {
                self.bump(i);
                return true;
            }
        }
        false
    }

    /// Does, for every ball of `from`, one occluder block every segment
    /// from it to `b` (different occluders for different balls allowed)?
    /// A group behind a wall split into several triangles is blocked so,
    /// though no one triangle covers the whole cell.
    pub fn blocks_from_each(&self, from: &[Ball], b: &Ball, scale: f64) -> bool {
        !self.order.is_empty()
            && from.iter().all(|a| {
                self.order
                    .iter()
                    .any(|&k| self.slots[usize::from(k)].blocks_from(a, b, scale))
            })
    }

    /// Makes `t` (triangle `tri`, in `patch`) the most recent occluder of
    /// the cell whose rays start in `cell_ball`, from `origins`.
    pub fn insert(
        &mut self,
        t: u32,
        tri: &Triangle,
        patch: Option<&'a Patch>,
        cell_ball: &Ball,
        origins: &FanOrigins,
    ) {
        if let Some(i) =
            (0..self.order.len()).position(|i| self.slots[usize::from(self.order[i])].tri == t)
        {
            self.bump(i);
            return;
        }
        let b = Blocker::new(t, tri, patch, cell_ball, origins);
        // When full, the least recent one makes room.
        let slot = match self.order.pop_if(|_| self.slots.len() == OCCLUDER_CACHE) {
            Some(slot) => {
                self.slots[usize::from(slot)] = b;
                slot
            }
            None => {
                self.slots.push(b);
                (self.slots.len() - 1) as u8
            }
        };
        self.order.insert(0, slot);
    }

    /// The occluders' triangles, most recent first.
    #[cfg(test)]
    fn recent(&self) -> Vec<u32> {
        self.order
            .iter()
            .map(|&s| self.slots[usize::from(s)].tri)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lightsets::testing::{in_ball, point, rng, scale, uniform};
    use lls_core::ray::{SurfacePoint, intersect_triangle};

    fn tri(v: [Vec3; 3]) -> Triangle {
        Triangle {
            v: v.map(|p| p.to_array()),
        }
    }

    fn surface_point(p: Vec3, n: Vec3) -> SurfacePoint {
        SurfacePoint {
            p,
            p_err: Vec3::ZERO,
            ng: n,
            triangle: 0,
        }
    }

    fn blocks(t: &Triangle, a: &Ball, b: &Ball) -> bool {
        let origins = FanOrigins::new(&[]);
        Blocker::new(0, t, None, a, &origins).blocks_balls(a, b, scale(a, b))
    }

    #[test]
    fn a_ball_blocker_crosses_every_segment_between_the_balls() {
        let mut r = rng(10);
        let mut said_blocks = 0;
        for case in 0..20_000 {
            let s = 10f32.powi((r.next_u64() % 5) as i32 - 2);
            let t = tri([point(&mut r, s), point(&mut r, s), point(&mut r, s)]);
            // Balls on both sides of the plane, near the triangle: about
            // half the cases are blocked.
            let v = t.v.map(Vec3::from);
            let n = (v[1] - v[0]).cross(v[2] - v[0]).normalize();
            let centroid = (v[0] + v[1] + v[2]) / 3.0;
            let mut ball = |side: f32| Ball {
                center: (centroid
                    + n * (side * uniform(&mut r, 0.0, 2.0 * s))
                    + point(&mut r, 0.3 * s))
                .as_dvec3(),
                radius: f64::from(uniform(&mut r, 0.0, 0.3 * s)),
            };
            let (a, b) = (ball(1.0), ball(-1.0));
            let (a, b) = if r.next_f32() < 0.5 { (a, b) } else { (b, a) };
            if !blocks(&t, &a, &b) {
                continue;
            }
            said_blocks += 1;
            for _ in 0..64 {
                let (x, y) = (in_ball(&mut r, &a), in_ball(&mut r, &b));
                // The shadow ray's own extent: it stops short of the VPL.
                let t_max = 1.0 - SHADOW_EPSILON;
                let hit = intersect_triangle(&t, x, y - x, t_max).filter(|h| h.t < t_max);
                assert!(
                    hit.is_some(),
                    "case {case}: {t:?} misses {x} -> {y} ({a:?}, {b:?})"
                );
            }
        }
        assert!(said_blocks > 2000, "only {said_blocks} cases blocked");
    }

    #[test]
    fn a_ball_blocker_says_blocks_in_clear_cases_only() {
        // A big triangle in the plane z = 0 around the origin.
        let t = tri([
            Vec3::new(-10.0, -10.0, 0.0),
            Vec3::new(10.0, -10.0, 0.0),
            Vec3::new(0.0, 10.0, 0.0),
        ]);
        let ball = |x: f64, y: f64, z: f64, radius: f64| Ball {
            center: DVec3::new(x, y, z),
            radius,
        };
        // Small balls on the axis, on either side, either way round.
        assert!(blocks(
            &t,
            &ball(0.0, 0.0, 1.0, 0.1),
            &ball(0.0, 0.0, -1.0, 0.1)
        ));
        assert!(blocks(
            &t,
            &ball(0.0, 0.0, -1.0, 0.1),
            &ball(0.0, 0.0, 1.0, 0.1)
        ));
        assert!(blocks(
            &t,
            &ball(1.0, 2.0, -5.0, 0.0),
            &ball(-3.0, 0.0, 3.0, 1.0)
        ));
        // The same side; a ball touching the plane; a segment that can pass
        // an edge; beside the triangle.
        assert!(!blocks(
            &t,
            &ball(0.0, 0.0, 1.0, 0.1),
            &ball(0.0, 0.0, 2.0, 0.1)
        ));
        assert!(!blocks(
            &t,
            &ball(0.0, 0.0, 1.0, 1.0),
            &ball(0.0, 0.0, -1.0, 0.1)
        ));
        assert!(!blocks(
            &t,
            &ball(0.0, -9.0, 1.0, 1.5),
            &ball(0.0, -9.0, -1.0, 0.1)
        ));
        assert!(!blocks(
            &t,
            &ball(30.0, 0.0, 1.0, 0.1),
            &ball(30.0, 0.0, -1.0, 0.1)
        ));
        // An occluder just in front of the VPL, closer than the part of the
        // shadow ray left out at its end (SHADOW_EPSILON of its length):
        // the rays stop before it, so it blocks none of them.
        let far = ball(0.0, 0.0, -1000.0, 0.1);
        let vpl = ball(0.0, 0.0, 0.05, 0.0);
        assert!(!blocks(&t, &far, &vpl));
        assert!(
            intersect_triangle(
                &t,
                Vec3::new(0.0, 0.0, -1000.0),
                Vec3::new(0.0, 0.0, 1000.05),
                1.0 - SHADOW_EPSILON
            )
            .is_none(),
            "the ray does stop short of the triangle"
        );
        // Just beyond that part it blocks again.
        assert!(blocks(&t, &far, &ball(0.0, 0.0, 0.5, 0.0)));
        // A degenerate triangle blocks nothing.
        let flat = tri([Vec3::ZERO, Vec3::X, Vec3::X * 2.0]);
        assert!(!blocks(
            &flat,
            &ball(0.5, 0.0, 1.0, 0.0),
            &ball(0.5, 0.0, -1.0, 0.0)
        ));
    }

    #[test]
    fn a_plane_side_test_never_separates_a_crossing_segment() {
        let mut r = rng(11);
        let mut separated = 0;
        for case in 0..20_000 {
            let t = tri([point(&mut r, 1.0), point(&mut r, 1.0), point(&mut r, 1.0)]);
            let (x, mut y) = (point(&mut r, 2.0), point(&mut r, 2.0));
            if case % 2 == 0 {
                // A segment that ends just across the triangle from `x`,
                // closer to its plane than the margin.
                let v = t.v.map(Vec3::from);
                let n = (v[1] - v[0]).cross(v[2] - v[0]).normalize();
                let (b1, b2) = (r.next_f32() * 0.5, r.next_f32() * 0.5);
                let on = v[0] + (v[1] - v[0]) * b1 + (v[2] - v[0]) * b2;
                let side = n.dot(x - v[0]).signum();
                y = on - n * (side * 1e-6);
            }
            let scale = f64::from(x.abs().max(y.abs()).max_element());
            if Plane::of(0, &t).one_side(x.as_dvec3(), y.as_dvec3(), scale) {
                separated += 1;
                assert!(
                    intersect_triangle(&t, x, y - x, 1.0).is_none(),
                    "{t:?} {x} {y}"
                );
            }
        }
        assert!(separated > 5000, "only {separated}");
    }

    #[test]
    fn behind_or_on_is_the_side_of_all_three_vertices() {
        let t = tri([Vec3::ZERO, Vec3::X, Vec3::Y]);
        assert!(behind_or_on(&t, Vec3::ZERO, Vec3::Z));
        assert!(behind_or_on(&t, Vec3::new(0.0, 0.0, -1.0), -Vec3::Z));
        assert!(!behind_or_on(&t, Vec3::new(0.0, 0.0, -1.0), Vec3::Z));
        assert!(!behind_or_on(&t, Vec3::new(0.5, 0.0, 0.0), Vec3::X));
    }

    /// Triangle `i` sits in the plane z = 0 around x = 10 i; [`segment`]`(i)`
    /// crosses it and no other.
    fn row_of_triangles(n: u32) -> Vec<Triangle> {
        (0..n)
            .map(|i| {
                let x = 10.0 * i as f32;
                tri([
                    Vec3::new(x - 1.0, -1.0, 0.0),
                    Vec3::new(x + 1.0, -1.0, 0.0),
                    Vec3::new(x, 1.0, 0.0),
                ])
            })
            .collect()
    }

    fn segment(i: u32) -> Segment {
        let x = 10.0 * i as f32;
        let from = surface_point(Vec3::new(x, 0.0, -1.0), Vec3::Z);
        Segment::between(&from, Vec3::new(x, 0.0, 1.0), Vec3::ZERO, -Vec3::Z).unwrap()
    }

    #[test]
    fn the_occluder_cache_keeps_the_most_recent_and_evicts_the_least() {
        let tris = row_of_triangles(12);
        let cell = Ball {
            center: DVec3::new(10.0, 0.0, -1.0),
            radius: 0.01,
        };
        let origins = FanOrigins::new(&[surface_point(Vec3::new(10.0, 0.0, -1.0), Vec3::Z)]);
        let mut cache = OccluderCache::default();
        assert!(cache.is_empty());
        for t in 0..8 {
            cache.insert(t, &tris[t as usize], None, &cell, &origins);
        }
        assert_eq!(cache.recent(), [7, 6, 5, 4, 3, 2, 1, 0]);
        assert_eq!(cache.len(), RAY_CACHE);
        // Full: the least recent makes room.
        cache.insert(8, &tris[8], None, &cell, &origins);
        assert_eq!(cache.recent(), [8, 7, 6, 5, 4, 3, 2, 1]);
        // Known: moved to the front, not added twice.
        cache.insert(3, &tris[3], None, &cell, &origins);
        assert_eq!(cache.recent(), [3, 8, 7, 6, 5, 4, 2, 1]);
        // A ray blocked by one of the first RAY_CACHE: found, and moved.
        assert!(cache.blocks(&segment(7), &tris));
        assert_eq!(cache.recent(), [7, 3, 8, 6, 5, 4, 2, 1]);
        // One beyond them, or not cached: not found, nothing moves.
        assert!(!cache.blocks(&segment(4), &tris));
        assert!(!cache.blocks(&segment(11), &tris));
        assert_eq!(cache.recent(), [7, 3, 8, 6, 5, 4, 2, 1]);
        // Balls are tried against all of them: only triangle 1 blocks the
        // cell's ball (at x = 10, z = -1) from one at x = 10, z = 1.
        let b = Ball {
            center: DVec3::new(10.0, 0.0, 1.0),
            radius: 0.01,
        };
        assert!(cache.blocks_balls(&cell, &b, 10.0));
        assert_eq!(cache.recent(), [1, 7, 3, 8, 6, 5, 4, 2]);
        // The next eviction takes the least recent, 2, not the oldest.
        cache.insert(9, &tris[9], None, &cell, &origins);
        assert_eq!(cache.recent(), [9, 1, 7, 3, 8, 6, 5, 4]);
        assert_eq!(cache.slots.len(), OCCLUDER_CACHE);
    }

    #[test]
    fn the_fan_test_of_the_cache_agrees_with_the_segment_test() {
        // Rays from a few origins toward one apex, against a cache of
        // random triangles: the same verdicts and the same order after.
        let mut r = rng(12);
        let pts: Vec<SurfacePoint> = (0..16)
            .map(|_| surface_point(point(&mut r, 0.2), Vec3::Z))
            .collect();
        let origins = FanOrigins::new(&pts);
        let cell = Ball {
            center: pts[0].p.as_dvec3(),
            radius: 1.0,
        };
        let tris: Vec<Triangle> = (0..40)
            .map(|_| {
                let c = point(&mut r, 1.0) + Vec3::new(0.0, 0.0, 2.0);
                tri([
                    c + point(&mut r, 0.6),
                    c + point(&mut r, 0.6),
                    c + point(&mut r, 0.6),
                ])
            })
            .collect();
        let (mut by_seg, mut by_fan) = (OccluderCache::default(), OccluderCache::default());
        let mut hits = 0;
        for pair in 1..200u64 {
            let t = (r.next_u64() % 40) as u32;
            by_seg.insert(t, &tris[t as usize], None, &cell, &origins);
            by_fan.insert(t, &tris[t as usize], None, &cell, &origins);
            let apex = point(&mut r, 1.0) + Vec3::new(0.0, 0.0, 4.0);
            let fan = Fan::new(&origins, apex, Vec3::ZERO, -Vec3::Z);
            for (i, p) in pts.iter().enumerate() {
                let seg = Segment::between(p, apex, Vec3::ZERO, -Vec3::Z);
                let a = seg.is_some_and(|s| by_seg.blocks(&s, &tris));
                let b = match fan.ray(i) {
                    Some(ray) => by_fan.blocks_fan(&ray, &fan, pair, &tris, &mut || seg),
                    None => seg.is_some_and(|s| by_fan.blocks(&s, &tris)),
                };
                assert_eq!(a, b, "pair {pair} ray {i}");
                assert_eq!(by_seg.recent(), by_fan.recent());
                hits += usize::from(a);
            }
        }
        assert!(hits > 100, "only {hits} rays blocked");
    }
}
