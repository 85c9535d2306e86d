//! The light transport between a receiving surface point and a virtual point
//! light: the facing test and the (clamped) geometry term, written once for
//! bake (expected contributions, culling) and render (shading).
//!
//! A VPL at `y` with unit normal `n_v` lights a point `x` with unit normal
//! `n_x` through
//!
//! ```text
//! G = cos_x cos_v / d^2,   cos_x = n_x . w / d,   cos_v = -n_v . w / d,   w = y - x
//! ```
//!
//! and the two face each other when both cosines are positive. The
//! singularity clamp bounds `G` by replacing one `d^2` with
//! `max(d^2, d_min^2)`; `d_min = 0` switches it off.

use crate::records::{CutAggregate, CutEntry, LightNode, PARTIAL_BLOCK, PartialEntry, Vpl};
use crate::scene::luminance;
use glam::Vec3;

/// Added to `f (1 - f)`, the spread of a partly visible VPL's visibility
/// over its cell, when choosing which to shadow-test: the bake's fraction
/// comes from a few samples (and is 0 or 1 for VPLs widened in by
/// dilation), so no candidate is treated as certain. The value had the
/// lowest error of 0–0.25 on the office and Cornell box (BENCHMARKS.md).
pub const VISIBILITY_SPREAD: f32 = 0.05;

/// Share of the uniform component in each cell's importance distributions
/// (of its cut's nodes, its emitters and its partly visible VPLs): every
/// entry's weight is raised by this share of their mean, so that none has
/// probability zero where the bake's samples under-estimate it.
pub const UNIFORM_SHARE: f32 = 0.01;

/// The importance weights of a cell's partly visible `entries` for its
/// shadow-ray draws, into `out`: [`PartialEntry::weight`] plus
/// [`UNIFORM_SHARE`] of their mean (all 1 where the mean is 0), from
/// `vpl_lum`, every VPL's flux luminance ([`vpl_luminances`]: 4 bytes a
/// VPL, where the VPLs themselves take 56). An entry whose VPL is not in
/// it weighs 0 (the cache's validation rules that out).
///
/// With `near`, each weight also gets [`BOUND_SHARE`] of the VPL's bound
/// term `lum / max(d^2, clamp^2)`, `d` its distance from the ball that
/// holds every point using the table ([`NearBound::g_max`]): the bake's
/// mean geometry term can be all but zero for a VPL that a point of the
/// cell sees from close by (its samples see it at grazing angles), and its
/// draw then weighs as much as the table is small. The bound term caps
/// what one draw can add at about `sum(w) / (BOUND_SHARE m)` for `m` draws
/// (an unshadowed contribution is at most `lum / max(d^2, clamp^2)`);
/// the weights stay positive, so the estimate stays unbiased.
pub fn partial_weights(
    entries: &[PartialEntry],
    vpl_lum: &[f32],
    near: Option<&NearBound>,
    out: &mut Vec<f32>,
) {
    out.clear();
    out.reserve(entries.len());
    // The total summed as the weights are made (the same order, so the
    // same sum as a second pass would give).
    let mut total = 0.0f64;
    // Four entries at a time: the quotients and square roots of four
    // lanes in one instruction each, the same IEEE operations in the same
    // order as [`partial_weight`]'s (so the same bits); an entry whose
    // VPL is out of range takes the scalar path, which weighs it 0.
    let n_vpls = match near {
        Some(b) => vpl_lum.len().min(b.vpl_pos.len()),
        None => vpl_lum.len(),
    };
    let mut chunks = entries.chunks_exact(4);
    for q in &mut chunks {
        let w = if q.iter().all(|e| (e.vpl as usize) < n_vpls) {
            weights4(q, vpl_lum, near)
        } else {
            std::array::from_fn(|k| partial_weight(&q[k], vpl_lum, near))
        };
        for x in w {
            total += f64::from(x);
            out.push(x);
        }
    }
    for e in chunks.remainder() {
        let x = partial_weight(e, vpl_lum, near);
        total += f64::from(x);
        out.push(x);
    }
    let floor = if total > 0.0 {
        (f64::from(UNIFORM_SHARE) * total / out.len() as f64) as f32
    } else {
        1.0
    };
    for w in out.iter_mut() {
        *w += floor;
    }
}

/// One entry's weight in [`partial_weights`] before the uniform share (0
/// where its VPL is not in `vpl_lum`).
#[inline]
pub fn partial_weight(e: &PartialEntry, vpl_lum: &[f32], near: Option<&NearBound>) -> f32 {
    vpl_lum.get(e.vpl as usize).map_or(0.0, |&l| match near {
        Some(b) => e.weight(l) + BOUND_SHARE * l * b.g_max(e.vpl),
        None => e.weight(l),
    })
}

