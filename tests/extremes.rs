//! Numerical stability at the extremes, end to end through the real `bake`
//! and `render` binaries: scene scale and position, degenerate geometry,
//! emission and albedo ranges, VPL and cell counts, tiny gaps, importance
//! sampling limits and the accumulation of many contributions. Every image
//! goes through `read_image` (no NaN, Inf or negative pixel).

mod common;

use common::*;
use lls_core::image::{Image, compare};
use std::path::{Path, PathBuf};

const CORNELL: &str = "scenes/cornell-box/cornell.obj";
const CORNELL_MTL: &str = "scenes/cornell-box/cornell.mtl";
const CORNELL_CAM: &str = "scenes/cornell-box/camera.json";
const FURNACE: &str = "tests/data/furnace.obj";
const FURNACE_CAM: &str = "tests/data/furnace-camera.json";
const ROOM: &str = "tests/data/room.obj";
const ROOM_CAM: &str = "tests/data/room-camera.json";
const EXTREMES: &str = "tests/data/extremes";

/// The quick bake every Cornell variant gets (same flags and seed).
const QUICK: &[&str] = &[
    "--light-paths",
    "256",
    "--cells",
    "2048",
    "--cell-samples",
    "16",
    "--seed",
    "1",
];

fn path(rel: &str) -> PathBuf {
    root().join(rel)
}

/// Bakes `scene` into `dir/name` with `flags`; panics with the output on
/// failure.
fn bake_to(scene: &Path, dir: &Path, name: &str, flags: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec![s(scene), "-o", s(&out)];
    args.extend_from_slice(flags);
    ok(&bake(&args));
    out
}

/// Renders one frame; returns the checked image and the stats JSON.
fn render_to(
    cache: &Path,
    cam: &Path,
    out: &Path,
    size: u32,
    flags: &[&str],
) -> (Image, serde_json::Value) {
    let st = out.with_extension("json");
    let w = size.to_string();
    let mut args = vec![
        s(cache),
        "--camera",
        s(cam),
        "-o",
        s(out),
        "--width",
        &w,
        "--height",
        &w,
        "--stats",
        s(&st),
    ];
    args.extend_from_slice(flags);
    ok(&render(&args));
    (read_image(out), read_json(&st))
}

/// The same frame in lls mode and in all-vpls mode, both with `flags`
/// (`dir/NAME-lls.exr`, `dir/NAME-all.exr`): the lls image and stats, and
/// the all-vpls image.
fn render_both_modes(
    cache: &Path,
    cam: &Path,
    dir: &Path,
    name: &str,
    size: u32,
    flags: &[&str],
) -> (Image, serde_json::Value, Image) {
    let (lls, st) = render_to(
        cache,
        cam,
        &dir.join(format!("{name}-lls.exr")),
        size,
        flags,
    );
    let all_flags = [flags, &["--mode", "all-vpls"]].concat();
    let (all, _) = render_to(
        cache,
        cam,
        &dir.join(format!("{name}-all.exr")),
        size,
        &all_flags,
    );
    (lls, st, all)
}

