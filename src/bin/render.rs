//! `render`: map a baked cache and shade frames or whole walkthroughs.
#![forbid(unsafe_code)]

use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use lls::progress::Bars;
use lls_cache::{Cache, OpenOptions, hash_files};
use lls_core::camera::{Camera, CameraDesc, DEFAULT_IMAGE_SIDE};
use lls_core::image::{Image, compare, compare_blocks, dark_pixels};
use lls_render::walk::CameraPath;
use lls_render::{
    Counters, DEFAULT_GATHER_IS_SAMPLES, DEFAULT_GATHER_LIGHT_SAMPLES, DEFAULT_GATHER_SHADOW_RAYS,
    DEFAULT_LIGHT_SAMPLES, DEFAULT_SHADOW_RAYS, Mode, RenderOptions, Renderer, Sampler,
    default_clamp_scale,
};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ModeArg {
    /// Local light sets (the fast one).
    Lls,
    /// Every VPL shadow-tested (classic instant radiosity).
    AllVpls,
    /// Unbiased path tracing (ground truth).
    Path,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum SamplerArg {
    /// Independent random numbers per pixel.
    Random,
    /// Owen-scrambled Sobol points in screen-space order for each camera
    /// sample's first decisions (pixel position, emitter draws and gather
    /// ray at the camera hit, the path tracer's first bounce).
    Sobol,
}

/// Render frames (one camera, or a walkthrough) from a cache made by `bake`.
///
/// One frame: `render CACHE --camera CAM.json -o OUT.exr`.
/// A walkthrough: `render CACHE --path PATH.json --out-dir DIR [--frames A..B]`.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// The cache file written by `bake`.
    cache: PathBuf,
    /// Camera JSON of a single frame.
    #[arg(long, conflicts_with = "path", required_unless_present = "path")]
    camera: Option<PathBuf>,
    /// Output EXR of a single frame.
    #[arg(short, long, requires = "camera")]
    output: Option<PathBuf>,
    /// Walkthrough JSON (keyframes).
    #[arg(long, requires = "out_dir")]
    path: Option<PathBuf>,
    /// Folder for the walkthrough's frames (frame_0000.exr, .png, stats.json).
    #[arg(long)]
    out_dir: Option<PathBuf>,
    /// Sub-range of the walkthrough's frames, `A..B` (B excluded).
    #[arg(long, requires = "path")]
    frames: Option<String>,
    /// Image width (wins over the camera file's; 256 where neither gives one).
    #[arg(long)]
    width: Option<u32>,
    /// Image height (wins over the camera file's; 256 where neither gives one).
    #[arg(long)]
    height: Option<u32>,
    /// Samples per pixel.
    #[arg(long, default_value_t = 1)]
    spp: u32,
    /// Shading mode.
    #[arg(long, value_enum, default_value_t = ModeArg::Lls)]
    mode: ModeArg,
    /// Importance samples from each cell's fully visible VPLs (0: add all).
    #[arg(long, default_value_t = 0)]
    is_samples: u32,
    /// Expected shadow rays per shading point toward partly visible VPLs
    /// (all-vpls: toward all VPLs), drawn by contribution, unbiased (0: test
    /// every one). Default: 12 in lls mode, 0 in all-vpls mode.
    #[arg(long)]
    shadow_rays: Option<u32>,
    /// Singularity clamp distance everywhere, relative to the scene radius
    /// (0: off). Default: each cell's own clamp distance, which follows the
    /// density of the VPLs it sees.
    #[arg(long)]
    clamp: Option<f32>,
    /// Factor on the cells' clamp distances (without --clamp). Larger: fewer
    /// blotches from VPLs close to a surface (the structure of one VPL set,
    /// which more samples do not remove), more of the light from the
    /// compensation's gather rays (noise, which more samples do remove);
    /// with compensation the expected image does not depend on it, and as it
    /// grows the gather rays become a path tracer. Default: 2 up to 4 spp,
    /// then 2 (spp / 4)^(1/4) (4 at 64 spp), so that more samples alone
    /// converge.
    #[arg(long)]
    clamp_scale: Option<f32>,
    /// Keep the clamp's bias: no compensation gather rays (classic clamped
    /// instant radiosity, the sketch's behaviour).
    #[arg(long)]
    no_compensation: bool,
    /// Importance samples of the fully visible VPLs where a compensation
    /// gather ray lands (0: all).
    #[arg(long, default_value_t = DEFAULT_GATHER_IS_SAMPLES)]
    gather_is_samples: u32,
    /// Expected shadow rays where a compensation gather ray lands (0: all).
    #[arg(long, default_value_t = DEFAULT_GATHER_SHADOW_RAYS)]
    gather_shadow_rays: u32,
    /// Emitter samples (next-event estimation, each with a shadow ray) per
    /// camera hit, where the cache takes direct light from the emitters
    /// (`bake --direct emitters`, the default); at least 1.
    #[arg(long, default_value_t = DEFAULT_LIGHT_SAMPLES, value_parser = clap::value_parser!(u32).range(1..=4096))]
    light_samples: u32,
    /// Emitter samples where a compensation gather ray lands (at least 1).
    #[arg(long, default_value_t = DEFAULT_GATHER_LIGHT_SAMPLES, value_parser = clap::value_parser!(u32).range(1..=4096))]
    gather_light_samples: u32,
    /// Shadow-test every emitter sample, also toward the emitters a cell
    /// sees whole (by default the bake's verdict, every VPL on them fully
    /// visible, is trusted as for fully visible VPLs: no shadow ray).
    #[arg(long)]
    test_every_emitter: bool,
    /// Use `--clamp-scale` alone: do not widen the clamp of cells that see
    /// few VPLs (by default a cell seeing V < 500 VPLs widens it by
    /// sqrt(500 / V), at most 4x).
    #[arg(long)]
    fixed_clamp_scale: bool,
    /// Spend `--shadow-rays` (and `--gather-shadow-rays`) at every point:
    /// by default a point draws that many toward its cell's partly visible
    /// VPLs only where they carry all of its VPL light, and fewer (at least
    /// one) in proportion to their share of it.
    #[arg(long)]
    fixed_shadow_rays: bool,
    /// Sum every node of a cell's cut at every point: by default the nodes
    /// far from a cell are summed, at the points on its plane, as one
    /// second-order expansion the bake stored (within a sixth of the cut
    /// error of each point's cut sum; off the plane, or with clamps other
    /// than the default scale's, every node is summed anyway).
    #[arg(long)]
    no_far_field: bool,
    /// Where each camera sample's first decisions draw their numbers
    /// (`sobol`: stratified within the pixel and across its neighbours).
    #[arg(long, value_enum, default_value = "sobol")]
    sampler: SamplerArg,

    /// Longest path of `--mode path`, in bounces.
    #[arg(long, default_value_t = 1000)]
    max_depth: u32,
    /// Also write an sRGB PNG preview (single frame).
    #[arg(long)]
    png: Option<PathBuf>,
    /// Exposure of the PNG previews, in stops.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    exposure: f32,
    /// Write the frame's figures as JSON here.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Compare with this EXR (same size) and report the error.
    #[arg(long)]
    compare: Option<PathBuf>,
    /// Seed of the per-pixel random numbers.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads (default: all cores). Images do not depend on it.
    #[arg(short = 'j', long)]
    threads: Option<usize>,
    /// Refuse the cache unless it was baked from this scene (content hash).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Skip checksum verification when opening the cache.
    #[arg(long)]
    no_verify: bool,
    /// Refuse a frame whose estimated memory (the mapped cache plus the
    /// frame's buffers) exceeds SIZE (e.g. 512M, 8G). Default: what the
    /// machine has available (MemAvailable, the cgroup limit, ulimit -v).
    #[arg(long, value_name = "SIZE")]
    max_memory: Option<String>,
}

