//! A cell's far field ([`CellFar`]): which of its cut's nodes render may
//! sum as one expansion ([`lls_core::far`]) at the points on the cell's
//! plane, the expansion itself, and its check against the exact terms at
//! the cell's points.
//!
//! For a point `x` on the plane of the SSP (`c`, normal `ns`) within the
//! cell's reach `R`, with normal `ns`, a node at `p` (`w0 = p - c`, `d0 =
//! |w0|`) with normal sums `M` has `ns . w = ns . w0` (the plane's offset
//! is constant) and `-M . w = -M . w0 + M . (x - c)`, which moves by at
//! most `|M_t| R` (`M_t` the part of `M` along the plane). So a node with
//! `ns . w0 >= 0`, `-M . w0 >= |M_t| R` in every channel and `d0 - R` at
//! least the clamp distance lights every such point through the smooth,
//! unclamped term: it is *far* if also `d0 >= 2 R` and `(R / d0)^3` times
//! its share of the cell's expected light is small (the expansion's error
//! falls as `(R / d0)^3`). A node with `ns . w0 < 0`, or `-M . w0 <= -|M_t|
//! R` in every channel, lights none of them; nor, within [`NEGLIGIBLE`],
//! does one that both the plane and its VPLs see edge-on (VPLs on the
//! cell's own wall). The rest (near the cell, or grazing its plane) are
//! summed term by term. The margins cover the plane's tolerance at render
//! ([`lls_core::far::PLANE_COS`], [`lls_core::far::PLANE_TOL`]).
//!
//! A node of VPLs on reflectors *within* the clamp of every such point
//! (`d0 + R` at most the clamp `c`) lights them through `(n.w) (-M.w) / (q
//! c^2)`, as smooth: it joins the expansion too (with `1 / c^2` folded in,
//! so render uses the field only at that very clamp, `inner_clamp`).
//!
//! The expansion is then evaluated against the far nodes' exact terms at
//! the cell's points on its plane (its samples and the ring at its reach);
//! where it misses by more than [`CUT_ERROR_SHARE`] of the cut's own bound
//! (relative to a point's whole cut sum), the bound on the far nodes' error
//! measure tightens ([`FIRST_TAU`]).

use super::cut::CutNode;
use crate::cells::SidePoint;
use glam::Vec3;
use lls_core::far::{FarSum, PLANE_COS, PLANE_TOL};
use lls_core::light::light_node;
use lls_core::records::{CellFar, CutAggregate, LightNode, Vpl};

/// A node whose term at the points on a cell's plane is at most this
/// share of its term facing them is taken as lighting none of them.
const NEGLIGIBLE: f32 = 1e-5;

/// Far nodes are at least this many reaches from the SSP.
const MIN_K: f32 = 2.0;

/// The first bound tried on the far nodes' summed error measure, each
/// node's `(R / d0)^3` times its share of the cell's expected contributions
/// (the truncation error of a second-order expansion grows as the cube of
/// the distance ratio): the nodes of least measure are taken first. Each
/// failed check divides it by [`TAU_STEP`], at most [`TAU_TRIES`] times,
/// after which the cell has no far field.
const FIRST_TAU: f32 = 2e-3;

/// See [`FIRST_TAU`].
const TAU_STEP: f32 = 4.0;

/// See [`FIRST_TAU`].
const TAU_TRIES: usize = 4;

/// The expansion's largest error at a checked point, relative to the
/// point's whole cut sum, as a share of the cut's own error bound
/// (`--cut-error`; 0.5 % at its default of 3 %, and no far field where the
/// cut is exact, `--cut-error 0`). Measured on the Cornell box at 640x480
/// (BENCHMARKS.md): the far field moves the frame by a block rel_rmse of
/// about 5e-5.
pub(super) const CUT_ERROR_SHARE: f64 = 1.0 / 6.0;

/// [`CUT_ERROR_SHARE`] of the default cut error, for the tests.
#[cfg(test)]
const FAR_ERROR: f64 = 5e-3;

/// What a node is to the points on a cell's plane.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Near,
    Far,
    Dark,
}

