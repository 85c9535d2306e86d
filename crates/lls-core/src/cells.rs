//! Cells: the flat kd-tree over surface sampling points (SSPs) and the
//! side- and normal-aware lookup that maps a surface point to its cell.
//!
//! A cell is the part of the surface nearest to its SSP among the SSPs that
//! are *compatible* with the point: facing the same way (normals within
//! [`CellRule::normal_cos`]) and lying close to the point's tangent plane
//! (the offset along the SSP's normal is at most [`CellRule::plane_slope`]
//! times the distance). A point on one side of a thin wall therefore never
//! lands in a cell of the other side, and a point under a table top is not
//! taken into the table top's cell.
//!
//! Bake and render call the same [`KdTree::nearest_compatible`], so the
//! points a cell's visibility was sampled from are drawn by exactly the rule
//! that later assigns shading points to it.
//!
//! The tree is implicit and left-balanced (as in Jensen's photon map): node
//! `i` has children `2i+1` and `2i+2`, one node per SSP, no pointers, so it
//! is a plain array ([`KdNode`]) that the cache stores and render borrows.

use crate::records::{KdNode, Ssp};
use glam::Vec3;
use std::sync::OnceLock;

/// Leaf marker in [`KdNode::axis`].
pub const LEAF: u32 = 3;

/// How far from its SSP a cell's light set holds, in multiples of the cell's
/// radius (the farthest of its sample points): a point beyond that distance
/// is outside what the cell's samples saw, and render borrows a nearer
/// cell's set or tests every VPL.
pub const CELL_REACH: f32 = 1.5;

/// The compatibility rule between a query point and an SSP.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CellRule {
    /// Minimum cosine between the query normal and the SSP normal.
    pub normal_cos: f32,
    /// Maximum ratio between the offset of the query from the SSP's tangent
    /// plane and their distance.
    pub plane_slope: f32,
    /// Maximum distance between the query and the SSP (squared is used).
    pub max_dist: f32,
}

impl CellRule {
    /// Is an SSP at `s` with normal `ns` compatible with a query at `q`
    /// with normal `nq`, and if so, at which squared distance?
    #[inline]
    pub fn accepts(&self, q: Vec3, nq: Vec3, s: Vec3, ns: Vec3) -> Option<f32> {
        if nq.dot(ns) < self.normal_cos {
            return None;
        }
        let w = q - s;
        let d2 = w.length_squared();
        if d2 > self.max_dist * self.max_dist {
            return None;
        }
        let off = w.dot(ns);
        if off * off > self.plane_slope * self.plane_slope * d2 {
            return None;
        }
        Some(d2)
    }
}

/// Borrowed view of a kd-tree over SSPs (owned arrays or a mapped cache),
/// with the bounds of its subtrees that [`KdTree::new`] derives.
#[derive(Clone, Debug)]
pub struct KdTree<'a> {
    nodes: &'a [KdNode],
    ssps: &'a [Ssp],
    /// Per node, the boxes of its subtree's SSP positions and normals: a
    /// query skips a subtree that lies farther than its bound, or none of
    /// whose normals the rule can accept (on the office floor 87 % of the
    /// SSPs a walk visited had incompatible normals: the other side of a
    /// wall, the floor under a desk's side). The position boxes are far
    /// tighter than the split planes crossed on the way down.
    bounds: Vec<SubtreeBounds>,
    /// Per SSP, its [`Neighbourhood`], found the first time a query is
    /// seeded with it.
    neighbourhoods: Vec<OnceLock<Neighbourhood>>,
}

/// Other SSPs an SSP's seed certificate tests.
const CERT_NEIGHBOURS: usize = 8;