/// The render's own footprint besides the cache and the frame buffers.
const RENDER_BASE: u64 = 32 << 20;
/// Frame-buffer bytes per pixel at a frame's peak: the rows and the image
/// (12 bytes of RGB each, 1 of the emitter flag), the EXR encoder's copy
/// and the PNG's bytes, with room for their encoders (measured: 24 at
/// 2048x2048).
const BYTES_PER_PIXEL: u64 = 48;
/// And with `--compare`: the reference image and the emitter mask.
const COMPARE_BYTES_PER_PIXEL: u64 = 16;

/// Side of the blocks `--compare` averages over for its block metrics.
const COMPARE_BLOCK: u32 = 4;

fn main() {
    lls::main_with("render", run);
}

fn run() -> Result<()> {
    let args = Args::parse();
    lls::set_threads(args.threads)?;
    if args.spp == 0 {
        bail!("--spp: must be at least 1");
    }
    if let Some(c) = args.clamp
        && !(c >= 0.0 && c.is_finite())
    {
        bail!("--clamp: must be finite and >= 0");
    }
    let clamp_scale = args
        .clamp_scale
        .unwrap_or_else(|| default_clamp_scale(args.spp));
    if !(clamp_scale >= 0.0 && clamp_scale.is_finite()) {
        bail!("--clamp-scale: must be finite and >= 0");
    }
    let mode = match args.mode {
        ModeArg::Lls => Mode::Lls,
        ModeArg::AllVpls => Mode::AllVpls,
        ModeArg::Path => Mode::Path,
    };
    let opts = RenderOptions {
        mode,
        shadow_rays: args.shadow_rays.unwrap_or(match mode {
            Mode::Lls => DEFAULT_SHADOW_RAYS,
            Mode::AllVpls | Mode::Path => 0,
        }),
        spp: args.spp,
        seed: args.seed,
        is_samples: args.is_samples,
        clamp: args.clamp,
        clamp_scale,
        adaptive_clamp: !args.fixed_clamp_scale,
        max_depth: args.max_depth,
        compensate: !args.no_compensation,
        gather_is_samples: args.gather_is_samples,
        gather_shadow_rays: args.gather_shadow_rays,
        light_samples: args.light_samples,
        gather_light_samples: args.gather_light_samples,
        skip_whole_emitters: !args.test_every_emitter,
        follow_share: !args.fixed_shadow_rays,
        far_field: !args.no_far_field,
        sampler: match args.sampler {
            SamplerArg::Random => Sampler::Random,
            SamplerArg::Sobol => Sampler::Sobol,
        },
    };
    let reference = match &args.compare {
        Some(p) => Some(Image::read_exr(p)?),
        None => None,
    };

    let t_open = Instant::now();
    let expected_scene_hash = match &args.scene {
        Some(obj) => {
            let (_, report) = lls_core::obj::load_obj(obj)?;
            Some(hash_files(&report.files)?)
        }
        None => None,
    };
    let cache = Cache::open(
        &args.cache,
        &OpenOptions {
            verify_checksums: !args.no_verify,
            expected_scene_hash,
        },
    )?;
    let renderer =
        Renderer::new(cache.baked()).with_context(|| args.cache.display().to_string())?;
    let memory_limit = lls::memory_limit(args.max_memory.as_deref())?;
    let open_s = t_open.elapsed().as_secs_f64();

    let ctx = Ctx {
        args: &args,
        opts: &opts,
        renderer: &renderer,
        open_s,
        reference: reference.as_ref(),
        cache_bytes: cache.file_size(),
        memory_limit: memory_limit.as_ref(),
    };
    if let Some(cam) = &args.camera {
        let Some(out) = &args.output else {
            bail!("-o/--output: required with --camera");
        };
        let desc = CameraDesc::load(cam)?;
        let stats = ctx.frame(&desc, 0, out, args.png.as_deref())?;
        if let Some(p) = &args.stats {
            write_json(p, &stats)?;
        }
    } else if let Some(path) = &args.path {
        let Some(dir) = &args.out_dir else {
            bail!("--out-dir: required with --path");
        };
        let walk = CameraPath::load(path)?;
        let (a, b) = match &args.frames {
            Some(r) => parse_range(r, walk.frames)?,
            None => (0, walk.frames),
        };
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the output folder", dir.display()))?;
        let mut all = Vec::new();
        for f in a..b {
            let desc = walk.camera_at(f);
            let exr = dir.join(format!("frame_{f:04}.exr"));
            let png = dir.join(format!("frame_{f:04}.png"));
            let mut s = ctx.frame(&desc, u64::from(f), &exr, Some(&png))?;
            s["frame"] = json!(f);
            all.push(s);
        }
        let stats_path = args
            .stats
            .clone()
            .unwrap_or_else(|| dir.join(format!("stats_{a:04}_{b:04}.json")));
        write_json(&stats_path, &Value::Array(all))?;
        eprintln!("frames {a}..{b} written to {}", dir.display());
    }
    Ok(())
}

