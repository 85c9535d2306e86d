//! OBJ/MTL loader: public scenes load with their published counts, and a
//! corpus of malformed files each fails with its own error, without panics.

use std::path::{Path, PathBuf};

use lls_core::Vec3;
use lls_core::obj::{LoadReport, SceneError, load_obj};
use lls_core::scene::{DEFAULT_KD, Scene, luminance, triangle_area, triangle_normal};

fn data(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(rel)
}

/// The project's shared material, `<repo>/../shared` (present on CI too).
fn shared(rel: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared")
        .join(rel);
    assert!(p.exists(), "shared test data missing: {}", p.display());
    p
}

/// A fresh directory for one test's files.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("obj-corpus-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write(dir: &Path, name: &str, bytes: impl AsRef<[u8]>) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn load_ok(path: &Path) -> (Scene, LoadReport) {
    match load_obj(path) {
        Ok(x) => x,
        Err(e) => panic!("{} failed to load: {e}", path.display()),
    }
}

fn load_err(path: &Path) -> SceneError {
    match load_obj(path) {
        Ok((s, _)) => panic!(
            "{} loaded ({} triangles) but should fail",
            path.display(),
            s.triangles.len()
        ),
        Err(e) => e,
    }
}

/// The message is one line and names the file (and the line, if given).
fn assert_message(e: &SceneError, file: &Path, line: Option<usize>) {
    let msg = e.to_string();
    assert!(!msg.contains('\n'), "multi-line message: {msg}");
    let name = file.display().to_string();
    match line {
        Some(l) => assert!(
            msg.starts_with(&format!("{name}:{l}: ")),
            "expected `{name}:{l}:` in: {msg}"
        ),
        None => assert!(msg.starts_with(&name), "expected `{name}` in: {msg}"),
    }
}

fn close(a: Vec3, b: Vec3) -> bool {
    (a - b).abs().max_element() < 1e-4
}

// ---------------------------------------------------------------- public scenes

#[test]
fn cornell_original_loads() {
    let path = data("CornellBox/CornellBox-Original.obj");
    let (scene, report) = load_ok(&path);
    assert_eq!(scene.triangles.len(), 36);
    assert_eq!(report.triangles, 36);
    assert_eq!(report.degenerate_dropped, 0);
    assert_eq!(scene.materials.len(), 8, "{:?}", scene.material_names);
    assert_eq!(report.materials, 8);
    assert_eq!(scene.tri_material.len(), 36);
    assert_eq!(
        report.files,
        vec![path.clone(), data("CornellBox/CornellBox-Original.mtl")]
    );
    let (lo, hi) = scene.bounds();
    assert!(close(lo, Vec3::new(-1.02, 0.0, -1.04)), "{lo}");
    assert!(close(hi, Vec3::new(1.00, 1.99, 0.99)), "{hi}");
    // The light: two triangles with Ke (17, 12, 4), facing down.
    let emitters = scene.emitters();
    assert_eq!(emitters.len(), 2);
    for e in &emitters {
        let m = scene.material_of(e.triangle);
        assert_eq!(m.ke, [17.0, 12.0, 4.0]);
        assert_eq!(m.kd, [0.78, 0.78, 0.78]);
        let t = &scene.triangles[e.triangle as usize];
        assert!(
            triangle_normal(t).y < -0.99,
            "light faces {}",
            triangle_normal(t)
        );
        let expect = triangle_area(t) * std::f32::consts::PI * luminance(m.ke);
        assert!((e.power - expect).abs() <= 1e-5 * expect);
    }
    assert_eq!(emitters.last().unwrap().cdf, 1.0);
    // Kd of the red wall, with the `# Red` comment after Ka in the MTL.
    let red = scene
        .material_names
        .iter()
        .position(|n| n == "leftWall")
        .unwrap();
    assert_eq!(scene.materials[red].kd, [0.63, 0.065, 0.05]);
    // Every material has ignored keys, reported once each.
    let ignored: Vec<&String> = report
        .warnings
        .iter()
        .filter(|w| w.contains("ignored keys"))
        .collect();
    assert_eq!(ignored.len(), 8, "{:#?}", report.warnings);
    assert!(
        ignored.iter().all(|w| w.contains("Ns, Ni, illum, Ka, Ks")),
        "{ignored:#?}"
    );
    // Quads fan-triangulate (v0, v1, v2), (v0, v2, v3): the floor is
    // `f -4 -3 -2 -1` over the first four vertices.
    let t0 = scene.triangles[0].v;
    let t1 = scene.triangles[1].v;
    assert_eq!(
        t0,
        [[-1.01, 0.0, 0.99], [1.0, 0.0, 0.99], [1.0, 0.0, -1.04]]
    );
    assert_eq!(
        t1,
        [[-1.01, 0.0, 0.99], [1.0, 0.0, -1.04], [-0.99, 0.0, -1.04]]
    );
    // The floor faces up, into the room.
    assert!(triangle_normal(&scene.triangles[0]).y > 0.99);
}

