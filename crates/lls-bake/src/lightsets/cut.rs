//! A cell's cut: the light-tree nodes that stand for its fully visible VPLs
//! (Lightcuts, Walter et al. 2005, with the bound taken over the cell), and
//! the cell's clamp distance.
//!
//! The cut covers exactly the fully visible VPLs: it is made of nodes of
//! the light tree restricted to them ([`restrict`]: each node stands for
//! its fully visible VPLs only).
//! Starting at the root, a node is kept if its aggregate (see
//! [`LightNode`]; the cache stores it as a [`CutAggregate`])
//! matches the exact sum of its VPLs, at every sample point of the cell and
//! on a ring at the cell's reach, to within `eps` of that sum (or of
//! [`NEGLIGIBLE`] of the cell's total there, for nodes that hardly matter);
//! otherwise its children are tried. Holding each node to its own value
//! rather than to the total, as Lightcuts does, matters because the errors
//! of many nodes add up: measured, a bound of 1 % of the total per node
//! darkened the Cornell box by 2 %. Leaves are exact, so `eps = 0` gives
//! every fully visible VPL its own entry.
//!
//! The clamp distance of a cell follows the density of the VPLs it sees:
//! the distance from its SSP to the [`CLAMP_NEIGHBOURS`]-th nearest of them
//! (the farthest, where it sees fewer), bounded by [`MIN_CLAMP`] and
//! [`MAX_CLAMP`] times the scene radius. With
//! more VPLs it shrinks, so the clamp's share of the light (restored by
//! render's compensation) goes to zero as the VPL count grows.

use super::Partial;
use crate::cells::SidePoint;
use crate::tree::LightTree;
use glam::Vec3;
use lls_core::light::{Clamps, Coupling, node_terms_clamped};
use lls_core::records::{CutAggregate, LightNode, Vpl};
use lls_core::scene::luminance;

/// The neighbour whose distance is a cell's clamp distance.
pub const CLAMP_NEIGHBOURS: usize = 16;

/// The neighbour among the VPLs on lights whose distance is a cell's clamp
/// distance for direct light.
pub const LIGHT_CLAMP_NEIGHBOURS: usize = 4;

/// Smallest clamp distance, relative to the scene radius.
pub const MIN_CLAMP: f32 = 1e-4;

/// Largest clamp distance, relative to the scene radius.
pub const MAX_CLAMP: f32 = 0.15;

/// A node of a cell's cut with its expected contribution over the cell
/// (the mean over the sample points of its VPLs' exact sum, luminance).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct CutNode {
    pub node: u32,
    pub expected: f32,
}

/// The clamp distances of a cell whose SSP is at `ssp` and which sees the
/// VPLs `full` (indices) and `partial`: for the VPLs on reflectors, the
/// distance to the [`CLAMP_NEIGHBOURS`]-th nearest of all it sees (the
/// farthest, where it sees fewer); for the VPLs on lights, the distance to
/// the [`LIGHT_CLAMP_NEIGHBOURS`]-th nearest of those on lights, at most
/// the first. `scene_radius` bounds both. With `reflectors_only` (direct
/// light from the emitters, where render gathers no VPL on a light) the
/// first counts only the VPLs on reflectors.
pub(super) fn cell_clamps(
    ssp: Vec3,
    vpls: &[Vpl],
    full: &[u32],
    partial: &[Partial],
    scene_radius: f32,
    reflectors_only: bool,
) -> (f32, f32) {
    let seen = || {
        full.iter()
            .copied()
            .chain(partial.iter().map(|e| e.vpl))
            .filter_map(|i| vpls.get(i as usize))
    };
    let dist = |v: &Vpl| (Vec3::from(v.pos) - ssp).length();
    let mut all: Vec<f32> = seen()
        .filter(|v| !reflectors_only || v.kind != lls_core::records::VPL_ON_LIGHT)
        .map(dist)
        .collect();
    let mut lights: Vec<f32> = seen()
        .filter(|v| v.kind == lls_core::records::VPL_ON_LIGHT)
        .map(dist)
        .collect();
    let (lo, hi) = (MIN_CLAMP * scene_radius, MAX_CLAMP * scene_radius);
    let reflect = kth_nearest(&mut all, CLAMP_NEIGHBOURS).map_or(hi, |d| d.clamp(lo, hi));
    let light =
        kth_nearest(&mut lights, LIGHT_CLAMP_NEIGHBOURS).map_or(reflect, |d| d.clamp(lo, reflect));
    (reflect, light)
}

