//! A cell's stored entries: the nodes of its cut with their importance
//! CDF, and its partly visible VPLs with their visible fractions, mean
//! geometry terms and their own importance CDF, and the cell's control
//! variate over them.

use super::cut::CutNode;
use super::{Partial, UNIFORM_SHARE};
use lls_core::light::VISIBILITY_SPREAD;
use lls_core::records::{CellInfo, CutEntry, PartialEntry, Vpl};
use lls_core::scene::luminance;

/// Builds a cell's entries from its cut `(node, E)` (in tree order) and its
/// (VPL-sorted) partly visible VPLs with their mean geometry terms `g`, and
/// fills `info`'s counts, `full_total` (the sum of the `E`) and
/// `partial_cv` (the sum over the partly visible VPLs of `flux g f`, `f`
/// the visible fraction: render's control variate); the ranges' first
/// indices are the caller's.
///
/// The cut's CDF is inclusive, over the weights `E_i + UNIFORM_SHARE *
/// mean(E)`; the partly visible VPLs', over `lum(flux) g sqrt(f (1 - f) +
/// VISIBILITY_SPREAD)` with the same uniform share (the spread of a VPL's
/// visibility over the cell, where shadow rays are worth spending); all
/// equal where the mean is 0, accumulated in f64, the last entry exactly 1.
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
    let weights = partial.iter().zip(geometry).map(|(e, &g)| {
        let f = e.visible;
        luminance(vpls[e.vpl as usize].flux) * g * (f * (1.0 - f) + VISIBILITY_SPREAD).sqrt()
    });
    let partial_cdf = cdf(weights);
    let mut cv = [0.0f64; 3];
    let partials = partial
        .iter()
        .zip(geometry)
        .zip(partial_cdf)
        .map(|((e, &g), cdf)| {
            let flux = vpls[e.vpl as usize].flux;
            for (c, f) in cv.iter_mut().zip(flux) {
                *c += f64::from(f) * f64::from(g) * f64::from(e.visible);
            }
            PartialEntry {
                vpl: e.vpl,
                visible: e.visible,
                geometry: g,
                cdf,
            }
        })
        .collect();
    info.n_cut = cut.len() as u32;
    info.n_partial = partial.len() as u32;
    info.full_total = total;
    info.partial_cv = cv.map(|c| c as f32);
    (entries, partials)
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
            assert_eq!((p.vpl, p.visible, p.geometry), (q.vpl, q.visible, 1.0));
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
        let s = VISIBILITY_SPREAD;
        let w = [
            2.0 * 1.0 * (0.25 + s).sqrt(),
            5.0 * 2.0 * s.sqrt(),
            7.0 * 0.5 * s.sqrt(),
        ];
        let floor = UNIFORM_SHARE * w.iter().sum::<f32>() / 3.0;
        let sum: f32 = w.iter().map(|x| x + floor).sum();
        assert!((p[0].cdf - (w[0] + floor) / sum).abs() < 1e-6, "{p:?}");
        assert!((p[1].cdf - (w[0] + w[1] + 2.0 * floor) / sum).abs() < 1e-6);
        assert_eq!(p[2].cdf, 1.0);
        // The control variate: sum of flux g f per channel.
        let cv = 2.0 * 1.0 * 0.5 + 0.0 + 7.0 * 0.5 * 1.0;
        assert_eq!(info.partial_cv, [cv; 3]);
        assert_eq!(p.iter().map(|e| e.geometry).collect::<Vec<_>>(), g.to_vec());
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
}