#[test]
fn cornell_copies_match_shared_originals() {
    for name in [
        "CornellBox-Original.obj",
        "CornellBox-Original.mtl",
        "CornellBox-Empty-RG.obj",
        "CornellBox-Empty-RG.mtl",
    ] {
        let a = std::fs::read(data(&format!("CornellBox/{name}"))).unwrap();
        let b = std::fs::read(shared(&format!("scenes/CornellBox/{name}"))).unwrap();
        assert_eq!(a, b, "{name} differs from the shared copy");
    }
    for name in ["cornell.obj", "cornell.mtl", "camera.json"] {
        let a = std::fs::read(data(&format!("cornell-555/{name}"))).unwrap();
        let b = std::fs::read(shared(&format!("reference/cornell-555/{name}"))).unwrap();
        assert_eq!(a, b, "{name} differs from the shared copy");
    }
}

#[test]
fn cornell_555_loads() {
    let (scene, report) = load_ok(&data("cornell-555/cornell.obj"));
    assert_eq!(scene.triangles.len(), 32);
    assert_eq!(report.degenerate_dropped, 0);
    assert_eq!(scene.materials.len(), 4);
    assert!(report.warnings.is_empty(), "{:#?}", report.warnings);
    let (lo, hi) = scene.bounds();
    assert_eq!(lo, Vec3::new(0.0, 0.0, 0.0));
    assert_eq!(hi, Vec3::new(556.0, 548.8, 559.2));
    let emitters = scene.emitters();
    assert_eq!(emitters.len(), 2);
    let area: f32 = emitters.iter().map(|e| e.area).sum();
    // The light is 130 x 105 at y = 548.7.
    assert!((area - 130.0 * 105.0).abs() < 0.5, "light area {area}");
    for e in &emitters {
        let t = &scene.triangles[e.triangle as usize];
        assert!(t.v.iter().all(|v| (v[1] - 548.7).abs() < 1e-3));
        assert!(triangle_normal(t).y < -0.999, "the light must face down");
    }
    let green = scene
        .material_names
        .iter()
        .position(|n| n == "green")
        .unwrap();
    assert_eq!(scene.materials[green].kd, [0.12, 0.45, 0.15]);
}

#[test]
fn cornell_set_loads_with_published_counts() {
    for (name, tris) in [
        ("CornellBox-Original", 36),
        ("CornellBox-Empty-RG", 12),
        ("CornellBox-Empty-CO", 12),
        ("CornellBox-Empty-White", 12),
        ("CornellBox-Empty-Squashed", 12),
        ("CornellBox-Mirror", 36),
        ("CornellBox-Sphere", 2188),
        ("CornellBox-Glossy", 1112),
        ("CornellBox-Water", 7088),
    ] {
        let path = shared(&format!("scenes/CornellBox/{name}.obj"));
        let (scene, report) = load_ok(&path);
        assert_eq!(
            scene.triangles.len() + report.degenerate_dropped,
            tris,
            "{name}"
        );
        assert!(!scene.emitters().is_empty(), "{name} has a light");
    }
    // water.obj names a water.mtl that does not exist: a warning, default grey.
    let (scene, report) = load_ok(&shared("scenes/CornellBox/water.obj"));
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("water.mtl") && w.contains("not found")),
        "{:#?}",
        report.warnings
    );
    assert_eq!(report.files.len(), 1);
    assert!(
        scene
            .materials
            .iter()
            .all(|m| m.kd == DEFAULT_KD && m.ke == [0.0; 3])
    );
}

