//! The plain-data records of a sharded bake's *partial file*: one shard's
//! first-pass light sets (each of its cells' fully and partly visible VPLs
//! before dilation), which the bake writes per shard and its merge reads
//! back. `lls-cache` lays them out (`docs/shard-format.md`), `lls-bake`
//! makes and consumes them.
//!
//! Like [`crate::records`], every type is `#[repr(C)]`, [`Pod`] and free of
//! padding, with its size asserted at compile time.

use crate::records::CellInfo;
use bytemuck::{Pod, Zeroable};

/// One cell of a shard: which cell, how many first-pass entries it has,
/// and its header as the first pass left it (`n_samples`, `radius`; the
/// entry ranges, `full_total` and `clamp` are filled by the merge).
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct FirstPassCell {
    /// The cell's index among all cells.
    pub cell: u32,
    /// Number of its fully visible VPLs (the next `n_full` [`FullEntry`]s).
    pub n_full: u32,
    /// Number of its partly visible VPLs (the next `n_partial`
    /// [`FirstPassPartial`]s).
    pub n_partial: u32,
    /// Zero.
    pub reserved: u32,
    /// The cell's header after the first pass.
    pub info: CellInfo,
}

/// A fully visible VPL of a cell's first pass, with its expected
/// contribution (luminance).
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct FullEntry {
    /// Index of the VPL.
    pub vpl: u32,
    /// Its expected contribution over the cell's samples.
    pub contribution: f32,
}

/// A partly visible VPL of a cell's first pass: its index and the fraction
/// of the cell's facing samples that see it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct FirstPassPartial {
    /// Index of the VPL.
    pub vpl: u32,
    /// The fraction of the cell's facing samples that see it, in `[0, 1]`.
    pub visible: f32,
}

/// One shard's first-pass light sets: cells in increasing order, each
/// cell's entries in increasing VPL order, cell after cell.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FirstPassRecords {
    /// The shard's cells.
    pub cells: Vec<FirstPassCell>,
    /// Their fully visible VPLs.
    pub full: Vec<FullEntry>,
    /// Their partly visible VPLs.
    pub partial: Vec<FirstPassPartial>,
}

const _: () = {
    assert!(size_of::<FirstPassCell>() == 16 + size_of::<CellInfo>());
    assert!(size_of::<FirstPassCell>() == 80);
    assert!(size_of::<FirstPassPartial>() == 8);
    assert!(size_of::<FullEntry>() == 8);
};
