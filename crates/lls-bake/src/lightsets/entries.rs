//! A cell's stored entries: the nodes of its cut with their importance
//! CDF, and its partly visible VPLs with their (quantised) visible
//! fractions and mean geometry terms, and the cell's control variate over
//! them.

use super::cut::CutNode;
use super::{Partial, UNIFORM_SHARE};
use lls_core::records::{
    CellEmitter, CellInfo, CutEntry, Emitter, PartialEntry, VPL_ON_LIGHT, Vpl,
};
use lls_core::scene::{emitter_of_triangle, group_of, luminance};
use std::collections::BTreeMap;

/// Builds a cell's entries from its cut `(node, E)` (in tree order) and its
/// (VPL-sorted) partly visible VPLs with their mean geometry terms `g`, and
/// fills `info`'s counts, `full_total` (the sum of the `E`) and
/// `partial_cv` (the sum over the partly visible VPLs of `flux g f`, `f`
/// the visible fraction, both as stored, quantised: render's control
/// variate); the ranges' first indices are the caller's.
///
/// The cut's CDF is inclusive, over the weights `E_i + UNIFORM_SHARE *
/// mean(E)`, all equal where the mean is 0, accumulated in f64, the last
/// entry exactly 1. The partly visible VPLs' importance weights are
/// render's to compute from the entries ([`PartialEntry::weight`]).
pub(super) fn cell_entries(
    cut: &[CutNode],
    partial: &[Partial],
    geometry: &[f32],
    vpls: &[Vpl],
    info: &mut CellInfo,
) -> (Vec<CutEntry>, Vec<PartialEntry>) {
    let total: f32 = cut.iter().map(|f| f.expected).sum();
    let cut_cdf = cdf(cut.iter().map(|c| c.expected));
    let entries = cut
        .iter()
        .zip(cut_cdf)
        .map(|(c, cdf)| CutEntry { node: c.node, cdf })
        .collect();
    let mut cv = [0.0f64; 3];
    let partials = partial
        .iter()
        .zip(geometry)
        .map(|(e, &g)| {
            let entry = PartialEntry::new(e.vpl, e.visible, g);
            let flux = vpls[e.vpl as usize].flux;
            for (c, f) in cv.iter_mut().zip(flux) {
                *c += f64::from(f) * f64::from(entry.geometry()) * f64::from(entry.visible());
            }
            entry
        })
        .collect();
    info.n_cut = cut.len() as u32;
    info.n_partial = partial.len() as u32;
    info.full_total = total;
    info.partial_cv = cv.map(|c| c as f32);
    (entries, partials)
}

/// Where the VPLs on lights sit: for direct light by emitter sampling, the
/// emitter group of each of them and how many each group has.
pub(super) struct EmitterMap {
    /// Per VPL on a light (they come first), the index of its emitter's
    /// group, or `u32::MAX` where its triangle is not an emitter (never, in
    /// a bake).
    group_of: Vec<u32>,
    /// Per group, its number of VPLs.
    count: Vec<u32>,
}

/// Weight of a VPL on a light in its cell's emitter table where the cell's
/// samples see none of it but a neighbour's do (added by dilation, visible
/// fraction 0): as if a tenth of the samples saw it, so that the emitter is
/// drawn often enough for where the cell does see it.
const DILATED_VISIBILITY: f32 = 0.1;

impl EmitterMap {
    /// The map of `vpls` over `emitters` (sorted by triangle, as
    /// `Scene::emitters` makes them) and their `groups` (the first emitter
    /// of each, `lls_core::scene::emitter_groups`).
    pub(super) fn new(vpls: &[Vpl], emitters: &[Emitter], groups: &[u32]) -> EmitterMap {
        let mut count = vec![0u32; groups.len()];
        let group_of = vpls
            .iter()
            .take_while(|v| v.kind == VPL_ON_LIGHT)
            .map(|v| match emitter_of_triangle(emitters, v.triangle) {
                Some(i) => {
                    let g = group_of(groups, i);
                    count[g] += 1;
                    g as u32
                }
                None => u32::MAX,
            })
            .collect();
        EmitterMap { group_of, count }
    }

