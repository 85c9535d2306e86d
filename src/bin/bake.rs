//! `bake`: scene in, local-light-set cache out.
#![forbid(unsafe_code)]

use anyhow::{Context, Result, bail};
use clap::Parser;
use lls::progress::Bars;
use lls_bake::lightsets::Counters;
use lls_bake::memory::{Job, MemoryEstimate, memory_estimate_for};
use lls_bake::{BakeOutput, BakeParams, FirstPass, Prepared, Shard};
use lls_cache::{
    CacheMeta, PartMeta, check_parts, hash_files, read_part, read_part_meta, write_cache,
    write_part,
};
use lls_core::obj::load_obj;
use lls_core::scene::Scene;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Bake a scene's virtual point lights, cells and local light sets into a
/// cache that `render` maps.
///
/// The defaults were chosen from the measured time/error front
/// (BENCHMARKS.md): on the Cornell box they give about 3000 VPLs and 8192
/// cells of about 25 samples.
///
/// A sharded bake: `bake SCENE -o PART --shard I/N` for every I in 0..N
/// (each on any machine), then `bake merge PART... -o CACHE`, which writes
/// the same bytes as the one-machine bake (see `bake merge --help`).
/// `bake --direct`: where direct light comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Direct {
    /// Render samples the emitters each cell sees.
    Emitters,
    /// The VPLs on lights (pure instant radiosity).
    Vpls,
}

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
    /// 8000 VPLs (a pilot of 256 paths measures how many a point sees per
    /// path), within 2e8 (cell, VPL) pairs, but at least 500 within 8e8.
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
    /// Where direct light comes from: `emitters` (render samples the
    /// emitters each cell sees, next-event estimation; the cells' light
    /// sets leave the VPLs on lights out) or `vpls` (the VPLs on lights,
    /// like every other VPL: the sketch's pure instant radiosity).
    #[arg(long, value_enum, default_value_t = Direct::Emitters)]
    direct: Direct,
    /// Seed of every random decision.
    #[arg(long, default_value_t = BakeParams::default().seed)]
    seed: u64,
    /// Worker threads (default: the CPUs this job may use, which follows
    /// its CPU affinity and cgroup quota; at most 4x that). The cache does
    /// not depend on it.
    #[arg(short = 'j', long)]
    threads: Option<usize>,
    /// Also write the summary as JSON here.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Do shard I of N of the light sets' first pass (the cells c with
    /// c % N == I) and write it to -o as a partial file for `bake merge`.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Refuse the bake if its estimated peak memory exceeds SIZE (e.g.
    /// 512M, 8G). Default: what the machine has available (MemAvailable,
    /// the cgroup limit, ulimit -v).
    #[arg(long, value_name = "SIZE")]
    max_memory: Option<String>,
}

/// Merge the partial files of a sharded bake (`bake SCENE -o PART --shard
/// I/N`, one per shard) into the cache the one-machine bake writes, byte
/// for byte: dilation and cuts over all cells' first passes.
///
/// The parts must come from one bake (same program, scene, parameters and
/// shard count), each shard exactly once; otherwise the merge names the
/// offending part and writes nothing. The scene is read again (the VPLs,
/// cells and BVH are recomputed, as every shard did).
#[derive(Parser, Debug)]
#[command(name = "bake merge", version)]
struct MergeArgs {
    /// The partial files, one per shard, in any order.
    #[arg(required = true)]
    parts: Vec<PathBuf>,
    /// Where to write the cache (written to a temporary file, then renamed).
    #[arg(short, long)]
    output: PathBuf,
    /// The scene, if not where the parts say it was when the shards ran (its
    /// content must be the same).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Worker threads (as for the bake).
    #[arg(short = 'j', long)]
    threads: Option<usize>,
    /// Also write the summary as JSON here.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Refuse the merge if its estimated peak memory exceeds SIZE.
    #[arg(long, value_name = "SIZE")]
    max_memory: Option<String>,
}

fn main() {
    lls::main_with("bake", || {
        let mut argv: Vec<std::ffi::OsString> = std::env::args_os().collect();
        if argv.get(1).is_some_and(|a| a == "merge") {
            argv.remove(1);
            argv[0] = "bake merge".into();
            merge(MergeArgs::parse_from(argv))
        } else {
            run(Args::parse_from(argv))
        }
    });
}

fn producer() -> String {
    format!("lls {}", env!("CARGO_PKG_VERSION"))
}

