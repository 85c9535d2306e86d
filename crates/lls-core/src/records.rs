//! Plain-data records shared by bake, the cache and render.
//!
//! Every type here is `#[repr(C)]`, [`Pod`] and free of padding, so a slice of
//! them can be written to the cache as raw little-endian bytes and borrowed
//! back from a memory map without copying. Vectors are `[f32; 3]`, never
//! glam's `Vec3A` (whose fourth lane is garbage). The sizes are asserted at
//! compile time: changing one is a cache-format change. Most records need
//! 4-byte alignment; the BVH's [`BvhNode`] (64) and [`TriPack`] (32) are
//! aligned to the cache lines they fill (cache sections start at multiples
//! of 64).

use bytemuck::{Pod, Zeroable};

/// One triangle: its three vertices in the order of the file. The geometric
/// normal is `(v[1]-v[0]) x (v[2]-v[0])`; the front side is the side it points
/// to (the vertices wind counter-clockwise seen from there).
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Triangle {
    /// Vertex positions.
    pub v: [[f32; 3]; 3],
}

/// A diffuse material: Lambertian reflectance on both sides, and emitted
/// radiance from the front face only.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Material {
    /// Diffuse reflectance `Kd`, each channel in `[0, 1]`.
    pub kd: [f32; 3],
    /// Emitted radiance `Ke` (front face only), each channel `>= 0`.
    pub ke: [f32; 3],
}

/// An emitting triangle with its place in the power distribution.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Emitter {
    /// Index of the triangle in the scene's triangle array.
    pub triangle: u32,
    /// Area of the triangle.
    pub area: f32,
    /// Emitted power: `area * pi * luminance(Ke)`.
    pub power: f32,
    /// Inclusive cumulative share of the total power: the last emitter's is 1.
    pub cdf: f32,
}

/// The VPL sits on an emitter: it emits with a one-sided cosine lobe from the
/// front face, and `flux` is the emitted power it carries.
pub const VPL_ON_LIGHT: u32 = 0;
/// The VPL sits on a reflector: `normal` faces the side the light arrived
/// from, and `flux` already includes that surface's `Kd`.
pub const VPL_ON_REFLECTOR: u32 = 1;

/// A virtual point light.
///
/// The radiance it sends toward a direction `w` (unit, leaving the VPL) is
/// `flux * max(0, dot(normal, w)) / pi`, divided by the number of light paths
/// already (bake normalises by paths, not by VPLs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Vpl {
    /// Position on the surface.
    pub pos: [f32; 3],
    /// Bound on the absolute floating-point error of `pos`, per axis, used to
    /// offset shadow rays that end at the VPL.
    pub pos_err: [f32; 3],
    /// Unit normal of the side the VPL lights.
    pub normal: [f32; 3],
    /// RGB flux (already divided by the number of light paths).
    pub flux: [f32; 3],
    /// [`VPL_ON_LIGHT`] or [`VPL_ON_REFLECTOR`].
    pub kind: u32,
    /// Index of the triangle the VPL sits on.
    pub triangle: u32,
}

/// A surface sampling point: the seed of one cell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct Ssp {
    /// Position on the surface.
    pub pos: [f32; 3],
    /// Unit normal of the side of the surface this cell covers (turned toward
    /// the side the sampling line came from).
    pub normal: [f32; 3],
    /// Index of the triangle the point lies on.
    pub triangle: u32,
    /// Index of the cell's entry in the cell table (equal to the SSP index).
    pub cell: u32,
}

/// One node of the flat kd-tree over SSPs.
///
/// The tree is implicit and balanced: node `i` has children `2i+1` and `2i+2`,
/// and stores SSP `ssp` as its splitting point; `axis` is 0, 1 or 2, or 3 for
/// a leaf. The node array has exactly one node per SSP.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct KdNode {
    /// Index of the SSP stored at this node.
    pub ssp: u32,
    /// Split axis (0 = x, 1 = y, 2 = z) or 3 for a node without children.
    pub axis: u32,
}

