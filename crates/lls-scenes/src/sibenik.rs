//! `sibenik-lights`: the public Sibenik cathedral with emitters added.
//!
//! The cathedral has no emitters (every material has `Ke 0`). This edit
//! copies the original OBJ text unchanged except for its `mtllib` line,
//! appends two rows of small closed light fixtures hanging in the nave (the
//! bottom face of each emits downwards), and writes an MTL that is the
//! original MTL followed by the fixture materials. Every fixture, and every
//! point of the camera path, is checked against the original triangles.

use std::fmt::Write as _;
use std::path::Path;

use crate::GenError;
use crate::mesh::Mesh;
use crate::source::{Enclosure, Output, read_text};
pub use crate::source::{Report, Source, parse_obj, read_obj};
use crate::view::{self, View};

/// The OBJ file written.
pub const OBJ_NAME: &str = "sibenik-lights.obj";
/// The MTL file written.
pub const MTL_NAME: &str = "sibenik-lights.mtl";

/// Where the fixtures go (millimetres; the scene's units are metres).
#[derive(Clone, Debug, PartialEq)]
pub struct SibenikParams {
    /// Fixture centres along the nave (x).
    pub xs: Vec<i64>,
    /// Fixture rows across the nave (z).
    pub zs: Vec<i64>,
    /// Height of the emitting bottom faces.
    pub y: i64,
    /// Side of the square fixtures.
    pub size: i64,
    /// Height of the fixture boxes.
    pub depth: i64,
    /// Emitted radiance of the bottom faces.
    pub ke: [f64; 3],
    /// Free space required around each fixture (mm).
    pub clearance: i64,
}

impl Default for SibenikParams {
    fn default() -> Self {
        SibenikParams {
            xs: vec![
                -15_000, -11_000, -7_000, -3_000, 1_000, 5_000, 9_000, 13_000,
            ],
            zs: vec![-2_000, 2_000],
            y: -5_000,
            size: 600,
            depth: 100,
            ke: [22.0, 20.0, 17.0],
            clearance: 300,
        }
    }
}

impl SibenikParams {
    /// The fixture boxes `(min, max)` in millimetres.
    pub fn fixtures(&self) -> Vec<([i64; 3], [i64; 3])> {
        let h = self.size / 2;
        let mut out = Vec::new();
        for &z in &self.zs {
            for &x in &self.xs {
                out.push(([x - h, self.y, z - h], [x + h, self.y + self.depth, z + h]));
            }
        }
        out
    }

    /// The fixtures as a mesh ([`Mesh::fixtures`]): material 0 the
    /// housing, 1 the emitter `light_nave`.
    pub fn mesh(&self) -> Mesh {
        Mesh::fixtures(&self.fixtures(), "light_nave", self.ke)
    }
}

/// The camera: down the nave from its west end towards the altar.
pub fn camera() -> View {
    View {
        eye: [-17.0, -13.7, 0.0],
        target: [0.0, -11.0, 0.0],
        fov_y_deg: 60.0,
    }
}

/// The walkthrough: along the nave at eye height 1.6 m above the floor
/// (y -15.3), weaving a little, looking ahead and finally up at the lights.
pub fn path() -> view::Path {
    let key = |eye: [f64; 3], target: [f64; 3]| View {
        eye,
        target,
        fov_y_deg: 60.0,
    };
    view::Path {
        frames: 24,
        width: 320,
        height: 240,
        keys: vec![
            key([-17.5, -13.7, 0.0], [-10.0, -13.2, 0.0]),
            key([-13.0, -13.7, 1.0], [-5.0, -12.5, 0.5]),
            key([-8.0, -13.7, -1.0], [0.0, -11.5, -1.0]),
            key([-3.0, -13.7, 0.5], [5.0, -11.0, 0.0]),
            key([1.0, -13.7, 0.0], [8.0, -9.0, 0.0]),
        ],
    }
}

