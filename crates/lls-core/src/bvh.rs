//! Closest-hit, occlusion and all-hits queries over an obvhs compressed wide
//! BVH (CWBVH) that can live in borrowed (memory-mapped) arrays.
//!
//! The build is obvhs's PLOC + reinsertion + BVH8 collapse, run single
//! threaded so that the same triangles always give the same bytes. Tracing
//! uses obvhs's `traverse!` macro for the node walk, with two parts of our
//! own:
//!
//! - The primitive test is [`crate::ray`]'s watertight triangle test (obvhs's
//!   Möller–Trumbore leaks through shared edges).
//! - The node test is a conservative rewrite of obvhs's
//!   `CwBvhNode::intersect_ray`. obvhs clamps the box entry distance to an
//!   absolute `1e-4` (which culls every box that ends within `t < 1e-4` of
//!   the origin: whole scenes at millimetre scale) and clamps tiny direction
//!   components in `Ray::new`. Instead of rescaling rays to dodge those
//!   constants, the test here works in the node's quantisation grid (units
//!   of one cell, `e` per axis), enlarges every child box by a margin that
//!   bounds all rounding of the build and of the test itself (see
//!   [`intersect_node`]), and never produces a NaN. The margin is relative
//!   to the node, so the test is scale invariant.
//!
//! [`Tracer::new`] checks every index of the arrays once, so that queries on
//! arrays read back from a file can neither panic nor loop.
// Comparisons are written `!(x > y)` where a NaN must take the rejecting
// branch; `partial_cmp` would obscure that.
#![allow(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "negated comparisons deliberately send NaN to the rejecting branch"
)]

use std::time::Duration;

use glam::{UVec2, Vec3, Vec3A, Vec4, vec3a};
use obvhs::{
    BvhBuildParams,
    aabb::Aabb,
    cwbvh::{builder::build_cwbvh, node::CwBvhNode, node::extract_byte64},
    faststack::StackStack,
};

use crate::ray::{RayPre, Segment, SurfacePoint, TriHit, intersect_pre, shadow_segment};
use crate::records::Triangle;

/// Owned BVH as produced by the build; stored in the cache as two raw
/// arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BvhData {
    /// The CWBVH nodes; node 0 is the root (empty when there are no
    /// triangles).
    pub nodes: Vec<CwBvhNode>,
    /// Triangle index of every leaf primitive slot.
    pub prim_indices: Vec<u32>,
}

/// The build preset.
///
/// Measured with `examples/raybench.rs` (release, on a shared, loaded
/// 2-core machine): on a 2M-triangle terrain `medium_build` builds in
/// 1.5 s against 1.3 s for `fast_build` and 1.0 s for `very_fast_build`,
/// and traced closest hits at 0.39 Mray/s against 0.29 and 0.34 (one
/// thread); on the Cornell box the presets are within noise. Spatial pre-splits (`slow_build`) are ruled out:
/// they clip primitive boxes (so a leaf box need not contain its whole
/// triangle, which the conservative node test relies on) and put a triangle
/// in several leaves.
fn build_params() -> BvhBuildParams {
    BvhBuildParams::medium_build()
}

/// Builds the BVH over `tris` (deterministic: same input, same bytes; no
/// threads). Empty input gives an empty [`BvhData`]. A triangle with a
/// non-finite coordinate (which can never be hit) gets a point box at the
/// corner of the others, so the build never sees a NaN.
pub fn build_bvh(tris: &[Triangle]) -> BvhData {
    if tris.is_empty() {
        return BvhData::default();
    }
    let fallback = tris
        .iter()
        .flat_map(|t| t.v.iter())
        .map(|&v| Vec3A::from(v))
        .filter(|v| v.is_finite())
        .fold(None, |acc: Option<Vec3A>, v| {
            Some(acc.map_or(v, |a| a.min(v)))
        })
        .unwrap_or(Vec3A::ZERO);
    let aabbs: Vec<Aabb> = tris
        .iter()
        .map(|t| {
            let [a, b, c] = t.v.map(Vec3A::from);
            if a.is_finite() && b.is_finite() && c.is_finite() {
                Aabb::new(a.min(b).min(c), a.max(b).max(c))
            } else {
                Aabb::new(fallback, fallback)
            }
        })
        .collect();
    let cw = build_cwbvh(&aabbs, build_params(), &mut Duration::default());
    BvhData {
        nodes: cw.nodes,
        prim_indices: cw.primitive_indices,
    }
}

/// A structural defect in BVH arrays (for example read from a corrupted
/// cache file).
#[derive(Debug, thiserror::Error)]
pub enum BvhError {
    /// The BVH has no nodes but there are triangles.
    #[error("BVH has no nodes but the scene has {tris} triangles")]
    Empty {
        /// Number of triangles.
        tris: usize,
    },
    /// The number of primitive indices differs from the number of triangles.
    #[error("BVH has {indices} primitive indices but the scene has {tris} triangles")]
    PrimCount {
        /// Number of primitive indices.
        indices: usize,
        /// Number of triangles.
        tris: usize,
    },
    /// A node's origin is not finite.
    #[error("BVH node {node} has a non-finite origin")]
    NodeOrigin {
        /// Node index.
        node: usize,
    },
    /// A node's scale exponent is outside the range where its grid is exact.
    #[error("BVH node {node} has scale exponent {exponent} on axis {axis}, outside 1..=253")]
    NodeExponent {
        /// Node index.
        node: usize,
        /// Axis (0, 1, 2).
        axis: usize,
        /// The stored exponent byte.
        exponent: u8,
    },
    /// A child slot's metadata byte is inconsistent.
    #[error(
        "BVH node {node} child slot {slot} has invalid metadata {meta:#010b} (imask {imask:#010b})"
    )]
    ChildMeta {
        /// Node index.
        node: usize,
        /// Child slot (0..8).
        slot: usize,
        /// The metadata byte.
        meta: u8,
        /// The node's internal-child mask.
        imask: u8,
    },
    /// A child node index is out of range.
    #[error("BVH node {node} child index {index} out of range ({len} nodes)")]
    ChildIndex {
        /// Node index.
        node: usize,
        /// The offending child index.
        index: u64,
        /// Number of nodes.
        len: usize,
    },
    /// A child does not come after its parent (which could make a loop).
    #[error("BVH node {node} has child {child}, which does not come after it")]
    ChildOrder {
        /// Node index.
        node: usize,
        /// Child node index.
        child: usize,
    },
    /// A node is the child of two nodes.
    #[error("BVH node {node} is the child of more than one node")]
    SharedChild {
        /// Node index.
        node: usize,
    },
    /// A leaf's primitive range runs past the primitive indices.
    #[error(
        "BVH node {node} child slot {slot} has primitives up to {end}, past the {len} primitive indices"
    )]
    PrimRange {
        /// Node index.
        node: usize,
        /// Child slot.
        slot: usize,
        /// One past the last primitive slot.
        end: u64,
        /// Number of primitive indices.
        len: usize,
    },
    /// A primitive index refers to a triangle that does not exist.
    #[error("BVH primitive index {position} refers to triangle {index} ({len} triangles)")]
    PrimIndex {
        /// Position in the primitive index array.
        position: usize,
        /// The triangle index stored there.
        index: u32,
        /// Number of triangles.
        len: usize,
    },
    /// The tree is deeper than the traversal stack.
    #[error("BVH node {node} is at depth {depth}, deeper than the traversal stack allows ({max})")]
    TooDeep {
        /// Node index.
        node: usize,
        /// Its depth.
        depth: usize,
        /// The largest depth supported.
        max: usize,
    },
}

/// Capacity of the traversal stack. The traversal pushes at most one entry
/// per tree level, so [`Tracer::new`] rejects trees deeper than this (obvhs's
/// own traversal state has 32 entries and silently overwrites the last one
/// when full, so a deep tree would lose subtrees).
const STACK_SIZE: usize = 64;
/// Deepest node level accepted (the root is level 0).
const MAX_DEPTH: usize = STACK_SIZE - 2;

/// Marks a node not (yet) claimed as anyone's child in `Tracer::new`.
const UNCLAIMED: u8 = u8::MAX;
/// Marks a node claimed by a node the root cannot reach.
const UNREACHABLE: u8 = u8::MAX - 1;

/// Traversal state with the fields obvhs's `traverse!` macro uses.
struct State {
    stack: StackStack<UVec2, STACK_SIZE>,
    current_group: UVec2,
    primitive_group: UVec2,
    oct_inv4: u32,
    primitive_id: u32,
    hitmask: u32,
}