#[test]
fn sibenik_loads_with_its_triangle_count() {
    let path = shared("scenes/sibenik/sibenik.obj");
    let (scene, report) = load_ok(&path);
    assert_eq!(report.degenerate_dropped, 11);
    assert_eq!(scene.triangles.len(), 73_564 - 11);
    assert_eq!(report.triangles, 73_553);
    assert_eq!(scene.materials.len(), 15, "{:?}", scene.material_names);
    assert_eq!(
        report.files,
        vec![path.clone(), shared("scenes/sibenik/untitled.mtl")]
    );
    assert!(scene.emitters().is_empty());
    let (lo, hi) = scene.bounds();
    assert!(
        (lo - Vec3::new(-20.14, -15.31, -8.50)).abs().max_element() < 0.01,
        "{lo}"
    );
    assert!(
        (hi - Vec3::new(20.14, 15.30, 8.50)).abs().max_element() < 0.01,
        "{hi}"
    );
    // Glass has Kd 0; all Kd within [0, 1].
    assert!(
        scene
            .materials
            .iter()
            .all(|m| m.kd.iter().all(|c| (0.0..=1.0).contains(c)))
    );
    // Every triangle kept has a unit normal.
    assert!(
        scene
            .triangles
            .iter()
            .all(|t| (triangle_normal(t).length() - 1.0).abs() < 1e-5)
    );
}

#[test]
fn sponza_and_bunny_load() {
    let (scene, report) = load_ok(&shared("scenes/sponza-dabrovic/sponza.obj"));
    assert_eq!(scene.triangles.len() + report.degenerate_dropped, 66_454);
    assert_eq!(report.degenerate_dropped, 1);
    // No MTL: one default grey material.
    assert_eq!(scene.materials.len(), 1);
    assert_eq!(scene.materials[0].kd, DEFAULT_KD);
    let (scene, report) = load_ok(&shared("scenes/stanford-bunny/stanford-bunny.obj"));
    assert_eq!(scene.triangles.len() + report.degenerate_dropped, 69_451);
}

// ---------------------------------------------------------------- accepted oddities

#[test]
fn quirks_load() {
    let dir = scratch("quirks");
    write(
        &dir,
        "q.mtl",
        "# header\r\nnewmtl grey one\r\nKd 0.25 # grey\r\nKs 1 1 1\r\nmap_Kd tex.png\r\nnewmtl lamp\r\nKe 2 2 2\r\nKd 0.5 0.5 0.5\r\nnewmtl hot\r\nKd 1.5 -0.5 0.5\r\n",
    );
    let obj = write(
        &dir,
        "q.obj",
        concat!(
            "# CRLF, comments after values, n-gon, negative and forward indices\r\n",
            "mtllib q.mtl\r\n",
            "f 1 2 3 # forward reference, no usemtl\r\n",
            "v 0 0 0 # a\r\n",
            "v 1 0 0\r\n",
            "v 0.5 0.5 0 2\r\n", // a weight w, ignored
            "v 0 1 0 0.5 0.5 0.5\r\n",
            "v -1 1 0\r\n",
            "vt 0 0\r\n",
            "vn 0 0 1\r\n",
            "usemtl grey one\r\n",
            "f -5/1/1 -4/1/1 -3//1 -2/1 -1\r\n",
            "usemtl lamp\r\n",
            "f 1 2 \\\r\n 4\r\n",
            "l 1 2 3\r\n",
            "usemtl nowhere\r\n",
            "f 1 2 4\r\n",
            "usemtl hot\r\n",
            "f 1 1 2\r\n", // degenerate
            "o thing\r\ng part\r\ns 1\r\ncurv 0 1 1 2\r\n",
        ),
    );
    let (scene, report) = load_ok(&obj);
    // 1 + 3 (pentagon) + 1 + 1 triangles kept, 1 degenerate dropped.
    assert_eq!(scene.triangles.len(), 6, "{:#?}", scene.triangles);
    assert_eq!(report.degenerate_dropped, 1);
    let w = report.warnings.join("\n");
    assert!(
        w.contains("material `grey one`: ignored keys Ks, map_Kd"),
        "{w}"
    );
    assert!(
        w.contains("material `hot`: Kd [1.5, -0.5, 0.5] clamped to [1.0, 0.0, 0.5]"),
        "{w}"
    );
    assert!(w.contains("usemtl `nowhere`"), "{w}");
    assert!(w.contains("line/point"), "{w}");
    assert!(w.contains("`curv`"), "{w}");
    assert!(w.contains("without a usemtl"), "{w}");
    assert!(
        w.contains("1 vertex weight(s) `w` other than 1 ignored"),
        "{w}"
    );
    let names = &scene.material_names;
    let grey = names.iter().position(|n| n == "grey one").unwrap();
    assert_eq!(scene.materials[grey].kd, [0.25; 3]);
    let hot = names.iter().position(|n| n == "hot").unwrap();
    assert_eq!(scene.materials[hot].kd, [1.0, 0.0, 0.5]);
    // Pentagon fan (v0, vi, vi+1); the third vertex's weight is ignored.
    let p = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.0],
        [0.0, 1.0, 0.0],
        [-1.0, 1.0, 0.0],
    ];
    assert_eq!(scene.triangles[0].v, [p[0], p[1], p[2]]);
    assert_eq!(scene.triangles[1].v, [p[0], p[1], p[2]]);
    assert_eq!(scene.triangles[2].v, [p[0], p[2], p[3]]);
    assert_eq!(scene.triangles[3].v, [p[0], p[3], p[4]]);
    assert_eq!(*scene.material_of(1), scene.materials[grey]);
    // The first face (no usemtl) and `nowhere` get the default grey.
    assert_eq!(scene.material_of(0).kd, DEFAULT_KD);
    assert_eq!(scene.material_of(5).kd, DEFAULT_KD);
    // The lamp emits.
    let e = scene.emitters();
    assert_eq!(e.len(), 1);
    assert_eq!(e[0].triangle, 4);
}