/// An SSP's [`CERT_NEIGHBOURS`] nearest other SSPs among those whose
/// normals a query could accept together with its own, and the squared
/// distance of the farthest of them (infinite when there are fewer): every
/// such SSP nearer than that is among them. It certifies a seeded query's
/// answer without a walk: if the nearest compatible seed `s` lies at
/// distance `d` from the query with `2 d` clearly below that distance,
/// every compatible SSP as near to the query as `s` lies within `2 d` of
/// `s` (the triangle inequality), so among these. ("Could accept
/// together": both normals within the rule's angle `a` of the query's, so
/// within `2 a` of each other; the SSPs on the far side of a thin board or
/// on a perpendicular wall, which crowd an SSP's plain neighbours, are not
/// among them.)
#[derive(Clone, Copy, Debug)]
struct Neighbourhood {
    ids: [u32; CERT_NEIGHBOURS],
    len: u8,
    reach2: f32,
    /// The least cosine between the SSP's normal and theirs that the
    /// neighbours were chosen by ([`pair_cos`] of the rule).
    min_cos: f32,
}

/// The least cosine between two unit normals that a query may accept both
/// of under a rule of least cosine `cos` (`cos(2 acos(cos))`, less a
/// margin for the normals' rounding; any, for rules of 90 degrees or more).
fn pair_cos(cos: f32) -> f32 {
    if cos > 0.0 {
        2.0 * cos * cos - 1.0 - 1e-3
    } else {
        -2.0
    }
}

/// The boxes (least and greatest components) of one subtree's SSP
/// positions and normals.
#[derive(Clone, Copy, Debug)]
struct SubtreeBounds {
    lo: Vec3,
    hi: Vec3,
    normal_lo: Vec3,
    normal_hi: Vec3,
}

impl SubtreeBounds {
    /// Bounds that hold nothing (every query skips them).
    const EMPTY: SubtreeBounds = SubtreeBounds {
        lo: Vec3::splat(f32::INFINITY),
        hi: Vec3::splat(f32::NEG_INFINITY),
        normal_lo: Vec3::splat(f32::INFINITY),
        normal_hi: Vec3::splat(f32::NEG_INFINITY),
    };

    /// The bounds of one SSP.
    fn of(s: &Ssp) -> SubtreeBounds {
        let (p, n) = (Vec3::from(s.pos), Vec3::from(s.normal));
        SubtreeBounds {
            lo: p,
            hi: p,
            normal_lo: n,
            normal_hi: n,
        }
    }

    /// The bounds of both.
    fn union(self, o: SubtreeBounds) -> SubtreeBounds {
        SubtreeBounds {
            lo: self.lo.min(o.lo),
            hi: self.hi.max(o.hi),
            normal_lo: self.normal_lo.min(o.normal_lo),
            normal_hi: self.normal_hi.max(o.normal_hi),
        }
    }

    /// A lower bound on the squared distance from `q` of every SSP in the
    /// box that never exceeds the one [`CellRule::accepts`] computes for
    /// it: per axis `fl(lo - q) <= fl(s - q)` for `s >= lo` (rounding is
    /// monotone), then the squares and their sum in `Vec3::length_squared`'s
    /// order. An empty box is infinitely far.
    #[inline]
    fn distance2(&self, q: Vec3) -> f32 {
        let off = (self.lo - q).max(q - self.hi).max(Vec3::ZERO);
        off.length_squared()
    }

    /// Can no normal of the box have a cosine with `nq` that reaches `cos`
    /// (the greatest dot product of `nq` with a vector of the box is below
    /// it, by [`NORMAL_SLACK`])?
    #[inline]
    fn normals_miss(&self, nq: Vec3, cos: f32) -> bool {
        let most = (nq * self.normal_lo).max(nq * self.normal_hi);
        most.x + most.y + most.z < cos - NORMAL_SLACK
    }
}

/// Relative room in the seed certificate's comparison, far above the
/// rounding of the squared distances it compares (a few `f32` ulps).
const CERT_SLACK: f32 = 1e-4;

/// What a subtree's normal box must miss the rule's cosine by to be
/// skipped: far more than the rounding of the dot products that
/// [`CellRule::accepts`] compares (a few 1e-7), so that a skipped subtree
/// holds no SSP the rule would accept.
const NORMAL_SLACK: f32 = 1e-5;