/// Parses `--shard I/N`.
fn parse_shard(text: &str) -> Result<Shard> {
    let parsed = text.split_once('/').and_then(|(i, n)| {
        let i: u32 = i.trim().parse().ok()?;
        let n: u32 = n.trim().parse().ok()?;
        Some((i, n))
    });
    let Some((i, n)) = parsed else {
        bail!("--shard {text}: expected I/N, e.g. 0/4");
    };
    if n == 0 || n > 1 << 16 {
        bail!("--shard {text}: N must be 1 to 65536");
    }
    Shard::new(i, n).with_context(|| format!("--shard {text}: I must be below N (0 to {})", n - 1))
}

/// Prints the estimate and refuses what cannot fit; returns the figures
/// for the stats.
fn check_memory(est: &MemoryEstimate, max_memory: Option<&str>) -> Result<BTreeMap<String, f64>> {
    let limit = lls::memory_limit(max_memory)?;
    let what = format!(
        "about {} VPLs, {} cells of {} sample points, {} kept light-set pairs",
        est.vpls, est.cells, est.samples, est.pairs
    );
    eprintln!(
        "memory: estimated peak {} ({what}); limit {}",
        lls::format_bytes(est.peak),
        limit.as_ref().map_or("unknown".into(), |l| format!(
            "{} {}",
            lls::format_bytes(l.bytes),
            l.source
        ))
    );
    let lower = est.flags_to_lower(limit.as_ref().map_or(u64::MAX, |l| l.bytes));
    lls::check_memory(est.peak, &what, limit.as_ref(), &lower)?;
    Ok(BTreeMap::from([
        ("memory_estimate_bytes".to_string(), est.peak as f64),
        ("memory_estimate_vpls".to_string(), est.vpls as f64),
        ("memory_estimate_pairs".to_string(), est.pairs as f64),
        ("memory_probe_share".to_string(), est.probe_share),
        ("memory_probe_near_share".to_string(), est.probe_near_share),
    ]))
}

fn run(args: Args) -> Result<()> {
    let threads = lls::set_threads(args.threads)?;
    let shard = args.shard.as_deref().map(parse_shard).transpose()?;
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
        direct_from_emitters: args.direct == Direct::Emitters,
        ..BakeParams::default()
    };
    let in_scene = || format!("{}", args.scene.display());
    lls_bake::check_inputs(&scene, &params).with_context(in_scene)?;
    let job = shard.map_or(Job::Whole, Job::Shard);
    let estimate = check_memory(
        &memory_estimate_for(&scene, &params, job),
        args.max_memory.as_deref(),
    )?;
    let scene_name = args
        .scene
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let bars = Bars::phases();
    let mut prepared = lls_bake::prepare(&scene, &params, &bars).with_context(in_scene)?;
    for w in prepared.warnings() {
        eprintln!("bake: warning: {}: {w}", args.scene.display());
    }
    let shard_all = shard.unwrap_or(Shard::ALL);
    let first = prepared
        .first_pass(&scene, &params, shard_all, &bars)
        .with_context(in_scene)?;
    let mut extra = estimate;
    extra.insert("threads".to_string(), threads as f64);
    extra.insert("time_load_s".into(), load_s);
    if let Some(shard) = shard {
        let scene_path = std::fs::canonicalize(&args.scene).unwrap_or_else(|_| args.scene.clone());
        return write_shard(
            &args,
            shard,
            &prepared,
            &first,
            PartMeta {
                producer: producer(),
                scene_name,
                scene_path: scene_path.to_string_lossy().into_owned(),
                scene_hash,
                params: params.to_record(),
                shard_index: shard.index(),
                shard_count: shard.count(),
                cells: prepared.cells.ssps.len() as u64,
                vpls: prepared.vpls.len() as u64,
                inputs_hash: prepared.inputs_hash(),
                counters: BTreeMap::new(),
            },
            extra,
            t0,
        );
    }
    let out = prepared
        .finish(&params, first, &bars)
        .with_context(in_scene)?;
    let meta = cache_meta(&params, scene_name, scene_hash, &out);
    write_output(
        &args.output,
        args.stats.as_deref(),
        &scene,
        &meta,
        &out,
        extra,
        t0,
    )
}

/// The cache's metadata: the same for a one-machine bake and a merge.
fn cache_meta(
    params: &BakeParams,
    scene_name: String,
    scene_hash: u64,
    out: &BakeOutput,
) -> CacheMeta {
    CacheMeta {
        producer: producer(),
        scene_name,
        scene_hash,
        seed: params.seed,
        light_paths: out.light_paths,
        max_bounces: params.max_bounces,
        cells: params.cells,
        cell_samples: params.cell_samples,
        cut_error: params.cut_error,
        stats: out.figures.clone(),
    }
}

