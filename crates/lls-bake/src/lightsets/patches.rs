//! Planar patches: runs of coplanar triangles joined edge to edge, which
//! block whole shafts that no one of their triangles covers.
//!
//! A wall with a door is a dozen triangles, so the shaft from a cell to a
//! group of VPLs in the next room crosses several of them, and the
//! occluder cache's single-triangle [`super::occluders::Blocker`] test
//! fails: the group's VPLs were then shadow-tested one by one. A patch's
//! interior edges are shared by exactly two of its triangles, with the
//! same vertices (bit for bit) in opposite directions; the watertight test
//! lets no ray through such an edge (the `f32` edge function of a shared
//! edge is the exact negation of its partner's, and a ray through a
//! vertex meets one of the triangles around it). So a segment that crosses
//! the patch's slab where no boundary edge is near, inside one of its
//! triangles, crosses the patch, and the watertight test finds a hit.
//!
//! [`Patch::blocks_balls`] makes that conservative for every segment
//! between two balls, with the margins of the single-triangle test plus
//! the patch's thickness (how far its vertices lie from its plane).

use super::occluders::Ball;
use glam::{DVec2, DVec3};
use lls_core::ray::SHADOW_EPSILON;
use lls_core::records::Triangle;

/// Most boundary edges a patch may have (each costs a distance per test).
const MAX_EDGES: usize = 64;

/// Most triangles a patch may have (each may cost a containment test).
const MAX_TRIANGLES: usize = 64;

/// Two triangles sharing an edge are joined where their unit normals'
/// dot product exceeds this (an angle of about 1e-4).
const JOIN_COS: f64 = 1.0 - 5e-9;

/// A patch is kept only where its vertices lie within this share of its
/// coordinates' magnitude from its plane (else it is curved, not planar,
/// and its triangles block alone).
const MAX_THICKNESS: f64 = 1e-6;

