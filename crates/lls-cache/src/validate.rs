//! Record-level validation shared by the writer (so it never writes a cache
//! the reader refuses) and the reader (so later indexing cannot panic).

use std::path::Path;

use crate::format::Sec;
use crate::{Baked, CacheError};
use lls_core::light::BLOCK_CDF_ONE;
use lls_core::records::{PARTIAL_BLOCK, WIDE_BLOCK, bf16_value, partial_block_count};

/// Is the bfloat16 `q` a finite, non-negative value (`-0` included), as
/// the geometry of a partly visible entry must be? The test of
/// `f32::from_bits(q << 16)` on the bits.
#[inline]
fn geometry_ok(q: u16) -> bool {
    let exponent_all_ones = q & 0x7f80 == 0x7f80;
    let negative = q & 0x8000 != 0 && q & 0x7fff != 0;
    !(exponent_all_ones | negative)
}

/// Checks every cross-array count and every stored index of `c`, and that
/// all floating-point record fields are finite.
///
/// After this passes, for every `i` in range: `tri_material[i] <
/// materials.len()`, every `bvh_tris[i].tri[lane]` is `< triangles.len()` or
/// `BVH_EMPTY`, `emitters[i].triangle
/// < triangles.len()`, `vpls[i].triangle < triangles.len()` and `vpls[i].kind`
/// is a known kind, `ssps[i].triangle < triangles.len()`, `ssps[i].cell <
/// cells.len()`, `kd_nodes[i].ssp < ssps.len()` and `kd_nodes[i].axis <= 3`,
/// each cell's cut, partly visible, block CDF and emitter entries lie
/// inside their arrays (no overflow) and its block CDF strictly increases
/// to exactly `BLOCK_CDF_ONE`, `cell_cuts[i].node < vpls.len() +
/// cut_aggregates.len()`, every partly visible entry's decoded VPL index
/// (its block's base plus `vpl_low`, or its wide block's stored index) `<
/// vpls.len()`,
/// `emitter_groups` starts at 0 and strictly increases below
/// `emitters.len()` (empty exactly when `emitters` is),
/// `cell_emitters[i].group < emitter_groups.len()`, no `partial_within` value
/// is 0, every `cell_seen` value is finite and non-negative; and
/// `tri_material`, `triangles` have one length, `ssps`, `kd_nodes`,
/// `cells`, `cell_seen` another, `partial_within` and `cell_partials` a
/// third, `partial_bases` and `partial_blocks` a fourth
/// (cache-format.md, "Validation", lists every rule).
pub(crate) fn validate_contents(path: &Path, c: &Baked) -> Result<(), CacheError> {
    let v = Validator { path };
    v.shapes(c)?;
    v.geometry(c)?;
    v.lights(c)?;
    v.cells(c)
}