// ---------------------------------------------------------------- malformed corpus

#[test]
fn missing_file_directory_and_empty() {
    let dir = scratch("basic");
    let missing = dir.join("missing.obj");
    let e = load_err(&missing);
    assert!(matches!(e, SceneError::Io { .. }), "{e:?}");
    assert_message(&e, &missing, None);

    let e = load_err(&dir);
    assert!(matches!(e, SceneError::IsDirectory { .. }), "{e:?}");
    assert_message(&e, &dir, None);

    let empty = write(&dir, "empty.obj", "");
    let e = load_err(&empty);
    assert!(matches!(e, SceneError::Empty { .. }), "{e:?}");
    assert_message(&e, &empty, None);

    let no_faces = write(&dir, "nofaces.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n");
    let e = load_err(&no_faces);
    assert!(matches!(e, SceneError::Empty { .. }), "{e:?}");

    let text = write(
        &dir,
        "text.obj",
        "Lorem ipsum dolor sit amet,\nconsectetur adipiscing elit\n",
    );
    assert!(matches!(load_err(&text), SceneError::Empty { .. }));

    let all_degenerate = write(
        &dir,
        "flat.obj",
        "v 0 0 0\nv 1 1 1\nv 2 2 2\nf 1 2 3\nf 1 1 1\n",
    );
    let e = load_err(&all_degenerate);
    assert!(matches!(e, SceneError::Empty { .. }), "{e:?}");
    assert!(
        e.to_string().contains("all 2 triangles are degenerate"),
        "{e}"
    );
}

#[test]
fn non_utf8_and_garbage() {
    let dir = scratch("utf8");
    let p = write(
        &dir,
        "latin1.obj",
        b"v 0 0 0\nv 1 0 0\n# caf\xe9\nv 0 1 0\nf 1 2 3\n",
    );
    let e = load_err(&p);
    assert!(matches!(e, SceneError::NotUtf8 { line: 3, .. }), "{e:?}");
    assert_message(&e, &p, Some(3));

    let mut garbage = Vec::new();
    let mut x = 0x1234_5678u32;
    for _ in 0..4096 {
        x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        garbage.push((x >> 24) as u8);
    }
    let p = write(&dir, "garbage.obj", &garbage);
    let e = load_err(&p);
    assert!(matches!(e, SceneError::NotUtf8 { .. }), "{e:?}");
}

