//! Dilation: each cell's sets widened by its nearest compatible
//! neighbours', so that a sampling miss costs shadow rays rather than light.

use super::CellResult;
use super::Partial;
use crate::cells::CellSet;
use glam::Vec3;
use lls_core::cells::{CellRule, KdTree};
use lls_core::light::Coupling;
use lls_core::records::Vpl;
use rayon::prelude::*;

/// Neighbours whose sets widen each cell's (the dilation of
/// [`super::classify`]).
pub const NEIGHBOURS: usize = 6;

/// A cell's sets after [`dilate`].
#[derive(Clone, Debug, Default, PartialEq)]
pub(super) struct Widened {
    /// Fully visible VPLs with their expected contributions, by VPL index.
    pub full: Vec<(u32, f32)>,
    /// Partly visible VPLs with their visible fractions, by VPL index.
    pub partial: Vec<Partial>,
    /// Pairs demoted from fully to partly visible.
    pub demoted: u64,
    /// Pairs added (as partly visible) from invisible.
    pub added: u64,
}

/// Widens each cell's sets by its neighbours' (the nearest compatible SSPs
/// that have a set): a VPL a neighbour sees but this cell's samples did not
/// (though at least one faces it) becomes partly visible here (its light may
/// reach part of this cell that no sample fell in), and a fully visible VPL
/// that is partly visible from a neighbour becomes partly visible (a shadow
/// edge may cross this cell). Both turn a sampling miss into shadow rays
/// instead of missing light or a leak. Reads only the first-pass sets, so
/// the result does not depend on order.
pub(super) fn dilate(results: &[CellResult], cells: &CellSet, vpls: &[Vpl]) -> Vec<Widened> {
    let tree = KdTree::new(&cells.kd_nodes, &cells.ssps);
    (0..results.len())
        .into_par_iter()
        .map(|c| widen(results, cells, vpls, &tree, c))
        .collect()
}

/// Cell `c`'s sets, widened by its neighbours'.
fn widen(
    results: &[CellResult],
    cells: &CellSet,
    vpls: &[Vpl],
    tree: &KdTree,
    c: usize,
) -> Widened {
    let r = &results[c];
    if r.info.n_samples == 0 {
        return Widened::default();
    }
    let s = &cells.ssps[c];
    let mut near = Vec::new();
    let rule = CellRule {
        max_dist: 2.0 * r.info.radius.max(cells.rule.max_dist * 0.25),
        ..cells.rule
    };
    tree.k_nearest_compatible(
        Vec3::from(s.pos),
        Vec3::from(s.normal),
        &rule,
        NEIGHBOURS + 1,
        &mut near,
    );
    let mut seen: Vec<u32> = Vec::new(); // VPLs some neighbour sees
    let mut shadowed: Vec<u32> = Vec::new(); // partly visible from some neighbour
    for &(_, i) in &near {
        let o = &results[i as usize];
        if i as usize == c || o.info.n_samples == 0 {
            continue;
        }
        seen.extend(o.full_set.iter().map(|f| f.0));
        seen.extend(o.partial_set.iter().map(|e| e.vpl));
        shadowed.extend(o.partial_set.iter().map(|e| e.vpl));
    }
    seen.sort_unstable();
    seen.dedup();
    shadowed.sort_unstable();
    shadowed.dedup();
    let mut out = Widened {
        full: Vec::with_capacity(r.full_set.len()),
        partial: r.partial_set.clone(),
        demoted: 0,
        added: 0,
    };
    for &f in &r.full_set {
        if shadowed.binary_search(&f.0).is_ok() {
            out.partial.push(Partial {
                vpl: f.0,
                visible: 1.0,
            });
            out.demoted += 1;
        } else {
            out.full.push(f);
        }
    }
    for &v in &seen {
        let known = r.full_set.binary_search_by_key(&v, |x| x.0).is_ok()
            || r.partial_set.binary_search_by_key(&v, |e| e.vpl).is_ok();
        if !known && faces_cell(cells, c, vpls.get(v as usize)) {
            out.partial.push(Partial {
                vpl: v,
                visible: 0.0,
            });
            out.added += 1;
        }
    }
    out.partial.sort_unstable_by_key(|e| e.vpl);
    out
}

