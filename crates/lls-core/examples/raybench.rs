//! Ray-tracing benchmark for lls-core's BVH, on ray files that other tracers
//! (`tools/embree-bench`) trace too.
//!
//! ```text
//! raybench SCENE.obj --write-rays FILE --kind shadow|primary|diffuse [--count N] [--seed S] [--camera CAM.json]
//! raybench SCENE.obj --rays FILE [--threads T] [--hits-out FILE]
//! raybench --make-terrain N OUT.obj
//! ```
//!
//! Run it as `cargo run --release -p lls-core --example raybench -- ARGS`;
//! `make bench` writes and traces a short default set into `out/bench/`.
//!
//! # Ray files
//!
//! A ray file is a sequence of 32-byte records of little-endian `f32`:
//! `ox oy oz dx dy dz tmin tmax`, the segment `o + t d` for `t` in
//! `[tmin, tmax]` (`t` in units of `d`, which need not be normalised).
//!
//! # Generators (`--write-rays`)
//!
//! The scene is read with the project's loader ([`load_obj`]; degenerate
//! triangles are dropped as everywhere in lls). Ray `i` of a file draws its
//! numbers from `Rng::new(S, kind, i)` (`--seed S`, default 1; `--count N`,
//! default 1,000,000), so a file is a pure function of its arguments.
//!
//! - `shadow`: segments between two random surface points (area-weighted:
//!   a triangle with probability proportional to its area, then a uniform
//!   point on it), both ends offset off their surfaces as lls offsets every
//!   shadow ray ([`shadow_segment`]: `offset_ray_origin` at each end, toward
//!   the other). The record is that offset segment: `o` the offset first
//!   point, `d` the offset second point minus `o`, `tmin = 0`,
//!   `tmax = 1 - SHADOW_EPSILON`.
//! - `primary`: rays through a pinhole camera, one per pixel of an image of
//!   about `N` pixels (jittered in the pixel), `tmin = 0`, `tmax = inf`. The
//!   camera is `--camera CAM.json` (the project's camera format; its width
//!   and height, if given, only set the aspect ratio), or else one outside
//!   the bounding box that looks down at its centre from the `-z` side at
//!   about 50 degrees of elevation (direction `(0.3, 0.8, -0.6)` from the
//!   centre, 40 degree field of view, the bounding sphere filling the
//!   frame).
//! - `diffuse`: bounce rays from random surface points (as for `shadow`),
//!   cosine-distributed about the triangle's front normal, the origin
//!   offset off the surface toward the ray ([`offset_ray_origin`]),
//!   `tmin = 0`, `tmax = inf`.
//!
//! # Tracing (`--rays`)
//!
//! Builds the BVH ([`build_bvh`], on the `--threads` pool; the build time is
//! printed as a JSON line), then traces every ray with [`Tracer::occluded`] (any hit,
//! early exit) and with [`Tracer::closest_hit`], each the best of 5 runs,
//! and prints one JSON line per query:
//!
//! ```text
//! {"query": "occluded", "rays": .., "hits": .., "seconds": .., "mrays_per_s": .., "threads": .., "tracer": "lls"}
//! ```
//!
//! The project's queries take `t` in the open interval `(0, t_max)` (the
//! ends themselves are a measure-zero difference from `[tmin, tmax]`): a
//! record with `tmin > 0` is traced from `o + tmin d` with
//! `t_max = tmax - tmin` (so the start is exact up to one rounding of the
//! shifted origin); a negative or NaN `tmin` counts as 0. The generators
//! above all write `tmin = 0`, which is traced as is. `--threads T`
//! (default 1: on the calling thread) traces on a rayon pool of `T` threads
//! in chunks of 4096 rays. `--hits-out FILE` writes, per ray, 12
//! bytes (little-endian): the closest hit's `t` along the record's own ray
//! (`f32`, `inf` on a miss; the shifted start added back),
//! its triangle (`u32`, `u32::MAX` on a miss) and the occlusion verdict
//! (`u32`, 0 or 1), the format `tools/embree-bench/cmphits.py` compares.
//!
//! # Big meshes (`--make-terrain`)
//!
//! Writes a procedural heightfield of at least `N` triangles as an OBJ: an
//! `(m + 1) x (m + 1)` vertex grid over `[0, 1000]^2` in x and z,
//! `m = ceil(sqrt(N / 2))`, two triangles per cell facing `+y`, heights
//! `40 sin(7x) cos(5z) + 15 sin(31x + 17z)` plus uniform noise in
//! `[-2, 2)` at vertex `(i, j)`, with `x = i / (m + 1)`, `z = j / (m + 1)`
//! (the shape of the earlier raybench's 2M-triangle terrain).
#![forbid(unsafe_code)]

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::Vec3;
use lls_core::bvh::{Tracer, build_bvh};
use lls_core::camera::{Camera, CameraDesc};
use lls_core::obj::load_obj;
use lls_core::ray::{SurfacePoint, offset_ray_origin, shadow_segment};
use lls_core::records::Triangle;
use lls_core::sampling::{Rng, cosine_hemisphere, hash3, orthonormal_basis, uniform_triangle};
use lls_core::scene::triangle_area;
use rayon::prelude::*;