/// The `k`-th smallest of `d` (the largest, where there are fewer).
fn kth_nearest(d: &mut [f32], k: usize) -> Option<f32> {
    let k = k.min(d.len()).checked_sub(1)?;
    Some(*d.select_nth_unstable_by(k, f32::total_cmp).1)
}

/// Luminance contribution of a node's aggregate at `(x, n)`: the exact one
/// of a leaf.
/// Points on a ring of radius `r` about the SSP in its tangent plane (with
/// its normal), where render may shade through the cell though no sample
/// fell there.
pub(super) fn reach_points(ssp: &SidePoint, r: f32) -> impl Iterator<Item = SidePoint> + '_ {
    let (t, b) = lls_core::sampling::orthonormal_basis(ssp.normal);
    (0..RING).map(move |k| {
        let a = std::f32::consts::TAU * k as f32 / RING as f32;
        let mut x = *ssp;
        x.point.p += (t * a.cos() + b * a.sin()) * r;
        x
    })
}

/// A node below this share of the total is held to `eps` of the share
/// rather than of its own value (measured on the Cornell box at `eps`
/// 0.05: 1e-3 gives 2.7x fewer nodes than VPLs at a mean ratio of 0.9994
/// and an RMS error of 0.5 % against the exact sum at camera points, 1e-2
/// 3.9x at 0.9971 and 0.65 %, 3e-2 4.7x at 0.9928 and 1.2 %).
const NEGLIGIBLE: f64 = 1e-2;

/// Points of the ring of [`reach_points`].
const RING: usize = 8;

/// Per partly visible VPL, the mean over the cell's sample points `pts` of
/// its clamped geometry term (0 where it does not face a point): with its
/// visible fraction, render's control variate for it.
pub(super) fn mean_geometry(
    vpls: &[Vpl],
    pts: &[SidePoint],
    partial: &[Partial],
    clamps: &Clamps,
) -> Vec<f32> {
    partial
        .iter()
        .map(|e| {
            let v = &vpls[e.vpl as usize];
            let (y, ny) = (Vec3::from(v.pos), Vec3::from(v.normal));
            let sum: f64 = pts
                .iter()
                .filter_map(|x| {
                    Coupling::new(x.point.p, x.normal, y, ny).geometry(clamps.sq(e.vpl))
                })
                .map(f64::from)
                .sum();
            (sum / pts.len().max(1) as f64) as f32
        })
        .collect()
}

/// Luminance of what render adds for `node` at `(x, n)`: its terms per
/// channel ([`node_terms`]), so a leaf is exact.
#[inline]
fn node_at(node: &LightNode, x: Vec3, n: Vec3, clamps: &Clamps) -> f64 {
    f64::from(luminance(node_terms_clamped(node, x, n, clamps)))
}

/// A cell's cut: its nodes, in the order of their first VPL, and the
/// aggregates among them.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Cut {
    /// The nodes: a VPL alone is its index (`< |vpls|`); an aggregate is
    /// `|vpls| + i` for `aggregates[i]`.
    pub nodes: Vec<CutNode>,
    /// The aggregate nodes of the cut, each standing for two or more of the
    /// cell's fully visible VPLs.
    pub aggregates: Vec<CutAggregate>,
    /// The cell's cut scale ([`CellInfo::cut_scale`]): the exact sum of
    /// its fully visible VPLs over the cell's points divided by the cut's
    /// (1 for a cut of VPLs alone, or where either is 0), within
    /// [`SCALE_RANGE`].
    ///
    /// [`CellInfo::cut_scale`]: lls_core::records::CellInfo::cut_scale
    pub scale: f32,
}

/// The bounds of a cut's scale. Each node is within `eps` of its VPLs'
/// exact sum at every point, so the scale is within `1 / (1 ± eps)` of 1
/// but where nodes below [`NEGLIGIBLE`] of the total add up; the bound
/// only keeps a degenerate cell from scaling its light by much.
pub(super) const SCALE_RANGE: (f32, f32) = (0.5, 2.0);