    /// A cell's emitter entries from its fully visible VPLs on lights `full`
    /// `(vpl, E)` and its partly visible ones `partial` with their mean
    /// geometry terms `g`: per emitter group one entry, weighted by the sum of its
    /// VPLs' expected contributions (`E`, or `lum(flux) g f` with `f` the
    /// visible fraction, at least [`DILATED_VISIBILITY`]), `whole` where
    /// every VPL on it is fully visible, with the inclusive CDF of
    /// [`cdf`]; sorted by group.
    pub(super) fn cell_emitters(
        &self,
        full: &[(u32, f32)],
        partial: &[Partial],
        geometry: &[f32],
        vpls: &[Vpl],
    ) -> Vec<CellEmitter> {
        // group -> (weight, fully visible VPLs, any partly visible)
        let mut seen: BTreeMap<u32, (f64, u32, bool)> = BTreeMap::new();
        let of = |vpl: u32| self.group_of.get(vpl as usize).copied();
        for &(vpl, e) in full {
            if let Some(k) = of(vpl).filter(|&k| k != u32::MAX) {
                let s = seen.entry(k).or_default();
                s.0 += f64::from(e);
                s.1 += 1;
            }
        }
        for (p, &g) in partial.iter().zip(geometry) {
            if let Some(k) = of(p.vpl).filter(|&k| k != u32::MAX) {
                let w =
                    luminance(vpls[p.vpl as usize].flux) * g * p.visible.max(DILATED_VISIBILITY);
                let s = seen.entry(k).or_default();
                s.0 += f64::from(w);
                s.2 = true;
            }
        }
        let table = cdf(seen.values().map(|s| s.0 as f32));
        seen.iter()
            .zip(table)
            .map(|((&k, s), cdf)| CellEmitter {
                group: k,
                whole: u32::from(!s.2 && s.1 == self.count[k as usize]),
                cdf,
            })
            .collect()
    }
}