impl State {
    #[inline(always)]
    fn new(oct_inv4: u32) -> State {
        State {
            stack: StackStack::default(),
            current_group: UVec2::new(0, 0x8000_0000),
            primitive_group: UVec2::ZERO,
            oct_inv4,
            primitive_id: 0,
            hitmask: 0,
        }
    }
}

/// Per-ray data of the node test.
struct NodeRay {
    /// Origin.
    o: Vec3A,
    /// `1/d` per axis (infinite where `d` is zero; `-0.0` is made `+0.0`
    /// first so that the sign agrees with `neg`).
    inv_d: Vec3A,
    /// `+1` where `d >= 0`, `-1` where `d < 0`.
    sgn: Vec3A,
    /// `d < 0` per axis.
    neg: [bool; 3],
    /// obvhs's octant code (child traversal order), matching `neg`.
    oct_inv4: u32,
}

impl NodeRay {
    #[inline(always)]
    fn new(o: Vec3, d: Vec3) -> NodeRay {
        // Adding +0.0 turns -0.0 into +0.0 and leaves everything else alone.
        let d = Vec3A::from(d) + Vec3A::ZERO;
        let neg = [d.x < 0.0, d.y < 0.0, d.z < 0.0];
        let sgn = vec3a(
            if neg[0] { -1.0 } else { 1.0 },
            if neg[1] { -1.0 } else { 1.0 },
            if neg[2] { -1.0 } else { 1.0 },
        );
        let oct_inv4 = (if neg[0] { 0 } else { 0x0404_0404 })
            | (if neg[1] { 0 } else { 0x0202_0202 })
            | (if neg[2] { 0 } else { 0x0101_0101 });
        NodeRay {
            o: Vec3A::from(o),
            inv_d: Vec3A::ONE / d,
            sgn,
            neg,
            oct_inv4,
        }
    }
}

/// Fixed part of the node-test margin, in cells of the node's grid.
///
/// It covers the build's rounding: obvhs quantises a child box as
/// `floor((min - p) / e)` and `ceil((max - p) / e)` after a rounded
/// subtraction (off by at most half an ulp of 255 cells, ~1e-5 cells), and
/// picks `e = exp2(ceil(log2(extent / 255)))` with a rounded `log2`, which
/// can round `k + r` down to `k` when `r < 2^-17` for grids with `|k| <
/// 128`, so the clamped top plane may fall short of the true maximum by a
/// relative `2^-17 / ln 2` of the extent, i.e. 255 * 1.1e-5 = 2.8e-3 cells.
/// `1/64` cell is 5.6 times that, and costs nothing measurable in culling.
const BUILD_MARGIN_CELLS: f32 = 1.0 / 64.0;

/// Conservative ray test against the eight quantised child boxes of `node`
/// for `t` in `[0, t_max]`; returns obvhs's hit mask.
///
/// Everything is in the node's grid: with `p` the node origin and `e` its
/// power-of-two cell size, the ray origin is `o_l = (o - p) / e` (one
/// rounding: the division by `e` is exact) and a plane at grid coordinate `q`
/// is crossed at `t = (q - o_l) * (e / d)`. The rounding of the test (the
/// origin, the subtraction, `1/d`, the product) moves the crossing by at
/// most `gamma(4) * (256 + |o_l|)` cells, and the build by less than
/// [`BUILD_MARGIN_CELLS`], so growing each box by their sum on every side
/// makes the computed interval contain the exact one. Products are of
/// finite numbers (`e/d` is clamped to `±f32::MAX`, which only moves a
/// crossing that is already beyond any finite `t`), so they may overflow
/// to infinity but are never NaN.
#[inline(always)]
fn intersect_node(node: &CwBvhNode, r: &NodeRay, t_max: f32) -> u32 {
    let p = Vec3A::from(node.p);
    let e = node.compute_extent();
    // Exact reciprocal of the power of two 2^(b-127): 2^(127-b); valid for
    // the exponent bytes 1..=253 that `Tracer::new` admits.
    let inv_e = vec3a(
        f32::from_bits((254u32.wrapping_sub(node.e[0] as u32) & 0xff) << 23),
        f32::from_bits((254u32.wrapping_sub(node.e[1] as u32) & 0xff) << 23),
        f32::from_bits((254u32.wrapping_sub(node.e[2] as u32) & 0xff) << 23),
    );
    let o_l = (r.o - p) * inv_e;
    let idl = (e * r.inv_d).clamp(Vec3A::splat(-f32::MAX), Vec3A::splat(f32::MAX));
    let pad =
        Vec3A::splat(BUILD_MARGIN_CELLS) + crate::ray::gamma(4) * (Vec3A::splat(256.0) + o_l.abs());
    let ol_near = o_l + r.sgn * pad;
    let ol_far = o_l - r.sgn * pad;

    let (child_bits8, bit_index8) = node.get_child_and_index_bits(r.oct_inv4);
    let mut hit_mask = 0u32;

    #[inline(always)]
    fn q4(v: &[u8; 8], i: usize) -> Vec4 {
        Vec4::new(
            v[i * 4] as f32,
            v[i * 4 + 1] as f32,
            v[i * 4 + 2] as f32,
            v[i * 4 + 3] as f32,
        )
    }

    for i in 0..2 {
        let (lo, hi) = (q4(&node.child_min_x, i), q4(&node.child_max_x, i));
        let (qn, qf) = if r.neg[0] { (hi, lo) } else { (lo, hi) };
        let tn_x = (qn - Vec4::splat(ol_near.x)) * idl.x;
        let tf_x = (qf - Vec4::splat(ol_far.x)) * idl.x;

        let (lo, hi) = (q4(&node.child_min_y, i), q4(&node.child_max_y, i));
        let (qn, qf) = if r.neg[1] { (hi, lo) } else { (lo, hi) };
        let tn_y = (qn - Vec4::splat(ol_near.y)) * idl.y;
        let tf_y = (qf - Vec4::splat(ol_far.y)) * idl.y;

        let (lo, hi) = (q4(&node.child_min_z, i), q4(&node.child_max_z, i));
        let (qn, qf) = if r.neg[2] { (hi, lo) } else { (lo, hi) };
        let tn_z = (qn - Vec4::splat(ol_near.z)) * idl.z;
        let tf_z = (qf - Vec4::splat(ol_far.z)) * idl.z;

        let tn = tn_x.max(tn_y).max(tn_z).max(Vec4::ZERO);
        let tf = tf_x.min(tf_y).min(tf_z).min(Vec4::splat(t_max));
        let mask = tn.cmple(tf).bitmask();

        for j in 0..4 {
            if mask & (1 << j) != 0 {
                let slot = i * 4 + j;
                hit_mask |= extract_byte64(child_bits8, slot) << extract_byte64(bit_index8, slot);
            }
        }
    }
    hit_mask
}

/// Checks node `i`'s own fields: a finite origin, usable exponents, and
/// per child slot either an internal-node code matching `imask` or a leaf
/// range inside the `prims` primitive indices.
fn check_node_fields(i: usize, node: &CwBvhNode, prims: usize) -> Result<(), BvhError> {
    if !node.p.is_finite() {
        return Err(BvhError::NodeOrigin { node: i });
    }
    for (axis, &exponent) in node.e.iter().enumerate() {
        if !(1..=253).contains(&exponent) {
            return Err(BvhError::NodeExponent {
                node: i,
                axis,
                exponent,
            });
        }
    }
    let imask = node.imask;
    for slot in 0..8 {
        let meta = node.child_meta[slot];
        let bad = BvhError::ChildMeta {
            node: i,
            slot,
            meta,
            imask,
        };
        if imask & (1 << slot) != 0 {
            if meta != 0b0010_0000 | (24 + slot as u8) {
                return Err(bad);
            }
        } else if meta != 0 {
            let count = match meta >> 5 {
                0b001 => 1u64,
                0b011 => 2,
                0b111 => 3,
                _ => return Err(bad),
            };
            let first = (meta & 0b1_1111) as u64;
            if first + count > 24 {
                return Err(bad);
            }
            let end = node.primitive_base_idx as u64 + first + count;
            if end > prims as u64 {
                return Err(BvhError::PrimRange {
                    node: i,
                    slot,
                    end,
                    len: prims,
                });
            }
        }
    }
    Ok(())
}