/// Size of the left subtree of a left-balanced binary tree with `m` nodes.
fn left_size(m: usize) -> usize {
    if m <= 1 {
        return 0;
    }
    let h = usize::BITS - 1 - m.leading_zeros(); // floor(log2(m))
    let full_above = (1usize << h) - 1; // nodes in complete levels 0..h-1
    let last = m - full_above; // nodes on the last level
    let half = 1usize << (h - 1); // last-level slots under the left subtree
    (half - 1) + last.min(half)
}

/// Builds the left-balanced kd-tree over `ssps`: one node per SSP.
///
/// Deterministic: the split axis is the widest extent of the subset, and the
/// median is chosen under a total order (coordinate, then SSP index), so the
/// same SSPs always give the same array.
pub fn build_kdtree(ssps: &[Ssp]) -> Vec<KdNode> {
    let n = ssps.len();
    let mut nodes = vec![KdNode { ssp: 0, axis: LEAF }; n];
    let mut idx: Vec<u32> = (0..n as u32).collect();
    // Explicit stack of (node index, start, end) instead of recursion.
    let mut stack = vec![(0usize, 0usize, n)];
    while let Some((node, lo, hi)) = stack.pop() {
        let m = hi - lo;
        if m == 0 {
            continue;
        }
        let slice = &mut idx[lo..hi];
        let mut bmin = Vec3::splat(f32::INFINITY);
        let mut bmax = Vec3::splat(f32::NEG_INFINITY);
        for &i in slice.iter() {
            let p = Vec3::from(ssps[i as usize].pos);
            bmin = bmin.min(p);
            bmax = bmax.max(p);
        }
        let ext = bmax - bmin;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let l = left_size(m);
        let key = |i: &u32| (ssps[*i as usize].pos[axis], *i);
        slice.select_nth_unstable_by(l, |a, b| {
            let (ka, ia) = key(a);
            let (kb, ib) = key(b);
            ka.total_cmp(&kb).then(ia.cmp(&ib))
        });
        let has_children = 2 * node + 1 < n;
        nodes[node] = KdNode {
            ssp: slice[l],
            axis: if has_children { axis as u32 } else { LEAF },
        };
        stack.push((2 * node + 1, lo, lo + l));
        stack.push((2 * node + 2, lo + l + 1, hi));
    }
    nodes
}

impl<'a> KdTree<'a> {
    /// A view over a node array made by [`build_kdtree`] for `ssps`.
    ///
    /// The indices are assumed valid (the cache reader checks every
    /// `KdNode::ssp < ssps.len()` and `axis <= 3`); a bad index makes a
    /// query skip that node rather than panic.
    pub fn new(nodes: &'a [KdNode], ssps: &'a [Ssp]) -> Self {
        let mut bounds = vec![SubtreeBounds::EMPTY; nodes.len()];
        // Children (2i + 1, 2i + 2) before their parent.
        for i in (0..nodes.len()).rev() {
            let mut b = ssps
                .get(nodes[i].ssp as usize)
                .map_or(SubtreeBounds::EMPTY, SubtreeBounds::of);
            for c in [2 * i + 1, 2 * i + 2] {
                if let Some(cb) = bounds.get(c) {
                    b = b.union(*cb);
                }
            }
            bounds[i] = b;
        }
        KdTree {
            nodes,
            ssps,
            bounds,
            neighbourhoods: (0..ssps.len()).map(|_| OnceLock::new()).collect(),
        }
    }

    /// Bytes of what [`KdTree::new`] derives (the subtrees' boxes, the
    /// SSPs' neighbourhoods once all are found); the nodes and SSPs are
    /// borrowed.
    pub fn derived_bytes(&self) -> usize {
        std::mem::size_of_val(self.bounds.as_slice())
            + std::mem::size_of_val(self.neighbourhoods.as_slice())
    }