impl Default for Cut {
    /// The empty cut (unscaled).
    fn default() -> Cut {
        Cut {
            nodes: Vec::new(),
            aggregates: Vec::new(),
            scale: 1.0,
        }
    }
}

/// The cut of a cell with sample points `pts` over its fully visible VPLs
/// `full` (sorted VPL indices), with the geometry term clamped as `clamps`
/// says, from the light tree over all VPLs (`tree`, representatives drawn
/// with `seed`) restricted to those VPLs ([`restrict`]); the nodes come in
/// the order of their first VPL, none mixes the VPLs on lights with the
/// others.
///
/// Over the tree itself a node could stand for the cell's VPLs only where
/// all of them are fully visible from it, and where a cell sees some VPLs
/// of a region fully and others partly (most cells) the cut fell apart
/// into single VPLs: on the Cornell box 453 nodes per cell at a bound of
/// 0.05 against 304 over the restricted tree at 0.03, for the same error.
pub(super) fn build_cut(
    tree: &LightTree,
    vpls: &[Vpl],
    pts: &[SidePoint],
    full: &[u32],
    clamps: &Clamps,
    eps: f32,
    seed: u64,
) -> Cut {
    let mut cut = Cut::default();
    let Some(root) = tree.root() else {
        return cut;
    };
    let mut nodes = Vec::with_capacity(2 * full.len());
    let Some(top) = restrict(tree, vpls, root, full, 0..full.len(), seed, &mut nodes) else {
        return cut;
    };
    let exact = ExactSums::new(vpls, pts, full, clamps);
    // The VPLs on lights come first.
    let split = full.partition_point(|&v| v < clamps.lights);
    // The cut's sum over every point: leaves exactly, aggregates as
    // accepted.
    let mut cut_sum = 0.0f64;
    let mut stack = vec![top];
    while let Some(k) = stack.pop() {
        let r = &nodes[k];
        let (lo, hi) = (r.span.start, r.span.end);
        let mixed = lo < split && hi > split;
        // (The stored form keeps every field the test reads: the position,
        // the normal sums and the first VPL.)
        let vpl = r.node.count == 1;
        // Accepted: with its sum over the points where it is an aggregate
        // (a VPL's is its exact sum).
        let accepted = match (mixed, vpl) {
            (true, _) => None,
            (false, true) => Some(None),
            (false, false) => exact.accepts(&r.node, pts, lo, hi, clamps, eps).map(Some),
        };
        if let Some(approx) = accepted {
            let mean = exact.mean(lo, hi);
            cut_sum += approx.unwrap_or(mean * pts.len() as f64);
            let index = if vpl {
                r.node.first
            } else {
                cut.aggregates.push(CutAggregate::new(&r.node));
                (vpls.len() + cut.aggregates.len() - 1) as u32
            };
            cut.nodes.push(CutNode {
                node: index,
                expected: mean as f32,
            });
            continue;
        }
        // Children in reverse, so that the cut comes out in order.
        if let Some((a, b)) = r.kids {
            stack.push(b);
            stack.push(a);
        }
    }
    if !cut.aggregates.is_empty() {
        let exact_sum: f64 = exact.totals.iter().sum();
        let scale = (exact_sum / cut_sum) as f32;
        if scale.is_finite() && scale > 0.0 {
            cut.scale = scale.clamp(SCALE_RANGE.0, SCALE_RANGE.1);
        }
    }
    cut
}

/// A node of the light tree restricted to a cell's fully visible VPLs: the
/// aggregate of its fully visible VPLs, which are `full[span]`, and its two
/// restricted children (none for a VPL).
struct Restricted {
    node: LightNode,
    span: std::ops::Range<usize>,
    kids: Option<(usize, usize)>,
}

