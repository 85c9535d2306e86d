//! The VPL budget chosen from the scene: how many light paths a bake
//! traces when `--light-paths` does not say.
//!
//! The rule: **every lit surface point should see about
//! [`VISIBLE_TARGET`] VPLs.** That is what the error of instant radiosity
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
//! visits every (cell, VPL) pair (most cheaply, but not for free), so the
//! budget is held to [`PAIR_BUDGET`] pairs, `cells x VPLs`; a scene of many
//! rooms reaches it first (the office floor: about 3400 light paths at the
//! default 8192 cells, where the target alone would ask for 15000). Then
//! within [`MIN_PATHS`]..[`MAX_PATHS`]. It depends only on the scene, the
//! cell count and the seed, like every other decision of the bake.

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
pub const VISIBLE_TARGET: f64 = 4000.0;

/// Light paths of the pilot.
pub const PILOT_PATHS: u64 = 256;

/// Surface points of the pilot.
pub const PILOT_POINTS: usize = 512;

/// Most (cell, VPL) pairs the rule lets the bake visit.
pub const PAIR_BUDGET: f64 = 1e8;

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
    let affordable = (PAIR_BUDGET / (f64::from(params.cells) * vpls_per_path.max(1.0))) as u64;
    Budget {
        light_paths: wanted.min(affordable).clamp(MIN_PATHS, MAX_PATHS),
        visible_per_path: per_path,
        lit_points: lit.len(),
        vpls_per_path,
        wanted,
    }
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
        let afford = (PAIR_BUDGET / (f64::from(p.cells) * a.vpls_per_path)) as u64;
        assert_eq!(
            a.light_paths,
            expect.min(afford).clamp(MIN_PATHS, MAX_PATHS)
        );
        // Fewer cells afford more paths.
        let few = BakeParams { cells: 64, ..p };
        let b = light_paths(&scene, &emitters, &tracer, c, r, &few);
        assert!(b.light_paths >= a.light_paths);
    }
}