const USAGE: &str = "usage:
  raybench SCENE.obj --write-rays FILE --kind shadow|primary|diffuse [--count N] [--seed S] [--camera CAM.json]
  raybench SCENE.obj --rays FILE [--threads T] [--hits-out FILE]
  raybench --make-terrain N OUT.obj";

/// Bytes per ray record.
const RECORD: usize = 32;

/// Timed runs per query; the best counts (the machine is shared).
const RUNS: usize = 5;

/// Rays per parallel work item.
const CHUNK: usize = 4096;

/// One ray record: `o + t d`, `t` in `[tmin, tmax]`.
#[derive(Clone, Copy, Debug)]
struct Record {
    o: Vec3,
    d: Vec3,
    tmin: f32,
    tmax: f32,
}

/// The three ray generators.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Shadow,
    Primary,
    Diffuse,
}

impl Kind {
    fn parse(s: &str) -> Result<Kind, String> {
        match s {
            "shadow" => Ok(Kind::Shadow),
            "primary" => Ok(Kind::Primary),
            "diffuse" => Ok(Kind::Diffuse),
            _ => Err(format!("--kind {s}: expected shadow, primary or diffuse")),
        }
    }

    /// The random stream of the kind's rays.
    fn stream(self) -> u64 {
        match self {
            Kind::Shadow => 1,
            Kind::Primary => 2,
            Kind::Diffuse => 3,
        }
    }
}

/// The command line.
#[derive(Debug, Default)]
struct Args {
    scene: Option<PathBuf>,
    write_rays: Option<PathBuf>,
    rays: Option<PathBuf>,
    kind: Option<String>,
    count: Option<u64>,
    seed: Option<u64>,
    camera: Option<PathBuf>,
    threads: Option<usize>,
    hits_out: Option<PathBuf>,
    terrain: Option<(u64, PathBuf)>,
}

fn parse_num<T: std::str::FromStr>(flag: &str, v: Option<String>) -> Result<T, String> {
    let v = v.ok_or(format!("{flag} needs a value"))?;
    v.parse()
        .map_err(|_| format!("{flag} {v}: not a valid number"))
}

fn parse_args(mut it: impl Iterator<Item = String>) -> Result<Args, String> {
    let mut a = Args::default();
    while let Some(arg) = it.next() {
        let path = |it: &mut dyn Iterator<Item = String>| {
            it.next()
                .map(PathBuf::from)
                .ok_or(format!("{arg} needs a value"))
        };
        match arg.as_str() {
            "--write-rays" => a.write_rays = Some(path(&mut it)?),
            "--rays" => a.rays = Some(path(&mut it)?),
            "--camera" => a.camera = Some(path(&mut it)?),
            "--hits-out" => a.hits_out = Some(path(&mut it)?),
            "--kind" => a.kind = Some(it.next().ok_or("--kind needs a value")?),
            "--count" => a.count = Some(parse_num(&arg, it.next())?),
            "--seed" => a.seed = Some(parse_num(&arg, it.next())?),
            "--threads" => a.threads = Some(parse_num(&arg, it.next())?),
            "--make-terrain" => {
                let n = parse_num(&arg, it.next())?;
                a.terrain = Some((n, path(&mut it)?));
            }
            "-h" | "--help" => return Err(String::new()),
            s if s.starts_with('-') => return Err(format!("unknown option {s}")),
            s if a.scene.is_none() => a.scene = Some(PathBuf::from(s)),
            s => return Err(format!("unexpected argument {s}")),
        }
    }
    Ok(a)
}