/// Claims node `i`'s children in `depth` (one entry per node): they must
/// exist, come after `i`, not be anyone else's, and not be too deep.
fn claim_children(i: usize, node: &CwBvhNode, depth: &mut [u8]) -> Result<(), BvhError> {
    let n_children = node.imask.count_ones() as u64;
    if n_children == 0 {
        return Ok(());
    }
    let base = node.child_base_idx as u64;
    if base + n_children > depth.len() as u64 {
        return Err(BvhError::ChildIndex {
            node: i,
            index: base + n_children - 1,
            len: depth.len(),
        });
    }
    if base <= i as u64 {
        return Err(BvhError::ChildOrder {
            node: i,
            child: base as usize,
        });
    }
    let child_depth = if depth[i] >= UNREACHABLE {
        // Not reachable from the root: never traversed, but its
        // children must still not be claimed twice.
        UNREACHABLE
    } else {
        depth[i] + 1
    };
    if child_depth != UNREACHABLE && child_depth as usize > MAX_DEPTH {
        return Err(BvhError::TooDeep {
            node: i,
            depth: child_depth as usize,
            max: MAX_DEPTH,
        });
    }
    let children = base as usize..(base + n_children) as usize;
    for (d, c) in depth[children.clone()].iter_mut().zip(children) {
        if *d != UNCLAIMED {
            return Err(BvhError::SharedChild { node: c });
        }
        *d = child_depth;
    }
    Ok(())
}

/// Borrowed view for tracing, over owned vectors or over slices mapped from
/// the cache file (nothing is copied).
#[derive(Clone, Copy, Debug)]
pub struct Tracer<'a> {
    nodes: &'a [CwBvhNode],
    prim_indices: &'a [u32],
    tris: &'a [Triangle],
}

/// A ray hit: the ray parameter and the surface point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit, in units of the ray direction.
    pub t: f32,
    /// The hit point, its error bound, the triangle's normal and index.
    pub point: SurfacePoint,
}

impl<'a> Tracer<'a> {
    /// Checks every index (node children, primitive ranges, primitive
    /// indices against `tris.len()`, the tree shape and depth) so that no
    /// later query can panic or loop on corrupted arrays. O(nodes + prims).
    pub fn new(
        nodes: &'a [CwBvhNode],
        prim_indices: &'a [u32],
        tris: &'a [Triangle],
    ) -> Result<Self, BvhError> {
        if prim_indices.len() != tris.len() {
            return Err(BvhError::PrimCount {
                indices: prim_indices.len(),
                tris: tris.len(),
            });
        }
        if nodes.is_empty() && !tris.is_empty() {
            return Err(BvhError::Empty { tris: tris.len() });
        }
        for (position, &index) in prim_indices.iter().enumerate() {
            if index as usize >= tris.len() {
                return Err(BvhError::PrimIndex {
                    position,
                    index,
                    len: tris.len(),
                });
            }
        }
        // Depth of every node claimed so far as a child (UNCLAIMED: not a
        // child of anything yet; UNREACHABLE: a child of an unreachable
        // node). Children come after their parents, so one
        // pass in index order sees every parent before its children.
        let mut depth = vec![UNCLAIMED; nodes.len()];
        if let Some(d) = depth.first_mut() {
            *d = 0;
        }
        for (i, node) in nodes.iter().enumerate() {
            check_node_fields(i, node, prim_indices.len())?;
            claim_children(i, node, &mut depth)?;
        }
        Ok(Tracer {
            nodes,
            prim_indices,
            tris,
        })
    }

    /// The triangles the BVH indexes.
    #[inline]
    pub fn triangles(&self) -> &'a [Triangle] {
        self.tris
    }

    /// Walks the tree for `r`, calling `prim(triangle index, &mut t_max)`
    /// for every primitive of every leaf box the ray meets within
    /// `[0, t_max]`; `prim` returns true to stop.
    #[inline(always)]
    fn traverse<F: FnMut(u32, &mut f32) -> bool>(&self, r: &NodeRay, t_max: &mut f32, mut prim: F) {
        if self.nodes.is_empty() {
            return;
        }
        let mut state = State::new(r.oct_inv4);
        let mut node: &CwBvhNode;
        'outer: {
            obvhs::traverse!(self, node, state, intersect_node(node, r, *t_max), {
                // Every index was checked by `Tracer::new`, so the lookups
                // cannot fail; `get` keeps that a non-panicking guarantee.
                if let Some(&tri) = self.prim_indices.get(state.primitive_id as usize)
                    && prim(tri, t_max)
                {
                    break 'outer;
                }
            });
        }
    }

    /// Closest hit along `o + t d` for `t` in `(0, t_max)` (`d` any non-zero
    /// vector, `t` in units of `d`). Exactly equal distances are resolved
    /// toward the lower triangle index, so the result does not depend on the
    /// tree: it equals the brute-force minimum of `(t, triangle)` over all
    /// triangles with [`crate::ray::intersect_triangle`].
    pub fn closest_hit(&self, o: Vec3, d: Vec3, t_max: f32) -> Option<Hit> {
        // Written so that a NaN t_max is rejected.
        if !(t_max > 0.0) {
            return None;
        }
        let pre = RayPre::new(o, d)?;
        let nr = NodeRay::new(o, d);
        let mut best: Option<(TriHit, u32)> = None;
        let mut limit = t_max;
        self.traverse(&nr, &mut limit, |ti, limit| {
            if let Some(tri) = self.tris.get(ti as usize)
                && let Some(h) = intersect_pre(tri, &pre, *limit)
            {
                let better = match best {
                    None => h.t < *limit,
                    Some((b, bi)) => h.t < b.t || (h.t == b.t && ti < bi),
                };
                if better {
                    best = Some((h, ti));
                    *limit = h.t;
                }
            }
            false
        });
        let (h, ti) = best?;
        let tri = self.tris.get(ti as usize)?;
        Some(Hit {
            t: h.t,
            point: SurfacePoint::from_barycentric(tri, ti, h.b0, h.b1, h.b2),
        })
    }

    /// Is there any hit with `t` in `(0, t_max)`? Stops at the first one
    /// found (obvhs `ray_traverse_miss` semantics).
    pub fn occluded(&self, o: Vec3, d: Vec3, t_max: f32) -> bool {
        if !(t_max > 0.0) {
            return false;
        }
        let Some(pre) = RayPre::new(o, d) else {
            return false;
        };
        let nr = NodeRay::new(o, d);
        let mut limit = t_max;
        let mut hit = false;
        self.traverse(&nr, &mut limit, |ti, limit| {
            if let Some(tri) = self.tris.get(ti as usize)
                && intersect_pre(tri, &pre, *limit).is_some_and(|h| h.t < *limit)
            {
                hit = true;
                return true;
            }
            false
        });
        hit
    }

    /// The first triangle found that blocks `seg` (not necessarily the
    /// nearest), or `None` if nothing does: [`Tracer::occluded`] that also
    /// says which triangle, for callers that cache recent occluders.
    pub fn occluder(&self, seg: &Segment) -> Option<u32> {
        if !(seg.t_max > 0.0) {
            return None;
        }
        let nr = NodeRay::new(seg.o, seg.d);
        let mut limit = seg.t_max;
        let mut found = None;
        self.traverse(&nr, &mut limit, |ti, limit| {
            if let Some(tri) = self.tris.get(ti as usize)
                && intersect_pre(tri, &seg.pre, *limit).is_some_and(|h| h.t < *limit)
            {
                found = Some(ti);
                return true;
            }
            false
        });
        found
    }

    /// Shadow test between surface point `a` and the point `b_p` (error
    /// bound `b_err`, normal `b_n`), both ends offset
    /// ([`shadow_segment`]): true if nothing blocks the segment.
    pub fn visible(&self, a: &SurfacePoint, b_p: Vec3, b_err: Vec3, b_n: Vec3) -> bool {
        let (o, d, t_max) = shadow_segment(a.p, a.p_err, a.ng, b_p, b_err, b_n);
        !self.occluded(o, d, t_max)
    }

    /// Every hit along the whole line `o + t d` for `t` in `(t_min, t_max)`
    /// (either bound may be negative or infinite), sorted by `t` then
    /// triangle; `out` is cleared first.
    ///
    /// Rather than stepping by repeated closest hits, one traversal collects
    /// every triangle the line crosses (a second one with `-d` covers
    /// negative `t`; negating `d` mirrors the watertight test exactly), so
    /// no hit can be skipped or repeated however close two hits are. A line
    /// through a shared edge or vertex reports each triangle that contains
    /// the point.
    pub fn all_hits(&self, o: Vec3, d: Vec3, t_min: f32, t_max: f32, out: &mut Vec<Hit>) {
        out.clear();
        if !(t_min < t_max) {
            return;
        }
        let collect = |dir: Vec3, lo: f32, hi: f32, sign: f32, out: &mut Vec<Hit>| {
            let Some(pre) = RayPre::new(o, dir) else {
                return;
            };
            let nr = NodeRay::new(o, dir);
            let mut limit = hi;
            self.traverse(&nr, &mut limit, |ti, limit| {
                if let Some(tri) = self.tris.get(ti as usize)
                    && let Some(h) = intersect_pre(tri, &pre, *limit)
                    && h.t > lo
                    && h.t < *limit
                {
                    out.push(Hit {
                        t: sign * h.t,
                        point: SurfacePoint::from_barycentric(tri, ti, h.b0, h.b1, h.b2),
                    });
                }
                false
            });
        };
        if t_max > 0.0 {
            collect(d, t_min.max(0.0), t_max, 1.0, out);
        }
        if t_min < 0.0 {
            collect(-d, (-t_max).max(0.0), -t_min, -1.0, out);
        }
        out.sort_by(|a, b| {
            a.t.total_cmp(&b.t)
                .then(a.point.triangle.cmp(&b.point.triangle))
        });
        // Only a corrupted (but index-valid) array can list a triangle twice.
        out.dedup_by(|a, b| a.t == b.t && a.point.triangle == b.point.triangle);
    }

    /// Collects into `out` every triangle whose bounding box comes within
    /// `radius` (per axis) of the segment `a`-`b`: the capsule query of the
    /// bake's shafts (every shadow ray from a cell toward one VPL lies in
    /// the capsule around the segment from the cell's centre to the VPL).
    /// Conservative: the child boxes are those of [`child_box`], grown by
    /// the build's undershoot margin as the ray traversal's are, so a
    /// triangle whose box qualifies is never missed; a few more may come.
    /// Returns false, with `out` incomplete, as soon as more than `limit`
    /// are found. `stack` is the caller's scratch (cleared first), so that
    /// many queries allocate nothing.
    pub fn triangles_near_segment(
        &self,
        a: Vec3,
        b: Vec3,
        radius: f32,
        limit: usize,
        out: &mut Vec<u32>,
        stack: &mut Vec<u32>,
    ) -> bool {
        out.clear();
        stack.clear();
        if self.nodes.is_empty() {
            return true;
        }
        let r = Vec3::splat(radius);
        let seg = SegmentBox::new(a, b);
        stack.push(0);
        while let Some(ni) = stack.pop() {
            let Some(node) = self.nodes.get(ni as usize) else {
                continue;
            };
            for slot in 0..8 {
                let meta = node.child_meta[slot];
                if meta == 0 {
                    continue;
                }
                let (lo, hi) = child_box(node, slot);
                if !seg.meets_box(lo - r, hi + r) {
                    continue;
                }
                if node.imask & (1 << slot) != 0 {
                    let rel = (u32::from(node.imask) & ((1u32 << slot) - 1)).count_ones();
                    stack.push(node.child_base_idx + rel);
                    continue;
                }
                let first = node.primitive_base_idx + u32::from(meta & 0b1_1111);
                for j in 0..(meta >> 5).count_ones() {
                    let Some(&t) = self.prim_indices.get((first + j) as usize) else {
                        continue;
                    };
                    let Some(tri) = self.tris.get(t as usize) else {
                        continue;
                    };
                    let v = tri.v.map(Vec3::from);
                    let (tlo, thi) = (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]));
                    if seg.meets_box(tlo - r, thi + r) {
                        out.push(t);
                        if out.len() > limit {
                            return false;
                        }
                    }
                }
            }
        }
        true
    }
}

