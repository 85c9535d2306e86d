//! Ray-tracing benchmark for lls-core's BVH.
//!
//! Builds the Cornell box (`/work/shared/reference/cornell-555/cornell.obj`,
//! or the path given as the first argument; its `v`/`f` lines are parsed
//! here directly) and a procedural heightfield terrain of about 2M
//! triangles, then prints the BVH build time and the closest-hit and
//! shadow-ray throughput at 1 and 2 threads.
//!
//! Run with `cargo run --release -p lls-core --example raybench [OBJ [cornell|terrain]]`.

use std::time::Instant;

use glam::Vec3;
use lls_core::bvh::{Tracer, build_bvh};
use lls_core::ray::SurfacePoint;
use lls_core::records::Triangle;
use obvhs::{BvhBuildParams, aabb::Aabb, cwbvh::builder::build_cwbvh};
use rayon::prelude::*;

/// Counter-based hash (splitmix64 finaliser) of a seed and an index.
fn hash(seed: u64, i: u64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(i.wrapping_mul(0xD1B5_4A32_D192_ED03));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from (seed, index).
fn u01(seed: u64, i: u64) -> f32 {
    (hash(seed, i) >> 40) as f32 / (1u64 << 24) as f32
}

fn unit_dir(seed: u64, i: u64) -> Vec3 {
    let z = 2.0 * u01(seed, 2 * i) - 1.0;
    let phi = std::f32::consts::TAU * u01(seed, 2 * i + 1);
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

fn load_obj(path: &str) -> Result<Vec<Triangle>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let mut verts: Vec<[f32; 3]> = Vec::new();
    let mut tris = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                let c: Vec<f32> = it.take(3).filter_map(|x| x.parse().ok()).collect();
                if c.len() != 3 {
                    return Err(format!("{path}:{}: bad vertex", n + 1));
                }
                verts.push([c[0], c[1], c[2]]);
            }
            Some("f") => {
                let idx: Vec<usize> = it
                    .filter_map(|x| x.split('/').next()?.parse::<i64>().ok())
                    .map(|i| {
                        if i < 0 {
                            (verts.len() as i64 + i) as usize
                        } else {
                            i as usize - 1
                        }
                    })
                    .collect();
                for k in 1..idx.len().saturating_sub(1) {
                    let get = |i: usize| {
                        verts
                            .get(i)
                            .copied()
                            .ok_or(format!("{path}:{}: bad index", n + 1))
                    };
                    tris.push(Triangle {
                        v: [get(idx[0])?, get(idx[k])?, get(idx[k + 1])?],
                    });
                }
            }
            _ => {}
        }
    }
    Ok(tris)
}

/// A `n` x `n` vertex heightfield over [0, 1000]^2 (2 (n-1)^2 triangles).
fn terrain(n: usize) -> Vec<Triangle> {
    let h = |i: usize, j: usize| {
        let (x, z) = (i as f32 / n as f32, j as f32 / n as f32);
        40.0 * (x * 7.0).sin() * (z * 5.0).cos()
            + 15.0 * (x * 31.0 + z * 17.0).sin()
            + 4.0 * (u01(7, (i * n + j) as u64) - 0.5)
    };
    let s = 1000.0 / (n - 1) as f32;
    let p = |i: usize, j: usize| [i as f32 * s, h(i, j), j as f32 * s];
    let mut tris = Vec::with_capacity(2 * (n - 1) * (n - 1));
    for i in 0..n - 1 {
        for j in 0..n - 1 {
            tris.push(Triangle {
                v: [p(i, j), p(i, j + 1), p(i + 1, j)],
            });
            tris.push(Triangle {
                v: [p(i + 1, j), p(i, j + 1), p(i + 1, j + 1)],
            });
        }
    }
    tris
}

fn sample_point(tris: &[Triangle], seed: u64, i: u64) -> SurfacePoint {
    let t = (hash(seed, 3 * i) % tris.len() as u64) as u32;
    let (mut u, mut v) = (u01(seed, 3 * i + 1), u01(seed, 3 * i + 2));
    if u + v > 1.0 {
        (u, v) = (1.0 - u, 1.0 - v);
    }
    SurfacePoint::from_barycentric(&tris[t as usize], t, 1.0 - u - v, u, v)
}

fn mrays(n: usize, secs: f64) -> f64 {
    n as f64 / secs / 1e6
}