struct Ctx<'a> {
    args: &'a Args,
    opts: &'a RenderOptions,
    renderer: &'a Renderer<'a>,
    open_s: f64,
    reference: Option<&'a Image>,
    cache_bytes: u64,
    memory_limit: Option<&'a lls::MemoryLimit>,
}

impl Ctx<'_> {
    fn frame(
        &self,
        desc: &CameraDesc,
        frame: u64,
        exr: &Path,
        png: Option<&Path>,
    ) -> Result<Value> {
        let width = self.args.width.or(desc.width).unwrap_or(DEFAULT_IMAGE_SIDE);
        let height = self
            .args
            .height
            .or(desc.height)
            .unwrap_or(DEFAULT_IMAGE_SIDE);
        let camera = Camera::new(desc, width, height)?;
        let px = u64::from(width) * u64::from(height);
        let per_px = BYTES_PER_PIXEL
            + if self.reference.is_some() {
                COMPARE_BYTES_PER_PIXEL
            } else {
                0
            };
        let derived = self.renderer.derived_bytes();
        let need = RENDER_BASE + self.cache_bytes + derived + px * per_px;
        lls::check_memory(
            need,
            &format!(
                "a {width}x{height} frame's buffers {}, the {} cache and {} derived from it",
                lls::format_bytes(px * per_px),
                lls::format_bytes(self.cache_bytes),
                lls::format_bytes(derived)
            ),
            self.memory_limit,
            "--width and --height",
        )?;
        let t = Instant::now();
        let out = self
            .renderer
            .render(&camera, self.opts, frame, &Bars::frames());
        let (img, c) = (&out.image, &out.counters);
        let render_s = t.elapsed().as_secs_f64();
        img.write_exr(exr)?;
        if let Some(p) = png {
            img.write_png(p, self.args.exposure)?;
        }
        let mut stats = self.stats(width, height, c, render_s);
        if let Some(r) = self.reference {
            let what = || {
                format!(
                    "--compare {}",
                    self.args
                        .compare
                        .as_deref()
                        .unwrap_or(Path::new(""))
                        .display()
                )
            };
            let m = compare(img, r).with_context(what)?;
            // Block means with the blocks that see an emitter left out: the
            // error measure that reference noise and exact emitter pixels
            // do not hide.
            let near = near_emitter(&out.emitter_pixels, img.width as usize);
            let b = compare_blocks(img, r, COMPARE_BLOCK, Some(&near)).with_context(what)?;
            for (k, v) in [
                ("rmse", m.rmse),
                ("rel_rmse", m.rel_rmse),
                ("relmse", m.relmse),
                ("mae", m.mae),
                ("mean_ratio", m.mean_ratio),
                ("block_rel_rmse", b.rel_rmse),
                ("block_mean_ratio", b.mean_ratio),
            ] {
                stats[k] = json!(v);
            }
            let dark = dark_pixels(img, r);
            stats["dark_pixels"] = json!(dark);
            stats["block_size"] = json!(b.block);
            stats["blocks"] = json!(b.blocks);
            println!(
                "compare: rmse {:.6} rel_rmse {:.6} relmse {:.6} mae {:.6} mean_ratio {:.6}",
                m.rmse, m.rel_rmse, m.relmse, m.mae, m.mean_ratio
            );
            println!(
                "compare: {}x{} blocks, emitters excluded ({} blocks): rel_rmse {:.6} mean_ratio {:.6}",
                b.block, b.block, b.blocks, b.rel_rmse, b.mean_ratio
            );
            println!("compare: {dark} pixels below half of the reference");
        }
        let px = f64::from(width) * f64::from(height);
        println!(
            "frame {frame}: {} {width}x{height} {} spp in {render_s:.3} s, {:.2} shadow rays/px, {:.1} VPL evaluations/px, {} fallback points -> {}",
            self.opts.mode.name(),
            self.opts.spp,
            c.shadow_rays as f64 / px,
            c.vpl_evaluations as f64 / px,
            c.fallback_points,
            exr.display()
        );
        Ok(stats)
    }

    fn stats(&self, width: u32, height: u32, c: &Counters, render_s: f64) -> Value {
        json!({
            "width": width,
            "height": height,
            "spp": self.opts.spp,
            "mode": self.opts.mode.name(),
            "is_samples": self.opts.is_samples,
            "shadow_rays_budget": self.opts.shadow_rays,
            "clamp": self.opts.clamp,
            "clamp_scale": self.opts.clamp_scale,
            "seconds": self.open_s + render_s,
            "cache_open_seconds": self.open_s,
            "render_seconds": render_s,
            "primary_rays": c.primary_rays,
            "shadow_rays": c.shadow_rays,
            "vpl_evaluations": c.vpl_evaluations,
            "fallback_points": c.fallback_points,
            "cell_points": c.cell_points,
            "borrowed_cells": c.borrowed_cells,
            "nonfinite_samples": c.nonfinite_samples,
            "gather_rays": c.gather_rays,
            "gather_hits": c.gather_hits,
            "light_samples": c.light_samples,
            "light_shadow_rays": c.light_shadow_rays,
            "cut_decodes": c.cut_decodes,
            "far_points": c.far_points,
            "table_builds": c.table_builds,
            "thread_seconds": {
                "primary": c.time.primary.as_secs_f64(),
                "light_sets": c.time.light_sets.as_secs_f64(),
                "direct": c.time.direct.as_secs_f64(),
                "gather": c.time.gather.as_secs_f64(),
                "full_sum": c.time.full_sum.as_secs_f64(),
            },
            "light_samples_per_hit": self.opts.light_samples,
            "direct_from_emitters": self.renderer.direct_from_emitters(),
            "compensate": self.opts.compensate,
            "vpls": self.renderer.vpl_count(),
            "mean_clamp_factor": self.renderer.mean_clamp_factor(),
            "cells": self.renderer.cell_count(),
            "resident_bytes": lls::resident_bytes(),
        })
    }
}