    /// SSP `s`'s [`Neighbourhood`] for queries by `rule` (found now if it
    /// is not yet, the same whichever thread finds it; `None` where it was
    /// found for another rule).
    fn neighbourhood(&self, s: u32, rule: &CellRule) -> Option<&Neighbourhood> {
        let cell = self.neighbourhoods.get(s as usize)?;
        let ssp = self.ssps.get(s as usize)?;
        let (p, ns) = (Vec3::from(ssp.pos), Vec3::from(ssp.normal));
        let min_cos = pair_cos(rule.normal_cos);
        let hood = cell.get_or_init(|| {
            let mut near = [(f32::INFINITY, u32::MAX); CERT_NEIGHBOURS];
            let mut len = 0usize;
            self.walk_any(p, |d2, i| {
                let other = self.ssps.get(i as usize);
                if i == s || other.is_none_or(|t| ns.dot(Vec3::from(t.normal)) < min_cos) {
                    return if len == CERT_NEIGHBOURS {
                        near[CERT_NEIGHBOURS - 1].0
                    } else {
                        f32::INFINITY
                    };
                }
                let at = near[..len].partition_point(|&x| x < (d2, i));
                if at < CERT_NEIGHBOURS {
                    near.copy_within(at..CERT_NEIGHBOURS - 1, at + 1);
                    near[at] = (d2, i);
                    len = (len + 1).min(CERT_NEIGHBOURS);
                }
                if len == CERT_NEIGHBOURS {
                    near[CERT_NEIGHBOURS - 1].0
                } else {
                    f32::INFINITY
                }
            });
            Neighbourhood {
                ids: near.map(|x| x.1),
                len: len as u8,
                reach2: if len == CERT_NEIGHBOURS {
                    near[CERT_NEIGHBOURS - 1].0
                } else {
                    f32::INFINITY
                },
                min_cos,
            }
        });
        (hood.min_cos == min_cos).then_some(hood)
    }

    /// The neighbourhood of the seed `best = (squared distance, index)` if
    /// it certifies the query's answer (see [`Neighbourhood`]).
    #[inline]
    fn certificate(&self, best: (f32, u32), rule: &CellRule) -> Option<&Neighbourhood> {
        let (d2, i) = best;
        self.neighbourhood(i, rule)
            .filter(|near| 4.0 * d2 * (1.0 + CERT_SLACK) < near.reach2 * (1.0 - CERT_SLACK))
    }

    /// Visits the SSPs (any normal) that may be nearer to `p` than the
    /// bound `visit` returns, calling `visit(squared distance, index)`.
    fn walk_any(&self, p: Vec3, mut visit: impl FnMut(f32, u32) -> f32) {
        self.descend(
            p,
            f32::INFINITY,
            |_| false,
            |i, s, bound2| bound2.min(visit((p - Vec3::from(s.pos)).length_squared(), i)),
        );
    }

    /// The traversal of every walk: depth first from the root, the child
    /// on `q`'s side of each split first; a subtree is skipped when its box
    /// lies farther from `q` than the bound (strictly: SSPs at exactly the
    /// bound are still visited, for ties) or `skip` rules it out, and each
    /// visited SSP `(index, record)` gives the next bound by `visit(index,
    /// record, bound)`.
    #[inline(always)]
    fn descend(
        &self,
        q: Vec3,
        mut bound2: f32,
        skip: impl Fn(&SubtreeBounds) -> bool,
        mut visit: impl FnMut(u32, &Ssp, f32) -> f32,
    ) {
        let n = self.nodes.len();
        let mut stack = [0u32; 64];
        let mut sp = usize::from(n > 0);
        while sp > 0 {
            sp -= 1;
            let node = stack[sp];
            let Some(b) = self.bounds.get(node as usize) else {
                continue;
            };
            if b.distance2(q) > bound2 || skip(b) {
                continue;
            }
            let Some(kd) = self.nodes.get(node as usize) else {
                continue;
            };
            let Some(s) = self.ssps.get(kd.ssp as usize) else {
                continue;
            };
            bound2 = visit(kd.ssp, s, bound2);
            if kd.axis >= LEAF {
                continue;
            }
            let axis = kd.axis as usize;
            let (near, far) = if q[axis] < s.pos[axis] {
                (2 * node + 1, 2 * node + 2)
            } else {
                (2 * node + 2, 2 * node + 1)
            };
            // Far child first on the stack, so the near one pops next.
            for child in [far, near] {
                if (child as usize) < n && sp < stack.len() {
                    stack[sp] = child;
                    sp += 1;
                }
            }
        }
    }

