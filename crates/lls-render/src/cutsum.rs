//! The fully visible sum in structure-of-arrays form: a cell's cut nodes
//! (VPLs and the cuts' aggregates alike) decoded once into packs of
//! eight lanes, so that the sum at each shading point of the cell is
//! branch-free 8-wide arithmetic over contiguous memory, with no gather
//! from the VPL and node arrays and no leaf/node branch per entry.
//!
//! A pack holds, per lane, the node's position, its flux-weighted normal
//! sum per colour channel (a leaf's is its normal times its flux, the form
//! [`lls_core::light::node_terms`] evaluates for both) and its kind's
//! squared clamp distance. Unused lanes have zero flux, so they face
//! nothing and add zero. The terms are [`node_terms`]'s up to rounding
//! (one division per lane instead of one per channel; the same bits with
//! and without AVX, see `run_sum`); a run whose sum is
//! not finite is summed again term by term with the scalar code.
//!
//! [`node_terms`]: lls_core::light::node_terms

use glam::{Vec3, Vec4};
use lls_core::light::{Clamps, light_node, node_terms_clamped};
use lls_core::records::{CutAggregate, CutEntry, Vpl};

/// Lanes of a pack: eight, one AVX register of `f32` (two SSE ones).
const LANES: usize = 8;

/// One `f32` per lane.
type Lanes = [f32; LANES];

/// Eight cut nodes, one per lane.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(32))]
struct Pack {
    pos: [Lanes; 3],
    /// `flux_normal[c][axis]`.
    flux_normal: [[Lanes; 3]; 3],
    dmin2: Lanes,
}

/// Packs per run summed in `f32` before the run is added in `f64` (64
/// nodes, as the scalar sum did).
const RUN_PACKS: usize = 8;

/// A cell's cut, decoded for one pair of clamp distances.
#[derive(Debug, Default)]
pub(crate) struct CutSoa {
    /// What it was decoded for: the cell and its clamps' bits.
    key: Option<(usize, u32, u32, u32)>,
    /// The packs of entries `[0, near)`, then those of `[near, len)` (a
    /// pack never spans the two).
    packs: Vec<Pack>,
    /// Packs of the first part.
    near_packs: usize,
    /// Entries of the first part ([`lls_core::records::CellFar::n_near`]).
    near: usize,
    /// Whether the second part is decoded too: it is decoded when a point
    /// first needs it, since the points on a cell's plane sum its far
    /// nodes as one expansion and never read their packs.
    far_done: bool,
}

impl CutSoa {
    /// Is this the decoding of cell `cell`'s cut for `clamps`?
    pub(crate) fn is(&self, cell: usize, clamps: &Clamps) -> bool {
        self.key == Some(key(cell, clamps))
    }

    /// Decodes cell `cell`'s `cut` (node indices into `vpls` then
    /// the cuts' `aggregates`) for `clamps`, its first `near` entries in
    /// packs of their own; the rest when [`CutSoa::sum`] first needs them.
    pub(crate) fn fill(
        &mut self,
        cell: usize,
        cut: &[CutEntry],
        near: usize,
        vpls: &[Vpl],
        aggregates: &[CutAggregate],
        clamps: &Clamps,
    ) {
        self.key = Some(key(cell, clamps));
        self.packs.clear();
        let near = near.min(cut.len());
        self.near = near;
        push_packs(&mut self.packs, &cut[..near], vpls, aggregates, clamps);
        self.near_packs = self.packs.len();
        self.far_done = near == cut.len();
    }

    /// The unshadowed terms of every node at receiver `(x, n)`, per
    /// channel (flux included, the `kd / pi^2` factor not): of the first
    /// part's nodes alone with `near_only`. Summed in `f32` over runs of 64
    /// nodes and in `f64` across them; a run that overflows is summed term
    /// by term from `cut`, `vpls` and `aggregates` (what it was filled
    /// from), its finite terms only.
    pub(crate) fn sum(
        &mut self,
        x: Vec3,
        n: Vec3,
        near_only: bool,
        clamps: &Clamps,
        (cut, vpls, aggregates): (&[CutEntry], &[Vpl], &[CutAggregate]),
    ) -> [f64; 3] {
        if !near_only && !self.far_done {
            let far = cut.get(self.near..).unwrap_or(&[]);
            push_packs(&mut self.packs, far, vpls, aggregates, clamps);
            self.far_done = true;
        }
        let mut acc = [0.0f64; 3];
        let parts: [(&[Pack], &[CutEntry]); 2] = [
            (
                &self.packs[..self.near_packs],
                cut.get(..self.near).unwrap_or(&[]),
            ),
            (
                &self.packs[self.near_packs..],
                cut.get(self.near..).unwrap_or(&[]),
            ),
        ];
        let parts = if near_only { &parts[..1] } else { &parts[..] };
        for &(packs, entries) in parts {
            sum_packs(packs, x, n, clamps, (entries, vpls, aggregates), &mut acc);
        }
        acc
    }
}

