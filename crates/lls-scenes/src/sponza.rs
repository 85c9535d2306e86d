//! `sponza-lights`: the public Dabrovic Sponza atrium with a material and
//! emitters added.
//!
//! The original is geometry only (no `mtllib`, no `usemtl`, no emitter) and
//! its court is open to the sky, so light escapes through the roof. This
//! edit prepends an `mtllib` and one stone material for every original
//! face, copies the OBJ text otherwise unchanged, and appends small closed
//! light fixtures hanging under the vaults of both arcade storeys (the
//! bottom face of each emits downwards). Every fixture, and every point of
//! the camera path, is checked against the original triangles.

use std::fmt::Write as _;
use std::path::Path;

use crate::GenError;
use crate::mesh::Mesh;
pub use crate::source::Report;
use crate::source::{Enclosure, Output, Source, read_obj};
use crate::view::{self, View};

/// The OBJ file written.
pub const OBJ_NAME: &str = "sponza-lights.obj";
/// The MTL file written.
pub const MTL_NAME: &str = "sponza-lights.mtl";
/// The material given to every original face.
pub const STONE: &str = "sponza_stone";

/// Where the fixtures go (millimetres; the scene's units are metres).
#[derive(Clone, Debug, PartialEq)]
pub struct SponzaParams {
    /// Fixture centres along the arcades (x).
    pub xs: Vec<i64>,
    /// Arcade rows: the height of the fixtures' emitting bottom faces and
    /// the row's z.
    pub rows: Vec<(i64, i64)>,
    /// Side of the square fixtures.
    pub size: i64,
    /// Height of the fixture boxes.
    pub depth: i64,
    /// Emitted radiance of the bottom faces.
    pub ke: [f64; 3],
    /// Diffuse reflectance of the original faces.
    pub stone: [f64; 3],
    /// Free space required around each fixture (mm).
    pub clearance: i64,
}

impl Default for SponzaParams {
    fn default() -> Self {
        SponzaParams {
            xs: vec![-12_000, -8_000, -4_000, 0, 4_000, 8_000, 12_000],
            // Under the ground-floor vaults (3.7 m and more above the floor
            // at y 0.09) and under the gallery's (9.7 m and more), in the
            // middle of each arcade.
            rows: vec![
                (3_600, 5_500),
                (3_600, -5_500),
                (8_800, 5_500),
                (8_800, -5_500),
            ],
            size: 400,
            depth: 100,
            ke: [40.0, 36.0, 30.0],
            stone: [0.6, 0.58, 0.54],
            clearance: 300,
        }
    }
}

impl SponzaParams {
    /// The fixture boxes `(min, max)` in millimetres.
    pub fn fixtures(&self) -> Vec<([i64; 3], [i64; 3])> {
        let h = self.size / 2;
        let mut out = Vec::new();
        for &(y, z) in &self.rows {
            for &x in &self.xs {
                out.push(([x - h, y, z - h], [x + h, y + self.depth, z + h]));
            }
        }
        out
    }

    /// The fixtures as a mesh ([`Mesh::fixtures`]): material 0 the
    /// housing, 1 the emitter `light_arcade`.
    pub fn mesh(&self) -> Mesh {
        Mesh::fixtures(&self.fixtures(), "light_arcade", self.ke)
    }
}

/// The camera: from the west end of the court towards the east, both
/// arcades in view.
pub fn camera() -> View {
    View {
        eye: [-11.0, 1.6, 0.8],
        target: [10.0, 4.0, -1.5],
        fov_y_deg: 60.0,
    }
}

/// The walkthrough: along the court at eye height 1.5 m above the floor
/// (y 0.09), looking into one arcade and then the other, and finally up
/// at the galleries.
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
            key([-11.0, 1.6, 0.8], [0.0, 3.0, -1.0]),
            key([-7.0, 1.6, 1.5], [0.0, 2.5, 6.0]),
            key([-2.0, 1.6, 0.5], [6.0, 2.5, -6.0]),
            key([3.0, 1.6, -1.0], [10.0, 3.0, 0.0]),
            key([8.0, 1.6, 0.0], [12.0, 9.0, 3.0]),
        ],
    }
}