/// `(file text, expected line, check)` cases that must each fail.
#[test]
fn malformed_obj_corpus() {
    let dir = scratch("malformed");
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    type Check = fn(&SceneError) -> bool;
    let cases: Vec<(&str, String, usize, Check)> = vec![
        ("nan.obj", format!("{tri}v nan 0 0\nf 1 2 3\n"), 4, |e| {
            matches!(e, SceneError::NonFinite { .. })
        }),
        ("inf.obj", format!("{tri}v 0 -inf 0\nf 1 2 3\n"), 4, |e| {
            matches!(e, SceneError::NonFinite { .. })
        }),
        (
            "overflow.obj",
            format!("{tri}v 0 0 1e39\nf 1 2 3\n"),
            4,
            |e| matches!(e, SceneError::NonFinite { .. }),
        ),
        (
            "infinity.obj",
            format!("v Infinity 0 0\n{tri}f 1 2 3\n"),
            1,
            |e| matches!(e, SceneError::NonFinite { .. }),
        ),
        ("wnan.obj", format!("{tri}v 1 1 1 NaN\nf 1 2 3\n"), 4, |e| {
            matches!(e, SceneError::NonFinite { .. })
        }),
        (
            "short_v.obj",
            format!("{tri}v 1.0 2.0\nf 1 2 3\n"),
            4,
            |e| matches!(e, SceneError::Syntax { .. }),
        ),
        (
            "five_v.obj",
            format!("{tri}v 1 2 3 4 x\nf 1 2 3\n"),
            4,
            |e| matches!(e, SceneError::Syntax { .. }),
        ),
        ("word_v.obj", format!("{tri}v 1 two 3\nf 1 2 3\n"), 4, |e| {
            matches!(e, SceneError::Syntax { .. })
        }),
        ("face0.obj", format!("{tri}f\n"), 4, |e| {
            matches!(e, SceneError::FaceTooSmall { vertices: 0, .. })
        }),
        ("face1.obj", format!("{tri}f 1\n"), 4, |e| {
            matches!(e, SceneError::FaceTooSmall { vertices: 1, .. })
        }),
        ("face2.obj", format!("{tri}f 1 2\n"), 4, |e| {
            matches!(e, SceneError::FaceTooSmall { vertices: 2, .. })
        }),
        ("idx0.obj", format!("{tri}f 0 1 2\n"), 4, |e| {
            matches!(e, SceneError::IndexOutOfRange { index: 0, .. })
        }),
        ("idx_high.obj", format!("{tri}f 1 2 4\n"), 4, |e| {
            matches!(
                e,
                SceneError::IndexOutOfRange {
                    index: 4,
                    count: 3,
                    ..
                }
            )
        }),
        ("idx_huge.obj", format!("{tri}f 1 2 4000000000\n"), 4, |e| {
            matches!(e, SceneError::IndexOutOfRange { .. })
        }),
        (
            "idx_i64max.obj",
            format!("{tri}f 1 2 9223372036854775807\n"),
            4,
            |e| matches!(e, SceneError::IndexOutOfRange { .. }),
        ),
        ("idx_neg.obj", format!("{tri}f 1 2 -4\n"), 4, |e| {
            matches!(e, SceneError::IndexOutOfRange { index: -4, .. })
        }),
        (
            "idx_neg_min.obj",
            format!("{tri}f 1 2 -9223372036854775808\n"),
            4,
            |e| matches!(e, SceneError::IndexOutOfRange { .. }),
        ),
        (
            "idx_overflow.obj",
            format!("{tri}f 1 2 99999999999999999999999\n"),
            4,
            |e| matches!(e, SceneError::Syntax { .. }),
        ),
        ("idx_word.obj", format!("{tri}f 1 2 x\n"), 4, |e| {
            matches!(e, SceneError::Syntax { .. })
        }),
        ("idx_float.obj", format!("{tri}f 1 2 3.0\n"), 4, |e| {
            matches!(e, SceneError::Syntax { .. })
        }),
        (
            "vt_range.obj",
            format!("{tri}vt 0 0\nf 1/1 2/2 3/1\n"),
            5,
            |e| {
                matches!(
                    e,
                    SceneError::IndexOutOfRange {
                        kind: "texture coordinate",
                        ..
                    }
                )
            },
        ),
        ("vt_none.obj", format!("{tri}f 1/1 2/1 3/1\n"), 4, |e| {
            matches!(
                e,
                SceneError::IndexOutOfRange {
                    kind: "texture coordinate",
                    ..
                }
            )
        }),
        (
            "vn_range.obj",
            format!("{tri}vn 0 0 1\nf 1//1 2//1 3//-2\n"),
            5,
            |e| matches!(e, SceneError::IndexOutOfRange { kind: "normal", .. }),
        ),
        (
            "vn_zero.obj",
            format!("{tri}vn 0 0 1\nf 1//0 2//1 3//1\n"),
            5,
            |e| matches!(e, SceneError::IndexOutOfRange { kind: "normal", .. }),
        ),
        ("slashes.obj", format!("{tri}f 1/1/1/1 2 3\n"), 4, |e| {
            matches!(e, SceneError::Syntax { .. })
        }),
        ("no_pos.obj", format!("{tri}f /1 2 3\n"), 4, |e| {
            matches!(e, SceneError::Syntax { .. })
        }),
        (
            "usemtl_empty.obj",
            format!("{tri}usemtl\nf 1 2 3\n"),
            4,
            |e| matches!(e, SceneError::Syntax { .. }),
        ),
        (
            "forward_bad.obj",
            format!("f 1 2 5\n{tri}v 1 1 1\n"),
            1,
            |e| {
                matches!(
                    e,
                    SceneError::IndexOutOfRange {
                        index: 5,
                        count: 4,
                        ..
                    }
                )
            },
        ),
        (
            "truncated.obj",
            format!("{tri}f 1 2 3\nv 0.5 0.5"),
            5,
            |e| matches!(e, SceneError::Syntax { .. }),
        ),
    ];
    for (name, text, line, check) in cases {
        let path = write(&dir, name, &text);
        let e = load_err(&path);
        assert!(check(&e), "{name}: unexpected error {e:?}");
        assert_message(&e, &path, Some(line));
    }
}