impl Validator<'_> {
    /// The cross-array counts and the frame's scalars.
    fn shapes(&self, c: &Baked) -> Result<(), CacheError> {
        let v = self;
        v.counts(
            Sec::TriMaterial,
            c.tri_material.len(),
            Sec::Triangles,
            c.triangles.len(),
        )?;
        v.counts(Sec::KdNodes, c.kd_nodes.len(), Sec::Ssps, c.ssps.len())?;
        v.counts(Sec::Cells, c.cells.len(), Sec::Ssps, c.ssps.len())?;
        v.counts(Sec::CellFar, c.cell_far.len(), Sec::Cells, c.cells.len())?;
        v.counts(Sec::CellSeen, c.cell_seen.len(), Sec::Cells, c.cells.len())?;
        v.counts(
            Sec::PartialWithin,
            c.partial_within.len(),
            Sec::CellPartials,
            c.cell_partials.len(),
        )?;
        v.counts(
            Sec::PartialBases,
            c.partial_bases.len(),
            Sec::PartialBlocks,
            c.partial_blocks.len(),
        )?;

        let f = &c.frame;
        let meta_floats = [
            f.rule.normal_cos,
            f.rule.plane_slope,
            f.rule.max_dist,
            f.cell_reach,
            f.scene_radius,
            f.fallback_clamp,
            f.fallback_light_clamp,
        ]
        .into_iter()
        .chain(f.scene_center);
        v.finite(Sec::Meta, 0, meta_floats)
    }

    /// Triangles, their materials, the BVH's triangle indices, emitters.
    fn geometry(&self, c: &Baked) -> Result<(), CacheError> {
        let v = self;
        let n_tri = c.triangles.len();
        for (i, t) in c.triangles.iter().enumerate() {
            v.finite(Sec::Triangles, i, t.v.iter().flatten().copied())?;
        }
        for (i, &m) in c.tri_material.iter().enumerate() {
            v.index(
                Sec::TriMaterial,
                i,
                "material index",
                m,
                Sec::Materials,
                c.materials.len(),
            )?;
        }
        for (i, m) in c.materials.iter().enumerate() {
            v.finite(Sec::Materials, i, m.kd.into_iter().chain(m.ke))?;
        }
        for (i, p) in c.bvh_tris.iter().enumerate() {
            for &t in &p.tri {
                if t != lls_core::records::BVH_EMPTY {
                    v.index(Sec::BvhTris, i, "triangle index", t, Sec::Triangles, n_tri)?;
                }
            }
        }
        for (i, e) in c.emitters.iter().enumerate() {
            v.index(
                Sec::Emitters,
                i,
                "triangle index",
                e.triangle,
                Sec::Triangles,
                n_tri,
            )?;
            v.finite(Sec::Emitters, i, [e.area, e.power, e.cdf])?;
        }
        Ok(())
    }

    /// The VPLs: their triangles, finite fields and known kinds.
    fn lights(&self, c: &Baked) -> Result<(), CacheError> {
        let v = self;
        let n_tri = c.triangles.len();
        for (i, p) in c.vpls.iter().enumerate() {
            v.index(
                Sec::Vpls,
                i,
                "triangle index",
                p.triangle,
                Sec::Triangles,
                n_tri,
            )?;
            let floats = p
                .pos
                .into_iter()
                .chain(p.pos_err)
                .chain(p.normal)
                .chain(p.flux);
            v.finite(Sec::Vpls, i, floats)?;
            if p.kind != lls_core::records::VPL_ON_LIGHT
                && p.kind != lls_core::records::VPL_ON_REFLECTOR
            {
                return Err(v.bad(Sec::Vpls, i, format!("kind {}, expected 0 or 1", p.kind)));
            }
        }
        // The VPLs on lights come first (render tells a light-tree node's
        // kind by its range).
        let lights = c
            .vpls
            .partition_point(|p| p.kind == lls_core::records::VPL_ON_LIGHT);
        if let Some(i) = c.vpls[lights..]
            .iter()
            .position(|p| p.kind == lls_core::records::VPL_ON_LIGHT)
        {
            return Err(v.bad(
                Sec::Vpls,
                lights + i,
                "a VPL on a light after the VPLs on reflectors".into(),
            ));
        }
        // The emitter groups: runs of consecutive emitters that cover them
        // all, each at least one.
        if c.emitter_groups.is_empty() != c.emitters.is_empty() {
            return Err(v.bad(
                Sec::EmitterGroups,
                0,
                format!(
                    "{} groups for {} emitters (expected none exactly when there is no emitter)",
                    c.emitter_groups.len(),
                    c.emitters.len()
                ),
            ));
        }
        let mut prev: Option<u32> = None;
        for (i, &first) in c.emitter_groups.iter().enumerate() {
            let ok = match prev {
                None => first == 0,
                Some(p) => first > p && (first as usize) < c.emitters.len(),
            };
            if !ok {
                return Err(v.bad(
                    Sec::EmitterGroups,
                    i,
                    format!(
                        "first emitter {first} (expected {}, increasing, below the {} emitters)",
                        if i == 0 {
                            "0"
                        } else {
                            "above the previous group's"
                        },
                        c.emitters.len()
                    ),
                ));
            }
            prev = Some(first);
        }
        let n_vpls = c.vpls.len() as u64;
        for (i, node) in c.cut_aggregates.iter().enumerate() {
            // Its VPLs are `count` distinct ones from `first` on.
            let end = u64::from(node.first) + u64::from(node.count);
            if node.count < 2 || end > n_vpls {
                return Err(v.bad(
                    Sec::CutAggregates,
                    i,
                    format!(
                        "{} VPLs from VPL {}: fewer than 2, or past the {n_vpls} VPLs",
                        node.count, node.first
                    ),
                ));
            }
            let floats = node
                .pos
                .into_iter()
                .chain(node.flux_normal.into_iter().flatten());
            v.finite(Sec::CutAggregates, i, floats)?;
        }
        Ok(())
    }

    /// SSPs, the kd-tree, cell headers and their entries.
    fn cells(&self, c: &Baked) -> Result<(), CacheError> {
        let v = self;
        let n_tri = c.triangles.len();
        for (i, s) in c.ssps.iter().enumerate() {
            v.index(
                Sec::Ssps,
                i,
                "triangle index",
                s.triangle,
                Sec::Triangles,
                n_tri,
            )?;
            v.index(
                Sec::Ssps,
                i,
                "cell index",
                s.cell,
                Sec::Cells,
                c.cells.len(),
            )?;
            v.finite(Sec::Ssps, i, s.pos.into_iter().chain(s.normal))?;
        }
        for (i, k) in c.kd_nodes.iter().enumerate() {
            v.index(Sec::KdNodes, i, "ssp index", k.ssp, Sec::Ssps, c.ssps.len())?;
            if k.axis > 3 {
                return Err(v.bad(Sec::KdNodes, i, format!("axis {}, expected 0..=3", k.axis)));
            }
        }
        for (i, cell) in c.cells.iter().enumerate() {
            self.range(
                i,
                "cut range end",
                cell.cut_first,
                cell.n_cut,
                Sec::CellCuts,
                c.cell_cuts.len(),
            )?;
            self.range(
                i,
                "partial range end",
                cell.partial_first,
                cell.n_partial,
                Sec::CellPartials,
                c.cell_partials.len(),
            )?;
            self.range(
                i,
                "block range end",
                cell.block_first,
                partial_block_count(cell.n_partial),
                Sec::PartialBlocks,
                c.partial_blocks.len(),
            )?;
            self.range(
                i,
                "emitter range end",
                cell.emitter_first,
                cell.n_emitters,
                Sec::CellEmitters,
                c.cell_emitters.len(),
            )?;
            v.finite(
                Sec::Cells,
                i,
                [
                    cell.full_total,
                    cell.radius,
                    cell.clamp,
                    cell.light_clamp,
                    cell.cut_scale,
                ]
                .into_iter()
                .chain(cell.partial_cv),
            )?;
        }
        // The two largest arrays are checked first by a branch-free pass
        // (which vectorises); only a cache that fails it is walked entry by
        // entry below, for the first bad entry and its message.
        let n_nodes = (c.vpls.len() + c.cut_aggregates.len()) as u64;
        let cuts_bad = c.cell_cuts.iter().fold(false, |bad, e| {
            bad | (u64::from(e.node) >= n_nodes) | !e.cdf.is_finite()
        });
        let n_vpls = c.vpls.len() as u64;
        let geometry_bad = c
            .cell_partials
            .iter()
            .fold(false, |bad, e| bad | !geometry_ok(e.geometry_q));
        // A within-block weight of 0 would give its entry probability 0
        // (a branch-free pass first, as above).
        let within_bad = c
            .partial_within
            .iter()
            .fold(false, |bad, &q| bad | (q == 0));
        if let Some(i) = within_bad
            .then(|| c.partial_within.iter().position(|&q| q == 0))
            .flatten()
        {
            return Err(v.bad(
                Sec::PartialWithin,
                i,
                "within-block weight 0 (expected 1..=255)".into(),
            ));
        }
        let cuts = if cuts_bad { c.cell_cuts } else { &[] };
        for (i, e) in cuts.iter().enumerate() {
            v.index(
                Sec::CellCuts,
                i,
                "node index",
                e.node,
                Sec::CutAggregates,
                c.vpls.len() + c.cut_aggregates.len(),
            )?;
            v.finite(Sec::CellCuts, i, [e.cdf])?;
        }
        let partials = if geometry_bad { c.cell_partials } else { &[] };
        for (i, e) in partials.iter().enumerate() {
            if !geometry_ok(e.geometry_q) {
                return Err(v.bad(
                    Sec::CellPartials,
                    i,
                    format!(
                        "geometry {} is not finite and non-negative",
                        bf16_value(e.geometry_q)
                    ),
                ));
            }
        }
        v.partial_vpls(c, n_vpls)?;
        for (i, e) in c.cell_emitters.iter().enumerate() {
            v.index(
                Sec::CellEmitters,
                i,
                "emitter group index",
                e.group,
                Sec::EmitterGroups,
                c.emitter_groups.len(),
            )?;
            if e.whole > 1 {
                return Err(v.bad(
                    Sec::CellEmitters,
                    i,
                    format!("whole flag {}, expected 0 or 1", e.whole),
                ));
            }
            v.finite(Sec::CellEmitters, i, [e.cdf])?;
        }
        for (i, (f, cell)) in c.cell_far.iter().zip(c.cells).enumerate() {
            if u64::from(f.n_near) + u64::from(f.n_far) > u64::from(cell.n_cut) {
                return Err(v.bad(
                    Sec::CellFar,
                    i,
                    format!(
                        "{} near and {} far entries, but the cell's cut has {}",
                        f.n_near, f.n_far, cell.n_cut
                    ),
                ));
            }
            let bad = |x: f32| x.is_nan() || x < 0.0;
            if bad(f.far_clear) || bad(f.inner_clamp) || !f.inner_clamp.is_finite() {
                return Err(v.bad(
                    Sec::CellFar,
                    i,
                    format!(
                        "far_clear {} or inner_clamp {} (expected >= 0, the latter finite)",
                        f.far_clear, f.inner_clamp
                    ),
                ));
            }
            v.finite(Sec::CellFar, i, f.coef.iter().flatten().copied())?;
        }
        for (i, &x) in c.cell_seen.iter().enumerate() {
            if !(x.is_finite() && x >= 0.0) {
                return Err(v.bad(
                    Sec::CellSeen,
                    i,
                    format!("seen VPLs {x} (expected finite and >= 0)"),
                ));
            }
        }
        // Each cell's block CDF: strictly increasing from above 0 (so no
        // block has probability 0), exactly BLOCK_CDF_ONE at its last value
        // (the ranges were checked above).
        for cell in c.cells {
            let first = cell.block_first as usize;
            let n = partial_block_count(cell.n_partial) as usize;
            let Some(cdf) = c.partial_blocks.get(first..first + n) else {
                continue;
            };
            let mut prev = 0u32;
            for (k, &x) in cdf.iter().enumerate() {
                let last = k + 1 == n;
                if x <= prev || (last && x != BLOCK_CDF_ONE) {
                    return Err(v.bad(
                        Sec::PartialBlocks,
                        first + k,
                        format!(
                            "block CDF value {x} after {prev} (expected strictly increasing, \
                             exactly {BLOCK_CDF_ONE} at a cell's last block)"
                        ),
                    ));
                }
                prev = x;
            }
        }
        Ok(())
    }
}

