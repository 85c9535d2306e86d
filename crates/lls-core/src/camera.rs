//! The camera file format and pinhole primary rays.
//!
//! Conventions (identical to the Mitsuba reference renderer, see
//! `shared/reference/mitsuba/README.md`): right-handed world; the camera sits
//! at `eye` and looks at `target`; image right is
//! `normalize(forward x up)`, and `up` is orthogonalised against the view
//! direction; `fov_y_deg` is the full vertical field of view over the image
//! height; row 0 is the top row; a pixel is the plain mean of samples spread
//! uniformly over its square.
//!
//! The file is the reference renderer's camera JSON (`ref_render.py
//! --camera-json`), read the same way: `up` may be left out (then `[0, 1,
//! 0]`), `fov` stands for `fov_y_deg`, and an image size the file and the
//! command line leave out is 256 ([`DEFAULT_IMAGE_SIDE`]). Unlike there, a
//! key outside these is an error (a misspelt `up` would otherwise be
//! replaced by the default without a word), and so are `fov` and
//! `fov_y_deg` with different values.

use std::path::Path;

use glam::{DVec3, Vec3};
use serde::{Deserialize, Serialize};

/// The largest accepted image width or height.
pub const MAX_IMAGE_SIDE: u32 = 65536;

/// Image width and height where neither the camera file nor the command
/// line gives one: the reference renderer's.
pub const DEFAULT_IMAGE_SIDE: u32 = 256;

/// The up direction where the camera file gives none: the reference
/// renderer's.
pub const DEFAULT_UP: [f32; 3] = [0.0, 1.0, 0.0];

/// Largest image, in pixels (2^28, a 16384 x 16384 frame: 3 GiB of f32 RGB).
pub const MAX_IMAGE_PIXELS: u64 = 1 << 28;

/// A camera as stored in a JSON file:
/// `{"eye":[x,y,z],"target":[x,y,z],"up"?:[x,y,z],"fov_y_deg":f,"width"?:u32,"height"?:u32}`
/// (`fov` for `fov_y_deg` is read too; see the module documentation).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDesc {
    /// Position of the eye.
    pub eye: [f32; 3],
    /// A point the camera looks at.
    pub target: [f32; 3],
    /// The up direction (orthogonalised against the view direction).
    pub up: [f32; 3],
    /// Full vertical field of view, in degrees, in `(0, 180)`.
    pub fov_y_deg: f32,
    /// Image width in pixels, if the file gives one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    /// Image height in pixels, if the file gives one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
}