/// Writes `src` into `dir` with every `v` line mapped by `f` (f64), and
/// copies the MTL beside it (`mtl` replaced by `mtl_text` when given).
fn write_mapped(
    src: &Path,
    dir: &Path,
    f: &dyn Fn([f64; 3]) -> [f64; 3],
    mtl_text: Option<&str>,
) -> PathBuf {
    let text = std::fs::read_to_string(src).unwrap();
    let mut out = String::new();
    for line in text.lines() {
        let mut w = line.split_whitespace();
        if w.next() == Some("v") {
            let c: Vec<f64> = w.map(|x| x.parse().unwrap()).collect();
            let m = f([c[0], c[1], c[2]]);
            out.push_str(&format!("v {:e} {:e} {:e}\n", m[0], m[1], m[2]));
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    let obj = dir.join(src.file_name().unwrap());
    std::fs::write(&obj, out).unwrap();
    let mtl_src = src.with_extension("mtl");
    let mtl = match mtl_text {
        Some(t) => t.to_string(),
        None => std::fs::read_to_string(&mtl_src).unwrap(),
    };
    std::fs::write(dir.join(mtl_src.file_name().unwrap()), mtl).unwrap();
    obj
}

/// Writes a camera JSON whose eye and target are mapped by `f`; the target
/// is moved 1000 view lengths out first, so the mapped view direction does
/// not lose bits when translated far from the origin.
fn write_camera(src: &Path, dst: &Path, f: &dyn Fn([f64; 3]) -> [f64; 3]) {
    let v = read_json(src);
    let get = |k: &str| -> [f64; 3] {
        let a = v[k].as_array().unwrap();
        [
            a[0].as_f64().unwrap(),
            a[1].as_f64().unwrap(),
            a[2].as_f64().unwrap(),
        ]
    };
    let eye = get("eye");
    let target = get("target");
    let far: [f64; 3] = std::array::from_fn(|i| eye[i] + 1000.0 * (target[i] - eye[i]));
    let cam = serde_json::json!({
        "eye": f(eye),
        "target": f(far),
        "up": v["up"],
        "fov_y_deg": v["fov_y_deg"],
    });
    std::fs::write(dst, cam.to_string()).unwrap();
}

/// Cornell MTL text with the light's Ke multiplied by `k`.
fn cornell_mtl_with_light_scale(k: f64) -> String {
    let text = std::fs::read_to_string(path(CORNELL_MTL)).unwrap();
    let mut out = String::new();
    let mut in_light = false;
    for line in text.lines() {
        if let Some(name) = line.strip_prefix("newmtl ") {
            in_light = name.trim() == "light";
        }
        if in_light && line.starts_with("Ke ") {
            let c: Vec<f64> = line[3..]
                .split_whitespace()
                .map(|x| x.parse::<f64>().unwrap() * k)
                .collect();
            out.push_str(&format!("Ke {:e} {:e} {:e}\n", c[0], c[1], c[2]));
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

fn scaled(img: &Image, k: f64) -> Image {
    let mut o = img.clone();
    for p in &mut o.pixels {
        for c in p.iter_mut() {
            *c = (f64::from(*c) * k) as f32;
        }
    }
    o
}

/// The Cornell box scaled by 1e-4 and 1e5 and translated by +1e5 renders
/// the same image as the original: radiance is scale-invariant (VPL flux
/// scales with the emitter area, the geometry term with 1/d²; the clamp is
/// relative to the scene radius), and nothing leaks or acnes at either end.
#[test]
fn scene_scale_and_offset_do_not_change_the_image() {
    let d = scratch("extremes-scale");
    let base_dir = d.join("base");
    std::fs::create_dir_all(&base_dir).unwrap();
    let ident = |p: [f64; 3]| p;
    let obj = write_mapped(&path(CORNELL), &base_dir, &ident, None);
    let cam = base_dir.join("camera.json");
    write_camera(&path(CORNELL_CAM), &cam, &ident);
    let cache = bake_to(&obj, &base_dir, "c.llsc", QUICK);
    let modes = ["lls", "all-vpls"];
    let base: Vec<Image> = modes
        .iter()
        .map(|m| {
            render_to(
                &cache,
                &cam,
                &base_dir.join(format!("{m}.exr")),
                48,
                &["--mode", m],
            )
            .0
        })
        .collect();

    type Map = Box<dyn Fn([f64; 3]) -> [f64; 3]>;
    // (name, map, relMSE bound, mean-ratio bound). Scaling is exact in
    // binary floating point up to rounding; at +1e5 f32 positions keep only
    // 1.4e-5 of the box size, so a few compensation gather rays near edges
    // land on the other triangle and draw other samples there, and the
    // cells' clamp distances and cuts, decided from those positions, differ
    // a little: changes at the level of noise and of the cut error
    // (measured 4.0e-4 in mean), not a bias.
    let maps: Vec<(&str, Map, f64, f64)> = vec![
        (
            "scale_1e-4",
            Box::new(|p: [f64; 3]| p.map(|x| x * 1e-4)),
            1e-3,
            1e-4,
        ),
        (
            "scale_1e5",
            Box::new(|p: [f64; 3]| p.map(|x| x * 1e5)),
            1e-3,
            1e-4,
        ),
        (
            "offset_1e5",
            Box::new(|p: [f64; 3]| p.map(|x| x + 1e5)),
            1e-3,
            1e-3,
        ),
    ];
    for (name, f, bound, mean_bound) in &maps {
        let sub = d.join(name);
        std::fs::create_dir_all(&sub).unwrap();
        let obj = write_mapped(&path(CORNELL), &sub, f.as_ref(), None);
        let cam = sub.join("camera.json");
        write_camera(&path(CORNELL_CAM), &cam, f.as_ref());
        let cache = bake_to(&obj, &sub, "c.llsc", QUICK);
        for (m, b) in modes.iter().zip(&base) {
            let (img, _) = render_to(
                &cache,
                &cam,
                &sub.join(format!("{m}.exr")),
                48,
                &["--mode", m],
            );
            let cmp = compare(&img, b).unwrap();
            println!("{name} {m}: {cmp:?}");
            assert!(cmp.relmse < *bound, "{name} {m} vs unscaled: {cmp:?}");
            assert!(
                (cmp.mean_ratio - 1.0).abs() < *mean_bound,
                "{name} {m} vs unscaled: {cmp:?}"
            );
        }
    }
}

/// Degenerate triangles (repeated vertex, collinear), slivers down to one
/// ulp wide, a zero-area emitter, a sliver emitter and coincident duplicated
/// faces bake and render to finite images; lls agrees with all-vpls.
#[test]
fn degenerate_sliver_and_coincident_faces_render_finite() {
    let d = scratch("extremes-degenerate");
    let obj = path(EXTREMES).join("degenerate.obj");
    let out = bake(&[
        s(&obj),
        "-o",
        s(&d.join("c.llsc")),
        QUICK[0],
        QUICK[1],
        QUICK[2],
        QUICK[3],
        QUICK[4],
        QUICK[5],
        // Both modes shade the same VPL sum (no emitter sampling).
        "--direct",
        "vpls",
    ]);
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    // The fixture has 4 zero-area triangles (see its comments).
    assert!(
        err.contains("(4 degenerate triangles dropped)"),
        "degenerate count: {err}"
    );
    let cam = path(CORNELL_CAM);
    let cache = d.join("c.llsc");
    // The light sets, not the compensation's gather noise, are compared.
    let (lls, _) = render_to(&cache, &cam, &d.join("lls.exr"), 48, &["--no-compensation"]);
    let (all, _) = render_to(
        &cache,
        &cam,
        &d.join("all.exr"),
        48,
        &["--mode", "all-vpls", "--no-compensation"],
    );
    let (unclamped, _) = render_to(
        &cache,
        &cam,
        &d.join("unclamped.exr"),
        32,
        &["--mode", "all-vpls", "--clamp", "0"],
    );
    assert!(unclamped.mean()[0] > 0.0);
    let m = compare(&lls, &all).unwrap();
    println!("degenerate lls vs all-vpls: {m:?}");
    assert!((m.mean_ratio - 1.0).abs() < 0.02, "{m:?}");
    assert!(m.rel_rmse < 0.1, "{m:?}");
}

/// A scene whose only emitter has zero area has no light.
#[test]
fn zero_area_emitter_alone_is_no_light() {
    let d = scratch("extremes-zero-emitter");
    let text = std::fs::read_to_string(path(CORNELL)).unwrap();
    assert!(text.contains("f 61 62 63 64"));
    // The light quad's face with repeated corners: two zero-area triangles.
    let obj = d.join("cornell.obj");
    std::fs::write(&obj, text.replace("f 61 62 63 64", "f 61 61 62 62")).unwrap();
    std::fs::copy(path(CORNELL_MTL), d.join("cornell.mtl")).unwrap();
    let out = bake(&[s(&obj), "-o", s(&d.join("c.llsc"))]);
    fails_with(&out, "no light");
    assert!(!d.join("c.llsc").exists());
}

/// Ke of the Cornell light from 1e-6 to 1e6: the image scales linearly
/// (mean ratio = Ke ratio within 1e-5 relative, measured 4e-7; pixel by
/// pixel relmse below 1e-9, measured 1.7e-10: the emitter draws' CDF
/// rounds differently at other scales, so a few draws pick the
/// neighbouring emitter).
#[test]
fn emission_scales_the_image_linearly() {
    let d = scratch("extremes-emission");
    let cam = path(CORNELL_CAM);
    let mut base = None;
    for (i, k) in [1.0, 1e-6, 1e6].into_iter().enumerate() {
        let sub = d.join(format!("k{i}"));
        std::fs::create_dir_all(&sub).unwrap();
        let mtl = cornell_mtl_with_light_scale(k);
        let obj = write_mapped(&path(CORNELL), &sub, &|p| p, Some(&mtl));
        let cache = bake_to(&obj, &sub, "c.llsc", QUICK);
        let (img, _) = render_to(&cache, &cam, &sub.join("lls.exr"), 48, &[]);
        let Some(b) = &base else {
            base = Some(img);
            continue;
        };
        let back = scaled(&img, 1.0 / k);
        let m = compare(&back, b).unwrap();
        println!("Ke x{k:e}: {m:?}");
        assert!((m.mean_ratio - 1.0).abs() < 1e-5, "Ke x{k:e}: {m:?}");
        assert!(m.relmse < 1e-9, "Ke x{k:e}: {m:?}");
    }
}

/// Writes the furnace cube with Kd `kd` (Ke 1) into `dir`.
fn furnace_with_kd(dir: &Path, kd: f64) -> PathBuf {
    let mtl = format!("newmtl f\nKd {kd} {kd} {kd}\nKe 1 1 1\n");
    write_mapped(&path(FURNACE), dir, &|p| p, Some(&mtl))
}

/// The white furnace at albedo 0 (radiance = Ke = 1) and 0.95 (radiance
/// Ke/(1-Kd) = 20) in path mode: Russian roulette ends the long paths, and
/// the energy is right. 16x16 at 64 spp: 16384 paths; at Kd 0.95 the
/// per-path standard deviation is about the mean, so the image mean is
/// within about 0.8 % (1 sigma); the bound is 3 %.
#[test]
fn furnace_albedo_zero_and_near_one() {
    let d = scratch("extremes-furnace");
    for (kd, expect, tol) in [(0.0, 1.0, 1e-4), (0.95, 20.0, 0.03)] {
        let sub = d.join(format!("kd{kd}"));
        std::fs::create_dir_all(&sub).unwrap();
        let obj = furnace_with_kd(&sub, kd);
        let cache = bake_to(
            &obj,
            &sub,
            "f.llsc",
            &["--cells", "64", "--light-paths", "16"],
        );
        let (img, _) = render_to(
            &cache,
            &path(FURNACE_CAM),
            &sub.join("path.exr"),
            16,
            &["--mode", "path", "--spp", "64"],
        );
        let m = img.mean();
        println!("furnace Kd {kd}: mean {m:?}, expected {expect}");
        for c in m {
            assert!(
                ((c - expect) / expect).abs() < tol,
                "furnace Kd {kd}: mean {m:?}, expected {expect}"
            );
        }
    }
}

/// One VPL (one light path, no bounce): bakes, and both VPL modes render a
/// finite, lit image.
#[test]
fn a_single_vpl() {
    let d = scratch("extremes-one-vpl");
    let st = d.join("bake.json");
    bake_to(
        &path(CORNELL),
        &d,
        "c.llsc",
        &[
            "--light-paths",
            "1",
            "--max-bounces",
            "0",
            "--cells",
            "256",
            "--cell-samples",
            "8",
            "--stats",
            s(&st),
        ],
    );
    assert_eq!(read_json(&st)["vpls"].as_f64(), Some(1.0));
    let cache = d.join("c.llsc");
    let cam = path(CORNELL_CAM);
    let (lls, stats, all) = render_both_modes(&cache, &cam, &d, "one", 32, &[]);
    assert_eq!(stats["vpls"].as_u64(), Some(1));
    let m = compare(&lls, &all).unwrap();
    println!("one VPL lls vs all-vpls: {m:?}");
    assert!((m.mean_ratio - 1.0).abs() < 0.05, "{m:?}");
    assert!(all.mean().iter().all(|&c| c > 0.0));
}

/// One million light paths (about 2.9 million VPLs) on the Cornell box: the
/// bake succeeds and the cache is the VPL array plus a few kilobytes (the
/// cells are too small for light sets, so the pairs are not classified;
/// a classifying bake of that size takes minutes). A 2x2 all-vpls frame
/// over all of them is finite.
#[test]
fn a_million_light_paths() {
    let d = scratch("extremes-many-vpls");
    let st = d.join("bake.json");
    let cache = bake_to(
        &path(CORNELL),
        &d,
        "c.llsc",
        &[
            "--light-paths",
            "1000000",
            "--cells",
            "16",
            "--cell-samples",
            "1",
            "--stats",
            s(&st),
        ],
    );
    let stats = read_json(&st);
    let vpls = stats["vpls"].as_f64().unwrap() as u64;
    let size = std::fs::metadata(&cache).unwrap().len();
    println!("1M light paths: {vpls} VPLs, cache {size} bytes");
    assert!(vpls >= 2_000_000, "{vpls} VPLs");
    // 56 bytes per VPL, and at most one internal light-tree node of 64
    // bytes per VPL (the leaves are the VPLs themselves).
    let vpl_bytes = vpls * 56;
    assert!(
        size >= vpl_bytes && size <= vpl_bytes + vpls * 64 + 64 * 1024,
        "cache {size} bytes for {vpls} VPLs ({vpl_bytes} bytes of VPLs)"
    );
    let (img, st) = render_to(
        &cache,
        &path(CORNELL_CAM),
        &d.join("all.exr"),
        2,
        &["--mode", "all-vpls"],
    );
    assert_eq!(st["vpls"].as_u64(), Some(vpls));
    assert!(img.mean()[0] > 0.0);
}

/// One requested cell: the bake and both VPL modes work. The one SSP covers
/// one wall; the bake adds a few cells (at most 1/8 of the request + 16) for
/// the surfaces it cannot cover, and points beyond those fall back to all
/// VPLs.
#[test]
fn a_single_cell() {
    let d = scratch("extremes-one-cell");
    let cache = bake_to(
        &path(CORNELL),
        &d,
        "c.llsc",
        &[
            "--cells",
            "1",
            "--cell-samples",
            "16",
            "--light-paths",
            "128",
        ],
    );
    let cam = path(CORNELL_CAM);
    let (lls, st, all) = render_both_modes(&cache, &cam, &d, "one", 32, &[]);
    let cells = st["cells"].as_u64().unwrap();
    assert!((1..=17).contains(&cells), "{st}");
    let m = compare(&lls, &all).unwrap();
    println!("one cell lls vs all-vpls: {m:?}, stats {st}");
    assert!((m.mean_ratio - 1.0).abs() < 0.05, "{m:?}");
}

/// `--cell-samples 1` leaves every cell below the minimum sample count
/// (4): no cell has a light set (none to borrow either), every point falls
/// back to every VPL: exact lls equals exact all-vpls exactly, and with a
/// shadow-ray budget lls draws it down the light tree. (Duplicate SSP positions are
/// covered by `kdtree_matches_linear_scan` in crates/lls-core/src/cells.rs,
/// whose 5000-point case duplicates positions.)
#[test]
fn cells_without_samples_fall_back_to_all_vpls() {
    let d = scratch("extremes-no-samples");
    let st = d.join("bake.json");
    let cache = bake_to(
        &path(CORNELL),
        &d,
        "c.llsc",
        &[
            "--cells",
            "256",
            "--cell-samples",
            "1",
            "--light-paths",
            "128",
            "--stats",
            s(&st),
        ],
    );
    let b = read_json(&st);
    assert_eq!(b["cells_without_set"], b["cells"], "{b}");
    let cam = path(CORNELL_CAM);
    // Exact lls (`--shadow-rays 0`, and at the gather hits): the fallback
    // tests every VPL.
    let exact = ["--shadow-rays", "0", "--gather-shadow-rays", "0"];
    let (lls, st, all) = render_both_modes(&cache, &cam, &d, "exact", 32, &exact);
    assert_eq!(st["cell_points"].as_u64(), Some(0), "{st}");
    assert!(st["fallback_points"].as_u64().unwrap() > 0, "{st}");
    assert!(lls.pixels == all.pixels, "lls differs from all-vpls");

    // With a shadow-ray budget (the default) the fallback points draw it
    // down the light tree over every VPL: the same image up to noise (no
    // compensation in either, so that only the draws differ), and a draw
    // weighs the VPLs of one leaf, not every VPL.
    let spp = ["--spp", "64", "--no-compensation"];
    let (drawn, st, exact) = render_both_modes(&cache, &cam, &d, "drawn", 32, &spp);
    let m = lls_core::image::compare_blocks(&drawn, &exact, 4, None).unwrap();
    println!("tree draws vs every VPL: {m:?}, stats {st}");
    assert!((m.mean_ratio - 1.0).abs() < 0.01, "{m:?}");
    assert!(m.rel_rmse < 0.05, "{m:?}");
    let points = st["fallback_points"].as_u64().unwrap();
    let vpls = st["vpls"].as_u64().unwrap();
    let evals = st["vpl_evaluations"].as_u64().unwrap();
    assert!(
        evals * 4 < points * vpls,
        "{evals} VPL evaluations at {points} points: {st}"
    );
}

/// Two parallel quads 1e-6 apart (relative to a unit scene) under a light:
/// the top one is lit smoothly (no acne: every pixel lit, max/min bounded),
/// nothing leaks into the gap, and the unclamped estimate stays finite.
#[test]
fn tiny_gap_between_parallel_quads() {
    let d = scratch("extremes-gap");
    let obj = path(EXTREMES).join("gap.obj");
    let cache = bake_to(
        &obj,
        &d,
        "g.llsc",
        &[
            "--light-paths",
            "256",
            "--cells",
            "1024",
            "--cell-samples",
            "16",
        ],
    );
    // No VPL lands in the gap (on the lower quad under the upper one).
    let c = lls_cache::Cache::open(&cache, &lls_cache::OpenOptions::default()).unwrap();
    let in_gap = c
        .baked()
        .vpls
        .iter()
        .filter(|v| v.pos[0].abs() < 0.49 && v.pos[2].abs() < 0.49 && v.pos[1] < 0.5e-6)
        .count();
    assert_eq!(in_gap, 0, "{in_gap} VPLs leaked into the gap");
    let cam = path(EXTREMES).join("gap-camera.json");
    for (name, flags) in [
        ("lls", &["--mode", "lls"][..]),
        ("all", &["--mode", "all-vpls"][..]),
        ("unclamped", &["--mode", "all-vpls", "--clamp", "0"][..]),
        ("path", &["--mode", "path", "--spp", "4"][..]),
    ] {
        let (img, _) = render_to(&cache, &cam, &d.join(format!("{name}.exr")), 32, flags);
        let lum: Vec<f32> = img.pixels.iter().map(|p| p[0] + p[1] + p[2]).collect();
        let lo = lum.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = lum.iter().copied().fold(0.0, f32::max);
        println!("gap {name}: min {lo} max {hi}");
        assert!(
            lo > 0.0,
            "gap {name}: an unlit pixel on the top quad (acne)"
        );
        if name != "path" {
            assert!(hi < 3.0 * lo, "gap {name}: min {lo} max {hi}");
        }
    }
}

/// Importance sampling with 1 and 1,000,000 samples per point, and on a
/// scene whose contributions are denormal (Ke 1e-38): finite and
/// non-negative; a million samples agree with adding every VPL.
#[test]
fn importance_sampling_limits_and_denormal_contributions() {
    let d = scratch("extremes-is");
    let cache = bake_to(&path(CORNELL), &d, "c.llsc", QUICK);
    let cam = path(CORNELL_CAM);
    let (exact, _) = render_to(&cache, &cam, &d.join("exact.exr"), 4, &[]);
    let (one, _) = render_to(&cache, &cam, &d.join("one.exr"), 4, &["--is-samples", "1"]);
    let (many, _) = render_to(
        &cache,
        &cam,
        &d.join("many.exr"),
        4,
        &["--is-samples", "1000000"],
    );
    let m1 = compare(&one, &exact).unwrap();
    let mm = compare(&many, &exact).unwrap();
    println!("is 1: {m1:?}\nis 1e6: {mm:?}");
    assert!((mm.mean_ratio - 1.0).abs() < 1e-2, "{mm:?}");
    assert!(mm.rel_rmse < 2e-2, "{mm:?}");

    let sub = d.join("denormal");
    std::fs::create_dir_all(&sub).unwrap();
    let mtl = cornell_mtl_with_light_scale(1e-38 / 17.0);
    let obj = write_mapped(&path(CORNELL), &sub, &|p| p, Some(&mtl));
    let cache = bake_to(&obj, &sub, "c.llsc", QUICK);
    for (name, flags) in [
        ("all", &[][..]),
        ("is1", &["--is-samples", "1"][..]),
        ("is64", &["--is-samples", "64"][..]),
        ("allvpls", &["--mode", "all-vpls"][..]),
    ] {
        let (img, st) = render_to(&cache, &cam, &sub.join(format!("{name}.exr")), 16, flags);
        let m = img.mean();
        println!("denormal {name}: mean {m:?}");
        assert_eq!(st["nonfinite_samples"].as_u64(), Some(0), "{st}");
        assert!(m[0] > 0.0, "denormal {name}: all black");
    }
}

/// About 100k VPLs summed per pixel (all-vpls, convex room, 8x8) against an
/// f64 sum computed here from the cache's VPLs and the same camera rays,
/// hit points and clamp: per-pixel relative error below 1e-5 (the renderer
/// accumulates in f64; with f32 sums it was 6.1e-5 over 198982 VPLs). In
/// the convex room nothing is occluded, so the reference needs no
/// visibility.
#[test]
fn many_vpl_contributions_match_an_f64_sum() {
    use lls_cache::{Cache, OpenOptions};
    use lls_core::Vec3;
    use lls_core::bvh::Tracer;
    use lls_core::camera::{Camera, CameraDesc};
    use lls_core::sampling::Rng;

    let d = scratch("extremes-accumulate");
    let cache_path = bake_to(
        &path(ROOM),
        &d,
        "r.llsc",
        &[
            "--light-paths",
            "50000",
            "--cells",
            "16",
            "--cell-samples",
            "1",
            // Every VPL, those on lights too, summed: the sum checked below.
            "--direct",
            "vpls",
        ],
    );
    let (img, st) = render_to(
        &cache_path,
        &path(ROOM_CAM),
        &d.join("all.exr"),
        8,
        // Independent numbers: the camera rays below replay the pixels'
        // generators.
        &[
            "--mode",
            "all-vpls",
            "--no-compensation",
            "--clamp",
            "0.05",
            "--sampler",
            "random",
        ],
    );
    let cache = Cache::open(&cache_path, &OpenOptions::default()).unwrap();
    let baked = cache.baked();
    let vpls = baked.vpls;
    assert!(vpls.len() >= 100_000, "{} VPLs", vpls.len());
    assert_eq!(st["vpls"].as_u64(), Some(vpls.len() as u64));
    let tracer = Tracer::new(baked.bvh_nodes, baked.bvh_tris, baked.triangles).unwrap();
    let desc = CameraDesc::load(&path(ROOM_CAM)).unwrap();
    let camera = Camera::new(&desc, 8, 8).unwrap();
    let dmin = 0.05f32 * baked.frame.scene_radius;
    let dmin2 = f64::from(dmin * dmin);
    let inv_pi2 = 1.0 / (std::f64::consts::PI * std::f64::consts::PI);
    let mut worst = 0.0f64;
    for y in 0..8u32 {
        for x in 0..8u32 {
            let pixel = u64::from(y) * 8 + u64::from(x);
            let mut rng = Rng::new(1, 0, pixel);
            let (o, dir) = camera.ray(x, y, rng.next_f32(), rng.next_f32());
            let hit = tracer
                .closest_hit(o, dir, f32::INFINITY)
                .expect("closed room");
            let p = hit.point;
            let m = baked.materials[baked.tri_material[p.triangle as usize] as usize];
            let front = p.ng.dot(dir) < 0.0;
            let n: Vec3 = if front { p.ng } else { -p.ng };
            let mut sum = if front { m.ke.map(f64::from) } else { [0.0; 3] };
            let pp = p.p.as_dvec3();
            let nn = n.as_dvec3();
            for v in vpls {
                let w = Vec3::from(v.pos).as_dvec3() - pp;
                let d2 = w.length_squared();
                let cx = nn.dot(w);
                let cv = -Vec3::from(v.normal).as_dvec3().dot(w);
                if !(cx > 0.0 && cv > 0.0 && d2 > 0.0) {
                    continue;
                }
                let k = cx * cv / (d2 * d2.max(dmin2)) * inv_pi2;
                for ((acc, kd), flux) in sum.iter_mut().zip(m.kd).zip(v.flux) {
                    *acc += f64::from(kd) * f64::from(flux) * k;
                }
            }
            let got = img.pixels[pixel as usize];
            for (g, r) in got.iter().zip(sum) {
                let rel = (f64::from(*g) - r).abs() / r.max(1e-30);
                worst = worst.max(rel);
            }
        }
    }
    println!(
        "{} VPLs: worst per-pixel relative error vs f64 {worst:e}",
        vpls.len()
    );
    assert!(worst < 1e-5, "worst relative error {worst:e}");
}

/// The sampled estimators (`--shadow-rays` toward partly visible VPLs,
/// `--is-samples` among fully visible ones) are unbiased: averaged over
/// more samples per pixel they approach the exact lls image (the error
/// falling about as 1/sqrt(spp)) with its mean kept, while tracing a
/// fraction of its shadow rays.
#[test]
fn sampled_estimators_converge_to_exact_lls() {
    let d = scratch("extremes-budget");
    let cache = bake_to(&path(CORNELL), &d, "c.llsc", QUICK);
    let cam = path(CORNELL_CAM);
    let mut errs = Vec::new();
    for spp in ["4", "64"] {
        // The same pixel positions (camera jitter) with and without sampling,
        // and the same clamp at both sample counts (the default widens it
        // past 4 spp, which hands more light to the gather rays).
        let (exact, exact_st) = render_to(
            &cache,
            &cam,
            &d.join(format!("e{spp}.exr")),
            24,
            &["--spp", spp, "--shadow-rays", "0", "--clamp-scale", "2"],
        );
        let flags = [
            "--spp",
            spp,
            "--shadow-rays",
            "8",
            "--is-samples",
            "32",
            "--clamp-scale",
            "2",
        ];
        let (img, st) = render_to(&cache, &cam, &d.join(format!("s{spp}.exr")), 24, &flags);
        let m = compare(&img, &exact).unwrap();
        println!(
            "spp {spp}: {m:?}, shadow rays {} vs {}",
            st["shadow_rays"], exact_st["shadow_rays"]
        );
        assert_eq!(st["nonfinite_samples"].as_u64(), Some(0), "{st}");
        let rays = st["shadow_rays"].as_f64().unwrap();
        assert!(
            rays < exact_st["shadow_rays"].as_f64().unwrap() / 4.0,
            "{st}"
        );
        if spp == "64" {
            assert!((m.mean_ratio - 1.0).abs() < 0.01, "{m:?}");
        }
        errs.push(m.rel_rmse);
    }
    assert!(
        errs[1] < errs[0] / 2.5,
        "error did not fall with spp: {errs:?}"
    );
}

/// The partly visible budget that follows each point's share of light
/// (the default; `--fixed-shadow-rays` spends the whole budget everywhere)
/// draws fewer shadow rays where the fully visible VPLs carry most of a
/// point's light, and stays unbiased: at 64 spp its image approaches the
/// exact lls image as closely as the fixed budget's does, with the same
/// mean, for a fraction of the fixed budget's rays.
#[test]
fn the_shadow_rays_follow_the_partly_visible_share_without_bias() {
    let d = scratch("extremes-share");
    let cache = bake_to(&path(CORNELL), &d, "c.llsc", QUICK);
    let cam = path(CORNELL_CAM);
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        let mut f = vec!["--spp", "64", "--clamp-scale", "2"];
        f.extend_from_slice(extra);
        f
    };
    let (exact, exact_st) = render_to(
        &cache,
        &cam,
        &d.join("e.exr"),
        24,
        &with(&["--shadow-rays", "0"]),
    );
    let fixed_flags = with(&["--shadow-rays", "8", "--fixed-shadow-rays"]);
    let (fixed, fixed_st) = render_to(&cache, &cam, &d.join("f.exr"), 24, &fixed_flags);
    let (share, share_st) = render_to(
        &cache,
        &cam,
        &d.join("s.exr"),
        24,
        &with(&["--shadow-rays", "8"]),
    );
    let mf = compare(&fixed, &exact).unwrap();
    let ms = compare(&share, &exact).unwrap();
    let rays = |st: &serde_json::Value| st["shadow_rays"].as_f64().unwrap();
    println!(
        "fixed {mf:?} ({} rays), share {ms:?} ({} rays), exact {} rays",
        rays(&fixed_st),
        rays(&share_st),
        rays(&exact_st)
    );
    assert_eq!(
        share_st["nonfinite_samples"].as_u64(),
        Some(0),
        "{share_st}"
    );
    // Most of the box's light comes from VPLs a cell sees whole.
    assert!(rays(&share_st) < 0.6 * rays(&fixed_st), "{share_st}");
    assert!((ms.mean_ratio - 1.0).abs() < 0.01, "{ms:?}");
    assert!(
        ms.rel_rmse < 1.5 * mf.rel_rmse.max(1e-3),
        "{ms:?} vs {mf:?}"
    );
}

/// The gather-ray hits draw their cut nodes and partly visible VPLs by
/// the CDFs the cache stores (the cuts' and, cache format 9, each cell's
/// block CDF), with no per-cell table: unbiased against
/// gather hits that sum every cut node and test every partly visible VPL,
/// and they build no sampling table (every table of the frame is a camera
/// point's).
#[test]
fn the_gather_hits_draw_by_the_stored_cdfs_without_bias() {
    let d = scratch("extremes-stored-cdfs");
    let cache = bake_to(&path(CORNELL), &d, "c.llsc", QUICK);
    let cam = path(CORNELL_CAM);
    // One thread, so that each frame's table cache sees the same points
    // in the same order.
    let base = ["--spp", "64", "--clamp-scale", "2", "-j", "1"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        let mut f = base.to_vec();
        f.extend_from_slice(extra);
        f
    };
    let exact_flags = with(&["--gather-shadow-rays", "0", "--gather-is-samples", "0"]);
    let (exact, exact_st) = render_to(&cache, &cam, &d.join("e.exr"), 24, &exact_flags);
    let (drawn, drawn_st) = render_to(&cache, &cam, &d.join("d.exr"), 24, &with(&[]));
    let (_, camera_st) = render_to(
        &cache,
        &cam,
        &d.join("n.exr"),
        24,
        &with(&["--no-compensation"]),
    );
    let m = compare(&drawn, &exact).unwrap();
    let builds = |st: &serde_json::Value| st["table_builds"].as_f64().unwrap();
    println!(
        "drawn vs exact gather hits {m:?}; table builds {} (without gather rays {}), exact {}",
        builds(&drawn_st),
        builds(&camera_st),
        builds(&exact_st)
    );
    assert!(
        drawn_st["gather_hits"].as_f64().unwrap() > 1000.0,
        "{drawn_st}"
    );
    assert_eq!(
        drawn_st["nonfinite_samples"].as_u64(),
        Some(0),
        "{drawn_st}"
    );
    assert!((m.mean_ratio - 1.0).abs() < 0.01, "{m:?}");
    assert!(m.rel_rmse < 0.05, "{m:?}");
    // The gather hits add no table to the camera points' (the same points:
    // the camera samples do not depend on compensation).
    assert_eq!(
        builds(&drawn_st),
        builds(&camera_st),
        "{drawn_st} {camera_st}"
    );
}

/// The cells' far fields (cache format 8: the cut nodes far from a cell
/// summed as one expansion at the points on its plane) are used on the
/// box's walls and move the frame by far less than the cut's own error
/// bound; `--no-far-field` sums every node.
#[test]
fn the_far_field_stands_for_the_far_nodes_within_its_bound() {
    let d = scratch("extremes-far");
    let st = d.join("bake.json");
    let mut flags = QUICK.to_vec();
    flags.extend(["--stats", s(&st)]);
    let cache = bake_to(&path(CORNELL), &d, "c.llsc", &flags);
    let b = read_json(&st);
    assert!(b["far_cells"].as_f64().unwrap() > 0.0, "{b}");
    let cam = path(CORNELL_CAM);
    let (all, all_st) = render_to(&cache, &cam, &d.join("all.exr"), 48, &["--no-far-field"]);
    let (far, far_st) = render_to(&cache, &cam, &d.join("far.exr"), 48, &[]);
    let m = compare(&far, &all).unwrap();
    println!(
        "{m:?}; far points {} of {}",
        far_st["far_points"], far_st["cell_points"]
    );
    assert_eq!(all_st["far_points"].as_u64(), Some(0));
    let used = far_st["far_points"].as_f64().unwrap();
    assert!(
        used > 0.2 * far_st["cell_points"].as_f64().unwrap(),
        "{far_st}"
    );
    assert!(
        far_st["vpl_evaluations"].as_f64().unwrap() < all_st["vpl_evaluations"].as_f64().unwrap(),
        "{far_st}"
    );
    assert!(m.rel_rmse < 2e-3, "{m:?}");
    assert!((m.mean_ratio - 1.0).abs() < 5e-4, "{m:?}");
}

/// Cells left without a light set (here: fewer than 14 of ~16 samples)
/// lend their points to the nearest compatible cell that has one and
/// covers them: most such points borrow a set instead of falling back to
/// testing every VPL, and the image stays close to all-vpls.
#[test]
fn points_of_cells_without_a_set_borrow_a_neighbours() {
    let d = scratch("extremes-borrow");
    let st = d.join("bake.json");
    let mut flags = QUICK.to_vec();
    // The light sets against all VPLs: no emitter sampling in either.
    flags.extend([
        "--min-cell-samples",
        "14",
        "--stats",
        s(&st),
        "--direct",
        "vpls",
    ]);
    let cache = bake_to(&path(CORNELL), &d, "c.llsc", &flags);
    let b = read_json(&st);
    let without = b["cells_without_set"].as_f64().unwrap();
    assert!(without > 0.1 * b["cells"].as_f64().unwrap(), "{b}");
    let cam = path(CORNELL_CAM);
    // Exact light sets against every VPL, without the compensation's noise.
    let exact = ["--shadow-rays", "0", "--no-compensation"];
    let (lls, st) = render_to(&cache, &cam, &d.join("lls.exr"), 48, &exact);
    let (all, _) = render_to(
        &cache,
        &cam,
        &d.join("all.exr"),
        48,
        &["--mode", "all-vpls", "--no-compensation"],
    );
    let borrowed = st["borrowed_cells"].as_u64().unwrap();
    let fallback = st["fallback_points"].as_u64().unwrap();
    println!("borrowed {borrowed}, fallback {fallback}");
    // Without borrowing, all of them would fall back.
    assert!(borrowed > 2 * fallback, "{st}");
    let m = compare(&lls, &all).unwrap();
    println!("{m:?}");
    assert!(m.rel_rmse < 0.05, "{m:?}");
}