/// Does `vpl` face one of cell `c`'s sample points (the SSP included), and
/// that point it? (A VPL that faces none cannot light the cell wherever its
/// samples fell.)
fn faces_cell(cells: &CellSet, c: usize, vpl: Option<&Vpl>) -> bool {
    let Some(vpl) = vpl else {
        return false;
    };
    let (pv, nv) = (Vec3::from(vpl.pos), Vec3::from(vpl.normal));
    let lo = cells.offsets[c] as usize;
    let hi = cells.offsets[c + 1] as usize;
    std::iter::once(&cells.ssp_points[c])
        .chain(&cells.samples[lo..hi])
        .any(|x| Coupling::new(x.point.p, x.normal, pv, nv).facing())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cells::SidePoint;
    use crate::lightsets::testing::side_point;
    use lls_core::cells::build_kdtree;
    use lls_core::records::{CellInfo, Ssp};

    /// A point on the plane z = 0, seen from above.
    fn point(x: f32) -> SidePoint {
        side_point(Vec3::new(x, 0.0, 0.0), Vec3::Z)
    }

    /// Cells on the plane z = 0: one per `(ssp x, sample xs)`.
    fn cell_set(cells: &[(f32, &[f32])]) -> CellSet {
        let ssps: Vec<Ssp> = (0..cells.len() as u32)
            .map(|i| Ssp {
                pos: [cells[i as usize].0, 0.0, 0.0],
                normal: [0.0, 0.0, 1.0],
                triangle: 0,
                cell: i,
            })
            .collect();
        let mut offsets = vec![0];
        let mut samples = Vec::new();
        for &(_, xs) in cells {
            samples.extend(xs.iter().map(|&x| point(x)));
            offsets.push(samples.len() as u32);
        }
        CellSet {
            kd_nodes: build_kdtree(&ssps),
            ssp_points: cells.iter().map(|c| point(c.0)).collect(),
            ssps,
            rule: CellRule {
                normal_cos: 0.8,
                plane_slope: 0.5,
                max_dist: 1.0,
            },
            offsets,
            samples,
            unassigned: 0,
            coverage_cells: 0,
            lines: 0,
        }
    }

    fn result(n_samples: u32, radius: f32, full: &[u32], partial: &[(u32, f32)]) -> CellResult {
        CellResult {
            info: CellInfo {
                n_samples,
                radius,
                ..CellInfo::default()
            },
            full_set: full.iter().map(|&v| (v, 0.5 + v as f32)).collect(),
            partial_set: partial
                .iter()
                .map(|&(vpl, visible)| Partial { vpl, visible })
                .collect(),
            ..CellResult::default()
        }
    }

    fn vpl(pos: [f32; 3], normal: [f32; 3]) -> Vpl {
        Vpl {
            pos,
            normal,
            flux: [1.0; 3],
            ..Vpl::default()
        }
    }

    fn entries(v: &[(u32, f32)]) -> Vec<Partial> {
        v.iter()
            .map(|&(vpl, visible)| Partial { vpl, visible })
            .collect()
    }

    #[test]
    fn neighbours_demote_and_add_and_a_lone_cell_keeps_its_sets() {
        let down = [0.0, 0.0, -1.0];
        let vpls = [
            vpl([0.0, 0.0, 1.0], down),            // 0
            vpl([0.0, 0.0, 1.0], down),            // 1
            vpl([0.0, 0.0, 1.0], down),            // 2
            vpl([0.0, 0.0, 1.0], down),            // 3
            vpl([0.0, 0.0, 1.0], down),            // 4
            vpl([0.0, 0.0, 1.0], down),            // 5
            vpl([0.0, 0.0, 1.0], down),            // 6
            vpl([0.0, 0.0, 1.0], down),            // 7: faces cell 0
            vpl([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]), // 8: faces away from the plane
            // 9: lights -x, so only points left of x = -0.05: cell 0's
            // sample at -0.1, not its SSP.
            vpl([-0.05, 0.0, 0.5], [-1.0, 0.0, 0.0]),
            // 10: lights -x from x = -0.5: no point of cell 0.
            vpl([-0.5, 0.0, 0.5], [-1.0, 0.0, 0.0]),
        ];
        // Cells 0 and 1 are neighbours; cell 2 is far from both; cell 3 has
        // no set (and lends none).
        let cells = cell_set(&[(0.0, &[-0.1]), (0.3, &[]), (10.0, &[10.1]), (0.2, &[])]);
        let results = [
            result(2, 0.1, &[5, 6], &[(3, 0.5)]),
            result(1, 0.0, &[7, 8, 9, 10], &[(5, 0.25)]),
            result(2, 0.1, &[1], &[(2, 0.5)]),
            CellResult {
                full_set: vec![(4, 1.0)],
                ..CellResult::default()
            },
        ];
        let w = dilate(&results, &cells, &vpls);
        assert_eq!(w.len(), 4);
        // Cell 0: 5 (partly visible from cell 1) demoted; 7 and 9 added, 8
        // and 10 not (they face none of its points); 4 not (cell 3 has no
        // set).
        assert_eq!(w[0].full, [(6, 6.5)]);
        assert_eq!(
            w[0].partial,
            entries(&[(3, 0.5), (5, 1.0), (7, 0.0), (9, 0.0)])
        );
        assert_eq!((w[0].demoted, w[0].added), (1, 2));
        // Cell 1: nothing of its full set is partly visible from cell 0;
        // cell 0's 3 and 6 added, its 5 already known.
        assert_eq!(w[1].full, results[1].full_set);
        assert_eq!(w[1].partial, entries(&[(3, 0.0), (5, 0.25), (6, 0.0)]));
        assert_eq!((w[1].demoted, w[1].added), (0, 2));
        // Cell 2 has no neighbour: unchanged.
        assert_eq!(w[2].full, results[2].full_set);
        assert_eq!(w[2].partial, results[2].partial_set);
        assert_eq!((w[2].demoted, w[2].added), (0, 0));
        // A cell without a set stays without one.
        assert_eq!(w[3], Widened::default());
    }
}