/// [`partial_weight`] of four entries whose VPLs are all in range, in four
/// lanes (`glam::Vec4`: SSE on x86_64): lane by lane the very operations
/// of [`PartialEntry::weight`] and [`NearBound::g_max`], no fused
/// multiply-add, so the same bits.
#[inline]
fn weights4(q: &[PartialEntry], vpl_lum: &[f32], near: Option<&NearBound>) -> [f32; 4] {
    use glam::{BVec4A, Vec4};
    let lane = |f: &dyn Fn(&PartialEntry) -> f32| Vec4::new(f(&q[0]), f(&q[1]), f(&q[2]), f(&q[3]));
    let l = lane(&|e| vpl_lum[e.vpl as usize]);
    let f = lane(&|e| f32::from(e.visible_q)) / Vec4::splat(65535.0);
    let g = lane(&|e| e.geometry());
    let spread = (f * (Vec4::ONE - f) + Vec4::splat(VISIBILITY_SPREAD)).sqrt();
    let w = l * g * spread;
    let Some(b) = near else {
        return w.to_array();
    };
    let pos = |a: usize| lane(&|e| b.vpl_pos[e.vpl as usize][a]);
    let (dx, dy, dz) = (
        pos(0) - Vec4::splat(b.center.x),
        pos(1) - Vec4::splat(b.center.y),
        pos(2) - Vec4::splat(b.center.z),
    );
    let d = (dx * dx + dy * dy + dz * dz).sqrt() - Vec4::splat(b.radius);
    let d2 = Vec4::select(d.cmpgt(Vec4::ZERO), d * d, Vec4::ZERO);
    let c2 = lane(&|e| b.clamps.sq(e.vpl));
    let g_max = Vec4::ONE / Vec4::select(c2.cmpgt(d2), c2, d2);
    let finite: BVec4A = g_max.is_finite_mask();
    let g_max = Vec4::select(finite, g_max, Vec4::ZERO);
    (w + Vec4::splat(BOUND_SHARE) * l * g_max).to_array()
}

/// Share of the bound term in [`partial_weights`].
pub const BOUND_SHARE: f32 = 0.02;

/// Where the points that use a cell's partly visible table lie, for the
/// bound term of [`partial_weights`]: a ball, and the VPLs' positions and
/// clamp distances.
#[derive(Clone, Copy, Debug)]
pub struct NearBound<'a> {
    /// Every VPL's position.
    pub vpl_pos: &'a [[f32; 3]],
    /// The ball's centre (the cell's SSP).
    pub center: Vec3,
    /// The ball's radius (the cell's reach).
    pub radius: f32,
    /// The clamp distances of the points' geometry terms.
    pub clamps: Clamps,
}

impl NearBound<'_> {
    /// An upper bound on VPL `i`'s clamped geometry term at any point of
    /// the ball, `1 / max(d^2, clamp^2)` (0 where that is not finite: no
    /// clamp, and the VPL inside the ball).
    #[inline]
    pub fn g_max(&self, i: u32) -> f32 {
        let Some(p) = self.vpl_pos.get(i as usize) else {
            return 0.0;
        };
        // `max(d, 0)^2` and `max(d^2, c2)`, as f32::max gives them (`d`
        // cannot be NaN: finite positions), in plain comparisons: this runs
        // for every entry of every table.
        let d = (Vec3::from(*p) - self.center).length() - self.radius;
        let d2 = if d > 0.0 { d * d } else { 0.0 };
        let c2 = self.clamps.sq(i);
        let g = 1.0 / if c2 > d2 { c2 } else { d2 };
        if g.is_finite() { g } else { 0.0 }
    }
}

/// The largest value of a block CDF ([`partial_block_cdf`]): the CDF is in
/// units of `1 / BLOCK_CDF_ONE`, and every cell's ends at exactly it.
pub const BLOCK_CDF_ONE: u32 = u32::MAX;

/// Largest within-block weight of [`partial_within`]: the heaviest entry
/// of each block has it.
pub const WITHIN_MAX: u8 = u8::MAX;