fn bench(
    name: &str,
    tris: &[Triangle],
    rays: &[(Vec3, Vec3)],
    pairs: &[(SurfacePoint, SurfacePoint)],
) {
    let t0 = Instant::now();
    let data = build_bvh(tris);
    let build = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let tracer = match Tracer::new(&data.nodes, &data.prim_indices, tris) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("{name}: {e}");
            return;
        }
    };
    let check = t0.elapsed().as_secs_f64();
    println!(
        "{name}: {} triangles, {} nodes; build_bvh {:.3} s, Tracer::new {:.4} s",
        tris.len(),
        data.nodes.len(),
        build,
        check
    );
    run(&tracer, rays, pairs, "  medium_build (used)");

    // The other presets, for the choice in bvh.rs.
    let aabbs: Vec<Aabb> = tris
        .iter()
        .map(|t| Aabb::from_points(&t.v.map(glam::Vec3A::from)))
        .collect();
    for (label, params) in [
        ("fast_build", BvhBuildParams::fast_build()),
        ("very_fast_build", BvhBuildParams::very_fast_build()),
    ] {
        let t0 = Instant::now();
        let cw = build_cwbvh(&aabbs, params, &mut Default::default());
        let build = t0.elapsed().as_secs_f64();
        if let Ok(t) = Tracer::new(&cw.nodes, &cw.primitive_indices, tris) {
            run(&t, rays, pairs, &format!("  {label} (build {build:.3} s)"));
        }
    }
}

fn run(
    tracer: &Tracer,
    rays: &[(Vec3, Vec3)],
    pairs: &[(SurfacePoint, SurfacePoint)],
    label: &str,
) {
    for threads in [1, 2] {
        let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
            Ok(p) => p,
            Err(e) => {
                eprintln!("thread pool: {e}");
                return;
            }
        };
        // The machine is shared: the best of three runs is the least
        // disturbed one.
        let best = |f: &(dyn Fn() -> usize + Sync)| {
            let mut best = (0, f64::INFINITY);
            for _ in 0..3 {
                let t0 = Instant::now();
                let n = pool.install(f);
                best = (n, best.1.min(t0.elapsed().as_secs_f64()));
            }
            best
        };
        let (hits, closest) = best(&|| {
            rays.par_chunks(4096)
                .map(|c| {
                    c.iter()
                        .filter(|(o, d)| tracer.closest_hit(*o, *d, f32::INFINITY).is_some())
                        .count()
                })
                .sum()
        });
        let (vis, shadow) = best(&|| {
            pairs
                .par_chunks(4096)
                .map(|c| {
                    c.iter()
                        .filter(|(a, b)| tracer.visible(a, b.p, b.p_err, b.ng))
                        .count()
                })
                .sum()
        });
        println!(
            "{label}, {threads} thread(s): closest hit {:.2} Mray/s ({:.1}% hit), shadow {:.2} Mray/s ({:.1}% visible)",
            mrays(rays.len(), closest),
            100.0 * hits as f64 / rays.len() as f64,
            mrays(pairs.len(), shadow),
            100.0 * vis as f64 / pairs.len() as f64,
        );
    }
}

fn main() {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "/work/shared/reference/cornell-555/cornell.obj".to_string());
    // An optional second argument runs one scene only ("cornell", "terrain").
    let only = std::env::args().nth(2).unwrap_or_default();
    if only != "terrain" {
        cornell(&path);
    }
    if only != "cornell" {
        terrain_bench();
    }
}

fn cornell(path: &str) {
    match load_obj(path) {
        Ok(cornell) => {
            let n = 2_000_000u64;
            // Closest-hit rays from random points inside the room in random
            // directions; shadow rays between random surface points.
            let rays: Vec<(Vec3, Vec3)> = (0..n)
                .map(|i| {
                    let o = Vec3::new(
                        10.0 + 530.0 * u01(1, 3 * i),
                        10.0 + 530.0 * u01(1, 3 * i + 1),
                        10.0 + 540.0 * u01(1, 3 * i + 2),
                    );
                    (o, unit_dir(2, i))
                })
                .collect();
            let pairs: Vec<_> = (0..n)
                .map(|i| (sample_point(&cornell, 3, i), sample_point(&cornell, 4, i)))
                .collect();
            bench("cornell", &cornell, &rays, &pairs);
        }
        Err(e) => eprintln!("cornell: {e}"),
    }
}

fn terrain_bench() {
    let ter = terrain(1001);
    let n = 1_000_000u64;
    // Camera-like rays from above toward random terrain points; shadow rays
    // between random surface points (mostly long and grazing).
    let rays: Vec<(Vec3, Vec3)> = (0..n)
        .map(|i| {
            let o = Vec3::new(1000.0 * u01(5, 4 * i), 150.0, 1000.0 * u01(5, 4 * i + 1));
            let target = Vec3::new(1000.0 * u01(5, 4 * i + 2), 0.0, 1000.0 * u01(5, 4 * i + 3));
            (o, (target - o).normalize())
        })
        .collect();
    let pairs: Vec<_> = (0..n)
        .map(|i| (sample_point(&ter, 6, i), sample_point(&ter, 7, i)))
        .collect();
    bench("terrain", &ter, &rays, &pairs);
}
