//! The original scenes an edit starts from: an OBJ file read as text
//! (so the edit can copy it unchanged) and parsed just enough to check
//! placements against its triangles; and what the edits share besides:
//! those checks ([`Source::check_edit`]) and their output (`Output`,
//! [`Report`]).

use std::path::{Path, PathBuf};

use crate::geom::{V3, tri_box_overlap};
use crate::mesh::Mesh;
use crate::view::{self, View};
use crate::{GenError, write_file};

/// A parsed original scene.
#[derive(Clone, Debug)]
pub struct Source {
    /// The OBJ file.
    pub path: PathBuf,
    /// Its full text.
    pub text: String,
    /// Vertex positions (metres).
    pub positions: Vec<V3>,
    /// Fan-triangulated faces (0-based vertex indices).
    pub tris: Vec<[usize; 3]>,
    /// The `mtllib` file names, in order.
    pub mtllibs: Vec<String>,
}

fn parse_err(path: &Path, line: usize, message: String) -> GenError {
    GenError::Parse {
        path: path.to_owned(),
        line,
        message,
    }
}

/// Parses OBJ text: `v` positions, `f` faces (fan-triangulated, negative
/// indices resolved), `mtllib` names; everything else is kept as text only.
pub fn parse_obj(path: &Path, text: String) -> Result<Source, GenError> {
    let mut positions: Vec<V3> = Vec::new();
    let mut tris = Vec::new();
    let mut mtllibs = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line_no = n + 1;
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                let mut p = [0.0; 3];
                for c in &mut p {
                    let tok = it.next().ok_or_else(|| {
                        parse_err(path, line_no, "`v` needs three coordinates".into())
                    })?;
                    *c = tok
                        .parse::<f64>()
                        .ok()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| {
                            parse_err(path, line_no, format!("bad coordinate `{tok}`"))
                        })?;
                }
                positions.push(p);
            }
            Some("f") => {
                let mut idx = Vec::new();
                for tok in it {
                    let first = tok.split('/').next().unwrap_or("");
                    let i: i64 = first.parse().map_err(|_| {
                        parse_err(path, line_no, format!("bad vertex index `{tok}`"))
                    })?;
                    let n = positions.len() as i64;
                    let abs = if i < 0 { n + i } else { i - 1 };
                    if abs < 0 || abs >= n {
                        return Err(parse_err(
                            path,
                            line_no,
                            format!("vertex index {i} out of range (1..={n})"),
                        ));
                    }
                    idx.push(abs as usize);
                }
                if idx.len() < 3 {
                    return Err(parse_err(
                        path,
                        line_no,
                        "face with fewer than three vertices".into(),
                    ));
                }
                for k in 1..idx.len() - 1 {
                    tris.push([idx[0], idx[k], idx[k + 1]]);
                }
            }
            Some("mtllib") => mtllibs.extend(it.map(str::to_owned)),
            _ => {}
        }
    }
    Ok(Source {
        path: path.to_owned(),
        text,
        positions,
        tris,
        mtllibs,
    })
}