/// The emitter pixels grown by one pixel: an emitter's edge pixels are
/// partly covered, and whether a few samples saw it differs between images.
fn near_emitter(emitter: &[bool], width: usize) -> Vec<bool> {
    let height = emitter.len() / width.max(1);
    let mut out = emitter.to_vec();
    for (i, _) in emitter.iter().enumerate().filter(|(_, e)| **e) {
        let (x, y) = (i % width, i / width);
        for ny in y.saturating_sub(1)..=(y + 1).min(height - 1) {
            for nx in x.saturating_sub(1)..=(x + 1).min(width - 1) {
                out[ny * width + nx] = true;
            }
        }
    }
    out
}

fn parse_range(r: &str, frames: u32) -> Result<(u32, u32)> {
    let Some((a, b)) = r.split_once("..") else {
        bail!("--frames {r}: expected A..B");
    };
    let a: u32 = a
        .trim()
        .parse()
        .with_context(|| format!("--frames {r}: bad start"))?;
    let b: u32 = b
        .trim()
        .parse()
        .with_context(|| format!("--frames {r}: bad end"))?;
    if a >= b || b > frames {
        bail!("--frames {r}: need A < B <= {frames} (the path's frame count)");
    }
    Ok((a, b))
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v)?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("{}: cannot write", path.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(())
}
