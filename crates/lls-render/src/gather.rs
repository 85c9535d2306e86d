//! VPL gathering at a shading point: through the point's local light set
//! (its cell's cut of fully visible VPLs, summed without shadow rays, and
//! its partly visible VPLs, shadow-tested) or over every VPL (all-vpls),
//! with the budgeted estimators of [`crate::budget`].

use crate::budget::{
    block_draws, cdf_draws, inclusion_probabilities, running_sums, systematic, systematic_in,
};
use crate::cutsum::CutSoa;
use crate::shade::{INV_PI2, Shading, add, contribution_of, to_f32, vpl_contribution};
use crate::vpltree::VplTree;
use crate::{Counters, Mode, RenderOptions, Renderer};
use glam::Vec3;
use lls_core::bvh::Tracer;
use lls_core::far::{FarField, PLANE_COS, PLANE_TOL};
use lls_core::light::{Clamps, Coupling, VISIBILITY_SPREAD, light_node, node_terms_clamped};
use lls_core::ray::{Segment, SurfacePoint};
use lls_core::records::{
    CellInfo, CellPartials, CutEntry, LightNode, PARTIAL_BLOCK, Vpl, partial_block_count,
};
use lls_core::sampling::Rng;

/// How many VPLs a gather evaluates: importance samples among the cut's
/// nodes (0: all) and expected shadow rays among the partly visible VPLs
/// (all VPLs in all-vpls mode; 0: all).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Budget {
    pub is_samples: u32,
    pub shadow_rays: u32,
    /// Draw the cut's nodes (`is_samples`) by the CDF the cache stores,
    /// with replacement, instead of building the cell's sampling table
    /// (from all its nodes, once per cell and thread, then shared by every
    /// point of the cell that thread shades). For points scattered over
    /// many cells, a few each (the gather-ray hits). The partly visible
    /// VPLs are drawn by the stored block CDF at every point
    /// ([`crate::budget::block_draws`]).
    pub stored_cdfs: bool,
    /// Scale `shadow_rays` at each point by the share of its VPL light
    /// that the partly visible VPLs carry ([`share_rays`]).
    pub follow_share: bool,
    /// Sum a cell's far cut nodes through its far field where it applies
    /// ([`lls_core::records::CellFar`]).
    pub far_field: bool,
}

/// The expected shadow rays a point spends on its cell's partly visible
/// VPLs: `m` scaled by their share of the point's VPL light, `pcv / (full
/// + pcv)` (`full` the luminance of its cut's sum, `pcv` that of the
/// partly visible VPLs' bake-time expectation, the control variate), and
/// rounded up: at least 1, at most `m`.
///
/// The estimate stays unbiased at any count; what the count buys is the
/// noise of the partly visible part, whose standard deviation at a point
/// follows that part's size while the frame's error is relative to the
/// point's whole light: spending the draws in proportion to the share is
/// the allocation that minimises the summed relative variance for the
/// rays spent (`sum a_i^2 / (m_i L_i^2) + lambda m_i` is least at `m_i`
/// proportional to `a_i / L_i`). Where a cell's light comes almost all
/// from VPLs it sees whole (a convex room), a point draws one; where it
/// comes from VPLs behind columns (a cathedral), the whole budget.
/// Measured in BENCHMARKS.md ("A third stop of 2026-12-23", item 1).
pub(crate) fn share_rays(m: u32, full: f64, pcv: f64) -> u32 {
    let total = full + pcv;
    // Also where either is NaN (the comparison fails): the whole budget.
    if !(total > 0.0) || !(pcv >= 0.0) {
        return m;
    }
    let want = (f64::from(m) * (pcv / total)).ceil();
    // `want` is in [0, m] here; a NaN would give m.
    if want >= 1.0 {
        (want as u32).min(m)
    } else {
        m.min(1)
    }
}