/// Appends the packs of `entries` (eight a pack, the last one padded with
/// lanes of zero flux).
fn push_packs(
    packs: &mut Vec<Pack>,
    entries: &[CutEntry],
    vpls: &[Vpl],
    aggregates: &[CutAggregate],
    clamps: &Clamps,
) {
    for chunk in entries.chunks(LANES) {
        let mut p = Pack::default();
        for (l, e) in chunk.iter().enumerate() {
            let node = light_node(e.node, vpls, aggregates).unwrap_or_default();
            let (pos, flux_normal, first) = (node.pos, node.flux_normal, node.first);
            for (a, &x) in pos.iter().enumerate() {
                p.pos[a][l] = x;
            }
            for (lane, fc) in p.flux_normal.iter_mut().zip(&flux_normal) {
                for (la, &x) in lane.iter_mut().zip(fc) {
                    la[l] = x;
                }
            }
            p.dmin2[l] = clamps.sq(first);
        }
        packs.push(p);
    }
}

/// Adds the terms of `packs` (made from `cut`, eight entries a pack) at
/// `(x, n)` to `acc` ([`CutSoa::sum`]).
fn sum_packs(
    packs: &[Pack],
    x: Vec3,
    n: Vec3,
    clamps: &Clamps,
    (cut, vpls, aggregates): (&[CutEntry], &[Vpl], &[CutAggregate]),
    acc: &mut [f64; 3],
) {
    let (x, n) = (x.to_array(), n.to_array());
    for (r, run) in packs.chunks(RUN_PACKS).enumerate() {
        let sum = run_sum(run, x, n);
        if sum.iter().all(|s| s.is_finite()) {
            for (a, s) in acc.iter_mut().zip(sum) {
                *a += f64::from(s);
            }
        } else {
            let first = r * RUN_PACKS * LANES;
            let last = (first + RUN_PACKS * LANES).min(cut.len());
            let (x, n) = (Vec3::from(x), Vec3::from(n));
            for e in cut.get(first..last).unwrap_or(&[]) {
                let node = light_node(e.node, vpls, aggregates).unwrap_or_default();
                let t = node_terms_clamped(&node, x, n, clamps);
                if t.iter().all(|v| v.is_finite()) {
                    for (a, v) in acc.iter_mut().zip(t) {
                        *a += f64::from(v);
                    }
                }
            }
        }
    }
}

/// The terms of one run of packs at `(x, n)`, per channel, in `f32`: one
/// accumulator per lane over the run, then the lanes added pairwise.
///
/// Compiled twice, for the portable baseline (the lanes as two SSE
/// registers) and with AVX (one register), and chosen at run time. Both
/// make the same IEEE operations on each lane in the same order (no fused
/// multiply-add, nothing reassociated), so the sums are the same bits on
/// every x86-64 machine, as frames must be; `run_sum_lanes` is the body.
#[multiversion::multiversion(targets("x86_64+avx"))]
fn run_sum(run: &[Pack], x: [f32; 3], n: [f32; 3]) -> [f32; 3] {
    run_sum_lanes(run, x, n)
}

/// [`run_sum`]'s body, written lane by lane for the compiler to vectorise.
#[inline(always)]
fn run_sum_lanes(run: &[Pack], x: [f32; 3], n: [f32; 3]) -> [f32; 3] {
    let mut lanes = [[0.0f32; LANES]; 3];
    for p in run {
        for l in 0..LANES {
            let wx = p.pos[0][l] - x[0];
            let wy = p.pos[1][l] - x[1];
            let wz = p.pos[2][l] - x[2];
            let d2 = wx * wx + wy * wy + wz * wz;
            let cos_x = n[0] * wx + n[1] * wy + n[2] * wz;
            // `maxps`'s rule (the second operand unless the first is
            // greater), which is what `Vec4::max` did.
            let m = if d2 > p.dmin2[l] { d2 } else { p.dmin2[l] };
            let den = d2 * m;
            // Facing needs cos_x > 0 and cos_v > 0 (NaN: no), and a
            // positive denominator.
            let ok = (cos_x > 0.0) & (den > 0.0);
            let q = cos_x / den;
            let a = if ok { q } else { 0.0 };
            for (c, lane) in lanes.iter_mut().enumerate() {
                let f = &p.flux_normal[c];
                let cos_v = -(f[0][l] * wx + f[1][l] * wy + f[2][l] * wz);
                let t = a * cos_v;
                lane[l] += if cos_v > 0.0 { t } else { 0.0 };
            }
        }
    }
    lanes.map(|v| ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7])))
}

