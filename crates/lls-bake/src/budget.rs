//! The VPL budget chosen from the scene: how many light paths a bake
//! traces when `--light-paths` does not say.
//!
//! The rule: **every lit surface point should see about
//! [`VISIBLE_TARGET`] (8000) VPLs.** That is what the error of instant radiosity
//! follows (the VPLs a point sums are a Monte Carlo estimate of its light;
//! a point in one room of a floor of a hundred sees about a hundredth of
//! them), and what local light sets make affordable: a cell pays for the
//! VPLs it sees, not for all of them. A constant count would give a single
//! room thousands of VPLs per point and each room of a large floor a few
//! dozen.
//!
//! The count is measured, not guessed: a pilot of [`PILOT_PATHS`] light
//! paths (the first ones of the bake itself) and [`PILOT_POINTS`] surface
//! points from global lines (the sides the lines see, as the cells' samples
//! are); for the points some pilot VPL faces, the mean number of pilot VPLs
//! each one sees (facing and unoccluded) gives the VPLs a point sees per
//! light path, and the budget is the target over that.
//!
//! One bound keeps the bake's time in hand: the light-set phase still
//! visits every (cell, VPL) pair (most cheaply, but not for free: on the
//! office floor the bake takes 56 / 94 / 174 s at 1x / 2x / 4x the light
//! paths, with 98 % of the pairs invisible), so the budget is held to
//! [`PAIR_BUDGET`] pairs, `cells x VPLs`. A scene of many rooms reaches it
//! first, and there a point may see too few VPLs: the office floor's
//! points see about 120 within that budget (60 within 1e8). Below [`VISIBLE_FLOOR`] VPLs
//! seen, a VPL set's structure dominates the error and render widens the
//! clamp, so that gather rays (slow) take over the near field; the budget
//! then goes on up to the floor, within [`FLOOR_PAIR_BUDGET`] pairs.
//! Measured on the office floor (4 spp, three render seeds, block rel_rmse
//! and frame time at 128x96): 60 / 125 / 250 VPLs seen per point give
//! 0.0497 / 0.0427 / 0.0405 in 0.79 / 0.57 / 0.45 s; 250 / 500 give 0.0416
//! / 0.0399 in 0.43 / 0.39 s, and the mean ratio on a second view 1.011 /
//! 0.999 (one VPL set's luck shows less), for 1.8x the bake. Then within
//! [`MIN_PATHS`]..[`MAX_PATHS`]. It depends only on the scene, the cell
//! count and the seed, like every other decision of the bake.

use crate::cells::{SidePoint, line_hits};
use crate::{BakeParams, streams, vpl};
use glam::Vec3;
use lls_core::bvh::Tracer;
use lls_core::light::Coupling;
use lls_core::progress::Silent;
use lls_core::records::{Emitter, Vpl};
use lls_core::scene::Scene;
use rayon::prelude::*;

/// VPLs a lit point should see.
///
/// 8000 since 2026-12-23 (4000 before, with [`PAIR_BUDGET`] 1e8): in a
/// single room the pair budget binds, and the structure of one VPL set
/// (too few VPLs where light bounces between near surfaces: the gap
/// between a Cornell box's tall block and its red wall came out 11 % dark
/// at 64 spp, with two bake seeds alike) was most of the error of rooms
/// the defaults were not tuned on. Doubling both, 4 spp, render seeds 1 /
/// 2 / 3, block rel_rmse / mean ratio against 4096-spp references:
/// CornellBox-Original (from `../shared/scenes`) 0.0274 / 0.9939, 0.0281
/// / 0.9942, 0.0287 / 0.9931 → 0.0204 / 0.9981, 0.0220 / 0.9984, 0.0225 /
/// 0.9974 (64 spp: 0.0214 → 0.0151); that box with the Stanford bunny on
/// its short block 0.0306 / 0.0315 / 0.0320 → 0.0251 / 0.0255 / 0.0262
/// (3x: 0.0214 / 0.0219 / 0.0231); the project's Cornell box 0.0221 →
/// 0.0206, Sibenik 0.0306 → 0.0295 (`make accuracy`'s x2 rows). The cost:
/// about 1.2–2x the bake (light sets visit every pair) and 1.2–1.4x the
/// frame (larger cuts and partly visible tables).
pub const VISIBLE_TARGET: f64 = 8000.0;

