//! Closest-hit, occlusion, all-hits and capsule queries over an 8-wide BVH
//! that can live in borrowed (memory-mapped) arrays.
//!
//! # Layout
//!
//! Two arrays, both plain records of [`crate::records`]:
//!
//! - [`BvhNode`]s (256 bytes, four cache lines, 64-byte aligned): the exact
//!   `f32` boxes of a node's eight children in structure-of-arrays form and
//!   the eight child references (inner node, leaf, or empty). Node 0 is the
//!   root; a child comes after its parent (the layout is depth first).
//! - [`TriPack`]s (160 bytes): a leaf's triangles, four per pack, their
//!   vertices stored (bit-identical copies of the scene's) as structure of
//!   arrays so that the watertight test's `f32` edge test runs on four
//!   triangles at once, with each lane's triangle index. A leaf is a run of
//!   1 to 8 consecutive packs, in the order the leaves are laid out.
//!   Degenerate (zero-area or non-finite) triangles, which the watertight
//!   test never reports, are left out.
//!
//! # Tests on four lanes
//!
//! Both the box test (two halves of four slots) and the edge test run on
//! four `f32` lanes (`F4`, glam's `Vec4`: one SSE instruction per
//! operation on x86_64, the baseline, so no `target-cpu` flag and no
//! `unsafe` here; plain lane loops on other targets) that compute exactly
//! what the scalar code says: the same IEEE operations in the same order,
//! no fused multiply-add. The traversal is compiled twice, for the
//! baseline and for AVX2 (the same operations in VEX form, picked at run
//! time; `traverse`), and both give the same bits. So the
//! edge test of a lane is bit for bit [`crate::ray`]'s, and the `f64`
//! distance computation of its candidates is the very same function: a
//! hit's `t` and triangle do not depend on the layout.
//!
//! The box test is the slab test in world space with a relative margin
//! that bounds its rounding (see `NodeRay`): scale invariant, no absolute
//! epsilon (but for the underflow of distances below `2^-126`), and a
//! direction component of zero is handled without special cases (the NaN
//! of `0 * inf` is ignored by the min/max order).
//!
//! # Queries
//!
//! Closest hit and occlusion both visit a node's hit children near first
//! (the loads of the others are started at once, so that their cache
//! misses overlap); closest hit shrinks its limit as hits are found and
//! skips stacked subtrees that start beyond it, occlusion stops at the
//! first hit. Exactly equal distances are resolved toward the lower
//! triangle index, so every answer equals the brute-force one.
//!
//! # Build
//!
//! A binned SAH builder (32 or 16 bins on the three axes, costs counted in
//! packs of four triangles) that fills each node with up to eight children
//! by splitting the child of largest area, as Embree's builders do. The
//! subtrees are built in parallel (rayon) but each is a pure function of
//! its triangles, and the tree is laid out (depth first) in one serial pass,
//! so the bytes do not depend on the number of threads. Below a fixed depth
//! (which SAH splits reach only for pathological input) it splits at the
//! median, which bounds the depth.
//!
//! [`Tracer::new`] checks every index of the arrays once (and that the
//! packs hold exactly the scene's vertices), so that queries on arrays read
//! back from a file can neither panic nor loop.
// Comparisons are written `!(x > y)` where a NaN must take the rejecting
// branch; `partial_cmp` would obscure that.
#![allow(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "negated comparisons deliberately send NaN to the rejecting branch"
)]

use glam::{Vec3, Vec3A};

use crate::ray::{
    RayPre, Segment, SurfacePoint, TriHit, intersect_candidate, is_degenerate, shadow_segment,
};
use crate::records::{BVH_EMPTY, BVH_LEAF, BvhNode, TriPack, Triangle};

/// Owned BVH as produced by the build; stored in the cache as two arrays
/// (sections `bvh_nodes`, `bvh_tris`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BvhData {
    /// The nodes; node 0 is the root (empty when no triangle can be hit).
    pub nodes: Vec<BvhNode>,
    /// The leaves' triangles, four per pack.
    pub packs: Vec<TriPack>,
}

// ---------------------------------------------------------------------------
// Four lanes.

/// Four `f32` lanes: glam's `Vec4`, one SSE register on x86_64 (plain
/// lane loops elsewhere), so that every operation is one instruction and
/// computes what the scalar code would, lane by lane (IEEE add, subtract
/// and multiply; no fused multiply-add).
///
/// `max` and `min` are SSE's `maxps`/`minps` (`self > o ? self : o`, the
/// second operand when either is NaN); glam's scalar fallback ignores a
/// NaN instead. The node test only ever has a NaN in the first operand
/// (its accumulators never are), where both give the second: the same
/// result on every target.
#[derive(Clone, Copy, Debug)]
struct F4(glam::Vec4);

impl F4 {
    #[inline(always)]
    fn splat(x: f32) -> F4 {
        F4(glam::Vec4::splat(x))
    }
    #[inline(always)]
    fn load(a: &[f32; 4]) -> F4 {
        F4(glam::Vec4::from_array(*a))
    }
    #[inline(always)]
    fn lanes(self) -> [f32; 4] {
        self.0.to_array()
    }
    #[inline(always)]
    fn sub(self, o: F4) -> F4 {
        F4(self.0 - o.0)
    }
    #[inline(always)]
    fn add(self, o: F4) -> F4 {
        F4(self.0 + o.0)
    }
    #[inline(always)]
    fn mul(self, o: F4) -> F4 {
        F4(self.0 * o.0)
    }
    /// `self > o ? self : o` per lane where `o` is not NaN.
    #[inline(always)]
    fn max(self, o: F4) -> F4 {
        F4(self.0.max(o.0))
    }
    /// `self < o ? self : o` per lane where `o` is not NaN.
    #[inline(always)]
    fn min(self, o: F4) -> F4 {
        F4(self.0.min(o.0))
    }
    /// Bit `i` set where `self[i] < o[i]`.
    #[inline(always)]
    fn lt_mask(self, o: F4) -> u32 {
        self.0.cmplt(o.0).bitmask()
    }
    /// Bit `i` set where `self[i]` is NaN.
    #[inline(always)]
    fn unord_mask(self) -> u32 {
        self.0.is_nan_mask().bitmask()
    }
    /// Bit `i` set where `self[i] <= o[i]`.
    #[inline(always)]
    fn le_mask(self, o: F4) -> u32 {
        self.0.cmple(o.0).bitmask()
    }
}

// ---------------------------------------------------------------------------
// Node test.

/// Relative margin of the box test, `1 + 2^-20`: the far distances are
/// scaled up by it (see [`NodeRay`]).
const FAR_SCALE: f32 = 1.0 + 1.0 / (1u32 << 20) as f32;

/// Per-ray data of the box test.
///
/// A slab plane `b` is crossed at `t = (b - o) / d`, computed as
/// `fl(fl(b - o) * fl(1/d))`: three roundings, so the computed value is
/// within a factor `(1 ± u)^3` of the exact one (`u = 2^-24`) while nothing
/// over- or underflows. The far distances use `fl(fl(1/d) * S)` with
/// [`FAR_SCALE`] `S = 1 + 2^-20 = 1 + 16u` instead, and the limit `t_max` is
/// scaled by `S` too: then every computed far distance is at least
/// `(1 - u)^4 S > (1 + u)^3` times the exact one, above every computed near
/// distance whenever the exact interval is non-empty, so a box the ray
/// meets in `[0, t_max]` is never culled. An absolute `2^-126` added to the
/// far side covers the underflow of distances below the normal range.
/// Directions with a component of magnitude below `2^-126` or above
/// `2^125` or more (where `1/d` is not a normal number) test every box as hit.
#[derive(Clone, Copy, Debug)]
struct NodeRay {
    o: [F4; 3],
    inv_near: [F4; 3],
    inv_far: [F4; 3],
    /// 1 where `d < 0` (the near plane is the maximum), else 0.
    neg: [usize; 3],
}

/// Smallest positive normal `f32`: the absolute part of the box margin.
const TINY: f32 = f32::MIN_POSITIVE;

impl NodeRay {
    #[inline(always)]
    fn new(o: Vec3, d: Vec3) -> NodeRay {
        // Adding +0.0 turns -0.0 into +0.0 (so 1/d is +inf and the sign test
        // agrees) and leaves everything else alone.
        let d = d + Vec3::ZERO;
        // Zero, or a biased exponent in 1..=251 (normal, below 2^125).
        let ok = |x: f32| x == 0.0 || ((x.to_bits() >> 23) & 0xff).wrapping_sub(1) < 251;
        let neg = [
            usize::from(d.x < 0.0),
            usize::from(d.y < 0.0),
            usize::from(d.z < 0.0),
        ];
        if !(ok(d.x) && ok(d.y) && ok(d.z) && o.is_finite()) {
            // Every distance is 0 (or NaN, which is ignored): every box hit.
            return NodeRay {
                o: [F4::splat(0.0); 3],
                inv_near: [F4::splat(0.0); 3],
                inv_far: [F4::splat(0.0); 3],
                neg,
            };
        }
        // One four-lane division (the same per-lane IEEE quotients).
        let inv = Vec3A::ONE / Vec3A::from(d);
        NodeRay {
            o: [F4::splat(o.x), F4::splat(o.y), F4::splat(o.z)],
            inv_near: [F4::splat(inv.x), F4::splat(inv.y), F4::splat(inv.z)],
            inv_far: [
                F4::splat(inv.x * FAR_SCALE),
                F4::splat(inv.y * FAR_SCALE),
                F4::splat(inv.z * FAR_SCALE),
            ],
            neg,
        }
    }
}

/// The limit the box test compares with: `t_max` scaled by [`FAR_SCALE`]
/// (see [`NodeRay`]).
#[inline(always)]
fn node_limit(t_max: f32) -> F4 {
    F4::splat(t_max * FAR_SCALE)
}

