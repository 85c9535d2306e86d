//! End-to-end tests of the real `bake` and `render` binaries.

mod common;

use common::*;
use lls_core::image::{Image, compare};

const CORNELL: &str = "scenes/cornell-box/cornell.obj";
const CORNELL_CAM: &str = "scenes/cornell-box/camera.json";
const ROOM: &str = "tests/data/room.obj";
const ROOM_CAM: &str = "tests/data/room-camera.json";

fn path(rel: &str) -> String {
    root().join(rel).to_string_lossy().into_owned()
}

/// A small, quick Cornell bake.
fn bake_cornell(dir: &std::path::Path, name: &str, extra: &[&str]) -> std::path::PathBuf {
    let out = dir.join(name);
    let mut args = vec![path(CORNELL), "-o".into(), s(&out).to_string()];
    // Quick defaults, unless `extra` sets them.
    for (flag, value) in [
        ("--light-paths", "256"),
        ("--cells", "2048"),
        ("--cell-samples", "16"),
    ] {
        if !extra.contains(&flag) {
            args.push(flag.into());
            args.push(value.into());
        }
    }
    args.extend(extra.iter().map(|a| a.to_string()));
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    ok(&bake(&a));
    out
}

/// Renders `cache` with `camera` in lls and all-vpls mode (with `extra`
/// flags), returning both images and both stats objects, lls first.
/// Renders `lls` and `all-vpls` from one cache: the VPL sums alone (no
/// compensation gather rays, whose sampling differs between the two modes),
/// so that the two estimate the same sum.
fn render_lls_and_all(
    d: &std::path::Path,
    cache: &std::path::Path,
    camera: &str,
    extra: &[&str],
) -> (Vec<Image>, Vec<serde_json::Value>) {
    let mut imgs = Vec::new();
    let mut stats = Vec::new();
    for mode in ["lls", "all-vpls"] {
        let exr = d.join(format!("{mode}.exr"));
        let st = d.join(format!("{mode}.json"));
        let mut args = vec![
            s(cache),
            "--camera",
            camera,
            "-o",
            s(&exr),
            "--mode",
            mode,
            "--stats",
            s(&st),
            "--no-compensation",
        ];
        args.extend_from_slice(extra);
        ok(&render(&args));
        imgs.push(read_image(&exr));
        stats.push(read_json(&st));
    }
    (imgs, stats)
}

#[test]
fn bake_is_byte_identical_at_any_thread_count_and_seed_matters() {
    let d = scratch("determinism");
    let c1 = bake_cornell(&d, "j1.llsc", &["-j", "1"]);
    let c2 = bake_cornell(&d, "j2.llsc", &["-j", "2"]);
    let c8 = bake_cornell(&d, "j8.llsc", &["-j", "8"]);
    let again = bake_cornell(&d, "j2b.llsc", &["-j", "2"]);
    let other = bake_cornell(&d, "seed2.llsc", &["--seed", "2"]);
    let b1 = std::fs::read(&c1).unwrap();
    assert!(b1 == std::fs::read(&c2).unwrap(), "-j 1 and -j 2 differ");
    assert!(b1 == std::fs::read(&c8).unwrap(), "-j 1 and -j 8 differ");
    assert!(b1 == std::fs::read(&again).unwrap(), "two runs differ");
    assert!(b1 != std::fs::read(&other).unwrap(), "seed has no effect");
}

#[test]
fn lls_equals_all_vpls_where_nothing_is_occluded() {
    let d = scratch("convex");
    let cache = d.join("room.llsc");
    ok(&bake(&[
        &path(ROOM),
        "-o",
        s(&cache),
        "--light-paths",
        "200",
        "--cells",
        "1500",
        "--cut-error",
        "0",
        // The light sets against every VPL: direct light from the VPLs on
        // lights too, so that both modes shade the same sum.
        "--direct",
        "vpls",
    ]));
    let (imgs, stats) = render_lls_and_all(&d, &cache, &path(ROOM_CAM), &[]);
    let m = compare(&imgs[0], &imgs[1]).unwrap();
    assert!(m.rel_rmse < 1e-5, "lls differs from all-vpls: {m:?}");
    // Fully visible VPLs cost no shadow ray: only fallback points shoot any.
    let lls = &stats[0];
    let all = &stats[1];
    assert!(all["shadow_rays"].as_u64().unwrap() > 0);
    let fallback = lls["fallback_points"].as_u64().unwrap();
    let vpls = lls["vpls"].as_u64().unwrap();
    assert!(
        lls["shadow_rays"].as_u64().unwrap() <= fallback * vpls,
        "{lls}"
    );
    let points = lls["cell_points"].as_u64().unwrap() + fallback;
    assert!(fallback * 100 <= points, "too many fallbacks: {lls}");
}