fn main() {
    let args = match parse_args(std::env::args().skip(1)) {
        Ok(a) if a.scene.is_some() || a.terrain.is_some() => a,
        Ok(_) => usage("no scene given"),
        Err(e) => usage(&e),
    };
    if let Err(e) = run(args) {
        eprintln!("raybench: {e}");
        std::process::exit(1);
    }
}

/// Prints `error` (if any) and the usage, and exits with status 2.
fn usage(error: &str) -> ! {
    if !error.is_empty() {
        eprintln!("raybench: {error}");
    }
    eprintln!("{USAGE}");
    std::process::exit(2);
}

fn run(a: Args) -> Result<(), String> {
    if let Some((n, out)) = &a.terrain {
        return write_terrain(*n, out);
    }
    let scene = a.scene.as_deref().ok_or("no scene given")?;
    let tris = load_triangles(scene)?;
    match (&a.write_rays, &a.rays) {
        (Some(out), None) => {
            let kind = Kind::parse(a.kind.as_deref().ok_or("--write-rays needs --kind")?)?;
            let count = a.count.unwrap_or(1_000_000);
            let seed = a.seed.unwrap_or(1);
            let records = generate(&tris, kind, count, seed, a.camera.as_deref())?;
            write_records(out, &records)?;
            eprintln!(
                "raybench: wrote {} {kind:?} rays to {}",
                records.len(),
                out.display()
            );
            Ok(())
        }
        (None, Some(file)) => {
            let records = read_records(file)?;
            trace(
                &tris,
                &records,
                a.threads.unwrap_or(1).max(1),
                a.hits_out.as_deref(),
            )
        }
        _ => Err("give exactly one of --write-rays and --rays".to_owned()),
    }
}

/// The scene's triangles, through the project's OBJ loader.
fn load_triangles(path: &Path) -> Result<Vec<Triangle>, String> {
    let t0 = Instant::now();
    let (scene, report) = load_obj(path).map_err(|e| e.to_string())?;
    eprintln!(
        "raybench: {}: {} triangles ({} degenerate dropped), loaded in {:.2} s",
        path.display(),
        report.triangles,
        report.degenerate_dropped,
        t0.elapsed().as_secs_f64()
    );
    Ok(scene.triangles)
}

// ---- Ray files ----

fn write_records(path: &Path, records: &[Record]) -> Result<(), String> {
    let mut bytes = Vec::with_capacity(records.len() * RECORD);
    for r in records {
        for x in r.o.to_array().into_iter().chain(r.d.to_array()) {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        bytes.extend_from_slice(&r.tmin.to_le_bytes());
        bytes.extend_from_slice(&r.tmax.to_le_bytes());
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

fn read_records(path: &Path) -> Result<Vec<Record>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    if bytes.len() % RECORD != 0 {
        return Err(format!(
            "{}: {} bytes is not a whole number of {RECORD}-byte records",
            path.display(),
            bytes.len()
        ));
    }
    Ok(bytes
        .chunks_exact(RECORD)
        .map(|c| {
            let f =
                |k: usize| f32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]]);
            Record {
                o: Vec3::new(f(0), f(1), f(2)),
                d: Vec3::new(f(3), f(4), f(5)),
                tmin: f(6),
                tmax: f(7),
            }
        })
        .collect())
}

// ---- Generators ----

/// Area-weighted random points on a triangle list.
struct Surface<'a> {
    tris: &'a [Triangle],
    /// Inclusive prefix sums of the triangle areas.
    cdf: Vec<f64>,
}