/// A node of the light tree: a cluster of VPLs consecutive in Morton order
/// (`vpls[first .. first + count]`), aggregated so that one evaluation
/// stands for all of them.
///
/// A VPL `i` at `p_i` with unit normal `n_i` and flux `F_i` lights a point
/// `x` (normal `n`) through `n.w_i (-n_i.w_i) / d_i^4` times `F_i / pi^2`
/// with `w_i = p_i - x`. Seen from far, the `w_i` are all `w = pos - x`, and
/// the sum over the cluster is `n.w (-N_c.w) / d^4` per channel `c` with
/// `N_c = sum_i F_i[c] n_i`: exact for one VPL (a leaf), and within the
/// bake's cut error for the clusters a cell's cut uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct LightNode {
    /// Representative position: the luminance-weighted centroid (the VPL's
    /// position for a leaf).
    pub pos: [f32; 3],
    /// Radius of a ball about `pos` holding every VPL of the node.
    pub radius: f32,
    /// Per colour channel `c`, `sum_i F_i[c] n_i`: the flux-weighted sum of
    /// the VPLs' normals.
    pub flux_normal: [[f32; 3]; 3],
    /// Total luminance of the VPLs' flux.
    pub power: f32,
    /// First VPL of the node.
    pub first: u32,
    /// Number of VPLs (1 for a leaf).
    pub count: u32,
}

/// An aggregate node of a cell's cut as the cache stores it: a
/// [`LightNode`] of two or more of the cell's fully visible VPLs, without
/// the bake-only fields (56 bytes instead of 64).
///
/// The normal sums stay `f32`: quantised (bfloat16 was tried) they round
/// differently at every scale of the emission, the cut's bound then keeps
/// different nodes, and an image would no longer scale with its lights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct CutAggregate {
    /// Representative position (one of its VPLs', see [`LightNode::pos`]).
    pub pos: [f32; 3],
    /// Its first (lowest-numbered) VPL, which gives the VPLs' kind.
    pub first: u32,
    /// Number of VPLs it stands for (at least 2).
    pub count: u32,
    /// [`LightNode::flux_normal`].
    pub flux_normal: [[f32; 3]; 3],
}

impl CutAggregate {
    /// The stored form of `node`.
    pub fn new(node: &LightNode) -> CutAggregate {
        CutAggregate {
            pos: node.pos,
            first: node.first,
            count: node.count,
            flux_normal: node.flux_normal,
        }
    }

    /// The node render evaluates (`radius` and `power`, which render does
    /// not use, are 0).
    #[inline]
    pub fn node(&self) -> LightNode {
        LightNode {
            pos: self.pos,
            radius: 0.0,
            flux_normal: self.flux_normal,
            power: 0.0,
            first: self.first,
            count: self.count,
        }
    }
}

