//! `camera.toml`: a user's own camera, its intrinsics and how it is mounted above the ground.
//!
//! ```toml
//! [intrinsics]            # pixels, at the native image size
//! fx = 721.5377
//! fy = 721.5377
//! cx = 609.5593
//! cy = 172.854
//! width = 1242
//! height = 375
//!
//! [mount]                 # EITHER height + angles ...
//! height_m = 1.65         # camera centre above the ground, metres
//! pitch_deg = 0.0         # > 0: camera looks up
//! roll_deg = 0.0          # > 0: camera turned clockwise about its optical axis, seen from behind
//! # ... OR the ground plane in camera coordinates (x right, y down, z forward):
//! # ground_normal = [0.0, 1.0, 0.0]   # unit normal pointing down, towards the ground
//! # height_m = 1.65                    # the plane is ground_normal · X = height_m
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::geometry::{Camera, CameraMount, GroundPlane, Intrinsics};
use crate::io::read_text_bounded;
use crate::limits::MAX_TEXT_BYTES;

#[derive(Debug, thiserror::Error)]
pub enum CameraFileError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    intrinsics: RawIntrinsics,
    mount: RawMount,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawIntrinsics {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: i64,
    height: i64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMount {
    height_m: f64,
    pitch_deg: Option<f64>,
    roll_deg: Option<f64>,
    /// Accepted for completeness; yaw does not change the ground prior.
    yaw_deg: Option<f64>,
    ground_normal: Option<Vec<f64>>,
}

/// A parsed and validated `camera.toml`.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFile {
    pub intrinsics: Intrinsics,
    pub mount: CameraMount,
    /// Yaw relative to the direction of travel, if given (informational).
    pub yaw_deg: Option<f64>,
}

