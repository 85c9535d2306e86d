//! Camera (`camera.json`) and walkthrough (`path.json`) files.
//!
//! The formats are the renderer's: a camera is
//! `{"eye":[x,y,z],"target":[x,y,z],"up":[0,1,0],"fov_y_deg":f,"width":w,"height":h}`
//! and a path is `{"frames":n,"width":w,"height":h,"keyframes":[{"t":..,"eye":..,
//! "target":..,"up":..,"fov_y_deg":..},..]}`, interpolated by a uniform
//! Catmull-Rom spline per segment (ends clamped), which `Path::eye_at`
//! reproduces so that generators can check every point a walk passes.

use std::fmt::Write as _;

// The renderer's spline, evaluated in `f64` here.
use lls_core::spline::catmull_rom;

/// A camera view in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    /// Eye position.
    pub eye: [f64; 3],
    /// Point looked at.
    pub target: [f64; 3],
    /// Vertical field of view in degrees.
    pub fov_y_deg: f64,
}

/// A walkthrough through keyframes at times `0, 1, 2, ...`.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    /// Number of frames rendered along the path.
    pub frames: u32,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The keyframes.
    pub keys: Vec<View>,
}

fn v3(v: [f64; 3]) -> String {
    format!("[{:.3}, {:.3}, {:.3}]", v[0], v[1], v[2])
}

/// The `camera.json` text of `view` at `width x height`.
pub fn camera_json(view: &View, width: u32, height: u32) -> String {
    format!(
        "{{\"eye\": {}, \"target\": {}, \"up\": [0, 1, 0], \"fov_y_deg\": {:.1}, \"width\": {width}, \"height\": {height}}}\n",
        v3(view.eye),
        v3(view.target),
        view.fov_y_deg
    )
}

impl Path {
    /// The `path.json` text.
    pub fn json(&self) -> String {
        let mut s = format!(
            "{{\"frames\": {}, \"width\": {}, \"height\": {}, \"keyframes\": [\n",
            self.frames, self.width, self.height
        );
        for (i, k) in self.keys.iter().enumerate() {
            let sep = if i + 1 < self.keys.len() { "," } else { "" };
            let _ = writeln!(
                s,
                "  {{\"t\": {:.1}, \"eye\": {}, \"target\": {}, \"up\": [0, 1, 0], \"fov_y_deg\": {:.1}}}{sep}",
                i as f64,
                v3(k.eye),
                v3(k.target),
                k.fov_y_deg
            );
        }
        s.push_str("]}\n");
        s
    }

    /// Eye and target at path time `t` in `[0, keys - 1]`.
    pub fn at(&self, t: f64) -> ([f64; 3], [f64; 3]) {
        let k = &self.keys;
        if k.len() < 2 {
            return k
                .first()
                .map_or(([0.0; 3], [0.0; 3]), |v| (v.eye, v.target));
        }
        let t = t.clamp(0.0, (k.len() - 1) as f64);
        let i = (t.floor() as usize).min(k.len() - 2);
        let s = t - i as f64;
        let p = [
            &k[i.saturating_sub(1)],
            &k[i],
            &k[i + 1],
            &k[(i + 2).min(k.len() - 1)],
        ];
        let eye = std::array::from_fn(|j| {
            catmull_rom(p[0].eye[j], p[1].eye[j], p[2].eye[j], p[3].eye[j], s)
        });
        let target = std::array::from_fn(|j| {
            catmull_rom(
                p[0].target[j],
                p[1].target[j],
                p[2].target[j],
                p[3].target[j],
                s,
            )
        });
        (eye, target)
    }

    /// Eye positions at `n + 1` evenly spaced times over the whole path.
    pub fn samples(&self, n: usize) -> Vec<([f64; 3], [f64; 3])> {
        let last = self.keys.len().saturating_sub(1) as f64;
        (0..=n)
            .map(|i| self.at(last * i as f64 / n.max(1) as f64))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spline_passes_through_keyframes_and_json_has_the_keys() {
        let key = |x: f64| View {
            eye: [x, 1.6, 0.0],
            target: [x + 1.0, 1.6, 0.0],
            fov_y_deg: 60.0,
        };
        let p = Path {
            frames: 24,
            width: 320,
            height: 240,
            keys: vec![key(0.0), key(2.0), key(3.0)],
        };
        assert_eq!(p.at(1.0).0, [2.0, 1.6, 0.0]);
        let t = p.at(2.0).1;
        assert!(
            (0..3).all(|i| (t[i] - [4.0, 1.6, 0.0][i]).abs() < 1e-12),
            "{t:?}"
        );
        let mid = p.at(0.5).0[0];
        assert!(mid > 0.5 && mid < 1.5, "{mid}");
        let j = p.json();
        for k in [
            "\"frames\": 24",
            "\"keyframes\"",
            "\"t\": 2.0",
            "\"fov_y_deg\": 60.0",
        ] {
            assert!(j.contains(k), "{j}");
        }
        let c = camera_json(&key(1.0), 320, 240);
        assert_eq!(
            c,
            "{\"eye\": [1.000, 1.600, 0.000], \"target\": [2.000, 1.600, 0.000], \"up\": [0, 1, 0], \"fov_y_deg\": 60.0, \"width\": 320, \"height\": 240}\n"
        );
    }
}