/// The inclusive CDF over `w_i + UNIFORM_SHARE * mean(w)` (over equal
/// weights where the mean is 0), accumulated in f64, exactly 1 at the end.
fn cdf(w: impl Iterator<Item = f32> + Clone) -> Vec<f32> {
    let n = w.clone().count();
    let total: f64 = w.clone().map(f64::from).sum();
    let mean = if n == 0 { 0.0 } else { total / n as f64 };
    let floor = if mean > 0.0 {
        f64::from(UNIFORM_SHARE) * mean
    } else {
        1.0
    };
    let wsum: f64 = w.clone().map(|x| f64::from(x) + floor).sum();
    let mut acc = 0.0f64;
    w.enumerate()
        .map(|(i, x)| {
            acc += f64::from(x) + floor;
            if i + 1 == n {
                1.0
            } else {
                (acc / wsum).min(1.0) as f32
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lightsets::testing::rng;

    /// Ten VPLs, VPL `i` of flux `i + 1` in every channel.
    fn vpls() -> Vec<Vpl> {
        (0..10)
            .map(|i| Vpl {
                flux: [(i + 1) as f32; 3],
                ..Vpl::default()
            })
            .collect()
    }

    fn partial(vpl: u32, visible: f32) -> Partial {
        Partial { vpl, visible }
    }

    fn entries(full: &[(u32, f32)], partial: &[Partial]) -> (Vec<CutEntry>, CellInfo) {
        let g = vec![1.0; partial.len()];
        let (e, p, info) = entries_with(full, partial, &g);
        assert_eq!(p.len(), partial.len());
        for (p, q) in p.iter().zip(partial) {
            assert_eq!((p.vpl, p.geometry()), (q.vpl, 1.0));
            assert!((p.visible() - q.visible).abs() <= 0.5 / 65535.0);
        }
        (e, info)
    }

    fn entries_with(
        full: &[(u32, f32)],
        partial: &[Partial],
        geometry: &[f32],
    ) -> (Vec<CutEntry>, Vec<PartialEntry>, CellInfo) {
        let mut info = CellInfo {
            cut_first: 7,
            n_samples: 25,
            radius: 0.5,
            ..CellInfo::default()
        };
        let cut: Vec<CutNode> = full
            .iter()
            .map(|&(node, expected)| CutNode { node, expected })
            .collect();
        let (e, p) = cell_entries(&cut, partial, geometry, &vpls(), &mut info);
        (e, p, info)
    }

    #[test]
    fn partly_visible_vpls_are_drawn_by_flux_geometry_and_visibility_spread() {
        // VPL 1 (flux 2) half visible, VPL 4 (flux 5) never seen, VPL 6
        // (flux 7) always seen, geometry 1, 2, 0.5.
        let partial = [partial(1, 0.5), partial(4, 0.0), partial(6, 1.0)];
        let g = [1.0, 2.0, 0.5];
        let (_, p, info) = entries_with(&[], &partial, &g);
        let s = lls_core::light::VISIBILITY_SPREAD;
        let w = [
            2.0 * 1.0 * (0.25 + s).sqrt(),
            5.0 * 2.0 * s.sqrt(),
            7.0 * 0.5 * s.sqrt(),
        ];
        let floor = UNIFORM_SHARE * w.iter().sum::<f32>() / 3.0;
        let mut weights = Vec::new();
        let lum = lls_core::light::vpl_luminances(&vpls());
        lls_core::light::partial_weights(&p, &lum, None, &mut weights);
        for (got, want) in weights.iter().zip(w) {
            assert!((got - (want + floor)).abs() < 1e-5, "{weights:?}");
        }
        // The control variate: sum of flux g f per channel, f as stored
        // (0.5 is 32768 / 65535).
        let cv = 2.0 * 1.0 * (32768.0 / 65535.0) + 0.0 + 7.0 * 0.5 * 1.0;
        assert!(
            (info.partial_cv[0] - cv).abs() < 1e-6,
            "{:?}",
            info.partial_cv
        );
        assert_eq!(
            p.iter().map(|e| e.geometry()).collect::<Vec<_>>(),
            g.to_vec()
        );
    }

    #[test]
    fn the_control_variate_sums_the_stored_quantised_values() {
        // Values that do not survive quantisation: the total is that of
        // what render reads, not of the unrounded ones.
        let partial = [partial(2, 1.0 / 3.0), partial(3, 0.123_456_7)];
        let g = [0.1, 1.234_567];
        let (_, p, info) = entries_with(&[], &partial, &g);
        let want: f64 = p
            .iter()
            .map(|e| {
                f64::from((e.vpl + 1) as f32) * f64::from(e.geometry()) * f64::from(e.visible())
            })
            .sum();
        assert_eq!(info.partial_cv, [want as f32; 3]);
        assert_ne!(p[1].geometry(), g[1]);
    }

    #[test]
    fn the_cdf_has_the_uniform_share_and_ends_at_one() {
        // E = 0, 1, 3: mean 4/3, each weight E_i + mean / 100.
        let full = [(2, 0.0), (5, 1.0), (9, 3.0)];
        let partial = [partial(1, 0.5), partial(4, 0.0)];
        let (e, info) = entries(&full, &partial);
        let floor = 0.01 * (4.0 / 3.0);
        let w = [floor, 1.0 + floor, 3.0 + floor];
        let sum: f64 = w.iter().sum();
        assert_eq!(e.len(), 3);
        assert_eq!(e.iter().map(|x| x.node).collect::<Vec<_>>(), [2, 5, 9]);
        assert!((f64::from(e[0].cdf) - w[0] / sum).abs() < 1e-6, "{e:?}");
        assert!(
            (f64::from(e[1].cdf) - (w[0] + w[1]) / sum).abs() < 1e-6,
            "{e:?}"
        );
        assert_eq!(e[2].cdf, 1.0);
        assert_eq!((info.n_cut, info.n_partial, info.full_total), (3, 2, 4.0));
        // The rest of the header is left alone.
        assert_eq!((info.cut_first, info.n_samples, info.radius), (7, 25, 0.5));
    }

    #[test]
    fn without_expected_light_the_cdf_is_uniform() {
        let (e, info) = entries(&[(0, 0.0), (1, 0.0), (2, 0.0), (3, 0.0)], &[]);
        let cdf: Vec<f32> = e.iter().map(|x| x.cdf).collect();
        assert_eq!(cdf, [0.25, 0.5, 0.75, 1.0]);
        assert_eq!((info.n_cut, info.n_partial, info.full_total), (4, 0, 0.0));
        let (e, info) = entries(&[], &[partial(3, 1.0)]);
        assert!(e.is_empty());
        assert_eq!((info.n_cut, info.n_partial, info.full_total), (0, 1, 0.0));
    }

    #[test]
    fn random_cdfs_rise_to_exactly_one_and_keep_every_vpl_drawable() {
        let mut r = rng(4);
        for case in 0..500 {
            let n = 1 + (r.next_u64() % 300) as usize;
            // Contributions over many magnitudes, some zero.
            let full: Vec<(u32, f32)> = (0..n as u32)
                .map(|i| {
                    let e = if r.next_f32() < 0.2 {
                        0.0
                    } else {
                        r.next_f32() * 10f32.powi((r.next_u64() % 12) as i32 - 6)
                    };
                    (3 * i, e)
                })
                .collect();
            let (e, info) = entries(&full, &[]);
            assert_eq!(e.len(), n);
            assert_eq!(e[n - 1].cdf, 1.0, "case {case}");
            let total: f32 = full.iter().map(|f| f.1).sum();
            assert_eq!(info.full_total, total);
            let floor = if total > 0.0 {
                0.01 * f64::from(total) / n as f64
            } else {
                1.0
            };
            let wsum: f64 = full.iter().map(|f| f64::from(f.1) + floor).sum();
            let mut prev = 0.0f32;
            for (x, f) in e.iter().zip(&full) {
                assert_eq!(x.node, f.0);
                // Non-decreasing, and each VPL keeps at least (nearly) its
                // uniform share of the probability.
                assert!(x.cdf >= prev, "case {case}: {} after {prev}", x.cdf);
                let p = f64::from(x.cdf) - f64::from(prev);
                assert!(p >= floor / wsum * 0.99 - 1e-6, "case {case}: step {p}");
                prev = x.cdf;
            }
        }
    }

    #[test]
    fn emitter_entries_group_a_cells_vpls_on_lights_by_emitter() {
        // Emitters on triangles 3, 5 and 9; VPLs 0-2 on 3, 3-4 on 9, 5 on
        // 5, then two on reflectors.
        let emitters: Vec<Emitter> = [3u32, 5, 9]
            .iter()
            .map(|&triangle| Emitter {
                triangle,
                ..Emitter::default()
            })
            .collect();
        let on = |triangle| Vpl {
            flux: [1.0; 3],
            kind: VPL_ON_LIGHT,
            triangle,
            ..Vpl::default()
        };
        let mut vpls = vec![on(3), on(3), on(3), on(9), on(9), on(5)];
        vpls.extend((0..2).map(|_| Vpl {
            flux: [1.0; 3],
            kind: lls_core::records::VPL_ON_REFLECTOR,
            triangle: 3,
            ..Vpl::default()
        }));
        let map = EmitterMap::new(&vpls, &emitters, &[0, 1, 2]);
        assert_eq!(map.count, [3, 1, 2]);
        // Emitter 0 (triangle 3) seen whole, emitter 2 (triangle 9) in part,
        // emitter 1 not at all.
        let full = [(0, 1.0), (1, 2.0), (2, 3.0), (3, 4.0)];
        let part = [partial(4, 0.5), partial(5, 0.0)];
        let e = map.cell_emitters(&full, &part[..1], &[2.0], &vpls);
        assert_eq!(e.iter().map(|e| e.group).collect::<Vec<_>>(), [0, 2]);
        assert_eq!(e.iter().map(|e| e.whole).collect::<Vec<_>>(), [1, 0]);
        // Weights 6 and 4 + 1 * 2 * 0.5 = 5, plus 1 % of their mean.
        let floor = 0.01 * 5.5;
        let want = (6.0 + floor) / (11.0 + 2.0 * floor);
        assert!((e[0].cdf - want).abs() < 1e-6, "{e:?}");
        assert_eq!(e[1].cdf, 1.0);
        // A VPL added by dilation (visible 0) still gives its emitter weight.
        let e = map.cell_emitters(&[], &part[1..], &[1.0], &vpls);
        assert_eq!(e.len(), 1);
        assert_eq!((e[0].group, e[0].whole, e[0].cdf), (1, 0, 1.0));
        // Nothing seen, no entries.
        assert!(map.cell_emitters(&[], &[], &[], &vpls).is_empty());
        // Emitters 1 and 2 in one group: its VPLs counted together, and
        // whole only where all three of them are fully visible.
        let map = EmitterMap::new(&vpls, &emitters, &[0, 1]);
        assert_eq!(map.count, [3, 3]);
        let e = map.cell_emitters(&full, &part[..1], &[2.0], &vpls);
        assert_eq!(
            e.iter().map(|e| (e.group, e.whole)).collect::<Vec<_>>(),
            [(0, 1), (1, 0)]
        );
        let all = [(0, 1.0), (1, 1.0), (2, 1.0), (3, 1.0), (4, 1.0), (5, 1.0)];
        let e = map.cell_emitters(&all, &[], &[], &vpls);
        assert_eq!(
            e.iter().map(|e| (e.group, e.whole)).collect::<Vec<_>>(),
            [(0, 1), (1, 1)]
        );
    }
}