/// Why a camera could not be read or used. The message names the file (or
/// other source) and the key at fault.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The camera file could not be read.
    #[error("{file}: cannot read camera file: {message}")]
    Io {
        /// The file.
        file: String,
        /// The cause.
        message: String,
    },
    /// The text is not valid JSON.
    #[error("{file}: camera is not valid JSON: {message}")]
    Syntax {
        /// The file.
        file: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// The JSON value is not an object.
    #[error(
        "{file}: camera must be a JSON object {{\"eye\", \"target\", \"up\", \"fov_y_deg\", ...}}"
    )]
    NotObject {
        /// The file.
        file: String,
    },
    /// The object has a key the format does not know.
    #[error(
        "{file}: unknown camera key `{key}` (expected eye, target, up, fov_y_deg or fov, width, height)"
    )]
    UnknownKey {
        /// The file.
        file: String,
        /// The key.
        key: String,
    },
    /// A required key is missing.
    #[error("{file}: camera key `{key}` is missing")]
    MissingKey {
        /// The file.
        file: String,
        /// The key.
        key: String,
    },
    /// A key's value has the wrong type or shape.
    #[error("{file}: camera key `{key}`: {message}")]
    WrongType {
        /// The file.
        file: String,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A key's value is out of range or inconsistent with the others.
    #[error("{file}: camera key `{key}`: {message}")]
    Invalid {
        /// The file.
        file: String,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
}

const KEYS: [&str; 7] = ["eye", "target", "up", "fov_y_deg", "fov", "width", "height"];

fn invalid(file: &str, key: &str, message: impl Into<String>) -> CameraError {
    CameraError::Invalid {
        file: file.to_owned(),
        key: key.to_owned(),
        message: message.into(),
    }
}

fn field<T: serde::de::DeserializeOwned>(
    map: &serde_json::Map<String, serde_json::Value>,
    key: &str,
    file: &str,
) -> Result<Option<T>, CameraError> {
    match map.get(key) {
        None => Ok(None),
        Some(v) => T::deserialize(v)
            .map(Some)
            .map_err(|e| CameraError::WrongType {
                file: file.to_owned(),
                key: key.to_owned(),
                message: e.to_string(),
            }),
    }
}

fn required<T: serde::de::DeserializeOwned>(
    map: &serde_json::Map<String, serde_json::Value>,
    key: &str,
    file: &str,
) -> Result<T, CameraError> {
    field(map, key, file)?.ok_or_else(|| CameraError::MissingKey {
        file: file.to_owned(),
        key: key.to_owned(),
    })
}

fn check_side(value: Option<u32>, key: &str, file: &str) -> Result<(), CameraError> {
    match value {
        Some(0) => Err(invalid(file, key, "must be at least 1")),
        Some(v) if v > MAX_IMAGE_SIDE => Err(invalid(
            file,
            key,
            format!("{v} exceeds the limit of {MAX_IMAGE_SIDE}"),
        )),
        _ => Ok(()),
    }
}

/// The orthonormal camera frame `(forward, right, up)` in `f64`.
struct Frame {
    forward: DVec3,
    right: DVec3,
    up: DVec3,
}

impl CameraDesc {
    /// Parses and validates a camera from JSON text; `source` names the file
    /// (or other origin) in error messages.
    pub fn from_json(text: &str, source: &str) -> Result<Self, CameraError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| CameraError::Syntax {
                file: source.to_owned(),
                message: e.to_string(),
            })?;
        let serde_json::Value::Object(map) = value else {
            return Err(CameraError::NotObject {
                file: source.to_owned(),
            });
        };
        if let Some(key) = map.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(CameraError::UnknownKey {
                file: source.to_owned(),
                key: key.clone(),
            });
        }
        let fov_y_deg = match (
            field::<f32>(&map, "fov_y_deg", source)?,
            field::<f32>(&map, "fov", source)?,
        ) {
            (Some(a), Some(b)) if a != b => {
                return Err(invalid(
                    source,
                    "fov",
                    format!("{b} differs from fov_y_deg {a} (give one of them)"),
                ));
            }
            (Some(a), _) | (None, Some(a)) => a,
            (None, None) => required(&map, "fov_y_deg", source)?,
        };
        let up = field(&map, "up", source)?;
        let desc = CameraDesc {
            eye: required(&map, "eye", source)?,
            target: required(&map, "target", source)?,
            up: up.unwrap_or(DEFAULT_UP),
            fov_y_deg,
            width: field::<Option<u32>>(&map, "width", source)?.flatten(),
            height: field::<Option<u32>>(&map, "height", source)?.flatten(),
        };
        match desc.validate(source) {
            Err(CameraError::Invalid { key, .. }) if key == "up" && up.is_none() => Err(invalid(
                source,
                "up",
                format!(
                    "is missing, and the default {DEFAULT_UP:?} is parallel to the view direction"
                ),
            )),
            r => r.map(|()| desc),
        }
    }

    /// Reads, parses and validates a camera JSON file.
    pub fn load(path: &Path) -> Result<Self, CameraError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| CameraError::Io {
            file: file.clone(),
            message: e.to_string(),
        })?;
        let text = String::from_utf8(bytes).map_err(|e| CameraError::Syntax {
            file: file.clone(),
            message: format!("not UTF-8 (byte {})", e.utf8_error().valid_up_to()),
        })?;
        Self::from_json(&text, &file)
    }

    /// Checks every value: finite vectors, `eye != target`, a non-zero `up`
    /// not parallel to the view direction, `0 < fov_y_deg < 180`, and a width
    /// and height (where given) in `1..=65536`.
    pub fn validate(&self, source: &str) -> Result<(), CameraError> {
        self.frame(source).map(|_| ())
    }

    fn frame(&self, source: &str) -> Result<Frame, CameraError> {
        for (key, v) in [("eye", self.eye), ("target", self.target), ("up", self.up)] {
            if !v.iter().all(|c| c.is_finite()) {
                return Err(invalid(source, key, format!("{v:?} is not finite")));
            }
        }
        if !self.fov_y_deg.is_finite() || self.fov_y_deg <= 0.0 || self.fov_y_deg >= 180.0 {
            return Err(invalid(
                source,
                "fov_y_deg",
                format!("{} is not in (0, 180) degrees", self.fov_y_deg),
            ));
        }
        check_side(self.width, "width", source)?;
        check_side(self.height, "height", source)?;
        let eye = Vec3::from(self.eye).as_dvec3();
        let target = Vec3::from(self.target).as_dvec3();
        let up = Vec3::from(self.up).as_dvec3();
        let view = target - eye;
        let view_len = view.length();
        if view_len.is_nan() || view_len <= 0.0 {
            return Err(invalid(source, "target", "equals eye: no view direction"));
        }
        let up_len = up.length();
        if up_len.is_nan() || up_len <= 0.0 {
            return Err(invalid(source, "up", "is the zero vector"));
        }
        let forward = view / view_len;
        let cross = forward.cross(up / up_len);
        let sin = cross.length();
        // Input validation, not geometry: an up vector within ~0.0006 degrees
        // of the view direction leaves the roll undefined in practice.
        if sin.is_nan() || sin <= 1e-5 {
            return Err(invalid(
                source,
                "up",
                format!("{:?} is parallel to the view direction", self.up),
            ));
        }
        let right = cross / sin;
        let up = right.cross(forward);
        Ok(Frame { forward, right, up })
    }
}