/// The clamped term of `node` at `(x, n)` per channel, in `f64`.
fn term(node: &LightNode, x: Vec3, n: Vec3, dmin2: f64) -> [f64; 3] {
    let w = (Vec3::from(node.pos) - x).as_dvec3();
    let q = w.length_squared();
    let cx = n.as_dvec3().dot(w);
    if !(cx > 0.0 && q > 0.0) {
        return [0.0; 3];
    }
    let den = q * q.max(dmin2);
    node.flux_normal.map(|m| {
        let cv = -Vec3::from(m).as_dvec3().dot(w);
        if cv > 0.0 { cx * cv / den } else { 0.0 }
    })
}

/// A cell's far field and the order of its cut: the indices into `cut`
/// near first, then far, then dark (`order`), and the record.
pub(super) struct Far {
    pub order: Vec<usize>,
    pub record: CellFar,
}

/// The far field of the cell whose SSP is `ssp` (reach `reach`) and whose
/// cut is `cut` (node numbers as [`light_node`] takes them with
/// `aggregates`; VPLs `0..lights` on lights), for the reflectors' clamp
/// distance `clamp` (render's at its default scale), checked at `pts` to
/// within `error` of each point's whole cut sum (none where `error` is 0).
#[allow(
    clippy::too_many_arguments,
    reason = "one cell's cut, its nodes' arrays, its geometry and the clamp"
)]
pub(super) fn far_field(
    cut: &[CutNode],
    vpls: &[Vpl],
    aggregates: &[CutAggregate],
    ssp: &SidePoint,
    reach: f32,
    clamp: f32,
    lights: u32,
    pts: &[SidePoint],
    error: f64,
) -> Far {
    let all = || Far {
        order: (0..cut.len()).collect(),
        record: CellFar {
            n_near: cut.len() as u32,
            ..CellFar::default()
        },
    };
    let nodes: Vec<LightNode> = cut
        .iter()
        .map(|c| light_node(c.node, vpls, aggregates).unwrap_or_default())
        .collect();
    let c0 = ssp.point.p;
    let ns = ssp.normal;
    let r = reach;
    if !(r > 0.0 && r.is_finite() && clamp.is_finite() && error > 0.0) || nodes.is_empty() {
        return all();
    }
    // The render's tolerance on a point's plane, as margins: its normal
    // may turn by up to `tilt` and it may sit `slab` off the plane.
    let tilt = (2.0 * (1.0 - PLANE_COS)).sqrt();
    let slab = PLANE_TOL * r;
    let total: f32 = cut.iter().map(|c| c.expected.max(0.0)).sum();
    // Per node: what it can be, its distance, and the far candidates' error
    // measure `(R / d0)^3` times their share.
    let base: Vec<(Kind, f32, f32)> = nodes
        .iter()
        .zip(cut)
        .map(|(node, cn)| {
            let w0 = Vec3::from(node.pos) - c0;
            let d0 = w0.length();
            if !(d0 > r * (1.0 + PLANE_TOL)) {
                return (Kind::Near, d0, 0.0);
            }
            // The receiver's cosine: `ns . w0`, moved by the tilt (over
            // `d0 + r`) and the slab.
            let rx = ns.dot(w0);
            let mx = tilt * (d0 + r) + slab;
            // The VPL side, per channel: `-M . w0` against what a
            // point's offset along the plane (and off it) can move.
            let sides = node.flux_normal.map(|m| {
                let m = Vec3::from(m);
                let mn = m.dot(ns);
                let mt = (m - ns * mn).length();
                let swing = (mt * r + mn.abs() * slab) * (1.0 + 1e-3) + 1e-6 * m.length() * d0;
                (-m.dot(w0), swing, m == Vec3::ZERO)
            });
            // A node in (or at a grazing angle to) the cell's plane whose
            // VPLs also see the plane edge-on (the cell's own wall): both
            // cosines within their margins, so its term at any point on
            // the plane is below NEGLIGIBLE of what it would be facing.
            let lo = d0 - r;
            let edge_on = node
                .flux_normal
                .iter()
                .zip(&sides)
                .all(|(m, &(v, s, zero))| {
                    let bound = (rx + mx).max(0.0) * (v + s).max(0.0) / (lo * lo * lo * lo);
                    zero || bound <= NEGLIGIBLE * Vec3::from(*m).length() / ((d0 + r) * (d0 + r))
                });
            if rx < -mx || sides.iter().all(|&(v, s, zero)| zero || v < -s) || edge_on {
                return (Kind::Dark, d0, 0.0);
            }
            let lit = rx >= mx && sides.iter().all(|&(v, s, zero)| zero || v >= s);
            let ratio = r / d0;
            let share = if total > 0.0 {
                cn.expected.max(0.0) / total
            } else {
                1.0
            };
            // Beyond the clamp from every point, or (a node of VPLs on
            // reflectors, which share the reflectors' clamp) within it.
            let outside = d0 - r >= clamp;
            let inside = d0 + r <= clamp * (1.0 - 1e-6) && node.first >= lights;
            if lit && d0 >= MIN_K * r && (outside || inside) {
                (Kind::Far, d0, ratio * ratio * ratio * share)
            } else {
                (Kind::Near, d0, 0.0)
            }
        })
        .collect();
    // The candidates by their error measure (then index): a bound `tau`
    // takes the longest prefix whose measures sum to at most it.
    let mut by_error: Vec<usize> = (0..nodes.len())
        .filter(|&i| base[i].0 == Kind::Far)
        .collect();
    by_error.sort_by(|&a, &b| base[a].2.total_cmp(&base[b].2).then(a.cmp(&b)));
    let kinds = |tau: f32| -> Vec<(Kind, f32)> {
        let mut out: Vec<(Kind, f32)> = base
            .iter()
            .map(|&(k, d, _)| (if k == Kind::Far { Kind::Near } else { k }, d))
            .collect();
        let mut sum = 0.0f32;
        for &i in &by_error {
            sum += base[i].2;
            if sum > tau {
                break;
            }
            out[i].0 = Kind::Far;
        }
        out
    };
    // The points the check may use: those on the SSP's plane, with its
    // normal (a sample on a bent part of the cell is not one render would
    // use the expansion at).
    let plane: Vec<&SidePoint> = pts
        .iter()
        .filter(|p| p.normal.dot(ns) >= PLANE_COS && ns.dot(p.point.p - c0).abs() <= slab)
        .collect();
    let dmin2 = f64::from(clamp) * f64::from(clamp);
    // Every node's exact term at every such point, and their sums: the
    // same for every bound tried.
    let terms: Vec<Vec<[f64; 3]>> = plane
        .iter()
        .map(|p| {
            nodes
                .iter()
                .map(|node| term(node, p.point.p, ns, dmin2))
                .collect()
        })
        .collect();
    let wholes: Vec<[f64; 3]> = terms
        .iter()
        .map(|row| {
            let mut whole = [0.0f64; 3];
            for t in row {
                for c in 0..3 {
                    whole[c] += t[c];
                }
            }
            whole
        })
        .collect();
    let mut tau = FIRST_TAU;
    for _ in 0..TAU_TRIES {
        let kinds = kinds(tau);
        let far: Vec<usize> = (0..nodes.len())
            .filter(|&i| kinds[i].0 == Kind::Far)
            .collect();
        if far.is_empty() {
            return all();
        }
        let mut sum = FarSum::new(c0);
        let mut inner = false;
        for &i in &far {
            if kinds[i].1 - r >= clamp {
                sum.add(nodes[i].pos, &nodes[i].flux_normal);
            } else {
                sum.add_clamped(nodes[i].pos, &nodes[i].flux_normal, clamp);
                inner = true;
            }
        }
        let field = sum.to_field();
        let ok = plane
            .iter()
            .zip(&terms)
            .zip(&wholes)
            .all(|((p, row), whole)| {
                let mut exact = [0.0f64; 3];
                for (t, k) in row.iter().zip(&kinds) {
                    if k.0 == Kind::Far {
                        for c in 0..3 {
                            exact[c] += t[c];
                        }
                    }
                }
                let got = field.eval(p.point.p - c0, ns);
                (0..3).all(|c| (f64::from(got[c]) - exact[c]).abs() <= error * whole[c] + 1e-30)
            });
        if ok {
            let mut order: Vec<usize> = Vec::with_capacity(nodes.len());
            for want in [Kind::Near, Kind::Far, Kind::Dark] {
                order.extend((0..nodes.len()).filter(|&i| kinds[i].0 == want));
            }
            let n_near = kinds.iter().filter(|x| x.0 == Kind::Near).count();
            let clear = far
                .iter()
                .map(|&i| kinds[i].1 - r)
                .filter(|&lo| lo >= clamp)
                .fold(f32::INFINITY, f32::min);
            return Far {
                order,
                record: CellFar {
                    n_near: n_near as u32,
                    n_far: far.len() as u32,
                    // Rounded down a little: the render compares its clamp
                    // with it.
                    far_clear: clear * (1.0 - 1e-6),
                    inner_clamp: if inner { clamp } else { 0.0 },
                    coef: field.coef,
                },
            };
        }
        tau /= TAU_STEP;
    }
    all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lightsets::testing::side_point as point;

    /// A VPL at `p` facing `n` with flux `flux`.
    fn vpl(p: Vec3, n: Vec3, flux: f32) -> Vpl {
        Vpl {
            pos: p.to_array(),
            normal: n.normalize().to_array(),
            flux: [flux, 0.5 * flux, 0.25 * flux],
            kind: 1,
            ..Vpl::default()
        }
    }

    /// `n` VPLs on a ceiling 3 above the origin, facing (nearly) down.
    fn ceiling(n: usize) -> Vec<Vpl> {
        (0..n)
            .map(|i| {
                let a = i as f32 * 0.9;
                vpl(
                    Vec3::new(2.0 * a.cos(), 3.0, 2.0 * a.sin()),
                    Vec3::new(0.1 * a.sin(), -1.0, 0.0),
                    1.0 + i as f32 * 0.1,
                )
            })
            .collect()
    }

    /// A cut of every VPL of `vpls` as a leaf.
    fn leaves(vpls: &[Vpl]) -> Vec<CutNode> {
        (0..vpls.len() as u32)
            .map(|i| CutNode {
                node: i,
                expected: 1.0,
            })
            .collect()
    }

    /// `n` floor points at distance `radius` from the origin, `step`
    /// radians apart.
    fn ring(n: usize, radius: f32, step: f32) -> Vec<SidePoint> {
        (0..n)
            .map(|k| {
                let a = k as f32 * step;
                point(Vec3::new(radius * a.cos(), 0.0, radius * a.sin()), Vec3::Y)
            })
            .collect()
    }

    #[test]
    fn far_nodes_are_summed_by_the_expansion_within_its_bound() {
        // A floor cell at the origin, reach 0.1; VPLs on a ceiling 3 above
        // (far), one close above (near), one grazing the floor's plane
        // (near), one under the floor (facing away) and one on a wall
        // that faces away from the cell (facing away).
        let mut vpls = ceiling(30);
        vpls.push(vpl(Vec3::new(0.05, 0.12, 0.0), -Vec3::Y, 1.0));
        vpls.push(vpl(Vec3::new(2.0, 0.0, 0.0), -Vec3::X, 1.0));
        vpls.push(vpl(Vec3::new(0.0, -1.0, 1.0), Vec3::Y, 1.0));
        vpls.push(vpl(Vec3::new(-2.0, 1.0, 0.0), -Vec3::X, 1.0));
        let cut = leaves(&vpls);
        let ssp = point(Vec3::ZERO, Vec3::Y);
        let r = 0.1;
        let pts = ring(16, 0.09, 0.4);
        let clamp = 0.05;
        let far = far_field(&cut, &vpls, &[], &ssp, r, clamp, 0, &pts, FAR_ERROR);
        let rec = far.record;
        assert_eq!(rec.n_far, 30, "{:?}", far.order);
        assert_eq!(rec.n_near, 2);
        // Order: the near ones (the close VPL and the grazing one), the
        // far ones, the two facing away.
        assert_eq!(&far.order[..2], &[30, 31]);
        let mut dark = far.order[32..].to_vec();
        dark.sort();
        assert_eq!(dark, vec![32, 33]);
        assert!(rec.far_clear >= clamp && rec.far_clear < 3.6);
        // At points on the plane within the reach (beyond the checked
        // ones too), near terms plus the expansion match every term.
        let field = lls_core::far::FarField { coef: rec.coef };
        for k in 0..40 {
            let a = k as f32 * 0.77;
            let x = Vec3::new(0.1 * a.cos(), 0.0, 0.1 * a.sin()) * (k as f32 / 40.0);
            let dmin2 = f64::from(clamp * clamp);
            let mut exact = [0.0f64; 3];
            let mut near = [0.0f64; 3];
            for (j, v) in vpls.iter().enumerate() {
                let node = lls_core::light::leaf_node(j as u32, v);
                let t = term(&node, x, Vec3::Y, dmin2);
                for c in 0..3 {
                    exact[c] += t[c];
                    if far.order[..2].contains(&j) {
                        near[c] += t[c];
                    }
                }
            }
            let got = field.eval(x, Vec3::Y);
            for c in 0..3 {
                let sum = near[c] + f64::from(got[c]);
                assert!(
                    (sum - exact[c]).abs() <= 2.0 * FAR_ERROR * exact[c],
                    "x {x}: {sum} vs {exact:?}"
                );
            }
        }
    }

    #[test]
    fn nodes_within_the_clamp_join_the_expansion_at_that_clamp() {
        // The ceiling VPLs of the test above, all within a clamp of 5 from
        // every point of the cell: clamped terms, summed by the expansion.
        let vpls = ceiling(20);
        let cut = leaves(&vpls);
        let ssp = point(Vec3::ZERO, Vec3::Y);
        let pts = ring(8, 0.1, 0.8);
        let clamp = 5.0;
        let far = far_field(&cut, &vpls, &[], &ssp, 0.1, clamp, 0, &pts, FAR_ERROR);
        assert_eq!(far.record.n_far, 20);
        assert_eq!(far.record.inner_clamp, clamp);
        assert_eq!(far.record.far_clear, f32::INFINITY);
        // With the VPLs counted as on lights (another clamp), none joins.
        let lit = far_field(&cut, &vpls, &[], &ssp, 0.1, clamp, 20, &pts, FAR_ERROR);
        assert_eq!(lit.record.n_far, 0);
        let field = lls_core::far::FarField {
            coef: far.record.coef,
        };
        let dmin2 = f64::from(clamp * clamp);
        for k in 0..20 {
            let a = k as f32 * 1.3;
            let x = Vec3::new(0.1 * a.cos(), 0.0, 0.1 * a.sin()) * (k as f32 / 20.0);
            let mut exact = [0.0f64; 3];
            for (j, v) in vpls.iter().enumerate() {
                let t = term(&lls_core::light::leaf_node(j as u32, v), x, Vec3::Y, dmin2);
                for c in 0..3 {
                    exact[c] += t[c];
                }
            }
            let got = field.eval(x, Vec3::Y);
            for c in 0..3 {
                assert!(
                    (f64::from(got[c]) - exact[c]).abs() <= FAR_ERROR * exact[c],
                    "x {x}: {got:?} vs {exact:?}"
                );
            }
        }
    }

    #[test]
    fn a_cell_without_far_nodes_keeps_its_order() {
        let vpls = vec![vpl(Vec3::new(0.05, 0.12, 0.0), -Vec3::Y, 1.0)];
        let cut = leaves(&vpls);
        let ssp = point(Vec3::ZERO, Vec3::Y);
        let far = far_field(&cut, &vpls, &[], &ssp, 0.1, 0.05, 0, &[ssp], FAR_ERROR);
        assert_eq!(far.order, vec![0]);
        assert_eq!((far.record.n_near, far.record.n_far), (1, 0));
    }
}