/// The world-space box of child `slot` of `node`, conservative: the
/// quantised bounds `p + e q` grown by [`BUILD_MARGIN_CELLS`] cells (the
/// build's undershoot, as in [`intersect_node`]) and by the rounding of the
/// decoding itself (a relative ulp or two of the coordinates).
#[inline]
fn child_box(node: &CwBvhNode, slot: usize) -> (Vec3, Vec3) {
    let p = node.p;
    let e = Vec3::from(node.compute_extent());
    let q = |v: &[u8; 8]| f32::from(v[slot]);
    let qlo = Vec3::new(
        q(&node.child_min_x),
        q(&node.child_min_y),
        q(&node.child_min_z),
    );
    let qhi = Vec3::new(
        q(&node.child_max_x),
        q(&node.child_max_y),
        q(&node.child_max_z),
    );
    let lo = p + e * (qlo - Vec3::splat(BUILD_MARGIN_CELLS));
    let hi = p + e * (qhi + Vec3::splat(BUILD_MARGIN_CELLS));
    let pad = lo.abs().max(hi.abs()) * (4.0 * f32::EPSILON);
    (lo - pad, hi + pad)
}

/// A segment `a + t (b - a)`, `t` in `[0, 1]`, with its direction's
/// reciprocals, for many box tests.
#[derive(Clone, Copy)]
struct SegmentBox {
    origin: Vec3,
    delta: Vec3,
    inv: Vec3,
}

impl SegmentBox {
    #[inline]
    fn new(a: Vec3, b: Vec3) -> SegmentBox {
        let delta = b - a;
        SegmentBox {
            origin: a,
            delta,
            inv: Vec3::ONE / delta,
        }
    }