/// Working state of the VPL gatherers, one per worker thread: the last
/// occluder found for each VPL (direct-mapped), the scratch lists of
/// shadow-ray candidates, and recent cells' sampling tables.
///
/// Neighbouring pixels' shadow rays toward one VPL are usually blocked by
/// the same triangle, which is tested before a BVH traversal. A hit is a
/// hit, so the verdicts are those of tracing every ray, and a table is a
/// function of its cell: the state changes how fast a pixel is shaded,
/// never its value, so images do not depend on how rows are scheduled.
pub(crate) struct GatherState {
    slots: Vec<(u32, u32)>,
    cands: Vec<Candidate>,
    weights: Vec<f32>,
    probs: Vec<f32>,
    /// Inclusion probabilities of recently sampled cells' cut nodes,
    /// direct-mapped by cell: neighbouring pixels mostly share a cell.
    tables: Vec<Table>,
    /// Recently summed cells' cuts, decoded for the 8-wide sum.
    cuts: Vec<CutSoa>,
    /// Scratch list of a point's draws among its partly visible VPLs.
    draws: Vec<Draw>,
    /// The SSPs of the last few cell lookups (most recent first): seeds
    /// that bound the next lookup's search (neighbouring points mostly
    /// share a cell), never change its answer.
    recent_ssps: [u32; RECENT_SSPS],
}

/// Seeds of a cell lookup kept by [`GatherState`].
const RECENT_SSPS: usize = 4;

/// Inclusion probabilities of one cell's cut nodes (or partly visible
/// VPLs) for a number of draws, and their block sums.
#[derive(Default)]
struct Table {
    key: Option<(usize, u32)>,
    p: Vec<f32>,
    /// Block sums of `p` ([`running_sums`]).
    cum: Vec<f64>,
}

impl Table {
    /// Makes this the table of `key` (a cell and a number of draws `m`),
    /// unless it is already: the inclusion probabilities of `m` draws over
    /// the weights `weigh` puts into its scratch vector, and their block
    /// sums. Returns whether it was made.
    fn ensure(
        &mut self,
        key: (usize, u32),
        scratch: &mut Vec<f32>,
        weigh: impl FnOnce(&mut Vec<f32>),
    ) -> bool {
        if self.key == Some(key) {
            return false;
        }
        weigh(scratch);
        inclusion_probabilities(scratch, key.1, &mut self.p);
        running_sums(&self.p, &mut self.cum);
        self.key = Some(key);
        true
    }
}

/// Slots of [`GatherState`]'s table cache.
const TABLE_SLOTS: usize = 1024;

/// The table-cache slot of cell `cell`'s cut table for `m` draws (the
/// draw count is part of the key, so tables of two budgets in one cell
/// keep slots of their own).
fn table_slot(cell: usize, m: u32) -> usize {
    (cell ^ (m as usize).wrapping_mul(0x9e37_79b9)) % TABLE_SLOTS
}

/// Slots of [`GatherState`]'s decoded cuts.
const CUT_SLOTS: usize = 256;

/// A VPL that needs a shadow ray: its index, unshadowed contribution and
/// the visibility the bake measured for it (0 where none is known).
#[derive(Clone, Copy, Debug)]
struct Candidate {
    vpl: u32,
    contribution: [f32; 3],
    visible: f32,
}

/// A partly visible VPL drawn at a shading point: its index, the inverse
/// of its inclusion probability, its unshadowed contribution (`None`: it
/// does not face the point) and its control variate.
#[derive(Clone, Copy, Debug)]
struct Draw {
    vpl: u32,
    weight: f64,
    contribution: Option<[f32; 3]>,
    cv: [f32; 3],
}

const MEMO_SLOTS: usize = 1024;

/// Compatible cells a point without a usable cell of its own may borrow
/// a light set from (the nearest first).
const BORROW_CELLS: usize = 4;

/// The cell a shading point is shaded through.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CellOf {
    /// Its own cell (the nearest compatible SSP's).
    Own(usize),
    /// A neighbouring compatible cell's, its own having no usable set.
    Borrowed(usize),
    /// No usable compatible cell near: every VPL is tested.
    None,
}

impl CellOf {
    pub(crate) fn index(self) -> Option<usize> {
        match self {
            CellOf::Own(i) | CellOf::Borrowed(i) => Some(i),
            CellOf::None => None,
        }
    }
}

impl GatherState {
    pub(crate) fn new() -> Self {
        GatherState {
            slots: vec![(u32::MAX, 0); MEMO_SLOTS],
            cands: Vec::new(),
            weights: Vec::new(),
            probs: Vec::new(),
            tables: (0..TABLE_SLOTS).map(|_| Table::default()).collect(),
            cuts: (0..CUT_SLOTS).map(|_| CutSoa::default()).collect(),
            recent_ssps: [u32::MAX; RECENT_SSPS],
            draws: Vec::new(),
        }
    }