#[test]
fn the_cuts_are_unbiased_against_the_exact_fully_visible_sum() {
    // In a convex room every VPL is fully visible, so a frame is the cut's
    // sum alone; a bake whose cuts hold aggregates must match, in the
    // mean, one whose cuts are every VPL alone (the cut's scale removes
    // the aggregates' one-sided error: without it the mean was 0.9980).
    let d = scratch("cut-bias");
    let mut imgs = Vec::new();
    for cut_error in ["0.03", "0"] {
        let cache = d.join(format!("room-{cut_error}.llsc"));
        ok(&bake(&[
            &path(ROOM),
            "-o",
            s(&cache),
            "--light-paths",
            "400",
            "--cells",
            "1500",
            "--cut-error",
            cut_error,
            "--direct",
            "vpls",
        ]));
        let exr = d.join(format!("room-{cut_error}.exr"));
        ok(&render(&[
            s(&cache),
            "--camera",
            &path(ROOM_CAM),
            "-o",
            s(&exr),
            "--spp",
            "4",
            "--no-compensation",
        ]));
        imgs.push(read_image(&exr));
    }
    let m = compare(&imgs[0], &imgs[1]).unwrap();
    assert!((m.mean_ratio - 1.0).abs() < 7e-4, "cut vs exact: {m:?}");
    assert!(m.rel_rmse < 0.005, "cut vs exact: {m:?}");
}

#[test]
fn lls_is_close_to_all_vpls_on_cornell_with_far_fewer_shadow_rays() {
    let d = scratch("cornell-lls");
    // Direct light from the VPLs on lights: the light sets, not the two
    // modes' emitter sampling, are compared.
    let cache = bake_cornell(&d, "c.llsc", &["--direct", "vpls"]);
    let (imgs, stats) = render_lls_and_all(
        &d,
        &cache,
        &path(CORNELL_CAM),
        &["--width", "96", "--height", "96"],
    );
    let rays: Vec<u64> = stats
        .iter()
        .map(|st| st["shadow_rays"].as_u64().unwrap())
        .collect();
    let m = compare(&imgs[0], &imgs[1]).unwrap();
    assert!(m.rel_rmse < 0.05, "lls vs all-vpls: {m:?}");
    assert!((m.mean_ratio - 1.0).abs() < 0.01, "lls vs all-vpls: {m:?}");
    assert!(
        rays[0] * 5 < rays[1],
        "shadow rays lls {} all-vpls {}",
        rays[0],
        rays[1]
    );
}

/// Mean of `b x b` pixel blocks: averages away most of a noisy image's
/// noise while keeping where the light is.
fn blocks(img: &Image, b: u32) -> Vec<f64> {
    let mut out = Vec::new();
    for by in 0..img.height / b {
        for bx in 0..img.width / b {
            let mut sum = 0.0;
            for y in by * b..(by + 1) * b {
                for x in bx * b..(bx + 1) * b {
                    let p = img.pixels[(y * img.width + x) as usize];
                    sum += f64::from(p[0] + p[1] + p[2]);
                }
            }
            out.push(sum / f64::from(3 * b * b));
        }
    }
    out
}