/// Tree node `n` restricted to the VPLs `full[span]` (those of `full` it
/// holds), pushed after its restricted descendants onto `out`; returns its
/// index there, or `None` where it holds none. A node with VPLs in one
/// child only is that child's restriction, so every restricted node but a
/// VPL has two children; its aggregate is [`tree::merge`]'s of theirs, a
/// function of its VPLs alone (the representative is drawn from their
/// first index and number), so two cells that see the same VPLs of a node
/// fully get the same aggregate, which the cache then stores once.
///
/// [`tree::merge`]: crate::tree::merge
fn restrict(
    tree: &LightTree,
    vpls: &[Vpl],
    n: u32,
    full: &[u32],
    span: std::ops::Range<usize>,
    seed: u64,
    out: &mut Vec<Restricted>,
) -> Option<usize> {
    if span.is_empty() {
        return None;
    }
    let mut kids = tree.children(n);
    let (Some(a), b) = (kids.next(), kids.next()) else {
        // A leaf: the VPL itself.
        let i = full[span.start];
        out.push(Restricted {
            node: lls_core::light::leaf_node(i, &vpls[i as usize]),
            span,
            kids: None,
        });
        return Some(out.len() - 1);
    };
    let Some(b) = b else {
        return restrict(tree, vpls, a, full, span, seed, out);
    };
    let first_b = tree.nodes[b as usize].first;
    let mid = span.start + full[span.clone()].partition_point(|&v| v < first_b);
    let ra = restrict(tree, vpls, a, full, span.start..mid, seed, out);
    let rb = restrict(tree, vpls, b, full, mid..span.end, seed, out);
    match (ra, rb) {
        (Some(x), None) | (None, Some(x)) => Some(x),
        (None, None) => None,
        (Some(x), Some(y)) => {
            let node = crate::tree::merge(&out[x].node, &out[y].node, seed);
            out.push(Restricted {
                node,
                span,
                kids: Some((x, y)),
            });
            Some(out.len() - 1)
        }
    }
}

/// The exact luminance contributions of a cell's fully visible VPLs at its
/// sample points, as running sums over the VPLs (in their order) per point.
struct ExactSums {
    /// `sums[s * (m + 1) + k]`: sum over the first `k` VPLs at point `s`.
    sums: Vec<f64>,
    /// Number of VPLs.
    m: usize,
    /// Per point, the total and the threshold scale.
    totals: Vec<f64>,
}

impl ExactSums {
    fn new(vpls: &[Vpl], pts: &[SidePoint], full: &[u32], clamps: &Clamps) -> ExactSums {
        let m = full.len();
        let mut sums = Vec::with_capacity(pts.len() * (m + 1));
        let mut totals = Vec::with_capacity(pts.len());
        for x in pts {
            let mut acc = 0.0f64;
            sums.push(acc);
            for &i in full {
                let v = &vpls[i as usize];
                let c = Coupling::new(x.point.p, x.normal, Vec3::from(v.pos), Vec3::from(v.normal));
                if let Some(g) = c.geometry(clamps.sq(i)) {
                    acc += f64::from(luminance(v.flux)) * f64::from(g);
                }
                sums.push(acc);
            }
            totals.push(acc);
        }
        ExactSums { sums, m, totals }
    }

    /// The exact sum over VPLs `lo..hi` (of `full`) at point `s`.
    #[inline]
    fn range(&self, s: usize, lo: usize, hi: usize) -> f64 {
        let row = s * (self.m + 1);
        self.sums[row + hi] - self.sums[row + lo]
    }

    /// The mean over the points of the sum over `lo..hi`.
    fn mean(&self, lo: usize, hi: usize) -> f64 {
        let n = self.totals.len().max(1);
        (0..self.totals.len())
            .map(|s| self.range(s, lo, hi))
            .sum::<f64>()
            / n as f64
    }