    /// Is VPL `v` (index `vi`) unblocked from surface point `p`?
    #[inline]
    fn visible(&mut self, tracer: &Tracer, p: &SurfacePoint, v: &Vpl, vi: u32) -> bool {
        let Some(seg) = Segment::between(
            p,
            Vec3::from(v.pos),
            Vec3::from(v.pos_err),
            Vec3::from(v.normal),
        ) else {
            return true;
        };
        let slot = vi as usize % MEMO_SLOTS;
        let (key, t) = self.slots[slot];
        if key == vi
            && tracer
                .triangles()
                .get(t as usize)
                .is_some_and(|tri| seg.blocked_by(tri))
        {
            return false;
        }
        match tracer.occluder_between(&seg, [p.triangle, v.triangle]) {
            Some(t) => {
                self.slots[slot] = (vi, t);
                false
            }
            None => true,
        }
    }
}

impl Renderer<'_> {
    /// The VPL estimate of the radiance leaving `s` (toward its side), the
    /// clamp distances it used and the cell it was shaded through: through the point's local light set in
    /// `lls` mode, over every VPL in `all-vpls` mode. The clamp distances
    /// are the point's cell's (the reflectors' times `--clamp-scale`)
    /// unless `--clamp` fixes one for both kinds.
    #[allow(
        clippy::too_many_arguments,
        reason = "the gatherer's state, passed down"
    )]
    pub(crate) fn vpl_radiance(
        &self,
        s: &Shading,
        budget: Budget,
        opts: &RenderOptions,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> ([f32; 3], Clamps, CellOf) {
        let cell = self.cell_of(s, st);
        let (reflect, light) = match opts.clamp {
            Some(k) => (k * self.frame.scene_radius, k * self.frame.scene_radius),
            None => {
                let own = cell
                    .index()
                    .map(|i| (self.cells[i].clamp, self.cells[i].light_clamp));
                let (r, l) =
                    own.unwrap_or((self.frame.fallback_clamp, self.frame.fallback_light_clamp));
                // The scale is the reflectors' (their blotches are what it
                // trades for gather noise); the VPLs on lights keep their
                // own, smaller clamp, since gather rays that hit small bright
                // emitters are the noisiest (measured on the office floor
                // with `bake --direct vpls`: block error 0.38 with both
                // scaled by 2).
                let factor = if opts.adaptive_clamp {
                    let i = cell.index().unwrap_or(self.cells.len());
                    self.clamp_factors.get(i).copied().unwrap_or(1.0)
                } else {
                    1.0
                };
                let r = r * opts.clamp_scale * factor;
                (r, l.min(r))
            }
        };
        let clamps = Clamps {
            reflect,
            light,
            lights: self.lights,
        };
        let g = match (opts.mode, cell) {
            (Mode::Lls, CellOf::Own(i) | CellOf::Borrowed(i)) => {
                c.cell_points += 1;
                c.borrowed_cells += u64::from(matches!(cell, CellOf::Borrowed(_)));
                self.gather_cell(s, i, budget, &clamps, rng, c, st)
            }
            (Mode::Lls, CellOf::None) => {
                c.fallback_points += 1;
                if budget.shadow_rays > 0 {
                    self.gather_tree(s, budget.shadow_rays, &clamps, rng, c, st)
                } else {
                    self.gather_all(s, budget, &clamps, rng, c, st)
                }
            }
            _ => self.gather_all(s, budget, &clamps, rng, c, st),
        };
        (g, clamps, cell)
    }

    /// The first VPL a point gathers without a cell (all-vpls, fallback
    /// points): where direct light comes from the emitters, the VPLs on
    /// lights (the first `lights`) are left out.
    pub(crate) fn first_gathered_vpl(&self) -> usize {
        if self.frame.direct_from_emitters {
            self.lights as usize
        } else {
            0
        }
    }

    /// Every VPL, each shadow-tested (classic instant radiosity); with a
    /// `budget`, about that many of them, drawn by contribution. Where
    /// direct light comes from the emitters, the VPLs on lights are left
    /// out.
    pub(crate) fn gather_all(
        &self,
        s: &Shading,
        budget: Budget,
        clamps: &Clamps,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let mut acc = [0.0f64; 3];
        st.cands.clear();
        let first = self.first_gathered_vpl();
        c.vpl_evaluations += self.vpls.len().saturating_sub(first) as u64;
        // The geometry terms four VPLs at a time (bit for bit
        // `vpl_contribution`'s), the contributions of the facing ones.
        let cands = &mut st.cands;
        self.vpl_packs
            .each_facing(s.point.p, s.n, clamps, first, |i, g| {
                if let Some(contribution) = contribution_of(&self.vpls[i], s, g) {
                    cands.push(Candidate {
                        vpl: i as u32,
                        contribution,
                        visible: 0.0,
                    });
                }
            });
        self.shadow_test(s, budget.shadow_rays, rng, c, st, &mut acc);
        to_f32(acc)
    }

    /// A point no cell serves, with a budget of `m` shadow rays: `m` VPLs
    /// drawn down the light tree over the VPLs it may gather (at
    /// stratified numbers from one uniform), each shadow-tested and
    /// weighted by `1 / (m p)`, unbiased for the shadowed sum over all of
    /// them at the cost of `m` descents ([`crate::vpltree`]) instead of an
    /// evaluation of every VPL.
    fn gather_tree(
        &self,
        s: &Shading,
        m: u32,
        clamps: &Clamps,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let first = self.first_gathered_vpl();
        let tree = self.vpl_tree.get_or_init(|| VplTree::new(self.vpls, first));
        let u0 = rng.next_f64();
        let mut acc = [0.0f64; 3];
        for q in 0..m {
            let u = (f64::from(q) + u0) / f64::from(m);
            let Some(d) = tree.draw(self.vpls, s.point.p, s.n, clamps, u, &mut c.vpl_evaluations)
            else {
                continue;
            };
            let v = &self.vpls[d.vpl as usize];
            let Some(f) = vpl_contribution(v, s, clamps.sq(d.vpl)) else {
                continue;
            };
            c.shadow_rays += 1;
            if st.visible(&self.tracer, &s.point, v, d.vpl) {
                let w = 1.0 / (f64::from(m) * d.p);
                for (a, fk) in acc.iter_mut().zip(f) {
                    *a += f64::from(fk) * w;
                }
            }
        }
        to_f32(acc)
    }

    /// Adds the shadowed contributions of `st.cands` to `acc`: each one
    /// tested, or with a `budget` about that many tested, each with
    /// probability `p` proportional to its contribution (capped at 1) and
    /// weighted by `1/p`, chosen by systematic sampling. The estimate is
    /// unbiased with respect to testing them all, and it uses the bake's
    /// visibility `f` as a control variate: `c f` is added for every
    /// candidate and `c (V - f) / p` for each tested one, so that where the
    /// bake's fraction is right, the untested ones cost no noise.
    fn shadow_test(
        &self,
        s: &Shading,
        budget: u32,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
        acc: &mut [f64; 3],
    ) {
        let cands = std::mem::take(&mut st.cands);
        if budget == 0 || cands.len() <= budget as usize {
            for k in &cands {
                c.shadow_rays += 1;
                if st.visible(&self.tracer, &s.point, &self.vpls[k.vpl as usize], k.vpl) {
                    add(acc, k.contribution, 1.0);
                }
            }
        } else {
            let mut weights = std::mem::take(&mut st.weights);
            let mut probs = std::mem::take(&mut st.probs);
            weights.clear();
            weights.extend(cands.iter().map(|k| {
                let (c, f) = (k.contribution, k.visible);
                (c[0] + c[1] + c[2]) * (f * (1.0 - f) + VISIBILITY_SPREAD).sqrt()
            }));
            inclusion_probabilities(&weights, budget, &mut probs);
            for k in &cands {
                add(acc, k.contribution, k.visible);
            }
            systematic(&probs, rng.next_f32(), |i, p| {
                let k = &cands[i];
                c.shadow_rays += 1;
                let vis = st.visible(&self.tracer, &s.point, &self.vpls[k.vpl as usize], k.vpl);
                let v = if vis { 1.0 } else { 0.0 };
                add(acc, k.contribution, (v - k.visible) / p);
            });
            st.weights = weights;
            st.probs = probs;
        }
        st.cands = cands;
    }

    /// Can cell `i` shade a point at distance `d` from its SSP: it has a
    /// light set, and the point lies within its sampled extent (beyond it
    /// the sets say nothing)?
    fn usable(&self, i: u32, d: f32) -> bool {
        self.cells
            .get(i as usize)
            .is_some_and(|cell| cell.n_samples > 0 && d <= self.frame.cell_reach * cell.radius)
    }

    /// The cell of a shading point: its own (the nearest compatible SSP's)
    /// if usable, else the nearest of the next few compatible cells that is
    /// (a cell too small to hold a light set borrows its neighbour's), else
    /// none.
    pub(crate) fn cell_of(&self, s: &Shading, st: &mut GatherState) -> CellOf {
        let found = self
            .kd
            .nearest_compatible_from(s.point.p, s.n, &self.rule, &st.recent_ssps);
        let Some(i) = found else {
            return CellOf::None;
        };
        if let Some(k) = st.recent_ssps.iter().position(|&r| r == i) {
            st.recent_ssps[..=k].rotate_right(1);
        } else {
            st.recent_ssps.rotate_right(1);
            st.recent_ssps[0] = i;
        }
        let d = |i: u32| {
            self.kd
                .ssp(i as usize)
                .map_or(f32::INFINITY, |x| (s.point.p - Vec3::from(x.pos)).length())
        };
        if self.usable(i, d(i)) {
            return CellOf::Own(i as usize);
        }
        let mut near = Vec::with_capacity(BORROW_CELLS);
        self.kd
            .k_nearest_compatible(s.point.p, s.n, &self.rule, BORROW_CELLS, &mut near);
        match near.iter().map(|&(_, j)| j).find(|&j| self.usable(j, d(j))) {
            Some(j) => CellOf::Borrowed(j as usize),
            None => CellOf::None,
        }
    }

    /// Local light sets: the cell's cut (its fully visible VPLs) without
    /// shadow rays (every node, or `is_samples` drawn by expected
    /// contribution), its partly visible VPLs shadow-tested (all, or
    /// `shadow_rays` of them by contribution); the rest skipped.
    #[allow(
        clippy::too_many_arguments,
        reason = "the gatherer's state, passed down"
    )]
    fn gather_cell(
        &self,
        s: &Shading,
        ci: usize,
        budget: Budget,
        clamps: &Clamps,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let cell = self.cells[ci];
        let (cut, partial) = self.sets(&cell);
        let mut acc = [0.0f64; 3];
        let m = budget.is_samples as usize;
        let t0 = c.clock();
        if m == 0 || m >= cut.len() {
            let far = self.cell_far.get(ci).filter(|f| f.n_far > 0);
            let near = far.map_or(cut.len(), |f| f.n_near as usize);
            let soa = &mut st.cuts[ci % CUT_SLOTS];
            if !soa.is(ci, clamps) {
                c.cut_decodes += 1;
                soa.fill(ci, cut, near, self.vpls, self.aggregates, clamps);
            }
            // The far field, where the point lies on the cell's plane and
            // the clamps are within the field's reach.
            let field = match (far, self.kd.ssp(ci)) {
                (Some(f), Some(ssp))
                    if budget.far_field
                        && clamps.max() <= f.far_clear
                        && (f.inner_clamp == 0.0 || clamps.reflect == f.inner_clamp) =>
                {
                    let (c0, ns) = (Vec3::from(ssp.pos), Vec3::from(ssp.normal));
                    let reach = self.frame.cell_reach * cell.radius;
                    (s.n.dot(ns) >= PLANE_COS && ns.dot(s.point.p - c0).abs() <= PLANE_TOL * reach)
                        .then(|| FarField { coef: f.coef }.eval(s.point.p - c0, s.n))
                }
                _ => None,
            };
            let mut t = soa.sum(
                s.point.p,
                s.n,
                field.is_some(),
                clamps,
                (cut, self.vpls, self.aggregates),
            );
            // Node evaluations: the expansion counts as one.
            c.vpl_evaluations += match field {
                Some(_) => near as u64 + 1,
                None => cut.len() as u64,
            };
            if let Some(f) = field {
                c.far_points += 1;
                for j in 0..3 {
                    // Never below zero (a far sum of grazing terms).
                    t[j] = (t[j] + f64::from(f[j])).max(0.0);
                }
            }
            for j in 0..3 {
                acc[j] += t[j] * f64::from(s.kd[j] * INV_PI2);
            }
        } else {
            let (m, stored) = (budget.is_samples, budget.stored_cdfs);
            self.sample_cut(s, ci, cut, (m, stored), clamps, rng, c, st, &mut acc);
        }
        // (So far acc holds the cut's sum alone.)
        for a in &mut acc {
            *a *= f64::from(cell.cut_scale);
        }
        c.time.full_sum += crate::shade::between(t0, c.clock());
        let mut budget = budget;
        if budget.follow_share && budget.shadow_rays > 0 && !partial.is_empty() {
            let lum = |a: [f64; 3]| a[0] + a[1] + a[2];
            let pcv = lum([0, 1, 2].map(|j| f64::from(s.kd[j] * INV_PI2 * cell.partial_cv[j])));
            budget.shadow_rays = share_rays(budget.shadow_rays, lum(acc), pcv);
        }
        let budget_rays = budget.shadow_rays as usize;
        if budget_rays == 0 || partial.len() <= budget_rays {
            // Every partly visible VPL tested (exact lls).
            st.cands.clear();
            for e in partial.iter() {
                c.vpl_evaluations += 1;
                let Some(v) = self.vpls.get(e.vpl as usize) else {
                    continue;
                };
                if let Some(contrib) = vpl_contribution(v, s, clamps.sq(e.vpl)) {
                    st.cands.push(Candidate {
                        vpl: e.vpl,
                        contribution: contrib,
                        visible: e.visible(),
                    });
                }
            }
            self.shadow_test(s, 0, rng, c, st, &mut acc);
        } else {
            self.sample_partial(&cell, partial, budget, (s, clamps), rng, c, st, &mut acc);
        }
        to_f32(acc)
    }

    /// Adds an unbiased estimate of the partly visible VPLs' shadowed sum
    /// from about `m` shadow rays: the cell's control variate `A = sum_i
    /// flux_i g_i f_i` (`g_i` the VPL's mean geometry term over the cell,
    /// `f_i` its visible fraction, both from the bake) plus, for each VPL
    /// drawn with probability `p_i` per draw, `(flux_i G_i(x) V_i - flux_i
    /// g_i f_i) / (m p_i)`. The `m` draws are systematic over the entries
    /// by the bake's importance weights (the bake's `partial_weights` of
    /// the stored `g_i` and `f_i`), as the cache stores them: a block of
    /// 16 by the cell's block CDF, then an entry of the block by its stored
    /// within-block weight at the point's place in the block's step
    /// (`block_draws`; cache format 11's `partial_within`), so an entry of
    /// probability at most `1 / m` is drawn at most once. Where the bake's
    /// means describe the point well, the untested VPLs cost no noise; the
    /// cost is that of the draws and of the blocks they read, whatever the
    /// number of partly visible VPLs (a point in a cathedral sees
    /// thousands), and nothing is built per cell. Measured against per-cell
    /// tables of inclusion probabilities (BENCHMARKS.md, "A third stop of
    /// 2026-12-24"): the same error on the three scenes, 10.5 % fewer
    /// instructions on Sibenik.
    #[allow(
        clippy::too_many_arguments,
        reason = "the gatherer's state, passed down"
    )]
    fn sample_partial(
        &self,
        cell: &CellInfo,
        partial: CellPartials<'_>,
        budget: Budget,
        (s, clamps): (&Shading, &Clamps),
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
        acc: &mut [f64; 3],
    ) {
        let first = cell.block_first as usize;
        let n_blocks = partial_block_count(cell.n_partial) as usize;
        let Some(cdf) = self.partial_blocks.get(first..first + n_blocks) else {
            // Only a cache whose ranges the reader would refuse.
            return;
        };
        let m = budget.shadow_rays.max(1);
        let k = add_control_variate(s, cell, acc);
        let within = self.within(cell, partial.len());
        let mut draws = std::mem::take(&mut st.draws);
        draws.clear();
        // One number of the point's stream whatever the number of draws
        // (which follows the point's share of light): the points' streams
        // stay in step where a nearby point draws one more or one fewer.
        let u = rng.next_f64();
        block_draws(
            cdf,
            m,
            u,
            |b, r| {
                let lo = b * PARTIAL_BLOCK;
                let q = within.get(lo..(lo + PARTIAL_BLOCK).min(within.len()))?;
                let sum: u32 = q.iter().map(|&x| u32::from(x)).sum();
                // Below `sum` (`r` is below 1, `sum` at most 4080).
                let mut t = (r * f64::from(sum)) as u32;
                for (j, &x) in q.iter().enumerate() {
                    let x = u32::from(x);
                    if t < x {
                        return Some((lo + j, f64::from(x) / f64::from(sum)));
                    }
                    t -= x;
                }
                None
            },
            |i, p| {
                if let Some(e) = partial.get(i) {
                    draws.extend(self.draw(s, &e, 1.0 / (f64::from(m) * p), clamps, k));
                }
            },
        );
        self.shadow_draws(s, &draws, c, st, acc);
        st.draws = draws;
    }

    /// The within-block weights of `cell`'s `n` partly visible entries
    /// (empty only for a cache whose ranges the reader would refuse).
    fn within(&self, cell: &CellInfo, n: usize) -> &[u8] {
        let first = cell.partial_first as usize;
        self.partial_within.get(first..first + n).unwrap_or(&[])
    }

    /// The draw of partly visible entry `e` with weight `weight` (its
    /// unshadowed contribution at the point and its control-variate term,
    /// `k` the point's `kd / pi^2`); none where its VPL is not in the array.
    fn draw(
        &self,
        s: &Shading,
        e: &lls_core::records::PartialEntry,
        weight: f64,
        clamps: &Clamps,
        k: [f32; 3],
    ) -> Option<Draw> {
        let v = self.vpls.get(e.vpl as usize)?;
        Some(Draw {
            vpl: e.vpl,
            weight,
            contribution: vpl_contribution(v, s, clamps.sq(e.vpl)),
            cv: [0, 1, 2].map(|j| k[j] * v.flux[j] * e.geometry() * e.visible()),
        })
    }

    /// Adds the draws' estimate of the partly visible VPLs' shadowed sum
    /// beyond the control variate: `sum (contribution V - cv) weight`, each
    /// draw's shadow ray traced in draw order (all of it, or nothing where
    /// it is not finite).
    fn shadow_draws(
        &self,
        s: &Shading,
        draws: &[Draw],
        c: &mut Counters,
        st: &mut GatherState,
        acc: &mut [f64; 3],
    ) {
        let mut sum = [0.0f64; 3];
        for d in draws {
            c.vpl_evaluations += 1;
            let mut shadowed = [0.0f32; 3];
            if let Some(contrib) = d.contribution {
                c.shadow_rays += 1;
                if st.visible(&self.tracer, &s.point, &self.vpls[d.vpl as usize], d.vpl) {
                    shadowed = contrib;
                }
            }
            for j in 0..3 {
                sum[j] += (f64::from(shadowed[j]) - f64::from(d.cv[j])) * d.weight;
            }
        }
        if sum.iter().all(|x| x.is_finite()) {
            for j in 0..3 {
                acc[j] += sum[j];
            }
        }
    }

    /// A cell's cut and partly visible entries ([`crate::cell_sets`]).
    fn sets(&self, cell: &CellInfo) -> (&[CutEntry], CellPartials<'_>) {
        crate::cell_sets(
            cell,
            self.cuts,
            (self.partials, self.partial_bases, self.partial_wide),
        )
    }

    /// The clamped terms of cut entry `e` at `(p, n)` per channel, flux
    /// included: a leaf straight from its VPL (the geometry term times the
    /// flux), an internal node through its aggregate ([`node_terms`]).
    #[inline(always)]
    fn entry_terms(&self, e: &CutEntry, p: Vec3, n: Vec3, clamps: &Clamps) -> [f32; 3] {
        match self.vpls.get(e.node as usize) {
            Some(v) => {
                let c = Coupling::new(p, n, Vec3::from(v.pos), Vec3::from(v.normal));
                let g = c.geometry(clamps.sq(e.node)).unwrap_or(0.0);
                v.flux.map(|f| f * g)
            }
            None => node_terms_clamped(&self.node(e), p, n, clamps),
        }
    }

    /// Adds an unbiased estimate of the cut's sum from about `m` of its
    /// nodes: each is taken with a probability proportional to its
    /// expected contribution in the cell (capped at 1, so the strongest are
    /// always taken and cost no noise) and weighted by its inverse; the
    /// draws are systematic (one random offset, evenly spaced). With
    /// `stored`, `m` draws with replacement by the cut's stored CDF instead
    /// (each node with its CDF step as probability per draw): no table to
    /// build, for points that land a few per cell.
    #[allow(
        clippy::too_many_arguments,
        reason = "the gatherer's state, passed down"
    )]
    fn sample_cut(
        &self,
        s: &Shading,
        cell: usize,
        cut: &[CutEntry],
        (m, stored): (u32, bool),
        clamps: &Clamps,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
        acc: &mut [f64; 3],
    ) {
        if stored {
            // Drawn by the stored CDF itself, with replacement: no table.
            let mut sum = [0.0f32; 3];
            let mut evals = 0u64;
            let (p, n) = (s.point.p, s.n);
            cdf_draws(
                cut.len(),
                |i| f64::from(cut[i].cdf),
                m,
                rng.next_f64(),
                |i, pi| {
                    evals += 1;
                    let t = self.entry_terms(&cut[i], p, n, clamps);
                    let w = (f64::from(INV_PI2) / (f64::from(m) * pi)) as f32;
                    for k in 0..3 {
                        sum[k] += s.kd[k] * t[k] * w;
                    }
                },
            );
            c.vpl_evaluations += evals;
            if sum.iter().all(|x| x.is_finite()) {
                add(acc, sum, 1.0);
            }
            return;
        }
        let table = &mut st.tables[table_slot(cell, m)];
        c.table_builds += u64::from(table.ensure((cell, m), &mut st.weights, |w| {
            // The weights are the stored CDF's steps.
            w.clear();
            let mut lo = 0.0f32;
            for e in cut {
                w.push((e.cdf - lo).max(0.0));
                lo = e.cdf;
            }
        }));
        let table = &st.tables[table_slot(cell, m)];
        // Summed locally (in registers), then added to the pixel's total.
        let mut sum = [0.0f32; 3];
        let mut evals = 0u64;
        let (p, n) = (s.point.p, s.n);
        systematic_in(&table.p, &table.cum, rng.next_f32(), |i, pi| {
            evals += 1;
            let t = self.entry_terms(&cut[i], p, n, clamps);
            let w = INV_PI2 / pi;
            for k in 0..3 {
                sum[k] += s.kd[k] * t[k] * w;
            }
        });
        c.vpl_evaluations += evals;
        if sum.iter().all(|x| x.is_finite()) {
            add(acc, sum, 1.0);
        }
    }

    /// The light-tree node of a cut entry (a zero node where a corrupted
    /// index would not fit; the cache's validation rules that out).
    #[inline]
    fn node(&self, e: &CutEntry) -> LightNode {
        light_node(e.node, self.vpls, self.aggregates).unwrap_or_default()
    }
}