#[test]
fn path_mode_matches_the_mitsuba_reference() {
    let d = scratch("path-ref");
    let cache = bake_cornell(&d, "c.llsc", &["--cells", "64", "--light-paths", "16"]);
    let exr = d.join("path.exr");
    let st = d.join("path.json");
    ok(&render(&[
        s(&cache),
        "--camera",
        &path(CORNELL_CAM),
        "-o",
        s(&exr),
        "--mode",
        "path",
        "--spp",
        "24",
        "--stats",
        s(&st),
        "--compare",
        &path("tests/data/cornell_ref.exr"),
    ]));
    let img = read_image(&exr);
    let reference = Image::read_exr(&root().join("tests/data/cornell_ref.exr")).unwrap();
    let stats = read_json(&st);
    let ratio = stats["mean_ratio"].as_f64().unwrap();
    assert!((ratio - 1.0).abs() < 0.02, "mean ratio {ratio}");
    // 16x16 blocks: noise of 24 spp averaged over 256 pixels is ~1-2 %, a
    // few blocks on the light's edge or with a firefly more: bound the
    // median and the 95th percentile (a flipped or mis-scaled image fails
    // both by far).
    let a = blocks(&img, 16);
    let b = blocks(&reference, 16);
    let mut errs: Vec<f64> = a
        .iter()
        .zip(&b)
        .filter(|(_, y)| **y > 0.02)
        .map(|(x, y)| (x - y).abs() / y)
        .collect();
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    let p95 = errs[errs.len() * 95 / 100];
    assert!(median < 0.02, "median block relative error {median}");
    assert!(p95 < 0.06, "95th percentile block relative error {p95}");
}

#[test]
fn path_mode_white_furnace() {
    let d = scratch("furnace");
    let cache = d.join("f.llsc");
    ok(&bake(&[
        &path("tests/data/furnace.obj"),
        "-o",
        s(&cache),
        "--cells",
        "64",
        "--light-paths",
        "16",
    ]));
    let exr = d.join("f.exr");
    ok(&render(&[
        s(&cache),
        "--camera",
        &path("tests/data/furnace-camera.json"),
        "-o",
        s(&exr),
        "--mode",
        "path",
        "--spp",
        "256",
    ]));
    let img = read_image(&exr);
    let m = img.mean();
    for c in m {
        assert!((c - 2.0).abs() < 0.03, "furnace mean {m:?}, expected 2");
    }
}

#[test]
fn kept_gatherer_states_never_change_a_frame() {
    // The renderer keeps its gatherers' states (tables, memos) from frame
    // to frame for the options they were made with: a frame rendered after
    // others, and after frames with other options, is the frame a fresh
    // renderer makes.
    use lls_cache::{Cache, OpenOptions};
    use lls_core::camera::{Camera, CameraDesc};
    use lls_core::progress::Silent;
    use lls_render::{RenderOptions, Renderer};
    let d = scratch("kept-states");
    let cache = bake_cornell(&d, "c.llsc", &[]);
    let cache = Cache::open(&cache, &OpenOptions::default()).unwrap();
    let desc = CameraDesc::load(std::path::Path::new(&path(CORNELL_CAM))).unwrap();
    let camera = Camera::new(&desc, 40, 40).unwrap();
    let a = RenderOptions {
        spp: 2,
        ..RenderOptions::default()
    };
    let b = RenderOptions {
        clamp_scale: 5.0,
        ..a.clone()
    };
    let fresh = |o: &RenderOptions, frame: u64| {
        let r = Renderer::new(cache.baked()).unwrap();
        r.render(&camera, o, frame, &Silent).image.pixels
    };
    let kept = Renderer::new(cache.baked()).unwrap();
    let mut frames = Vec::new();
    for (o, frame) in [(&a, 0), (&a, 1), (&b, 1), (&a, 1), (&b, 0)] {
        frames.push(kept.render(&camera, o, frame, &Silent).image.pixels);
    }
    assert!(frames[1] == fresh(&a, 1), "a warm frame differs");
    assert!(frames[2] == fresh(&b, 1), "other options' frame differs");
    assert!(frames[3] == frames[1], "back to the first options differs");
    assert!(frames[4] == fresh(&b, 0));
    assert!(frames[2] != frames[1], "the options make no difference");
}

#[test]
fn walkthrough_shards_equal_the_full_run() {
    let d = scratch("shards");
    let cache = bake_cornell(&d, "c.llsc", &[]);
    let walk = path("scenes/cornell-box/path.json");
    let full = d.join("full");
    let part = d.join("part");
    for (dir, range) in [(&full, None), (&part, Some("0..3")), (&part, Some("3..8"))] {
        let mut args = vec![
            s(&cache).to_string(),
            "--path".into(),
            walk.clone(),
            "--out-dir".into(),
            s(dir).to_string(),
            "--width".into(),
            "48".into(),
            "--height".into(),
            "32".into(),
        ];
        if let Some(r) = range {
            args.push("--frames".into());
            args.push(r.into());
        }
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        ok(&render(&a));
    }
    for f in 0..8 {
        let name = format!("frame_{f:04}.exr");
        let a = std::fs::read(full.join(&name)).unwrap();
        let b = std::fs::read(part.join(&name)).unwrap();
        assert!(a == b, "{name} differs between the full run and the shard");
        read_image(&full.join(&name));
    }
}