/// Writes the cache, prints the summary and writes the stats.
fn write_output(
    output: &Path,
    stats_path: Option<&Path>,
    scene: &Scene,
    meta: &CacheMeta,
    out: &BakeOutput,
    extra: BTreeMap<String, f64>,
    t0: Instant,
) -> Result<()> {
    let t = Instant::now();
    let size = write_cache(output, meta, &out.baked(scene))?;
    // The figures, then the timings (which stay out of the cache) as
    // `time_<phase>_s`.
    let mut stats = out.figures.clone();
    let timings = out
        .timings
        .iter()
        .map(|(k, v)| (*k, *v))
        .chain([("write", t.elapsed().as_secs_f64())]);
    for (phase, s) in timings {
        stats.insert(format!("time_{phase}_s"), s);
    }
    stats.extend(extra);
    stats.insert("cache_bytes".into(), size as f64);
    stats.insert("time_total_s".into(), t0.elapsed().as_secs_f64());
    stats.insert(
        "peak_resident_bytes".into(),
        lls::peak_resident_bytes() as f64,
    );
    print_summary(output, &stats);
    write_stats(stats_path, &stats)
}

fn write_stats(path: Option<&Path>, stats: &BTreeMap<String, f64>) -> Result<()> {
    if let Some(p) = path {
        let text = serde_json::to_string_pretty(stats)?;
        std::fs::write(p, text).with_context(|| format!("{}: cannot write stats", p.display()))?;
    }
    Ok(())
}

/// Writes a shard's partial file and prints what it did.
fn write_shard(
    args: &Args,
    shard: Shard,
    prepared: &Prepared,
    first: &FirstPass,
    mut meta: PartMeta,
    mut stats: BTreeMap<String, f64>,
    t0: Instant,
) -> Result<()> {
    meta.counters = first
        .counters()
        .fields()
        .iter()
        .map(|&(k, v)| (k.to_string(), v))
        .collect();
    let t = Instant::now();
    let records = first.to_records();
    let size = write_part(&args.output, &meta, &records)?;
    for (phase, s) in prepared.timings.iter().map(|(k, v)| (*k, *v)) {
        stats.insert(format!("time_{phase}_s"), s);
    }
    stats.insert("time_write_s".into(), t.elapsed().as_secs_f64());
    stats.insert("time_total_s".into(), t0.elapsed().as_secs_f64());
    stats.insert("part_bytes".into(), size as f64);
    stats.insert("shard_cells".into(), records.cells.len() as f64);
    stats.insert("cells".into(), meta.cells as f64);
    stats.insert("vpls".into(), meta.vpls as f64);
    for (k, v) in first.counters().fields() {
        stats.insert(format!("first_pass_{k}"), v as f64);
    }
    stats.insert(
        "peak_resident_bytes".into(),
        lls::peak_resident_bytes() as f64,
    );
    let g = |k: &str| stats.get(k).copied().unwrap_or(0.0);
    println!(
        "part       {} (shard {}/{})",
        args.output.display(),
        shard.index(),
        shard.count()
    );
    println!(
        "cells      {} of {} cells, {} VPLs; {} fully and {} partly visible pairs, {} shadow rays",
        records.cells.len(),
        meta.cells,
        meta.vpls,
        records.full.len(),
        records.partial.len(),
        first.counters().shadow_rays
    );
    println!(
        "time       load {:.2} s, bvh {:.2} s, vpls {:.2} s, cells {:.2} s, light sets (first pass) {:.2} s, write {:.2} s, total {:.2} s",
        g("time_load_s"),
        g("time_bvh_s"),
        g("time_vpls_s"),
        g("time_cells_s"),
        g("time_lightsets_first_pass_s"),
        g("time_write_s"),
        g("time_total_s")
    );
    println!("size       {:.2} MiB", size as f64 / (1024.0 * 1024.0));
    write_stats(args.stats.as_deref(), &stats)
}