    /// Does the segment meet the box `[lo, hi]`? An axis-parallel segment
    /// and NaN are safe: comparisons with NaN fail toward "meets" only
    /// where the segment lies in the slab; the slab crossings are widened
    /// by a few ulps, so a touching box is never cut.
    #[inline]
    fn meets_box(&self, lo: Vec3, hi: Vec3) -> bool {
        let (a, d) = (self.origin, self.delta);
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
            t0 = t0.max(ta - ta.abs() * 1e-6);
            t1 = t1.min(tb + tb.abs() * 1e-6);
            if !(t0 <= t1) {
                return false;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn triangles_near_segment_match_brute_force_over_all_triangles() {
        let mut rng = Rng::new(5, 0, 0);
        let mut f = || rng.next_f32();
        let mut tris = Vec::new();
        for _ in 0..3000 {
            let c = Vec3::new(f(), f(), f()) * 10.0;
            let e = Vec3::new(f(), f(), f()) * 0.4;
            let e2 = Vec3::new(f(), f(), f()) * 0.4;
            tris.push(to_tri(c, c + e, c + e2));
        }
        let bvh = build_bvh(&tris);
        let t = tracer(&bvh, &tris);
        let (mut out, mut stack) = (Vec::new(), Vec::new());
        for _ in 0..300 {
            let a = Vec3::new(f(), f(), f()) * 10.0;
            let b = Vec3::new(f(), f(), f()) * 10.0;
            let r = f() * 0.5;
            assert!(t.triangles_near_segment(a, b, r, usize::MAX, &mut out, &mut stack));
            out.sort();
            let rv = Vec3::splat(r);
            let seg = SegmentBox::new(a, b);
            let brute: Vec<u32> = (0..tris.len() as u32)
                .filter(|&i| {
                    let v = tris[i as usize].v.map(Vec3::from);
                    seg.meets_box(v[0].min(v[1]).min(v[2]) - rv, v[0].max(v[1]).max(v[2]) + rv)
                })
                .collect();
            assert_eq!(out, brute);
        }
        // Past the limit the query stops and says so.
        let (a, b) = (Vec3::ZERO, Vec3::splat(10.0));
        assert!(!t.triangles_near_segment(a, b, 1.0, 3, &mut out, &mut stack));
        assert_eq!(out.len(), 4);
    }

    #[test]
    fn child_boxes_hold_their_triangles_with_the_build_margin() {
        // Every leaf triangle lies inside its child box as decoded for the
        // capsule query, on scenes whose quantisation grids differ.
        let mut rng = Rng::new(9, 0, 0);
        for scale in [1e-3f32, 1.0, 1e4] {
            let mut tris = Vec::new();
            for _ in 0..2000 {
                let c = (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5) * 100.0;
                let d = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
                let d2 = Vec3::new(d.y, d.z, d.x);
                tris.push(to_tri(c * scale, (c + d) * scale, (c + d2) * scale));
            }
            let bvh = build_bvh(&tris);
            for node in &bvh.nodes {
                for slot in 0..8 {
                    let meta = node.child_meta[slot];
                    if meta == 0 || node.imask & (1 << slot) != 0 {
                        continue;
                    }
                    let (lo, hi) = child_box(node, slot);
                    let first = node.primitive_base_idx + u32::from(meta & 0b1_1111);
                    for j in 0..(meta >> 5).count_ones() {
                        let t = bvh.prim_indices[(first + j) as usize];
                        for v in tris[t as usize].v.map(Vec3::from) {
                            assert!(
                                v.cmpge(lo).all() && v.cmple(hi).all(),
                                "scale {scale}: {v} outside {lo}..{hi}"
                            );
                        }
                    }
                }
            }
        }
    }
    use super::*;
    use crate::ray::{intersect_triangle, offset_ray_origin};
    use crate::sampling::Rng;
    use crate::test_draws::Draws;
    use glam::DVec3;

    fn to_tri(a: Vec3, b: Vec3, c: Vec3) -> Triangle {
        Triangle {
            v: [a.to_array(), b.to_array(), c.to_array()],
        }
    }

    /// A closed icosphere (subdivided `level` times) with every vertex
    /// moved radially to a random radius in [0.8, 1.2] (which keeps it a
    /// closed star-shaped surface), then scaled and translated. Returns the
    /// vertices and the faces.
    fn jittered_sphere(
        level: u32,
        seed: u64,
        scale: f32,
        offset: Vec3,
    ) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let t = (1.0 + 5f32.sqrt()) / 2.0;
        let mut verts: Vec<Vec3> = [
            (-1.0, t, 0.0),
            (1.0, t, 0.0),
            (-1.0, -t, 0.0),
            (1.0, -t, 0.0),
            (0.0, -1.0, t),
            (0.0, 1.0, t),
            (0.0, -1.0, -t),
            (0.0, 1.0, -t),
            (t, 0.0, -1.0),
            (t, 0.0, 1.0),
            (-t, 0.0, -1.0),
            (-t, 0.0, 1.0),
        ]
        .iter()
        .map(|&(x, y, z)| Vec3::new(x, y, z).normalize())
        .collect();
        let mut faces: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..level {
            let mut mid = std::collections::HashMap::new();
            let mut next = Vec::with_capacity(faces.len() * 4);
            let mut midpoint = |a: u32, b: u32, verts: &mut Vec<Vec3>| -> u32 {
                let key = (a.min(b), a.max(b));
                *mid.entry(key).or_insert_with(|| {
                    verts.push(((verts[a as usize] + verts[b as usize]) * 0.5).normalize());
                    verts.len() as u32 - 1
                })
            };
            for &[a, b, c] in &faces {
                let ab = midpoint(a, b, &mut verts);
                let bc = midpoint(b, c, &mut verts);
                let ca = midpoint(c, a, &mut verts);
                next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
            }
            faces = next;
        }
        let mut rng = Rng::new(seed, 0, 0);
        for v in &mut verts {
            *v = *v * rng.range(0.8, 1.2) * scale + offset;
        }
        (verts, faces)
    }

    fn mesh_tris(verts: &[Vec3], faces: &[[u32; 3]]) -> Vec<Triangle> {
        faces
            .iter()
            .map(|f| {
                to_tri(
                    verts[f[0] as usize],
                    verts[f[1] as usize],
                    verts[f[2] as usize],
                )
            })
            .collect()
    }

    /// The brute-force closest hit: minimum of (t, triangle index).
    fn brute_closest(tris: &[Triangle], o: Vec3, d: Vec3, t_max: f32) -> Option<(u32, TriHit)> {
        let mut best: Option<(u32, TriHit)> = None;
        for (i, tri) in tris.iter().enumerate() {
            if let Some(h) = intersect_triangle(tri, o, d, t_max)
                && best.is_none_or(|(_, b)| h.t < b.t)
            {
                best = Some((i as u32, h));
            }
        }
        best
    }

    fn brute_all(tris: &[Triangle], o: Vec3, d: Vec3) -> Vec<(f32, u32)> {
        let mut v = Vec::new();
        for (i, tri) in tris.iter().enumerate() {
            if let Some(h) = intersect_triangle(tri, o, d, f32::INFINITY) {
                v.push((h.t, i as u32));
            }
            if let Some(h) = intersect_triangle(tri, o, -d, f32::INFINITY) {
                v.push((-h.t, i as u32));
            }
        }
        v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        v
    }

    fn tracer<'a>(data: &'a BvhData, tris: &'a [Triangle]) -> Tracer<'a> {
        match Tracer::new(&data.nodes, &data.prim_indices, tris) {
            Ok(t) => t,
            Err(e) => panic!("valid BVH rejected: {e}"),
        }
    }

    /// Boxes of the faces of [min, max]: two triangles per face, normals
    /// outward (or inward), optionally without the bottom (-y) face.
    fn box_tris(min: Vec3, max: Vec3, outward: bool, bottom: bool) -> Vec<Triangle> {
        let mut out = Vec::new();
        for k in 0..3 {
            let (u, v) = ((k + 1) % 3, (k + 2) % 3);
            for side in 0..2 {
                if k == 1 && side == 0 && !bottom {
                    continue;
                }
                let corner = |a: bool, b: bool| {
                    let mut p = min;
                    p[k] = if side == 1 { max[k] } else { min[k] };
                    p[u] = if a { max[u] } else { min[u] };
                    p[v] = if b { max[v] } else { min[v] };
                    p
                };
                let mut q = [
                    corner(false, false),
                    corner(true, false),
                    corner(true, true),
                    corner(false, true),
                ];
                // The order above has normal +k; flip where needed.
                if (side == 1) != outward {
                    q.reverse();
                }
                out.push(to_tri(q[0], q[1], q[2]));
                out.push(to_tri(q[0], q[2], q[3]));
            }
        }
        out
    }

    fn transform(tris: &[Triangle], scale: f32, offset: Vec3) -> Vec<Triangle> {
        tris.iter()
            .map(|t| Triangle {
                v: t.v.map(|v| (Vec3::from(v) * scale + offset).to_array()),
            })
            .collect()
    }

    /// A Cornell-like room in the unit cube: the six walls facing inward,
    /// an axis-aligned short block and a rotated tall block standing on the
    /// floor (no bottom faces). Returns the triangles and the number of wall
    /// triangles (which come first).
    fn room() -> (Vec<Triangle>, usize) {
        let mut tris = box_tris(Vec3::ZERO, Vec3::ONE, false, true);
        let walls = tris.len();
        tris.extend(box_tris(
            Vec3::new(0.15, 0.0, 0.15),
            Vec3::new(0.45, 0.3, 0.45),
            true,
            false,
        ));
        let tall = box_tris(
            Vec3::new(-0.12, 0.0, -0.12),
            Vec3::new(0.12, 0.6, 0.12),
            true,
            false,
        );
        let (s, c) = (0.3f32).sin_cos();
        for t in tall {
            tris.push(Triangle {
                v: t.v
                    .map(|v| [c * v[0] - s * v[2] + 0.7, v[1], s * v[0] + c * v[2] + 0.65]),
            });
        }
        (tris, walls)
    }

    fn inside_a_block(p: Vec3, margin: f32) -> bool {
        let short = p.x > 0.15 - margin
            && p.x < 0.45 + margin
            && p.z > 0.15 - margin
            && p.z < 0.45 + margin
            && p.y < 0.3 + margin;
        let (s, c) = (0.3f32).sin_cos();
        let (x, z) = (p.x - 0.7, p.z - 0.65);
        let (lx, lz) = (c * x + s * z, -s * x + c * z);
        let tall = lx.abs() < 0.12 + margin && lz.abs() < 0.12 + margin && p.y < 0.6 + margin;
        short || tall
    }

    /// The scale/offset pairs of the self-intersection sweep.
    fn sweep_configs() -> Vec<(f32, Vec3)> {
        vec![
            (1e-4, Vec3::ZERO),
            (1e-4, Vec3::new(3e-3, -1e-3, 2e-3)),
            (1.0, Vec3::ZERO),
            (1.0, Vec3::new(1e3, -2e3, 5e2)),
            (1.0, Vec3::new(1e5, -1e5, 5e4)),
            (1e5, Vec3::ZERO),
            (1e5, Vec3::new(1e5, -1e5, 5e4)),
        ]
    }

    /// Is `sp` within four times its error bound of a triangle of another
    /// quad (by plane distance, inside the triangle's grown bounding box)?
    fn near_other_surface(tris: &[Triangle], sp: &SurfacePoint) -> bool {
        let m = 4.0 * sp.p_err.max_element() as f64;
        let p = sp.p.as_dvec3();
        tris.iter().enumerate().any(|(j, t)| {
            if j as u32 / 2 == sp.triangle / 2 {
                return false;
            }
            let [a, b, c] = t.v.map(|v| Vec3::from(v).as_dvec3());
            let n = (b - a).cross(c - a).normalize();
            let lo = a.min(b).min(c) - m;
            let hi = a.max(b).max(c) + m;
            (p - a).dot(n).abs() < m && p.cmpge(lo).all() && p.cmple(hi).all()
        })
    }

    fn sample_on(rng: &mut Rng, tri: &Triangle, index: u32) -> SurfacePoint {
        let (u, v) = (rng.next_f32(), rng.next_f32());
        let (b1, b2) = if u + v > 1.0 {
            (1.0 - u, 1.0 - v)
        } else {
            (u, v)
        };
        SurfacePoint::from_barycentric(tri, index, 1.0 - b1 - b2, b1, b2)
    }

    #[test]
    fn watertight_closed_mesh() {
        let mut total = 0;
        for (cfg, &(scale, offset)) in [
            (1.0f32, Vec3::ZERO),
            (1e-4, Vec3::new(2e-4, 0.0, -1e-4)),
            (1e3, Vec3::splat(3e3)),
        ]
        .iter()
        .enumerate()
        {
            let (verts, faces) = jittered_sphere(4, 100 + cfg as u64, scale, offset);
            let tris = mesh_tris(&verts, &faces);
            let data = build_bvh(&tris);
            let tr = tracer(&data, &tris);
            let mut rng = Rng::new(cfg as u64, 0, 0);
            let check = |o: Vec3, d: Vec3| {
                let brute = brute_closest(&tris, o, d, f32::INFINITY);
                let bvh = tr.closest_hit(o, d, f32::INFINITY);
                assert!(
                    brute.is_some() && bvh.is_some(),
                    "leak: o {o} d {d}: brute force {brute:?}, BVH {bvh:?}"
                );
                assert!(
                    tr.occluded(o, d, f32::INFINITY),
                    "BVH occlusion leak: o {o} d {d}"
                );
            };
            let interior = |rng: &mut Rng| {
                let p = loop {
                    let p = rng.vec(-0.5, 0.5);
                    if p.length() < 0.5 {
                        break p;
                    }
                };
                p * scale + offset
            };
            for _ in 0..40_000 {
                let o = interior(&mut rng);
                check(o, rng.dir());
                total += 1;
            }
            // Aimed exactly at every vertex and at every edge midpoint.
            for v in &verts {
                let o = interior(&mut rng);
                check(o, *v - o);
                total += 1;
            }
            for f in &faces {
                for k in 0..3 {
                    let m = (verts[f[k] as usize] + verts[f[(k + 1) % 3] as usize]) * 0.5;
                    let o = interior(&mut rng);
                    check(o, m - o);
                    total += 1;
                }
            }
        }
        assert!(total >= 100_000);
    }

    #[test]
    fn bvh_matches_brute_force() {
        let mut rng = Rng::new(42, 0, 0);
        let mut soup = Vec::new();
        for _ in 0..3000 {
            let c = rng.vec(0.0, 1.0);
            let s = 0.002 + 0.1 * rng.next_f32() * rng.next_f32();
            soup.push(to_tri(
                c + rng.vec(-s, s),
                c + rng.vec(-s, s),
                c + rng.vec(-s, s),
            ));
        }
        let (verts, faces) = jittered_sphere(3, 5, 0.4, Vec3::splat(0.5));
        let mesh = mesh_tris(&verts, &faces);
        let (room_tris, _) = room();
        for tris in [soup, mesh, room_tris] {
            let data = build_bvh(&tris);
            let tr = tracer(&data, &tris);
            let mut hits = 0;
            for i in 0..20_000 {
                let o = rng.vec(-0.5, 1.5);
                let d = if i % 3 == 0 {
                    rng.vec(0.0, 1.0) - o
                } else {
                    rng.dir() * rng.range(0.1, 10.0)
                };
                let t_max = if i % 2 == 0 {
                    f32::INFINITY
                } else {
                    rng.range(0.0, 1.5)
                };
                let b = brute_closest(&tris, o, d, t_max);
                let h = tr.closest_hit(o, d, t_max);
                match (b, h) {
                    (None, None) => {}
                    (Some((bi, bh)), Some(h)) => {
                        hits += 1;
                        assert_eq!(bi, h.point.triangle, "ray {i}: o {o} d {d}");
                        assert_eq!(bh.t.to_bits(), h.t.to_bits(), "ray {i}");
                        let sp = SurfacePoint::from_barycentric(
                            &tris[bi as usize],
                            bi,
                            bh.b0,
                            bh.b1,
                            bh.b2,
                        );
                        assert_eq!(sp, h.point);
                    }
                    (b, h) => {
                        panic!("ray {i}: brute {b:?} vs BVH {h:?} (o {o} d {d} t_max {t_max})")
                    }
                }
                assert_eq!(tr.occluded(o, d, t_max), h.is_some(), "ray {i}");
            }
            assert!(
                hits > 2000,
                "too few hits ({hits}) for the test to mean much"
            );
        }
    }

    #[test]
    fn all_hits_on_closed_mesh() {
        let (verts, faces) = jittered_sphere(3, 9, 1.0, Vec3::new(0.3, -0.2, 0.1));
        let tris = mesh_tris(&verts, &faces);
        let data = build_bvh(&tris);
        let tr = tracer(&data, &tris);
        let mut rng = Rng::new(77, 0, 0);
        let mut out = Vec::new();
        let mut two = 0;
        for i in 0..3000 {
            let o = rng.vec(-2.0, 2.0);
            let d = rng.dir() * rng.range(0.5, 2.0);
            tr.all_hits(o, d, f32::NEG_INFINITY, f32::INFINITY, &mut out);
            assert!(out.len() % 2 == 0, "line {i}: {} hits", out.len());
            assert!(out.windows(2).all(|w| w[0].t <= w[1].t));
            if out.len() == 2 {
                two += 1;
            }
            let brute = brute_all(&tris, o, d);
            let got: Vec<(f32, u32)> = out.iter().map(|h| (h.t, h.point.triangle)).collect();
            assert_eq!(got, brute, "line {i}");
            // A window of the line.
            let (a, b) = (rng.range(-3.0, 1.0), rng.range(-1.0, 3.0));
            tr.all_hits(o, d, a, b, &mut out);
            let window: Vec<(f32, u32)> = brute
                .iter()
                .copied()
                .filter(|&(t, _)| t > a && t < b)
                .collect();
            let got: Vec<(f32, u32)> = out.iter().map(|h| (h.t, h.point.triangle)).collect();
            assert_eq!(got, window, "line {i} window ({a}, {b})");
        }
        assert!(two > 500);
        // A line from inside: one hit on each side.
        tr.all_hits(
            Vec3::new(0.3, -0.2, 0.1),
            Vec3::new(0.3, 0.5, 0.7),
            f32::NEG_INFINITY,
            f32::INFINITY,
            &mut out,
        );
        assert_eq!(out.len(), 2);
        assert!(out[0].t < 0.0 && out[1].t > 0.0);
    }

    #[test]
    fn shadow_rays_between_walls_are_never_occluded() {
        for (scale, offset) in sweep_configs() {
            let walls = transform(&box_tris(Vec3::ZERO, Vec3::ONE, false, true), scale, offset);
            let data = build_bvh(&walls);
            let tr = tracer(&data, &walls);
            let mut rng = Rng::new(scale.to_bits() as u64 ^ offset.x.to_bits() as u64, 0, 0);
            let mut skipped = 0;
            for i in 0..20_000 {
                let ia = (rng.next_u64() % 12) as usize;
                let mut ib = (rng.next_u64() % 12) as usize;
                if ia / 2 == ib / 2 {
                    ib = (ib + 2) % 12;
                }
                let a = sample_on(&mut rng, &walls[ia], ia as u32);
                let b = sample_on(&mut rng, &walls[ib], ib as u32);
                // A point closer to another wall than its own error bound
                // may lie outside the room (spawning offsets only along the
                // point's own normal, as in pbrt), so such pairs prove
                // nothing; at offset 1e5 and scale 1 (ulp 0.008, error
                // bound 0.04) that is a good part of each wall.
                let near_other_wall = |s: &SurfacePoint| {
                    let u = (s.p - offset) / scale;
                    let m = 4.0 * s.p_err.max_element() / scale;
                    let own = (s.triangle / 4) as usize;
                    (0..3).any(|k| k != own && (u[k] < m || u[k] > 1.0 - m))
                };
                if near_other_wall(&a) || near_other_wall(&b) {
                    skipped += 1;
                    continue;
                }
                assert!(
                    tr.visible(&a, b.p, b.p_err, b.ng),
                    "scale {scale} offset {offset} pair {i}: {a:?} -> {b:?}"
                );
                // The normal need not face the other point.
                assert!(tr.visible(&b, a.p, a.p_err, -a.ng));
            }
            assert!(
                skipped < 18_000,
                "scale {scale} offset {offset}: only {} pairs tested",
                20_000 - skipped
            );
        }
    }

    #[test]
    fn closed_room_does_not_leak() {
        for (scale, offset) in sweep_configs() {
            let (unit, _) = room();
            let tris = transform(&unit, scale, offset);
            let data = build_bvh(&tris);
            let tr = tracer(&data, &tris);
            let mut rng = Rng::new(1 + scale.to_bits() as u64, 0, 0);
            let world = |p: Vec3| p * scale + offset;
            let corners: Vec<Vec3> = (0..8)
                .map(|c| Vec3::new((c & 1) as f32, ((c >> 1) & 1) as f32, ((c >> 2) & 1) as f32))
                .collect();
            for i in 0..20_000 {
                let inside = loop {
                    let p = rng.vec(0.1, 0.9);
                    if !inside_a_block(p, 0.05) {
                        break p;
                    }
                };
                let target = match i % 4 {
                    // Exactly through a corner of the room or the middle of an edge.
                    0 => inside + 3.0 * (corners[i / 4 % 8] - inside),
                    1 => {
                        let a = corners[(rng.next_u64() % 8) as usize];
                        let b = corners[(rng.next_u64() % 8) as usize];
                        let m = if (a - b).length_squared() == 1.0 {
                            (a + b) * 0.5
                        } else {
                            a
                        };
                        inside + 3.0 * (m - inside)
                    }
                    _ => loop {
                        let q = rng.vec(-1.0, 2.0);
                        if q.cmplt(Vec3::splat(-0.1)).any() || q.cmpgt(Vec3::splat(1.1)).any() {
                            break q;
                        }
                    },
                };
                let (o, q) = (world(inside), world(target));
                assert!(
                    tr.occluded(o, q - o, 1.0),
                    "scale {scale} offset {offset} ray {i}: {inside} -> {target} leaked"
                );
            }
        }
    }

    #[test]
    fn spawned_rays_do_not_self_intersect() {
        for (scale, offset) in sweep_configs() {
            let (unit, walls) = room();
            let tris = transform(&unit, scale, offset);
            let data = build_bvh(&tris);
            let tr = tracer(&data, &tris);
            let mut rng = Rng::new(2 + scale.to_bits() as u64, 0, 0);
            let mut ambiguous = 0;
            for i in 0..20_000 {
                let ti = (rng.next_u64() % tris.len() as u64) as u32;
                let sp = sample_on(&mut rng, &tris[ti as usize], ti);
                // A direction on the side that faces into the room (walls)
                // or on a random side (blocks: both sides are closed).
                let mut w = rng.dir();
                let into_room = (ti as usize) < walls || rng.next_f32() < 0.5;
                if (w.dot(sp.ng) < 0.0) == into_room {
                    w = -w;
                }
                let o = offset_ray_origin(sp.p, sp.p_err, sp.ng, w);
                let h = tr.closest_hit(o, w, f32::INFINITY);
                // A point within its error bound of another surface (a few
                // ulps from an edge of the room) may be on the far side of
                // it; a ray from there can rightly escape (spawning offsets
                // only along the point's own normal, as in pbrt).
                if h.is_none() && near_other_surface(&tris, &sp) {
                    ambiguous += 1;
                    continue;
                }
                let Some(h) = h else {
                    let b = brute_closest(&tris, o, w, f32::INFINITY);
                    panic!(
                        "scale {scale} offset {offset} ray {i}: escaped the closed room from triangle {ti} \
                         ({sp:?}, o {o:?}, w {w:?}, brute force {b:?})"
                    );
                };
                // The two triangles of a quad are coplanar: neither may be
                // hit again by a ray leaving their plane.
                assert_ne!(
                    h.point.triangle / 2,
                    ti / 2,
                    "scale {scale} offset {offset} ray {i}: self-hit at t {}",
                    h.t
                );
            }
            assert!(
                ambiguous < 200,
                "scale {scale} offset {offset}: {ambiguous} ambiguous escapes"
            );
        }
    }

    #[test]
    fn occluded_agrees_with_closest_hit() {
        let (unit, _) = room();
        let (verts, faces) = jittered_sphere(2, 3, 0.2, Vec3::splat(0.5));
        let mut tris = transform(&unit, 1.0, Vec3::ZERO);
        tris.extend(mesh_tris(&verts, &faces));
        let data = build_bvh(&tris);
        let tr = tracer(&data, &tris);
        let mut rng = Rng::new(5, 0, 0);
        let mut agree_hit = 0;
        for _ in 0..50_000 {
            let o = rng.vec(-0.2, 1.2);
            let d = rng.dir() * rng.range(0.01, 3.0);
            let t_max = rng.range(0.0, 2.0);
            let h = tr.closest_hit(o, d, t_max);
            assert_eq!(tr.occluded(o, d, t_max), h.is_some());
            if let Some(h) = h {
                assert!(
                    h.t > 0.0 && h.t < t_max && h.point.p.is_finite() && h.point.p_err.is_finite()
                );
                agree_hit += 1;
            }
        }
        assert!(agree_hit > 5000);
    }

    /// Every quantised child box, grown by the node test's margin, contains
    /// the exact bounds of everything below it (checked in f64).
    #[test]
    fn quantised_boxes_are_conservative() {
        fn check(
            nodes: &[CwBvhNode],
            prims: &[u32],
            tris: &[Triangle],
            i: usize,
        ) -> (DVec3, DVec3) {
            let n = &nodes[i];
            let p = n.p.as_dvec3();
            let e = n.compute_extent().as_dvec3();
            let m = BUILD_MARGIN_CELLS as f64;
            let mut all = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
            for s in 0..8 {
                if n.child_meta[s] == 0 {
                    continue;
                }
                let (lo, hi) = if n.imask & (1 << s) != 0 {
                    check(nodes, prims, tris, n.child_node_index(s) as usize)
                } else {
                    let (first, count) = n.child_primitives(s);
                    let mut b = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
                    for k in first..first + count {
                        for v in tris[prims[k as usize] as usize].v {
                            let v = Vec3::from(v).as_dvec3();
                            b = (b.0.min(v), b.1.max(v));
                        }
                    }
                    b
                };
                let qlo = DVec3::new(
                    n.child_min_x[s] as f64,
                    n.child_min_y[s] as f64,
                    n.child_min_z[s] as f64,
                );
                let qhi = DVec3::new(
                    n.child_max_x[s] as f64,
                    n.child_max_y[s] as f64,
                    n.child_max_z[s] as f64,
                );
                let blo = p + (qlo - m) * e;
                let bhi = p + (qhi + m) * e;
                assert!(
                    blo.cmple(lo).all() && bhi.cmpge(hi).all(),
                    "node {i} slot {s}: box {blo}..{bhi} vs {lo}..{hi}"
                );
                all = (all.0.min(lo), all.1.max(hi));
            }
            all
        }
        let mut sets = Vec::new();
        for (scale, offset) in sweep_configs() {
            sets.push(transform(&room().0, scale, offset));
        }
        let (verts, faces) = jittered_sphere(4, 1, 1e-3, Vec3::splat(7.0));
        sets.push(mesh_tris(&verts, &faces));
        for tris in sets {
            let data = build_bvh(&tris);
            check(&data.nodes, &data.prim_indices, &tris, 0);
            // obvhs's own validation, too.
            let aabbs: Vec<Aabb> = tris
                .iter()
                .map(|t| Aabb::from_points(&t.v.map(Vec3A::from)))
                .collect();
            let cw = obvhs::cwbvh::CwBvh {
                nodes: data.nodes.clone(),
                primitive_indices: data.prim_indices.clone(),
                total_aabb: Aabb::empty(),
                exact_node_aabbs: None,
                uses_spatial_splits: false,
            };
            let res = cw.validate(&aabbs, false);
            assert!((res.max_depth as usize) <= MAX_DEPTH);
        }
    }

    #[test]
    fn build_is_deterministic_and_handles_edge_cases() {
        let (unit, _) = room();
        let a = build_bvh(&unit);
        let b = build_bvh(&unit);
        assert_eq!(
            bytemuck::cast_slice::<_, u8>(&a.nodes),
            bytemuck::cast_slice::<_, u8>(&b.nodes)
        );
        assert_eq!(a.prim_indices, b.prim_indices);

        // Empty.
        let empty = build_bvh(&[]);
        assert!(empty.nodes.is_empty() && empty.prim_indices.is_empty());
        let tr = tracer(&empty, &[]);
        assert!(tr.closest_hit(Vec3::ZERO, Vec3::X, f32::INFINITY).is_none());
        assert!(!tr.occluded(Vec3::ZERO, Vec3::X, f32::INFINITY));
        let mut out = vec![];
        tr.all_hits(
            Vec3::ZERO,
            Vec3::X,
            f32::NEG_INFINITY,
            f32::INFINITY,
            &mut out,
        );
        assert!(out.is_empty());

        // One and two triangles; a non-finite and a degenerate one.
        let t0 = to_tri(Vec3::ZERO, Vec3::X, Vec3::Y);
        let t1 = to_tri(
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(1.0, 0.0, 1.0),
            Vec3::new(0.0, 1.0, 1.0),
        );
        let bad = to_tri(Vec3::new(f32::NAN, 0.0, 0.0), Vec3::X, Vec3::Y);
        let deg = to_tri(Vec3::ZERO, Vec3::X, Vec3::X * 2.0);
        for tris in [vec![t0], vec![t0, t1], vec![bad, t0, deg, t1]] {
            let data = build_bvh(&tris);
            let tr = tracer(&data, &tris);
            let o = Vec3::new(0.2, 0.2, 5.0);
            let h = tr.closest_hit(o, -Vec3::Z, f32::INFINITY).expect("hit");
            assert_eq!(h.point.triangle as usize, tris.len() - 1);
            assert!(h.point.ng.is_finite());
            tr.all_hits(o, -Vec3::Z, f32::NEG_INFINITY, f32::INFINITY, &mut out);
            assert_eq!(out.len(), tris.len().min(2));
            // Zero, NaN and tiny directions; NaN and non-positive t_max.
            assert!(tr.closest_hit(o, Vec3::ZERO, f32::INFINITY).is_none());
            assert!(
                tr.closest_hit(o, Vec3::splat(f32::NAN), f32::INFINITY)
                    .is_none()
            );
            assert!(tr.closest_hit(o, -Vec3::Z, f32::NAN).is_none());
            assert!(tr.closest_hit(o, -Vec3::Z, 0.0).is_none());
            let tiny = tr.closest_hit(o, Vec3::new(1e-30, -1e-31, -1e-25), f32::INFINITY);
            assert!(tiny.is_some_and(|h| h.t.is_finite() && h.t > 1e24));
            // A direction with exact and negative zeros.
            assert!(
                tr.closest_hit(
                    Vec3::new(0.2, 0.2, -3.0),
                    Vec3::new(-0.0, 0.0, 1.0),
                    f32::INFINITY
                )
                .is_some()
            );
        }
    }

    /// Millimetre-scale geometry close to the origin (obvhs culls boxes
    /// within an absolute t of 1e-4) and tiny direction components (obvhs
    /// clamps |d| < f32::EPSILON).
    #[test]
    fn tiny_scenes_and_directions() {
        let tris = transform(&room().0, 1e-4, Vec3::ZERO);
        let data = build_bvh(&tris);
        let tr = tracer(&data, &tris);
        let mut rng = Rng::new(8, 0, 0);
        for _ in 0..10_000 {
            let o = rng.vec(0.1e-4, 0.9e-4);
            if inside_a_block(o * 1e4, 0.01) {
                continue;
            }
            // Unit and tiny directions alike must hit the closed room.
            let d = rng.dir();
            for s in [1.0, 1e-9, 1e-20] {
                let h = tr.closest_hit(o, d * s, f32::INFINITY);
                let b = brute_closest(&tris, o, d * s, f32::INFINITY);
                assert_eq!(
                    h.map(|h| (h.point.triangle, h.t.to_bits())),
                    b.map(|(i, b)| (i, b.t.to_bits()))
                );
                assert!(h.is_some());
            }
        }
    }

    #[test]
    fn corrupted_arrays_are_rejected() {
        let (unit, _) = room();
        let (verts, faces) = jittered_sphere(2, 4, 0.2, Vec3::splat(0.5));
        let mut tris = unit;
        tris.extend(mesh_tris(&verts, &faces));
        let data = build_bvh(&tris);
        assert!(data.nodes.len() > 4);
        let inner = data
            .nodes
            .iter()
            .position(|n| n.imask != 0)
            .expect("an inner node");
        let leafy = data
            .nodes
            .iter()
            .position(|n| {
                n.child_meta
                    .iter()
                    .zip(0..)
                    .any(|(&m, s)| m != 0 && n.imask & (1 << s) == 0)
            })
            .expect("a node with a leaf");
        let n = data.nodes.len();
        type Corrupt = Box<dyn Fn(&mut Vec<CwBvhNode>, &mut Vec<u32>)>;
        let cases: Vec<(Corrupt, &str)> = vec![
            (
                Box::new(move |nodes, _| nodes[inner].child_base_idx = 99_999),
                "out of range",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].child_base_idx = n as u32 - 1),
                "out of range",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].child_base_idx = inner as u32),
                "does not come after",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].child_base_idx = 0),
                "does not come after",
            ),
            (
                Box::new(move |nodes, _| nodes[leafy].primitive_base_idx = u32::MAX - 3),
                "past the",
            ),
            (
                Box::new(move |_, prims| prims[3] = 1_000_000),
                "refers to triangle",
            ),
            (
                Box::new(move |_, prims| prims.truncate(5)),
                "primitive indices but",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].e[1] = 0),
                "scale exponent",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].e[2] = 255),
                "scale exponent",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].p.x = f32::NAN),
                "non-finite origin",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].imask ^= 0xff),
                "metadata",
            ),
            (
                Box::new(move |nodes, _| nodes[leafy].child_meta = [0xff; 8]),
                "metadata",
            ),
            (
                Box::new(move |nodes, _| {
                    let c = nodes[0].child_base_idx;
                    let k = nodes
                        .iter()
                        .position(|x| x.imask != 0 && x.child_base_idx > c + 8)
                        .unwrap_or(0);
                    if k != 0 {
                        nodes[k].child_base_idx = nodes[0].child_base_idx;
                    } else {
                        nodes.clear();
                    }
                }),
                "",
            ),
            (Box::new(move |nodes, _| nodes.clear()), "no nodes"),
        ];
        for (k, (corrupt, msg)) in cases.iter().enumerate() {
            let mut nodes = data.nodes.clone();
            let mut prims = data.prim_indices.clone();
            corrupt(&mut nodes, &mut prims);
            match Tracer::new(&nodes, &prims, &tris) {
                Ok(_) => panic!("case {k}: corrupted arrays accepted"),
                Err(e) => {
                    let s = e.to_string();
                    assert!(s.contains(msg) && !s.contains('\n'), "case {k}: {s}");
                }
            }
        }
        // Random byte flips: either rejected, or queries neither panic nor
        // loop and return finite hits.
        let mut rng = Rng::new(99, 0, 0);
        let mut accepted = 0;
        for _ in 0..3000 {
            let mut nodes = data.nodes.clone();
            let prims = data.prim_indices.clone();
            let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut nodes);
            for _ in 0..1 + rng.next_u64() % 3 {
                let at = (rng.next_u64() % bytes.len() as u64) as usize;
                bytes[at] ^= 1 << (rng.next_u64() % 8);
            }
            if let Ok(tr) = Tracer::new(&nodes, &prims, &tris) {
                accepted += 1;
                let mut out = Vec::new();
                for _ in 0..20 {
                    let o = rng.vec(-0.5, 1.5);
                    let d = rng.dir();
                    if let Some(h) = tr.closest_hit(o, d, f32::INFINITY) {
                        assert!(h.t.is_finite() && h.point.p.is_finite());
                    }
                    tr.occluded(o, d, 1.0);
                    tr.all_hits(o, d, f32::NEG_INFINITY, f32::INFINITY, &mut out);
                }
            }
        }
        // Most flips hit box bytes, which are structurally harmless.
        assert!(accepted > 100);
    }
}