/// Per-cell header of the local light set.
///
/// The cell's fully visible VPLs are represented by its *cut*,
/// `cell_cuts[cut_first .. cut_first + n_cut]` (light-tree nodes whose VPLs
/// are all fully visible, together exactly the fully visible ones); its
/// partly visible VPLs are `cell_partials[partial_first .. partial_first +
/// n_partial]`, in blocks of [`PARTIAL_BLOCK`] whose sampling CDF is
/// `partial_blocks[block_first .. block_first + partial_block_count(n_partial)]`;
/// the emitters it sees, `cell_emitters[emitter_first .. emitter_first +
/// n_emitters]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct CellInfo {
    /// Index of the cell's first cut entry.
    pub cut_first: u32,
    /// Number of cut entries.
    pub n_cut: u32,
    /// Index of the cell's first partly visible entry.
    pub partial_first: u32,
    /// Number of partly visible VPLs.
    pub n_partial: u32,
    /// Number of sample points the visibility was estimated from (0: the cell
    /// has no usable light set and render falls back to all VPLs).
    pub n_samples: u32,
    /// Sum of the expected contributions (luminance) of the fully visible
    /// VPLs.
    pub full_total: f32,
    /// Radius of the cell: the largest distance from the SSP to one of its
    /// sample points (0 where the cell has only its SSP).
    pub radius: f32,
    /// The cell's singularity clamp distance for VPLs on reflectors: the
    /// geometry term of a point in the cell uses `max(d^2, clamp^2)`
    /// (scaled by render's `--clamp-scale`), and compensation restores what
    /// that drops. It follows the density of the VPLs the cell sees (see
    /// the bake).
    pub clamp: f32,
    /// The same for the VPLs on lights (direct light), at most `clamp`: it
    /// follows the density of the VPLs on lights the cell sees, so that
    /// little direct light is left to compensation's gather rays, whose
    /// hits on small bright emitters are noisy.
    pub light_clamp: f32,
    /// Per colour channel, the sum over the partly visible VPLs of `flux
    /// geometry visible` (see [`PartialEntry`]): the cell's expected
    /// shadowed light from them, render's control variate when it
    /// shadow-tests only a few.
    pub partial_cv: [f32; 3],
    /// Index of the cell's first emitter entry (`cell_emitters`; empty
    /// where the bake leaves direct light to the VPLs on lights).
    pub emitter_first: u32,
    /// Number of emitter entries: the emitters whose VPLs the cell sees.
    pub n_emitters: u32,
    /// What render multiplies the sum of the cell's cut by: the exact sum
    /// of its fully visible VPLs over the cell's sample and reach points
    /// divided by the cut's there (1 where the cut holds no aggregate).
    /// Each aggregate is within the cut error of its VPLs at every point,
    /// but its flux-weighted normal sum under-estimates VPLs on surfaces
    /// that face the receiver more than their mean normal does (measured:
    /// -0.65 % on a box whose walls are all white); the scale removes that
    /// bias over the cell, leaving only the aggregates' spread.
    pub cut_scale: f32,
    /// Index of the cell's first value in `partial_blocks`: the inclusive
    /// CDF over its partly visible entries' blocks of [`PARTIAL_BLOCK`]
    /// (the last block may be shorter), in fixed point, strictly
    /// increasing, exactly [`crate::light::BLOCK_CDF_ONE`] at the last,
    /// [`partial_block_count`] values ([`crate::light::partial_block_cdf`]).
    pub block_first: u32,
}

/// Partly visible entries per block of a cell's block CDF (cache format 9):
/// render draws a block by the stored CDF, then an entry of the block by
/// the weights it computes for those entries alone, so that a point drawing
/// a few of a cell's partly visible VPLs reads a few blocks, not the
/// cell's whole set.
pub const PARTIAL_BLOCK: usize = 16;

/// The number of blocks of `n_partial` partly visible entries.
#[inline]
pub fn partial_block_count(n_partial: u32) -> u32 {
    n_partial.div_ceil(PARTIAL_BLOCK as u32)
}

/// One emitter group a cell sees, for render's emitter sampling
/// (next-event estimation) where the bake leaves direct light out of the
/// VPLs (`BakedFrame::direct_from_emitters`). A group is a run of
/// consecutive emitters ([`crate::scene::emitter_groups`]); render draws
/// an emitter of the group by power. A cell's entries are sorted by group.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct CellEmitter {
    /// Index into the emitter groups.
    pub group: u32,
    /// 1 where every VPL on the group's emitters is fully visible from the
    /// cell (render may then skip the shadow rays toward it), else 0.
    pub whole: u32,
    /// The selection table: the inclusive CDF over the groups' expected
    /// contributions to the cell (the sum over the group's VPLs the cell
    /// sees of `lum(flux) geometry visible`, averaged over its sample
    /// points) plus a uniform share of 0.01 of their mean, exactly 1 at the
    /// cell's last entry.
    pub cdf: f32,
}

