//! The camera matches the Mitsuba reference conventions, checked pixel by
//! pixel with the Cornell camera and against the reference image itself.

use std::path::{Path, PathBuf};

use lls_core::Vec3;
use lls_core::camera::{Camera, CameraDesc};
use lls_core::image::{Image, compare};
use lls_core::obj::load_obj;
use lls_core::scene::luminance;

fn data(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(rel)
}

fn cornell_camera() -> (CameraDesc, Camera) {
    let desc = CameraDesc::load(&data("cornell-555/camera.json")).unwrap();
    assert_eq!((desc.width, desc.height), (Some(256), Some(256)));
    let cam = Camera::new(&desc, 256, 256).unwrap();
    (desc, cam)
}

fn reference() -> Image {
    // The project's copy of ../shared/reference/cornell-555's image (Mitsuba
    // 3, see tests/data/README.md).
    Image::read_exr(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/cornell_ref.exr"))
        .unwrap()
}

#[test]
fn world_x_is_image_left_and_up_is_up() {
    let (desc, cam) = cornell_camera();
    let eye = Vec3::from(desc.eye);
    // A point 1000 ahead and 100 to world +x lands left of the centre, at the
    // centre row; 100 up lands above the centre.
    let (x, y) = cam.project(eye + Vec3::new(100.0, 0.0, 1000.0)).unwrap();
    assert!(x < 128.0, "world +x at column {x}");
    assert!((y - 128.0).abs() < 1e-6, "row {y}");
    let (x, y) = cam.project(eye + Vec3::new(0.0, 100.0, 1000.0)).unwrap();
    assert!((x - 128.0).abs() < 1e-6);
    assert!(y < 128.0, "up at row {y}");
    // Pixel by pixel: the ray through each pixel centre points to world +x on
    // the left half, to +y on the top half, and projects back to that centre.
    for py in 0..256 {
        for px in 0..256 {
            let (o, d) = cam.ray(px, py, 0.5, 0.5);
            assert_eq!(o, eye);
            assert!((d.length() - 1.0).abs() < 1e-6);
            assert_eq!(d.x > 0.0, px < 128, "pixel ({px},{py}) direction {d}");
            assert_eq!(d.y > 0.0, py < 128, "pixel ({px},{py}) direction {d}");
            let (x, y) = cam.project(o + d * 500.0).unwrap();
            assert!((x - (px as f64 + 0.5)).abs() < 1e-3 && (y - (py as f64 + 0.5)).abs() < 1e-3);
        }
    }
}

#[test]
fn vertical_fov_spans_the_image_height() {
    let (desc, cam) = cornell_camera();
    let eye = Vec3::from(desc.eye).as_dvec3();
    let half = (desc.fov_y_deg as f64 / 2.0).to_radians();
    let at = |angle: f64| {
        let p = eye + glam::DVec3::new(0.0, angle.sin(), angle.cos()) * 1000.0;
        cam.project(p.as_vec3()).unwrap().1
    };
    // Just inside the top edge angle: row 0; just outside: above the image.
    let y = at(half - 1e-4_f64.to_radians());
    assert!((0.0..1.0).contains(&y), "row {y}");
    assert!(at(half + 1e-3_f64.to_radians()) < 0.0);
    let y = at(-(half - 1e-4_f64.to_radians()));
    assert!((255.0..256.0).contains(&y), "row {y}");
    // The top edge of pixel row 0 is at exactly fov/2.
    let (_, d) = cam.ray(128, 0, 0.0, 0.0);
    assert!(((d.y as f64).atan2(d.z as f64) - half).abs() < 1e-6);
    // Square image: the horizontal half-angle is the same.
    let (_, d) = cam.ray(0, 128, 0.0, 0.0);
    assert!(((d.x as f64).atan2(d.z as f64) - half).abs() < 1e-6);
}

#[test]
fn reference_image_agrees_with_camera_and_scene() {
    let (_, cam) = cornell_camera();
    let img = reference();
    let (scene, _) = load_obj(&data("cornell-555/cornell.obj")).unwrap();
    // The red wall (material `red`) projects to the image left, and the
    // reference is red there; the green wall right and green.
    for (name, left) in [("red", true), ("green", false)] {
        let m = scene.material_names.iter().position(|n| n == name).unwrap() as u32;
        let mut centre = Vec3::ZERO;
        let mut n = 0.0;
        for (t, &tm) in scene.triangles.iter().zip(&scene.tri_material) {
            if tm == m {
                for v in t.v {
                    centre += Vec3::from(v);
                    n += 1.0;
                }
            }
        }
        let (x, y) = cam.project(centre / n).unwrap();
        assert_eq!(x < 128.0, left, "{name} wall at column {x}");
        let p = img.get(x as u32, y as u32).unwrap();
        let (own, other) = if left { (p[0], p[1]) } else { (p[1], p[0]) };
        assert!(own > 2.0 * other, "{name} wall pixel ({x}, {y}) is {p:?}");
    }
    // The light's centre projects onto a pixel showing its radiance Ke.
    let e = scene.emitters();
    let mut centre = Vec3::ZERO;
    for em in &e {
        for v in scene.triangles[em.triangle as usize].v {
            centre += Vec3::from(v) / (3.0 * e.len() as f32);
        }
    }
    let (x, y) = cam.project(centre).unwrap();
    assert!(y < 64.0, "light at row {y}");
    let p = img.get(x as u32, y as u32).unwrap();
    let ke = scene.material_of(e[0].triangle).ke;
    for c in 0..3 {
        assert!(
            (p[c] - ke[c]).abs() < 0.02 * ke[c],
            "light pixel {p:?} vs Ke {ke:?}"
        );
    }
}

#[test]
fn reference_exr_reads_and_round_trips() {
    let img = reference();
    assert_eq!((img.width, img.height), (256, 256));
    assert!(img.is_finite_nonneg());
    let m = img.mean();
    let mean = (m[0] + m[1] + m[2]) / 3.0;
    // The README gives 0.1228 for the image mean at unbounded depth.
    assert!((mean - 0.1228).abs() < 0.002, "mean {mean} {m:?}");
    assert!(luminance([m[0] as f32, m[1] as f32, m[2] as f32]) > 0.0);
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("camera-reference");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("copy.exr");
    img.write_exr(&out).unwrap();
    let back = Image::read_exr(&out).unwrap();
    assert!(
        img.pixels
            .iter()
            .flatten()
            .zip(back.pixels.iter().flatten())
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
    let metrics = compare(&back, &img).unwrap();
    assert_eq!(
        (
            metrics.rmse,
            metrics.rel_rmse,
            metrics.relmse,
            metrics.mae,
            metrics.mean_ratio
        ),
        (0.0, 0.0, 0.0, 0.0, 1.0)
    );
    // Half the image: mean ratio 0.5, rel-RMSE by hand.
    let mut half = img.clone();
    for p in &mut half.pixels {
        *p = p.map(|c| c * 0.5);
    }
    let metrics = compare(&half, &img).unwrap();
    assert!((metrics.mean_ratio - 0.5).abs() < 1e-6);
    let sq: f64 = img
        .pixels
        .iter()
        .flatten()
        .map(|&c| (c as f64 * 0.5).powi(2))
        .sum();
    let rmse = (sq / (256.0 * 256.0 * 3.0)).sqrt();
    assert!((metrics.rmse - rmse).abs() < 1e-9 * rmse.max(1.0));
    assert!((metrics.rel_rmse - rmse / mean).abs() < 1e-6);
    let png = dir.join("preview.png");
    img.write_png(&png, 0.0).unwrap();
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}
