//! # lls-bake
//!
//! The precompute stage of lls. [`bake`] turns a loaded scene into the arrays
//! the cache stores:
//!
//! 1. **VPLs** ([`vpl`]): light paths from the emitters (Keller 1997), one VPL
//!    on the light per path plus one per diffuse bounce.
//! 2. **Cells** ([`cells`]): surface sampling points (SSPs) from uniformly
//!    distributed global lines, a kd-tree over them, and further global-line
//!    hits assigned to their cell as the cell's sample points.
//! 3. **Local light sets** ([`lightsets`]): every cell shadow-tests every VPL
//!    that can reach it from each of its sample points and files it as fully
//!    visible (with its expected contribution, for importance sampling),
//!    partly visible (with its visibility fraction) or invisible.
//!
//! The output depends only on the scene, the [`BakeParams`] and the seed:
//! every random number is drawn from a counter-based generator keyed by the
//! item it belongs to, and parallel results are gathered in item order, so
//! the cache is byte-identical at any thread count.
#![deny(missing_docs)]
#![forbid(unsafe_code)]
#![allow(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "`!(x > 0.0)` rejects NaN together with the non-positive values, on purpose"
)]

pub mod budget;
pub mod cells;
pub mod lightsets;
pub mod memory;
pub mod tree;
pub mod vpl;

use lls_core::baked::{Baked, BakedFrame};
use lls_core::bvh::{BvhData, BvhError, Tracer, build_bvh};
use lls_core::cells::CELL_REACH;
use lls_core::records::{
    CellEmitter, CellFar, CellInfo, CellPartials, CutAggregate, CutEntry, Emitter, KdNode,
    PackedPartial, PartialEntry, Ssp, Vpl, pack_partials,
};
use lls_core::scene::Scene;
use std::collections::BTreeMap;
use std::time::Instant;

pub use lightsets::{FirstPass, Shard};
pub use lls_core::progress::{self, Progress};
pub use memory::{MemoryEstimate, memory_estimate};

/// Streams of the counter-based generator, one per kind of random decision,
/// so that changing one phase's sample count never shifts another's numbers.
pub mod streams {
    /// Light paths (the emitter plan's offset, and bounces past
    /// `vpl::SOBOL_BOUNCES`).
    pub const LIGHT_PATH: u64 = 1;
    /// Global lines that seed the cells (SSPs).
    pub const SSP_LINES: u64 = 2;
    /// Global lines that give each cell its sample points.
    pub const SAMPLE_LINES: u64 = 3;
    /// Global lines of the VPL budget's pilot points.
    pub const PILOT_LINES: u64 = 5;
}

/// What the bake is asked to do. The defaults are the measured ones that the
/// README and `bake --help` document.
#[derive(Clone, Debug, PartialEq)]
pub struct BakeParams {
    /// Number of light paths; each deposits one VPL on a light and one per
    /// diffuse bounce. `None`: chosen from the scene ([`budget`]: every
    /// lit point should see about [`budget::VISIBLE_TARGET`] VPLs within
    /// [`budget::PAIR_BUDGET`] (cell, VPL) pairs, and at least
    /// [`budget::VISIBLE_FLOOR`] within [`budget::FLOOR_PAIR_BUDGET`]).
    pub light_paths: Option<u64>,
    /// Most reflector VPLs per light path: a bound on the work, which
    /// Russian roulette keeps far from in any scene (see [`vpl`]).
    pub max_bounces: u32,
    /// Number of cells (SSPs).
    pub cells: u32,
    /// Mean number of sample points per cell, the SSP itself included.
    pub cell_samples: u32,
    /// A cell with fewer sample points than this has no local light set:
    /// render shadow-tests every VPL there.
    pub min_cell_samples: u32,
    /// Seed of every random decision.
    pub seed: u64,
    /// Cell compatibility: minimum cosine between normals.
    pub normal_cos: f32,
    /// Cell compatibility: maximum offset from the SSP's tangent plane, as a
    /// fraction of the distance.
    pub plane_slope: f32,
    /// Cell compatibility: maximum distance to the SSP, in multiples of the
    /// mean SSP spacing `sqrt(2 * area / (pi * cells))`.
    pub max_dist_spacings: f32,
    /// Trace every visibility ray through the BVH (`bake --brute-force`),
    /// instead of accelerating the tests: culling VPL clusters behind a
    /// cell, trying the cell's recent occluders first, and resolving a
    /// cell's rays toward a VPL against the triangles of one shaft query.
    /// The light sets are the same either way (a test checks it); `true`
    /// only measures the gain.
    pub brute_force: bool,
    /// The cut error: each node of a cell's cut matches the exact sum of
    /// its VPLs to within this share of the cell's total at every sample
    /// point (0: no clusters, every fully visible VPL its own entry).
    pub cut_error: f32,
    /// Widen each cell's sets by its neighbours' (see
    /// [`lightsets::NEIGHBOURS`]): VPLs a neighbour sees, or does not see
    /// fully, become partly visible, so that a sampling miss costs shadow
    /// rays instead of missing light or a leak.
    pub dilate: bool,
    /// Direct light from the emitters (`bake --direct emitters`, the
    /// default): the cells' light sets leave the VPLs on lights out and
    /// store instead the emitters each cell sees, which render samples
    /// (next-event estimation). `false` (`--direct vpls`): direct light
    /// from the VPLs on lights, like any other VPL (the sketch's pure
    /// instant radiosity).
    pub direct_from_emitters: bool,
}