/// Tests `r` against the eight child boxes of `n` for `t` in
/// `[0, limit]` (`limit` from [`node_limit`]): the hit mask (bit `i` for
/// slot `i`) and the entry distances, as two four-lane halves.
#[inline(always)]
fn intersect_node(n: &BvhNode, r: &NodeRay, limit: F4) -> (u32, [F4; 2]) {
    let (m0, t0) = intersect_half::<0>(n, r, limit);
    let (m1, t1) = intersect_half::<1>(n, r, limit);
    (m0 | m1 << 4, [t0, t1])
}

/// [`intersect_node`] for slots `4H..4H + 4`.
#[inline(always)]
fn intersect_half<const H: usize>(n: &BvhNode, r: &NodeRay, limit: F4) -> (u32, F4) {
    let [nx, ny, nz] = r.neg;
    let b = |k: usize| {
        let x: &[[f32; 4]; 2] = bytemuck::cast_ref(&n.bounds[k]);
        F4::load(&x[H])
    };
    // The NaN of a zero direction component against a plane through the
    // origin must be ignored: each distance is the first operand of its
    // max/min, so a NaN yields the accumulated value.
    let tnz = b(4 + (nz & 1)).sub(r.o[2]).mul(r.inv_near[2]);
    let tny = b(2 + (ny & 1)).sub(r.o[1]).mul(r.inv_near[1]);
    let tnx = b(nx & 1).sub(r.o[0]).mul(r.inv_near[0]);
    let tfz = b(5 - (nz & 1)).sub(r.o[2]).mul(r.inv_far[2]);
    let tfy = b(3 - (ny & 1)).sub(r.o[1]).mul(r.inv_far[1]);
    let tfx = b(1 - (nx & 1)).sub(r.o[0]).mul(r.inv_far[0]);
    let tn = tnx.max(tny.max(tnz.max(F4::splat(0.0))));
    let tf = tfx.min(tfy.min(tfz.min(limit)));
    (tn.le_mask(tf.add(F4::splat(TINY))), tn)
}

// ---------------------------------------------------------------------------
// Triangle test.

/// Per-ray data of the four-lane edge test: [`RayPre`]'s `f32` part.
#[derive(Clone, Copy, Debug)]
struct TriRay {
    kx: usize,
    ky: usize,
    kz: usize,
    o: [F4; 3],
    sx: F4,
    sy: F4,
}

impl TriRay {
    #[inline(always)]
    fn new(p: &RayPre) -> TriRay {
        TriRay {
            kx: p.kx,
            ky: p.ky,
            kz: p.kz,
            o: p.o32.map(F4::splat),
            sx: F4::splat(p.sx32),
            sy: F4::splat(p.sy32),
        }
    }
}

/// [`crate::ray::edge_test_f32`] on the four lanes of `p`: bit `i` set where lane `i`
/// passes (the same operations, lane by lane).
#[inline(always)]
fn edge_test4(p: &TriPack, r: &TriRay) -> u32 {
    let [ox, oy, oz] = r.o;
    let (v0, v1, v2) = (&p.v[0], &p.v[1], &p.v[2]);
    let (kx, ky, kz) = (r.kx, r.ky, r.kz);
    let q0z = F4::load(&v0[kz]).sub(oz);
    let q1z = F4::load(&v1[kz]).sub(oz);
    let q2z = F4::load(&v2[kz]).sub(oz);
    let q0x = F4::load(&v0[kx]).sub(ox).add(r.sx.mul(q0z));
    let q0y = F4::load(&v0[ky]).sub(oy).add(r.sy.mul(q0z));
    let q1x = F4::load(&v1[kx]).sub(ox).add(r.sx.mul(q1z));
    let q1y = F4::load(&v1[ky]).sub(oy).add(r.sy.mul(q1z));
    let q2x = F4::load(&v2[kx]).sub(ox).add(r.sx.mul(q2z));
    let q2y = F4::load(&v2[ky]).sub(oy).add(r.sy.mul(q2z));
    let e0 = q1x.mul(q2y).sub(q1y.mul(q2x));
    let e1 = q2x.mul(q0y).sub(q2y.mul(q0x));
    let e2 = q0x.mul(q1y).sub(q0y.mul(q1x));
    let sum = e0.add(e1).add(e2);
    // Per lane, the scalar test's `(e0 < 0 || e1 < 0 || e2 < 0) && (e0 > 0
    // || e1 > 0 || e2 > 0)` rejects, and so does `e0 + e1 + e2 == 0`: the
    // same truth values, as bit masks.
    let z = F4::splat(0.0);
    let neg = e0.lt_mask(z) | e1.lt_mask(z) | e2.lt_mask(z);
    let pos = z.lt_mask(e0) | z.lt_mask(e1) | z.lt_mask(e2);
    let nonzero = sum.lt_mask(z) | z.lt_mask(sum) | sum.unord_mask();
    !(neg & pos) & nonzero & 0xf
}

/// Lane `i`'s vertices.
#[inline(always)]
fn lane_vertices(p: &TriPack, i: usize) -> [[f32; 3]; 3] {
    std::array::from_fn(|k| std::array::from_fn(|a| p.v[k][a][i]))
}

// ---------------------------------------------------------------------------
// Errors and validation.