/// The triangle's vertices in `f64`.
fn vertices(t: &Triangle) -> [DVec3; 3] {
    t.v.map(|p| DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
}

/// A vertex as a key: its coordinates' bits, `-0.0` as `0.0` (the same
/// point to the ray test's arithmetic).
fn key(p: [f32; 3]) -> [u32; 3] {
    p.map(|x| (x + 0.0).to_bits())
}

/// A boundary edge of a patch, in the plane's coordinates.
#[derive(Clone, Copy, Debug)]
struct Edge {
    /// Start, the edge vector, and one over its squared length.
    p: DVec2,
    e: DVec2,
    inv_len2: f64,
    /// Its bounding box.
    lo: DVec2,
    hi: DVec2,
}

/// A planar patch of two or more triangles.
#[derive(Debug)]
pub(super) struct Patch {
    /// Unit normal of the plane (that of the patch's largest triangle).
    normal: DVec3,
    /// `normal . x = offset` on the plane.
    offset: f64,
    /// Largest distance of a vertex from the plane.
    thickness: f64,
    /// Largest coordinate magnitude of a vertex.
    scale: f64,
    /// Orthonormal axes of the plane: a point's plane coordinates are
    /// `(u . x, v . x)` (its projection's, along the normal).
    u: DVec3,
    v: DVec3,
    /// Bounding box of the vertices in plane coordinates.
    lo: DVec2,
    hi: DVec2,
    /// The boundary edges (those not shared within the patch).
    edges: Vec<Edge>,
    /// The triangles in plane coordinates, as their inward unit edge
    /// normals and offsets `(g.x, g.y, o)`: inside where `g . q >= o`.
    triangles: Vec<[DVec3; 3]>,
}

impl Patch {
    /// Signed distance of `p` to the plane.
    #[inline]
    pub fn dist(&self, p: DVec3) -> f64 {
        self.normal.dot(p) - self.offset
    }

    /// `p`'s plane coordinates.
    #[inline]
    fn flat(&self, p: DVec3) -> DVec2 {
        DVec2::new(self.u.dot(p), self.v.dot(p))
    }

    /// Does the patch cross every shadow segment from a point of `a` to a
    /// point of `b` (which stops `SHADOW_EPSILON` of its length short of
    /// `b`)? `fa` is `a`'s centre's [`Patch::dist`]. As the single
    /// triangle's test: the balls lie on opposite sides of the patch's
    /// slab (its plane grown by its thickness), the crossing ratio along
    /// a segment is bounded by the balls' distances to the slab, and the
    /// segments cross it within the hull of two discs, which must keep
    /// clear of every boundary edge (here: the capsule of the larger
    /// radius around the discs' centres) and one of whose centres must lie
    /// in one of the triangles. Every margin is 1e-5 of the coordinates'
    /// magnitude.
    pub fn blocks_balls(&self, fa: f64, a: &Ball, b: &Ball, scale: f64) -> bool {
        let eps = 1e-5 * self.scale.max(scale).max(f64::MIN_POSITIVE);
        let fb = self.dist(b.center);
        let (fa, fb) = if fa > 0.0 { (fa, -fb) } else { (-fa, fb) };
        let (ra, rb) = (
            a.radius + eps + self.thickness,
            b.radius + eps + self.thickness,
        );
        if !(fa > ra && fb > rb) {
            return false;
        }
        let lmin = (fa - ra) / ((fa - ra) + (fb + rb));
        let lmax = (fa + ra) / ((fa + ra) + (fb - rb));
        if !(lmax < f64::from(1.0 - SHADOW_EPSILON) - 4e-6) {
            return false;
        }
        let disc = |l: f64| {
            (
                self.flat(a.center + (b.center - a.center) * l),
                (1.0 - l) * a.radius + l * b.radius + eps,
            )
        };
        let ((q1, r1), (q2, r2)) = (disc(lmin), disc(lmax));
        // The centre `q1` must lie in a triangle, so in the box first.
        if !(q1.cmpge(self.lo - eps).all() && q1.cmple(self.hi + eps).all()) {
            return false;
        }
        // The hull of the two discs lies within `r` of the segment q1 q2.
        let r = r1.max(r2) + eps;
        let (lo, hi) = (q1.min(q2) - r, q1.max(q2) + r);
        let clear = self.edges.iter().all(|e| {
            // An edge whose box misses the capsule's is clear of it.
            e.hi.cmplt(lo).any() || e.lo.cmpgt(hi).any() || apart(q1, q2, e, r)
        });
        clear
            && self
                .triangles
                .iter()
                .any(|t| t.iter().all(|g| g.x * q1.x + g.y * q1.y - g.z >= -eps))
    }
}

/// Are the segment `q1 q2` and the edge `e` more than `r` apart? They
/// must not cross (the orientations of each one's ends about the other
/// must not both differ), and every end must lie more than `r` from the
/// other segment (where two segments of a plane do not cross, their least
/// distance is at an end).
fn apart(q1: DVec2, q2: DVec2, e: &Edge, r: f64) -> bool {
    let r2 = r * r;
    let point_edge = |m: DVec2| {
        let t = ((m - e.p).dot(e.e) * e.inv_len2).clamp(0.0, 1.0);
        (m - (e.p + e.e * t)).length_squared() > r2
    };
    if !(point_edge(q1) && point_edge(q2)) {
        return false;
    }
    let d = q2 - q1;
    let dl2 = d.length_squared();
    let end = e.p + e.e;
    if dl2 > 0.0 {
        let point_seg = |m: DVec2| {
            let t = ((m - q1).dot(d) / dl2).clamp(0.0, 1.0);
            (m - (q1 + d * t)).length_squared() > r2
        };
        if !(point_seg(e.p) && point_seg(end)) {
            return false;
        }
    }
    let orient = |a: DVec2, b: DVec2, c: DVec2| (b - a).perp_dot(c - a);
    let (o1, o2) = (orient(e.p, end, q1), orient(e.p, end, q2));
    let (o3, o4) = (orient(q1, q2, e.p), orient(q1, q2, end));
    // Crossing (or touching, where an orientation is zero): not apart.
    !(o1 * o2 <= 0.0 && o3 * o4 <= 0.0)
}

/// The scene's planar patches, and which patch each triangle is in.
#[derive(Debug, Default)]
pub(super) struct Patches {
    /// Per triangle, its patch's index, or `u32::MAX` (a triangle alone).
    of: Vec<u32>,
    patches: Vec<Patch>,
}

impl Patches {
    /// Finds the patches of `tris`: triangles (not degenerate) joined
    /// across edges that exactly two of them share, with the same vertices
    /// in opposite directions, where their normals agree within
    /// [`JOIN_COS`]; kept where the result is flat within
    /// [`MAX_THICKNESS`] and within [`MAX_EDGES`] and [`MAX_TRIANGLES`].
    /// Deterministic: a function of the triangles alone.
    pub fn build(tris: &[Triangle]) -> Patches {
        let normals: Vec<Option<DVec3>> = tris
            .iter()
            .map(|t| {
                let v = vertices(t);
                let n = (v[1] - v[0]).cross(v[2] - v[0]);
                let l2 = n.length_squared();
                (l2 > 0.0 && l2.is_finite()).then(|| n / l2.sqrt())
            })
            .collect();
        // Every edge of a usable triangle: (lower key, higher key, triangle,
        // forward), sorted so that the triangles sharing an edge are
        // consecutive.
        let mut edges: Vec<([u32; 3], [u32; 3], u32, bool)> = Vec::new();
        for (i, t) in tris.iter().enumerate() {
            if normals[i].is_none() {
                continue;
            }
            for k in 0..3 {
                let (a, b) = (key(t.v[k]), key(t.v[(k + 1) % 3]));
                if a == b {
                    continue;
                }
                let (lo, hi, fwd) = if a < b { (a, b, true) } else { (b, a, false) };
                edges.push((lo, hi, i as u32, fwd));
            }
        }
        edges.sort_unstable();
        let mut parent: Vec<u32> = (0..tris.len() as u32).collect();
        fn find(parent: &mut [u32], mut x: u32) -> u32 {
            while parent[x as usize] != x {
                let up = parent[parent[x as usize] as usize];
                parent[x as usize] = up;
                x = up;
            }
            x
        }
        // Interior edges, as (triangle, the other vertex pair's keys).
        let mut shared: Vec<(u32, [u32; 3], [u32; 3])> = Vec::new();
        let mut i = 0;
        while i < edges.len() {
            let mut j = i + 1;
            while j < edges.len() && (edges[j].0, edges[j].1) == (edges[i].0, edges[i].1) {
                j += 1;
            }
            if j - i == 2 {
                let (s, t) = (edges[i].2, edges[i + 1].2);
                let (ns, nt) = (normals[s as usize], normals[t as usize]);
                let joins = edges[i].3 != edges[i + 1].3
                    && s != t
                    && matches!((ns, nt), (Some(a), Some(b)) if a.dot(b) > JOIN_COS);
                if joins {
                    let (rs, rt) = (find(&mut parent, s), find(&mut parent, t));
                    if rs != rt {
                        parent[rs.max(rt) as usize] = rs.min(rt);
                    }
                    shared.push((s, edges[i].0, edges[i].1));
                    shared.push((t, edges[i].0, edges[i].1));
                }
            }
            i = j;
        }
        shared.sort_unstable();
        // Members of each root, in triangle order.
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); tris.len()];
        for t in 0..tris.len() as u32 {
            if normals[t as usize].is_some() {
                let r = find(&mut parent, t);
                members[r as usize].push(t);
            }
        }
        let mut out = Patches {
            of: vec![u32::MAX; tris.len()],
            patches: Vec::new(),
        };
        for group in members.iter().filter(|g| g.len() >= 2) {
            if let Some(p) = Self::patch(tris, &normals, group, &shared) {
                for &t in group {
                    out.of[t as usize] = out.patches.len() as u32;
                }
                out.patches.push(p);
            }
        }
        out
    }

    /// The patch of the triangles `group` (sorted), or `None` where it is
    /// too thick, too big or folded.
    fn patch(
        tris: &[Triangle],
        normals: &[Option<DVec3>],
        group: &[u32],
        shared: &[(u32, [u32; 3], [u32; 3])],
    ) -> Option<Patch> {
        if group.len() > MAX_TRIANGLES {
            return None;
        }

        // The plane of the largest triangle (the first of equals).
        let area = |t: u32| {
            let v = vertices(&tris[t as usize]);
            (v[1] - v[0]).cross(v[2] - v[0]).length()
        };
        let (mut big, mut big_area) = (group[0], area(group[0]));
        for &t in &group[1..] {
            let a = area(t);
            if a > big_area {
                (big, big_area) = (t, a);
            }
        }
        let normal = normals[big as usize]?;
        let offset = normal.dot(vertices(&tris[big as usize])[0]);
        let (mut thickness, mut scale) = (0.0f64, 0.0f64);
        // Plane axes: `u` across the normal's least component.
        let least = if normal.x.abs() <= normal.y.abs() && normal.x.abs() <= normal.z.abs() {
            DVec3::X
        } else if normal.y.abs() <= normal.z.abs() {
            DVec3::Y
        } else {
            DVec3::Z
        };
        let u = normal.cross(least).normalize();
        let w = normal.cross(u);
        let flat = |p: DVec3| DVec2::new(u.dot(p), w.dot(p));
        let (mut lo, mut hi) = (DVec2::INFINITY, DVec2::NEG_INFINITY);
        let mut edges = Vec::new();
        let mut triangles = Vec::with_capacity(group.len());
        for &t in group {
            // Folded over in projection: not a patch.
            if normals[t as usize]?.dot(normal) <= 0.9 {
                return None;
            }
            let tri = &tris[t as usize];
            let v = vertices(tri);
            for p in v {
                thickness = thickness.max((normal.dot(p) - offset).abs());
                scale = scale.max(p.abs().max_element());
            }
            let pv = v.map(flat);
            let mut planes = [DVec3::ZERO; 3];
            for k in 0..3 {
                let (a, b) = (pv[k], pv[(k + 1) % 3]);
                lo = lo.min(a);
                hi = hi.max(a);
                // Inward: the triangles run counter-clockwise about the
                // normal, and `u, w, normal` is right-handed.
                let g = (b - a).perp();
                let gl = g.length();
                if !(gl > 0.0 && gl.is_finite()) {
                    return None;
                }
                let g = g / gl;
                planes[k] = DVec3::new(g.x, g.y, g.dot(a));
                let (ka, kb) = (key(tri.v[k]), key(tri.v[(k + 1) % 3]));
                let (lo_k, hi_k) = if ka < kb { (ka, kb) } else { (kb, ka) };
                if shared.binary_search(&(t, lo_k, hi_k)).is_err() {
                    let e = b - a;
                    edges.push(Edge {
                        p: a,
                        e,
                        inv_len2: 1.0 / e.length_squared(),
                        lo: a.min(b),
                        hi: a.max(b),
                    });
                }
            }
            triangles.push(planes);
        }
        if edges.len() > MAX_EDGES || !(thickness <= MAX_THICKNESS * scale) {
            return None;
        }
        Some(Patch {
            normal,
            offset,
            thickness,
            scale,
            u,
            v: w,
            lo,
            hi,
            edges,
            triangles,
        })
    }

    /// Triangle `t`'s patch, if it is in one.
    #[inline]
    pub fn of(&self, t: u32) -> Option<&Patch> {
        let i = *self.of.get(t as usize)?;
        self.patches.get(i as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lightsets::testing::{in_ball, rng, scale, uniform};
    use glam::Vec3;
    use lls_core::ray::intersect_triangle;

    /// A 4 x 3 wall in the plane `z = z0` facing `+z` with a 1 x 2.1
    /// door: the grid of rectangles between x = 0, 1.5, 2.5, 4 and y = 0,
    /// 2.1, 3 but the door's, two triangles each, vertices shared. Scaled
    /// by `s` and moved by `at`.
    fn wall(s: f32, at: Vec3) -> Vec<Triangle> {
        let xs = [0.0, 1.5, 2.5, 4.0];
        let ys = [0.0, 2.1, 3.0];
        let p = |i: usize, j: usize| ((Vec3::new(xs[i], ys[j], 0.0) * s) + at).to_array();
        let mut tris = Vec::new();
        for i in 0..3 {
            for j in 0..2 {
                if (i, j) == (1, 0) {
                    continue;
                }
                tris.push(Triangle {
                    v: [p(i, j), p(i + 1, j), p(i + 1, j + 1)],
                });
                tris.push(Triangle {
                    v: [p(i, j), p(i + 1, j + 1), p(i, j + 1)],
                });
            }
        }
        tris
    }

    fn ball(c: Vec3, radius: f32) -> Ball {
        Ball {
            center: c.as_dvec3(),
            radius: f64::from(radius),
        }
    }

    /// Does patch `p` block every segment between `a` and `b`?
    fn blocks(p: &Patch, a: &Ball, b: &Ball) -> bool {
        p.blocks_balls(p.dist(a.center), a, b, scale(a, b))
    }

    #[test]
    fn a_wall_with_a_door_is_one_patch_with_its_outline_and_the_door_as_boundary() {
        let tris = wall(1.0, Vec3::ZERO);
        let patches = Patches::build(&tris);
        assert_eq!(patches.patches.len(), 1);
        let p = patches.of(0).unwrap();
        assert!((0..10).all(|t| std::ptr::eq(patches.of(t).unwrap(), p)));
        // The outline (bottom 2, right 2, top 3, left 2) and the door's
        // three sides.
        assert_eq!(p.edges.len(), 12);
        assert_eq!(p.triangles.len(), 10);
        assert_eq!(p.thickness, 0.0);
    }

    #[test]
    fn triangles_that_do_not_share_an_edge_in_one_plane_stay_alone() {
        let mut tris = wall(1.0, Vec3::ZERO);
        // Tilted: the second triangle of the first rectangle leans out.
        let mut bent = tris.clone();
        bent[1].v[2][2] = 0.5;
        assert!(Patches::build(&bent).of(1).is_none());
        // Reversed (facing -z): not joined to its neighbours.
        tris[1].v.swap(1, 2);
        let p = Patches::build(&tris);
        assert!(p.of(1).is_none(), "a back-facing triangle joined the wall");
        // A T-junction: a triangle whose edge runs along two others' edges
        // (no shared vertex pair) is not joined to them.
        let t = vec![
            Triangle {
                v: [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, -1.0, 0.0]],
            },
            Triangle {
                v: [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
            },
            Triangle {
                v: [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 0.0, 0.0]],
            },
        ];
        let p = Patches::build(&t);
        assert!(p.of(0).is_none());
        assert!(p.of(1).is_some() && p.of(2).is_some());
    }

    #[test]
    fn a_patch_blocks_a_shaft_that_no_one_of_its_triangles_covers() {
        let tris = wall(1.0, Vec3::ZERO);
        let patches = Patches::build(&tris);
        let p = patches.of(0).unwrap();
        // Across the wall's upper band over the door's lintel (x = 1.5 and
        // 2.5 are edges between rectangles, every diagonal crossed).
        let (a, b) = (
            ball(Vec3::new(2.0, 2.6, 1.0), 0.3),
            ball(Vec3::new(2.0, 2.6, -1.0), 0.3),
        );
        assert!(blocks(p, &a, &b));
        assert!(blocks(p, &b, &a));
        // Through the door, near it, beside the wall, the same side, or a
        // ball touching the plane: no.
        let no = [
            (Vec3::new(2.0, 1.0, 1.0), Vec3::new(2.0, 1.0, -1.0), 0.1),
            (Vec3::new(2.9, 1.0, 1.0), Vec3::new(2.9, 1.0, -1.0), 0.5),
            (Vec3::new(5.0, 1.0, 1.0), Vec3::new(5.0, 1.0, -1.0), 0.1),
            (Vec3::new(0.7, 1.0, 1.0), Vec3::new(0.7, 1.0, 2.0), 0.1),
            (Vec3::new(0.7, 1.0, 0.2), Vec3::new(0.7, 1.0, -1.0), 0.3),
        ];
        for (x, y, r) in no {
            assert!(!blocks(p, &ball(x, r), &ball(y, r)), "{x} {y} {r}");
        }
        // Left of the door, low: blocked.
        assert!(blocks(
            p,
            &ball(Vec3::new(0.7, 1.0, 2.0), 0.2),
            &ball(Vec3::new(0.7, 1.0, -0.5), 0.2)
        ));
    }

    #[test]
    fn a_patch_that_says_it_blocks_crosses_every_segment_between_the_balls() {
        let mut r = rng(40);
        let mut said = 0;
        for case in 0..4000 {
            // Any scale, anywhere: the margins follow the coordinates.
            let s = 10f32.powi((r.next_u64() % 7) as i32 - 3);
            let at = Vec3::new(uniform(&mut r, -50.0, 50.0), 0.0, 7.0) * s;
            let tris = wall(s, at);
            let patches = Patches::build(&tris);
            let p = patches.of(0).unwrap();
            // Balls on both sides, over the wall and around the door.
            let mut near = |side: f32| {
                let c = Vec3::new(uniform(&mut r, -0.5, 4.5), uniform(&mut r, -0.5, 3.5), 0.0);
                let z = side * uniform(&mut r, 0.05, 3.0);
                ball((c + Vec3::Z * z) * s + at, uniform(&mut r, 0.0, 0.8) * s)
            };
            let (a, b) = (near(1.0), near(-1.0));
            if !blocks(p, &a, &b) {
                continue;
            }
            said += 1;
            for _ in 0..64 {
                let (x, y) = (in_ball(&mut r, &a), in_ball(&mut r, &b));
                let t_max = 1.0 - SHADOW_EPSILON;
                let hit = tris
                    .iter()
                    .any(|t| intersect_triangle(t, x, y - x, t_max).is_some());
                assert!(hit, "case {case}: {x} -> {y} passes ({a:?}, {b:?})");
            }
        }
        assert!(said > 400, "only {said} cases blocked");
    }
}