/// The combined OBJ text: an `mtllib` line naming [`MTL_NAME`] and
/// `usemtl` [`STONE`], the original text (which has neither), then the
/// fixtures.
pub fn merged_obj(src: &Source, lights: &Mesh) -> String {
    let mut s = String::with_capacity(src.text.len() + 8192);
    s.push_str("# sponza-lights: the Dabrovic Sponza atrium (see SOURCE.md) with a material and light fixtures added by lls-scenegen.\n");
    let _ = writeln!(s, "mtllib {MTL_NAME}");
    let _ = writeln!(s, "usemtl {STONE}");
    for line in src.text.lines() {
        s.push_str(line);
        s.push('\n');
    }
    s.push_str("# Added by lls-scenegen: light fixtures under the arcades (bottom faces emit, facing down).\no lights\n");
    s.push_str(&lights.obj_body(src.positions.len()));
    s
}

/// The MTL text: the stone, then the fixtures' materials.
pub fn mtl(p: &SponzaParams, lights: &Mesh) -> String {
    let mut s =
        String::from("# sponza-lights: written by lls-scenegen (the original has no MTL).\n");
    let [r, g, b] = p.stone;
    let _ = writeln!(
        s,
        "newmtl {STONE}\nKd {r:.4} {g:.4} {b:.4}\nKe 0.0000 0.0000 0.0000\n"
    );
    s.push_str(&lights.mtl());
    s
}

/// The SOURCE.md text of the committed folder.
pub fn source_md(p: &SponzaParams) -> String {
    let m = crate::mesh::metres;
    let list = |v: &mut dyn Iterator<Item = i64>| v.map(m).collect::<Vec<_>>().join(", ");
    let rows = p
        .rows
        .iter()
        .map(|&(y, z)| format!("y = {}, z = {}", m(y), m(z)))
        .collect::<Vec<_>>()
        .join("; ");
    format!(
        "# sponza-lights\n\n\
         The Sponza atrium with a material and emitters added: a documented edit of the public scene in\n\
         `../shared/scenes/sponza-dabrovic` (present on every machine of this project). The scene files are\n\
         not committed (the OBJ is ~7.6 MB and its terms are not stated); `make scenes` generates them with\n\n\
         ```\ncargo run -p lls-scenes --release -- sponza-lights --input ../shared/scenes/sponza-dabrovic/sponza.obj \\\n\
         \x20   --out out/sponza-lights --meta scenes/sponza-lights\n```\n\n\
         which writes `out/sponza-lights/{OBJ_NAME}` and `{MTL_NAME}` and rewrites this file,\n\
         `camera.json` and `path.json`. Same input, same bytes.\n\n\
         ## The original\n\n\
         - Sponza atrium by Marko Dabrovic (RNA studio, www.RNA.HR), the classic Max2Obj export of 2001\n\
         \x20 (66,454 triangles, 34 groups, no materials). From GitHub `YangYuchu/cg`, `sponza.zip`, commit\n\
         \x20 c16837cf16cc4afaafa920c609cd0291044ffb0a, unmodified there. No licence is stated: free for\n\
         \x20 research, credit Dabrovic (see casual-effects.com/data). Details in\n\
         \x20 `../shared/scenes/sponza-dabrovic/SOURCE.md`.\n\n\
         ## The edit\n\n\
         - Prepended: `mtllib {MTL_NAME}` and `usemtl {STONE}`; the original text follows unchanged, so every\n\
         \x20 original face is `{STONE}`, Kd ({s0}, {s1}, {s2}), Ke 0.\n\
         - Appended (`o lights`): {n} closed fixture boxes {size} m x {size} m x {depth} m at x = {xs}, in rows\n\
         \x20 (bottom face, row) {rows} (the floor is at y = 0.09, the ground-floor vaults above y = 4.2, the\n\
         \x20 gallery's above y = 9.6; the court between the arcades is open to the sky). The bottom face\n\
         \x20 (normal -y) has material `light_arcade`, Kd 0.8, Ke ({k0}, {k1}, {k2}); the other faces\n\
         \x20 `light_housing`, Kd 0.8, Ke 0. The generator checks that no original triangle comes within\n\
         \x20 {clear} m of a fixture.\n\n\
         ## Views\n\n\
         - `camera.json`: from the west end of the court (eye x = -11, 1.5 m above the floor) towards the\n\
         \x20 east, both arcades in view, vertical fov 60 deg, 320x240.\n\
         - `path.json`: 24 frames walking along the court at eye height 1.5 m, looking into one arcade, then\n\
         \x20 the other, and up at the galleries at the end; the generator checks that every point of the\n\
         \x20 renderer's Catmull-Rom curve keeps 0.25 m clear of the geometry, has the floor below and walls\n\
         \x20 on all four sides.\n",
        n = p.fixtures().len(),
        size = m(p.size),
        depth = m(p.depth),
        xs = list(&mut p.xs.iter().copied()),
        s0 = p.stone[0],
        s1 = p.stone[1],
        s2 = p.stone[2],
        k0 = p.ke[0],
        k1 = p.ke[1],
        k2 = p.ke[2],
        clear = m(p.clearance),
    )
}