/// A structural defect in BVH arrays (for example read from a corrupted
/// cache file).
#[derive(Debug, thiserror::Error)]
pub enum BvhError {
    /// The BVH has no nodes but has triangle packs.
    #[error("BVH has no nodes but {packs} triangle packs")]
    Empty {
        /// Number of packs.
        packs: usize,
    },
    /// The BVH has nodes but no triangle packs.
    #[error("BVH has {nodes} nodes but no triangle packs")]
    NoPacks {
        /// Number of nodes.
        nodes: usize,
    },
    /// The BVH has more nodes or packs than child references can address.
    #[error("BVH has {nodes} nodes and {packs} packs, more than references can address")]
    TooLarge {
        /// Number of nodes.
        nodes: usize,
        /// Number of packs.
        packs: usize,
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
    /// A leaf's pack range runs past the packs.
    #[error("BVH node {node} child slot {slot} has packs up to {end}, past the {len} packs")]
    PackRange {
        /// Node index.
        node: usize,
        /// Child slot.
        slot: usize,
        /// One past the last pack.
        end: u64,
        /// Number of packs.
        len: usize,
    },
    /// A pack lane refers to a triangle that does not exist.
    #[error("BVH pack {pack} lane {lane} refers to triangle {index} ({len} triangles)")]
    PackIndex {
        /// Pack index.
        pack: usize,
        /// Lane.
        lane: usize,
        /// The triangle index stored there.
        index: u32,
        /// Number of triangles.
        len: usize,
    },
    /// A pack lane's vertices are not its triangle's, or the triangle is
    /// degenerate.
    #[error("BVH pack {pack} lane {lane} does not hold triangle {index} (or it is degenerate)")]
    PackVertices {
        /// Pack index.
        pack: usize,
        /// Lane.
        lane: usize,
        /// The triangle index stored there.
        index: u32,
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

/// Deepest inner-node level accepted (the root is level 0).
const MAX_DEPTH: usize = 40;
/// Entries of the traversal stack kept inline (set to zero for every ray,
/// so not more than needed). A visit pushes at most seven of a node's eight
/// children, once per level of the current path; rays through SAH trees of
/// a million triangles (about seven levels) rarely hold more than a dozen.
/// Deeper stacks spill to the heap.
const STACK_INLINE: usize = 32;

/// The traversal stack: (child reference, entry distance) pairs, packed in
/// one `u64` each (so that the inline part is zeroed with a few wide
/// stores).
struct Stack {
    inline: [u64; STACK_INLINE],
    spill: Vec<u64>,
    len: usize,
}

impl Stack {
    #[inline(always)]
    fn new() -> Stack {
        Stack {
            inline: [0; STACK_INLINE],
            spill: Vec::new(),
            len: 0,
        }
    }
    #[inline(always)]
    fn push(&mut self, (c, t): (u32, f32)) {
        let e = u64::from(c) | u64::from(t.to_bits()) << 32;
        if let Some(slot) = self.inline.get_mut(self.len) {
            *slot = e;
        } else {
            self.spill.push(e);
        }
        self.len += 1;
    }
    #[inline(always)]
    fn pop(&mut self) -> Option<(u32, f32)> {
        self.len = self.len.checked_sub(1)?;
        let e = match self.inline.get(self.len) {
            Some(&e) => e,
            None => self.spill.pop()?,
        };
        Some((e as u32, f32::from_bits((e >> 32) as u32)))
    }
}

/// Marks a node not (yet) claimed as anyone's child in `Tracer::new`.
const UNCLAIMED: u8 = u8::MAX;
/// Marks a node claimed by a node the root cannot reach.
const UNREACHABLE: u8 = u8::MAX - 1;

/// Largest pack index a leaf reference can hold (exclusive).
const MAX_PACKS: usize = 1 << 28;

/// The leaf reference's pack range.
#[inline(always)]
fn leaf_packs(c: u32) -> (usize, usize) {
    let first = (c & (MAX_PACKS as u32 - 1)) as usize;
    let n = ((c >> 28) & 7) as usize + 1;
    (first, n)
}

/// A leaf reference for `n` packs (1 to 8) from `first`.
fn leaf_ref(first: usize, n: usize) -> u32 {
    debug_assert!((1..=8).contains(&n) && first < MAX_PACKS);
    BVH_LEAF | ((n as u32 - 1) << 28) | first as u32
}

/// Checks node `i`'s child references against the array sizes and claims
/// its inner children in `depth` (one entry per node): they must exist,
/// come after `i`, not be anyone else's, and not be too deep.
fn check_node(i: usize, node: &BvhNode, depth: &mut [u8], packs: usize) -> Result<(), BvhError> {
    let child_depth = if depth[i] >= UNREACHABLE {
        // Not reachable from the root: never traversed, but its children
        // must still not be claimed twice.
        UNREACHABLE
    } else {
        depth[i] + 1
    };
    for (slot, &c) in node.child.iter().enumerate() {
        if c == BVH_EMPTY {
            continue;
        }
        if c & BVH_LEAF != 0 {
            let (first, n) = leaf_packs(c);
            let end = (first + n) as u64;
            if end > packs as u64 {
                return Err(BvhError::PackRange {
                    node: i,
                    slot,
                    end,
                    len: packs,
                });
            }
            continue;
        }
        let c = c as usize;
        if c >= depth.len() {
            return Err(BvhError::ChildIndex {
                node: i,
                index: c as u64,
                len: depth.len(),
            });
        }
        if c <= i {
            return Err(BvhError::ChildOrder { node: i, child: c });
        }
        if child_depth != UNREACHABLE && child_depth as usize > MAX_DEPTH {
            return Err(BvhError::TooDeep {
                node: i,
                depth: child_depth as usize,
                max: MAX_DEPTH,
            });
        }
        if depth[c] != UNCLAIMED {
            return Err(BvhError::SharedChild { node: c });
        }
        depth[c] = child_depth;
    }
    Ok(())
}

/// Checks that every used lane of every pack holds, bit for bit, a
/// non-degenerate triangle of `tris`.
fn check_packs(packs: &[TriPack], tris: &[Triangle]) -> Result<(), BvhError> {
    for (pi, p) in packs.iter().enumerate() {
        for (lane, &index) in p.tri.iter().enumerate() {
            if index == BVH_EMPTY {
                continue;
            }
            let Some(tri) = tris.get(index as usize) else {
                return Err(BvhError::PackIndex {
                    pack: pi,
                    lane,
                    index,
                    len: tris.len(),
                });
            };
            let v = lane_vertices(p, lane);
            let same = v
                .iter()
                .flatten()
                .zip(tri.v.iter().flatten())
                .all(|(a, b)| a.to_bits() == b.to_bits());
            if !same || is_degenerate(tri) {
                return Err(BvhError::PackVertices {
                    pack: pi,
                    lane,
                    index,
                });
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// The tracer.

/// Borrowed view for tracing, over owned vectors or over slices mapped from
/// the cache file (nothing is copied).
#[derive(Clone, Copy, Debug)]
pub struct Tracer<'a> {
    nodes: &'a [BvhNode],
    packs: &'a [TriPack],
    tris: &'a [Triangle],
    /// Whether the BVH outgrows a core's cache (a few MiB), so that
    /// starting the loads of a node's hit children early pays.
    big: bool,
}

/// Bytes of BVH above which [`Tracer`] starts child loads early.
const BIG_BVH_BYTES: usize = 1 << 21;

/// A ray hit: the ray parameter and the surface point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit, in units of the ray direction.
    pub t: f32,
    /// The hit point, its error bound, the triangle's normal and index.
    pub point: SurfacePoint,
}

/// A ray for the traversal: both tests' per-ray data.
struct Ray4 {
    node: NodeRay,
    tri: TriRay,
    pre: RayPre,
}

impl Ray4 {
    #[inline(always)]
    fn new(o: Vec3, d: Vec3, pre: RayPre) -> Ray4 {
        Ray4 {
            node: NodeRay::new(o, d),
            tri: TriRay::new(&pre),
            pre,
        }
    }
}

/// [`Tracer::ordered`] for the ray `o + t d` (`pre` its watertight setup),
/// compiled twice: for the x86-64 baseline (SSE2) and for CPUs with AVX2,
/// picked at run time (the `multiversion` crate). The AVX2 clone encodes
/// the same four-lane IEEE operations in VEX form (three operands, fewer
/// register copies) and nothing else: no fused multiply-add is formed
/// (Rust never contracts `a * b + c`), so both clones give the same bits
/// and a cache baked on one machine is byte-identical to another's.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn traverse<const ANY: bool>(
    tracer: &Tracer<'_>,
    o: Vec3,
    d: Vec3,
    pre: RayPre,
    t_max: f32,
    skip: [u32; 2],
) -> Option<(TriHit, u32, Triangle)> {
    tracer.ordered::<ANY>(&Ray4::new(o, d, pre), t_max, skip)
}

impl<'a> Tracer<'a> {
    /// Checks every index (node children, leaf pack ranges, pack triangle
    /// indices against `tris.len()`, the tree shape and depth) and that the
    /// packs hold exactly the scene's vertices, so that no later query can
    /// panic or loop on corrupted arrays and every answer is the brute-force
    /// one over the packed triangles. O(nodes + packs).
    pub fn new(
        nodes: &'a [BvhNode],
        packs: &'a [TriPack],
        tris: &'a [Triangle],
    ) -> Result<Self, BvhError> {
        if nodes.is_empty() && !packs.is_empty() {
            return Err(BvhError::Empty { packs: packs.len() });
        }
        if packs.is_empty() && !nodes.is_empty() {
            return Err(BvhError::NoPacks { nodes: nodes.len() });
        }
        if nodes.len() >= BVH_LEAF as usize || packs.len() >= MAX_PACKS {
            return Err(BvhError::TooLarge {
                nodes: nodes.len(),
                packs: packs.len(),
            });
        }
        check_packs(packs, tris)?;
        // Depth of every node claimed so far as a child (UNCLAIMED: not a
        // child of anything yet; UNREACHABLE: a child of an unreachable
        // node). Children come after their parents, so one pass in index
        // order sees every parent before its children.
        let mut depth = vec![UNCLAIMED; nodes.len()];
        if let Some(d) = depth.first_mut() {
            *d = 0;
        }
        for (i, node) in nodes.iter().enumerate() {
            check_node(i, node, &mut depth, packs.len())?;
        }
        let bytes = size_of_val(nodes) + size_of_val(packs);
        Ok(Tracer {
            nodes,
            packs,
            tris,
            big: bytes > BIG_BVH_BYTES,
        })
    }

    /// The triangles the BVH indexes.
    #[inline]
    pub fn triangles(&self) -> &'a [Triangle] {
        self.tris
    }

    /// Starts loading the first cache line of child `c` (a node or a leaf's
    /// first pack), so that the loads of a node's hit children overlap: a
    /// load whose value goes nowhere but into `black_box`.
    #[inline(always)]
    fn touch(&self, c: u32) {
        if !self.big {
            // Everything is in cache already.
        } else if c & BVH_LEAF == 0 {
            if let Some(n) = self.nodes.get(c as usize) {
                // One value of each of the node's four cache lines.
                let b = &n.bounds;
                std::hint::black_box(
                    b[0][0].to_bits() ^ b[2][0].to_bits() ^ b[4][0].to_bits() ^ n.child[0],
                );
            }
        } else {
            let (first, _) = leaf_packs(c);
            if let Some(p) = self.packs.get(first) {
                // One value of each of the pack's (at most three) lines.
                std::hint::black_box(p.v[0][0][0].to_bits() ^ p.v[1][1][0].to_bits() ^ p.tri[0]);
            }
        }
    }

    /// The packs of leaf reference `c` (empty for a bad one, which
    /// `Tracer::new` rules out).
    #[inline(always)]
    fn leaf(&self, c: u32) -> &'a [TriPack] {
        let (first, n) = leaf_packs(c);
        self.packs.get(first..first + n).unwrap_or(&[])
    }

    /// Walks the tree in no particular order, calling `leaf(packs)` for
    /// every leaf whose box the ray meets within `[0, t_max]`, until it
    /// returns true.
    #[inline(always)]
    fn walk<F: FnMut(&'a [TriPack]) -> bool>(&self, r: &NodeRay, t_max: f32, mut leaf: F) {
        if self.nodes.is_empty() {
            return;
        }
        let limit = node_limit(t_max);
        let mut stack = Stack::new();
        let mut cur = 0u32;
        loop {
            while cur & BVH_LEAF == 0 {
                let Some(node) = self.nodes.get(cur as usize) else {
                    break;
                };
                let (mut mask, _) = intersect_node(node, r, limit);
                if mask == 0 {
                    cur = BVH_EMPTY;
                    break;
                }
                cur = node.child[(mask.trailing_zeros() & 7) as usize];
                mask &= mask - 1;
                while mask != 0 {
                    stack.push((node.child[(mask.trailing_zeros() & 7) as usize], 0.0));
                    mask &= mask - 1;
                }
            }
            if cur != BVH_EMPTY && cur & BVH_LEAF != 0 && leaf(self.leaf(cur)) {
                return;
            }
            let Some((next, _)) = stack.pop() else {
                return;
            };
            cur = next;
        }
    }

    /// Closest hit along `o + t d` for `t` in `(0, t_max)` (`d` any non-zero
    /// vector, `t` in units of `d`). Exactly equal distances are resolved
    /// toward the lower triangle index, so the result does not depend on the
    /// tree: it equals the brute-force minimum of `(t, triangle)` over all
    /// triangles with [`crate::ray::intersect_triangle`].
    pub fn closest_hit(&self, o: Vec3, d: Vec3, t_max: f32) -> Option<Hit> {
        // Written so that a NaN t_max is rejected.
        if !(t_max > 0.0) || self.nodes.is_empty() {
            return None;
        }
        let pre = RayPre::new(o, d)?;
        let (h, ti, tri) = traverse::<false>(self, o, d, pre, t_max, [BVH_EMPTY; 2])?;
        // The pack's vertices are the triangle's (checked by `Tracer::new`),
        // and already in cache.
        Some(Hit {
            t: h.t,
            point: SurfacePoint::from_barycentric(&tri, ti, h.b0, h.b1, h.b2),
        })
    }

    /// The closest-hit traversal: near child first, subtrees that start
    /// beyond the current best skipped when popped. With `ANY`, the first
    /// hit found in `(0, t_max)` instead (the occlusion query: near first
    /// finds a blocker sooner).
    #[inline(always)]
    fn ordered<const ANY: bool>(
        &self,
        r: &Ray4,
        t_max: f32,
        skip: [u32; 2],
    ) -> Option<(TriHit, u32, Triangle)> {
        let mut best: Option<(TriHit, u32, Triangle)> = None;
        let mut t_lim = t_max;
        let mut limit = node_limit(t_max);
        let mut stack = Stack::new();
        let mut cur = 0u32;
        loop {
            while cur & BVH_LEAF == 0 {
                let Some(node) = self.nodes.get(cur as usize) else {
                    cur = BVH_EMPTY;
                    break;
                };
                let (mask, tn) = intersect_node(node, &r.node, limit);
                match mask.count_ones() {
                    0 => {
                        cur = BVH_EMPTY;
                        break;
                    }
                    1 => cur = node.child[(mask.trailing_zeros() & 7) as usize],
                    _ if ANY => {
                        // Occlusion: the loads of all started; the children
                        // whose boxes hold the origin (entry distance 0) last,
                        // for they hold the triangle the ray leaves, which
                        // can only cost a rejected candidate; else slot order.
                        let at0 =
                            tn[0].le_mask(F4::splat(0.0)) | tn[1].le_mask(F4::splat(0.0)) << 4;
                        let ahead = mask & !at0;
                        let mut later = mask & at0;
                        let mut m = if ahead != 0 {
                            ahead
                        } else {
                            std::mem::take(&mut later)
                        };
                        while later != 0 {
                            let child = node.child[(later.trailing_zeros() & 7) as usize];
                            self.touch(child);
                            stack.push((child, 0.0));
                            later &= later - 1;
                        }
                        cur = node.child[(m.trailing_zeros() & 7) as usize];
                        m &= m - 1;
                        while m != 0 {
                            let child = node.child[(m.trailing_zeros() & 7) as usize];
                            self.touch(child);
                            stack.push((child, 0.0));
                            m &= m - 1;
                        }
                    }
                    _ => {
                        // Sort the hit children by entry distance (slot order
                        // on ties), continue with the nearest and push the
                        // others farthest first.
                        let mut c = [(0f32, 0u32); 8];
                        let mut n = 0;
                        let mut m = mask;
                        while m != 0 {
                            let s = (m.trailing_zeros() & 7) as usize;
                            let e = (tn[(s >> 2) & 1].lanes()[s & 3], node.child[s]);
                            let mut j = n;
                            while j > 0 && c[j - 1].0 > e.0 {
                                c[j] = c[j - 1];
                                j -= 1;
                            }
                            c[j] = e;
                            n += 1;
                            m &= m - 1;
                        }
                        cur = c[0].1;
                        for &(_, child) in &c[1..n] {
                            self.touch(child);
                        }
                        for &(t, child) in c[1..n].iter().rev() {
                            stack.push((child, t));
                        }
                    }
                }
            }
            if cur != BVH_EMPTY {
                let mut shrunk = false;
                for p in self.leaf(cur) {
                    let mut m = edge_test4(p, &r.tri);
                    while m != 0 {
                        let lane = m.trailing_zeros() as usize & 3;
                        m &= m - 1;
                        let ti = p.tri[lane];
                        if ti == BVH_EMPTY || ti == skip[0] || ti == skip[1] {
                            continue;
                        }
                        let v = lane_vertices(p, lane);
                        if let Some(h) = intersect_candidate(&v, &r.pre, t_lim) {
                            if ANY {
                                if h.t < t_lim {
                                    return Some((h, ti, Triangle { v }));
                                }
                                continue;
                            }
                            let better = match best {
                                None => h.t < t_lim,
                                Some((b, bi, _)) => h.t < b.t || (h.t == b.t && ti < bi),
                            };
                            if better {
                                best = Some((h, ti, Triangle { v }));
                                t_lim = h.t;
                                shrunk = true;
                            }
                        }
                    }
                }
                if shrunk {
                    limit = node_limit(t_lim);
                }
            }
            // Pop the next subtree that starts within the limit.
            loop {
                let Some((next, t)) = stack.pop() else {
                    return best;
                };
                if t <= limit.lanes()[0] {
                    cur = next;
                    break;
                }
            }
        }
    }

    /// Is there any hit with `t` in `(0, t_max)`? Stops at the first one
    /// found.
    pub fn occluded(&self, o: Vec3, d: Vec3, t_max: f32) -> bool {
        self.occluded_skipping(o, d, t_max, [BVH_EMPTY; 2])
    }

    /// [`Tracer::occluded`] with the triangles `skip` left out.
    fn occluded_skipping(&self, o: Vec3, d: Vec3, t_max: f32, skip: [u32; 2]) -> bool {
        if !(t_max > 0.0) || self.nodes.is_empty() {
            return false;
        }
        let Some(pre) = RayPre::new(o, d) else {
            return false;
        };
        traverse::<true>(self, o, d, pre, t_max, skip).is_some()
    }

    /// The first triangle found that blocks `seg` (not necessarily the
    /// nearest), or `None` if nothing does: [`Tracer::occluded`] that also
    /// says which triangle, for callers that cache recent occluders.
    pub fn occluder(&self, seg: &Segment) -> Option<u32> {
        if !(seg.t_max > 0.0) || self.nodes.is_empty() {
            return None;
        }
        self.occluder_between(seg, [BVH_EMPTY; 2])
    }

    /// [`Tracer::occluder`] for a segment between two surface points
    /// ([`Segment::between`], [`shadow_segment`]) that leaves out their own
    /// triangles `ends`: the same answer, without the tests of the two
    /// triangles every such segment meets at its ends (a line meets a
    /// plane once, and the offsets put both crossings outside the segment,
    /// so the watertight test always rejects them, but only after its
    /// `f64` step).
    pub fn occluder_between(&self, seg: &Segment, ends: [u32; 2]) -> Option<u32> {
        if !(seg.t_max > 0.0) || self.nodes.is_empty() {
            return None;
        }
        traverse::<true>(self, seg.o, seg.d, seg.pre, seg.t_max, ends).map(|(_, ti, _)| ti)
    }

    /// Shadow test between surface points `a` and `b`, both ends offset
    /// ([`shadow_segment`]), their own triangles left out as in
    /// [`Tracer::occluder_between`]: true if nothing blocks the segment.
    pub fn visible_between(&self, a: &SurfacePoint, b: &SurfacePoint) -> bool {
        let (o, d, t_max) = shadow_segment(a.p, a.p_err, a.ng, b.p, b.p_err, b.ng);
        !self.occluded_skipping(o, d, t_max, [a.triangle, b.triangle])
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
            let r = Ray4::new(o, dir, pre);
            self.walk(&r.node, hi, |packs| {
                for p in packs {
                    let mut m = edge_test4(p, &r.tri);
                    while m != 0 {
                        let lane = m.trailing_zeros() as usize & 3;
                        m &= m - 1;
                        let ti = p.tri[lane];
                        if ti == BVH_EMPTY {
                            continue;
                        }
                        let tri = Triangle {
                            v: lane_vertices(p, lane),
                        };
                        if let Some(h) = intersect_candidate(&tri.v, &r.pre, hi)
                            && h.t > lo
                            && h.t < hi
                        {
                            out.push(Hit {
                                t: sign * h.t,
                                point: SurfacePoint::from_barycentric(&tri, ti, h.b0, h.b1, h.b2),
                            });
                        }
                    }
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

    /// Collects into `out` (cleared first) every triangle whose bounding box
    /// comes within `radius` (per axis) of the segment `a`–`b`:
    /// conservatively (it may list a few more where rounding is in doubt,
    /// never fewer), each triangle once. Returns false, with `out`
    /// incomplete, as soon as more than `limit` are found. `stack` is the
    /// caller's traversal stack (cleared first), so that many queries
    /// allocate nothing.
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
        let seg = Segment3::new(a, b);
        stack.push(0);
        while let Some(c) = stack.pop() {
            if c & BVH_LEAF == 0 {
                let Some(node) = self.nodes.get(c as usize) else {
                    continue;
                };
                for slot in 0..8 {
                    let child = node.child[slot];
                    if child == BVH_EMPTY {
                        continue;
                    }
                    let lo = Vec3::new(
                        node.bounds[0][slot],
                        node.bounds[2][slot],
                        node.bounds[4][slot],
                    );
                    let hi = Vec3::new(
                        node.bounds[1][slot],
                        node.bounds[3][slot],
                        node.bounds[5][slot],
                    );
                    // The box holds every triangle's box below, exactly;
                    // the pad covers the rounding of `lo - r`, `hi + r`
                    // (a relative ulp or two), so that the grown box holds
                    // every grown triangle box the leaf test sees.
                    let pad = (lo.abs().max(hi.abs()) + r.abs()) * 4e-7;
                    if seg.meets_box(lo - r - pad, hi + r + pad) {
                        stack.push(child);
                    }
                }
            } else if c != BVH_EMPTY {
                for p in self.leaf(c) {
                    for lane in 0..4 {
                        let t = p.tri[lane];
                        if t == BVH_EMPTY {
                            continue;
                        }
                        let v = lane_vertices(p, lane).map(Vec3::from);
                        let tlo = v[0].min(v[1]).min(v[2]);
                        let thi = v[0].max(v[1]).max(v[2]);
                        if seg.meets_box(tlo - r, thi + r) {
                            out.push(t);
                            if out.len() > limit {
                                return false;
                            }
                        }
                    }
                }
            }
        }
        true
    }
}

/// A segment `a + t (b - a)`, `t` in `[0, 1]`, with its direction's
/// reciprocals, for many box tests.
#[derive(Clone, Copy, Debug)]
struct Segment3 {
    a: Vec3,
    d: Vec3,
    inv: Vec3,
}

impl Segment3 {
    /// The segment from `a` to `b`.
    #[inline]
    fn new(a: Vec3, b: Vec3) -> Segment3 {
        let d = b - a;
        Segment3 {
            a,
            d,
            inv: Vec3::ONE / d,
        }
    }

    /// Does the segment meet the box `[lo, hi]`? Written so that an
    /// axis-parallel segment and NaN are safe: comparisons with NaN fail
    /// toward "meets" only where the segment lies in the slab; the entry and
    /// exit parameters are widened by a relative `1e-6`, so that a touching
    /// box is never cut.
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
            t0 = t0.max(ta - ta.abs() * 1e-6);
            t1 = t1.min(tb + tb.abs() * 1e-6);
            if !(t0 <= t1) {
                return false;
            }
        }
        true
    }
}

// ---------------------------------------------------------------------------
// Build.

/// Cost of a box test relative to a pack test, in the SAH.
const TRAVERSAL_COST: f32 = 1.0;
/// Largest leaf, in triangles (four packs).
const MAX_LEAF: usize = 16;
/// Node depth from which the builder splits at the median (SAH splits only
/// get there on pathological input), which bounds the depth by
/// `MEDIAN_DEPTH + log8(n) + 2 <= MAX_DEPTH`.
const MEDIAN_DEPTH: usize = 24;
/// Ranges at least this long are built (and binned) in parallel.
const PARALLEL_MIN: usize = 4096;

/// A triangle's box during the build, and its index.
#[derive(Clone, Copy, Debug)]
struct PrimRef {
    lo: [f32; 3],
    tri: u32,
    hi: [f32; 3],
}

impl PrimRef {
    /// Twice the centroid on axis `a` (the binning only needs an order).
    #[inline(always)]
    fn c2(&self, a: usize) -> f32 {
        self.lo[a] + self.hi[a]
    }
}

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Aabb {
    lo: [f32; 3],
    hi: [f32; 3],
}

impl Aabb {
    const EMPTY: Aabb = Aabb {
        lo: [f32::INFINITY; 3],
        hi: [f32::NEG_INFINITY; 3],
    };
    #[inline(always)]
    fn grow(&mut self, lo: &[f32; 3], hi: &[f32; 3]) {
        for a in 0..3 {
            self.lo[a] = self.lo[a].min(lo[a]);
            self.hi[a] = self.hi[a].max(hi[a]);
        }
    }
    #[inline(always)]
    fn union(mut self, o: &Aabb) -> Aabb {
        self.grow(&o.lo, &o.hi);
        self
    }
    /// Half the surface area (0 for an empty box).
    #[inline(always)]
    fn half_area(&self) -> f32 {
        let e: [f32; 3] = std::array::from_fn(|a| (self.hi[a] - self.lo[a]).max(0.0));
        e[0] * e[1] + e[1] * e[2] + e[2] * e[0]
    }
}

/// The box of `refs`.
fn bounds_of(refs: &[PrimRef]) -> Aabb {
    let one = |refs: &[PrimRef]| {
        let mut b = Aabb::EMPTY;
        for r in refs {
            b.grow(&r.lo, &r.hi);
        }
        b
    };
    if refs.len() < 4 * PARALLEL_MIN {
        return one(refs);
    }
    use rayon::prelude::*;
    refs.par_chunks(PARALLEL_MIN)
        .map(one)
        .collect::<Vec<_>>()
        .iter()
        .fold(Aabb::EMPTY, |b, x| b.union(x))
}

/// Number of packs for `n` triangles.
#[inline(always)]
fn packs_for(n: usize) -> f32 {
    n.div_ceil(4) as f32
}

/// The bins of one range on the three axes.
#[derive(Clone, Debug)]
struct Bins {
    /// Per axis and bin: the box of the triangles (three-lane vectors, one
    /// SSE min/max each) and their number.
    lo: [[Vec3A; 32]; 3],
    hi: [[Vec3A; 32]; 3],
    counts: [[u32; 32]; 3],
}

impl Bins {
    fn empty() -> Bins {
        Bins {
            lo: [[Vec3A::INFINITY; 32]; 3],
            hi: [[Vec3A::NEG_INFINITY; 32]; 3],
            counts: [[0; 32]; 3],
        }
    }
    fn aabb(&self, a: usize, i: usize) -> Aabb {
        Aabb {
            lo: self.lo[a][i].to_array(),
            hi: self.hi[a][i].to_array(),
        }
    }
}

/// A binned SAH split: axis, the first bin of the right side, its cost and
/// the two sides' boxes.
#[derive(Clone, Copy, Debug)]
struct Split {
    axis: usize,
    bin: usize,
    cost: f32,
    left: Aabb,
    right: Aabb,
}

/// Maps doubled centroids to bins along each axis.
#[derive(Clone, Copy, Debug)]
struct Binner {
    n: usize,
    lo: [f32; 3],
    scale: [f32; 3],
}

impl Binner {
    fn new(cb: &Aabb, n_refs: usize) -> Binner {
        let n = if n_refs >= 1024 { 32 } else { 16 };
        let scale = std::array::from_fn(|a| {
            let ext = cb.hi[a] - cb.lo[a];
            if ext > 0.0 && ext.is_finite() {
                // Slightly below n / ext, so that the maximum lands in bin n - 1.
                n as f32 * (1.0 - 1e-6) / ext
            } else {
                0.0
            }
        });
        Binner {
            n,
            lo: cb.lo,
            scale,
        }
    }
    #[inline(always)]
    fn bin(&self, r: &PrimRef, a: usize) -> usize {
        let x = (r.c2(a) - self.lo[a]) * self.scale[a];
        // `as` saturates (NaN to 0).
        (x as usize).min(self.n - 1)
    }
    /// Bins `refs` on the three axes at once; the bin of each axis is
    /// exactly [`Binner::bin`]'s (the same operations, lane by lane).
    fn fill(&self, refs: &[PrimRef]) -> Bins {
        let mut b = Bins::empty();
        let clo = Vec3A::from_array(self.lo);
        let scale = Vec3A::from_array(self.scale);
        let last = self.n - 1;
        for r in refs {
            let (lo, hi) = (Vec3A::from_array(r.lo), Vec3A::from_array(r.hi));
            let x = ((lo + hi) - clo) * scale;
            // `as` saturates (NaN to 0), as in `bin`.
            let idx = [x.x as usize, x.y as usize, x.z as usize];
            for (a, &i) in idx.iter().enumerate() {
                let i = i.min(last);
                b.lo[a][i] = b.lo[a][i].min(lo);
                b.hi[a][i] = b.hi[a][i].max(hi);
                b.counts[a][i] += 1;
            }
        }
        b
    }
    fn bins(&self, refs: &[PrimRef]) -> Bins {
        if refs.len() < 4 * PARALLEL_MIN {
            return self.fill(refs);
        }
        use rayon::prelude::*;
        let parts: Vec<Bins> = refs
            .par_chunks(PARALLEL_MIN)
            .map(|c| self.fill(c))
            .collect();
        let mut acc = parts[0].clone();
        for p in &parts[1..] {
            for a in 0..3 {
                for i in 0..self.n {
                    acc.lo[a][i] = acc.lo[a][i].min(p.lo[a][i]);
                    acc.hi[a][i] = acc.hi[a][i].max(p.hi[a][i]);
                    acc.counts[a][i] += p.counts[a][i];
                }
            }
        }
        acc
    }
    /// The cheapest split (lowest axis, then lowest bin, on ties), or `None`
    /// when every axis has all centroids in one bin.
    fn best(&self, b: &Bins) -> Option<Split> {
        let mut best: Option<Split> = None;
        for a in 0..3 {
            if self.scale[a] == 0.0 {
                continue;
            }
            // Right sweep: cost and box of bins i.. as one side.
            let mut right = [0f32; 32];
            let mut right_box = [Aabb::EMPTY; 32];
            let mut acc = Aabb::EMPTY;
            let mut cnt = 0usize;
            for i in (1..self.n).rev() {
                acc = acc.union(&b.aabb(a, i));
                cnt += b.counts[a][i] as usize;
                right_box[i] = acc;
                right[i] = if cnt == 0 {
                    f32::INFINITY
                } else {
                    acc.half_area() * packs_for(cnt)
                };
            }
            let mut acc = Aabb::EMPTY;
            let mut cnt = 0usize;
            for i in 1..self.n {
                acc = acc.union(&b.aabb(a, i - 1));
                cnt += b.counts[a][i - 1] as usize;
                if cnt == 0 {
                    continue;
                }
                let cost = acc.half_area() * packs_for(cnt) + right[i];
                if cost < best.map_or(f32::INFINITY, |s| s.cost) {
                    best = Some(Split {
                        axis: a,
                        bin: i,
                        cost,
                        left: acc,
                        right: right_box[i],
                    });
                }
            }
        }
        best
    }
}

/// Partitions `refs` in place: those in bins below `s.bin` on `s.axis`
/// first. Returns the number of those.
fn partition(refs: &mut [PrimRef], binner: &Binner, s: Split) -> usize {
    let (mut i, mut j) = (0usize, refs.len());
    loop {
        while i < j && binner.bin(&refs[i], s.axis) < s.bin {
            i += 1;
        }
        while i < j && binner.bin(&refs[j - 1], s.axis) >= s.bin {
            j -= 1;
        }
        if i >= j {
            return i;
        }
        refs.swap(i, j - 1);
        i += 1;
        j -= 1;
    }
}

/// A subtree under construction.
enum Tmp {
    /// A leaf over a range of the build's references (start, length).
    Leaf(usize, usize),
    /// An inner node: its children's boxes and subtrees.
    Inner(Vec<(Aabb, Tmp)>),
}

/// Splits `refs` (box `b`) in two, by binned SAH or, when that is
/// impossible or `median`, at the middle of the current order. Returns the
/// size of the left part, the split's SAH cost (infinite for a median
/// split) and the two parts' boxes.
///
/// The bins span the box of the triangles (doubled, as the centroids are),
/// which holds the centroids: one pass fewer than binning over the
/// centroids' own box, for bins a little wider where big triangles stick
/// out.
fn split_range(refs: &mut [PrimRef], b: &Aabb, median: bool) -> (usize, f32, Aabb, Aabb) {
    let n = refs.len();
    if !median {
        let cb = Aabb {
            lo: b.lo.map(|x| x + x),
            hi: b.hi.map(|x| x + x),
        };
        let binner = Binner::new(&cb, n);
        let bins = binner.bins(refs);
        if let Some(s) = binner.best(&bins) {
            let k = partition(refs, &binner, s);
            if k > 0 && k < n {
                return (k, s.cost, s.left, s.right);
            }
        }
    }
    let k = n / 2;
    (
        k,
        f32::INFINITY,
        bounds_of(&refs[..k]),
        bounds_of(&refs[k..]),
    )
}

/// Builds the subtree over `refs` (which start at `offset` in the build's
/// array, box `b`) at node depth `depth`.
fn build_node(refs: &mut [PrimRef], offset: usize, b: Aabb, depth: usize) -> Tmp {
    let n = refs.len();
    let median = depth >= MEDIAN_DEPTH;
    if n <= 4 {
        return Tmp::Leaf(offset, n);
    }
    if n <= MAX_LEAF && !median {
        // A leaf unless splitting is cheaper (the split found here is kept:
        // it is the first split of the node's children below).
        let split = split_range(refs, &b, false);
        let leaf_cost = b.half_area() * packs_for(n);
        let split_cost = TRAVERSAL_COST * b.half_area() + split.1;
        if !(split_cost < leaf_cost) {
            return Tmp::Leaf(offset, n);
        }
        return build_children(refs, offset, b, depth, Some((split.0, split.2, split.3)));
    }
    build_children(refs, offset, b, depth, None)
}

/// Fills a node with up to eight children (splitting the child of largest
/// area that has more than one pack's triangles, `first` being the first
/// split if already made) and builds them.
fn build_children(
    refs: &mut [PrimRef],
    offset: usize,
    b: Aabb,
    depth: usize,
    first: Option<(usize, Aabb, Aabb)>,
) -> Tmp {
    let n = refs.len();
    let median = depth >= MEDIAN_DEPTH;
    // Children as (start, len, box), relative to `refs`, in order.
    let mut kids: Vec<(usize, usize, Aabb)> = vec![(0, n, b)];
    let mut pending = first;
    while kids.len() < 8 {
        let pick = kids.iter().enumerate().filter(|(_, k)| k.1 > 4).fold(
            None,
            |best: Option<(usize, f32)>, (i, k)| {
                let a = k.2.half_area();
                match best {
                    Some((_, ba)) if !(a > ba) => best,
                    _ => Some((i, a)),
                }
            },
        );
        let Some((i, _)) = pick else {
            break;
        };
        let (s, len, kb) = kids[i];
        let part = &mut refs[s..s + len];
        let (k, lb, rb) = match pending.take() {
            Some(f) => f,
            None => {
                let (k, _, lb, rb) = split_range(part, &kb, median);
                (k, lb, rb)
            }
        };
        kids[i] = (s, k, lb);
        kids.insert(i + 1, (s + k, len - k, rb));
    }
    // Hand each child its own part of `refs`.
    let mut parts: Vec<(&mut [PrimRef], usize, Aabb)> = Vec::with_capacity(kids.len());
    let mut rest = refs;
    for &(_, len, kb) in &kids {
        let (head, tail) = rest.split_at_mut(len);
        let start = offset + (n - tail.len() - len);
        parts.push((head, start, kb));
        rest = tail;
    }
    let built: Vec<(Aabb, Tmp)> = if n >= PARALLEL_MIN {
        use rayon::prelude::*;
        parts
            .into_par_iter()
            .map(|(p, start, kb)| (kb, build_node(p, start, kb, depth + 1)))
            .collect()
    } else {
        parts
            .into_iter()
            .map(|(p, start, kb)| (kb, build_node(p, start, kb, depth + 1)))
            .collect()
    };
    Tmp::Inner(built)
}

/// Lays `t` out depth first: the node at the end of `nodes`, its inner
/// children after it, leaves' packs in order.
fn flatten(t: &Tmp, refs: &[PrimRef], tris: &[Triangle], out: &mut BvhData) -> u32 {
    match t {
        Tmp::Leaf(start, len) => {
            let first = out.packs.len();
            for chunk in refs[*start..start + len].chunks(4) {
                let mut p = TriPack {
                    tri: [BVH_EMPTY; 4],
                    ..TriPack::default()
                };
                for (lane, r) in chunk.iter().enumerate() {
                    p.tri[lane] = r.tri;
                    let v = tris[r.tri as usize].v;
                    for (pk, vk) in p.v.iter_mut().zip(&v) {
                        for (pa, &x) in pk.iter_mut().zip(vk) {
                            pa[lane] = x;
                        }
                    }
                }
                out.packs.push(p);
            }
            leaf_ref(first, out.packs.len() - first)
        }
        Tmp::Inner(kids) => {
            let me = out.nodes.len();
            out.nodes.push(BvhNode {
                bounds: [
                    [f32::INFINITY; 8],
                    [f32::NEG_INFINITY; 8],
                    [f32::INFINITY; 8],
                    [f32::NEG_INFINITY; 8],
                    [f32::INFINITY; 8],
                    [f32::NEG_INFINITY; 8],
                ],
                child: [BVH_EMPTY; 8],
                reserved: [0; 8],
            });
            for (slot, (kb, kt)) in kids.iter().enumerate() {
                let c = flatten(kt, refs, tris, out);
                let node = &mut out.nodes[me];
                for a in 0..3 {
                    node.bounds[2 * a][slot] = kb.lo[a];
                    node.bounds[2 * a + 1][slot] = kb.hi[a];
                }
                node.child[slot] = c;
            }
            me as u32
        }
    }
}

/// Builds the BVH over `tris` (deterministic: same input, same bytes, at
/// any number of threads; it runs on the current rayon pool). Degenerate
/// triangles (zero area or a non-finite coordinate: the watertight test
/// never hits them) are left out; without any other, the BVH is empty.
pub fn build_bvh(tris: &[Triangle]) -> BvhData {
    let mut refs: Vec<PrimRef> = {
        use rayon::prelude::*;
        tris.par_iter()
            .enumerate()
            .filter(|(_, t)| !is_degenerate(t))
            .map(|(i, t)| {
                let [a, b, c] = t.v;
                PrimRef {
                    lo: std::array::from_fn(|k| a[k].min(b[k]).min(c[k])),
                    tri: i as u32,
                    hi: std::array::from_fn(|k| a[k].max(b[k]).max(c[k])),
                }
            })
            .collect()
    };
    let mut out = BvhData::default();
    if refs.is_empty() {
        return out;
    }
    let b = bounds_of(&refs);
    // The root is always an inner node (a single leaf gets a one-child root).
    let tree = match build_node(&mut refs, 0, b, 0) {
        Tmp::Leaf(s, n) => Tmp::Inner(vec![(b, Tmp::Leaf(s, n))]),
        t => t,
    };
    out.nodes.reserve(refs.len() / 6);
    out.packs.reserve(refs.len() / 3);
    flatten(&tree, &refs, tris, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ray::{intersect_triangle, offset_ray_origin};
    use crate::sampling::Rng;
    use crate::test_draws::Draws;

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
        match Tracer::new(&data.nodes, &data.packs, tris) {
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

    /// Three test scenes: a soup of `n` triangles in the unit cube (each
    /// within `size(rng)` of a random centre), a jittered sphere and the
    /// room.
    fn soup_sphere_room(
        rng: &mut Rng,
        n: usize,
        size: impl Fn(&mut Rng) -> f32,
    ) -> [Vec<Triangle>; 3] {
        let mut soup = Vec::new();
        for _ in 0..n {
            let c = rng.vec(0.0, 1.0);
            let s = size(rng);
            soup.push(to_tri(
                c + rng.vec(-s, s),
                c + rng.vec(-s, s),
                c + rng.vec(-s, s),
            ));
        }
        let (verts, faces) = jittered_sphere(3, 5, 0.4, Vec3::splat(0.5));
        [soup, mesh_tris(&verts, &faces), room().0]
    }

    #[test]
    fn leaving_out_the_ends_triangles_changes_no_verdict() {
        // Shadow segments between random points of a triangle soup, a
        // jittered sphere and a room: the same verdict with and without the
        // tests of the ends' own triangles, and blocked as often as not.
        let mut rng = Rng::new(7, 0, 0);
        let scenes = soup_sphere_room(&mut rng, 2000, |r| 0.01 + 0.1 * r.next_f32());
        for (scale, offset) in [
            (1.0f32, Vec3::ZERO),
            (1e-3, Vec3::splat(1e-3)),
            (1e3, Vec3::splat(-2e4)),
        ] {
            for tris in &scenes {
                let tris = transform(tris, scale, offset);
                let data = build_bvh(&tris);
                let tr = tracer(&data, &tris);
                let (mut blocked, mut clear) = (0, 0);
                for _ in 0..4000 {
                    let ia = (rng.next_u64() % tris.len() as u64) as u32;
                    let ib = (rng.next_u64() % tris.len() as u64) as u32;
                    let a = sample_on(&mut rng, &tris[ia as usize], ia);
                    let b = sample_on(&mut rng, &tris[ib as usize], ib);
                    let full = tr.visible(&a, b.p, b.p_err, b.ng);
                    assert_eq!(tr.visible_between(&a, &b), full, "{a:?} -> {b:?}");
                    if let Some(seg) = Segment::between(&a, b.p, b.p_err, b.ng) {
                        assert_eq!(
                            tr.occluder_between(&seg, [a.triangle, b.triangle])
                                .is_some(),
                            tr.occluder(&seg).is_some()
                        );
                    }
                    if full {
                        clear += 1;
                    } else {
                        blocked += 1;
                    }
                }
                assert!(
                    blocked > 100 && clear > 100,
                    "{blocked} blocked, {clear} clear"
                );
            }
        }
    }

    /// The sphere-in-a-room soups of [`soup_sphere_room`] with `n`
    /// triangles of random sizes, for the traversal tests.
    fn soup_scenes(rng: &mut Rng, n: usize) -> [Vec<Triangle>; 3] {
        soup_sphere_room(rng, n, |r| 0.002 + 0.1 * r.next_f32() * r.next_f32())
    }

    /// Ray `i` of the traversal tests: from a random point, toward a point
    /// of the unit cube (every third) or in a random direction, of random
    /// length; every other one with an infinite `t_max`.
    fn test_ray(rng: &mut Rng, i: u32) -> (Vec3, Vec3, f32) {
        let o = rng.vec(-0.5, 1.5);
        let d = if i.is_multiple_of(3) {
            rng.vec(0.0, 1.0) - o
        } else {
            rng.dir() * rng.range(0.1, 10.0)
        };
        let t_max = if i.is_multiple_of(2) {
            f32::INFINITY
        } else {
            rng.range(0.0, 1.5)
        };
        (o, d, t_max)
    }

    #[test]
    fn bvh_matches_brute_force() {
        let mut rng = Rng::new(42, 0, 0);
        for tris in soup_scenes(&mut rng, 3000) {
            let data = build_bvh(&tris);
            let tr = tracer(&data, &tris);
            let mut hits = 0;
            for i in 0..20_000 {
                let (o, d, t_max) = test_ray(&mut rng, i);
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

    /// The traversal that queries dispatch to (the AVX2 clone on a CPU
    /// that has it) gives the baseline build's answers bit for bit: the
    /// same hit, distance and barycentrics, the same occlusion verdicts.
    #[test]
    fn every_clone_of_the_traversal_gives_the_same_bits() {
        let mut rng = Rng::new(43, 0, 0);
        for tris in soup_scenes(&mut rng, 2000) {
            let data = build_bvh(&tris);
            let tr = tracer(&data, &tris);
            let mut hits = 0;
            for i in 0..20_000 {
                let (o, d, t_max) = test_ray(&mut rng, i);
                let Some(pre) = RayPre::new(o, d) else {
                    continue;
                };
                let skip = [i % 7, BVH_EMPTY];
                let key = |h: Option<(TriHit, u32, Triangle)>| {
                    h.map(|(h, ti, tri)| ([h.t, h.b0, h.b1, h.b2].map(f32::to_bits), ti, tri.v))
                };
                let baseline = key(tr.ordered::<false>(&Ray4::new(o, d, pre), t_max, skip));
                let dispatched = key(traverse::<false>(&tr, o, d, pre, t_max, skip));
                assert_eq!(baseline, dispatched, "ray {i}: closest");
                hits += usize::from(baseline.is_some());
                let baseline = key(tr.ordered::<true>(&Ray4::new(o, d, pre), t_max, skip));
                let dispatched = key(traverse::<true>(&tr, o, d, pre, t_max, skip));
                assert_eq!(baseline, dispatched, "ray {i}: any hit");
            }
            assert!(
                hits > 1000,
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
                assert!(tr.visible_between(&a, &b));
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

    /// Every child box contains, exactly (`f32` comparisons), the boxes of
    /// everything below it; every non-degenerate triangle sits in exactly
    /// one pack lane; the depth is within the traversal's bound.
    fn check_structure(data: &BvhData, tris: &[Triangle]) {
        fn walk(
            data: &BvhData,
            c: u32,
            depth: usize,
            seen: &mut [u32],
            max_depth: &mut usize,
        ) -> ([f32; 3], [f32; 3]) {
            let mut lo = [f32::INFINITY; 3];
            let mut hi = [f32::NEG_INFINITY; 3];
            if c & BVH_LEAF != 0 {
                let (first, n) = leaf_packs(c);
                for p in &data.packs[first..first + n] {
                    for lane in 0..4 {
                        if p.tri[lane] == BVH_EMPTY {
                            continue;
                        }
                        seen[p.tri[lane] as usize] += 1;
                        for v in lane_vertices(p, lane) {
                            for a in 0..3 {
                                lo[a] = lo[a].min(v[a]);
                                hi[a] = hi[a].max(v[a]);
                            }
                        }
                    }
                }
                return (lo, hi);
            }
            *max_depth = (*max_depth).max(depth);
            let node = &data.nodes[c as usize];
            for s in 0..8 {
                if node.child[s] == BVH_EMPTY {
                    continue;
                }
                let (l, h) = walk(data, node.child[s], depth + 1, seen, max_depth);
                for a in 0..3 {
                    assert!(node.bounds[2 * a][s] <= l[a] && node.bounds[2 * a + 1][s] >= h[a]);
                    lo[a] = lo[a].min(l[a]);
                    hi[a] = hi[a].max(h[a]);
                }
            }
            (lo, hi)
        }
        let mut seen = vec![0u32; tris.len()];
        let mut max_depth = 0;
        if !data.nodes.is_empty() {
            walk(data, 0, 0, &mut seen, &mut max_depth);
        }
        for (i, t) in tris.iter().enumerate() {
            assert_eq!(seen[i], u32::from(!is_degenerate(t)), "triangle {i}");
        }
        assert!(max_depth <= MAX_DEPTH, "depth {max_depth}");
    }

    #[test]
    fn boxes_hold_their_subtrees() {
        let mut sets = Vec::new();
        for (scale, offset) in sweep_configs() {
            sets.push(transform(&room().0, scale, offset));
        }
        let (verts, faces) = jittered_sphere(4, 1, 1e-3, Vec3::splat(7.0));
        sets.push(mesh_tris(&verts, &faces));
        for tris in sets {
            let data = build_bvh(&tris);
            check_structure(&data, &tris);
        }
    }

    /// Input that defeats the SAH (triangles at geometrically shrinking
    /// distances, identical triangles) still gives a tree within the depth
    /// bound and brute-force answers (ties toward the lower index).
    #[test]
    fn pathological_input() {
        let mut geo = Vec::new();
        let mut x = 1.0f32;
        for _ in 0..120 {
            geo.push(to_tri(
                Vec3::new(x, 0.0, 0.0),
                Vec3::new(x, 1.0, 0.0),
                Vec3::new(x, 0.0, 1.0),
            ));
            x *= 0.5;
        }
        let same = vec![to_tri(Vec3::ZERO, Vec3::X, Vec3::Y); 5000];
        let mut rng = Rng::new(31, 0, 0);
        for tris in [geo, same] {
            let data = build_bvh(&tris);
            check_structure(&data, &tris);
            let tr = tracer(&data, &tris);
            for _ in 0..2000 {
                let o = rng.vec(-1.0, 2.0);
                let d = rng.vec(-1.0, 1.0) - o * rng.next_f32();
                let b = brute_closest(&tris, o, d, f32::INFINITY);
                let h = tr.closest_hit(o, d, f32::INFINITY);
                assert_eq!(
                    h.map(|h| (h.point.triangle, h.t.to_bits())),
                    b.map(|(i, b)| (i, b.t.to_bits()))
                );
                assert_eq!(tr.occluded(o, d, f32::INFINITY), b.is_some());
            }
        }
    }

    /// Directions whose components are huge, tiny, subnormal or zero (the
    /// box test's margin is relative; where `1/d` is not a normal number it
    /// tests every box as hit) give the brute-force answers.
    #[test]
    fn extreme_directions_match_brute_force() {
        let (unit, _) = room();
        let (verts, faces) = jittered_sphere(2, 4, 0.2, Vec3::splat(0.5));
        let mut tris = unit;
        tris.extend(mesh_tris(&verts, &faces));
        let data = build_bvh(&tris);
        let tr = tracer(&data, &tris);
        let mut rng = Rng::new(12, 0, 0);
        let mut hits = 0;
        for i in 0..20_000 {
            let o = rng.vec(0.05, 0.95);
            let mut d = rng.dir();
            let scale = [1e-38f32, 1e-30, 1.0, 1e20, 1e36, 3e38][i % 6];
            d *= scale;
            for k in 0..3 {
                match rng.next_u64() % 6 {
                    0 => d[k] = 0.0,
                    1 => d[k] = -0.0,
                    2 => d[k] *= 1e-40,
                    _ => {}
                }
            }
            if !d.is_finite() {
                continue;
            }
            let t_max = if i % 2 == 0 {
                f32::INFINITY
            } else {
                rng.range(0.0, 2.0) / scale
            };
            let b = brute_closest(&tris, o, d, t_max);
            let h = tr.closest_hit(o, d, t_max);
            assert_eq!(
                h.map(|h| (h.point.triangle, h.t.to_bits())),
                b.map(|(i, b)| (i, b.t.to_bits())),
                "ray {i}: o {o} d {d} t_max {t_max}"
            );
            assert_eq!(tr.occluded(o, d, t_max), b.is_some(), "ray {i}");
            hits += usize::from(b.is_some());
        }
        assert!(hits > 5000, "{hits}");
    }

    #[test]
    fn triangles_near_segment_match_brute_force() {
        let mut rng = Rng::new(5, 0, 0);
        let mut tris = Vec::new();
        for _ in 0..3000 {
            let c = rng.vec(0.0, 10.0);
            tris.push(to_tri(c, c + rng.vec(0.0, 0.4), c + rng.vec(0.0, 0.4)));
        }
        // Degenerate triangles are in no pack and never near anything.
        tris.push(to_tri(Vec3::splat(5.0), Vec3::splat(5.0), Vec3::splat(5.0)));
        let data = build_bvh(&tris);
        let tr = tracer(&data, &tris);
        let (mut out, mut stack) = (Vec::new(), Vec::new());
        for i in 0..600 {
            let a = rng.vec(0.0, 10.0);
            let b = if i % 5 == 0 {
                // Axis-parallel and point segments.
                let mut b = a;
                b[i % 3] += rng.range(-3.0, 3.0) * (i % 2) as f32;
                b
            } else {
                rng.vec(0.0, 10.0)
            };
            let r = rng.next_f32() * 0.5;
            assert!(tr.triangles_near_segment(a, b, r, usize::MAX, &mut out, &mut stack));
            out.sort();
            let seg = Segment3::new(a, b);
            let rv = Vec3::splat(r);
            let brute: Vec<u32> = (0..tris.len() as u32)
                .filter(|&i| {
                    let t = &tris[i as usize];
                    let v = t.v.map(Vec3::from);
                    !is_degenerate(t)
                        && seg
                            .meets_box(v[0].min(v[1]).min(v[2]) - rv, v[0].max(v[1]).max(v[2]) + rv)
                })
                .collect();
            assert_eq!(out, brute, "segment {i}");
            // The limit.
            if brute.len() > 3 {
                assert!(!tr.triangles_near_segment(a, b, r, 3, &mut out, &mut stack));
                assert!(out.len() == 4);
            }
        }
    }

    #[test]
    fn build_is_deterministic_and_handles_edge_cases() {
        // Same bytes at 1 and 2 threads, on a mesh big enough to be built in
        // parallel.
        let (verts, faces) = jittered_sphere(6, 3, 1.0, Vec3::ZERO);
        let big = mesh_tris(&verts, &faces);
        assert!(big.len() > 16 * PARALLEL_MIN);
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| build_bvh(&big))
        };
        let a = on(1);
        let b = on(2);
        assert_eq!(
            bytemuck::cast_slice::<_, u8>(&a.nodes),
            bytemuck::cast_slice::<_, u8>(&b.nodes)
        );
        assert_eq!(
            bytemuck::cast_slice::<_, u8>(&a.packs),
            bytemuck::cast_slice::<_, u8>(&b.packs)
        );
        check_structure(&a, &big);

        // Empty, and only degenerate triangles.
        let deg = to_tri(Vec3::ZERO, Vec3::X, Vec3::X * 2.0);
        let bad = to_tri(Vec3::new(f32::NAN, 0.0, 0.0), Vec3::X, Vec3::Y);
        let mut out = vec![];
        for tris in [vec![], vec![deg, bad]] {
            let empty = build_bvh(&tris);
            assert!(empty.nodes.is_empty() && empty.packs.is_empty());
            let tr = tracer(&empty, &tris);
            assert!(tr.closest_hit(Vec3::ZERO, Vec3::X, f32::INFINITY).is_none());
            assert!(!tr.occluded(Vec3::ZERO, Vec3::X, f32::INFINITY));
            tr.all_hits(
                Vec3::ZERO,
                Vec3::X,
                f32::NEG_INFINITY,
                f32::INFINITY,
                &mut out,
            );
            assert!(out.is_empty());
        }

        // One and two triangles; a non-finite and a degenerate one.
        let t0 = to_tri(Vec3::ZERO, Vec3::X, Vec3::Y);
        let t1 = to_tri(
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(1.0, 0.0, 1.0),
            Vec3::new(0.0, 1.0, 1.0),
        );
        for tris in [vec![t0], vec![t0, t1], vec![bad, t0, deg, t1]] {
            let data = build_bvh(&tris);
            check_structure(&data, &tris);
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
            .position(|n| n.child.iter().any(|&c| c & BVH_LEAF == 0))
            .expect("an inner node");
        let islot = data.nodes[inner]
            .child
            .iter()
            .position(|&c| c & BVH_LEAF == 0)
            .unwrap();
        let leafy = data
            .nodes
            .iter()
            .position(|n| n.child.iter().any(|&c| c != BVH_EMPTY && c & BVH_LEAF != 0))
            .expect("a node with a leaf");
        let lslot = data.nodes[leafy]
            .child
            .iter()
            .position(|&c| c != BVH_EMPTY && c & BVH_LEAF != 0)
            .unwrap();
        let n = data.nodes.len();
        let np = data.packs.len();
        type Corrupt = Box<dyn Fn(&mut Vec<BvhNode>, &mut Vec<TriPack>)>;
        let cases: Vec<(Corrupt, &str)> = vec![
            (
                Box::new(move |nodes, _| nodes[inner].child[islot] = 99_999),
                "out of range",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].child[islot] = n as u32),
                "out of range",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].child[islot] = inner as u32),
                "does not come after",
            ),
            (
                Box::new(move |nodes, _| nodes[inner].child[islot] = 0),
                "does not come after",
            ),
            (
                Box::new(move |nodes, _| {
                    nodes[leafy].child[lslot] = BVH_LEAF | (MAX_PACKS as u32 - 2)
                }),
                "past the",
            ),
            (
                Box::new(move |nodes, _| nodes[leafy].child[lslot] = leaf_ref(np - 1, 2)),
                "past the",
            ),
            (
                Box::new(move |_, packs| packs[3].tri[0] = 1_000_000),
                "refers to triangle",
            ),
            (
                Box::new(move |_, packs| packs[2].tri[0] ^= 1),
                "does not hold triangle",
            ),
            (
                Box::new(move |_, packs| packs[1].v[1][2][0] += 0.25),
                "does not hold triangle",
            ),
            (
                Box::new(move |nodes, _| {
                    // Two parents for one node.
                    let k = (1..nodes.len())
                        .find(|&k| nodes[k].child.iter().any(|&c| c & BVH_LEAF == 0))
                        .unwrap();
                    let c = nodes[k]
                        .child
                        .iter()
                        .position(|&c| c & BVH_LEAF == 0)
                        .unwrap();
                    let target = nodes[k].child[c];
                    let s = nodes[0]
                        .child
                        .iter()
                        .position(|&c| c & BVH_LEAF == 0)
                        .unwrap();
                    nodes[0].child[s] = target;
                }),
                "more than one node",
            ),
            (Box::new(move |nodes, _| nodes.clear()), "no nodes"),
            (Box::new(move |_, packs| packs.clear()), "no triangle packs"),
        ];
        for (k, (corrupt, msg)) in cases.iter().enumerate() {
            let mut nodes = data.nodes.clone();
            let mut packs = data.packs.clone();
            corrupt(&mut nodes, &mut packs);
            match Tracer::new(&nodes, &packs, &tris) {
                Ok(_) => panic!("case {k}: corrupted arrays accepted"),
                Err(e) => {
                    let s = e.to_string();
                    assert!(s.contains(msg) && !s.contains('\n'), "case {k}: {s}");
                }
            }
        }
        // A chain deeper than the traversal stack allows.
        let leaf = leaf_ref(0, 1);
        let mut chain: Vec<BvhNode> = (0..MAX_DEPTH + 2)
            .map(|i| {
                let mut child = [BVH_EMPTY; 8];
                child[0] = i as u32 + 1;
                child[1] = leaf;
                BvhNode {
                    bounds: [[0.0; 8]; 6],
                    child,
                    reserved: [0; 8],
                }
            })
            .collect();
        chain.last_mut().unwrap().child[0] = BVH_EMPTY;
        let e = Tracer::new(&chain, &data.packs, &tris).unwrap_err();
        assert!(e.to_string().contains("deeper than"), "{e}");
        chain.truncate(MAX_DEPTH + 1);
        chain.last_mut().unwrap().child[0] = BVH_EMPTY;
        let tr = Tracer::new(&chain, &data.packs, &tris).expect("a chain within the depth bound");
        // Every level's point box at the origin is hit and its leaf pushed:
        // more entries than the stack holds inline (they spill).
        for d in [Vec3::X, Vec3::new(0.3, -0.2, 1.0)] {
            let o = -d;
            let h = tr.closest_hit(o, d, f32::INFINITY);
            assert_eq!(tr.occluded(o, d, f32::INFINITY), h.is_some());
        }

        // Random byte flips in the nodes: either rejected, or queries
        // neither panic nor loop and return finite hits.
        let mut rng = Rng::new(99, 0, 0);
        let mut accepted = 0;
        for _ in 0..3000 {
            let mut nodes = data.nodes.clone();
            let packs = data.packs.clone();
            let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut nodes);
            for _ in 0..1 + rng.next_u64() % 3 {
                let at = (rng.next_u64() % bytes.len() as u64) as usize;
                bytes[at] ^= 1 << (rng.next_u64() % 8);
            }
            if let Ok(tr) = Tracer::new(&nodes, &packs, &tris) {
                accepted += 1;
                let mut out = Vec::new();
                let mut stack = Vec::new();
                for _ in 0..20 {
                    let o = rng.vec(-0.5, 1.5);
                    let d = rng.dir();
                    if let Some(h) = tr.closest_hit(o, d, f32::INFINITY) {
                        assert!(h.t.is_finite() && h.point.p.is_finite());
                    }
                    tr.occluded(o, d, 1.0);
                    tr.all_hits(o, d, f32::NEG_INFINITY, f32::INFINITY, &mut Vec::new());
                    tr.triangles_near_segment(o, o + d, 0.1, 100, &mut out, &mut stack);
                }
            }
        }
        // Most flips hit box bytes, which are structurally harmless.
        assert!(accepted > 100);
    }
}