/// Every VPL's position and normal in packs of four lanes, for the
/// facing test and geometry term of every VPL at once (all-vpls mode, and
/// points without a cell): the same IEEE operations as
/// [`lls_core::light::Coupling::geometry`] in each lane, so the terms are
/// its bit for bit.
#[derive(Debug, Default)]
pub(crate) struct VplPacks {
    pos: Vec<[Vec4; 3]>,
    normal: Vec<[Vec4; 3]>,
}

impl VplPacks {
    /// Bytes the packs hold.
    pub(crate) fn bytes(&self) -> usize {
        std::mem::size_of_val(self.pos.as_slice()) + std::mem::size_of_val(self.normal.as_slice())
    }

    /// The packs of `vpls` (lanes past the last VPL face nothing).
    pub(crate) fn new(vpls: &[Vpl]) -> VplPacks {
        let mut out = VplPacks::default();
        for quad in vpls.chunks(4) {
            let mut pos = [Vec4::ZERO; 3];
            let mut normal = [Vec4::ZERO; 3];
            for (l, v) in quad.iter().enumerate() {
                for a in 0..3 {
                    pos[a][l] = v.pos[a];
                    normal[a][l] = v.normal[a];
                }
            }
            out.pos.push(pos);
            out.normal.push(normal);
        }
        out
    }

    /// Calls `f(i, g)` for every VPL `i >= first` that faces receiver `(x,
    /// n)` with a positive clamped denominator, in index order, `g` its
    /// clamped geometry term `cos_x cos_v / (d2 max(d2, dmin2))` (VPLs
    /// `0..clamps.lights` with the lights' clamp, the rest the
    /// reflectors').
    pub(crate) fn each_facing(
        &self,
        x: Vec3,
        n: Vec3,
        clamps: &Clamps,
        first: usize,
        mut f: impl FnMut(usize, f32),
    ) {
        let (xx, xy, xz) = (Vec4::splat(x.x), Vec4::splat(x.y), Vec4::splat(x.z));
        let (nx, ny, nz) = (Vec4::splat(n.x), Vec4::splat(n.y), Vec4::splat(n.z));
        for (k, (p, nv)) in self
            .pos
            .iter()
            .zip(&self.normal)
            .enumerate()
            .skip(first / 4)
        {
            let i0 = 4 * k;
            let wx = p[0] - xx;
            let wy = p[1] - xy;
            let wz = p[2] - xz;
            let cos_x = nx * wx + ny * wy + nz * wz;
            let cos_v = -(nv[0] * wx + nv[1] * wy + nv[2] * wz);
            let d2 = wx * wx + wy * wy + wz * wz;
            let ok = cos_x.cmpgt(Vec4::ZERO) & cos_v.cmpgt(Vec4::ZERO);
            if !ok.any() {
                continue;
            }
            let mask = ok.bitmask();
            for l in 0..4 {
                let i = i0 + l;
                if mask & (1 << l) == 0 || i < first {
                    continue;
                }
                let den = d2[l] * d2[l].max(clamps.sq(i as u32));
                if den > 0.0 {
                    f(i, cos_x[l] * cos_v[l] / den);
                }
            }
        }
    }
}