/// A cell's far field (cache format 8): the cut nodes far from the cell
/// summed as one second-order expansion ([`crate::far`]) for the points
/// that lie on the cell's plane.
///
/// The bake orders each cell's cut entries near first: entries `[0,
/// n_near)` are summed term by term at every point; `[n_near, n_near +
/// n_far)` are the far nodes, whose sum at a point on the plane of the
/// cell's SSP (the SSP's normal, within [`crate::far::PLANE_COS`] and
/// [`crate::far::PLANE_TOL`]) is the expansion's; the rest face away from
/// every such point (their terms are 0 there). Points off the plane, and
/// renders whose clamp distances exceed `far_clear` (or whose reflectors'
/// clamp is not `inner_clamp`, where that is not 0), sum every entry.
/// `n_far == 0`: no far field (the coefficients are 0).
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct CellFar {
    /// Cut entries summed term by term at every point.
    pub n_near: u32,
    /// Cut entries after them that the expansion stands for.
    pub n_far: u32,
    /// The largest clamp distance for which the expansion holds: every
    /// far node beyond the clamp is at least this far from every point of
    /// the cell (`+inf` where none is).
    pub far_clear: f32,
    /// The reflectors' clamp distance folded into the expansion's nodes
    /// within it (render uses the field only at exactly this clamp); 0
    /// where it has none.
    pub inner_clamp: f32,
    /// Per colour channel, [`crate::far::FarField::coef`] about the SSP.
    pub coef: [[f32; crate::far::CHANNEL_FLOATS]; 3],
}

impl Default for CellFar {
    fn default() -> Self {
        Zeroable::zeroed()
    }
}

/// One node of a cell's cut (its fully visible VPLs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct CutEntry {
    /// Index into the light-tree nodes.
    pub node: u32,
    /// The importance table: the inclusive CDF up to and including this
    /// entry over the weights `E_i + 0.01 * mean(E)`, where `E_i` are the
    /// entries' expected contributions over the cell (summing to
    /// `full_total`), or over equal weights where `mean(E)` is 0;
    /// accumulated in f64, exactly 1 at the cell's last entry.
    pub cdf: f32,
}

/// One partly visible VPL of a cell, in 8 bytes: they are most of a large
/// scene's cache (11 million entries on the office floor).
///
/// The visible fraction and the mean geometry term are stored quantised:
/// both feed only the control variate (whose total, `partial_cv`, the bake
/// sums from these same quantised values, so it stays exact) and the
/// shadow-ray importance weights ([`PartialEntry::weight`]; any positive
/// weights keep the estimate unbiased).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
#[repr(C)]
pub struct PartialEntry {
    /// Index into the VPL array.
    pub vpl: u32,
    /// The fraction of the cell's facing sample points that see it (0 for
    /// one added by dilation, 1 for one demoted by it), in units of
    /// 1/65535 ([`PartialEntry::visible`]).
    pub visible_q: u16,
    /// The mean over the cell's sample points of its clamped geometry term
    /// (0 where it does not face a point), as the upper 16 bits of an f32
    /// rounded to nearest even (bfloat16: f32's range, 8 significant bits;
    /// [`PartialEntry::geometry`]).
    pub geometry_q: u16,
}

impl PartialEntry {
    /// The entry of VPL `vpl` with visible fraction `visible` (clamped to
    /// 0..=1) and mean geometry term `geometry` (finite, non-negative),
    /// quantised.
    pub fn new(vpl: u32, visible: f32, geometry: f32) -> PartialEntry {
        PartialEntry {
            vpl,
            visible_q: (visible.clamp(0.0, 1.0) * 65535.0).round() as u16,
            geometry_q: bf16_bits(geometry.max(0.0)),
        }
    }

    /// The visible fraction.
    #[inline]
    pub fn visible(&self) -> f32 {
        f32::from(self.visible_q) / 65535.0
    }

    /// The mean geometry term.
    #[inline]
    pub fn geometry(&self) -> f32 {
        bf16_value(self.geometry_q)
    }