#[test]
fn malformed_mtl_corpus() {
    let dir = scratch("mtl");
    let obj_text =
        |mtl: &str| format!("mtllib {mtl}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl m\nf 1 2 3\n");
    type Check = fn(&SceneError) -> bool;
    let cases: Vec<(&str, &[u8], usize, Check)> = vec![
        (
            "neg_ke.mtl",
            b"newmtl m\nKd 0.5 0.5 0.5\nKe 1 -2 1\n",
            3,
            |e| matches!(e, SceneError::NegativeEmission { material, .. } if material == "m"),
        ),
        ("nan_kd.mtl", b"newmtl m\nKd nan 0.5 0.5\n", 2, |e| {
            matches!(e, SceneError::BadMaterial { .. })
        }),
        ("inf_ke.mtl", b"newmtl m\nKe inf 1 1\n", 2, |e| {
            matches!(e, SceneError::BadMaterial { .. })
        }),
        ("short_kd.mtl", b"newmtl m\nKd 0.5 0.5\n", 2, |e| {
            matches!(e, SceneError::BadMaterial { .. })
        }),
        ("empty_kd.mtl", b"newmtl m\nKd\n", 2, |e| {
            matches!(e, SceneError::BadMaterial { .. })
        }),
        ("word_ke.mtl", b"newmtl m\nKe bright\n", 2, |e| {
            matches!(e, SceneError::BadMaterial { .. })
        }),
        (
            "spectral.mtl",
            b"newmtl m\nKd spectral wood.rfl 1.0\n",
            2,
            |e| matches!(e, SceneError::BadMaterial { .. }),
        ),
        ("noname.mtl", b"newmtl\nKd 1 1 1\n", 1, |e| {
            matches!(e, SceneError::Syntax { .. })
        }),
        ("latin1.mtl", b"newmtl m\n# \xe9\nKd 1 1 1\n", 2, |e| {
            matches!(e, SceneError::NotUtf8 { .. })
        }),
    ];
    for (name, mtl, line, check) in cases {
        let mtl_path = write(&dir, name, mtl);
        let obj = write(&dir, &format!("{name}.obj"), obj_text(name));
        let e = load_err(&obj);
        assert!(check(&e), "{name}: unexpected error {e:?}");
        assert_message(&e, &mtl_path, Some(line));
        if let SceneError::NegativeEmission { .. } | SceneError::BadMaterial { .. } = e {
            assert!(e.to_string().contains("material `m`"), "{e}");
        }
    }
    // An MTL path that is a directory.
    std::fs::create_dir_all(dir.join("sub.mtl")).unwrap();
    let obj = write(&dir, "dir.obj", obj_text("sub.mtl"));
    assert!(matches!(load_err(&obj), SceneError::IsDirectory { .. }));
}