/// The within-block weights of a cell's partly visible entries (cache
/// format 11's `partial_within`) from their importance weights `w`
/// ([`partial_weights`]), into `out`: one byte per entry, per block of
/// [`PARTIAL_BLOCK`] entries `max(1, round(255 w_i / max_block(w)))`, so
/// that the block's heaviest entry has [`WITHIN_MAX`] and none has 0 (every
/// entry keeps a probability above 0, however small its weight). All
/// [`WITHIN_MAX`] in a block whose weights are all 0 or not finite.
///
/// Render draws an entry of block `b` with probability `q_i / Σ_b q`: the
/// bake's weights to within 1/510 of the block's heaviest, without reading
/// the entries' VPLs.
pub fn partial_within(w: &[f32], out: &mut Vec<u8>) {
    out.clear();
    out.reserve(w.len());
    for block in w.chunks(PARTIAL_BLOCK) {
        let max = block.iter().fold(0.0f32, |m, &x| m.max(x));
        if !(max > 0.0 && max.is_finite()) {
            out.extend(block.iter().map(|_| WITHIN_MAX));
            continue;
        }
        let scale = f32::from(WITHIN_MAX) / max;
        out.extend(
            block
                .iter()
                .map(|&x| ((x * scale).round().clamp(1.0, f32::from(WITHIN_MAX))) as u8),
        );
    }
}

/// [`partial_block_cdf`] and [`partial_within`] of `entries`' weights
/// from one pass of [`partial_weights`]: what the bake stores for a cell.
pub fn partial_sampling(
    entries: &[PartialEntry],
    vpl_lum: &[f32],
    near: Option<&NearBound>,
    cdf: &mut Vec<u32>,
    within: &mut Vec<u8>,
) {
    let mut w = Vec::with_capacity(entries.len());
    partial_weights(entries, vpl_lum, near, &mut w);
    partial_block_cdf(&w, cdf);
    partial_within(&w, within);
}

/// The block CDF of a cell's partly visible entries (cache format 9's
/// `partial_blocks`) from their importance weights `w` ([`partial_weights`],
/// with `vpl_lum` and `near` as render's default clamps take them), into
/// `out`: per block of [`PARTIAL_BLOCK`] entries (the last may be
/// shorter), the inclusive cumulative share of the weights, accumulated in
/// `f64`, in fixed point: block `b`'s value is `floor(share_b (ONE - n)) +
/// b + 1` for `n` blocks and `ONE` = [`BLOCK_CDF_ONE`], so that every block
/// has at least one unit (probability above 0, however small its share),
/// the values strictly increase, and the last is exactly `ONE`. Empty for
/// no entries.
///
/// Render draws a block by it and then an entry of the block by its
/// [`partial_within`] weight among the block's, so that entry `i` of block
/// `b` has probability `(cdf[b] - cdf[b - 1]) / ONE * q_i / sum_b(q)`:
/// unbiased whatever the stored values, and each block's probability
/// within `n / ONE` of its share of `sum(w)`.
pub fn partial_block_cdf(w: &[f32], out: &mut Vec<u32>) {
    out.clear();
    let sums: Vec<f64> = w
        .chunks(PARTIAL_BLOCK)
        .map(|b| b.iter().map(|&x| f64::from(x)).sum())
        .collect();
    let total: f64 = sums.iter().sum();
    let n = sums.len() as u64;
    // The units shared by share (each block has one of its own besides).
    let free = (u64::from(BLOCK_CDF_ONE)).saturating_sub(n) as f64;
    let mut acc = 0.0f64;
    for (b, s) in sums.iter().enumerate() {
        acc += s;
        let share = if total > 0.0 && total.is_finite() {
            (acc / total).clamp(0.0, 1.0)
        } else {
            (b + 1) as f64 / n as f64
        };
        let v = if b as u64 + 1 == n {
            BLOCK_CDF_ONE
        } else {
            ((share * free).floor() as u64 + b as u64 + 1).min(u64::from(BLOCK_CDF_ONE)) as u32
        };
        out.push(v);
    }
}

/// Every VPL's position, for [`NearBound`].
pub fn vpl_positions(vpls: &[Vpl]) -> Vec<[f32; 3]> {
    vpls.iter().map(|v| v.pos).collect()
}

/// Every VPL's flux luminance, for [`partial_weights`].
pub fn vpl_luminances(vpls: &[Vpl]) -> Vec<f32> {
    vpls.iter().map(|v| luminance(v.flux)).collect()
}

/// A receiver's two clamp distances `d_min` and where the VPLs on lights
/// end (they come first in the VPL array): VPLs `0..lights` (direct light)
/// use `light`, the rest `reflect`. A light-tree node never mixes the two
/// kinds, so its first VPL's kind is its own. Bake (expected contributions,
/// cuts) and render (shading) ask this one type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Clamps {
    /// Clamp distance of the VPLs on reflectors.
    pub reflect: f32,
    /// Clamp distance of the VPLs on lights.
    pub light: f32,
    /// Number of VPLs on lights (the first ones).
    pub lights: u32,
}

