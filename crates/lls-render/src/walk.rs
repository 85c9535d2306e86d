//! Walkthroughs: camera paths through keyframes.
//!
//! A path file is JSON:
//!
//! ```json
//! {"frames": 48, "width": 320, "height": 240,
//!  "keyframes": [{"t": 0.0, "eye": [..], "target": [..], "up": [..], "fov_y_deg": 40.0}, ...]}
//! ```
//!
//! Frame `f` of `N` sits at time `t0 + (t_last - t0) * f / (N - 1)`. Eye and
//! target follow a uniform Catmull–Rom spline through the keyframes (ends
//! clamped, so the path passes through every keyframe), `up` is
//! interpolated linearly and re-normalised, and the field of view linearly.
//! `width` and `height` are optional defaults.

use lls_core::camera::{CameraDesc, CameraError};
use lls_core::spline::catmull_rom;
use serde::Deserialize;
use std::path::Path;

/// One keyframe of a path.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Keyframe {
    /// Time of the keyframe; strictly increasing along the path.
    pub t: f32,
    /// Camera position.
    pub eye: [f32; 3],
    /// Point looked at.
    pub target: [f32; 3],
    /// Up direction.
    pub up: [f32; 3],
    /// Vertical field of view in degrees.
    pub fov_y_deg: f32,
}

/// A walkthrough: a number of frames along keyframes.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraPath {
    /// Number of frames.
    pub frames: u32,
    /// Default image width.
    #[serde(default)]
    pub width: Option<u32>,
    /// Default image height.
    #[serde(default)]
    pub height: Option<u32>,
    /// The keyframes, at least one.
    pub keyframes: Vec<Keyframe>,
}

/// Why a path file was rejected.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PathError {
    /// The file could not be read.
    #[error("{file}: cannot read: {cause}")]
    Io {
        /// The path file.
        file: String,
        /// The cause (part of the message, not a chained source, so that
        /// the one-line report does not repeat it).
        cause: std::io::Error,
    },
    /// The JSON is malformed or has a wrong, missing or unknown key.
    #[error("{file}: {cause}")]
    Json {
        /// The path file.
        file: String,
        /// The cause (names the key, line and column).
        cause: serde_json::Error,
    },
    /// A value is out of range.
    #[error("{file}: {why}")]
    Invalid {
        /// The path file.
        file: String,
        /// What is wrong.
        why: String,
    },
    /// A keyframe is not a valid camera.
    #[error(transparent)]
    Camera(#[from] CameraError),
}

impl CameraPath {
    /// Parses and validates a path; `source` names it in errors.
    pub fn from_json(text: &str, source: &str) -> Result<Self, PathError> {
        let p: CameraPath = serde_json::from_str(text).map_err(|e| PathError::Json {
            file: source.to_string(),
            cause: e,
        })?;
        let bad = |why: String| PathError::Invalid {
            file: source.to_string(),
            why,
        };
        if p.frames == 0 {
            return Err(bad("frames: must be at least 1".into()));
        }
        if p.keyframes.is_empty() {
            return Err(bad("keyframes: at least one keyframe is needed".into()));
        }
        for (i, k) in p.keyframes.iter().enumerate() {
            if !k.t.is_finite() {
                return Err(bad(format!("keyframes[{i}].t: not a finite number")));
            }
            if i > 0 && !(k.t > p.keyframes[i - 1].t) {
                return Err(bad(format!(
                    "keyframes[{i}].t: times must increase strictly ({} after {})",
                    k.t,
                    p.keyframes[i - 1].t
                )));
            }
            let desc = p.key_desc(k);
            desc.validate(&format!("{source}: keyframes[{i}]"))?;
        }
        // Every interpolated frame must be a valid camera too (a spline can
        // swing the eye onto the target).
        for f in 0..p.frames {
            p.camera_at(f)
                .validate(&format!("{source}: frame {f} (interpolated)"))?;
        }
        Ok(p)
    }