/// A pinhole camera ready to generate primary rays.
#[derive(Clone, Debug)]
pub struct Camera {
    eye: DVec3,
    forward: DVec3,
    right: DVec3,
    up: DVec3,
    /// `tan(fov_y / 2)`.
    tan_half_y: f64,
    /// `width / height`.
    aspect: f64,
    width: u32,
    height: u32,
}

impl Camera {
    /// Builds the camera for a `width x height` image (the caller decides
    /// whether the file's own width and height apply).
    pub fn new(desc: &CameraDesc, width: u32, height: u32) -> Result<Camera, CameraError> {
        let frame = desc.frame("camera")?;
        check_side(Some(width), "width", "camera")?;
        check_side(Some(height), "height", "camera")?;
        let pixels = u64::from(width) * u64::from(height);
        if pixels > MAX_IMAGE_PIXELS {
            return Err(invalid(
                "camera",
                "width",
                format!(
                    "{width} x {height} = {pixels} pixels exceeds the limit of {MAX_IMAGE_PIXELS}"
                ),
            ));
        }
        let half = (desc.fov_y_deg as f64).to_radians() * 0.5;
        Ok(Camera {
            eye: Vec3::from(desc.eye).as_dvec3(),
            forward: frame.forward,
            right: frame.right,
            up: frame.up,
            tan_half_y: half.tan(),
            aspect: width as f64 / height as f64,
            width,
            height,
        })
    }

    /// The primary ray through image position `(px + u, py + v)` (pixel
    /// units, `x` to the right, `y` down from the top row), `u, v` in
    /// `[0, 1)`: `(origin, unit direction)`.
    pub fn ray(&self, px: u32, py: u32, u: f32, v: f32) -> (Vec3, Vec3) {
        let sx = (px as f64 + u as f64) / self.width as f64;
        let sy = (py as f64 + v as f64) / self.height as f64;
        let x = (2.0 * sx - 1.0) * self.tan_half_y * self.aspect;
        let y = (1.0 - 2.0 * sy) * self.tan_half_y;
        let d = (self.forward + x * self.right + y * self.up).normalize();
        let d = d.as_vec3();
        // Non-finite input (u or v NaN) must not yield a NaN direction.
        let d = if d.is_finite() {
            d
        } else {
            self.forward.as_vec3()
        };
        (self.eye.as_vec3(), d)
    }

    /// Projects a world point to continuous image coordinates `(x, y)` in
    /// pixels (`x` right, `y` down, `(0, 0)` the top-left corner of the
    /// image), or `None` if the point is not in front of the camera.
    pub fn project(&self, p: Vec3) -> Option<(f64, f64)> {
        let d = p.as_dvec3() - self.eye;
        let z = d.dot(self.forward);
        if z.is_nan() || z <= 0.0 {
            return None;
        }
        let x = d.dot(self.right) / (z * self.tan_half_y * self.aspect);
        let y = d.dot(self.up) / (z * self.tan_half_y);
        Some((
            (x + 1.0) * 0.5 * self.width as f64,
            (1.0 - y) * 0.5 * self.height as f64,
        ))
    }