/// Light paths of the pilot.
pub const PILOT_PATHS: u64 = 256;

/// Surface points of the pilot.
pub const PILOT_POINTS: usize = 512;

/// Most (cell, VPL) pairs the rule lets the bake visit for the target
/// (see [`VISIBLE_TARGET`]).
pub const PAIR_BUDGET: f64 = 2e8;

/// VPLs a lit point should see at least, beyond [`PAIR_BUDGET`] if need
/// be: render's clamp stops widening at this count
/// (`lls_render::CLAMP_VISIBLE_TARGET`).
pub const VISIBLE_FLOOR: f64 = 500.0;

/// Most (cell, VPL) pairs the rule lets the bake visit for the floor.
pub const FLOOR_PAIR_BUDGET: f64 = 8e8;

/// Fewest light paths the rule chooses.
pub const MIN_PATHS: u64 = 256;

/// Most light paths the rule chooses.
pub const MAX_PATHS: u64 = 65_536;

/// What the pilot measured and the budget it chose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    /// Light paths chosen.
    pub light_paths: u64,
    /// Mean VPLs a lit pilot point sees per light path.
    pub visible_per_path: f64,
    /// Pilot points some pilot VPL faces.
    pub lit_points: usize,
    /// VPLs per light path in the pilot.
    pub vpls_per_path: f64,
    /// The light paths the target alone asks for.
    pub wanted: u64,
}

/// The light paths the rule chooses for `scene` (see the module doc).
pub fn light_paths(
    scene: &Scene,
    emitters: &[Emitter],
    tracer: &Tracer,
    center: Vec3,
    radius: f32,
    params: &BakeParams,
) -> Budget {
    let pilot = BakeParams {
        light_paths: Some(PILOT_PATHS),
        ..params.clone()
    };
    let vpls = vpl::generate(scene, emitters, tracer, &pilot, &Silent);
    let (points, _) = line_hits(
        tracer,
        center,
        radius,
        params.seed,
        streams::PILOT_LINES,
        PILOT_POINTS,
        &Silent,
    );
    let seen: Vec<Option<u32>> = points
        .par_iter()
        .map(|x| visible_from(tracer, x, &vpls))
        .collect();
    let lit: Vec<u32> = seen.into_iter().flatten().collect();
    let visible = lit.iter().map(|&n| f64::from(n)).sum::<f64>() / lit.len().max(1) as f64;
    let per_path = visible / PILOT_PATHS as f64;
    let wanted = if per_path > 0.0 {
        (VISIBLE_TARGET / per_path).ceil() as u64
    } else {
        MAX_PATHS
    };
    let vpls_per_path = vpls.len() as f64 / PILOT_PATHS as f64;
    let light_paths = choose(per_path, vpls_per_path, params.cells);
    Budget {
        light_paths,
        visible_per_path: per_path,
        lit_points: lit.len(),
        vpls_per_path,
        wanted,
    }
}

/// The rule of the module doc: light paths for points that see
/// `per_path` VPLs per light path, with `vpls_per_path` VPLs per path, at
/// `cells` cells.
pub fn choose(per_path: f64, vpls_per_path: f64, cells: u32) -> u64 {
    let paths_for = |seen: f64| {
        if per_path > 0.0 {
            (seen / per_path).ceil()
        } else {
            MAX_PATHS as f64
        }
    };
    let pairs_per_path = f64::from(cells) * vpls_per_path.max(1.0);
    let affordable = (PAIR_BUDGET / pairs_per_path).floor();
    let floor = paths_for(VISIBLE_FLOOR).min((FLOOR_PAIR_BUDGET / pairs_per_path).floor());
    let paths = paths_for(VISIBLE_TARGET).min(affordable.max(floor));
    (paths as u64).clamp(MIN_PATHS, MAX_PATHS)
}