impl Clamps {
    /// The squared clamp distance of VPL `i`.
    #[inline(always)]
    pub fn sq(&self, i: u32) -> f32 {
        let d = if i < self.lights {
            self.light
        } else {
            self.reflect
        };
        d * d
    }

    /// The squared clamp distance of light-tree node `node` (that of its
    /// VPLs, which are all of one kind).
    #[inline(always)]
    pub fn node_sq(&self, node: &LightNode) -> f32 {
        self.sq(node.first)
    }

    /// The longer of the two distances.
    pub fn max(&self) -> f32 {
        self.reflect.max(self.light)
    }
}

/// What light-tree node `node` adds at `(x, n_x)`: [`node_terms`] with its
/// kind's clamp.
#[inline(always)]
pub fn node_terms_clamped(node: &LightNode, x: Vec3, n_x: Vec3, clamps: &Clamps) -> [f32; 3] {
    node_terms(
        x,
        n_x,
        Vec3::from(node.pos),
        &node.flux_normal,
        clamps.node_sq(node),
    )
}

/// The light-tree node of VPL `i` alone (a leaf): exact.
pub fn leaf_node(i: u32, v: &Vpl) -> LightNode {
    let n = Vec3::from(v.normal);
    LightNode {
        pos: v.pos,
        radius: Vec3::from(v.pos_err).length(),
        flux_normal: v.flux.map(|f| (n * f).to_array()),
        power: luminance(v.flux),
        first: i,
        count: 1,
    }
}

/// Cut node `i`: the leaves are the VPLs themselves (node `i < |vpls|` is
/// VPL `i`, see [`leaf_node`]), the rest the cuts' aggregates
/// (`aggregates[i - |vpls|]`); `None` past both.
#[inline]
pub fn light_node(i: u32, vpls: &[Vpl], aggregates: &[CutAggregate]) -> Option<LightNode> {
    let i = i as usize;
    match vpls.get(i) {
        Some(v) => Some(leaf_node(i as u32, v)),
        None => aggregates.get(i - vpls.len()).map(CutAggregate::node),
    }
}

/// How many VPLs cut node `i` stands for (numbered as in [`light_node`],
/// with `n_vpls` VPLs): 1 for a VPL, an aggregate's `count`; `None` past
/// both. Without making the node.
#[inline]
pub fn node_count(i: u32, n_vpls: usize, aggregates: &[CutAggregate]) -> Option<u32> {
    match (i as usize).checked_sub(n_vpls) {
        None => Some(1),
        Some(k) => aggregates.get(k).map(|a| a.count),
    }
}

/// The unnormalised cosines and the squared distance between a receiver
/// and a VPL: `cos_x = n_x . w`, `cos_v = -n_v . w`, `d2 = w . w` with
/// `w = y - x` (so `G = cos_x cos_v / d2^2`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Coupling {
    /// `n_x . w`: positive where the VPL is in front of the receiver.
    pub cos_x: f32,
    /// `-n_v . w`: positive where the receiver is in front of the VPL.
    pub cos_v: f32,
    /// `w . w`.
    pub d2: f32,
}

impl Coupling {
    /// The coupling of receiver `(x, n_x)` and VPL `(y, n_v)`.
    #[inline(always)]
    pub fn new(x: Vec3, n_x: Vec3, y: Vec3, n_v: Vec3) -> Coupling {
        let w = y - x;
        Coupling {
            cos_x: n_x.dot(w),
            cos_v: -n_v.dot(w),
            d2: w.length_squared(),
        }
    }

    /// Do the two face each other (NaN: no)?
    #[inline(always)]
    pub fn facing(&self) -> bool {
        facing(self.cos_x, self.cos_v)
    }

    /// The denominator of the clamped geometry term, `d2 * max(d2, dmin2)`.
    #[inline(always)]
    pub fn clamped_den(&self, dmin2: f32) -> f32 {
        self.d2 * self.d2.max(dmin2)
    }

    /// The clamped geometry term `cos_x cos_v / (d2 max(d2, dmin2))` where
    /// the two face each other and the denominator is positive, else
    /// `None`. It can overflow to infinity only where the denominator is
    /// denormal (a VPL all but on the receiver, with no clamp).
    #[inline(always)]
    pub fn geometry(&self, dmin2: f32) -> Option<f32> {
        let den = self.clamped_den(dmin2);
        if self.facing() && den > 0.0 {
            Some(self.cos_x * self.cos_v / den)
        } else {
            None
        }
    }
}