fn key(cell: usize, clamps: &Clamps) -> (usize, u32, u32, u32) {
    (
        cell,
        clamps.reflect.to_bits(),
        clamps.light.to_bits(),
        clamps.lights,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use lls_core::light::leaf_node;
    use lls_core::records::LightNode;
    use lls_core::sampling::Rng;

    /// VPLs around a receiver (some behind it, some facing away, some
    /// within the clamp), leaves and internal nodes mixed in one cut.
    fn setup() -> (Vec<Vpl>, Vec<CutAggregate>, Vec<CutEntry>) {
        let mut r = Rng::new(3, 0, 0);
        let vpls: Vec<Vpl> = (0..37)
            .map(|_| {
                let n = Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.9, r.next_f32() - 0.5)
                    .normalize();
                Vpl {
                    pos: [
                        r.next_f32() * 4.0 - 2.0,
                        r.next_f32() * 3.0 - 0.5,
                        r.next_f32() * 4.0 - 2.0,
                    ],
                    normal: n.to_array(),
                    flux: [r.next_f32(), r.next_f32() * 2.0, 0.0],
                    ..Vpl::default()
                }
            })
            .collect();
        // Internal nodes: pairs of VPLs (their flux-normal sums).
        let internal: Vec<CutAggregate> = (0..8)
            .map(|k| {
                let (a, b) = (
                    leaf_node(2 * k, &vpls[2 * k as usize]),
                    leaf_node(2 * k + 1, &vpls[2 * k as usize + 1]),
                );
                let mut fnorm = a.flux_normal;
                for (fc, bc) in fnorm.iter_mut().zip(&b.flux_normal) {
                    for (f, bv) in fc.iter_mut().zip(bc) {
                        *f += bv;
                    }
                }
                CutAggregate::new(&LightNode {
                    pos: ((Vec3::from(a.pos) + Vec3::from(b.pos)) * 0.5).to_array(),
                    flux_normal: fnorm,
                    first: 2 * k,
                    count: 2,
                    ..a
                })
            })
            .collect();
        let mut cut: Vec<CutEntry> = (0..8)
            .map(|k| CutEntry {
                node: vpls.len() as u32 + k,
                cdf: 0.0,
            })
            .collect();
        cut.extend((16..37).map(|i| CutEntry { node: i, cdf: 0.0 }));
        (vpls, internal, cut)
    }

    #[test]
    fn the_packed_sum_is_the_scalar_sum_of_node_terms() {
        let (vpls, internal, cut) = setup();
        for (reflect, light, lights) in [(0.3, 0.1, 20), (0.0, 0.0, 0), (2.0, 0.5, 37)] {
            let clamps = Clamps {
                reflect,
                light,
                lights,
            };
            let mut soa = CutSoa::default();
            soa.fill(5, &cut, cut.len(), &vpls, &internal, &clamps);
            assert!(soa.is(5, &clamps) && !soa.is(6, &clamps));
            for (x, n) in [
                (Vec3::ZERO, Vec3::Y),
                (
                    Vec3::new(0.3, 0.2, -0.1),
                    Vec3::new(0.2, 1.0, 0.1).normalize(),
                ),
            ] {
                let got = soa.sum(x, n, false, &clamps, (&cut, &vpls, &internal));
                let mut want = [0.0f64; 3];
                for e in &cut {
                    let node = light_node(e.node, &vpls, &internal).unwrap();
                    let t = node_terms_clamped(&node, x, n, &clamps);
                    for c in 0..3 {
                        want[c] += f64::from(t[c]);
                    }
                }
                assert!(want[0] > 0.0 && want[1] > 0.0, "{want:?}");
                for c in 0..3 {
                    assert!(
                        (got[c] - want[c]).abs() <= 1e-5 * want[0].max(want[1]),
                        "clamps {clamps:?}: {got:?} vs {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_dispatched_run_sum_is_the_portable_one_bit_for_bit() {
        // `run_sum` runs the AVX build where the CPU has AVX; this test's
        // own copy of the body is the portable baseline's. Frames must not
        // depend on which one a machine runs.
        let (vpls, internal, cut) = setup();
        let clamps = Clamps {
            reflect: 0.3,
            light: 0.1,
            lights: 20,
        };
        let mut packs = Vec::new();
        push_packs(&mut packs, &cut, &vpls, &internal, &clamps);
        assert_eq!(packs.len(), cut.len().div_ceil(LANES));
        let mut r = Rng::new(7, 1, 0);
        let mut nonzero = 0;
        for _ in 0..64 {
            let x = [
                r.next_f32() * 2.0 - 1.0,
                r.next_f32(),
                r.next_f32() * 2.0 - 1.0,
            ];
            let n = Vec3::new(r.next_f32() - 0.5, 1.0, r.next_f32() - 0.5)
                .normalize()
                .to_array();
            let want = run_sum_lanes(&packs, x, n);
            assert_eq!(
                run_sum(&packs, x, n).map(f32::to_bits),
                want.map(f32::to_bits)
            );
            nonzero += usize::from(want[0] > 0.0);
        }
        assert!(nonzero > 32, "{nonzero}");
    }

    #[test]
    fn a_cut_split_in_two_parts_sums_either_part_or_both() {
        let (vpls, internal, cut) = setup();
        let clamps = Clamps {
            reflect: 0.3,
            light: 0.1,
            lights: 20,
        };
        let (x, n) = (
            Vec3::new(0.3, 0.2, -0.1),
            Vec3::new(0.2, 1.0, 0.1).normalize(),
        );
        let scalar = |entries: &[CutEntry]| {
            let mut want = [0.0f64; 3];
            for e in entries {
                let node = light_node(e.node, &vpls, &internal).unwrap();
                let t = node_terms_clamped(&node, x, n, &clamps);
                for c in 0..3 {
                    want[c] += f64::from(t[c]);
                }
            }
            want
        };
        let mut reused = CutSoa::default();
        for near in [0, 1, 7, cut.len() - 1, cut.len()] {
            let mut soa = CutSoa::default();
            soa.fill(3, &cut, near, &vpls, &internal, &clamps);
            let all = soa.sum(x, n, false, &clamps, (&cut, &vpls, &internal));
            let first = soa.sum(x, n, true, &clamps, (&cut, &vpls, &internal));
            let (want_all, want_first) = (scalar(&cut), scalar(&cut[..near]));
            for c in 0..3 {
                let tol = 1e-5 * want_all[0].max(want_all[1]);
                assert!((all[c] - want_all[c]).abs() <= tol, "near {near}");
                assert!((first[c] - want_first[c]).abs() <= tol, "near {near}");
            }
            // The second part decoded only when first needed (near part
            // first, then both), and a decoding reused for another split
            // starts over: the same bits either way.
            reused.fill(3, &cut, near, &vpls, &internal, &clamps);
            let lazy_first = reused.sum(x, n, true, &clamps, (&cut, &vpls, &internal));
            let lazy_all = reused.sum(x, n, false, &clamps, (&cut, &vpls, &internal));
            assert_eq!(lazy_first, first, "near {near}");
            assert_eq!(lazy_all, all, "near {near}");
        }
    }

    #[test]
    fn the_vpl_packs_give_the_coupling_geometry_bit_for_bit() {
        let (vpls, _, _) = setup();
        let clamps = Clamps {
            reflect: 0.3,
            light: 0.05,
            lights: 9,
        };
        let packs = VplPacks::new(&vpls);
        for (x, n) in [
            (Vec3::ZERO, Vec3::Y),
            (
                Vec3::new(0.3, 0.2, -0.1),
                Vec3::new(0.2, 1.0, 0.1).normalize(),
            ),
            (Vec3::new(-1.0, 1.0, 0.5), -Vec3::Y),
        ] {
            for first in [0, 3, 9, 36, 37] {
                let mut got = Vec::new();
                packs.each_facing(x, n, &clamps, first, |i, g| got.push((i, g.to_bits())));
                let want: Vec<(usize, u32)> = vpls
                    .iter()
                    .enumerate()
                    .skip(first)
                    .filter_map(|(i, v)| {
                        let c = lls_core::light::Coupling::new(
                            x,
                            n,
                            Vec3::from(v.pos),
                            Vec3::from(v.normal),
                        );
                        c.geometry(clamps.sq(i as u32)).map(|g| (i, g.to_bits()))
                    })
                    .collect();
                assert_eq!(got, want, "x {x} first {first}");
                if first == 0 {
                    assert!(!want.is_empty());
                }
            }
        }
    }

    #[test]
    fn an_overflowing_run_keeps_its_finite_terms() {
        let (mut vpls, internal, cut) = setup();
        let clamps = Clamps {
            reflect: 0.1,
            light: 0.1,
            lights: 0,
        };
        // A leaf of the cut right above the receiver, facing it, so bright
        // that its term overflows.
        let (x, n) = (Vec3::ZERO, Vec3::Y);
        vpls[20] = Vpl {
            pos: [0.0, 0.3, 0.0],
            normal: [0.0, -1.0, 0.0],
            flux: [f32::MAX; 3],
            ..Vpl::default()
        };
        let mut soa = CutSoa::default();
        soa.fill(0, &cut, cut.len(), &vpls, &internal, &clamps);
        let got = soa.sum(x, n, false, &clamps, (&cut, &vpls, &internal));
        let mut want = [0.0f64; 3];
        let mut overflowed = 0;
        for e in &cut {
            let node = light_node(e.node, &vpls, &internal).unwrap();
            let t = node_terms_clamped(&node, x, n, &clamps);
            if t.iter().all(|v| v.is_finite()) {
                for c in 0..3 {
                    want[c] += f64::from(t[c]);
                }
            } else {
                overflowed += 1;
            }
        }
        assert_eq!(overflowed, 1);
        assert!(want[0] > 0.0, "{want:?}");
        for c in 0..3 {
            assert!(got[c].is_finite(), "{got:?}");
            assert!(
                (got[c] - want[c]).abs() <= 1e-5 * want[0].max(want[1]),
                "{got:?} vs {want:?}"
            );
        }
    }
}
