//! What a cell knows of the triangles that may block its shadow rays: the
//! occluder cache (its last few occluders, tried first ray by ray and, as
//! ball-to-ball [`Blocker`]s, for whole VPLs and clusters), and the cheap
//! side tests that skip a shaft candidate without a triangle test.
//!
//! None of it changes a verdict: a cached occluder that crosses a ray blocks
//! it (by the watertight test itself, or by a fan test that answers only
//! where that one provably agrees), and the side and ball tests are
//! conservative with margins far above the rounding of the ray tests.

use glam::{DVec3, Vec3};
use lls_core::ray::{Fan, FanBase, FanOrigins, FanRay, FanTriangle, Segment};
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
}

/// A ball: every point within `radius` of `center`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Ball {
    /// The centre.
    pub center: DVec3,
    /// The radius.
    pub radius: f64,
}

/// A cached occluder with its plane and edges, for the ball-to-ball test.
#[derive(Clone, Copy, Debug)]
pub(super) struct Blocker {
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
}

impl Blocker {
    /// The occluder `tri` (triangle `t`) of the cell whose shadow rays
    /// start in `cell_ball`, from `origins`.
    pub fn new(tri: u32, t: &Triangle, cell_ball: &Ball, origins: &FanOrigins) -> Blocker {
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
        }
    }

    /// Does the triangle cross every segment from a point of `a` to a point
    /// of `b`? Conservative: the two balls lie strictly on opposite sides of
    /// the plane, and the region where such segments can cross it lies
    /// inside the triangle: a segment from `a.center + u` to `b.center + w`
    /// crossing at ratio `l` does so within `(1-l)|u| + l|w|` of the centre
    /// line's point at `l`, and `l` is bounded by the balls' distances to
    /// the plane. Every margin is 1e-5 of the coordinates' magnitude (far
    /// above the rounding of the ray tests). `a` must be the cell's ball the
    /// occluder was made for.
    #[inline]
    pub fn blocks_balls(&self, a: &Ball, b: &Ball, scale: f64) -> bool {
        if !self.valid {
            return false;
        }
        let eps = 1e-5 * self.scale.max(scale).max(f64::MIN_POSITIVE);
        let fa = self.cell_dist;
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
pub(super) struct OccluderCache {
    /// The occluders, in no particular order (they stay in place).
    slots: Vec<Blocker>,
    /// Indices into `slots`, most recent first.
    order: Vec<u8>,
}

impl OccluderCache {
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
    fn item(&mut self, i: usize) -> &mut Blocker {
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

    /// Makes `t` (triangle `tri`) the most recent occluder of the cell
    /// whose rays start in `cell_ball`, from `origins`.
    pub fn insert(&mut self, t: u32, tri: &Triangle, cell_ball: &Ball, origins: &FanOrigins) {
        if let Some(i) =
            (0..self.order.len()).position(|i| self.slots[usize::from(self.order[i])].tri == t)
        {
            self.bump(i);
            return;
        }
        let b = Blocker::new(t, tri, cell_ball, origins);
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