    /// The weight of the VPL (of flux luminance `lum`) in the cell's
    /// shadow-ray importance table: `lum geometry sqrt(f (1 - f) + spread)`,
    /// `f` the visible fraction (before the table's uniform share).
    #[inline]
    pub fn weight(&self, lum: f32) -> f32 {
        let f = self.visible();
        lum * self.geometry() * (f * (1.0 - f) + crate::light::VISIBILITY_SPREAD).sqrt()
    }
}

/// A partly visible entry as the cache stores it (cache format 14): a
/// [`PartialEntry`] whose VPL index is kept relative to its block's base
/// ([`Baked::partial_bases`](crate::baked::Baked::partial_bases)), so that
/// it takes 6 bytes instead of 8. The visible fraction and the geometry
/// term are the same bits as the entry's.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
#[repr(C)]
pub struct PackedPartial {
    /// The VPL index minus the block's base (0 in a wide block, whose
    /// indices are stored whole: see [`WIDE_BLOCK`]).
    pub vpl_low: u16,
    /// [`PartialEntry::visible_q`].
    pub visible_q: u16,
    /// [`PartialEntry::geometry_q`].
    pub geometry_q: u16,
}

/// Flag of a block base ([`Baked::partial_bases`](crate::baked::Baked::partial_bases))
/// whose block spans 2^16 VPL indices or more: its entries' indices are
/// stored whole, from `partial_wide[base & !WIDE_BLOCK]` on, one per entry.
/// Without the flag, the base is the least VPL index of the block's
/// entries (below 2^31), and entry `i`'s index is `base + vpl_low`.
pub const WIDE_BLOCK: u32 = 1 << 31;

/// Appends one cell's partly visible `entries` (in increasing VPL order,
/// as the bake writes them) in their stored form: one [`PackedPartial`]
/// each to `packed`, one base per block of [`PARTIAL_BLOCK`] to `bases`,
/// and the whole indices of the blocks that span 2^16 indices or more to
/// `wide`. [`CellPartials::get`] gives the entries back, bit for bit.
///
/// # Panics
///
/// If a VPL index or the wide array reaches 2^31 (the bake's VPL count
/// and the reader's checks stay far below).
pub fn pack_partials(
    entries: &[PartialEntry],
    packed: &mut Vec<PackedPartial>,
    bases: &mut Vec<u32>,
    wide: &mut Vec<u32>,
) {
    for block in entries.chunks(PARTIAL_BLOCK) {
        let lo = block.iter().map(|e| e.vpl).min().unwrap_or(0);
        let hi = block.iter().map(|e| e.vpl).max().unwrap_or(0);
        assert!(hi < WIDE_BLOCK, "VPL index {hi} too large to store");
        let narrow = hi - lo <= u32::from(u16::MAX);
        if narrow {
            bases.push(lo);
        } else {
            let at = u32::try_from(wide.len())
                .ok()
                .filter(|&at| at < WIDE_BLOCK)
                .expect("wide partial blocks beyond 2^31 indices");
            bases.push(WIDE_BLOCK | at);
            wide.extend(block.iter().map(|e| e.vpl));
        }
        packed.extend(block.iter().map(|e| PackedPartial {
            vpl_low: if narrow { (e.vpl - lo) as u16 } else { 0 },
            visible_q: e.visible_q,
            geometry_q: e.geometry_q,
        }));
    }
}

/// One cell's partly visible entries as stored: its [`PackedPartial`]s,
/// its blocks' bases and the whole wide array. Read in place from the
/// mapping; [`CellPartials::get`] decodes an entry.
#[derive(Clone, Copy, Debug, Default)]
pub struct CellPartials<'a> {
    packed: &'a [PackedPartial],
    bases: &'a [u32],
    wide: &'a [u32],
}