    /// Number of SSPs in the tree.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// The SSP with index `i`, if there is one.
    pub fn ssp(&self, i: usize) -> Option<&'a Ssp> {
        self.ssps.get(i)
    }

    /// True when the tree holds no SSP.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// The SSP nearest to `q` among those `rule` accepts for a point with
    /// unit normal `nq`: its index, or `None` if no SSP within
    /// `rule.max_dist` is compatible. Ties go to the lower SSP index.
    pub fn nearest_compatible(&self, q: Vec3, nq: Vec3, rule: &CellRule) -> Option<u32> {
        self.nearest_compatible_from(q, nq, rule, &[])
    }

    /// [`KdTree::nearest_compatible`], the same answer, found faster when
    /// one of the SSPs `seeds` (for example the answers for neighbouring
    /// points) is compatible and close: the nearest compatible seed bounds
    /// the search from the start, so only nodes that may hold a nearer SSP
    /// (or one as near with a lower index) are visited; and when that seed
    /// is much nearer to the query than to its own 8th nearest SSP, its
    /// neighbours alone are tested (see `Neighbourhood`), with no walk.
    pub fn nearest_compatible_from(
        &self,
        q: Vec3,
        nq: Vec3,
        rule: &CellRule,
        seeds: &[u32],
    ) -> Option<u32> {
        let mut best: Option<(f32, u32)> = None;
        for &i in seeds {
            let Some(s) = self.ssps.get(i as usize) else {
                continue;
            };
            if let Some(d2) = rule.accepts(q, nq, Vec3::from(s.pos), Vec3::from(s.normal))
                && best.is_none_or(|b| (d2, i) < b)
            {
                best = Some((d2, i));
            }
        }
        if let Some(near) = best.and_then(|b| self.certificate(b, rule)) {
            for &j in &near.ids[..usize::from(near.len)] {
                if let Some(s) = self.ssps.get(j as usize)
                    && let Some(dj) = rule.accepts(q, nq, Vec3::from(s.pos), Vec3::from(s.normal))
                    && best.is_none_or(|b| (dj, j) < b)
                {
                    best = Some((dj, j));
                }
            }
            return best.map(|(_, i)| i);
        }
        self.walk(q, nq, rule, best.map(|b| b.0), |d2, i| {
            if best.is_none_or(|b| (d2, i) < b) {
                best = Some((d2, i));
            }
            best.map_or(f32::INFINITY, |b| b.0)
        });
        best.map(|(_, i)| i)
    }

    /// Visits every SSP `rule` accepts for `(q, nq)` that may be closer than
    /// the bound `visit` returns (initially `bound2`, or `rule.max_dist^2`),
    /// calling `visit(squared distance, SSP index)`; the nearest-first
    /// order of the walk lets the bound prune the rest of the tree. A node
    /// is pruned only when its region is farther than the bound, so SSPs at
    /// exactly the bound are still visited (ties).
    fn walk(
        &self,
        q: Vec3,
        nq: Vec3,
        rule: &CellRule,
        bound2: Option<f32>,
        mut visit: impl FnMut(f32, u32) -> f32,
    ) {
        let max2 = rule.max_dist * rule.max_dist;
        self.descend(
            q,
            bound2.map_or(max2, |b| b.min(max2)),
            |b| b.normals_miss(nq, rule.normal_cos),
            |i, s, bound2| match rule.accepts(q, nq, Vec3::from(s.pos), Vec3::from(s.normal)) {
                Some(d2) => bound2.min(visit(d2, i)),
                None => bound2,
            },
        );
    }

    /// The `k` SSPs nearest to `q` among those `rule` accepts for normal
    /// `nq`, nearest first (ties by index), into `out` (cleared first).
    pub fn k_nearest_compatible(
        &self,
        q: Vec3,
        nq: Vec3,
        rule: &CellRule,
        k: usize,
        out: &mut Vec<(f32, u32)>,
    ) {
        out.clear();
        if k == 0 {
            return;
        }
        self.walk(q, nq, rule, None, |d2, i| {
            let at = out.partition_point(|&x| x < (d2, i));
            if at < k {
                out.insert(at, (d2, i));
                out.truncate(k);
            }
            if out.len() == k {
                out[k - 1].0
            } else {
                f32::INFINITY
            }
        });
    }
}

