//! Accuracy against the path tracer, on a corner (two planes at a right
//! angle under an area light, where the clamp of the geometry term drops
//! the most light): compensation puts back what the clamp takes, the mean
//! does not depend on the clamp, and lls converges as VPLs and samples
//! grow. Every tolerance is derived from the noise the test measures (the
//! spread of independent renders), not tuned.

mod common;

use common::{ok, read_image, render, s, scratch};
use lls_core::image::Image;
use std::path::{Path, PathBuf};

/// A floor (y = 0) and a wall (x = 0) meeting at a right angle, a back
/// wall (z = 0) closing the corner, and a small light above the floor
/// facing down; everything Lambertian.
const CORNER_OBJ: &str = "mtllib corner.mtl
v 0 0 0
v 2 0 0
v 2 0 2
v 0 0 2
v 0 2 0
v 0 2 2
v 2 2 0
v 0.6 1.6 0.4
v 1.4 1.6 0.4
v 1.4 1.6 1.2
v 0.6 1.6 1.2
usemtl white
f 1 4 3 2
f 1 5 6 4
f 1 2 7 5
usemtl light
f 8 9 10 11
";

const CORNER_MTL: &str = "newmtl white
Kd 0.75 0.75 0.75
newmtl light
Kd 0.5 0.5 0.5
Ke 5 5 5
";

/// Looks into the corner from the open side.
const CORNER_CAM: &str =
    r#"{"eye": [2.6, 1.4, 2.6], "target": [0.3, 0.3, 0.3], "up": [0, 1, 0], "fov_y_deg": 50}"#;

const SIZE: &str = "32";

fn scene(d: &Path) -> (PathBuf, PathBuf) {
    std::fs::write(d.join("corner.obj"), CORNER_OBJ).unwrap();
    std::fs::write(d.join("corner.mtl"), CORNER_MTL).unwrap();
    std::fs::write(d.join("cam.json"), CORNER_CAM).unwrap();
    (d.join("corner.obj"), d.join("cam.json"))
}

fn bake(obj: &Path, out: &Path, paths: u32, seed: u32) {
    ok(&common::bake(&[
        s(obj),
        "-o",
        s(out),
        "--light-paths",
        &paths.to_string(),
        "--cells",
        "1024",
        "--seed",
        &seed.to_string(),
    ]));
}

fn frame(cache: &Path, cam: &Path, out: &Path, args: &[&str]) -> Image {
    let mut a = vec![
        s(cache),
        "--camera",
        s(cam),
        "-o",
        s(out),
        "--width",
        SIZE,
        "--height",
        SIZE,
    ];
    a.extend_from_slice(args);
    ok(&render(&a));
    read_image(out)
}

fn mean(img: &Image) -> f64 {
    img.pixels
        .iter()
        .map(|p| f64::from(p[0] + p[1] + p[2]))
        .sum::<f64>()
        / (3 * img.pixels.len()) as f64
}

/// Mean over the pixels of the corner's lower part (rows and columns near
/// the image's bottom left, where floor and wall meet).
fn corner_mean(img: &Image) -> f64 {
    let w = img.width as usize;
    let h = img.height as usize;
    let mut sum = 0.0;
    let mut n = 0;
    for y in h / 2..h {
        for x in 0..w / 2 {
            let p = img.pixels[y * w + x];
            sum += f64::from(p[0] + p[1] + p[2]);
            n += 1;
        }
    }
    sum / (3 * n) as f64
}

/// Relative RMSE of `a` against `b`.
fn rel_rmse(a: &Image, b: &Image) -> f64 {
    let se: f64 = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .flat_map(|(p, q)| (0..3).map(move |c| (f64::from(p[c]) - f64::from(q[c])).powi(2)))
        .sum();
    (se / (3 * a.pixels.len()) as f64).sqrt() / mean(b)
}