impl<'a> CellPartials<'a> {
    /// The cell's entries `packed`, the bases of its blocks `bases` (one per
    /// [`PARTIAL_BLOCK`] entries, the last block maybe shorter) and the
    /// cache's whole wide array. A base or wide index out of range (which
    /// the cache reader refuses) gives no entry for the block's members.
    pub fn new(packed: &'a [PackedPartial], bases: &'a [u32], wide: &'a [u32]) -> Self {
        CellPartials {
            packed,
            bases,
            wide,
        }
    }

    /// The entries of `cell` among all cells' `packed` entries and block
    /// `bases` (`wide` the whole wide array): its `partial_first ..` and
    /// `block_first ..` ranges, none where they do not fit the arrays
    /// (which the cache reader refuses).
    pub fn of_cell(
        cell: &CellInfo,
        packed: &'a [PackedPartial],
        bases: &'a [u32],
        wide: &'a [u32],
    ) -> Self {
        let range =
            |first: u32, n: u32| first as usize..(first as usize).saturating_add(n as usize);
        match (
            packed.get(range(cell.partial_first, cell.n_partial)),
            bases.get(range(cell.block_first, partial_block_count(cell.n_partial))),
        ) {
            (Some(p), Some(b)) => CellPartials::new(p, b, wide),
            _ => CellPartials::default(),
        }
    }

    /// The number of entries.
    #[inline]
    pub fn len(&self) -> usize {
        self.packed.len()
    }

    /// Whether the cell has no partly visible entry.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.packed.is_empty()
    }

    /// Entry `i`, decoded (`None` past the end, or where the stored base
    /// or wide index is out of range).
    #[inline]
    pub fn get(&self, i: usize) -> Option<PartialEntry> {
        let p = self.packed.get(i)?;
        let base = *self.bases.get(i / PARTIAL_BLOCK)?;
        let vpl = if base & WIDE_BLOCK == 0 {
            base.checked_add(u32::from(p.vpl_low))?
        } else {
            let at = (base & !WIDE_BLOCK) as usize + i % PARTIAL_BLOCK;
            *self.wide.get(at)?
        };
        Some(PartialEntry {
            vpl,
            visible_q: p.visible_q,
            geometry_q: p.geometry_q,
        })
    }

    /// The entries in order, decoded (stopping at the first that cannot be).
    pub fn iter(&self) -> impl Iterator<Item = PartialEntry> + '_ {
        (0..self.len()).map_while(|i| self.get(i))
    }
}

/// The `f32` value of the bfloat16 bits `q` (the inverse of [`bf16_bits`]
/// on its results).
#[inline]
pub fn bf16_value(q: u16) -> f32 {
    f32::from_bits(u32::from(q) << 16)
}

/// The bfloat16 bits of `x` (finite): its upper 16 bits, rounded to nearest
/// even; a value that would round past f32's largest finite one stays at it.
pub fn bf16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    let rounded = b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16;
    // Rounding up into the exponent of infinity: keep the largest finite.
    if rounded & 0x7f80 == 0x7f80 && b & 0x7f80_0000 != 0x7f80_0000 {
        (rounded - 1) as u16
    } else {
        rounded as u16
    }
}

/// Child reference of a [`BvhNode`] slot that holds nothing (its box is
/// empty: minimum `+inf`, maximum `-inf`).
pub const BVH_EMPTY: u32 = u32::MAX;
/// Flag of a [`BvhNode`] child reference that is a leaf. A leaf reference is
/// `BVH_LEAF | (packs - 1) << 28 | first`: the leaf's triangles are the
/// `packs` (1 to 8) consecutive [`TriPack`]s from index `first` (below
/// `2^28`). A reference without the flag is the index of an inner node,
/// which comes after its parent in the node array.
pub const BVH_LEAF: u32 = 1 << 31;

