//! `bake`: scene in, local-light-set cache out.
#![forbid(unsafe_code)]

use anyhow::{Context, Result};
use clap::Parser;
use lls::progress::Bars;
use lls_bake::{BakeParams, bake};
use lls_cache::{CacheMeta, hash_files, write_cache};
use lls_core::obj::load_obj;
use std::path::PathBuf;
use std::time::Instant;

/// Bake a scene's virtual point lights, cells and local light sets into a
/// cache that `render` maps.
///
/// The defaults were chosen from the measured time/error front
/// (BENCHMARKS.md): on the Cornell box they give about 3000 VPLs and 8192
/// cells of about 25 samples.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// The scene: a Wavefront OBJ (with its MTL files beside it).
    scene: PathBuf,
    /// Where to write the cache (written to a temporary file, then renamed).
    #[arg(short, long)]
    output: PathBuf,
    /// Light paths; each leaves one VPL on a light and one per bounce.
    /// Default: chosen from the scene, so that every lit point sees about
    /// a thousand VPLs (a pilot of 256 paths measures how many a point sees
    /// per path), within a budget of 1e8 (cell, VPL) pairs.
    #[arg(long)]
    light_paths: Option<u64>,
    /// Most bounces (reflector VPLs) per light path.
    #[arg(long, default_value_t = BakeParams::default().max_bounces)]
    max_bounces: u32,
    /// Number of cells (surface sampling points).
    #[arg(long, default_value_t = BakeParams::default().cells)]
    cells: u32,
    /// Mean sample points per cell, the SSP included (the sketch: 25).
    #[arg(long, default_value_t = BakeParams::default().cell_samples)]
    cell_samples: u32,
    /// Cells with fewer samples get no light set (render tests all VPLs there).
    #[arg(long, default_value_t = BakeParams::default().min_cell_samples)]
    min_cell_samples: u32,
    /// Minimum cosine between a point's normal and its cell's.
    #[arg(long, default_value_t = BakeParams::default().normal_cos)]
    normal_cos: f32,
    /// Trace every visibility ray through the BVH: no shaft queries, no
    /// occluder cache, no cluster culling (the same light sets, slower; for
    /// measurement).
    #[arg(long)]
    brute_force: bool,
    /// Cut error: each cluster of VPLs a cell's cut sums as one matches its
    /// VPLs' exact sum to within this share of the cell's total light (0:
    /// every fully visible VPL summed alone, exact).
    #[arg(long, default_value_t = BakeParams::default().cut_error)]
    cut_error: f32,
    /// Keep each cell's sets as its own samples found them, instead of
    /// widening them by its neighbours' (fewer shadow rays in render, more
    /// misclassified VPLs: missing light and leaks).
    #[arg(long)]
    no_dilate: bool,
    /// Seed of every random decision.
    #[arg(long, default_value_t = BakeParams::default().seed)]
    seed: u64,
    /// Worker threads (default: all cores). The cache does not depend on it.
    #[arg(short = 'j', long)]
    threads: Option<usize>,
    /// Also write the summary as JSON here.
    #[arg(long)]
    stats: Option<PathBuf>,
}

fn main() {
    lls::main_with("bake", run);
}

fn run() -> Result<()> {
    let args = Args::parse();
    lls::set_threads(args.threads)?;
    let t0 = Instant::now();
    let (scene, report) = load_obj(&args.scene)?;
    for w in &report.warnings {
        eprintln!("bake: warning: {w}");
    }
    let load_s = t0.elapsed().as_secs_f64();
    eprintln!(
        "scene: {} triangles, {} materials ({} degenerate triangles dropped) in {load_s:.2} s",
        report.triangles, report.materials, report.degenerate_dropped
    );
    let scene_hash = hash_files(&report.files)?;
    let params = BakeParams {
        light_paths: args.light_paths,
        max_bounces: args.max_bounces,
        cells: args.cells,
        cell_samples: args.cell_samples,
        min_cell_samples: args.min_cell_samples,
        normal_cos: args.normal_cos,
        seed: args.seed,
        brute_force: args.brute_force,
        cut_error: args.cut_error,
        dilate: !args.no_dilate,
        ..BakeParams::default()
    };
    let out = bake(&scene, &params, &Bars::phases())
        .with_context(|| format!("{}", args.scene.display()))?;

    let t = Instant::now();
    let scene_name = args
        .scene
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let meta = CacheMeta {
        producer: format!("lls {}", env!("CARGO_PKG_VERSION")),
        scene_name,
        scene_hash,
        seed: params.seed,
        light_paths: out.light_paths,
        max_bounces: params.max_bounces,
        cells: params.cells,
        cell_samples: params.cell_samples,
        cut_error: params.cut_error,
        stats: out.figures.clone(),
    };
    let size = write_cache(&args.output, &meta, &out.baked(&scene))?;
    // The figures, then the timings (which stay out of the cache) as
    // `time_<phase>_s`.
    let mut stats = out.figures.clone();
    let timings = out
        .timings
        .iter()
        .map(|(k, v)| (*k, *v))
        .chain([("load", load_s), ("write", t.elapsed().as_secs_f64())]);
    for (phase, s) in timings {
        stats.insert(format!("time_{phase}_s"), s);
    }
    stats.insert("cache_bytes".into(), size as f64);
    stats.insert("time_total_s".into(), t0.elapsed().as_secs_f64());
    print_summary(&args.output, &stats);
    if let Some(p) = &args.stats {
        let text = serde_json::to_string_pretty(&stats)?;
        std::fs::write(p, text).with_context(|| format!("{}: cannot write stats", p.display()))?;
    }
    Ok(())
}