/// `bake merge`: checks the parts, recomputes what every shard computed,
/// puts the first passes together, finishes and writes the cache.
fn merge(args: MergeArgs) -> Result<()> {
    let threads = lls::set_threads(args.threads)?;
    let t0 = Instant::now();
    // Every part read and validated, and the set checked, before any work.
    let metas = args
        .parts
        .iter()
        .map(|p| Ok((p.clone(), read_part_meta(p)?)))
        .collect::<Result<Vec<_>>>()?;
    check_parts(&metas)?;
    let (first_path, first) = &metas[0];
    let part = |p: &Path| p.display().to_string();
    if first.producer != producer() {
        bail!(
            "{}: made by {}; merge it with that build (this is {})",
            first_path.display(),
            first.producer,
            producer()
        );
    }
    let scene_path = args
        .scene
        .clone()
        .unwrap_or_else(|| PathBuf::from(&first.scene_path));
    let (scene, report) = load_obj(&scene_path)?;
    for w in &report.warnings {
        eprintln!("bake: warning: {w}");
    }
    if hash_files(&report.files)? != first.scene_hash {
        bail!(
            "{}: not the scene the parts were baked from (its content differs); give that one with --scene",
            scene_path.display()
        );
    }
    let load_s = t0.elapsed().as_secs_f64();
    let params = BakeParams::from_record(&first.params).with_context(|| part(first_path))?;
    let counters = metas
        .iter()
        .map(|(p, m)| {
            Counters::from_fields(&m.counters)
                .with_context(|| format!("{}: counters missing or unknown", p.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let entries: u64 = counters
        .iter()
        .map(|c| c.pairs_full + c.pairs_partial)
        .sum();
    let est = memory_estimate_for(
        &scene,
        &params,
        Job::Merge {
            entries,
            vpls: first.vpls,
            cells: first.cells,
        },
    );
    let estimate = check_memory(&est, args.max_memory.as_deref())?;
    let in_scene = || scene_path.display().to_string();
    let bars = Bars::phases();
    let prepared = lls_bake::prepare(&scene, &params, &bars).with_context(in_scene)?;
    let mine = (
        prepared.cells.ssps.len() as u64,
        prepared.vpls.len() as u64,
        prepared.inputs_hash(),
    );
    if mine != (first.cells, first.vpls, first.inputs_hash) {
        bail!(
            "{}: its shards computed {} cells and {} VPLs (inputs {:016x}), this build {} and {} ({:016x}) from the same scene and parameters: merge with the build that baked the shards",
            first_path.display(),
            first.cells,
            first.vpls,
            first.inputs_hash,
            mine.0,
            mine.1,
            mine.2
        );
    }
    let t = Instant::now();
    let mut passes = Vec::with_capacity(metas.len());
    for ((path, _), c) in metas.iter().zip(counters) {
        let p = read_part(path)?;
        passes.push(FirstPass::from_records(&p.records, c).with_context(|| part(path))?);
    }
    let n = prepared.cells.ssps.len();
    let merged = FirstPass::merge(passes, n).context("the parts")?;
    let read_s = t.elapsed().as_secs_f64();
    let out = prepared
        .finish(&params, merged, &bars)
        .with_context(in_scene)?;
    let meta = cache_meta(&params, first.scene_name.clone(), first.scene_hash, &out);
    let mut extra = estimate;
    extra.extend([
        ("threads".to_string(), threads as f64),
        ("time_load_s".to_string(), load_s),
        ("time_read_parts_s".to_string(), read_s),
        ("parts".to_string(), metas.len() as f64),
    ]);
    write_output(
        &args.output,
        args.stats.as_deref(),
        &scene,
        &meta,
        &out,
        extra,
        t0,
    )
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
                " (chosen: a lit point sees {:.2} VPLs per path, about {:.0} with these; the rule aims at {} within {:.0e} cell-VPL pairs ({} paths would give it), and at least {} within {:.0e})",
                g("budget_visible_per_path"),
                g("budget_visible_per_path") * g("light_paths"),
                lls_bake::budget::VISIBLE_TARGET,
                lls_bake::budget::PAIR_BUDGET,
                g("budget_wanted_paths"),
                lls_bake::budget::VISIBLE_FLOOR,
                lls_bake::budget::FLOOR_PAIR_BUDGET,
            )
        } else {
            String::new()
        }
    );
    println!(
        "emitters   {} triangles in {} groups (what the cells' emitter tables weigh)",
        g("emitters"),
        g("emitter_groups"),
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
    use lls_core::records::{CellInfo, CutEntry, KdNode, PackedPartial, Ssp};
    let per_cell = (size_of::<CellInfo>() + size_of::<Ssp>() + size_of::<KdNode>()) as f64;
    // As stored: a packed entry and its within-block weight, and per block
    // of entries its CDF value and base.
    let set_bytes = g("cut_entries") * size_of::<CutEntry>() as f64
        + g("partial_entries") * (size_of::<PackedPartial>() + 1) as f64
        + g("partial_blocks") * 8.0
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