/// One node of the 8-wide BVH: the boxes of its eight children in
/// structure-of-arrays form (so one ray is tested against all eight with
/// lane arithmetic) and the children's references. Node 0 is the root.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C, align(64))]
pub struct BvhNode {
    /// The children's boxes: `bounds[2a]` holds the eight minima on axis
    /// `a` (0 = x, 1 = y, 2 = z), `bounds[2a + 1]` the eight maxima; exact
    /// `f32` bounds of the triangles below (no rounding). An empty slot has
    /// minima `+inf` and maxima `-inf`.
    pub bounds: [[f32; 8]; 6],
    /// Per slot: an inner node index, a leaf reference (see [`BVH_LEAF`]) or
    /// [`BVH_EMPTY`]. Used slots come first.
    pub child: [u32; 8],
    /// Zero (pads the node to four 64-byte cache lines).
    pub reserved: [u32; 8],
}

/// Up to four triangles of one BVH leaf, stored for the four-lane
/// watertight test: `v[k][a][lane]` is coordinate `a` of vertex `k` of the
/// lane's triangle, bit-identical to `triangles[tri[lane]].v[k][a]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C, align(32))]
pub struct TriPack {
    /// Vertices, structure of arrays (unused lanes: zeros).
    pub v: [[[f32; 4]; 3]; 3],
    /// Triangle index of each lane, or [`BVH_EMPTY`] for an unused lane
    /// (unused lanes come last).
    pub tri: [u32; 4],
}

const _: () = {
    assert!(size_of::<Triangle>() == 36);
    assert!(size_of::<Material>() == 24);
    assert!(size_of::<Emitter>() == 16);
    assert!(size_of::<Vpl>() == 56);
    assert!(size_of::<Ssp>() == 32);
    assert!(size_of::<KdNode>() == 8);
    assert!(size_of::<LightNode>() == 64);
    assert!(size_of::<CutAggregate>() == 56);
    assert!(size_of::<CellInfo>() == 64);
    assert!(size_of::<CellEmitter>() == 12);
    assert!(size_of::<CutEntry>() == 8);
    assert!(size_of::<PartialEntry>() == 8);
    assert!(size_of::<PackedPartial>() == 6);
    assert!(size_of::<BvhNode>() == 256);
    assert!(size_of::<TriPack>() == 160);
    assert!(align_of::<BvhNode>() == 64 && align_of::<TriPack>() == 32);
};

#[cfg(test)]
mod tests {
    use super::*;

