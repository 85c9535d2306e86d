//! The light tree: a binary tree over the VPLs in Morton order, each node
//! the aggregate of a run of consecutive VPLs ([`LightNode`]), from which
//! every cell picks its *cut* (the nodes that stand for its fully visible
//! VPLs within the cut error; see `lightsets::cut`).
//!
//! Layout: the leaves first (node `i` is VPL `i`), then level by level the
//! parents of consecutive pairs of the level below (an odd last node gets a
//! parent of its own, which is a copy of it), up to the single root, which
//! is the last node. A node's VPLs are `first .. first + count`.
//!
//! A node's position is that of one of its VPLs, its *representative*
//! (Lightcuts' choice): each parent takes one of its children's with
//! probability proportional to their power, drawn from a counter-based hash
//! of the node's range, so VPL `i` represents a node with probability
//! `power_i / power`. Seen from a point, the representative's `1/d^2` is
//! then the node's exact `sum power_i / d_i^2 / power` in expectation: the
//! cut's errors have either sign and cancel in a sum, where a centroid
//! (always too far on average, as `1/d^2` is convex) would darken every
//! cluster.

use glam::{DVec3, Vec3};
use lls_core::light::leaf_node;
use lls_core::records::{LightNode, Vpl};
use lls_core::sampling::hash3;

/// The light tree's nodes and the offset of each level.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LightTree {
    /// Every node, leaves first, the root last.
    pub nodes: Vec<LightNode>,
    /// Index of each level's first node (level 0: the leaves).
    pub levels: Vec<u32>,
}

impl LightTree {
    /// The tree over `vpls` (which should be in Morton order, so that a
    /// node's VPLs are close together).
    pub fn build(vpls: &[Vpl], seed: u64) -> LightTree {
        let mut nodes: Vec<LightNode> = (0u32..).zip(vpls).map(|(i, v)| leaf_node(i, v)).collect();
        let mut levels = vec![0u32];
        let mut start = 0usize;
        let mut len = nodes.len();
        while len > 1 {
            levels.push(nodes.len() as u32);
            for k in (0..len).step_by(2) {
                let left = start + k;
                let node = if k + 1 < len {
                    merge(&nodes[left], &nodes[left + 1], seed)
                } else {
                    nodes[left]
                };
                nodes.push(node);
            }
            start += len;
            len = len.div_ceil(2);
        }
        LightTree { nodes, levels }
    }

    /// The root's index (none without VPLs).
    pub fn root(&self) -> Option<u32> {
        self.nodes.len().checked_sub(1).map(|i| i as u32)
    }

    /// The children of node `n` (none for a leaf; one for an odd last node,
    /// whose parent copies it).
    pub fn children(&self, n: u32) -> impl Iterator<Item = u32> + '_ {
        let level = self.levels.partition_point(|&start| start <= n) - 1;
        let (lo, hi) = if level == 0 {
            (0, 0)
        } else {
            let below = self.levels[level - 1];
            let start = self.levels[level];
            let k = n - start;
            let first = below + 2 * k;
            (first, (first + 2).min(start))
        };
        lo..hi
    }
}

/// The parent of two adjacent nodes: the representative of one of them,
/// drawn by power (see the module's documentation), from a hash of the
/// first VPL and the number of both's VPLs (so the same VPLs give the same
/// parent, which `lightsets::cut`'s restricted trees rely on).
pub(crate) fn merge(a: &LightNode, b: &LightNode, seed: u64) -> LightNode {
    let (wa, wb) = (f64::from(a.power), f64::from(b.power));
    let key = u64::from(a.first) << 32 | u64::from(a.count + b.count);
    let u = (hash3(seed, LIGHT_TREE_STREAM, key) >> 11) as f64 / (1u64 << 53) as f64;
    let take_a = if wa + wb > 0.0 {
        u * (wa + wb) < wa
    } else {
        u < 0.5
    };
    let pos = Vec3::from(if take_a { a.pos } else { b.pos }).as_dvec3();
    let (pa, pb) = (Vec3::from(a.pos).as_dvec3(), Vec3::from(b.pos).as_dvec3());
    // A ball about the representative holding both children's balls,
    // rounded up a little for the f32 arithmetic.
    let ra = pos.distance(pa) + f64::from(a.radius);
    let rb = pos.distance(pb) + f64::from(b.radius);
    let radius = (ra.max(rb) * (1.0 + 1e-6)) as f32;
    let mut flux_normal = [[0.0f32; 3]; 3];
    for (c, out) in flux_normal.iter_mut().enumerate() {
        let s = DVec3::from(a.flux_normal[c].map(f64::from))
            + DVec3::from(b.flux_normal[c].map(f64::from));
        *out = s.as_vec3().to_array();
    }
    LightNode {
        pos: pos.as_vec3().to_array(),
        radius,
        flux_normal,
        power: a.power + b.power,
        first: a.first,
        count: a.count + b.count,
    }
}