    /// The eye position.
    pub fn eye(&self) -> Vec3 {
        self.eye.as_vec3()
    }

    /// The unit view direction.
    pub fn forward(&self) -> Vec3 {
        self.forward.as_vec3()
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":60}"#;

    fn err(text: &str) -> CameraError {
        match CameraDesc::from_json(text, "cam.json") {
            Ok(d) => panic!("accepted {text}: {d:?}"),
            Err(e) => e,
        }
    }

    fn assert_names(e: &CameraError, key: &str) {
        let msg = e.to_string();
        assert!(msg.starts_with("cam.json: "), "{msg}");
        assert!(
            msg.contains(&format!("`{key}`")),
            "{msg} does not name {key}"
        );
        assert!(!msg.contains('\n'), "{msg}");
    }

    /// What the reference renderer reads (`ref_render.py`'s `load_camera`):
    /// `up` defaults to `[0, 1, 0]`, `fov` stands for `fov_y_deg`.
    #[test]
    fn reads_the_reference_renderers_dialect() {
        let full = CameraDesc::from_json(
            r#"{"eye":[1,2,3],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":38}"#,
            "a",
        )
        .unwrap();
        for text in [
            r#"{"eye":[1,2,3],"target":[0,0,1],"fov_y_deg":38}"#,
            r#"{"eye":[1,2,3],"target":[0,0,1],"fov":38}"#,
            r#"{"eye":[1,2,3],"target":[0,0,1],"up":[0,1,0],"fov":38,"fov_y_deg":38}"#,
        ] {
            assert_eq!(CameraDesc::from_json(text, "b").unwrap(), full, "{text}");
        }
    }

    #[test]
    fn parses_good_and_optional_size() {
        let d = CameraDesc::from_json(GOOD, "cam.json").unwrap();
        assert_eq!(d.width, None);
        assert_eq!(d.fov_y_deg, 60.0);
        let d = CameraDesc::from_json(
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":60,"width":3,"height":2}"#,
            "x",
        )
        .unwrap();
        assert_eq!((d.width, d.height), (Some(3), Some(2)));
        // Serialising and parsing again round-trips.
        let text = serde_json::to_string(&d).unwrap();
        assert_eq!(CameraDesc::from_json(&text, "x").unwrap(), d);
    }

    #[test]
    fn json_errors_name_the_key() {
        let e = err(r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0]}"#);
        assert!(matches!(e, CameraError::MissingKey { .. }));
        assert_names(&e, "fov_y_deg");
        let e = err(r#"{"eye":[0,0,0],"target":[0,-1,0],"fov_y_deg":60}"#);
        assert!(matches!(e, CameraError::Invalid { .. }));
        assert_names(&e, "up");
        assert!(e.to_string().contains("default"), "{e}");
        let e = err(r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":"wide"}"#);
        assert!(matches!(e, CameraError::WrongType { .. }));
        assert_names(&e, "fov_y_deg");
        let e = err(r#"{"eye":[0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":60}"#);
        assert!(matches!(e, CameraError::WrongType { .. }));
        assert_names(&e, "eye");
        let e = err(r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":60,"fov":3}"#);
        assert!(matches!(e, CameraError::Invalid { .. }));
        assert_names(&e, "fov");
        let e = err(r#"{"eye":[0,0,0],"target":[0,0,1],"upp":[0,1,0],"fov_y_deg":60}"#);
        assert!(matches!(e, CameraError::UnknownKey { .. }));
        assert_names(&e, "upp");
        let e = err(r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":60,"width":-1}"#);
        assert!(matches!(e, CameraError::WrongType { .. }));
        assert_names(&e, "width");
        assert!(matches!(err("[1,2]"), CameraError::NotObject { .. }));
        assert!(matches!(err("{\"eye\":"), CameraError::Syntax { .. }));
    }

    #[test]
    fn bad_values_name_the_key() {
        let cases = [
            (
                r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,0,0],"fov_y_deg":60}"#,
                "up",
            ),
            (
                r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,0,2],"fov_y_deg":60}"#,
                "up",
            ),
            (
                r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,0,-1],"fov_y_deg":60}"#,
                "up",
            ),
            (
                r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":0}"#,
                "fov_y_deg",
            ),
            (
                r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":180}"#,
                "fov_y_deg",
            ),
            (
                r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":-5}"#,
                "fov_y_deg",
            ),
            (
                r#"{"eye":[1,2,3],"target":[1,2,3],"up":[0,1,0],"fov_y_deg":60}"#,
                "target",
            ),
            (
                r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":60,"width":0}"#,
                "width",
            ),
            (
                r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":60,"height":65537}"#,
                "height",
            ),
            (
                r#"{"eye":[0,0,1e39],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":60}"#,
                "eye",
            ),
        ];
        for (text, key) in cases {
            let e = err(text);
            assert_names(&e, key);
        }
        let mut d = CameraDesc::from_json(GOOD, "x").unwrap();
        d.eye[0] = f32::NAN;
        let e = d.validate("cam.json").unwrap_err();
        assert_names(&e, "eye");
        d.eye[0] = 0.0;
        d.fov_y_deg = f32::INFINITY;
        assert_names(&d.validate("cam.json").unwrap_err(), "fov_y_deg");
        d.fov_y_deg = 60.0;
        assert!(Camera::new(&d, 0, 10).is_err());
        assert!(Camera::new(&d, 10, 70000).is_err());
    }