#[test]
fn frames_are_byte_identical_at_any_thread_count() {
    // An odd size, so that the tiles on the right and bottom edges are
    // cut; two samples per pixel, compensation, emitter samples: every
    // per-thread table and seed the gatherers keep is exercised.
    let d = scratch("frame-threads");
    let cache = bake_cornell(&d, "c.llsc", &[]);
    let cam = path("scenes/cornell-box/camera.json");
    let mut frames = Vec::new();
    for j in ["1", "2", "3"] {
        let out = d.join(format!("j{j}.exr"));
        ok(&render(&[
            s(&cache),
            "--camera",
            &cam,
            "--width",
            "37",
            "--height",
            "21",
            "--spp",
            "2",
            "-j",
            j,
            "-o",
            s(&out),
        ]));
        let img = read_image(&out);
        assert!(img.pixels.iter().any(|p| p[0] > 0.0), "a black frame");
        frames.push(std::fs::read(&out).unwrap());
    }
    assert!(frames[0] == frames[1], "-j 1 and -j 2 give different bytes");
    assert!(frames[0] == frames[2], "-j 1 and -j 3 give different bytes");
}

#[test]
fn bad_input_gives_one_clean_error_line() {
    let d = scratch("bad-input");
    let cache = bake_cornell(&d, "c.llsc", &["--cells", "256"]);
    let cam = path(CORNELL_CAM);
    let out = d.join("o.exr");

    // Caches.
    let missing = d.join("missing.llsc");
    fails_with(
        &render(&[s(&missing), "--camera", &cam, "-o", s(&out)]),
        "missing.llsc",
    );
    let bytes = std::fs::read(&cache).unwrap();
    let trunc = d.join("trunc.llsc");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    fails_with(
        &render(&[s(&trunc), "--camera", &cam, "-o", s(&out)]),
        "trunc",
    );
    let mut flipped = bytes.clone();
    let at = flipped.len() * 3 / 4;
    flipped[at] ^= 0x40;
    let flip = d.join("flip.llsc");
    std::fs::write(&flip, &flipped).unwrap();
    fails_with(
        &render(&[s(&flip), "--camera", &cam, "-o", s(&out)]),
        "checksum",
    );
    let empty = d.join("empty.llsc");
    std::fs::write(&empty, b"").unwrap();
    fails_with(
        &render(&[s(&empty), "--camera", &cam, "-o", s(&out)]),
        "empty",
    );
    fails_with(
        &render(&[
            &path("tests/data/room.obj"),
            "--camera",
            &cam,
            "-o",
            s(&out),
        ]),
        "not an lls cache",
    );
    // Stale: the cache was not baked from this scene.
    fails_with(
        &render(&[
            s(&cache),
            "--camera",
            &cam,
            "-o",
            s(&out),
            "--scene",
            &path(ROOM),
        ]),
        "stale",
    );

    // Cameras.
    let bad_cam = d.join("bad.json");
    std::fs::write(
        &bad_cam,
        r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":40,"zoom":2}"#,
    )
    .unwrap();
    fails_with(
        &render(&[s(&cache), "--camera", s(&bad_cam), "-o", s(&out)]),
        "zoom",
    );
    std::fs::write(&bad_cam, r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0]}"#).unwrap();
    fails_with(
        &render(&[s(&cache), "--camera", s(&bad_cam), "-o", s(&out)]),
        "fov_y_deg",
    );
    std::fs::write(
        &bad_cam,
        r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,0,2],"fov_y_deg":40}"#,
    )
    .unwrap();
    fails_with(
        &render(&[s(&cache), "--camera", s(&bad_cam), "-o", s(&out)]),
        "up",
    );
    // Unwritable output.
    let nowhere = d.join("no/such/dir/o.exr");
    fails_with(
        &render(&[s(&cache), "--camera", &cam, "-o", s(&nowhere)]),
        "o.exr",
    );

    // Scenes.
    let nan = d.join("nan.obj");
    std::fs::write(&nan, "v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n").unwrap();
    fails_with(&bake(&[s(&nan), "-o", s(&d.join("x.llsc"))]), "nan.obj");
    let dark = d.join("dark.obj");
    std::fs::write(&dark, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    fails_with(&bake(&[s(&dark), "-o", s(&d.join("x.llsc"))]), "no light");
    assert!(!d.join("x.llsc").exists(), "a failed bake left a cache");
    fails_with(
        &bake(&[s(&d.join("none.obj")), "-o", s(&d.join("x.llsc"))]),
        "none.obj",
    );
}