impl<'a> Surface<'a> {
    fn new(tris: &'a [Triangle]) -> Result<Surface<'a>, String> {
        let mut total = 0.0f64;
        let cdf: Vec<f64> = tris
            .iter()
            .map(|t| {
                total += triangle_area(t) as f64;
                total
            })
            .collect();
        if !(total > 0.0 && total.is_finite()) {
            return Err(format!("the scene's area is {total}: no points to sample"));
        }
        Ok(Surface { tris, cdf })
    }

    /// A triangle with probability proportional to its area, then a uniform
    /// point on it.
    fn point(&self, rng: &mut Rng) -> SurfacePoint {
        let total = self.cdf[self.cdf.len() - 1];
        let u = rng.next_f64() * total;
        let t = self
            .cdf
            .partition_point(|&c| c <= u)
            .min(self.tris.len() - 1);
        let (b0, b1, b2) = uniform_triangle(rng.next_f32(), rng.next_f32());
        SurfacePoint::from_barycentric(&self.tris[t], t as u32, b0, b1, b2)
    }
}

fn generate(
    tris: &[Triangle],
    kind: Kind,
    count: u64,
    seed: u64,
    camera: Option<&Path>,
) -> Result<Vec<Record>, String> {
    let rng = |i: u64| Rng::new(seed, kind.stream(), i);
    match kind {
        Kind::Shadow => {
            let s = Surface::new(tris)?;
            Ok((0..count).map(|i| shadow_ray(&s, &mut rng(i))).collect())
        }
        Kind::Diffuse => {
            let s = Surface::new(tris)?;
            Ok((0..count).map(|i| diffuse_ray(&s, &mut rng(i))).collect())
        }
        Kind::Primary => {
            let cam = pinhole(tris, camera, count)?;
            let w = cam.width() as u64;
            Ok((0..count)
                .map(|i| {
                    let mut r = rng(i);
                    let (u, v) = (r.next_f32(), r.next_f32());
                    let (o, d) = cam.ray((i % w) as u32, (i / w) as u32, u, v);
                    Record {
                        o,
                        d,
                        tmin: 0.0,
                        tmax: f32::INFINITY,
                    }
                })
                .collect())
        }
    }
}

/// The offset segment between two random surface points (drawn again in
/// the rare case that they coincide).
fn shadow_ray(s: &Surface, rng: &mut Rng) -> Record {
    loop {
        let a = s.point(rng);
        let b = s.point(rng);
        let (o, d, tmax) = shadow_segment(a.p, a.p_err, a.ng, b.p, b.p_err, b.ng);
        if d != Vec3::ZERO && d.is_finite() && o.is_finite() {
            return Record {
                o,
                d,
                tmin: 0.0,
                tmax,
            };
        }
    }
}

/// A cosine-distributed ray about the front normal of a random surface
/// point, its origin offset off the surface.
fn diffuse_ray(s: &Surface, rng: &mut Rng) -> Record {
    let p = s.point(rng);
    let (t, b) = orthonormal_basis(p.ng);
    let l = cosine_hemisphere(rng.next_f32(), rng.next_f32());
    let d = t * l.x + b * l.y + p.ng * l.z;
    Record {
        o: offset_ray_origin(p.p, p.p_err, p.ng, d),
        d,
        tmin: 0.0,
        tmax: f32::INFINITY,
    }
}

/// The camera of the primary rays, for an image of at least `count` pixels.
fn pinhole(tris: &[Triangle], file: Option<&Path>, count: u64) -> Result<Camera, String> {
    let desc = match file {
        Some(p) => CameraDesc::load(p).map_err(|e| e.to_string())?,
        None => default_view(tris),
    };
    let aspect = match (desc.width, desc.height) {
        (Some(w), Some(h)) if w > 0 && h > 0 => w as f64 / h as f64,
        _ => 1.0,
    };
    let w = ((count as f64 * aspect).sqrt().ceil() as u64).max(1);
    let h = count.div_ceil(w).max(1);
    let side = |x: u64| u32::try_from(x).map_err(|_| format!("--count {count}: image too large"));
    Camera::new(&desc, side(w)?, side(h)?).map_err(|e| e.to_string())
}

/// A camera outside the bounding box, looking down at its centre from the
/// `-z` side at about 50 degrees of elevation, the bounding sphere filling
/// a 40 degree field of view.
fn default_view(tris: &[Triangle]) -> CameraDesc {
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for v in tris.iter().flat_map(|t| t.v) {
        lo = lo.min(Vec3::from(v));
        hi = hi.max(Vec3::from(v));
    }
    let centre = (lo + hi) * 0.5;
    let radius = ((hi - lo).length() * 0.5).max(1e-3);
    let fov_y_deg = 40.0f32;
    let distance = 1.05 * radius / (fov_y_deg.to_radians() * 0.5).sin();
    let eye = centre + Vec3::new(0.3, 0.8, -0.6).normalize() * distance;
    CameraDesc {
        eye: eye.to_array(),
        target: centre.to_array(),
        up: [0.0, 1.0, 0.0],
        fov_y_deg,
        width: None,
        height: None,
    }
}

// ---- Tracing ----

/// A record as the project's queries take it: `o + t d`, `t` in `(0, t_max)`,
/// with `o` the record's origin moved on by `shift` (its `tmin`, or 0).
#[derive(Clone, Copy)]
struct Query {
    o: Vec3,
    d: Vec3,
    t_max: f32,
    shift: f32,
}

impl Query {
    fn new(r: &Record) -> Query {
        if r.tmin > 0.0 {
            Query {
                o: r.o + r.d * r.tmin,
                d: r.d,
                t_max: r.tmax - r.tmin,
                shift: r.tmin,
            }
        } else {
            // A negative or NaN tmin counts as 0.
            Query {
                o: r.o,
                d: r.d,
                t_max: r.tmax,
                shift: 0.0,
            }
        }
    }
}

fn trace(
    tris: &[Triangle],
    records: &[Record],
    threads: usize,
    hits_out: Option<&Path>,
) -> Result<(), String> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| format!("thread pool: {e}"))?;
    let t0 = Instant::now();
    let data = pool.install(|| build_bvh(tris));
    let build = t0.elapsed().as_secs_f64();
    let tracer = Tracer::new(&data.nodes, &data.packs, tris).map_err(|e| e.to_string())?;
    println!(
        "{{\"build\": \"bvh8 (binned SAH)\", \"triangles\": {}, \"nodes\": {}, \"packs\": {}, \"seconds\": {build:.4}, \"threads\": {threads}, \"tracer\": \"lls\"}}",
        tris.len(),
        data.nodes.len(),
        data.packs.len()
    );
    let queries: Vec<Query> = records.iter().map(Query::new).collect();
    let occluded = |q: &Query| tracer.occluded(q.o, q.d, q.t_max);
    let closest = |q: &Query| tracer.closest_hit(q.o, q.d, q.t_max).is_some();
    for (name, query) in [
        ("occluded", &occluded as &(dyn Fn(&Query) -> bool + Sync)),
        ("closest", &closest),
    ] {
        let (hits, seconds) = best_of(&pool, threads, &queries, query);
        println!(
            "{{\"query\": \"{name}\", \"rays\": {}, \"hits\": {hits}, \"seconds\": {seconds:.6}, \"mrays_per_s\": {:.3}, \"threads\": {threads}, \"tracer\": \"lls\"}}",
            queries.len(),
            queries.len() as f64 / seconds / 1e6
        );
    }
    if let Some(path) = hits_out {
        write_hits(path, &tracer, &queries)?;
    }
    Ok(())
}