/// Adds cell `cell`'s control variate for its partly visible VPLs at point
/// `s` (`kd / pi^2` times the bake's expected shadowed sum) to `acc`, and
/// returns the point's `kd / pi^2`, which the draws' terms share.
fn add_control_variate(s: &Shading, cell: &CellInfo, acc: &mut [f64; 3]) -> [f32; 3] {
    let k = [s.kd[0] * INV_PI2, s.kd[1] * INV_PI2, s.kd[2] * INV_PI2];
    for j in 0..3 {
        acc[j] += f64::from(k[j] * cell.partial_cv[j]);
    }
    k
}

#[cfg(test)]
mod tests {
    use super::share_rays;

    #[test]
    fn the_share_scales_the_budget_between_one_and_all() {
        // All the light partly visible: the whole budget; none: one draw.
        assert_eq!(share_rays(12, 0.0, 5.0), 12);
        assert_eq!(share_rays(12, 5.0, 0.0), 1);
        // In proportion, rounded up.
        assert_eq!(share_rays(12, 3.0, 1.0), 3);
        assert_eq!(share_rays(12, 1.0, 1.0), 6);
        assert_eq!(share_rays(12, 1.0, 1e-9), 1);
        assert_eq!(share_rays(4, 1.0, 3.0), 3);
        // Monotone in the share, never above the budget.
        let mut last = 0;
        for k in 0..=100 {
            let m = share_rays(12, f64::from(100 - k), f64::from(k));
            assert!(m >= last && (1..=12).contains(&m), "share {k} %: {m}");
            last = m;
        }
        // Nothing known (no light, NaN, a negative control variate): the
        // whole budget.
        assert_eq!(share_rays(12, 0.0, 0.0), 12);
        assert_eq!(share_rays(12, f64::NAN, 1.0), 12);
        assert_eq!(share_rays(12, 1.0, f64::NAN), 12);
        assert_eq!(share_rays(12, 1.0, -0.5), 12);
        assert_eq!(share_rays(12, f64::INFINITY, 1.0), 1);
        assert_eq!(share_rays(0, 1.0, 1.0), 0);
    }
}