/// Reads a text file (UTF-8).
pub fn read_text(path: &Path) -> Result<String, GenError> {
    let bytes = std::fs::read(path).map_err(|e| GenError::Read {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    String::from_utf8(bytes).map_err(|e| GenError::Read {
        path: path.to_owned(),
        message: format!("not UTF-8 (byte {})", e.utf8_error().valid_up_to()),
    })
}

/// Reads and parses an OBJ file.
pub fn read_obj(path: &Path) -> Result<Source, GenError> {
    parse_obj(path, read_text(path)?)
}

impl Source {
    fn tri(&self, t: [usize; 3]) -> [V3; 3] {
        [
            self.positions[t[0]],
            self.positions[t[1]],
            self.positions[t[2]],
        ]
    }

    /// The index of a triangle touching the box (centre, half extents, in
    /// metres), if any.
    pub fn touching(&self, c: V3, h: V3) -> Option<usize> {
        self.tris.iter().position(|&t| {
            let v = self.tri(t);
            let outside = (0..3).any(|k| {
                let lo = v[0][k].min(v[1][k]).min(v[2][k]);
                let hi = v[0][k].max(v[1][k]).max(v[2][k]);
                lo > c[k] + h[k] || hi < c[k] - h[k]
            });
            !outside && tri_box_overlap(v, c, h)
        })
    }

    /// The distance along the ray `o + t d` to the nearest triangle, if any
    /// (Moller-Trumbore; for checks only).
    pub fn cast(&self, o: V3, d: V3) -> Option<f64> {
        let sub = |a: V3, b: V3| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let cross = |a: V3, b: V3| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let dot = |a: V3, b: V3| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let mut best: Option<f64> = None;
        for &t in &self.tris {
            let [a, b, c] = self.tri(t);
            let (e1, e2) = (sub(b, a), sub(c, a));
            let p = cross(d, e2);
            let det = dot(e1, p);
            if det == 0.0 {
                continue;
            }
            let s = sub(o, a);
            let u = dot(s, p) / det;
            let q = cross(s, e1);
            let v = dot(d, q) / det;
            let dist = dot(e2, q) / det;
            if (0.0..=1.0).contains(&u)
                && v >= 0.0
                && u + v <= 1.0
                && dist > 0.0
                && best.is_none_or(|b| dist < b)
            {
                best = Some(dist);
            }
        }
        best
    }

    /// Checks that an eye at `e` (metres) is inside the building with
    /// `r` metres of free space: nothing within the box of half side `r`,
    /// a floor below within 2 m, and what `enclosure` says around it.
    pub fn check_eye(
        &self,
        what: &str,
        e: V3,
        r: f64,
        enclosure: Enclosure,
    ) -> Result<(), GenError> {
        let bad = |message: String| GenError::Placement {
            what: what.to_owned(),
            message,
        };
        if let Some(k) = self.touching(e, [r; 3]) {
            return Err(bad(format!("{e:?} is within {r} m of triangle {k}")));
        }
        match self.cast(e, [0.0, -1.0, 0.0]) {
            Some(d) if d < 2.0 => {}
            other => return Err(bad(format!("{e:?}: no floor within 2 m below ({other:?})"))),
        }
        match enclosure {
            Enclosure::Roofed => {
                if self.cast(e, [0.0, 1.0, 0.0]).is_none() {
                    return Err(bad(format!("{e:?}: nothing above (outside the building?)")));
                }
            }
            Enclosure::Walled => {
                for d in [
                    [1.0, 0.0, 0.0],
                    [-1.0, 0.0, 0.0],
                    [0.0, 0.0, 1.0],
                    [0.0, 0.0, -1.0],
                ] {
                    if self.cast(e, d).is_none() {
                        return Err(bad(format!(
                            "{e:?}: no wall along {d:?} (outside the building?)"
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// Checks an edit of scene `name` against the original: no original
    /// triangle within `clearance` (mm) of a fixture box (`(min, max)` in
    /// mm), and the camera's eye and 200 points of the walkthrough inside
    /// the building with 0.25 m of free space ([`Source::check_eye`]).
    pub fn check_edit(
        &self,
        name: &str,
        fixtures: &[([i64; 3], [i64; 3])],
        clearance: i64,
        camera: &View,
        path: &view::Path,
        enclosure: Enclosure,
    ) -> Result<(), GenError> {
        let c = clearance as f64 / 1000.0;
        for (k, (min, max)) in fixtures.iter().enumerate() {
            let centre: V3 = std::array::from_fn(|i| (min[i] + max[i]) as f64 / 2000.0);
            let half: V3 = std::array::from_fn(|i| (max[i] - min[i]) as f64 / 2000.0 + c);
            if let Some(t) = self.touching(centre, half) {
                return Err(GenError::Placement {
                    what: format!("{name} fixture {k} at {centre:?} m"),
                    message: format!("original triangle {t} is within {c} m"),
                });
            }
        }
        self.check_eye(&format!("{name} camera"), camera.eye, 0.25, enclosure)?;
        for (k, (eye, _)) in path.samples(200).iter().enumerate() {
            self.check_eye(&format!("{name} path sample {k}"), *eye, 0.25, enclosure)?;
        }
        Ok(())
    }
}

/// What must surround a camera's eye besides the floor below it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Enclosure {
    /// A roof above (a closed building).
    Roofed,
    /// Walls along `+x`, `-x`, `+z` and `-z` (a court open to the sky).
    Walled,
}

/// What an edit's `generate` wrote.
#[derive(Clone, Debug)]
pub struct Report {
    /// Triangles of the original scene.
    pub original_tris: usize,
    /// Triangles added (fixtures).
    pub added_tris: usize,
    /// Emitting triangles added.
    pub emitting_tris: usize,
    /// Fixtures added.
    pub fixtures: usize,
    /// Files written, with their sizes in bytes.
    pub files: Vec<(PathBuf, usize)>,
}

/// An edit's files, each written as it is put, with their sizes.
#[derive(Default)]
pub(crate) struct Output {
    files: Vec<(PathBuf, usize)>,
}

impl Output {
    /// Writes `bytes` to `dir/name`.
    pub(crate) fn put(&mut self, dir: &Path, name: &str, bytes: &[u8]) -> Result<(), GenError> {
        write_file(dir, name, bytes)?;
        self.files.push((dir.join(name), bytes.len()));
        Ok(())
    }

    /// Writes the committed metadata into `meta`: `SOURCE.md`,
    /// `camera.json` (320x240) and `path.json`.
    pub(crate) fn put_views(
        &mut self,
        meta: &Path,
        source_md: &str,
        camera: &View,
        path: &view::Path,
    ) -> Result<(), GenError> {
        self.put(meta, "SOURCE.md", source_md.as_bytes())?;
        self.put(
            meta,
            "camera.json",
            view::camera_json(camera, 320, 240).as_bytes(),
        )?;
        self.put(meta, "path.json", path.json().as_bytes())
    }

    /// The report of an edit of `src` that added `fixtures` fixture boxes
    /// as `lights` ([`Mesh::fixtures`]: material 1 emits).
    pub(crate) fn report(self, src: &Source, lights: &Mesh, fixtures: usize) -> Report {
        Report {
            original_tris: src.tris.len(),
            added_tris: lights.tris.len(),
            emitting_tris: lights.tris.iter().filter(|(m, _)| *m == 1).count(),
            fixtures,
            files: self.files,
        }
    }
}