/// The clamped geometry terms of a light-tree node at the receiver `(x,
/// n_x)`, per colour channel: with `w = pos - x`, `max(0, n_x.w) max(0,
/// -N_c.w) / (d2 max(d2, dmin2))` where `N_c` is the node's flux-weighted
/// normal sum of channel `c` (see `records::LightNode`), so the flux is
/// already in. For a single VPL this is its flux times [`Coupling::geometry`].
#[inline(always)]
pub fn node_terms(
    x: Vec3,
    n_x: Vec3,
    pos: Vec3,
    flux_normal: &[[f32; 3]; 3],
    dmin2: f32,
) -> [f32; 3] {
    let w = pos - x;
    let d2 = w.length_squared();
    let cos_x = n_x.dot(w);
    let den = d2 * d2.max(dmin2);
    flux_normal.map(|nc| {
        let cos_v = -Vec3::from(nc).dot(w);
        if facing(cos_x, cos_v) & (den > 0.0) {
            cos_x * cos_v / den
        } else {
            0.0
        }
    })
}

/// The facing test on the unnormalised cosines (see [`Coupling`]): both
/// positive, NaN rejected. Branch-free, so that loops over many VPLs or
/// sample points vectorise.
#[inline(always)]
pub fn facing(cos_x: f32, cos_v: f32) -> bool {
    (cos_x > 0.0) & (cos_v > 0.0)
}

/// Default factor on the cells' clamp distances: measured at 4 and 16 spp
/// against converged references (BENCHMARKS.md), 2 lowered the office
/// floor's block error from 0.092 to 0.071 and from 0.138 to 0.090 (two VPL
/// sets) and, at 16 spp, the Cornell box's from 0.031 to 0.029 and
/// Sibenik's from 0.026 to 0.025 (at 4 spp those two lose 0.002–0.004 to
/// the gather rays' noise).
pub const DEFAULT_CLAMP_SCALE: f32 = 2.0;

/// How many VPLs the points of a cell see, for [`clamp_factor`]: its `full`
/// fully visible VPLs plus the visible fractions (`visible_q`, in units of
/// 1/65535, as `PartialEntry` stores them) of its partly visible ones.
/// Render widens a cell's clamp by the factor of this count, and the bake
/// chooses the cell's far field for that clamp, so both count with this.
pub fn seen_vpls(full: u64, visible_q: impl IntoIterator<Item = u16>) -> f64 {
    let q: u64 = visible_q.into_iter().map(u64::from).sum();
    full as f64 + q as f64 / 65535.0
}

/// [`seen_vpls`] of a cell from its stored sets: the VPLs its `cut`'s
/// nodes stand for (each node's count, over `n_vpls` VPLs and the
/// `aggregates` numbered after them) plus the visible fractions of its
/// `partial` entries. The bake stores it per cell (cache format 12's
/// `cell_seen`); this is the check that the stored value is the sets'.
pub fn cell_seen_vpls(
    cut: &[CutEntry],
    partial: &[PartialEntry],
    n_vpls: usize,
    aggregates: &[CutAggregate],
) -> f64 {
    let full: u64 = cut
        .iter()
        .filter_map(|e| node_count(e.node, n_vpls, aggregates))
        .map(u64::from)
        .sum();
    seen_vpls(full, partial.iter().map(|p| p.visible_q))
}

/// The VPLs a point should see for its clamp to need no widening: below,
/// [`clamp_factor`] widens it.
pub const CLAMP_VISIBLE_TARGET: f64 = 500.0;

/// Largest factor [`clamp_factor`] applies.
pub const MAX_CLAMP_FACTOR: f64 = 4.0;