/// Error builders bound to one file.
struct Validator<'a> {
    path: &'a Path,
}

impl Validator<'_> {
    /// `first + n <= limit` (in `u64`, so it cannot overflow) for cell `i`.
    fn range(
        &self,
        i: usize,
        field: &'static str,
        first: u32,
        n: u32,
        target: Sec,
        limit: usize,
    ) -> Result<(), CacheError> {
        let end = u64::from(first) + u64::from(n);
        if end <= limit as u64 {
            return Ok(());
        }
        Err(CacheError::IndexOutOfRange {
            path: self.path.to_path_buf(),
            section: Sec::Cells.name(),
            index: i as u64,
            field,
            value: end,
            target: target.name(),
            limit: limit as u64,
        })
    }

    fn counts(&self, a: Sec, a_count: usize, b: Sec, b_count: usize) -> Result<(), CacheError> {
        if a_count == b_count {
            return Ok(());
        }
        Err(CacheError::CountMismatch {
            path: self.path.to_path_buf(),
            a: a.name(),
            a_count: a_count as u64,
            b: b.name(),
            b_count: b_count as u64,
        })
    }

    fn index(
        &self,
        section: Sec,
        index: usize,
        field: &'static str,
        value: u32,
        target: Sec,
        limit: usize,
    ) -> Result<(), CacheError> {
        if (value as usize) < limit {
            return Ok(());
        }
        Err(CacheError::IndexOutOfRange {
            path: self.path.to_path_buf(),
            section: section.name(),
            index: index as u64,
            field,
            value: u64::from(value),
            target: target.name(),
            limit: limit as u64,
        })
    }

    fn finite(
        &self,
        section: Sec,
        index: usize,
        values: impl IntoIterator<Item = f32>,
    ) -> Result<(), CacheError> {
        match values.into_iter().find(|x| !x.is_finite()) {
            None => Ok(()),
            Some(x) => Err(self.bad(section, index, format!("non-finite value {x}"))),
        }
    }

    /// Every cell's partly visible VPL indices, decoded from their blocks'
    /// bases (after the cells' ranges are checked): below `n_vpls`, and a
    /// wide block's indices inside `partial_wide`. One pass over the
    /// entries, a block at a time.
    fn partial_vpls(&self, c: &Baked, n_vpls: u64) -> Result<(), CacheError> {
        for cell in c.cells {
            let first = cell.partial_first as usize;
            let n = cell.n_partial as usize;
            let b0 = cell.block_first as usize;
            for (b, start) in (first..first + n).step_by(PARTIAL_BLOCK).enumerate() {
                let len = PARTIAL_BLOCK.min(first + n - start);
                let bi = b0 + b;
                let base = c.partial_bases[bi];
                let entries = &c.cell_partials[start..start + len];
                if base & WIDE_BLOCK == 0 {
                    let most = entries.iter().map(|e| e.vpl_low).max().unwrap_or(0);
                    if u64::from(base) + u64::from(most) < n_vpls {
                        continue;
                    }
                    // A base below 2^31 plus a u16 fits a u32.
                    for (j, e) in entries.iter().enumerate() {
                        let vpl = base + u32::from(e.vpl_low);
                        self.index(
                            Sec::CellPartials,
                            start + j,
                            "vpl index",
                            vpl,
                            Sec::Vpls,
                            c.vpls.len(),
                        )?;
                    }
                    continue;
                }
                let at = (base & !WIDE_BLOCK) as usize;
                let Some(whole) = c.partial_wide.get(at..at + len) else {
                    return Err(self.bad(
                        Sec::PartialBases,
                        bi,
                        format!(
                            "wide block at {at} of {len} entries runs past partial_wide ({})",
                            c.partial_wide.len()
                        ),
                    ));
                };
                for (j, &vpl) in whole.iter().enumerate() {
                    self.index(
                        Sec::PartialWide,
                        at + j,
                        "vpl index",
                        vpl,
                        Sec::Vpls,
                        c.vpls.len(),
                    )?;
                }
            }
        }
        Ok(())
    }

    fn bad(&self, section: Sec, index: usize, detail: String) -> CacheError {
        CacheError::BadRecord {
            path: self.path.to_path_buf(),
            section: section.name(),
            index: index as u64,
            detail,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::geometry_ok;

    #[test]
    fn the_geometry_bit_test_is_the_float_test() {
        for q in 0..=u16::MAX {
            let g = f32::from_bits(u32::from(q) << 16);
            assert_eq!(
                geometry_ok(q),
                g.is_finite() && g >= 0.0,
                "bits {q:#06x}: {g}"
            );
        }
    }
}