    /// Does `node`'s aggregate (its VPLs are `full[lo..hi]`) match their
    /// exact sum at every point to within `eps` of the point's total (or of
    /// a tenth of the mean total, where a point's own is smaller)? If so,
    /// the aggregate's sum over the points.
    fn accepts(
        &self,
        node: &LightNode,
        pts: &[SidePoint],
        lo: usize,
        hi: usize,
        clamps: &Clamps,
        eps: f32,
    ) -> Option<f64> {
        if !(eps > 0.0) {
            return None;
        }
        let mean_total = self.totals.iter().sum::<f64>() / self.totals.len().max(1) as f64;
        let mut sum = 0.0;
        for (s, x) in pts.iter().enumerate() {
            let approx = node_at(node, x.point.p, x.normal, clamps);
            let exact = self.range(s, lo, hi);
            let total = self.totals[s].max(0.1 * mean_total);
            let tol = f64::from(eps) * exact.max(NEGLIGIBLE * total);
            if !((approx - exact).abs() <= tol) {
                return None;
            }
            sum += approx;
        }
        Some(sum)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lightsets::testing::side_point as point;
    use lls_core::sampling::Rng;

    /// A cell on the floor near the origin, VPLs on a ceiling at height 2
    /// facing down, in Morton-like (x) order.
    fn setup(n: usize) -> (Vec<Vpl>, Vec<SidePoint>) {
        let mut r = Rng::new(1, 0, 0);
        let mut vpls: Vec<Vpl> = (0..n)
            .map(|_| Vpl {
                pos: [r.next_f32() * 8.0 - 4.0, 2.0, r.next_f32() * 8.0 - 4.0],
                normal: [0.0, -1.0, 0.0],
                flux: [r.next_f32(), r.next_f32(), 0.5],
                ..Vpl::default()
            })
            .collect();
        vpls.sort_by(|a, b| a.pos[0].total_cmp(&b.pos[0]));
        let pts = (0..25)
            .map(|i| {
                let (x, z) = ((i % 5) as f32 * 0.05, (i / 5) as f32 * 0.05);
                point(Vec3::new(x, 0.0, z), Vec3::Y)
            })
            .collect();
        (vpls, pts)
    }

    /// The node a cut entry stands for (a VPL, or one of the cut's
    /// aggregates, as render reads them).
    fn cut_node(vpls: &[Vpl], cut: &Cut, c: &CutNode) -> LightNode {
        let aggregates = &cut.aggregates;
        lls_core::light::light_node(c.node, vpls, aggregates).unwrap()
    }

    fn cut_sum(vpls: &[Vpl], cut: &Cut, x: &SidePoint, clamps: &Clamps) -> f64 {
        cut.nodes
            .iter()
            .map(|c| node_at(&cut_node(vpls, cut, c), x.point.p, x.normal, clamps))
            .sum()
    }

    const CLAMPS: Clamps = Clamps {
        reflect: 1e-2,
        light: 1e-2,
        lights: 0,
    };

    /// The fully visible VPLs each node of `cut` stands for, from the tree
    /// over `full` (the VPLs a node covers are a run of `full`).
    fn covered(vpls: &[Vpl], cut: &Cut, full: &[u32]) -> Vec<u32> {
        cut.nodes
            .iter()
            .flat_map(|c| {
                let n = cut_node(vpls, cut, c);
                let at = full.iter().position(|&v| v == n.first).unwrap();
                full[at..at + n.count as usize].to_vec()
            })
            .collect()
    }

    #[test]
    fn a_cut_covers_exactly_the_fully_visible_vpls_and_is_within_its_bound() {
        let (vpls, pts) = setup(500);
        let tree = LightTree::build(&vpls, 1);
        // The VPLs of one region (a run in their order) are not fully
        // visible, and a few scattered others.
        let full: Vec<u32> = (0..vpls.len() as u32)
            .filter(|&i| !(100..180).contains(&i) && i % 37 != 5)
            .collect();
        for eps in [0.0f32, 0.01, 0.05] {
            let cut = build_cut(&tree, &vpls, &pts, &full, &CLAMPS, eps, 1);
            // Each VPL once, in order (so the nodes come in tree order).
            assert_eq!(covered(&vpls, &cut, &full), full, "eps {eps}");
            let aggregates = cut.nodes.iter().filter(|c| c.node as usize >= vpls.len());
            assert_eq!(aggregates.count(), cut.aggregates.len());
            let exact = ExactSums::new(&vpls, &pts, &full, &CLAMPS);
            for (s, x) in pts.iter().enumerate() {
                let total = exact.totals[s];
                let err = (cut_sum(&vpls, &cut, x, &CLAMPS) - total).abs();
                // Each node within eps of its own share (or of NEGLIGIBLE of
                // the total), so the whole within eps of the total and that.
                let bound = f64::from(eps) * total * (1.0 + NEGLIGIBLE * cut.nodes.len() as f64);
                assert!(err <= bound + 1e-5 * total, "eps {eps}: {err} > {bound}");
                if eps == 0.0 {
                    assert_eq!(cut.nodes.len(), full.len(), "eps 0 is every VPL alone");
                    assert!(cut.aggregates.is_empty());
                }
            }
            if eps >= 0.05 {
                assert!(
                    cut.nodes.len() * 4 < full.len() * 3,
                    "{} nodes for {} VPLs",
                    cut.nodes.len(),
                    full.len()
                );
            }
        }
    }

    #[test]
    fn the_cut_scale_makes_the_cut_exact_over_the_cells_points() {
        // A corner: VPLs on the floor (normal +y) and on a wall (normal +x),
        // interleaved in index order so that nodes mix the two, seen by a
        // cell on a slope facing the corner. A node's flux-weighted normal
        // sum weighs both walls alike at every receiver, where the exact
        // sum favours the VPLs that face it.
        let mut r = Rng::new(3, 0, 0);
        let vpls: Vec<Vpl> = (0..2000)
            .map(|i| {
                let (a, b) = (r.next_f32() * 10.0, r.next_f32() * 10.0 - 5.0);
                let (pos, normal) = if i % 2 == 0 {
                    ([a, 0.0, b], [0.0, 1.0, 0.0])
                } else {
                    ([0.0, a, b], [1.0, 0.0, 0.0])
                };
                Vpl {
                    pos,
                    normal,
                    flux: [1.0; 3],
                    ..Vpl::default()
                }
            })
            .collect();
        let pts: Vec<SidePoint> = (0..25)
            .map(|i| {
                let (u, z) = ((i % 5) as f32 * 0.2, (i / 5) as f32 * 0.2);
                point(Vec3::new(3.0 + u, 4.0, z), Vec3::NEG_Y)
            })
            .collect();
        let tree = LightTree::build(&vpls, 1);
        let full: Vec<u32> = (0..vpls.len() as u32).collect();
        let exact = ExactSums::new(&vpls, &pts, &full, &CLAMPS);
        let exact_sum: f64 = exact.totals.iter().sum();
        let cut_total =
            |cut: &Cut| -> f64 { pts.iter().map(|x| cut_sum(&vpls, cut, x, &CLAMPS)).sum() };
        let exact_cut = build_cut(&tree, &vpls, &pts, &full, &CLAMPS, 0.0, 1);
        assert_eq!(exact_cut.scale, 1.0, "a cut of VPLs alone is not scaled");
        let cut = build_cut(&tree, &vpls, &pts, &full, &CLAMPS, 0.05, 1);
        assert!(!cut.aggregates.is_empty());
        let unscaled = cut_total(&cut) / exact_sum;
        assert!(
            (unscaled - 1.0).abs() > 1e-3,
            "the aggregates are biased here: {unscaled}"
        );
        let scaled = f64::from(cut.scale) * cut_total(&cut) / exact_sum;
        assert!(
            (scaled - 1.0).abs() < 1e-5,
            "{scaled} (unscaled {unscaled})"
        );
    }

    #[test]
    fn a_cut_over_the_restricted_tree_needs_fewer_nodes_than_over_the_tree() {
        // Every third VPL is only partly visible: of the tree's own nodes
        // none above a pair holds only fully visible VPLs, and a cut of them
        // would be almost every VPL alone.
        // VPLs far enough for clusters of them to be within the bound.
        let (mut vpls, pts) = setup(600);
        for v in &mut vpls {
            v.pos[1] = 20.0;
        }
        let tree = LightTree::build(&vpls, 1);
        let full: Vec<u32> = (0..vpls.len() as u32).filter(|i| i % 3 != 0).collect();
        let cut = build_cut(&tree, &vpls, &pts, &full, &CLAMPS, 0.05, 1);
        assert_eq!(covered(&vpls, &cut, &full), full);
        assert!(
            cut.nodes.len() * 3 < full.len(),
            "{} nodes for {} VPLs",
            cut.nodes.len(),
            full.len()
        );
    }

    #[test]
    fn a_restricted_node_is_a_function_of_its_vpls_alone() {
        // Two cells that see different VPLs fully: wherever a node of the
        // tree holds the same fully visible VPLs for both, both get the same
        // aggregate (which the cache then stores once).
        let (vpls, _) = setup(400);
        let tree = LightTree::build(&vpls, 1);
        let a: Vec<u32> = (0..400).filter(|i| !(100..180).contains(i)).collect();
        let b: Vec<u32> = (0..400)
            .filter(|i| !(250..260).contains(i) && i % 53 != 7)
            .collect();
        let (mut ra, mut rb) = (Vec::new(), Vec::new());
        let root = tree.root().unwrap();
        restrict(&tree, &vpls, root, &a, 0..a.len(), 1, &mut ra).unwrap();
        restrict(&tree, &vpls, root, &b, 0..b.len(), 1, &mut rb).unwrap();
        let mut shared = 0;
        for x in ra.iter().filter(|x| x.kids.is_some()) {
            let members = &a[x.span.clone()];
            if let Some(y) = rb.iter().find(|y| &b[y.span.clone()] == members) {
                assert_eq!(x.node, y.node, "{members:?}");
                shared += 1;
            }
        }
        assert!(shared > 100, "{shared} shared nodes");
        // Every restricted node but a VPL has two children, and stands for
        // their VPLs.
        for x in &ra {
            match x.kids {
                None => assert_eq!(x.span.len(), 1),
                Some((l, r)) => {
                    assert_eq!(ra[l].span.start, x.span.start);
                    assert_eq!(ra[l].span.end, ra[r].span.start);
                    assert_eq!(ra[r].span.end, x.span.end);
                    assert_eq!(x.node.count as usize, x.span.len());
                }
            }
        }
    }

    #[test]
    fn a_cut_never_mixes_the_vpls_on_lights_with_the_others() {
        let (vpls, pts) = setup(300);
        let tree = LightTree::build(&vpls, 1);
        let full: Vec<u32> = (0..vpls.len() as u32).collect();
        let clamps = Clamps {
            lights: 77,
            ..CLAMPS
        };
        let cut = build_cut(&tree, &vpls, &pts, &full, &clamps, 0.5, 1);
        assert_eq!(covered(&vpls, &cut, &full), full);
        for c in &cut.nodes {
            let n = cut_node(&vpls, &cut, c);
            assert!(n.first >= 77 || n.first + n.count <= 77, "{n:?}");
        }
    }

    #[test]
    fn the_expected_contributions_are_the_mean_exact_sums() {
        let (vpls, pts) = setup(64);
        let tree = LightTree::build(&vpls, 1);
        let full: Vec<u32> = (0..64).collect();
        let cut = build_cut(&tree, &vpls, &pts, &full, &CLAMPS, 0.02, 1);
        let total: f64 = cut.nodes.iter().map(|c| f64::from(c.expected)).sum();
        let exact = ExactSums::new(&vpls, &pts, &full, &CLAMPS);
        let mean = exact.totals.iter().sum::<f64>() / pts.len() as f64;
        assert!((total - mean).abs() < 1e-4 * mean, "{total} vs {mean}");
        assert_eq!(
            build_cut(&tree, &vpls, &pts, &[], &CLAMPS, 0.02, 1),
            Cut::default()
        );
    }

    #[test]
    fn the_clamp_follows_the_density_of_the_vpls() {
        let (vpls, _) = setup(2000);
        let all: Vec<u32> = (0..vpls.len() as u32).collect();
        let dense = cell_clamps(Vec3::ZERO, &vpls, &all, &[], 100.0, false).0;
        let sparse = cell_clamps(Vec3::ZERO, &vpls, &all[..200], &[], 100.0, false).0;
        assert!(dense < sparse, "{dense} {sparse}");
        assert!(dense >= 2.0, "the VPLs are 2 above the cell: {dense}");
        // Too few VPLs: the farthest of them; none: the largest clamp.
        let far = all[..3]
            .iter()
            .map(|&i| Vec3::from(vpls[i as usize].pos).length())
            .fold(0.0f32, f32::max);
        assert_eq!(
            cell_clamps(Vec3::ZERO, &vpls, &all[..3], &[], 100.0, false).0,
            far
        );
        assert_eq!(
            cell_clamps(Vec3::ZERO, &vpls, &[], &[], 100.0, false),
            (MAX_CLAMP * 100.0, MAX_CLAMP * 100.0)
        );
        // The VPLs on lights get their own, nearer clamp.
        let mut mixed = vpls.clone();
        for v in &mut mixed[..100] {
            v.kind = lls_core::records::VPL_ON_LIGHT;
        }
        let (reflect, light) = cell_clamps(Vec3::ZERO, &mixed, &all, &[], 100.0, false);
        assert!(light <= reflect, "{light} > {reflect}");
    }
}
