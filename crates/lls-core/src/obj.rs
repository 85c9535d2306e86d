//! A validating Wavefront OBJ/MTL loader.
//!
//! The loader reads the OBJ itself first and checks everything tobj accepts
//! silently or cannot report with a line number: UTF-8, non-finite
//! coordinates, malformed or out-of-range indices, faces with fewer than three
//! vertices. It then hands tobj (`triangulate`, `single_index`) a normalised
//! copy (comments stripped, indices made absolute, texture and normal indices
//! removed, the statements it would misread dropped) and checks tobj's
//! triangles against its own fan triangulation `(v0, vi, vi+1)`.
//!
//! MTL files are read the same way: only `newmtl`, `Kd` and `Ke` are modelled
//! (Kd clamped to `[0, 1]` with a warning, Ke must be `>= 0`); every other key
//! is reported once per material as ignored. A missing MTL file is a warning,
//! and faces without a known material get the default grey (Kd 0.8, the
//! reference renderer's default: [`crate::scene::DEFAULT_KD`]).

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::records::{Material, Triangle};
use crate::scene::{DEFAULT_KD, DEFAULT_MATERIAL, Scene, triangle_area};

/// Why a scene could not be loaded. The message is one line naming the file
/// and, where there is one, the line or material at fault.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read.
    #[error("{}: cannot read: {message}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// The path is a directory.
    #[error("{}: is a directory, not an OBJ/MTL file", path.display())]
    IsDirectory {
        /// The path.
        path: PathBuf,
    },
    /// The file is not valid UTF-8.
    #[error("{}:{line}: not valid UTF-8 text", path.display())]
    NotUtf8 {
        /// The file.
        path: PathBuf,
        /// Line of the first invalid byte (1-based).
        line: usize,
    },
    /// A statement is malformed.
    #[error("{}:{line}: {message}", path.display())]
    Syntax {
        /// The file.
        path: PathBuf,
        /// Line (1-based).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A coordinate or value is NaN or infinite (or overflows `f32`).
    #[error("{}:{line}: non-finite {what} `{text}`", path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Line (1-based).
        line: usize,
        /// What the value is.
        what: &'static str,
        /// The offending text.
        text: String,
    },
    /// A face refers to a vertex, texture coordinate or normal that does not
    /// exist.
    #[error("{}:{line}: {kind} index {index} out of range (the file has {count})", path.display())]
    IndexOutOfRange {
        /// The file.
        path: PathBuf,
        /// Line (1-based).
        line: usize,
        /// `vertex`, `texture coordinate` or `normal`.
        kind: &'static str,
        /// The index as written.
        index: i64,
        /// How many such elements the file has.
        count: usize,
    },
    /// A face has fewer than three vertices.
    #[error("{}:{line}: face has {vertices} vertices, at least 3 needed", path.display())]
    FaceTooSmall {
        /// The file.
        path: PathBuf,
        /// Line (1-based).
        line: usize,
        /// Number of vertices given.
        vertices: usize,
    },
    /// The scene has no usable triangle.
    #[error("{}: empty scene: {message}", path.display())]
    Empty {
        /// The OBJ file.
        path: PathBuf,
        /// Why (no faces, or all degenerate).
        message: String,
    },
    /// A material has negative emission.
    #[error("{}:{line}: material `{material}` has negative Ke {value:?}", path.display())]
    NegativeEmission {
        /// The MTL file.
        path: PathBuf,
        /// Line (1-based).
        line: usize,
        /// The material.
        material: String,
        /// The Ke value.
        value: [f32; 3],
    },
    /// A material value is unusable.
    #[error("{}:{line}: material `{material}`: {message}", path.display())]
    BadMaterial {
        /// The MTL file.
        path: PathBuf,
        /// Line (1-based).
        line: usize,
        /// The material.
        material: String,
        /// What is wrong.
        message: String,
    },
    /// tobj failed, or disagreed with the pre-scan.
    #[error("{}: tobj: {message}", path.display())]
    Tobj {
        /// The OBJ file.
        path: PathBuf,
        /// What happened.
        message: String,
    },
}

/// What the loader did besides producing the scene.
#[derive(Clone, Debug, Default)]
pub struct LoadReport {
    /// Triangles in the scene (after dropping degenerate ones).
    pub triangles: usize,
    /// Degenerate triangles dropped: zero area in `f32`, or collinear as
    /// written in the file (up to the rounding of reading it).
    pub degenerate_dropped: usize,
    /// Materials in the scene (including the default grey if used).
    pub materials: usize,
    /// Everything tolerated but worth knowing (missing MTL, ignored keys,
    /// clamped Kd, unknown statements, ...), one line each.
    pub warnings: Vec<String>,
    /// Every file read (the OBJ and each MTL), in read order: the cache
    /// hashes their bytes to detect stale caches.
    pub files: Vec<PathBuf>,
}