    /// Packed entries decode to the same entries, bit for bit: blocks
    /// whose indices span less than 2^16 relative to their least, and wide
    /// blocks (a span of 2^16 or more) whole; a cut-off last block; bases
    /// or wide indices out of range give no entry rather than a wrong one.
    #[test]
    fn packed_partials_decode_to_the_entries() {
        let mut rng = crate::sampling::Rng::new(3, 0, 0);
        let mut cells: Vec<Vec<PartialEntry>> = Vec::new();
        for (n, spread) in [
            (0usize, 1u32),
            (1, 1),
            (16, 3),
            (37, 100),
            (40, 9000),
            (33, 1 << 20),
        ] {
            let mut v = 0u32;
            let entries = (0..n)
                .map(|_| {
                    v += 1 + (rng.next_f32() * spread as f32) as u32;
                    PartialEntry::new(v, rng.next_f32(), rng.next_f32() * 10.0)
                })
                .collect();
            cells.push(entries);
        }
        // A block spanning exactly 2^16 - 1 is narrow, 2^16 wide.
        cells.push(vec![
            PartialEntry::new(5, 0.5, 1.0),
            PartialEntry::new(5 + 65535, 0.5, 1.0),
        ]);
        cells.push(vec![
            PartialEntry::new(5, 0.5, 1.0),
            PartialEntry::new(5 + 65536, 0.5, 1.0),
        ]);
        let (mut packed, mut bases, mut wide) = (Vec::new(), Vec::new(), Vec::new());
        let mut ranges = Vec::new();
        for e in &cells {
            let (p0, b0) = (packed.len(), bases.len());
            pack_partials(e, &mut packed, &mut bases, &mut wide);
            assert_eq!(packed.len() - p0, e.len());
            assert_eq!(
                bases.len() - b0,
                partial_block_count(e.len() as u32) as usize
            );
            ranges.push((p0..packed.len(), b0..bases.len()));
        }
        // Which blocks must be wide, from their spans.
        let blocks: Vec<&[PartialEntry]> =
            cells.iter().flat_map(|e| e.chunks(PARTIAL_BLOCK)).collect();
        let spans_wide: Vec<bool> = blocks
            .iter()
            .map(|b| b[b.len() - 1].vpl - b[0].vpl > 65535)
            .collect();
        let is_wide: Vec<bool> = bases.iter().map(|&b| b & WIDE_BLOCK != 0).collect();
        assert_eq!(is_wide, spans_wide);
        assert!(*is_wide.last().unwrap(), "the 2^16 pair");
        assert!(!is_wide[is_wide.len() - 2], "the 2^16 - 1 pair");
        assert!(is_wide.iter().filter(|&&w| w).count() >= 4);
        let wide_entries: usize = blocks
            .iter()
            .zip(&spans_wide)
            .filter(|x| *x.1)
            .map(|x| x.0.len())
            .sum();
        assert_eq!(wide.len(), wide_entries);
        for (e, (p, b)) in cells.iter().zip(&ranges) {
            let view = CellPartials::new(&packed[p.clone()], &bases[b.clone()], &wide);
            assert_eq!(view.len(), e.len());
            assert_eq!(view.iter().collect::<Vec<_>>(), *e);
            assert_eq!(view.get(e.len()), None);
        }
        // A base pointing past the wide array, or overflowing: no entry.
        let p = [PackedPartial {
            vpl_low: 7,
            visible_q: 1,
            geometry_q: 1,
        }];
        assert_eq!(
            CellPartials::new(&p, &[WIDE_BLOCK | 5], &wide[..3]).get(0),
            None
        );
        assert_eq!(CellPartials::new(&p, &[u32::MAX - 3], &[]).get(0), None);
        assert_eq!(CellPartials::new(&p, &[], &[]).get(0), None);
    }

    #[test]
    fn bfloat16_rounds_to_nearest_even_and_keeps_f32_range() {
        for x in [0.0f32, 1.0, 0.5, 3.0, 1e-30, 1e30, 1.2e-38, f32::MAX] {
            let q = f32::from_bits(u32::from(bf16_bits(x)) << 16);
            assert!(q.is_finite(), "{x} -> {q}");
            assert!((q - x).abs() <= x * 2f32.powi(-8), "{x} -> {q}");
        }
        // Ties go to even: 1 + 2^-8 is halfway between 1 and 1 + 2^-7.
        assert_eq!(bf16_bits(1.0 + 2f32.powi(-8)), bf16_bits(1.0));
        assert_eq!(
            bf16_bits(1.0 + 3.0 * 2f32.powi(-8)),
            bf16_bits(1.0 + 2f32.powi(-6))
        );
        // Exact values survive.
        assert_eq!(bf16_bits(1.5), (1.5f32.to_bits() >> 16) as u16);
    }

    #[test]
    fn a_partial_entry_round_trips_within_its_quantisation() {
        for (v, g) in [
            (0.0, 0.0),
            (1.0, 1.0),
            (0.3, 1e-12),
            (0.999, 7e9),
            (0.5, 0.25),
        ] {
            let e = PartialEntry::new(9, v, g);
            assert_eq!(e.vpl, 9);
            assert!((e.visible() - v).abs() <= 0.5 / 65535.0 + 1e-7, "{v}");
            assert!((e.geometry() - g).abs() <= g * 2f32.powi(-8), "{g}");
        }
        assert_eq!(PartialEntry::new(0, 1.0, 0.0).visible(), 1.0);
        assert_eq!(PartialEntry::new(0, 2.0, -1.0).visible(), 1.0);
        assert_eq!(PartialEntry::new(0, 2.0, -1.0).geometry(), 0.0);
        assert_eq!(PartialEntry::new(0, 0.5, f32::NAN).geometry(), 0.0);
    }
}