impl CameraFile {
    /// Parses TOML text; `path` names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, CameraFileError> {
        let raw: RawFile = toml::from_str(text)
            .map_err(|e| CameraFileError::Parse { path: path.into(), message: e.to_string().trim_end().to_string() })?;
        let invalid = |message: String| CameraFileError::Invalid { path: path.into(), message };
        let i = raw.intrinsics;
        if i.width <= 0 || i.height <= 0 {
            return Err(invalid(format!(
                "[intrinsics] width and height must be positive, got {} x {}",
                i.width, i.height
            )));
        }
        let intrinsics = Intrinsics::new(i.fx, i.fy, i.cx, i.cy, i.width as usize, i.height as usize)
            .map_err(|e| invalid(format!("[intrinsics] {e}")))?;
        let m = raw.mount;
        let mount = match (m.ground_normal, m.pitch_deg, m.roll_deg) {
            (Some(n), None, None) => {
                if n.len() != 3 {
                    return Err(invalid(format!("[mount] ground_normal must have 3 components, got {}", n.len())));
                }
                CameraMount::Plane { ground_normal: [n[0], n[1], n[2]], height_m: m.height_m }
            }
            (None, Some(pitch_deg), Some(roll_deg)) => {
                CameraMount::Angles { height_m: m.height_m, pitch_deg, roll_deg }
            }
            (Some(_), _, _) => {
                return Err(invalid("[mount] give either ground_normal or pitch_deg + roll_deg, not both".into()))
            }
            (None, p, r) => {
                let missing = if p.is_none() { "pitch_deg" } else { "roll_deg" };
                let _ = r;
                return Err(invalid(format!(
                    "[mount] missing key {missing}: give height_m with pitch_deg and roll_deg, or height_m with ground_normal"
                )));
            }
        };
        let plane = mount.ground_plane().map_err(|e| invalid(format!("[mount] {e}")))?;
        if let CameraMount::Plane { ground_normal, .. } = mount {
            let norm = (ground_normal.iter().map(|x| x * x).sum::<f64>()).sqrt();
            if (norm - 1.0).abs() > 1e-3 {
                return Err(invalid(format!("[mount] ground_normal must be a unit vector, its length is {norm}")));
            }
        }
        if plane.normal_cam.y <= 0.0 {
            return Err(invalid(format!(
                "[mount] the ground normal {:?} points up in the image (y is down): the ground would be above the camera",
                plane.normal_cam.as_slice()
            )));
        }
        Ok(Self { intrinsics, mount, yaw_deg: m.yaw_deg })
    }

    /// Reads and parses a file (a regular file of at most [`MAX_TEXT_BYTES`]).
    pub fn read(path: &Path) -> Result<Self, CameraFileError> {
        let text = read_text_bounded(path, MAX_TEXT_BYTES, "a camera file")
            .map_err(|source| CameraFileError::Io { path: path.into(), source })?;
        Self::parse(&text, path)
    }

    /// The ground plane in camera coordinates.
    pub fn ground_plane(&self) -> GroundPlane {
        self.mount.ground_plane().expect("validated at parse time")
    }

    /// The camera this file describes.
    pub fn camera(&self) -> Camera {
        Camera::with_plane(self.intrinsics, self.ground_plane())
    }

    /// TOML text in the `ground_normal` + `height_m` form, with height, pitch and roll as a comment.
    pub fn to_toml_plane_form(&self) -> String {
        let k = &self.intrinsics;
        let p = self.ground_plane();
        let (pitch, roll) = p.pitch_roll_deg();
        format!(
            "# groco camera description (conventions: docs/conventions.md)\n\
             [intrinsics]\nfx = {:?}\nfy = {:?}\ncx = {:?}\ncy = {:?}\nwidth = {}\nheight = {}\n\n\
             [mount]\n# height_m = {:.6}, pitch_deg = {:.6}, roll_deg = {:.6}{}\n\
             ground_normal = [{:?}, {:?}, {:?}]\nheight_m = {:?}\n",
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            k.width,
            k.height,
            p.height_m,
            pitch,
            roll,
            self.yaw_deg.map(|y| format!(", yaw_deg = {y:.6}")).unwrap_or_default(),
            p.normal_cam.x,
            p.normal_cam.y,
            p.normal_cam.z,
            p.height_m,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "[intrinsics]\nfx = 700.0\nfy = 700.0\ncx = 320.0\ncy = 96.0\nwidth = 640\nheight = 192\n\n[mount]\nheight_m = 2.2\npitch_deg = -3.0\nroll_deg = 1.0\n";

    #[test]
    fn parses_both_mount_forms_and_round_trips() {
        let c = CameraFile::parse(GOOD, Path::new("cam.toml")).unwrap();
        assert_eq!(c.mount, CameraMount::Angles { height_m: 2.2, pitch_deg: -3.0, roll_deg: 1.0 });
        let text = c.to_toml_plane_form();
        let back = CameraFile::parse(&text, Path::new("back.toml")).unwrap();
        assert!(matches!(back.mount, CameraMount::Plane { .. }));
        let (a, b) = (c.ground_plane(), back.ground_plane());
        assert!((a.normal_cam - b.normal_cam).norm() < 1e-12 && (a.height_m - b.height_m).abs() < 1e-12);
        assert_eq!(back.intrinsics, c.intrinsics);
        assert!(text.contains("pitch_deg = -3.000000"));
    }

    #[test]
    fn bad_files_give_clear_errors() {
        let p = Path::new("my/cam.toml");
        let e = CameraFile::parse(&GOOD.replace("fy = 700.0\n", ""), p).unwrap_err().to_string();
        assert!(e.contains("my/cam.toml") && e.contains("fy"), "{e}");
        let e = CameraFile::parse(&GOOD.replace("fx = 700.0", "fx = -700.0"), p).unwrap_err().to_string();
        assert!(e.contains("fx") && e.contains("positive"), "{e}");
        let e = CameraFile::parse(&GOOD.replace("roll_deg = 1.0\n", ""), p).unwrap_err().to_string();
        assert!(e.contains("roll_deg"), "{e}");
        let e = CameraFile::parse(&GOOD.replace("height_m", "heigth_m"), p).unwrap_err().to_string();
        assert!(e.contains("heigth_m"), "{e}");
        let e = CameraFile::parse(&GOOD.replace("height_m = 2.2", "height_m = 0.0"), p).unwrap_err().to_string();
        assert!(e.contains("height_m"), "{e}");
        let plane = "[intrinsics]\nfx=1.0\nfy=1.0\ncx=0.0\ncy=0.0\nwidth=2\nheight=2\n[mount]\nheight_m=1.0\nground_normal=[0.0,-1.0,0.0]\n";
        let e = CameraFile::parse(plane, p).unwrap_err().to_string();
        assert!(e.contains("points up"), "{e}");
        let e = CameraFile::parse(&plane.replace("[0.0,-1.0,0.0]", "[0.0,2.0,0.0]"), p).unwrap_err().to_string();
        assert!(e.contains("unit"), "{e}");
        let e = CameraFile::parse("not toml [", p).unwrap_err().to_string();
        assert!(e.contains("my/cam.toml"), "{e}");
    }
}
