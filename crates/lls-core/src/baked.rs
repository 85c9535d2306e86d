//! [`Baked`]: one borrowed view of everything a bake produces.
//!
//! Bake makes it (over its own vectors and the scene's), the cache writes it
//! and hands it back over the mapped file, and render shades from it. Adding
//! an array to what bake passes to render means adding a field here and a
//! section to the cache format, nothing else.

use crate::cells::CellRule;
use crate::records::{
    BvhNode, CellEmitter, CellFar, CellInfo, CellPartials, CutAggregate, CutEntry, Emitter, KdNode,
    Material, PackedPartial, Ssp, TriPack, Triangle, Vpl,
};
use serde::{Deserialize, Serialize};

/// The scalars of a bake that render needs beside its arrays: the rule that
/// assigns a point to a cell and the scene's bounding sphere.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BakedFrame {
    /// The cell lookup rule the bake assigned its samples with; render must
    /// use the same.
    pub rule: CellRule,
    /// How far from its SSP a cell's light set holds, in multiples of the
    /// cell's radius (beyond it render borrows a nearer cell's set).
    pub cell_reach: f32,
    /// Centre of the scene's bounding sphere.
    pub scene_center: [f32; 3],
    /// Radius of the scene's bounding sphere (the unit of every
    /// scale-invariant length).
    pub scene_radius: f32,
    /// The clamp distance of points no cell covers (the median of the
    /// cells' clamps).
    pub fallback_clamp: f32,
    /// The same for the VPLs on lights (the median of the cells'
    /// `light_clamp`).
    pub fallback_light_clamp: f32,
    /// Direct light comes from sampling the emitters (each cell's
    /// `cell_emitters`), not from the VPLs on lights: they stay in the VPL
    /// array (the light paths start there) but no cell's cut or partly
    /// visible entries hold them.
    pub direct_from_emitters: bool,
}

/// Everything a bake produces, borrowed (from bake's vectors or from a
/// mapped cache). The arrays are those the cache stores, in its section
/// order.
#[derive(Clone, Copy, Debug)]
pub struct Baked<'a> {
    /// Scene triangles.
    pub triangles: &'a [Triangle],
    /// Material index of each triangle (same length as `triangles`).
    pub tri_material: &'a [u32],
    /// Materials.
    pub materials: &'a [Material],
    /// 8-wide BVH nodes over the triangles.
    pub bvh_nodes: &'a [BvhNode],
    /// The BVH leaves' triangles, four per pack.
    pub bvh_tris: &'a [TriPack],
    /// Emitting triangles with their power distribution.
    pub emitters: &'a [Emitter],
    /// Virtual point lights, in Morton order of position.
    pub vpls: &'a [Vpl],
    /// The aggregate nodes of the cells' cuts, each stored once: cut node
    /// `|vpls| + i` is `cut_aggregates[i]`; nodes `0 .. |vpls|` are the VPLs
    /// themselves (see `light::light_node`).
    pub cut_aggregates: &'a [CutAggregate],
    /// Surface sampling points, one per cell.
    pub ssps: &'a [Ssp],
    /// Flat kd-tree over `ssps`, one node per SSP.
    pub kd_nodes: &'a [KdNode],
    /// Cell headers, one per SSP.
    pub cells: &'a [CellInfo],
    /// The cells' cuts (their fully visible VPLs), cell after cell.
    pub cell_cuts: &'a [CutEntry],
    /// The cells' partly visible VPLs, cell after cell, packed (their VPL
    /// indices relative to their block's base in [`Baked::partial_bases`]):
    /// [`Baked::partials_of`] decodes a cell's.
    pub cell_partials: &'a [PackedPartial],
    /// The emitters each cell sees, cell after cell.
    pub cell_emitters: &'a [CellEmitter],
    /// Each cell's far field (one per cell).
    pub cell_far: &'a [CellFar],
    /// Each cell's block CDF over its partly visible entries
    /// ([`CellInfo::block_first`]), cell after cell.
    pub partial_blocks: &'a [u32],
    /// Each partly visible entry's weight within its block of 16, entry
    /// for entry beside [`Baked::cell_partials`]
    /// ([`crate::light::partial_within`]).
    pub partial_within: &'a [u8],
    /// Per block of [`Baked::partial_blocks`] (same index), the base of its
    /// entries' VPL indices, or [`crate::records::WIDE_BLOCK`] and where in
    /// [`Baked::partial_wide`] its whole indices are.
    pub partial_bases: &'a [u32],
    /// The whole VPL indices of the blocks that span 2^16 or more (empty
    /// in most caches).
    pub partial_wide: &'a [u32],
    /// How many VPLs each cell's points see by its stored sets
    /// ([`crate::light::seen_vpls`]), one per cell: what render widens the
    /// cell's clamp by ([`crate::light::clamp_factor`]).
    pub cell_seen: &'a [f64],
    /// The emitter groups: the first emitter of each, increasing from 0
    /// ([`crate::scene::emitter_groups`]); what [`Baked::cell_emitters`]
    /// index.
    pub emitter_groups: &'a [u32],
    /// The cell rule and the scene's bounding sphere.
    pub frame: BakedFrame,
}

impl<'a> Baked<'a> {
    /// The partly visible entries of `cell` (empty where its ranges do not
    /// fit the arrays, which the cache reader refuses).
    pub fn partials_of(&self, cell: &CellInfo) -> CellPartials<'a> {
        CellPartials::of_cell(
            cell,
            self.cell_partials,
            self.partial_bases,
            self.partial_wide,
        )
    }
}