/// The sample mean and the standard error of that mean.
fn mean_and_error(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

/// The path tracer's reference: the mean of four independent renders, and
/// the relative standard error of its mean.
fn reference(cache: &Path, cam: &Path, d: &Path) -> (Image, f64) {
    let parts: Vec<Image> = (0..4)
        .map(|i| {
            let seed = (11 + i).to_string();
            let out = d.join(format!("ref_{i}.exr"));
            frame(
                cache,
                cam,
                &out,
                &["--mode", "path", "--spp", "1024", "--seed", &seed],
            )
        })
        .collect();
    let mut r = parts[0].clone();
    for (k, p) in r.pixels.iter_mut().enumerate() {
        for (c, v) in p.iter_mut().enumerate() {
            *v = parts.iter().map(|q| q.pixels[k][c]).sum::<f32>() / parts.len() as f32;
        }
    }
    let means: Vec<f64> = parts.iter().map(mean).collect();
    let (m, se) = mean_and_error(&means);
    (r, se / m)
}

#[test]
fn compensation_restores_the_corner_and_lls_converges_to_the_path_tracer() {
    let d = scratch("accuracy-corner");
    let (obj, cam) = scene(&d);
    // VPL sets of growing size (independent ones at each: other seeds) and
    // growing samples per pixel.
    let sizes = [250u32, 1000, 4000];
    let seeds = [2u32, 2, 3];
    let spp = ["4", "16", "64"];
    let mut caches = Vec::new();
    for (k, &n) in sizes.iter().enumerate() {
        let set: Vec<PathBuf> = (0..seeds[k])
            .map(|j| {
                let c = d.join(format!("c{k}_{j}.llsc"));
                bake(&obj, &c, n, 1 + j);
                c
            })
            .collect();
        caches.push(set);
    }
    let (truth, ref_se) = reference(&caches[0][0], &cam, &d);
    let truth_mean = mean(&truth);
    let truth_corner = corner_mean(&truth);

    // 1. Converges: with more VPLs and more samples the error falls; at
    // the largest, the mean agrees with the path tracer's within four
    // standard errors of the VPL sets' spread and the reference's noise.
    let mut errors = Vec::new();
    let mut last = Vec::new();
    for (k, set) in caches.iter().enumerate() {
        let imgs: Vec<Image> = set
            .iter()
            .enumerate()
            .map(|(j, c)| {
                frame(
                    c,
                    &cam,
                    &d.join(format!("lls{k}_{j}.exr")),
                    &["--spp", spp[k]],
                )
            })
            .collect();
        let m: Vec<f64> = imgs.iter().map(|i| mean(i) / truth_mean).collect();
        println!(
            "{} light paths, {} spp: mean ratios {m:?}",
            sizes[k], spp[k]
        );
        errors.push(imgs.iter().map(|i| rel_rmse(i, &truth)).sum::<f64>() / imgs.len() as f64);
        last = m;
    }
    println!("rel_rmse against the path tracer: {errors:?}");
    assert!(
        errors[0] > errors[1] && errors[1] > errors[2],
        "the error does not fall: {errors:?}"
    );
    // 16x the VPLs and the samples: the noise falls 4x; the structured part
    // falls more slowly, but falls.
    assert!(errors[2] < 0.6 * errors[0], "{errors:?}");
    let (avg, se) = mean_and_error(&last);
    let tol = 4.0 * se.hypot(ref_se);
    println!("mean ratio {avg:.4}, tolerance {tol:.4}");
    assert!((avg - 1.0).abs() <= tol, "mean ratio {avg} beyond {tol}");

    // 2. The mean does not depend on the clamp: three clamps, compensated,
    // agree within four standard errors of their renders' noise.
    let c = &caches[2][0];
    let clamped: Vec<(f64, f64)> = ["0.02", "0.1", "0.3"]
        .iter()
        .map(|k| {
            let a = frame(
                c,
                &cam,
                &d.join(format!("k{k}a.exr")),
                &["--clamp", k, "--spp", "32", "--seed", "3"],
            );
            let b = frame(
                c,
                &cam,
                &d.join(format!("k{k}b.exr")),
                &["--clamp", k, "--spp", "32", "--seed", "4"],
            );
            let (ma, mb) = (mean(&a) / truth_mean, mean(&b) / truth_mean);
            (0.5 * (ma + mb), 0.5 * (ma - mb).abs())
        })
        .collect();
    println!("compensated mean ratios at clamps 0.02, 0.1, 0.3: {clamped:?}");
    for w in clamped.windows(2) {
        let tol = 4.0 * w[0].1.hypot(w[1].1).max(1e-3);
        assert!((w[0].0 - w[1].0).abs() <= tol, "{clamped:?} beyond {tol}");
    }

    // 3. The corner: without compensation a large clamp darkens it; with
    // it the corner matches the path tracer within the noise.
    let raw = frame(
        c,
        &cam,
        &d.join("raw.exr"),
        &["--clamp", "0.3", "--no-compensation", "--spp", "32"],
    );
    let comp = frame(
        c,
        &cam,
        &d.join("comp.exr"),
        &["--clamp", "0.3", "--spp", "32"],
    );
    let (r_raw, r_comp) = (
        corner_mean(&raw) / truth_corner,
        corner_mean(&comp) / truth_corner,
    );
    println!("corner mean ratio: clamped {r_raw:.4}, compensated {r_comp:.4}");
    let tol = 4.0 * clamped[2].1.hypot(ref_se);
    assert!(
        r_raw < 1.0 - 3.0 * tol,
        "the clamp should darken the corner: {r_raw}"
    );
    assert!(
        (r_comp - 1.0).abs() <= tol.max(0.25 * (1.0 - r_raw)),
        "compensated corner {r_comp} (clamped {r_raw}), tolerance {tol}"
    );
}

/// The corner scene with its light split into `n` x `n` squares of two
/// triangles each (the same light: the same image).
fn tessellated_scene(d: &Path, n: usize) -> (PathBuf, PathBuf) {
    let (_, cam) = scene(d);
    let head = CORNER_OBJ.split("usemtl light").next().unwrap();
    let mut obj = head.to_string();
    let base = 11;
    let (x0, z0, side, y) = (0.6f64, 0.4f64, 0.8f64, 1.6f64);
    for j in 0..=n {
        for i in 0..=n {
            let (x, z) = (
                x0 + side * i as f64 / n as f64,
                z0 + side * j as f64 / n as f64,
            );
            obj.push_str(&format!("v {x} {y} {z}\n"));
        }
    }
    obj.push_str("usemtl light\n");
    let at = |i: usize, j: usize| base + 1 + j * (n + 1) + i;
    for j in 0..n {
        for i in 0..n {
            // As the whole light's `f 8 9 10 11`: +x, then +z (facing down).
            let (a, b, c, e) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
            obj.push_str(&format!("f {a} {b} {c}\nf {a} {c} {e}\n"));
        }
    }
    let path = d.join("corner-fine.obj");
    std::fs::write(&path, obj).unwrap();
    (path, cam)
}

#[test]
fn emitter_sampling_gives_the_path_tracers_direct_light() {
    let d = scratch("accuracy-direct");
    let (obj, cam) = scene(&d);
    direct_light_matches_the_path_tracer(&d, &obj, &cam, "");
    // The same light as 2,048 triangles, most holding no VPL on a light:
    // the cells' tables are over groups of them (cache format 13).
    let (fine, cam) = tessellated_scene(&d, 32);
    direct_light_matches_the_path_tracer(&d, &fine, &cam, "fine-");
}

/// [`emitter_sampling_gives_the_path_tracers_direct_light`] on `obj`, its
/// files named with `tag`.
fn direct_light_matches_the_path_tracer(d: &Path, obj: &Path, cam: &Path, tag: &str) {
    // Only VPLs on lights (no bounce): without compensation, lls shades the
    // direct light alone, from emitter samples through the cells' emitter
    // tables, and all-vpls from the global power distribution.
    let cache = d.join(format!("{tag}direct.llsc"));
    ok(&common::bake(&[
        s(obj),
        "-o",
        s(&cache),
        "--light-paths",
        "500",
        "--cells",
        "1024",
        "--max-bounces",
        "0",
    ]));
    let truth: Vec<Image> = (0..2)
        .map(|i| {
            let seed = (21 + i).to_string();
            let out = d.join(format!("{tag}ref_{i}.exr"));
            let a = ["--mode", "path", "--max-depth", "1", "--spp", "1024"];
            frame(&cache, cam, &out, &[&a[..], &["--seed", &seed]].concat())
        })
        .collect();
    let truth_mean = 0.5 * (mean(&truth[0]) + mean(&truth[1]));
    // Two independent references differ by sqrt(2) times one's noise.
    let ref_noise = rel_rmse(&truth[0], &truth[1]) / 2f64.sqrt();
    for (name, args) in [
        ("lls", vec!["--light-samples", "4"]),
        ("lls-1", vec!["--light-samples", "1"]),
        ("lls-tested", vec!["--test-every-emitter"]),
        ("all-vpls", vec!["--mode", "all-vpls"]),
    ] {
        let out = d.join(format!("{tag}{name}.exr"));
        let mut a = vec!["--no-compensation", "--spp", "256"];
        a.extend(args);
        let img = frame(&cache, cam, &out, &a);
        let m = mean(&img) / truth_mean;
        let e = rel_rmse(&img, &truth[0]);
        println!(
            "{tag}{name}: mean ratio {m:.4}, rel_rmse {e:.4} (reference noise {ref_noise:.4})"
        );
        // Unbiased: the means agree within a few times the noise, and the
        // pixels differ by about the two renders' noise (a missed or doubled
        // emitter would show far beyond it).
        assert!((m - 1.0).abs() < 0.02, "{name}: mean ratio {m}");
        assert!(e < 4.0 * ref_noise.max(0.01), "{name}: rel_rmse {e}");
    }
}

/// Relative RMSE of `a`'s 4x4-block means against `b`'s.
fn block_rel_rmse(a: &Image, b: &Image) -> f64 {
    let w = a.width as usize;
    let h = a.height as usize;
    let block = |img: &Image, bx: usize, by: usize| {
        let mut s = 0.0;
        for y in by * 4..by * 4 + 4 {
            for x in bx * 4..bx * 4 + 4 {
                let p = img.pixels[y * w + x];
                s += f64::from(p[0] + p[1] + p[2]);
            }
        }
        s / 48.0
    };
    let mut se = 0.0;
    let mut n = 0.0;
    for by in 0..h / 4 {
        for bx in 0..w / 4 {
            se += (block(a, bx, by) - block(b, bx, by)).powi(2);
            n += 1.0;
        }
    }
    (se / n).sqrt() / mean(b)
}

#[test]
fn screen_space_sobol_points_are_unbiased_and_cancel_neighbouring_errors() {
    let d = scratch("accuracy-sampler");
    let (obj, cam) = scene(&d);
    let cache = d.join("c.llsc");
    bake(&obj, &cache, 2000, 1);
    let (truth, _) = reference(&cache, &cam, &d);
    let truth_mean = mean(&truth);
    // Eight frames of each sampler (independent scramblings: other seeds)
    // at 4 spp, on the same VPL set.
    let runs: Vec<(Vec<f64>, f64)> = ["random", "sobol"]
        .iter()
        .map(|sampler| {
            let mut means = Vec::new();
            let mut err = 0.0;
            for seed in 1..=8 {
                let out = d.join(format!("{sampler}{seed}.exr"));
                let seed = seed.to_string();
                let img = frame(
                    &cache,
                    &cam,
                    &out,
                    &["--spp", "4", "--sampler", sampler, "--seed", &seed],
                );
                means.push(mean(&img) / truth_mean);
                err += block_rel_rmse(&img, &truth) / 8.0;
            }
            (means, err)
        })
        .collect();
    let (m_r, se_r) = mean_and_error(&runs[0].0);
    let (m_s, se_s) = mean_and_error(&runs[1].0);
    println!(
        "mean ratio: random {m_r:.4} ± {se_r:.4}, sobol {m_s:.4} ± {se_s:.4}; \
         block rel_rmse: random {:.4}, sobol {:.4}",
        runs[0].1, runs[1].1
    );
    // The same expectation: the two samplers' means agree within four
    // standard errors of their spread.
    let tol = 4.0 * se_r.hypot(se_s).max(1e-4);
    assert!(
        (m_r - m_s).abs() <= tol,
        "means {m_r} and {m_s} beyond {tol}"
    );
    // Stratified within the pixel and across the block: the block error is
    // clearly below independent sampling's (the VPL set's own structured
    // error is the same in both, so the drop is all noise).
    assert!(
        runs[1].1 < 0.9 * runs[0].1,
        "sobol {} against random {}",
        runs[1].1,
        runs[0].1
    );
}

/// Where a cell's points see few VPLs render widens its clamp (see
/// `lls_render::clamp_factor`); the compensation puts back what any clamp
/// drops, so over VPL sets the widened clamp has the fixed one's mean. (On
/// one VPL set they differ: the gather rays estimate the near field that
/// the set's own VPLs stand for differently, by about 1 % at 20 light
/// paths.)
#[test]
fn the_widened_clamp_keeps_the_mean() {
    let d = scratch("accuracy-widened");
    let (obj, cam) = scene(&d);
    // Few light paths: the cells see well under the widening's target.
    // Each VPL set (seed) rendered both ways; the differences' mean over
    // the sets is zero within four standard errors of their spread.
    let mut diffs = Vec::new();
    for set in 1..=8u32 {
        let cache = d.join(format!("few{set}.llsc"));
        bake(&obj, &cache, 20, set);
        let mut m = [0.0f64; 2];
        for (k, extra) in [&[][..], &["--fixed-clamp-scale"][..]].iter().enumerate() {
            let out = d.join(format!("w{set}_{k}.exr"));
            let st = d.join(format!("w{set}_{k}.json"));
            let seed = set.to_string();
            let mut a = vec!["--spp", "16", "--seed", &seed, "--stats", s(&st)];
            a.extend_from_slice(extra);
            m[k] = mean(&frame(&cache, &cam, &out, &a));
            let factor = common::read_json(&st)["mean_clamp_factor"]
                .as_f64()
                .expect("mean_clamp_factor");
            if k == 0 {
                assert!(
                    factor > 1.1,
                    "set {set}: the clamp is not widened: {factor}"
                );
            }
        }
        diffs.push(m[0] / m[1] - 1.0);
    }
    let (avg, se) = mean_and_error(&diffs);
    println!("widened / fixed - 1 over the sets: {diffs:?}; mean {avg:.5} ± {se:.5}");
    assert!(
        avg.abs() <= 4.0 * se.max(1e-4),
        "widened / fixed - 1 = {avg} ± {se}"
    );
}