impl Default for BakeParams {
    fn default() -> Self {
        BakeParams {
            light_paths: None,
            max_bounces: 256,
            cells: 8192,
            cell_samples: 25,
            min_cell_samples: 4,
            seed: 1,
            normal_cos: 0.8,
            plane_slope: 0.5,
            max_dist_spacings: 6.0,
            brute_force: false,
            cut_error: DEFAULT_CUT_ERROR,
            dilate: true,
            direct_from_emitters: true,
        }
    }
}

impl BakeParams {
    /// Every parameter by name (its `bake` flag, or its field name where it
    /// has none) with its value as text that [`BakeParams::from_record`]
    /// reads back exactly (floats print their shortest exact form). A
    /// sharded bake's parts store it, and the merge bakes with it.
    pub fn to_record(&self) -> BTreeMap<String, String> {
        let p = self;
        [
            (
                "--light-paths",
                p.light_paths.map_or("auto".to_string(), |n| n.to_string()),
            ),
            ("--max-bounces", p.max_bounces.to_string()),
            ("--cells", p.cells.to_string()),
            ("--cell-samples", p.cell_samples.to_string()),
            ("--min-cell-samples", p.min_cell_samples.to_string()),
            ("--seed", p.seed.to_string()),
            ("--normal-cos", p.normal_cos.to_string()),
            ("plane_slope", p.plane_slope.to_string()),
            ("max_dist_spacings", p.max_dist_spacings.to_string()),
            ("--brute-force", p.brute_force.to_string()),
            ("--cut-error", p.cut_error.to_string()),
            ("--no-dilate", (!p.dilate).to_string()),
            (
                "--direct",
                if p.direct_from_emitters {
                    "emitters"
                } else {
                    "vpls"
                }
                .to_string(),
            ),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// The parameters [`BakeParams::to_record`] wrote; every name must be
    /// there, once, and nothing else.
    pub fn from_record(r: &BTreeMap<String, String>) -> Result<BakeParams, BakeError> {
        fn get<T: std::str::FromStr>(
            r: &BTreeMap<String, String>,
            name: &'static str,
        ) -> Result<T, BakeError> {
            let v = r.get(name).ok_or_else(|| BakeError::BadParam {
                name,
                why: "missing".into(),
            })?;
            v.parse().map_err(|_| BakeError::BadParam {
                name,
                why: format!("cannot read {v:?}"),
            })
        }
        let p = BakeParams {
            light_paths: match get::<String>(r, "--light-paths")?.as_str() {
                "auto" => None,
                n => Some(n.parse().map_err(|_| BakeError::BadParam {
                    name: "--light-paths",
                    why: format!("cannot read {n:?}"),
                })?),
            },
            max_bounces: get(r, "--max-bounces")?,
            cells: get(r, "--cells")?,
            cell_samples: get(r, "--cell-samples")?,
            min_cell_samples: get(r, "--min-cell-samples")?,
            seed: get(r, "--seed")?,
            normal_cos: get(r, "--normal-cos")?,
            plane_slope: get(r, "plane_slope")?,
            max_dist_spacings: get(r, "max_dist_spacings")?,
            brute_force: get(r, "--brute-force")?,
            cut_error: get(r, "--cut-error")?,
            dilate: !get::<bool>(r, "--no-dilate")?,
            direct_from_emitters: match get::<String>(r, "--direct")?.as_str() {
                "emitters" => true,
                "vpls" => false,
                v => {
                    return Err(BakeError::BadParam {
                        name: "--direct",
                        why: format!("cannot read {v:?} (emitters or vpls)"),
                    });
                }
            },
        };
        if let Some(k) = r.keys().find(|k| !p.to_record().contains_key(*k)) {
            return Err(BakeError::BadParam {
                name: "parameters",
                why: format!("unknown parameter {k:?}"),
            });
        }
        check_params(&p)?;
        Ok(p)
    }
}

/// Default [`BakeParams::cut_error`]: the error of the fully visible sums
/// stays that of the cut before the restricted trees (0.05 over the tree's
/// own nodes), measured on the Cornell box at 640x480 against the exact
/// sums of a `--cut-error 0` bake: rel_rmse 0.0028 (BENCHMARKS.md, "The
/// fully visible sum against the exact sum").
pub const DEFAULT_CUT_ERROR: f32 = 0.03;

/// The median over the cells of one of their clamp distances (the clamp of
/// points no cell covers), or the largest clamp without cells.
fn median_clamp(cells: &[CellInfo], radius: f32, clamp: impl Fn(&CellInfo) -> f32) -> f32 {
    let mut c: Vec<f32> = cells
        .iter()
        .filter(|c| c.n_samples > 0)
        .map(clamp)
        .collect();
    if c.is_empty() {
        return lightsets::MAX_CLAMP * radius;
    }
    let mid = c.len() / 2;
    *c.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// Why a bake failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BakeError {
    /// The scene has no emitter.
    #[error("no light: no material has Ke > 0")]
    NoLight,
    /// The scene has no triangle.
    #[error("empty scene: no triangles")]
    EmptyScene,
    /// A parameter is out of range.
    #[error("bad parameter {name}: {why}")]
    BadParam {
        /// The parameter: its `bake` flag, or the [`BakeParams`] field
        /// where it has none.
        name: &'static str,
        /// What is wrong with it.
        why: String,
    },
    /// The shards of a sharded bake do not fit together.
    #[error("shards: {0}")]
    Shards(String),
    /// The BVH could not be used (an internal error: the bake built it).
    #[error(transparent)]
    Bvh(#[from] BvhError),
}

/// Everything a bake produces: the arrays the cache stores (beside the
/// scene's own, see [`BakeOutput::baked`]), and figures.
pub struct BakeOutput {
    /// The BVH over the scene's triangles.
    pub bvh: BvhData,
    /// Emitting triangles with their power CDF.
    pub emitters: Vec<Emitter>,
    /// Virtual point lights in Morton order of position (see
    /// [`vpl::generate`]).
    pub vpls: Vec<Vpl>,
    /// Surface sampling points, one per cell.
    pub ssps: Vec<Ssp>,
    /// The flat kd-tree over `ssps`.
    pub kd_nodes: Vec<KdNode>,
    /// One header per cell.
    pub cells: Vec<CellInfo>,
    /// The aggregate nodes of the cells' cuts (node `|vpls| + i`; the
    /// leaves are the VPLs themselves), cell after cell.
    pub cut_aggregates: Vec<CutAggregate>,
    /// The cells' cuts (their fully visible VPLs).
    pub cell_cuts: Vec<CutEntry>,
    /// The cells' partly visible VPLs, packed as the cache stores them
    /// ([`BakeOutput::partials_of`] decodes a cell's).
    pub cell_partials: Vec<PackedPartial>,
    /// The base of each block's VPL indices (one per `partial_blocks`
    /// value; [`lls_core::records::pack_partials`]).
    pub partial_bases: Vec<u32>,
    /// The whole VPL indices of the blocks that span 2^16 or more.
    pub partial_wide: Vec<u32>,
    /// The emitters each cell sees (empty with `--direct vpls`).
    pub cell_emitters: Vec<CellEmitter>,
    /// Each cell's far field.
    pub cell_far: Vec<CellFar>,
    /// Each cell's block CDF over its partly visible entries.
    pub partial_blocks: Vec<u32>,
    /// Each partly visible entry's weight within its block.
    pub partial_within: Vec<u8>,
    /// How many VPLs each cell's points see by its stored sets.
    pub cell_seen: Vec<f64>,
    /// The emitter groups (the first emitter of each).
    pub emitter_groups: Vec<u32>,
    /// The cell rule (render must use the same) and the bounding sphere.
    pub frame: BakedFrame,
    /// The light paths traced (given, or chosen from the scene).
    pub light_paths: u64,
    /// Summary figures by name: counts and shares, which depend only on the
    /// inputs (they go into the cache).
    pub figures: BTreeMap<String, f64>,
    /// Seconds per phase, by phase name (`bvh`, `vpls`, `cells`,
    /// `lightsets`, which is `lightsets_first_pass` plus
    /// `lightsets_finish`): they vary run to run, so they stay out of the
    /// cache.
    pub timings: BTreeMap<&'static str, f64>,
}

impl BakeOutput {
    /// The bake's arrays with those of `scene` (which it was baked from), as
    /// the one view the cache writes and render reads.
    pub fn baked<'a>(&'a self, scene: &'a Scene) -> Baked<'a> {
        Baked {
            triangles: &scene.triangles,
            tri_material: &scene.tri_material,
            materials: &scene.materials,
            bvh_nodes: &self.bvh.nodes,
            bvh_tris: &self.bvh.packs,
            emitters: &self.emitters,
            vpls: &self.vpls,
            cut_aggregates: &self.cut_aggregates,
            ssps: &self.ssps,
            kd_nodes: &self.kd_nodes,
            cells: &self.cells,
            cell_cuts: &self.cell_cuts,
            cell_partials: &self.cell_partials,
            cell_emitters: &self.cell_emitters,
            cell_far: &self.cell_far,
            partial_blocks: &self.partial_blocks,
            partial_within: &self.partial_within,
            cell_seen: &self.cell_seen,
            emitter_groups: &self.emitter_groups,
            partial_bases: &self.partial_bases,
            partial_wide: &self.partial_wide,
            frame: self.frame,
        }
    }

    /// The partly visible entries of `cell` (one of `self.cells`), decoded.
    pub fn partials_of(&self, cell: &CellInfo) -> Vec<PartialEntry> {
        CellPartials::of_cell(
            cell,
            &self.cell_partials,
            &self.partial_bases,
            &self.partial_wide,
        )
        .iter()
        .collect()
    }
}

/// The scene's bounding sphere (centre of the box, half its diagonal), never
/// of zero radius.
pub fn bounding_sphere(scene: &Scene) -> (glam::Vec3, f32) {
    let (lo, hi) = scene.bounds();
    let c = (lo + hi) * 0.5;
    let r = ((hi - lo) * 0.5).length();
    let r = if r > 0.0 && r.is_finite() {
        r
    } else {
        c.abs().max_element().max(1.0) * 1e-3
    };
    (c, r)
}

/// Runs the whole precompute. `progress` receives phase starts, ticks and
/// ends (see [`Progress`]). The same as [`prepare`], then
/// [`Prepared::first_pass`] over every cell, then [`Prepared::finish`].
pub fn bake(
    scene: &Scene,
    params: &BakeParams,
    progress: &dyn Progress,
) -> Result<BakeOutput, BakeError> {
    let mut prepared = prepare(scene, params, progress)?;
    let first = prepared.first_pass(scene, params, Shard::ALL, progress)?;
    prepared.finish(params, first, progress)
}

/// What the bake computes before the light sets: the BVH, VPLs and cells.
/// Every shard of a sharded bake, and its merge, compute it identically.
pub struct Prepared {
    /// The BVH over the scene's triangles.
    pub bvh: BvhData,
    /// Emitting triangles with their power CDF.
    pub emitters: Vec<Emitter>,
    /// Their groups, for the cells' emitter tables.
    pub emitter_groups: Vec<u32>,
    /// Virtual point lights in Morton order of position.
    pub vpls: Vec<Vpl>,
    /// The cells and their sample points.
    pub cells: cells::CellSet,
    /// The scene's bounding sphere.
    pub center: glam::Vec3,
    /// Its radius.
    pub radius: f32,
    /// The figures so far (VPLs and cells).
    pub figures: BTreeMap<String, f64>,
    /// Seconds per phase so far.
    pub timings: BTreeMap<&'static str, f64>,
    /// The light paths traced (given, or chosen from the scene).
    pub light_paths: u64,
}

/// The BVH, VPLs and cells of a bake (the phases before the light sets).
pub fn prepare(
    scene: &Scene,
    params: &BakeParams,
    progress: &dyn Progress,
) -> Result<Prepared, BakeError> {
    check_inputs(scene, params)?;
    let emitters = scene.emitters();
    let mut stats = BTreeMap::new();
    let mut timings = BTreeMap::new();

    let t = Instant::now();
    progress.phase("bvh", 1);
    let bvh = build_bvh(&scene.triangles);
    progress.done();
    timings.insert("bvh", t.elapsed().as_secs_f64());
    let tracer = Tracer::new(&bvh.nodes, &bvh.packs, &scene.triangles)?;
    let (center, radius) = bounding_sphere(scene);

    let t = Instant::now();
    let light_paths = match params.light_paths {
        Some(n) => n,
        None => {
            progress.phase("budget", 1);
            let b = budget::light_paths(scene, &emitters, &tracer, center, radius, params);
            progress.done();
            stats.insert("budget_visible_per_path".into(), b.visible_per_path);
            stats.insert("budget_lit_points".into(), b.lit_points as f64);
            stats.insert("budget_wanted_paths".into(), b.wanted as f64);
            b.light_paths
        }
    };
    stats.insert("light_paths".into(), light_paths as f64);
    let params = &BakeParams {
        light_paths: Some(light_paths),
        ..params.clone()
    };
    let vpls = vpl::generate(scene, &emitters, &tracer, params, progress);
    timings.insert("vpls", t.elapsed().as_secs_f64());
    let emitter_groups =
        lls_core::scene::emitter_groups(&emitters, &scene.triangles, light_paths, radius);
    stats.insert("emitters".into(), emitters.len() as f64);
    stats.insert("emitter_groups".into(), emitter_groups.len() as f64);
    let on_light = vpls
        .iter()
        .filter(|v| v.kind == lls_core::records::VPL_ON_LIGHT)
        .count();
    stats.insert("vpls".into(), vpls.len() as f64);
    stats.insert("vpls_on_lights".into(), on_light as f64);
    stats.insert("vpls_bounced".into(), (vpls.len() - on_light) as f64);

    let t = Instant::now();
    let cellset = cells::build(scene, &tracer, center, radius, params, progress);
    timings.insert("cells", t.elapsed().as_secs_f64());
    cellset.add_stats(&mut stats);
    Ok(Prepared {
        bvh,
        emitters,
        emitter_groups,
        vpls,
        cells: cellset,
        center,
        radius,
        figures: stats,
        timings,
        light_paths,
    })
}

impl Prepared {
    /// What the user should hear about the scene's light before the long
    /// phases: a light whose paths all leave the scene without meeting a
    /// surface (every emitter's front face, the side its vertices wind
    /// counter-clockwise on, facing away from the geometry, or a scene open
    /// on the emitters' side) renders nothing but the emitters themselves.
    pub fn warnings(&self) -> Vec<String> {
        let figure = |k: &str| self.figures.get(k).copied().unwrap_or(0.0);
        let mut out = Vec::new();
        if self.light_paths > 0 && figure("vpls_bounced") == 0.0 {
            out.push(format!(
                "none of the {} light paths met a surface after leaving its emitter: an \
                 emitter lights only the side its vertices wind counter-clockwise on (its \
                 front); do the emitters face the scene?",
                self.light_paths
            ));
        }
        out
    }

    /// The light sets' first pass over `shard`'s cells (the expensive part
    /// of the bake, see [`lightsets::first_pass`]).
    pub fn first_pass(
        &mut self,
        scene: &Scene,
        params: &BakeParams,
        shard: Shard,
        progress: &dyn Progress,
    ) -> Result<FirstPass, BakeError> {
        let t = Instant::now();
        let tracer = Tracer::new(&self.bvh.nodes, &self.bvh.packs, &scene.triangles)?;
        let first = lightsets::first_pass(
            &tracer,
            &self.vpls,
            &self.cells,
            self.radius,
            params,
            shard,
            progress,
        );
        self.timings
            .insert("lightsets_first_pass", t.elapsed().as_secs_f64());
        Ok(first)
    }

    /// The bake's output from every cell's first pass (one machine's, or
    /// the merged shards'): dilation, cuts and entries.
    pub fn finish(
        self,
        params: &BakeParams,
        first: FirstPass,
        progress: &dyn Progress,
    ) -> Result<BakeOutput, BakeError> {
        let Prepared {
            bvh,
            emitters,
            emitter_groups,
            vpls,
            cells: cellset,
            center,
            radius,
            figures: mut stats,
            mut timings,
            light_paths,
        } = self;
        let t = Instant::now();
        let sets = lightsets::finish(
            first,
            &vpls,
            (&emitters, &emitter_groups),
            &cellset,
            radius,
            params,
            progress,
        )
        .map_err(|e| BakeError::Shards(e.to_string()))?;
        let finish_s = t.elapsed().as_secs_f64();
        timings.insert("lightsets_finish", finish_s);
        let first_s = timings.get("lightsets_first_pass").copied().unwrap_or(0.0);
        timings.insert("lightsets", first_s + finish_s);
        sets.add_stats(&mut stats);
        // The partly visible entries as the cache stores them, cell after
        // cell (the cells' ranges already index them in this order).
        let (mut packed, mut bases, mut wide) = (
            Vec::with_capacity(sets.partials.len()),
            Vec::with_capacity(sets.blocks.len()),
            Vec::new(),
        );
        for c in &sets.cells {
            let first = c.partial_first as usize;
            assert_eq!(first, packed.len(), "cells in entry order");
            assert_eq!(c.block_first as usize, bases.len(), "cells in block order");
            let entries = &sets.partials[first..first + c.n_partial as usize];
            pack_partials(entries, &mut packed, &mut bases, &mut wide);
        }
        Ok(BakeOutput {
            bvh,
            emitters,
            vpls,
            ssps: cellset.ssps,
            kd_nodes: cellset.kd_nodes,
            frame: BakedFrame {
                rule: cellset.rule,
                cell_reach: CELL_REACH,
                scene_center: center.to_array(),
                scene_radius: radius,
                fallback_clamp: median_clamp(&sets.cells, radius, |c| c.clamp),
                fallback_light_clamp: median_clamp(&sets.cells, radius, |c| c.light_clamp),
                direct_from_emitters: params.direct_from_emitters,
            },
            cells: sets.cells,
            cut_aggregates: sets.aggregates,
            cell_cuts: sets.cuts,
            cell_partials: packed,
            partial_bases: bases,
            partial_wide: wide,
            cell_emitters: sets.emitters,
            cell_far: sets.cell_far,
            partial_blocks: sets.blocks,
            partial_within: sets.within,
            cell_seen: sets.seen,
            emitter_groups,
            figures: stats,
            timings,
            light_paths,
        })
    }

    /// A hash of everything the first pass reads besides the scene and the
    /// parameters (BVH, VPLs, cells and their samples): every shard of a
    /// bake and its merge must compute the same, and a build that rounds
    /// differently (such as `make native`) would not.
    pub fn inputs_hash(&self) -> u64 {
        let mut h = xxhash_rust::xxh3::Xxh3::new();
        let mut put = |b: &[u8]| {
            h.update(&(b.len() as u64).to_le_bytes());
            h.update(b);
        };
        put(bytemuck::cast_slice(&self.bvh.nodes));
        put(bytemuck::cast_slice(&self.bvh.packs));
        put(bytemuck::cast_slice(&self.emitters));
        put(bytemuck::cast_slice(&self.vpls));
        put(bytemuck::cast_slice(&self.cells.ssps));
        put(bytemuck::cast_slice(&self.cells.kd_nodes));
        put(bytemuck::cast_slice(&self.cells.offsets));
        let mut pts = Vec::with_capacity(10 * (self.cells.samples.len() + self.cells.ssps.len()));
        for x in self.cells.ssp_points.iter().chain(&self.cells.samples) {
            let p = &x.point;
            for v in [p.p, p.p_err, p.ng, x.normal] {
                pts.extend(v.to_array().map(f32::to_bits));
            }
            pts.push(p.triangle);
        }
        put(bytemuck::cast_slice(&pts));
        h.digest()
    }
}

/// The checks [`bake`] and [`prepare`] make before any work: the scene
/// has triangles and a light, and the parameters are in range.
pub fn check_inputs(scene: &Scene, params: &BakeParams) -> Result<(), BakeError> {
    if scene.triangles.is_empty() {
        return Err(BakeError::EmptyScene);
    }
    check_params(params)?;
    if scene.emitters().is_empty() {
        return Err(BakeError::NoLight);
    }
    Ok(())
}

fn check_params(p: &BakeParams) -> Result<(), BakeError> {
    let bad = |name, why: &str| {
        Err(BakeError::BadParam {
            name,
            why: why.to_string(),
        })
    };
    if p.light_paths == Some(0) {
        return bad("--light-paths", "must be at least 1");
    }
    if p.light_paths.is_some_and(|n| n > (1 << 32)) {
        return bad("--light-paths", "must be at most 2^32");
    }
    if p.cells == 0 {
        return bad("--cells", "must be at least 1");
    }
    if p.cell_samples == 0 {
        return bad("--cell-samples", "must be at least 1");
    }
    if u64::from(p.cells) * u64::from(p.cell_samples) > 1 << 31 {
        return bad("--cell-samples", "cells x cell samples must be below 2^31");
    }
    if !(p.normal_cos > -1.0 && p.normal_cos <= 1.0) {
        return bad("--normal-cos", "must be in (-1, 1]");
    }
    if !(p.plane_slope >= 0.0 && p.plane_slope.is_finite()) {
        return bad("plane_slope", "must be finite and >= 0");
    }
    if !(p.max_dist_spacings > 0.0 && p.max_dist_spacings.is_finite()) {
        return bad("max_dist_spacings", "must be finite and > 0");
    }
    if !(p.cut_error >= 0.0 && p.cut_error < 1.0) {
        return bad("--cut-error", "must be in [0, 1)");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use lls_core::obj::load_obj;
    use lls_core::progress::Silent;

    fn cornell() -> Scene {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../scenes/cornell-box/cornell.obj");
        load_obj(&p).unwrap().0
    }

    fn small() -> BakeParams {
        BakeParams {
            light_paths: Some(64),
            cells: 256,
            cell_samples: 8,
            ..BakeParams::default()
        }
    }

    /// Shards' first passes, through their records (as a partial file
    /// stores them) and merged, finish to exactly the one-machine bake.
    #[test]
    fn sharded_first_passes_merge_to_the_whole_bake() {
        let scene = cornell();
        let params = small();
        let whole = bake(&scene, &params, &Silent).unwrap();
        let mut prepared = prepare(&scene, &params, &Silent).unwrap();
        let n = prepared.cells.ssps.len();
        let mut parts = Vec::new();
        let mut counters = lightsets::Counters::default();
        for i in (0..3).rev() {
            let first = prepared
                .first_pass(&scene, &params, Shard::new(i, 3).unwrap(), &Silent)
                .unwrap();
            assert!(first.cells().iter().all(|&c| c % 3 == i));
            counters.add(first.counters());
            let back = FirstPass::from_records(&first.to_records(), *first.counters()).unwrap();
            assert_eq!(back.to_records(), first.to_records());
            parts.push(back);
        }
        let again = prepare(&scene, &params, &Silent).unwrap();
        assert_eq!(again.inputs_hash(), prepared.inputs_hash());
        let merged = FirstPass::merge(parts, n).unwrap();
        assert_eq!(merged.counters(), &counters);
        let out = prepared.finish(&params, merged, &Silent).unwrap();
        assert_eq!(out.figures, whole.figures);
        assert_eq!(out.vpls, whole.vpls);
        assert_eq!(out.ssps, whole.ssps);
        assert_eq!(out.kd_nodes, whole.kd_nodes);
        assert_eq!(out.cells, whole.cells);
        assert_eq!(out.cut_aggregates, whole.cut_aggregates);
        assert_eq!(out.cell_cuts, whole.cell_cuts);
        assert_eq!(out.cell_partials, whole.cell_partials);
        assert_eq!(out.partial_bases, whole.partial_bases);
        assert_eq!(out.partial_wide, whole.partial_wide);
        assert_eq!(out.frame, whole.frame);
    }

    #[test]
    fn the_cuts_aggregates_are_stored_once_and_all_used() {
        let scene = cornell();
        let out = bake(&scene, &small(), &Silent).unwrap();
        let n_vpls = out.vpls.len();
        assert!(!out.cut_aggregates.is_empty());
        let mut seen = std::collections::BTreeSet::new();
        for a in &out.cut_aggregates {
            let key: [u32; 14] = bytemuck::cast(*a);
            assert!(seen.insert(key), "{a:?} stored twice");
        }
        let mut used = vec![0u32; out.cut_aggregates.len()];
        for e in &out.cell_cuts {
            if let Some(k) = (e.node as usize).checked_sub(n_vpls) {
                used[k] += 1;
            }
        }
        assert!(used.iter().all(|&u| u > 0), "an aggregate no cut uses");
        // Shared by cells: fewer aggregates than the cuts' references.
        let refs: u32 = used.iter().sum();
        assert!(
            (out.cut_aggregates.len() as u32) * 2 < refs,
            "{} aggregates for {refs} references",
            out.cut_aggregates.len()
        );
    }

    #[test]
    fn incomplete_first_passes_are_refused() {
        let scene = cornell();
        let params = small();
        let mut prepared = prepare(&scene, &params, &Silent).unwrap();
        let n = prepared.cells.ssps.len();
        let a = prepared
            .first_pass(&scene, &params, Shard::new(0, 2).unwrap(), &Silent)
            .unwrap();
        let b = FirstPass::from_records(&a.to_records(), *a.counters()).unwrap();
        let e = FirstPass::merge(vec![a], n).err().unwrap();
        assert_eq!(e.to_string(), "cell 1 missing");
        let c = FirstPass::from_records(&b.to_records(), *b.counters()).unwrap();
        let e = FirstPass::merge(vec![b, c], n).err().unwrap();
        assert_eq!(e.to_string(), "cell 0 appears twice");
        let half = prepared
            .first_pass(&scene, &params, Shard::new(1, 2).unwrap(), &Silent)
            .unwrap();
        let e = prepared.finish(&params, half, &Silent).err().unwrap();
        assert!(
            e.to_string().starts_with("shards: the first pass covers"),
            "{e}"
        );
        assert_eq!(Shard::new(2, 2), None);
        assert_eq!(
            Shard::new(1, 3).unwrap().cells(7).collect::<Vec<_>>(),
            [1, 4]
        );
    }

    #[test]
    fn parameters_round_trip_through_their_record() {
        let p = BakeParams {
            normal_cos: 0.123_456_79,
            cut_error: 0.1,
            dilate: false,
            brute_force: true,
            seed: u64::MAX,
            ..small()
        };
        let r = p.to_record();
        assert_eq!(r["--no-dilate"], "true");
        assert_eq!(BakeParams::from_record(&r).unwrap(), p);
        let mut missing = r.clone();
        missing.remove("--seed");
        let e = BakeParams::from_record(&missing).unwrap_err().to_string();
        assert_eq!(e, "bad parameter --seed: missing");
        let mut extra = r.clone();
        extra.insert("--colour".into(), "red".into());
        assert!(BakeParams::from_record(&extra).is_err());
        let mut bad = r;
        bad.insert("--cells".into(), "0".into());
        let e = BakeParams::from_record(&bad).unwrap_err().to_string();
        assert_eq!(e, "bad parameter --cells: must be at least 1");
    }
}
