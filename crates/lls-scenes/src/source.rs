//! The original scenes an edit starts from: an OBJ file read as text
//! (so the edit can copy it unchanged) and parsed just enough to check
//! placements against its triangles.

use std::path::{Path, PathBuf};

use crate::GenError;
use crate::geom::{V3, tri_box_overlap};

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
    /// a floor below within 2 m, and a roof above.
    pub fn check_eye(&self, what: &str, e: V3, r: f64) -> Result<(), GenError> {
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
        if self.cast(e, [0.0, 1.0, 0.0]).is_none() {
            return Err(bad(format!("{e:?}: nothing above (outside the building?)")));
        }
        Ok(())
    }

    /// [`Source::check_eye`] for a court open to the sky: instead of a roof
    /// above, walls all around (a horizontal ray along each of `+x`, `-x`,
    /// `+z`, `-z` meets a triangle).
    pub fn check_eye_walled(&self, what: &str, e: V3, r: f64) -> Result<(), GenError> {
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
        Ok(())
    }
}