#[test]
fn missing_mtl_is_a_warning_with_default_grey() {
    let dir = scratch("missing-mtl");
    let obj = write(
        &dir,
        "a.obj",
        "mtllib nothere.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl m\nf 1 2 3\n",
    );
    let (scene, report) = load_ok(&obj);
    assert_eq!(report.files, vec![obj.clone()]);
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("nothere.mtl") && w.contains("not found")),
        "{:#?}",
        report.warnings
    );
    assert!(
        report.warnings.iter().any(|w| w.contains("usemtl `m`")),
        "{:#?}",
        report.warnings
    );
    assert_eq!(scene.materials.len(), 1);
    assert_eq!(scene.materials[0].kd, DEFAULT_KD);
    assert_eq!(scene.materials[0].ke, [0.0; 3]);
    assert!(scene.emitters().is_empty());
}

#[test]
fn mtllib_with_several_files_and_single_value_colours() {
    let dir = scratch("several");
    write(&dir, "a.mtl", "newmtl a\nKd 0.9\nnewmtl a\nKd 0.1\n");
    write(&dir, "b.mtl", "Kd 1 1 1\nnewmtl b\nKe 3\n");
    let obj = write(
        &dir,
        "x.obj",
        "mtllib a.mtl b.mtl\nmtllib a.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\nusemtl b\nf 1 3 2\n",
    );
    let (scene, report) = load_ok(&obj);
    assert_eq!(
        report.files,
        vec![obj.clone(), dir.join("a.mtl"), dir.join("b.mtl")]
    );
    assert_eq!(scene.material_of(0).kd, [0.1; 3]);
    assert_eq!(scene.material_of(1).ke, [3.0; 3]);
    // b has no Kd: 0.8 like the reference renderer, with a warning.
    assert_eq!(scene.material_of(1).kd, [0.8; 3]);
    let w = report.warnings.join("\n");
    assert!(w.contains("material `b` has no Kd"), "{w}");
    assert!(w.contains("before the first newmtl"), "{w}");
    assert!(w.contains("material `a` is defined again"), "{w}");
    assert_eq!(scene.emitters().len(), 1);
}