#[test]
fn lls_is_close_to_all_vpls_in_the_occluded_office() {
    let d = scratch("office-lls");
    let cache = d.join("o.llsc");
    ok(&bake(&[
        &path("scenes/office-floor/office-floor.obj"),
        "-o",
        s(&cache),
        "--light-paths",
        "200",
        "--cells",
        "6000",
        "--cell-samples",
        "16",
        "--direct",
        "vpls",
    ]));
    let (imgs, stats) = render_lls_and_all(
        &d,
        &cache,
        &path("scenes/office-floor/camera.json"),
        // Every partly visible VPL tested: the classification alone, not
        // the sampling noise of a shadow-ray budget, is compared.
        &["--width", "64", "--height", "48", "--shadow-rays", "0"],
    );
    let rays: Vec<u64> = stats
        .iter()
        .map(|st| st["shadow_rays"].as_u64().unwrap())
        .collect();
    let m = compare(&imgs[0], &imgs[1]).unwrap();
    assert!(m.rel_rmse < 0.05, "lls vs all-vpls: {m:?}");
    assert!((m.mean_ratio - 1.0).abs() < 0.02, "lls vs all-vpls: {m:?}");
    assert!(
        rays[0] * 3 < rays[1],
        "shadow rays lls {} all-vpls {}",
        rays[0],
        rays[1]
    );
}

/// `bake --help` states the VPL budget's rule with the numbers the bake
/// uses (`lls_bake::budget`), so that the documented default cannot drift
/// from the code.
#[test]
fn bake_help_states_the_budget_the_bake_uses() {
    use lls_bake::budget::{FLOOR_PAIR_BUDGET, PAIR_BUDGET, VISIBLE_FLOOR, VISIBLE_TARGET};
    let o = bake(&["--help"]);
    ok(&o);
    let help = String::from_utf8_lossy(&o.stdout)
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    let rule = format!(
        "sees about {VISIBLE_TARGET} VPLs (a pilot of {} paths measures how many a point sees per path), \
         within {PAIR_BUDGET:e} (cell, VPL) pairs, but at least {VISIBLE_FLOOR} within {FLOOR_PAIR_BUDGET:e}",
        lls_bake::budget::PILOT_PATHS
    );
    assert!(help.contains(&rule), "bake --help lacks {rule:?}:\n{help}");
}

/// A camera file as the reference renderer (`ref_render.py --camera-json`)
/// reads it: no `up` (it defaults to `[0, 1, 0]`), `fov` for `fov_y_deg`,
/// no size (256 x 256 there): the same frame, byte for byte, as the file
/// that spells everything out.
#[test]
fn the_reference_renderers_camera_files_render_the_same_frame() {
    let d = scratch("reference-camera");
    let cache = bake_cornell(&d, "c.llsc", &["--light-paths", "64", "--cells", "256"]);
    let full = d.join("full.json");
    let short = d.join("short.json");
    std::fs::write(
        &full,
        r#"{"eye":[278,273,-800],"target":[278,273,-799],"up":[0,1,0],"fov_y_deg":39.3077,"width":256,"height":256}"#,
    )
    .unwrap();
    std::fs::write(
        &short,
        r#"{"eye":[278,273,-800],"target":[278,273,-799],"fov":39.3077}"#,
    )
    .unwrap();
    let mut frames = Vec::new();
    for (cam, name) in [(&full, "full.exr"), (&short, "short.exr")] {
        let out = d.join(name);
        ok(&render(&[s(&cache), "--camera", s(cam), "-o", s(&out)]));
        let img = read_image(&out);
        assert_eq!((img.width, img.height), (256, 256), "{name}");
        frames.push(std::fs::read(&out).unwrap());
    }
    assert!(
        frames[0] == frames[1],
        "the two camera files give different frames"
    );
}