/// How many of `vpls` point `x` sees (facing and unoccluded), or `None`
/// where none faces it.
fn visible_from(tracer: &Tracer, x: &SidePoint, vpls: &[Vpl]) -> Option<u32> {
    let mut facing = 0u32;
    let mut seen = 0u32;
    for v in vpls {
        let (p, n) = (Vec3::from(v.pos), Vec3::from(v.normal));
        if !Coupling::new(x.point.p, x.normal, p, n).facing() {
            continue;
        }
        facing += 1;
        if tracer.visible(&x.point, p, Vec3::from(v.pos_err), n) {
            seen += 1;
        }
    }
    (facing > 0).then_some(seen)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vpl::tests::furnace_box;
    use lls_core::bvh::build_bvh;

    #[test]
    fn a_closed_room_gets_the_target_from_a_few_paths_and_it_is_deterministic() {
        // Inside a closed box every VPL is seen from almost every point
        // facing it: few paths reach the target.
        let scene = furnace_box(0.5, 1.0);
        let bvh = build_bvh(&scene.triangles);
        let tracer = Tracer::new(&bvh.nodes, &bvh.packs, &scene.triangles).unwrap();
        let emitters = scene.emitters();
        let (c, r) = crate::bounding_sphere(&scene);
        let p = BakeParams::default();
        let a = light_paths(&scene, &emitters, &tracer, c, r, &p);
        let b = light_paths(&scene, &emitters, &tracer, c, r, &p);
        assert_eq!(a, b);
        assert!(a.lit_points > 100, "{a:?}");
        assert!(a.visible_per_path > 0.5, "{a:?}");
        let expect = (VISIBLE_TARGET / a.visible_per_path).ceil() as u64;
        assert_eq!(a.wanted, expect);
        assert_eq!(
            a.light_paths,
            choose(a.visible_per_path, a.vpls_per_path, p.cells)
        );
        // Fewer cells afford more paths.
        let few = BakeParams { cells: 64, ..p };
        let b = light_paths(&scene, &emitters, &tracer, c, r, &few);
        assert!(b.light_paths >= a.light_paths);
    }

    #[test]
    fn the_rule_aims_at_the_target_within_the_pairs_and_at_the_floor_beyond() {
        // A single room: the target binds (8000 seen at 1.2 per path)...
        assert_eq!(choose(1.2, 3.0, 8192), 6667);
        // ...unless the pairs do first: 2e8 / (8192 * 4) = 6103.
        assert_eq!(choose(1.2, 4.0, 8192), 6103);
        // Many rooms: the target (8000 / 0.03 paths) is out of reach; the
        // pair budget alone allows 2e8 / (8192 * 6) = 4069 paths, whose 122
        // VPLs seen are below the floor, which 8e8 pairs cap at 16276.
        assert_eq!(choose(0.03, 6.0, 8192), 16276);
        // A floor within reach is met exactly: 500 / 0.1 paths.
        assert_eq!(choose(0.1, 6.0, 8192), 5000);
        // Where the pair budget already gives more than the floor, the
        // floor changes nothing: 2e8 / (8192 * 8) = 3051 paths see 1972.
        assert_eq!(choose(0.6465, 8.0, 8192), 3051);
        // Nothing seen: the most paths the pairs allow (not MAX_PATHS).
        assert_eq!(choose(0.0, 6.0, 8192), 16276);
        // Bounds.
        assert_eq!(choose(100.0, 1.0, 64), MIN_PATHS);
        assert_eq!(choose(1e-9, 1.0, 1), MAX_PATHS);
    }
}