/// Random byte edits of a valid file never panic the loader.
#[test]
fn mutated_files_never_panic() {
    let dir = scratch("fuzz");
    let obj = std::fs::read(data("CornellBox/CornellBox-Original.obj")).unwrap();
    let mtl = std::fs::read(data("CornellBox/CornellBox-Original.mtl")).unwrap();
    let alphabet: &[u8] = b" \t\r\n#/-+.0123456789eEfvnatlusemtlibgo\\\xff";
    let mut rng = lls_core::sampling::Rng::new(2024, 0, 0);
    let mut outcomes = [0usize; 2];
    for i in 0..400 {
        let (mut o, mut m) = (obj.clone(), mtl.clone());
        let target = if i % 3 == 0 { &mut m } else { &mut o };
        let edits = 1 + (rng.next_u64() % 8) as usize;
        for _ in 0..edits {
            let pos = (rng.next_u64() % target.len().max(1) as u64) as usize;
            match rng.next_u64() % 3 {
                0 => {
                    target.remove(pos.min(target.len() - 1));
                }
                1 => target.insert(
                    pos,
                    alphabet[(rng.next_u64() % alphabet.len() as u64) as usize],
                ),
                _ => target.truncate(pos),
            }
            if target.is_empty() {
                break;
            }
        }
        let sub = dir.join(format!("{i}"));
        std::fs::create_dir_all(&sub).unwrap();
        write(&sub, "CornellBox-Original.mtl", &m);
        let p = write(&sub, "x.obj", &o);
        match load_obj(&p) {
            Ok((scene, report)) => {
                outcomes[0] += 1;
                assert_eq!(scene.triangles.len(), report.triangles);
                assert_eq!(scene.tri_material.len(), scene.triangles.len());
                assert!(
                    scene
                        .tri_material
                        .iter()
                        .all(|&m| (m as usize) < scene.materials.len())
                );
                for t in &scene.triangles {
                    assert!(t.v.iter().flatten().all(|c| c.is_finite()));
                    assert!(triangle_area(t) > 0.0);
                }
                for m in &scene.materials {
                    assert!(m.kd.iter().all(|c| (0.0..=1.0).contains(c)));
                    assert!(m.ke.iter().all(|c| c.is_finite() && *c >= 0.0));
                }
            }
            Err(e) => {
                outcomes[1] += 1;
                assert!(!e.to_string().contains('\n'));
            }
        }
    }
    // Both outcomes occur, so the mutations are neither all fatal nor all harmless.
    assert!(outcomes[0] > 20 && outcomes[1] > 20, "{outcomes:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The default grey is the reference renderer's: `ref_render.py` gives a
/// face without a known material `--default-kd` (and a `newmtl` without
/// `Kd` 0.8), so a scene with a missing MTL or a misspelt `usemtl` must
/// render the same in both.
#[test]
fn the_default_grey_is_the_reference_renderers() {
    let script = std::fs::read_to_string(shared("reference/mitsuba/ref_render.py")).unwrap();
    let line = script
        .lines()
        .find(|l| l.contains("\"--default-kd\""))
        .expect("ref_render.py has a --default-kd option");
    let list = line
        .split("default=[")
        .nth(1)
        .and_then(|r| r.split(']').next())
        .expect("--default-kd has a default list");
    let kd: Vec<f32> = list.split(',').map(|x| x.trim().parse().unwrap()).collect();
    assert_eq!(kd, DEFAULT_KD.to_vec(), "{line}");
    assert!(
        script.contains("{\"Kd\": [0.8, 0.8, 0.8]"),
        "a newmtl without Kd is 0.8 there"
    );

    // Here: a missing MTL file, an unknown `usemtl`, faces before any
    // `usemtl` and a material without `Kd` all get DEFAULT_KD.
    let dir = scratch("default_grey");
    std::fs::write(dir.join("m.mtl"), "newmtl bare\nKe 1 1 1\n").unwrap();
    let obj = dir.join("s.obj");
    std::fs::write(
        &obj,
        "mtllib m.mtl\nmtllib gone.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n\
         f 1 2 3\nusemtl nosuch\nf 1 3 4\nusemtl bare\nf 1 2 4\n",
    )
    .unwrap();
    let (scene, report) = load_ok(&obj);
    assert_eq!(scene.triangles.len(), 3, "{:#?}", report.warnings);
    for t in 0..3 {
        assert_eq!(scene.material_of(t).kd, DEFAULT_KD, "triangle {t}");
    }
    assert_eq!(scene.material_of(2).ke, [1.0; 3]);
    assert!(
        report.warnings.iter().any(|w| w.contains("gone.mtl")),
        "{:#?}",
        report.warnings
    );
}

/// Values after `x y z` beyond a weight or a colour (`v x y z w r g b`,
/// `v x y z r g b a`) are read as the reference renderer reads them: `x y
/// z`, the rest ignored, with one warning; they must still be numbers.
#[test]
fn extra_vertex_values_are_ignored_with_a_warning() {
    let dir = scratch("extra_vertex_values");
    let obj = dir.join("x.obj");
    std::fs::write(
        &obj,
        "v 0 0 0 1 0.5 0.5 0.5\nv 1 0 0 0.1 0.2 0.3 1\nv 0 1 0 1 2\nf 1 2 3\n",
    )
    .unwrap();
    let (scene, report) = load_ok(&obj);
    assert_eq!(
        scene.triangles[0].v,
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    );
    let w = report.warnings.join("\n");
    assert!(w.contains("3 vertex line(s) with values beyond"), "{w}");
}