/// Name given to the default grey material in [`Scene::material_names`].
pub const DEFAULT_MATERIAL_NAME: &str = "(default grey)";

/// Reads a text file: not a directory, readable, UTF-8.
fn read_text(path: &Path) -> Result<String, SceneError> {
    if path.is_dir() {
        return Err(SceneError::IsDirectory {
            path: path.to_owned(),
        });
    }
    let bytes = std::fs::read(path).map_err(|e| SceneError::Io {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    String::from_utf8(bytes).map_err(|e| {
        let upto = e.utf8_error().valid_up_to();
        let line = 1 + e.as_bytes()[..upto].iter().filter(|&&b| b == b'\n').count();
        SceneError::NotUtf8 {
            path: path.to_owned(),
            line,
        }
    })
}

/// Logical lines: `(first physical line number, text without comment)`,
/// with `\` line continuations joined and CR stripped.
fn logical_lines(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut pending: Option<(usize, String)> = None;
    for (i, raw) in text.split('\n').enumerate() {
        let raw = raw.strip_suffix('\r').unwrap_or(raw);
        let (start, mut acc) = pending.take().unwrap_or((i + 1, String::new()));
        let body = match raw.find('#') {
            Some(k) => &raw[..k],
            None => raw,
        };
        let continued = raw.find('#').is_none() && raw.trim_end().ends_with('\\');
        if continued {
            let t = raw.trim_end();
            acc.push_str(&t[..t.len() - 1]);
            acc.push(' ');
            pending = Some((start, acc));
        } else {
            acc.push_str(body);
            out.push((start, acc));
        }
    }
    if let Some(p) = pending {
        out.push(p);
    }
    out
}

/// Splits a line into its keyword and the trimmed rest.
fn keyword(line: &str) -> Option<(&str, &str)> {
    let line = line.trim();
    if line.is_empty() {
        return None;
    }
    match line.find(char::is_whitespace) {
        Some(k) => Some((&line[..k], line[k..].trim())),
        None => Some((line, "")),
    }
}

/// One material as read from an MTL file.
#[derive(Clone, Debug)]
struct MtlMaterial {
    name: String,
    kd: [f32; 3],
    ke: [f32; 3],
}

/// Parses a colour statement: one value (grey) or three.
fn parse_color(
    path: &Path,
    line: usize,
    material: &str,
    key: &str,
    rest: &str,
) -> Result<[f32; 3], SceneError> {
    let words: Vec<&str> = rest.split_whitespace().collect();
    let bad = |message: String| SceneError::BadMaterial {
        path: path.to_owned(),
        line,
        material: material.to_owned(),
        message,
    };
    if words
        .first()
        .is_some_and(|w| *w == "spectral" || *w == "xyz")
    {
        return Err(bad(format!(
            "{key} {} is not supported (RGB only)",
            words[0]
        )));
    }
    if words.len() != 1 && words.len() != 3 {
        return Err(bad(format!(
            "{key} needs 1 or 3 numbers, found {} in `{rest}`",
            words.len()
        )));
    }
    let mut v = [0.0f32; 3];
    for (k, w) in words.iter().enumerate() {
        let x: f32 = w
            .parse()
            .map_err(|_| bad(format!("{key} value `{w}` is not a number")))?;
        if !x.is_finite() {
            return Err(bad(format!("{key} value `{w}` is not finite")));
        }
        v[k] = x;
    }
    if words.len() == 1 {
        v = [v[0]; 3];
    }
    Ok(v)
}

/// A material being read from an MTL file.
struct MtlCurrent {
    name: String,
    kd: Option<[f32; 3]>,
    ke: [f32; 3],
    ignored: Vec<String>,
}

/// Reads one MTL file's materials, appending warnings.
fn scan_mtl(
    path: &Path,
    text: &str,
    warnings: &mut Vec<String>,
) -> Result<Vec<MtlMaterial>, SceneError> {
    let mut out = Vec::new();
    let mut cur: Option<MtlCurrent> = None;
    let mut orphan_keys = 0usize;
    for (line, text) in logical_lines(text) {
        let Some((key, rest)) = keyword(&text) else {
            continue;
        };
        if key == "newmtl" {
            if rest.is_empty() {
                return Err(SceneError::Syntax {
                    path: path.to_owned(),
                    line,
                    message: "newmtl without a material name".to_owned(),
                });
            }
            if let Some(c) = cur.take() {
                out.push(finish_mtl(path, c, warnings));
            }
            cur = Some(MtlCurrent {
                name: rest.to_owned(),
                kd: None,
                ke: [0.0; 3],
                ignored: Vec::new(),
            });
            continue;
        }
        match cur.as_mut() {
            Some(c) => mtl_statement(path, line, key, rest, c, warnings)?,
            None => orphan_keys += 1,
        }
    }
    if let Some(c) = cur.take() {
        out.push(finish_mtl(path, c, warnings));
    }
    if orphan_keys > 0 {
        warnings.push(format!(
            "{}: {orphan_keys} statement(s) before the first newmtl ignored",
            path.display()
        ));
    }
    Ok(out)
}

/// One statement `key rest` inside material `c`: `Kd` (clamped to
/// `[0, 1]`), `Ke` (must be `>= 0`), anything else noted as ignored.
fn mtl_statement(
    path: &Path,
    line: usize,
    key: &str,
    rest: &str,
    c: &mut MtlCurrent,
    warnings: &mut Vec<String>,
) -> Result<(), SceneError> {
    match key {
        "Kd" => {
            let kd = parse_color(path, line, &c.name, key, rest)?;
            let clamped = kd.map(|x| x.clamp(0.0, 1.0));
            if clamped != kd {
                warnings.push(format!(
                    "{}:{line}: material `{}`: Kd {kd:?} clamped to {clamped:?}",
                    path.display(),
                    c.name
                ));
            }
            c.kd = Some(clamped);
        }
        "Ke" => {
            let ke = parse_color(path, line, &c.name, key, rest)?;
            if ke.iter().any(|&x| x < 0.0) {
                return Err(SceneError::NegativeEmission {
                    path: path.to_owned(),
                    line,
                    material: c.name.clone(),
                    value: ke,
                });
            }
            c.ke = ke;
        }
        other => {
            if !c.ignored.iter().any(|k| k == other) {
                c.ignored.push(other.to_owned());
            }
        }
    }
    Ok(())
}

/// The finished material `c` (Kd defaulted if missing), with warnings for
/// its ignored keys and missing Kd.
fn finish_mtl(path: &Path, c: MtlCurrent, warnings: &mut Vec<String>) -> MtlMaterial {
    if !c.ignored.is_empty() {
        warnings.push(format!(
            "{}: material `{}`: ignored keys {} (only Kd and Ke are modelled)",
            path.display(),
            c.name,
            c.ignored.join(", ")
        ));
    }
    let kd = match c.kd {
        Some(kd) => kd,
        None => {
            warnings.push(format!(
                "{}: material `{}` has no Kd; using {:?}",
                path.display(),
                c.name,
                DEFAULT_KD
            ));
            DEFAULT_KD
        }
    };
    MtlMaterial {
        name: c.name,
        kd,
        ke: c.ke,
    }
}

/// An index that refers past the elements read so far (checked at the end).
struct ForwardRef {
    line: usize,
    kind: usize,
    written: i64,
    resolved: usize,
}

const KIND_NAMES: [&str; 3] = ["vertex", "texture coordinate", "normal"];

/// The OBJ as the pre-scan understood it.
#[derive(Default)]
struct ObjScan {
    positions: Vec<[f32; 3]>,
    /// The same positions parsed as `f64`, for the degeneracy test.
    positions64: Vec<[f64; 3]>,
    counts: [usize; 3],
    /// Absolute 0-based position indices of all faces, concatenated.
    face_vertices: Vec<u32>,
    /// Per face: `(first entry in face_vertices, vertex count, line, material slot)`;
    /// slot `u32::MAX` means no `usemtl` yet.
    faces: Vec<(usize, usize, usize, u32)>,
    /// Material names in order of first `usemtl`.
    used_names: Vec<String>,
    /// Line of the first `usemtl` of each used name.
    used_lines: Vec<usize>,
    /// `(line, rest of line)` of each `mtllib`.
    mtllibs: Vec<(usize, String)>,
    forward: Vec<ForwardRef>,
    lines_points: usize,
    /// Vertices with a weight `w` other than 1 (ignored, as the reference
    /// renderer ignores it).
    weighted: usize,
    /// Vertices with values beyond `x y z w` or `x y z r g b` (ignored).
    extra_values: usize,
    unknown: Vec<(String, usize)>,
}

fn parse_f32(path: &Path, line: usize, what: &'static str, w: &str) -> Result<f32, SceneError> {
    let x: f32 = w.parse().map_err(|_| SceneError::Syntax {
        path: path.to_owned(),
        line,
        message: format!("{what} `{w}` is not a number"),
    })?;
    if !x.is_finite() {
        return Err(SceneError::NonFinite {
            path: path.to_owned(),
            line,
            what,
            text: w.to_owned(),
        });
    }
    Ok(x)
}

/// Resolves one OBJ index (1-based, or negative relative to `count`).
fn resolve_index(
    scan: &mut ObjScan,
    path: &Path,
    line: usize,
    kind: usize,
    text: &str,
) -> Result<usize, SceneError> {
    let count = scan.counts[kind];
    let written: i64 = text.parse().map_err(|_| SceneError::Syntax {
        path: path.to_owned(),
        line,
        message: format!("{} index `{text}` is not an integer", KIND_NAMES[kind]),
    })?;
    let out_of_range = |count: usize| SceneError::IndexOutOfRange {
        path: path.to_owned(),
        line,
        kind: KIND_NAMES[kind],
        index: written,
        count,
    };
    if written == 0 {
        return Err(out_of_range(count));
    }
    if written < 0 {
        let back = written.unsigned_abs();
        if back > count as u64 {
            return Err(out_of_range(count));
        }
        return Ok(count - back as usize);
    }
    let resolved = (written - 1) as u64;
    if resolved >= u32::MAX as u64 {
        return Err(out_of_range(count));
    }
    let resolved = resolved as usize;
    if resolved >= count {
        scan.forward.push(ForwardRef {
            line,
            kind,
            written,
            resolved,
        });
    }
    Ok(resolved)
}

/// The syntax error `message` at `line` of `path`.
fn syntax_error(path: &Path, line: usize, message: String) -> SceneError {
    SceneError::Syntax {
        path: path.to_owned(),
        line,
        message,
    }
}

fn scan_obj(path: &Path, text: &str) -> Result<ObjScan, SceneError> {
    let mut scan = ObjScan::default();
    let mut current_slot = u32::MAX;
    let mut slots: HashMap<String, u32> = HashMap::new();
    for (line, text) in logical_lines(text) {
        let Some((key, rest)) = keyword(&text) else {
            continue;
        };
        match key {
            "v" => {
                let (p, p64, weighted, extra) = scan_vertex(path, line, rest)?;
                scan.weighted += usize::from(weighted);
                scan.extra_values += usize::from(extra);
                scan.positions.push(p);
                scan.positions64.push(p64);
                scan.counts[0] += 1;
            }
            "vt" => scan.counts[1] += 1,
            "vn" => scan.counts[2] += 1,
            "f" => scan_face(&mut scan, path, line, rest, current_slot)?,
            "usemtl" => {
                if rest.is_empty() {
                    return Err(syntax_error(
                        path,
                        line,
                        "usemtl without a material name".to_owned(),
                    ));
                }
                current_slot = match slots.get(rest) {
                    Some(&s) => s,
                    None => {
                        let s = scan.used_names.len() as u32;
                        slots.insert(rest.to_owned(), s);
                        scan.used_names.push(rest.to_owned());
                        scan.used_lines.push(line);
                        s
                    }
                };
            }
            "mtllib" => scan.mtllibs.push((line, rest.to_owned())),
            "o" | "g" | "s" | "mg" | "vp" => {}
            "l" | "p" => scan.lines_points += 1,
            other => match scan.unknown.iter_mut().find(|(k, _)| k == other) {
                Some((_, n)) => *n += 1,
                None => scan.unknown.push((other.to_owned(), 1)),
            },
        }
    }
    for f in &scan.forward {
        if f.resolved >= scan.counts[f.kind] {
            return Err(SceneError::IndexOutOfRange {
                path: path.to_owned(),
                line: f.line,
                kind: KIND_NAMES[f.kind],
                index: f.written,
                count: scan.counts[f.kind],
            });
        }
    }
    Ok(scan)
}

/// One `v` statement: the position in `f32` and as written (`f64`), and
/// whether it gives a weight `w` other than 1 and whether it has values
/// beyond `x y z w` or `x y z r g b`. The weight is checked and ignored: it
/// belongs to rational curves and surfaces, polygons have no use for it,
/// and the reference renderer (`ref_render.py`) reads `x y z` alone, so a
/// scene renders as it does there. The colour of `v x y z r g b`, and any
/// other values after `x y z` (which the reference ignores too), are
/// checked to be numbers and dropped.
fn scan_vertex(
    path: &Path,
    line: usize,
    rest: &str,
) -> Result<([f32; 3], [f64; 3], bool, bool), SceneError> {
    let words: Vec<&str> = rest.split_whitespace().collect();
    if words.len() < 3 {
        return Err(syntax_error(
            path,
            line,
            format!(
                "vertex needs 3 coordinates (optionally w, or r g b), found {} values",
                words.len()
            ),
        ));
    }
    let mut p = [0.0f32; 3];
    let mut p64 = [0.0f64; 3];
    for k in 0..3 {
        p[k] = parse_f32(path, line, "vertex coordinate", words[k])?;
        p64[k] = words[k].parse().unwrap_or(p[k] as f64);
    }
    let mut weighted = false;
    match words.len() {
        3 => {}
        4 => weighted = parse_f32(path, line, "vertex weight", words[3])? != 1.0,
        6 => {
            for w in &words[3..] {
                parse_f32(path, line, "vertex colour", w)?;
            }
        }
        _ => {
            for w in &words[3..] {
                parse_f32(path, line, "vertex value", w)?;
            }
        }
    }
    Ok((p, p64, weighted, !matches!(words.len(), 3 | 4 | 6)))
}

/// One `f` statement: resolves its indices (position, and texture and
/// normal ones for the range check) and records the face with `slot`.
fn scan_face(
    scan: &mut ObjScan,
    path: &Path,
    line: usize,
    rest: &str,
    slot: u32,
) -> Result<(), SceneError> {
    let first = scan.face_vertices.len();
    let mut n = 0usize;
    for word in rest.split_whitespace() {
        let mut parts = word.split('/');
        let v = parts.next().unwrap_or("");
        if v.is_empty() {
            return Err(syntax_error(
                path,
                line,
                format!("face vertex `{word}` has no position index"),
            ));
        }
        let vi = resolve_index(scan, path, line, 0, v)?;
        for kind in 1..3 {
            match parts.next() {
                Some("") | None => {}
                Some(t) => {
                    resolve_index(scan, path, line, kind, t)?;
                }
            }
        }
        if parts.next().is_some() {
            return Err(syntax_error(
                path,
                line,
                format!("face vertex `{word}` has more than 3 indices"),
            ));
        }
        scan.face_vertices.push(vi as u32);
        n += 1;
    }
    if n < 3 {
        return Err(SceneError::FaceTooSmall {
            path: path.to_owned(),
            line,
            vertices: n,
        });
    }
    scan.faces.push((first, n, line, slot));
    Ok(())
}

/// True if the triangle, with its coordinates as written in the file (read
/// as `f64`), is collinear up to the rounding error of that reading: its
/// cross product is no larger than a forward error bound covering the
/// representation error of the coordinates (at most `u * max|x|` each, twice
/// that after a `w` division) and the rounding of the edge differences and
/// the cross product itself, with `u = 2^-53`. Points that are exactly
/// collinear in the decimal text land here even where rounding to `f32`
/// leaves a sliver of nonzero area.
fn collinear_as_written(p: [[f64; 3]; 3]) -> bool {
    let [a, b, c] = p.map(glam::DVec3::from);
    let e1 = b - a;
    let e2 = c - a;
    let cross = e1.cross(e2).length();
    let m = a.abs().max(b.abs()).max(c.abs()).max_element();
    let u = f64::EPSILON / 2.0;
    let bound = 16.0 * u * m * (e1.length() + e2.length()) + 4.0 * u * e1.length() * e2.length();
    cross.is_nan() || cross <= bound
}

/// One MTL file as handed to tobj.
struct MtlFile {
    path: PathBuf,
    materials: Vec<MtlMaterial>,
}

/// Finds, reads and parses the MTL files named by `mtllib` statements.
fn load_mtllibs(
    obj_path: &Path,
    scan: &ObjScan,
    report: &mut LoadReport,
) -> Result<Vec<MtlFile>, SceneError> {
    let dir = obj_path.parent().unwrap_or_else(|| Path::new(""));
    let mut files: Vec<MtlFile> = Vec::new();
    for (line, rest) in &scan.mtllibs {
        if rest.is_empty() {
            report.warnings.push(format!(
                "{}:{line}: mtllib without a file name ignored",
                obj_path.display()
            ));
            continue;
        }
        // A file name may contain spaces: try the whole rest first, then
        // each word (the statement may list several files).
        let whole = dir.join(rest);
        let candidates: Vec<PathBuf> = if whole.exists() || !rest.contains(char::is_whitespace) {
            vec![whole]
        } else {
            rest.split_whitespace().map(|w| dir.join(w)).collect()
        };
        for p in candidates {
            if files.iter().any(|f| f.path == p) {
                continue;
            }
            if !p.exists() {
                report.warnings.push(format!(
                    "{}:{line}: MTL file {} not found; its materials fall back to the default grey (Kd 0.8)",
                    obj_path.display(),
                    p.display()
                ));
                continue;
            }
            let text = read_text(&p)?;
            report.files.push(p.clone());
            let materials = scan_mtl(&p, &text, &mut report.warnings)?;
            files.push(MtlFile { path: p, materials });
        }
    }
    Ok(files)
}

/// Writes an `f32` so that parsing it gives back the same value.
fn push_f32(out: &mut String, x: f32) {
    let _ = write!(out, " {x}");
}

/// The normalised OBJ text handed to tobj: mtllib by index, all positions,
/// then usemtl changes and faces with absolute 1-based position indices.
fn normalised_obj(scan: &ObjScan, mtl_count: usize) -> String {
    let mut out = String::with_capacity(scan.positions.len() * 32 + scan.face_vertices.len() * 8);
    for i in 0..mtl_count {
        let _ = writeln!(out, "mtllib {i}");
    }
    for p in &scan.positions {
        out.push('v');
        for &c in p {
            push_f32(&mut out, c);
        }
        out.push('\n');
    }
    let mut slot = u32::MAX;
    for &(first, n, _, s) in &scan.faces {
        if s != slot {
            slot = s;
            if let Some(name) = scan.used_names.get(s as usize) {
                let _ = writeln!(out, "usemtl {name}");
            }
        }
        out.push('f');
        for &v in &scan.face_vertices[first..first + n] {
            let _ = write!(out, " {}", v as u64 + 1);
        }
        out.push('\n');
    }
    out
}

/// The normalised MTL text handed to tobj.
fn normalised_mtl(materials: &[MtlMaterial]) -> String {
    let mut out = String::new();
    for m in materials {
        let _ = writeln!(out, "newmtl {}", m.name);
        for (key, v) in [("Kd", m.kd), ("Ke", m.ke)] {
            out.push_str(key);
            for c in v {
                push_f32(&mut out, c);
            }
            out.push('\n');
        }
    }
    out
}

/// Reads a colour from a tobj material: the typed field, or else the
/// `unknown_param` entry (older tobj versions keep `Ke` there).
fn tobj_color(field: Option<[f32; 3]>, m: &tobj::Material, key: &str) -> Option<[f32; 3]> {
    field.or_else(|| {
        let text = m.unknown_param.get(key)?;
        let v: Vec<f32> = text
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        match v.len() {
            1 => Some([v[0]; 3]),
            3 => Some([v[0], v[1], v[2]]),
            _ => None,
        }
    })
}

/// Loads an OBJ file and the MTL files it names.
///
/// Faces are fan-triangulated `(v0, vi, vi+1)`; degenerate triangles (zero
/// area in `f32`, or collinear as written in the file up to the rounding of
/// reading it) are dropped and counted. Fails on anything malformed (see [`SceneError`]),
/// on a scene without faces, and on one whose triangles are all degenerate.
/// A scene without emitters is not an error.
pub fn load_obj(path: &Path) -> Result<(Scene, LoadReport), SceneError> {
    let text = read_text(path)?;
    let mut report = LoadReport {
        files: vec![path.to_owned()],
        ..Default::default()
    };
    let scan = scan_obj(path, &text)?;
    drop(text);
    if scan.faces.is_empty() {
        return Err(SceneError::Empty {
            path: path.to_owned(),
            message: format!("no faces ({} vertices)", scan.positions.len()),
        });
    }
    warn_ignored_statements(path, &scan, &mut report);
    let mtls = load_mtllibs(path, &scan, &mut report)?;
    let (models, tobj_materials) = run_tobj(path, &scan, &mtls)?;
    let mut scene = scene_with_materials(&tobj_materials);
    warn_material_names(path, &scan, &mtls, &mut report);
    add_triangles(path, &scan, &models, &mut scene, &mut report)?;
    finish_scene(path, &scan, scene, report)
}

/// Warns about the statements the pre-scan skipped: lines and points, and
/// unsupported keywords.
fn warn_ignored_statements(path: &Path, scan: &ObjScan, report: &mut LoadReport) {
    if scan.weighted > 0 {
        report.warnings.push(format!(
            "{}: {} vertex weight(s) `w` other than 1 ignored (polygons have no use for them; \
             the reference renderer reads x y z alone)",
            path.display(),
            scan.weighted
        ));
    }
    if scan.extra_values > 0 {
        report.warnings.push(format!(
            "{}: {} vertex line(s) with values beyond `x y z w` or `x y z r g b`; \
             x y z read, the rest ignored (as the reference renderer does)",
            path.display(),
            scan.extra_values
        ));
    }
    if scan.lines_points > 0 {
        report.warnings.push(format!(
            "{}: {} line/point element(s) (`l`, `p`) ignored",
            path.display(),
            scan.lines_points
        ));
    }
    for (k, n) in &scan.unknown {
        report.warnings.push(format!(
            "{}: {n} `{k}` statement(s) ignored (not supported)",
            path.display()
        ));
    }
}

/// A failure of tobj, or a disagreement between tobj and the pre-scan.
fn tobj_error(path: &Path, message: String) -> SceneError {
    SceneError::Tobj {
        path: path.to_owned(),
        message,
    }
}

/// Hands the normalised OBJ and MTL texts to tobj: its models and the MTL
/// files' materials in order.
fn run_tobj(
    path: &Path,
    scan: &ObjScan,
    mtls: &[MtlFile],
) -> Result<(Vec<tobj::Model>, Vec<tobj::Material>), SceneError> {
    let obj_text = normalised_obj(scan, mtls.len());
    let mtl_texts: Vec<String> = mtls.iter().map(|f| normalised_mtl(&f.materials)).collect();
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let (models, tobj_materials) =
        tobj::load_obj_buf(&mut obj_text.as_bytes(), &options, |p: &Path| {
            let text = p
                .to_str()
                .and_then(|s| s.parse::<usize>().ok())
                .and_then(|i| mtl_texts.get(i))
                .ok_or(tobj::LoadError::OpenFileFailed)?;
            tobj::load_mtl_buf(&mut text.as_bytes())
        })
        .map_err(|e| tobj_error(path, e.to_string()))?;
    // Without any MTL tobj reports an empty material list as an error.
    let tobj_materials = if mtls.iter().all(|f| f.materials.is_empty()) {
        Vec::new()
    } else {
        tobj_materials.map_err(|e| tobj_error(path, format!("materials: {e}")))?
    };
    Ok((models, tobj_materials))
}

/// An empty scene with tobj's materials (the MTL files' materials in
/// order); the default grey is added later if any face needs it.
fn scene_with_materials(tobj_materials: &[tobj::Material]) -> Scene {
    let mut scene = Scene::default();
    for m in tobj_materials {
        scene.materials.push(Material {
            kd: tobj_color(m.diffuse, m, "Kd").unwrap_or(DEFAULT_KD),
            ke: tobj_color(m.emissive, m, "Ke").unwrap_or([0.0; 3]),
        });
        scene.material_names.push(m.name.clone());
    }
    scene
}

/// Warns about materials defined twice and `usemtl` names no MTL defines.
fn warn_material_names(path: &Path, scan: &ObjScan, mtls: &[MtlFile], report: &mut LoadReport) {
    let mut known: HashMap<&str, usize> = HashMap::new();
    for (i, (file, m)) in mtls
        .iter()
        .flat_map(|f| f.materials.iter().map(move |m| (&f.path, m)))
        .enumerate()
    {
        if known.insert(m.name.as_str(), i).is_some() {
            report.warnings.push(format!(
                "{}: material `{}` is defined again; the last definition is used",
                file.display(),
                m.name
            ));
        }
    }
    for (name, line) in scan.used_names.iter().zip(&scan.used_lines) {
        if !known.contains_key(name.as_str()) {
            report.warnings.push(format!(
                "{}:{line}: usemtl `{name}` names no loaded material; the default grey (Kd 0.8) is used",
                path.display()
            ));
        }
    }
}

/// Adds tobj's triangles to `scene`, checked against the pre-scan's fan
/// triangulation; degenerate ones are counted in `report` instead.
fn add_triangles(
    path: &Path,
    scan: &ObjScan,
    models: &[tobj::Model],
    scene: &mut Scene,
    report: &mut LoadReport,
) -> Result<(), SceneError> {
    let mut default_index: Option<u32> = None;
    let mut expected = scan.faces.iter().flat_map(|&(first, n, line, _)| {
        let fv = &scan.face_vertices[first..first + n];
        (1..n - 1).map(move |i| (line, [fv[0], fv[i], fv[i + 1]]))
    });
    for model in models {
        let mesh = &model.mesh;
        if mesh.indices.len() % 3 != 0 {
            return Err(tobj_error(
                path,
                format!(
                    "mesh `{}` has {} indices, not a multiple of 3",
                    model.name,
                    mesh.indices.len()
                ),
            ));
        }
        let material = match mesh.material_id {
            Some(id) if id < scene.materials.len() => id as u32,
            _ => *default_index.get_or_insert_with(|| {
                scene.materials.push(DEFAULT_MATERIAL);
                scene.material_names.push(DEFAULT_MATERIAL_NAME.to_owned());
                (scene.materials.len() - 1) as u32
            }),
        };
        for idx in mesh.indices.chunks_exact(3) {
            let (line, want) = expected.next().ok_or_else(|| {
                tobj_error(path, "more triangles than the file's faces give".to_owned())
            })?;
            let t = checked_triangle(path, scan, mesh, idx, line, want)?;
            let area = triangle_area(&t);
            if !area.is_finite() {
                return Err(SceneError::NonFinite {
                    path: path.to_owned(),
                    line,
                    what: "triangle area (coordinates too large for f32)",
                    text: format!("{:?}", t.v),
                });
            }
            let source = want.map(|i| scan.positions64[i as usize]);
            if area > 0.0 && !collinear_as_written(source) {
                scene.triangles.push(t);
                scene.tri_material.push(material);
            } else {
                report.degenerate_dropped += 1;
            }
        }
    }
    if expected.next().is_some() {
        return Err(tobj_error(
            path,
            "fewer triangles than the file's faces give".to_owned(),
        ));
    }
    Ok(())
}

/// tobj's triangle `idx` (indices into `mesh`), which must be, bit for bit,
/// the fan triangle `want` (pre-scan position indices) of the face on `line`.
fn checked_triangle(
    path: &Path,
    scan: &ObjScan,
    mesh: &tobj::Mesh,
    idx: &[u32],
    line: usize,
    want: [u32; 3],
) -> Result<Triangle, SceneError> {
    let vertex = |i: u32| -> Option<[f32; 3]> {
        let k = i as usize * 3;
        Some([
            *mesh.positions.get(k)?,
            *mesh.positions.get(k + 1)?,
            *mesh.positions.get(k + 2)?,
        ])
    };
    let mut v = [[0.0f32; 3]; 3];
    for k in 0..3 {
        v[k] = vertex(idx[k])
            .ok_or_else(|| tobj_error(path, format!("index {} out of range", idx[k])))?;
        let p = scan.positions[want[k] as usize];
        if v[k].map(f32::to_bits) != p.map(f32::to_bits) {
            return Err(tobj_error(
                path,
                format!("triangle from line {line} differs from the fan triangulation"),
            ));
        }
    }
    Ok(Triangle { v })
}

/// The last warnings and checks: faces without a material, a scene whose
/// triangles are all degenerate, the count of dropped ones.
fn finish_scene(
    path: &Path,
    scan: &ObjScan,
    scene: Scene,
    mut report: LoadReport,
) -> Result<(Scene, LoadReport), SceneError> {
    let no_usemtl = scan.faces.iter().filter(|f| f.3 == u32::MAX).count();
    if no_usemtl > 0 {
        report.warnings.push(format!(
            "{}: {no_usemtl} face(s) without a usemtl get the default grey (Kd 0.8)",
            path.display()
        ));
    }
    if scene.triangles.is_empty() {
        return Err(SceneError::Empty {
            path: path.to_owned(),
            message: format!(
                "all {} triangles are degenerate (zero area)",
                report.degenerate_dropped
            ),
        });
    }
    if report.degenerate_dropped > 0 {
        report.warnings.push(format!(
            "{}: {} degenerate (zero-area or collinear) triangle(s) dropped",
            path.display(),
            report.degenerate_dropped
        ));
    }
    report.triangles = scene.triangles.len();
    report.materials = scene.materials.len();
    Ok((scene, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logical_lines_strip_comments_cr_and_join_continuations() {
        let l = logical_lines("v 1 2 3 # c\r\nf 1 \\\n 2 3\r\n# only\n");
        assert_eq!(l[0], (1, "v 1 2 3 ".to_owned()));
        assert_eq!(l[1].0, 2);
        assert_eq!(
            l[1].1.split_whitespace().collect::<Vec<_>>(),
            ["f", "1", "2", "3"]
        );
        assert_eq!(l[2], (4, String::new()));
    }

    #[test]
    fn keyword_splits() {
        assert_eq!(keyword("  usemtl  my mat  "), Some(("usemtl", "my mat")));
        assert_eq!(keyword("f"), Some(("f", "")));
        assert_eq!(keyword("   "), None);
    }

    #[test]
    fn f32_text_round_trips() {
        for x in [
            0.1f32,
            1.0 / 3.0,
            1e-38,
            3.4e38,
            -0.0,
            552.8,
            f32::MIN_POSITIVE / 8.0,
        ] {
            let mut s = String::new();
            push_f32(&mut s, x);
            assert_eq!(s.trim().parse::<f32>().unwrap().to_bits(), x.to_bits());
        }
    }

    #[test]
    fn collinearity_as_written() {
        // Exactly collinear in decimal, not in binary.
        let p = |s: &str| -> [f64; 3] {
            let v: Vec<f64> = s.split(' ').map(|w| w.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        };
        let tri = [p("0.1 0.2 0.3"), p("0.2 0.4 0.6"), p("0.3 0.6 0.9")];
        assert!(collinear_as_written(tri));
        let tri = [p("10.1 -3.7 7.3"), p("10.4 -3.1 7.9"), p("10.7 -2.5 8.5")];
        let e1 = glam::DVec3::from(tri[1]) - glam::DVec3::from(tri[0]);
        let e2 = glam::DVec3::from(tri[2]) - glam::DVec3::from(tri[0]);
        assert!(
            e1.cross(e2).length() > 0.0,
            "the test needs a rounding sliver"
        );
        assert!(collinear_as_written(tri));
        assert!(collinear_as_written([[1.0; 3]; 3]));
        // Thin or tiny but real triangles stay.
        assert!(!collinear_as_written([
            [0.0; 3],
            [1.0, 0.0, 0.0],
            [0.5, 1e-9, 0.0]
        ]));
        assert!(!collinear_as_written([
            [1e3, 0.0, 0.0],
            [1e3 + 1e-6, 0.0, 0.0],
            [1e3, 1e-6, 0.0]
        ]));
        assert!(!collinear_as_written([
            [0.0; 3],
            [1e-30, 0.0, 0.0],
            [0.0, 1e-30, 0.0]
        ]));
    }

    #[test]
    fn colors_parse_grey_and_rgb() {
        let p = Path::new("m.mtl");
        assert_eq!(parse_color(p, 1, "m", "Kd", "0.5").unwrap(), [0.5; 3]);
        assert_eq!(
            parse_color(p, 1, "m", "Kd", "1 2 3").unwrap(),
            [1.0, 2.0, 3.0]
        );
        assert!(parse_color(p, 1, "m", "Kd", "1 2").is_err());
        assert!(parse_color(p, 1, "m", "Kd", "").is_err());
        assert!(parse_color(p, 1, "m", "Kd", "nan 0 0").is_err());
        assert!(parse_color(p, 1, "m", "Kd", "spectral x.rfl").is_err());
    }
}