    #[test]
    fn load_reports_missing_file() {
        let e = CameraDesc::load(Path::new("/nonexistent/cam.json")).unwrap_err();
        assert!(matches!(e, CameraError::Io { .. }));
        assert!(e.to_string().contains("/nonexistent/cam.json"));
    }

    #[test]
    fn center_ray_is_forward_and_unit() {
        let d = CameraDesc::from_json(GOOD, "x").unwrap();
        let c = Camera::new(&d, 4, 4).unwrap();
        let (o, dir) = c.ray(2, 2, 0.0, 0.0);
        assert_eq!(o, Vec3::ZERO);
        assert!((dir - Vec3::Z).length() < 1e-6);
        let (_, corner) = c.ray(0, 0, 0.0, 0.0);
        assert!((corner.length() - 1.0).abs() < 1e-6);
        // Top-left corner: up (+y) and image-left. Right = forward x up = z x y = -x,
        // so image-left is world +x.
        assert!(corner.y > 0.0 && corner.x > 0.0, "{corner}");
        // Vertical angle of the top edge is fov/2.
        let (_, top) = c.ray(2, 0, 0.0, 0.0);
        assert!((top.y.atan2(top.z).to_degrees() - 30.0).abs() < 1e-4);
        // NaN sample offsets do not escape.
        assert!(c.ray(0, 0, f32::NAN, 0.5).1.is_finite());
    }

    #[test]
    fn ray_and_project_are_inverse() {
        let d = CameraDesc {
            eye: [1.0, 2.0, 3.0],
            target: [-4.0, 0.5, 7.0],
            up: [0.3, 1.0, 0.1],
            fov_y_deg: 45.0,
            width: None,
            height: None,
        };
        let c = Camera::new(&d, 64, 48).unwrap();
        for (px, py, u, v) in [(0, 0, 0.0, 0.0), (10, 20, 0.5, 0.25), (63, 47, 0.99, 0.99)] {
            let (o, dir) = c.ray(px, py, u, v);
            let (x, y) = c.project(o + dir * 10.0).unwrap();
            assert!((x - (px as f64 + u as f64)).abs() < 1e-3, "x {x}");
            assert!((y - (py as f64 + v as f64)).abs() < 1e-3, "y {y}");
        }
        assert!(c.project(c.eye() - c.forward()).is_none());
    }

    #[test]
    fn too_many_pixels_is_an_error_not_an_allocation() {
        let d = CameraDesc {
            eye: [0.0; 3],
            target: [0.0, 0.0, 1.0],
            up: [0.0, 1.0, 0.0],
            fov_y_deg: 40.0,
            width: None,
            height: None,
        };
        let e = Camera::new(&d, 65536, 65536).unwrap_err().to_string();
        assert!(e.contains("pixels exceeds"), "{e}");
        assert!(Camera::new(&d, 16384, 16384).is_ok());
    }
}