    /// Reads and validates a path file.
    pub fn load(path: &Path) -> Result<Self, PathError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| PathError::Io {
            file: file.clone(),
            cause: e,
        })?;
        Self::from_json(&text, &file)
    }

    fn key_desc(&self, k: &Keyframe) -> CameraDesc {
        CameraDesc {
            eye: k.eye,
            target: k.target,
            up: k.up,
            fov_y_deg: k.fov_y_deg,
            width: self.width,
            height: self.height,
        }
    }

    /// The time of frame `f`.
    pub fn time_of(&self, f: u32) -> f32 {
        let t0 = self.keyframes[0].t;
        let t1 = self.keyframes[self.keyframes.len() - 1].t;
        if self.frames <= 1 {
            t0
        } else {
            t0 + (t1 - t0) * (f as f32 / (self.frames - 1) as f32)
        }
    }

    /// The camera of frame `f` (clamped to the last frame).
    pub fn camera_at(&self, f: u32) -> CameraDesc {
        let k = &self.keyframes;
        if k.len() == 1 {
            return self.key_desc(&k[0]);
        }
        let t = self.time_of(f.min(self.frames - 1));
        // Segment i spans keyframes i and i+1.
        let i = k
            .windows(2)
            .position(|w| t <= w[1].t)
            .unwrap_or(k.len() - 2);
        let s = ((t - k[i].t) / (k[i + 1].t - k[i].t)).clamp(0.0, 1.0);
        let p0 = &k[i.saturating_sub(1)];
        let p1 = &k[i];
        let p2 = &k[i + 1];
        let p3 = &k[(i + 2).min(k.len() - 1)];
        let cr = |a: [f32; 3], b: [f32; 3], c: [f32; 3], d: [f32; 3]| {
            let mut o = [0.0; 3];
            for j in 0..3 {
                o[j] = catmull_rom(a[j], b[j], c[j], d[j], s);
            }
            o
        };
        let lerp = |a: f32, b: f32| a + (b - a) * s;
        let mut up: [f32; 3] = std::array::from_fn(|j| lerp(p1.up[j], p2.up[j]));
        let len = (up[0] * up[0] + up[1] * up[1] + up[2] * up[2]).sqrt();
        if len > 0.0 {
            up = up.map(|x| x / len);
        }
        CameraDesc {
            eye: cr(p0.eye, p1.eye, p2.eye, p3.eye),
            target: cr(p0.target, p1.target, p2.target, p3.target),
            up,
            fov_y_deg: lerp(p1.fov_y_deg, p2.fov_y_deg),
            width: self.width,
            height: self.height,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PATH: &str = r#"{"frames": 5, "keyframes": [
        {"t": 0, "eye": [0,0,0], "target": [0,0,1], "up": [0,1,0], "fov_y_deg": 40},
        {"t": 1, "eye": [1,0,0], "target": [1,0,1], "up": [0,1,0], "fov_y_deg": 60},
        {"t": 2, "eye": [2,1,0], "target": [2,0,1], "up": [0,1,0], "fov_y_deg": 40}]}"#;

    #[test]
    fn passes_through_keyframes() {
        let p = CameraPath::from_json(PATH, "p.json").unwrap();
        assert_eq!(p.camera_at(0).eye, [0.0, 0.0, 0.0]);
        assert_eq!(p.camera_at(2).eye, [1.0, 0.0, 0.0]);
        assert_eq!(p.camera_at(2).fov_y_deg, 60.0);
        assert_eq!(p.camera_at(4).eye, [2.0, 1.0, 0.0]);
        let mid = p.camera_at(1);
        assert!(mid.eye[0] > 0.3 && mid.eye[0] < 0.7, "{:?}", mid.eye);
        assert_eq!(mid.fov_y_deg, 50.0);
    }

    #[test]
    fn errors_name_the_problem() {
        let e = CameraPath::from_json(r#"{"frames": 0, "keyframes": []}"#, "p.json").unwrap_err();
        assert!(e.to_string().contains("frames"), "{e}");
        let e = CameraPath::from_json(r#"{"frames": 2}"#, "p.json").unwrap_err();
        assert!(e.to_string().contains("keyframes"), "{e}");
        let e = CameraPath::from_json(r#"{"frames": 2, "keyframes": [], "fps": 3}"#, "p.json")
            .unwrap_err();
        assert!(e.to_string().contains("fps"), "{e}");
        let twice = PATH.replace("\"t\": 1", "\"t\": 0");
        let e = CameraPath::from_json(&twice, "p.json").unwrap_err();
        assert!(e.to_string().contains("keyframes[1].t"), "{e}");
        let bad_up = PATH.replace(
            "\"up\": [0,1,0], \"fov_y_deg\": 60",
            "\"up\": [0,0,0], \"fov_y_deg\": 60",
        );
        assert!(CameraPath::from_json(&bad_up, "p.json").is_err());
    }
}