/// Checks the original (no materials of its own), the fixtures and the
/// views against the original geometry.
pub fn check(src: &Source, p: &SponzaParams) -> Result<(), GenError> {
    if let Some((k, line)) = src
        .text
        .lines()
        .enumerate()
        .find(|(_, l)| matches!(l.split_whitespace().next(), Some("mtllib" | "usemtl")))
    {
        return Err(GenError::Parse {
            path: src.path.clone(),
            line: k + 1,
            message: format!("`{line}`: the edit expects the geometry-only original"),
        });
    }
    src.check_edit(
        "sponza",
        &p.fixtures(),
        p.clearance,
        &camera(),
        &path(),
        Enclosure::Walled,
    )
}

/// Reads the original at `input`, writes the combined OBJ and MTL to `out`
/// and `SOURCE.md`, `camera.json`, `path.json` to `meta`.
pub fn generate(
    input: &Path,
    out: &Path,
    meta: &Path,
    p: &SponzaParams,
) -> Result<Report, GenError> {
    let src = read_obj(input)?;
    check(&src, p)?;
    let lights = p.mesh();
    let obj = merged_obj(&src, &lights);
    let mtl = mtl(p, &lights);
    let mut out_files = Output::default();
    out_files.put(out, OBJ_NAME, obj.as_bytes())?;
    out_files.put(out, MTL_NAME, mtl.as_bytes())?;
    out_files.put_views(meta, &source_md(p), &camera(), &path())?;
    Ok(out_files.report(&src, &lights, p.fixtures().len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::parse_obj;

    const SPONZA: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/scenes/sponza-dabrovic/sponza.obj"
    );

    #[test]
    fn merged_obj_gives_every_original_face_the_stone_and_appends_valid_faces() {
        let text = "# t\nv 0 0 0\nv 1 0 0\nv 1 1 0\nf 1/1/1 2/2/1 3/3/1\n";
        let src = parse_obj(Path::new("t.obj"), text.to_owned()).unwrap();
        let p = SponzaParams::default();
        let lights = p.mesh();
        let obj = merged_obj(&src, &lights);
        let first_face = obj.lines().position(|l| l.starts_with("f ")).unwrap();
        let usemtl = obj
            .lines()
            .position(|l| l == format!("usemtl {STONE}"))
            .unwrap();
        assert!(usemtl < first_face);
        assert!(obj.contains(&format!("mtllib {MTL_NAME}")));
        // The whole text parses, every index in range, and the fixtures
        // add 12 triangles each.
        let merged = parse_obj(Path::new("m.obj"), obj).unwrap();
        assert_eq!(merged.tris.len(), 1 + 12 * p.fixtures().len());
        let m = mtl(&p, &lights);
        for name in [STONE, "light_housing", "light_arcade"] {
            assert!(m.contains(&format!("newmtl {name}\n")), "{name}");
        }
    }

    #[test]
    fn fixtures_are_closed_and_emit_downwards() {
        let m = SponzaParams::default().mesh();
        assert!(m.open_edges().is_empty());
        for k in 0..m.tris.len() {
            if m.tris[k].0 == 1 {
                let n = m.normal(k);
                assert!(n[0] == 0 && n[2] == 0 && n[1] < 0, "{n:?}");
            }
        }
    }

    #[test]
    fn an_original_with_materials_is_refused_naming_the_line() {
        let text = "v 0 0 0\nmtllib a.mtl\n";
        let src = parse_obj(Path::new("t.obj"), text.to_owned()).unwrap();
        let e = check(&src, &SponzaParams::default())
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("t.obj:2:"), "{e}");
    }

    #[test]
    fn committed_metadata_is_the_generator_output() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenes/sponza-lights");
        let read = |n: &str| std::fs::read_to_string(format!("{dir}/{n}")).unwrap();
        let p = SponzaParams::default();
        assert_eq!(read("SOURCE.md"), source_md(&p));
        assert_eq!(read("camera.json"), view::camera_json(&camera(), 320, 240));
        assert_eq!(read("path.json"), path().json());
    }

    #[test]
    fn lights_and_views_are_clear_of_the_real_atrium() {
        // The shared scenes sit beside the project on every machine.
        let src = read_obj(Path::new(SPONZA)).expect("../shared/scenes/sponza-dabrovic");
        assert_eq!(src.tris.len(), 66_454);
        check(&src, &SponzaParams::default()).unwrap();
    }
}