/// The combined OBJ text: the original with its `mtllib` line pointing at
/// [`MTL_NAME`], then the fixtures.
pub fn merged_obj(src: &Source, lights: &Mesh) -> String {
    let mut s = String::with_capacity(src.text.len() + 4096);
    s.push_str("# sibenik-lights: the Sibenik cathedral (see SOURCE.md) with light fixtures added by lls-scenegen.\n");
    for line in src.text.lines() {
        if line.split_whitespace().next() == Some("mtllib") {
            let _ = writeln!(s, "mtllib {MTL_NAME}");
        } else {
            s.push_str(line);
            s.push('\n');
        }
    }
    s.push_str("# Added by lls-scenegen: light fixtures in the nave (bottom faces emit, facing down).\no lights\n");
    s.push_str(&lights.obj_body(src.positions.len()));
    s
}

/// The combined MTL text.
pub fn merged_mtl(original: &str, lights: &Mesh) -> String {
    let mut s = String::from(original);
    if !s.ends_with('\n') {
        s.push('\n');
    }
    s.push_str("\n# Added by lls-scenegen: the light fixtures.\n");
    s.push_str(&lights.mtl());
    s
}

/// The SOURCE.md text of the committed folder.
pub fn source_md(p: &SibenikParams) -> String {
    let n = p.fixtures().len();
    format!(
        "# sibenik-lights\n\n\
         The Sibenik cathedral with emitters added: a documented edit of the public scene in\n\
         `../shared/scenes/sibenik` (present on every machine of this project). The scene files are not\n\
         committed (the OBJ is ~7 MB); `make scenes` generates them with\n\n\
         ```\ncargo run -p lls-scenes --release -- sibenik-lights --input ../shared/scenes/sibenik/sibenik.obj \\\n\
         \x20   --out out/sibenik-lights --meta scenes/sibenik-lights\n```\n\n\
         which writes `out/sibenik-lights/{OBJ_NAME}` and `{MTL_NAME}` (and copies the textures) and\n\
         rewrites this file, `camera.json` and `path.json`. Same input, same bytes.\n\n\
         ## The original\n\n\
         - Sibenik by Marko Dabrovic (www.RNA.HR), with holes corrected by Kenzie Lamar at Vicarious Visions\n\
         \x20 and high-resolution texture and bump maps painted by Morgan McGuire (`copyright.txt`, which states\n\
         \x20 no explicit licence; see casual-effects.com/data). Originally from\n\
         \x20 http://hdri.cgtechniques.com/~sibenik2/download/, via http://igad.nhtv.nl/~bikker/.\n\
         - `sibenik.obj`: from GitHub `nolmoonen/cuda-lbvh`, `scenes/sibenik.zip`, commit\n\
         \x20 e9305a237cd5eb38b1800a3e79814c6efc7ab5c0 (a Blender 3.0 re-export, all triangles, 73,564 tris), unmodified\n\
         \x20 there. `sibenik.mtl` (= `untitled.mtl`), textures and `copyright.txt`: GitHub `ojhunt/rustrt`,\n\
         \x20 `models/sibenik/`, commit 86087395200bb4276ca5253d5478c8aa101ff3e1 (McGuire's original MTL).\n\
         \x20 Details in `../shared/scenes/sibenik/SOURCE.md`.\n\n\
         ## The edit\n\n\
         - The OBJ text is copied unchanged except that `mtllib untitled.mtl` becomes `mtllib {MTL_NAME}`.\n\
         - Appended (`o lights`): {n} closed fixture boxes {size} m x {size} m x {depth} m, in rows at z = {zs} and\n\
         \x20 x = {xs}, their bottom faces at y = {y} (the nave floor is at y = -15.3, the vault above y = 4).\n\
         \x20 The bottom face (normal -y) has material `light_nave`, Kd 0.8, Ke ({k0}, {k1}, {k2}); the other faces\n\
         \x20 `light_housing`, Kd 0.8, Ke 0. The generator checks that no original triangle comes within\n\
         \x20 {clear} m of a fixture.\n\
         - The MTL is the original `untitled.mtl` followed by those two materials. All original materials keep\n\
         \x20 Ke 0; the glass (`staklo_*`, Kd 0) stays black.\n\n\
         ## Views\n\n\
         - `camera.json`: down the nave from its west end (eye x = -17, 1.6 m above the floor) towards the\n\
         \x20 altar, vertical fov 60 deg, 320x240.\n\
         - `path.json`: 24 frames walking along the nave at eye height 1.6 m, weaving a little, looking up\n\
         \x20 at the end; the generator checks that every point of the renderer's Catmull-Rom curve keeps\n\
         \x20 0.25 m clear of the geometry and has the floor below and the vault above.\n",
        size = crate::mesh::metres(p.size),
        depth = crate::mesh::metres(p.depth),
        zs =
            p.zs.iter()
                .map(|&z| crate::mesh::metres(z))
                .collect::<Vec<_>>()
                .join(", "),
        xs =
            p.xs.iter()
                .map(|&x| crate::mesh::metres(x))
                .collect::<Vec<_>>()
                .join(", "),
        y = crate::mesh::metres(p.y),
        k0 = p.ke[0],
        k1 = p.ke[1],
        k2 = p.ke[2],
        clear = crate::mesh::metres(p.clearance),
    )
}