/// The factor on the reflectors' clamp (on top of `--clamp-scale`) of a
/// cell whose points see `visible` VPLs: `sqrt(CLAMP_VISIBLE_TARGET /
/// visible)`, between 1 and [`MAX_CLAMP_FACTOR`]. The structured error of
/// a VPL set grows as the VPLs a point sees get fewer (about as one over
/// their square root); a wider clamp hands more of the light to the
/// compensation's gather rays, which turn that structure into noise, and
/// where points see many VPLs the narrow clamp keeps the gather noise low.
/// Measured at 4 spp (block rel_rmse against converged references; three
/// VPL sets of the office floor, whose cells see about 80 VPLs; the Cornell
/// box's thousands; Sibenik), target 250 / 500 / 1000 against a fixed
/// scale of 2: office 0.043, 0.044, 0.066 / 0.048, 0.046, 0.057 / 0.051,
/// 0.049, 0.056 against 0.040, 0.045, 0.095; Cornell 0.0223 / 0.0224 /
/// 0.0231 against 0.0223; Sibenik 0.0300 / 0.0300 / 0.0303 against 0.0303.
#[allow(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "a NaN count takes the no-widening branch"
)]
pub fn clamp_factor(visible: f64) -> f32 {
    if !(visible > 0.0) {
        return 1.0;
    }
    (CLAMP_VISIBLE_TARGET / visible)
        .sqrt()
        .clamp(1.0, MAX_CLAMP_FACTOR) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The block CDF is strictly increasing, ends at exactly one, and
    /// gives each block its share of the weights to within a unit per
    /// block, also beside a block that holds nearly all the weight.
    #[test]
    fn the_block_cdf_shares_the_weights_and_starves_no_block() {
        for (n, huge) in [
            (1usize, false),
            (16, false),
            (17, false),
            (1000, false),
            (40_000, true),
        ] {
            let entries: Vec<PartialEntry> = (0..n)
                .map(|i| PartialEntry::new(i as u32, 0.5, 0.25 + (i % 7) as f32 * 0.1))
                .collect();
            let mut lum: Vec<f32> = (0..n).map(|i| 1.0 + (i % 5) as f32).collect();
            if huge {
                lum[0] = 1e12;
            }
            let mut w = Vec::new();
            partial_weights(&entries, &lum, None, &mut w);
            let mut cdf = Vec::new();
            partial_block_cdf(&w, &mut cdf);
            assert_eq!(cdf.len(), n.div_ceil(PARTIAL_BLOCK));
            assert_eq!(*cdf.last().unwrap(), BLOCK_CDF_ONE);
            assert!(cdf[0] > 0 && cdf.windows(2).all(|p| p[0] < p[1]), "n {n}");
            let total: f64 = w.iter().map(|&x| f64::from(x)).sum();
            let one = f64::from(BLOCK_CDF_ONE);
            for (b, block) in w.chunks(PARTIAL_BLOCK).enumerate() {
                let share: f64 = block.iter().map(|&x| f64::from(x)).sum::<f64>() / total;
                let lo = if b == 0 { 0 } else { cdf[b - 1] };
                let p = f64::from(cdf[b] - lo) / one;
                let slack = (cdf.len() as f64 + 1.0) / one;
                assert!(
                    (p - share).abs() <= slack,
                    "n {n} block {b}: {p} vs {share}"
                );
            }
        }
        let mut cdf = vec![7];
        partial_block_cdf(&[], &mut cdf);
        assert!(cdf.is_empty());
    }

    /// The within-block weights: the heaviest entry of each block 255,
    /// every other in proportion to it (rounded) but never 0, a block of
    /// zero or non-finite weights uniform; and `partial_sampling` is the
    /// two stored arrays of one pass of the weights.
    #[test]
    fn within_block_weights_follow_the_weights_and_starve_no_entry() {
        let mut w: Vec<f32> = (0..40).map(|i| (i % 16) as f32 + 1.0).collect();
        w[3] = 1e-9;
        w[16..32].fill(0.0);
        w[37] = f32::INFINITY;
        let mut q = Vec::new();
        partial_within(&w, &mut q);
        assert_eq!(q.len(), w.len());
        assert!(q.iter().all(|&x| x >= 1));
        assert_eq!(q[15], WITHIN_MAX);
        assert_eq!(q[0], 16, "255 / 16 rounded");
        assert_eq!(q[3], 1, "tiny weights keep a unit");
        assert!(q[16..32].iter().all(|&x| x == WITHIN_MAX), "block 1: {q:?}");
        assert!(q[32..].iter().all(|&x| x == WITHIN_MAX), "block 2: {q:?}");
        for (b, block) in w[..16].chunks(16).enumerate() {
            let max = block.iter().fold(0.0f32, |m, &x| m.max(x));
            for (j, &x) in block.iter().enumerate() {
                let want = 255.0 * x / max;
                let got = f32::from(q[16 * b + j]);
                assert!(
                    (got - want).abs() <= 0.5 || got == 1.0,
                    "{j}: {got} vs {want}"
                );
            }
        }
        let entries: Vec<PartialEntry> = (0..37)
            .map(|i| PartialEntry::new(i as u32, 0.5, 0.1 + (i % 5) as f32))
            .collect();
        let lum: Vec<f32> = (0..37).map(|i| 1.0 + (i % 3) as f32).collect();
        let (mut cdf, mut within) = (Vec::new(), Vec::new());
        partial_sampling(&entries, &lum, None, &mut cdf, &mut within);
        let mut weights = Vec::new();
        partial_weights(&entries, &lum, None, &mut weights);
        let mut want_cdf = Vec::new();
        partial_block_cdf(&weights, &mut want_cdf);
        let mut want_within = Vec::new();
        partial_within(&weights, &mut want_within);
        assert_eq!((cdf, within), (want_cdf, want_within));
    }

    #[test]
    fn four_lane_weights_are_the_scalar_ones_bit_for_bit() {
        let mut rng = crate::sampling::Rng::new(3, 0, 0);
        let n_vpls = 50u32;
        let pos: Vec<[f32; 3]> = (0..n_vpls)
            .map(|_| std::array::from_fn(|_| rng.next_f32() * 4.0 - 2.0))
            .collect();
        let lum: Vec<f32> = (0..n_vpls).map(|_| rng.next_f32() * 10.0).collect();
        // Entries of every kind: visible 0..1, tiny and zero geometry,
        // VPLs on lights and reflectors, inside the ball, out of range.
        let entries: Vec<PartialEntry> = (0..203)
            .map(|i| {
                let vpl = if i % 37 == 5 { n_vpls + 3 } else { i % n_vpls };
                let g = match i % 5 {
                    0 => 0.0,
                    1 => 1e-30,
                    _ => rng.next_f32() * 3.0,
                };
                PartialEntry::new(vpl, rng.next_f32(), g)
            })
            .collect();
        for (reflect, light) in [(0.1, 0.05), (0.0, 0.0), (1e-3, 2.0)] {
            let near = NearBound {
                vpl_pos: &pos,
                center: Vec3::new(0.3, -0.2, 0.1),
                radius: 0.7,
                clamps: Clamps {
                    reflect,
                    light,
                    lights: 10,
                },
            };
            for b in [Some(&near), None] {
                let mut out = Vec::new();
                partial_weights(&entries, &lum, b, &mut out);
                let scalar: Vec<f32> = entries.iter().map(|e| partial_weight(e, &lum, b)).collect();
                let total: f64 = scalar.iter().map(|&w| f64::from(w)).sum();
                let floor = (f64::from(UNIFORM_SHARE) * total / entries.len() as f64) as f32;
                for (k, (&w, &x)) in out.iter().zip(&scalar).enumerate() {
                    assert_eq!(w.to_bits(), (x + floor).to_bits(), "entry {k}");
                }
            }
        }
    }

    #[test]
    fn geometry_is_the_cosine_law_and_the_clamp_bounds_it() {
        // Two parallel unit-normal points facing each other at distance 2.
        let c = Coupling::new(Vec3::ZERO, Vec3::Y, Vec3::new(0.0, 2.0, 0.0), -Vec3::Y);
        assert!(c.facing());
        assert_eq!(c.d2, 4.0);
        assert_eq!(c.geometry(0.0), Some(0.25)); // cos cos / d^2 = 1 / 4
        assert_eq!(c.geometry(1.0), Some(0.25)); // clamp below the distance: no effect
        assert_eq!(c.geometry(16.0), Some(4.0 / 64.0)); // clamped at d_min = 4: 1 / (d d_min)
        // Tilted by 60 degrees at the receiver: cos_x = 1/2.
        let y = Vec3::new(3f32.sqrt(), 1.0, 0.0);
        let c = Coupling::new(Vec3::ZERO, Vec3::Y, y, -y.normalize());
        let g = c.geometry(0.0).unwrap();
        assert!((g - 0.5 / 4.0).abs() < 1e-6, "{g}");
    }

    #[test]
    fn the_bound_term_covers_a_vpl_the_mean_misses() {
        let clamps = Clamps {
            reflect: 0.5,
            light: 0.1,
            lights: 1,
        };
        // VPL 0 on a light inside the ball, VPL 1 inside, VPL 2 at 3 from
        // a ball of radius 1: d = 2.
        let pos = [[0.0, 0.5, 0.0], [0.2, 0.0, 0.0], [3.0, 0.0, 0.0]];
        let near = NearBound {
            vpl_pos: &pos,
            center: Vec3::ZERO,
            radius: 1.0,
            clamps,
        };
        assert!((near.g_max(0) - 100.0).abs() < 1e-3);
        assert_eq!(near.g_max(1), 4.0);
        assert_eq!(near.g_max(2), 0.25);
        assert_eq!(near.g_max(3), 0.0);
        // No clamp and the VPL inside: no finite bound, no term.
        let open = NearBound {
            clamps: Clamps {
                reflect: 0.0,
                light: 0.0,
                lights: 0,
            },
            ..near
        };
        assert_eq!(open.g_max(1), 0.0);
        // The bake's mean geometry term of VPL 1 is all but zero, VPL 2's
        // is the bound: VPL 1's weight is its bound term, far above the
        // uniform share alone.
        let entries = [
            PartialEntry::new(1, 0.5, 1e-12),
            PartialEntry::new(2, 0.5, 0.25),
        ];
        let lum = [1.0, 2.0, 3.0];
        let (mut with, mut without) = (Vec::new(), Vec::new());
        partial_weights(&entries, &lum, Some(&near), &mut with);
        partial_weights(&entries, &lum, None, &mut without);
        let b1 = BOUND_SHARE * 2.0 * 4.0;
        assert!(with[0] >= b1, "{with:?}");
        assert!(without[0] < 0.1 * b1, "{without:?}");
        // Every draw of m = 1 adds at most sum(w) / BOUND_SHARE times the
        // VPL's bound share of its weight: here the ratio of its largest
        // contribution to its probability.
        let total: f32 = with.iter().sum();
        for (k, e) in entries.iter().enumerate() {
            let most = lum[e.vpl as usize] * near.g_max(e.vpl);
            assert!(most / (with[k] / total) <= total / BOUND_SHARE * 1.0001);
        }
    }

    #[test]
    fn a_node_is_clamped_as_its_own_vpls_whatever_its_index() {
        let clamps = Clamps {
            reflect: 0.5,
            light: 0.1,
            lights: 4,
        };
        assert_eq!((clamps.sq(3), clamps.sq(4)), (0.1 * 0.1, 0.5 * 0.5));
        // An internal node (index past every VPL) over VPLs on lights.
        let v = Vpl {
            pos: [0.0, 0.2, 0.0],
            normal: [0.0, -1.0, 0.0],
            flux: [1.0; 3],
            ..Vpl::default()
        };
        let node = LightNode {
            first: 1,
            count: 2,
            ..leaf_node(1, &v)
        };
        assert_eq!(clamps.node_sq(&node), clamps.sq(1));
        let (x, n) = (Vec3::ZERO, Vec3::Y);
        let t = node_terms_clamped(&node, x, n, &clamps);
        let g = Coupling::new(x, n, Vec3::from(v.pos), Vec3::from(v.normal))
            .geometry(0.01)
            .unwrap();
        assert!((t[0] - g).abs() <= 1e-6 * g, "{t:?} vs {g}");
        assert_eq!(clamps.max(), 0.5);
    }

    #[test]
    fn node_terms_of_one_vpl_are_its_flux_times_the_geometry_term() {
        let (x, n) = (Vec3::new(0.1, 0.0, -0.2), Vec3::Y);
        let (y, ny) = (
            Vec3::new(1.0, 2.0, 0.5),
            Vec3::new(-0.3, -1.0, 0.1).normalize(),
        );
        let flux = [2.0f32, 0.5, 0.0];
        let fnorm = flux.map(|f| (ny * f).to_array());
        let g = Coupling::new(x, n, y, ny).geometry(0.01).unwrap();
        let t = node_terms(x, n, y, &fnorm, 0.01);
        for c in 0..3 {
            assert!((t[c] - flux[c] * g).abs() <= 1e-6 * g, "{t:?} vs {g}");
        }
        // Facing away: nothing.
        assert_eq!(node_terms(x, -n, y, &fnorm, 0.01), [0.0; 3]);
    }

    #[test]
    fn facing_rejects_backs_edges_and_nan() {
        let y = Vec3::new(0.0, 1.0, 0.0);
        // The VPL behind the receiver, the receiver behind the VPL, edge-on.
        assert!(!Coupling::new(Vec3::ZERO, -Vec3::Y, y, -Vec3::Y).facing());
        assert!(!Coupling::new(Vec3::ZERO, Vec3::Y, y, Vec3::Y).facing());
        assert!(!Coupling::new(Vec3::ZERO, Vec3::X, y, -Vec3::Y).facing());
        assert!(!facing(f32::NAN, 1.0));
        assert!(!facing(1.0, f32::NAN));
        // Not facing, or coincident points: no contribution, never NaN.
        assert_eq!(
            Coupling::new(Vec3::ZERO, -Vec3::Y, y, -Vec3::Y).geometry(0.0),
            None
        );
        assert_eq!(Coupling::new(y, Vec3::Y, y, -Vec3::Y).geometry(0.0), None);
    }

    #[test]
    fn clamped_geometry_is_finite_at_any_distance() {
        for d in [1.0f32, 1e-3, 1e-10, 1e-20, 1e-30, 0.0] {
            let c = Coupling::new(Vec3::ZERO, Vec3::Y, Vec3::new(0.0, d, 0.0), -Vec3::Y);
            let g = c.geometry(1e-4).unwrap_or(0.0);
            assert!(g.is_finite() && g >= 0.0, "d {d}: {g}");
            // Bounded by 1 / dmin2, up to the precision of denormal
            // squares (d = 1e-20 loses two digits there).
            assert!(g <= 1e4 * 1.05, "d {d}: {g} above 1 / dmin2");
        }
    }
}