/// The stream of the representatives' draws.
const LIGHT_TREE_STREAM: u64 = 4;

#[cfg(test)]
mod tests {
    use super::*;
    use lls_core::sampling::Rng;
    use lls_core::scene::luminance;

    fn vpls(n: usize) -> Vec<Vpl> {
        let mut r = Rng::new(3, 0, 0);
        (0..n)
            .map(|_| {
                let n = Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5)
                    .normalize();
                Vpl {
                    pos: [r.next_f32(), r.next_f32(), r.next_f32()],
                    pos_err: [1e-7; 3],
                    normal: n.to_array(),
                    flux: [r.next_f32(), r.next_f32(), r.next_f32()],
                    ..Vpl::default()
                }
            })
            .collect()
    }

    #[test]
    fn every_node_aggregates_its_range_of_vpls() {
        for n in [1usize, 2, 3, 7, 8, 100] {
            let v = vpls(n);
            let t = LightTree::build(&v, 1);
            let root = t.root().unwrap();
            assert_eq!(t.nodes[root as usize].count as usize, n);
            for (i, node) in t.nodes.iter().enumerate() {
                let range = &v[node.first as usize..(node.first + node.count) as usize];
                for vp in range {
                    let d = (Vec3::from(vp.pos) - Vec3::from(node.pos)).length();
                    assert!(
                        d <= node.radius * 1.0001 + 1e-6,
                        "node {i}: {d} > {}",
                        node.radius
                    );
                }
                assert!(
                    range.iter().any(|vp| vp.pos == node.pos),
                    "node {i}: the representative is not one of its VPLs"
                );
                let power: f32 = range.iter().map(|vp| luminance(vp.flux)).sum();
                assert!((power - node.power).abs() <= 1e-4 * power.max(1.0));
                for c in 0..3 {
                    let sum = range
                        .iter()
                        .fold(Vec3::ZERO, |s, vp| s + Vec3::from(vp.normal) * vp.flux[c]);
                    assert!((sum - Vec3::from(node.flux_normal[c])).length() < 1e-4);
                }
                // The children tile the node's range.
                let kids: Vec<u32> = t.children(i as u32).collect();
                if node.count > 1 {
                    assert!(
                        !kids.is_empty(),
                        "node {i} of {} VPLs has no children",
                        node.count
                    );
                }
                let mut at = node.first;
                for k in kids {
                    assert_eq!(t.nodes[k as usize].first, at);
                    at += t.nodes[k as usize].count;
                }
                if node.count > 1 {
                    assert_eq!(at, node.first + node.count);
                }
            }
        }
        assert_eq!(LightTree::build(&[], 1).root(), None);
    }

    #[test]
    fn representatives_are_drawn_by_power() {
        // Two VPLs of power 1 and 3: over many seeds, the second represents
        // their parent three times as often.
        let mut v = vpls(2);
        v[0].flux = [1.0; 3];
        v[1].flux = [3.0; 3];
        let n = 4000;
        let second = (0..n)
            .filter(|&s| LightTree::build(&v, s).nodes[2].pos == v[1].pos)
            .count();
        let f = second as f64 / n as f64;
        assert!((f - 0.75).abs() < 0.03, "{f}");
    }

    #[test]
    fn a_leaf_is_its_vpl() {
        let v = vpls(5);
        let t = LightTree::build(&v, 1);
        for (i, vp) in v.iter().enumerate() {
            let node = t.nodes[i];
            assert_eq!((node.first, node.count), (i as u32, 1));
            assert_eq!(node.pos, vp.pos);
            assert_eq!(t.children(i as u32).count(), 0);
        }
    }
}