/// Checks the fixtures and the views against the original geometry.
pub fn check(src: &Source, p: &SibenikParams) -> Result<(), GenError> {
    src.check_edit(
        "sibenik",
        &p.fixtures(),
        p.clearance,
        &camera(),
        &path(),
        Enclosure::Roofed,
    )
}

/// Reads the original at `input`, writes the combined OBJ, MTL and the
/// textures to `out` and `SOURCE.md`, `camera.json`, `path.json` to `meta`.
pub fn generate(
    input: &Path,
    out: &Path,
    meta: &Path,
    p: &SibenikParams,
) -> Result<Report, GenError> {
    let src = read_obj(input)?;
    check(&src, p)?;
    let dir = input.parent().unwrap_or(Path::new("."));
    let mut original_mtl = String::new();
    for name in &src.mtllibs {
        original_mtl.push_str(&read_text(&dir.join(name))?);
    }
    let lights = p.mesh();
    let obj = merged_obj(&src, &lights);
    let mtl = merged_mtl(&original_mtl, &lights);
    let mut out_files = Output::default();
    out_files.put(out, OBJ_NAME, obj.as_bytes())?;
    out_files.put(out, MTL_NAME, mtl.as_bytes())?;
    // Textures named by the MTL, copied so the folder stands alone.
    let mut textures: Vec<&str> = original_mtl
        .lines()
        .filter(|l| {
            let k = l.split_whitespace().next().unwrap_or("");
            k.starts_with("map_") || k == "bump"
        })
        .filter_map(|l| l.split_whitespace().last())
        .filter(|n| !n.contains('/') && !n.contains('\\'))
        .collect();
    textures.sort_unstable();
    textures.dedup();
    for name in textures {
        let from = dir.join(name);
        if let Ok(bytes) = std::fs::read(&from) {
            out_files.put(out, name, &bytes)?;
        }
    }
    out_files.put_views(meta, &source_md(p), &camera(), &path())?;
    Ok(out_files.report(&src, &lights, p.fixtures().len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIBENIK: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/scenes/sibenik/sibenik.obj"
    );

    fn tiny() -> Source {
        let text = "# t\nmtllib untitled.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nusemtl a\nf 1/1/1 2/2/1 3/3/1 4/4/1\nf -4 -3 -2\n";
        parse_obj(Path::new("t.obj"), text.to_owned()).unwrap()
    }

    #[test]
    fn parse_resolves_indices_and_reports_bad_lines() {
        let s = tiny();
        assert_eq!(s.positions.len(), 4);
        assert_eq!(s.tris, vec![[0, 1, 2], [0, 2, 3], [0, 1, 2]]);
        assert_eq!(s.mtllibs, vec!["untitled.mtl".to_owned()]);
        let e = parse_obj(Path::new("b.obj"), "v 0 0 0\nf 1 2 3\n".into()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "b.obj:2: vertex index 2 out of range (1..=1)"
        );
        let e = parse_obj(Path::new("b.obj"), "v 0 nan 0\n".into()).unwrap_err();
        assert!(e.to_string().starts_with("b.obj:1: bad coordinate"), "{e}");
    }

    #[test]
    fn merged_obj_keeps_the_original_and_appends_valid_faces() {
        let s = tiny();
        let lights = SibenikParams::default().mesh();
        let obj = merged_obj(&s, &lights);
        assert!(obj.contains(&format!("\nmtllib {MTL_NAME}\n")));
        assert!(!obj.contains("untitled.mtl"));
        assert!(obj.contains("f 1/1/1 2/2/1 3/3/1 4/4/1\nf -4 -3 -2\n"));
        let merged = parse_obj(Path::new("m.obj"), obj).unwrap();
        assert_eq!(merged.positions.len(), 4 + lights.positions.len());
        assert_eq!(merged.tris.len(), 3 + lights.tris.len());
        let mtl = merged_mtl("newmtl a\nKd 1 1 1", &lights);
        assert!(mtl.starts_with("newmtl a\nKd 1 1 1\n"));
        assert!(
            mtl.contains(
                "newmtl light_nave\nKd 0.8000 0.8000 0.8000\nKe 22.0000 20.0000 17.0000\n"
            )
        );
    }

    #[test]
    fn fixtures_are_closed_and_emit_downwards() {
        let p = SibenikParams::default();
        let m = p.mesh();
        assert_eq!(p.fixtures().len(), 16);
        assert!(m.open_edges().is_empty());
        let mut emitting = 0;
        for k in 0..m.tris.len() {
            if m.tris[k].0 == 1 {
                let n = m.normal(k);
                assert!(n[0] == 0 && n[2] == 0 && n[1] < 0, "{n:?}");
                emitting += 1;
            }
        }
        assert_eq!(emitting, 32);
        for (min, max) in p.fixtures() {
            assert!(min[1] >= -12_000 && max[1] <= -2_000);
            assert!(min[0] >= -16_000 && max[0] <= 16_000);
        }
    }

    #[test]
    fn cast_and_overlap_find_a_known_triangle() {
        let s = tiny();
        assert_eq!(s.cast([0.2, 0.3, 1.0], [0.0, 0.0, -1.0]), Some(1.0));
        assert_eq!(s.cast([2.0, 0.3, 1.0], [0.0, 0.0, -1.0]), None);
        assert!(s.touching([0.5, 0.5, 0.2], [0.25; 3]).is_some());
        assert!(s.touching([0.5, 0.5, 0.3], [0.25; 3]).is_none());
    }

    #[test]
    fn committed_metadata_is_the_generator_output() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/sibenik-lights");
        let p = SibenikParams::default();
        for (name, text) in [
            ("SOURCE.md", source_md(&p)),
            ("camera.json", view::camera_json(&camera(), 320, 240)),
            ("path.json", path().json()),
        ] {
            let committed = std::fs::read_to_string(dir.join(name)).unwrap();
            assert!(
                committed == text,
                "scenes/sibenik-lights/{name} is stale: rerun the generator"
            );
        }
    }

    #[test]
    fn lights_and_views_are_clear_of_the_real_cathedral() {
        // The shared scene is present on every machine of the project.
        let src = read_obj(Path::new(SIBENIK)).unwrap();
        assert_eq!(src.tris.len(), 73_564);
        check(&src, &SibenikParams::default()).unwrap();
        // The combined file parses with every index in range and the fixtures appended.
        let lights = SibenikParams::default().mesh();
        let merged = parse_obj(Path::new("merged.obj"), merged_obj(&src, &lights)).unwrap();
        assert_eq!(merged.tris.len(), 73_564 + 192);
        assert_eq!(
            merged.positions.len(),
            src.positions.len() + lights.positions.len()
        );
        assert_eq!(merged.tris[..73_564], src.tris[..]);
        // The check can fail: a fixture inside a column is rejected.
        let bad = SibenikParams {
            zs: vec![-3_500],
            ..SibenikParams::default()
        };
        assert!(check(&src, &bad).is_err());
        // An eye outside the building is rejected.
        assert!(
            src.check_eye("outside", [0.0, -13.7, 30.0], 0.25, Enclosure::Roofed)
                .is_err()
        );
    }
}