fn print_summary(path: &std::path::Path, s: &std::collections::BTreeMap<String, f64>) {
    let g = |k: &str| s.get(k).copied().unwrap_or(0.0);
    let cells = g("cells").max(1.0);
    println!("cache      {}", path.display());
    println!(
        "vpls       {} ({} on lights, {} bounced) from {} light paths{}",
        g("vpls"),
        g("vpls_on_lights"),
        g("vpls_bounced"),
        g("light_paths"),
        if s.contains_key("budget_wanted_paths") {
            format!(
                " (chosen: a lit point sees {:.2} VPLs per path; {} paths would give it {}, the budget of {:.0e} cell-VPL pairs allows {})",
                g("budget_visible_per_path"),
                g("budget_wanted_paths"),
                lls_bake::budget::VISIBLE_TARGET,
                lls_bake::budget::PAIR_BUDGET,
                g("light_paths")
            )
        } else {
            String::new()
        }
    );
    println!(
        "cells      {} ({} added to cover missed surfaces, {} without a light set), samples per cell mean {:.1} min {} max {}, {} unassigned",
        g("cells"),
        g("cells_for_coverage"),
        g("cells_without_set"),
        g("samples_per_cell_mean"),
        g("samples_per_cell_min"),
        g("samples_per_cell_max"),
        g("samples_unassigned")
    );
    println!(
        "pairs      fully visible {:.1}%, partly {:.1}%, invisible {:.1}% ({:.1}% culled without a ray)",
        100.0 * g("share_full"),
        100.0 * g("share_partial"),
        100.0 * g("share_invisible"),
        100.0 * g("pairs_culled")
            / (g("pairs_full") + g("pairs_partial") + g("pairs_invisible")).max(1.0)
    );
    println!(
        "rays       {} shadow rays ({:.1} per cell per VPL): {} traced through the BVH, the rest resolved by {} shaft queries ({} triangle tests; {} shafts too crowded)",
        g("shadow_rays"),
        g("shadow_rays") / (cells * g("vpls").max(1.0)),
        g("ray_traversals"),
        g("shaft_queries"),
        g("shaft_triangle_tests"),
        g("shaft_overflows")
    );
    println!(
        "time       load {:.2} s, bvh {:.2} s, vpls {:.2} s, cells {:.2} s, light sets {:.2} s, write {:.2} s, total {:.2} s",
        g("time_load_s"),
        g("time_bvh_s"),
        g("time_vpls_s"),
        g("time_cells_s"),
        g("time_lightsets_s"),
        g("time_write_s"),
        g("time_total_s")
    );
    use lls_core::records::{CellInfo, CutEntry, KdNode, PartialEntry, Ssp};
    let per_cell = (size_of::<CellInfo>() + size_of::<Ssp>() + size_of::<KdNode>()) as f64;
    let set_bytes = g("cut_entries") * size_of::<CutEntry>() as f64
        + g("partial_entries") * size_of::<PartialEntry>() as f64
        + cells * per_cell;
    println!(
        "sets       cuts of {:.1} nodes per cell for {:.1} fully visible VPLs, {:.1} partly visible VPLs per cell",
        g("cut_entries") / cells,
        g("cut_vpls") / cells,
        g("partial_entries") / cells
    );
    println!(
        "size       {:.2} MiB; light sets {:.0} bytes per cell",
        g("cache_bytes") / (1024.0 * 1024.0),
        set_bytes / cells
    );
}