/// The number of rays `query` says true for, and the shortest of [`RUNS`]
/// timings.
fn best_of(
    pool: &rayon::ThreadPool,
    threads: usize,
    queries: &[Query],
    query: &(dyn Fn(&Query) -> bool + Sync),
) -> (u64, f64) {
    let count = |c: &[Query]| c.iter().filter(|q| query(q)).count() as u64;
    let mut best = (0, f64::INFINITY);
    for _ in 0..RUNS {
        let t0 = Instant::now();
        let hits = if threads == 1 {
            count(queries)
        } else {
            pool.install(|| queries.par_chunks(CHUNK).map(count).sum())
        };
        best = (hits, best.1.min(t0.elapsed().as_secs_f64()));
    }
    best
}

/// Per ray: closest `t` (`inf` on a miss), its triangle (`u32::MAX`), occluded (0/1).
fn write_hits(path: &Path, tracer: &Tracer, queries: &[Query]) -> Result<(), String> {
    let mut bytes = Vec::with_capacity(queries.len() * 12);
    for q in queries {
        let (t, prim, occluded) = answers(tracer, q);
        bytes.extend_from_slice(&t.to_le_bytes());
        bytes.extend_from_slice(&prim.to_le_bytes());
        bytes.extend_from_slice(&u32::from(occluded).to_le_bytes());
    }
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

/// One ray's answers: the closest hit's `t` along the record's own ray (the
/// shifted start added back; `inf` on a miss), its triangle (`u32::MAX` on
/// a miss) and the occlusion verdict.
fn answers(tracer: &Tracer, q: &Query) -> (f32, u32, bool) {
    let hit = tracer.closest_hit(q.o, q.d, q.t_max);
    let t = hit.map_or(f32::INFINITY, |h| h.t + q.shift);
    let prim = hit.map_or(u32::MAX, |h| h.point.triangle);
    (t, prim, tracer.occluded(q.o, q.d, q.t_max))
}

// ---- Terrain ----

/// Writes the heightfield of at least `n` triangles (see the module
/// documentation) as an OBJ.
fn write_terrain(n: u64, out: &Path) -> Result<(), String> {
    let m = ((n as f64 / 2.0).sqrt().ceil() as usize).max(1);
    let side = m + 1;
    let noise = |k: usize| (hash3(7, 0, k as u64) >> 40) as f32 / (1u64 << 24) as f32;
    let h = |i: usize, j: usize| {
        let (x, z) = (i as f32 / side as f32, j as f32 / side as f32);
        40.0 * (x * 7.0).sin() * (z * 5.0).cos()
            + 15.0 * (x * 31.0 + z * 17.0).sin()
            + 4.0 * (noise(i * side + j) - 0.5)
    };
    let s = 1000.0 / m as f32;
    let file = std::fs::File::create(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let io = |e: std::io::Error| format!("{}: {e}", out.display());
    writeln!(
        w,
        "# raybench terrain: {side} x {side} vertices, {} triangles",
        2 * m * m
    )
    .map_err(io)?;
    for i in 0..side {
        for j in 0..side {
            writeln!(w, "v {} {} {}", i as f32 * s, h(i, j), j as f32 * s).map_err(io)?;
        }
    }
    let v = |i: usize, j: usize| i * side + j + 1;
    for i in 0..m {
        for j in 0..m {
            writeln!(w, "f {} {} {}", v(i, j), v(i, j + 1), v(i + 1, j)).map_err(io)?;
            writeln!(w, "f {} {} {}", v(i + 1, j), v(i, j + 1), v(i + 1, j + 1)).map_err(io)?;
        }
    }
    w.flush().map_err(io)?;
    eprintln!(
        "raybench: wrote {} ({} triangles)",
        out.display(),
        2 * m * m
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_with_tmin_reports_t_along_its_own_ray() {
        // One triangle in the plane z = 3; rays from the origin along +z,
        // direction of length 2, so the hit is at t = 1.5 whatever tmin is.
        let tris = vec![Triangle {
            v: [[-1.0, -1.0, 3.0], [1.0, -1.0, 3.0], [0.0, 1.0, 3.0]],
        }];
        let data = build_bvh(&tris);
        let tracer = Tracer::new(&data.nodes, &data.packs, &tris).unwrap();
        let rec = |tmin: f32, tmax: f32| Record {
            o: Vec3::ZERO,
            d: Vec3::new(0.0, 0.0, 2.0),
            tmin,
            tmax,
        };
        for tmin in [0.0f32, 0.5, -1.0, f32::NAN] {
            let (t, prim, occluded) = answers(&tracer, &Query::new(&rec(tmin, f32::INFINITY)));
            assert!((t - 1.5).abs() < 1e-6, "tmin {tmin}: t {t}");
            assert_eq!((prim, occluded), (0, true), "tmin {tmin}");
        }
        // The segment ends before the triangle, or starts past it.
        for (tmin, tmax) in [(0.0, 1.4), (1.6, 10.0)] {
            let a = answers(&tracer, &Query::new(&rec(tmin, tmax)));
            assert_eq!(a, (f32::INFINITY, u32::MAX, false), "[{tmin}, {tmax}]");
        }
    }
}