/// Reference for tests: the same query by a linear scan.
pub fn nearest_compatible_linear(ssps: &[Ssp], q: Vec3, nq: Vec3, rule: &CellRule) -> Option<u32> {
    let mut best: Option<(f32, u32)> = None;
    for (i, s) in ssps.iter().enumerate() {
        if let Some(d2) = rule.accepts(q, nq, Vec3::from(s.pos), Vec3::from(s.normal))
            && best.is_none_or(|(bd, _)| d2 < bd)
        {
            best = Some((d2, i as u32));
        }
    }
    best.map(|(_, i)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::Rng;

    fn random_ssps(n: usize, seed: u64, dup: bool) -> Vec<Ssp> {
        let mut s = Rng::new(seed, 0, 0);
        (0..n)
            .map(|i| {
                let mut pos = [s.next_f32(), s.next_f32(), s.next_f32()];
                if dup && i % 3 == 0 {
                    pos = [0.5, 0.5, 0.5];
                }
                // Normals: one of six axis directions, as on the walls of a box.
                let k = (s.next_f32() * 6.0) as usize % 6;
                let mut normal = [0.0; 3];
                normal[k / 2] = if k.is_multiple_of(2) { 1.0 } else { -1.0 };
                Ssp {
                    pos,
                    normal,
                    triangle: 0,
                    cell: i as u32,
                }
            })
            .collect()
    }

    #[test]
    fn left_balanced_sizes() {
        // m = left + 1 + right, and both subtrees are left-balanced shapes.
        assert_eq!(left_size(1), 0);
        assert_eq!(left_size(2), 1);
        assert_eq!(left_size(3), 1);
        assert_eq!(left_size(4), 2);
        assert_eq!(left_size(5), 3);
        assert_eq!(left_size(6), 3);
        assert_eq!(left_size(7), 3);
        assert_eq!(left_size(8), 4);
    }

    #[test]
    fn every_ssp_is_in_the_tree_once() {
        for n in [0, 1, 2, 3, 10, 1000, 1023, 1024, 1025] {
            let ssps = random_ssps(n, n as u64, false);
            let nodes = build_kdtree(&ssps);
            let mut seen: Vec<u32> = nodes.iter().map(|k| k.ssp).collect();
            seen.sort();
            assert_eq!(seen, (0..n as u32).collect::<Vec<_>>());
            for (i, k) in nodes.iter().enumerate() {
                assert_eq!(k.axis == LEAF, 2 * i + 1 >= n, "node {i} of {n}");
            }
        }
    }

    #[test]
    fn kdtree_matches_linear_scan() {
        for (n, dup) in [(1, false), (7, false), (500, false), (5000, true)] {
            let ssps = random_ssps(n, 17 + n as u64, dup);
            let nodes = build_kdtree(&ssps);
            let tree = KdTree::new(&nodes, &ssps);
            let mut s = Rng::new(99, 0, 0);
            for max_dist in [0.05f32, 0.2, 10.0] {
                let rule = CellRule {
                    normal_cos: 0.8,
                    plane_slope: 0.5,
                    max_dist,
                };
                for _ in 0..3000 {
                    let q = Vec3::new(s.next_f32(), s.next_f32(), s.next_f32());
                    let k = (s.next_f32() * 6.0) as usize % 6;
                    let mut nq = Vec3::ZERO;
                    nq[k / 2] = if k.is_multiple_of(2) { 1.0 } else { -1.0 };
                    let a = tree.nearest_compatible(q, nq, &rule);
                    let b = nearest_compatible_linear(&ssps, q, nq, &rule);
                    // Seeds (some compatible, some not, some the answer,
                    // one out of range) change the speed, never the answer.
                    if n > 0 {
                        let r = |s: &mut Rng| (s.next_f32() * n as f32) as u32 % n as u32;
                        let seeds = [
                            r(&mut s),
                            r(&mut s),
                            a.unwrap_or(0),
                            b.unwrap_or(0),
                            n as u32,
                        ];
                        for k in 0..seeds.len() {
                            let c = tree.nearest_compatible_from(q, nq, &rule, &seeds[k..]);
                            assert_eq!(c, a, "n {n} q {q:?} seeds {:?}", &seeds[k..]);
                        }
                    }
                    // Equal distance ties may resolve to different SSPs only
                    // when they sit at the same distance.
                    match (a, b) {
                        (Some(a), Some(b)) if a != b => {
                            let da = (q - Vec3::from(ssps[a as usize].pos)).length_squared();
                            let db = (q - Vec3::from(ssps[b as usize].pos)).length_squared();
                            assert_eq!(da, db, "n {n} q {q:?}");
                        }
                        (a, b) => assert_eq!(a, b, "n {n} q {q:?}"),
                    }
                }
            }
        }
    }

    #[test]
    fn seeded_queries_are_certified_where_the_seed_is_near() {
        // A floor of SSPs facing up, and 1 cm under it a board's underside
        // of SSPs facing down (they crowd each SSP's plain neighbours but
        // no query accepts both).
        let mut ssps = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                for (y, ny) in [(0.0, 1.0), (-0.01, -1.0)] {
                    ssps.push(Ssp {
                        pos: [i as f32 * 0.1, y, j as f32 * 0.1],
                        normal: [0.0, ny, 0.0],
                        ..Ssp::default()
                    });
                }
            }
        }
        let nodes = build_kdtree(&ssps);
        let tree = KdTree::new(&nodes, &ssps);
        let rule = CellRule {
            normal_cos: 0.8,
            plane_slope: 0.5,
            max_dist: 1.0,
        };
        let mut r = Rng::new(5, 0, 0);
        let mut certified = 0;
        for _ in 0..2000 {
            let q = Vec3::new(r.next_f32() * 1.9, 0.0, r.next_f32() * 1.9);
            let up = Vec3::Y;
            let truth = nearest_compatible_linear(&ssps, q, up, &rule);
            let seed = truth.expect("a compatible SSP is near");
            // The answer itself, or an SSP a little way off, as the seed.
            let near = (seed as usize + 2 * (r.next_u64() % 3) as usize) % ssps.len();
            for s in [seed, near as u32] {
                let d2 = rule.accepts(q, up, Vec3::from(ssps[s as usize].pos), up);
                if let Some(d2) = d2
                    && tree.certificate((d2, s), &rule).is_some()
                {
                    certified += 1;
                }
                assert_eq!(tree.nearest_compatible_from(q, up, &rule, &[s]), truth);
            }
            // Queries from below: the board's SSPs, the same way.
            let below = Vec3::new(q.x, -0.01, q.z);
            let truth = nearest_compatible_linear(&ssps, below, -up, &rule);
            let seed = truth.expect("a compatible SSP is near");
            assert_eq!(
                tree.nearest_compatible_from(below, -up, &rule, &[seed]),
                truth
            );
        }
        // Most queries seeded with their answer are certified, despite the
        // board's SSPs 1 cm away.
        assert!(certified > 2000, "only {certified} of 4000 certified");

        // Scattered SSPs, each query seeded with one of its few nearest
        // compatible ones: a seed that is not the answer, near enough to
        // be certified where the rule were loose, must not be.
        let mut scattered = Vec::new();
        for _ in 0..600 {
            let ny = if r.next_f32() < 0.7 { 1.0 } else { -1.0 };
            scattered.push(Ssp {
                pos: [r.next_f32() * 2.0, 0.0, r.next_f32() * 2.0],
                normal: [0.0, ny, 0.0],
                ..Ssp::default()
            });
        }
        let nodes = build_kdtree(&scattered);
        let tree = KdTree::new(&nodes, &scattered);
        let mut near = Vec::new();
        for _ in 0..3000 {
            let q = Vec3::new(r.next_f32() * 2.0, 0.0, r.next_f32() * 2.0);
            let truth = nearest_compatible_linear(&scattered, q, Vec3::Y, &rule);
            tree.k_nearest_compatible(q, Vec3::Y, &rule, 5, &mut near);
            for &(_, seed) in &near {
                let got = tree.nearest_compatible_from(q, Vec3::Y, &rule, &[seed]);
                assert_eq!(got, truth, "q {q:?} seed {seed}");
            }
        }
    }

    #[test]
    fn k_nearest_matches_a_sorted_linear_scan() {
        let ssps = random_ssps(3000, 7, true);
        let nodes = build_kdtree(&ssps);
        let tree = KdTree::new(&nodes, &ssps);
        let rule = CellRule {
            normal_cos: 0.8,
            plane_slope: 0.5,
            max_dist: 0.3,
        };
        let mut s = Rng::new(3, 0, 0);
        let mut out = Vec::new();
        for _ in 0..500 {
            let q = Vec3::new(s.next_f32(), s.next_f32(), s.next_f32());
            let k6 = (s.next_f32() * 6.0) as usize % 6;
            let mut nq = Vec3::ZERO;
            nq[k6 / 2] = if k6.is_multiple_of(2) { 1.0 } else { -1.0 };
            tree.k_nearest_compatible(q, nq, &rule, 7, &mut out);
            let mut all: Vec<(f32, u32)> = ssps
                .iter()
                .enumerate()
                .filter_map(|(i, sp)| {
                    rule.accepts(q, nq, Vec3::from(sp.pos), Vec3::from(sp.normal))
                        .map(|d| (d, i as u32))
                })
                .collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            all.truncate(7);
            assert_eq!(out, all);
        }
    }

    #[test]
    fn other_side_of_a_thin_wall_is_never_chosen() {
        // A wall at x = 0.5 with SSPs on both sides, densely on the far side.
        let mut ssps = Vec::new();
        for i in 0..100 {
            let y = i as f32 / 100.0;
            ssps.push(Ssp {
                pos: [0.5, y, 0.5],
                normal: [1.0, 0.0, 0.0],
                triangle: 0,
                cell: ssps.len() as u32,
            });
        }
        ssps.push(Ssp {
            pos: [0.5, 0.9, 0.9],
            normal: [-1.0, 0.0, 0.0],
            triangle: 0,
            cell: ssps.len() as u32,
        });
        let nodes = build_kdtree(&ssps);
        let tree = KdTree::new(&nodes, &ssps);
        let rule = CellRule {
            normal_cos: 0.8,
            plane_slope: 0.5,
            max_dist: 10.0,
        };
        let q = Vec3::new(0.5, 0.3, 0.5);
        assert_eq!(
            tree.nearest_compatible(q, Vec3::new(-1.0, 0.0, 0.0), &rule),
            Some(100)
        );
        // A parallel surface below (offset along the normal) is rejected
        // within the reach of a cell: at 0.2 off the plane, SSPs closer
        // than 0.3 are all steeper than the slope allows.
        let near = CellRule {
            max_dist: 0.3,
            ..rule
        };
        let q2 = Vec3::new(0.3, 0.5, 0.5);
        assert_eq!(tree.nearest_compatible(q2, Vec3::X, &near), None);
        // Farther along the plane the slope is shallow enough.
        assert!(tree.nearest_compatible(q2, Vec3::X, &rule).is_some());
    }
}
