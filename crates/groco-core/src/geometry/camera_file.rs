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
//! # ... OR the camera's pose in a ground-aligned REP-103 vehicle frame (x forward, y left, z up):
//! # translation_m = [1.2, 0.0, 1.65]            # camera centre; z = height above the ground
//! # rotation_xyzw = [0.0, 0.0261769, 0.0, 0.9996573]  # ROS order; rotates frame coords into the vehicle's
//! # frame = "body"                              # "body" (x fwd, y left, z up) or "optical" (x right, y down, z fwd)
//!
//! [distortion]            # optional; default none (docs/conventions.md, "Lens distortion")
//! model = "plumb_bob"     # "plumb_bob" (k1 k2 p1 p2 k3), "equidistant" (k1 k2 k3 k4) or "none"
//! coefficients = [-0.28, 0.09, 0.001, -0.0015, 0.0]
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::geometry::distortion::{Distortion, LensCamera};
use crate::geometry::mount::PoseFrame;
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
    distortion: Option<RawDistortion>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDistortion {
    model: String,
    coefficients: Option<Vec<f64>>,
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
    height_m: Option<f64>,
    pitch_deg: Option<f64>,
    roll_deg: Option<f64>,
    /// Accepted for completeness; yaw does not change the ground prior.
    yaw_deg: Option<f64>,
    ground_normal: Option<Vec<f64>>,
    translation_m: Option<Vec<f64>>,
    rotation_xyzw: Option<Vec<f64>>,
    frame: Option<String>,
}

/// The `[mount]` of a file: the pose form if any of its keys is given, else height + angles or
/// height + plane. Messages start with `[mount]`.
fn parse_mount(m: &RawMount) -> Result<CameraMount, String> {
    if m.translation_m.is_some() || m.rotation_xyzw.is_some() || m.frame.is_some() {
        return parse_pose_mount(m);
    }
    let Some(height_m) = m.height_m else {
        return Err("[mount] missing key height_m: give height_m with pitch_deg and roll_deg, height_m with \
                    ground_normal, or translation_m, rotation_xyzw and frame"
            .into());
    };
    match (&m.ground_normal, m.pitch_deg, m.roll_deg) {
        (Some(n), None, None) => {
            if n.len() != 3 {
                return Err(format!("[mount] ground_normal must have 3 components, got {}", n.len()));
            }
            Ok(CameraMount::Plane { ground_normal: [n[0], n[1], n[2]], height_m })
        }
        (None, Some(pitch_deg), Some(roll_deg)) => Ok(CameraMount::Angles { height_m, pitch_deg, roll_deg }),
        (Some(_), _, _) => Err("[mount] give either ground_normal or pitch_deg + roll_deg, not both".into()),
        (None, p, _) => {
            let missing = if p.is_none() { "pitch_deg" } else { "roll_deg" };
            Err(format!(
                "[mount] missing key {missing}: give height_m with pitch_deg and roll_deg, or height_m with ground_normal"
            ))
        }
    }
}

/// The pose form `translation_m`, `rotation_xyzw`, `frame` (all three, and none of the others).
fn parse_pose_mount(m: &RawMount) -> Result<CameraMount, String> {
    let others: Vec<&str> = [
        ("height_m", m.height_m.is_some()),
        ("pitch_deg", m.pitch_deg.is_some()),
        ("roll_deg", m.roll_deg.is_some()),
        ("yaw_deg", m.yaw_deg.is_some()),
        ("ground_normal", m.ground_normal.is_some()),
    ]
    .into_iter()
    .filter_map(|(k, given)| given.then_some(k))
    .collect();
    if !others.is_empty() {
        return Err(format!(
            "[mount] the pose form (translation_m, rotation_xyzw, frame) excludes {}: the pose gives the height \
             (translation_m[2]) and the orientation",
            others.join(", ")
        ));
    }
    let fixed = |key: &str, v: &Option<Vec<f64>>, n: usize| -> Result<Vec<f64>, String> {
        match v {
            Some(v) if v.len() == n => Ok(v.clone()),
            Some(v) => Err(format!("[mount] {key} must have {n} components, got {}", v.len())),
            None => {
                Err(format!("[mount] missing key {key} (the pose form needs translation_m, rotation_xyzw and frame)"))
            }
        }
    };
    let t = fixed("translation_m", &m.translation_m, 3)?;
    let q = fixed("rotation_xyzw", &m.rotation_xyzw, 4)?;
    let frame = match m.frame.as_deref() {
        Some("optical") => PoseFrame::Optical,
        Some("body") => PoseFrame::Body,
        Some(other) => return Err(format!("[mount] frame must be \"optical\" or \"body\", got {other:?}")),
        None => return Err(
            "[mount] missing key frame: \"optical\" (x right, y down, z forward) or \"body\" (x forward, y left, z up)"
                .into(),
        ),
    };
    Ok(CameraMount::Pose { translation_m: [t[0], t[1], t[2]], rotation_xyzw: [q[0], q[1], q[2], q[3]], frame })
}

/// The `[distortion]` table (absent: none). Messages start with `[distortion]`.
fn parse_distortion(d: Option<&RawDistortion>) -> Result<Distortion, String> {
    let Some(d) = d else { return Ok(Distortion::None) };
    match d.model.as_str() {
        "plumb_bob" | "equidistant" | "none" => {
            Distortion::from_model(&d.model, d.coefficients.as_deref().unwrap_or(&[]))
                .map_err(|e| format!("[distortion] {e}"))
        }
        other => Err(format!("[distortion] model must be \"plumb_bob\", \"equidistant\" or \"none\", got {other:?}")),
    }
}

/// A parsed and validated `camera.toml`.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFile {
    pub intrinsics: Intrinsics,
    pub mount: CameraMount,
    /// Yaw relative to the direction of travel, if given (informational).
    pub yaw_deg: Option<f64>,
    /// Lens distortion of the native images (`[distortion]`; `None` if absent).
    pub distortion: Distortion,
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
        let mount = parse_mount(&m).map_err(invalid)?;
        let distortion = parse_distortion(raw.distortion.as_ref()).map_err(invalid)?;
        LensCamera { intrinsics, distortion }.check_invertible().map_err(|e| invalid(format!("[distortion] {e}")))?;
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
        Ok(Self { intrinsics, mount, yaw_deg: m.yaw_deg, distortion })
    }

    /// Reads and parses a file (a regular file of at most [`MAX_TEXT_BYTES`]).
    pub fn read(path: &Path) -> Result<Self, CameraFileError> {
        let text = read_text_bounded(path, MAX_TEXT_BYTES, "a camera file")
            .map_err(|source| CameraFileError::Io { path: path.into(), source })?;
        Self::parse(&text, path)
    }

    /// Reads a file that must describe a pinhole camera (the images it goes with are undistorted):
    /// a `[distortion]` other than `none` is an error, never silently ignored.
    pub fn read_pinhole(path: &Path) -> Result<Self, CameraFileError> {
        let file = Self::read(path)?;
        if !file.distortion.is_none() {
            return Err(CameraFileError::Invalid {
                path: path.into(),
                message: format!(
                    "[distortion] model = {:?}: this needs undistorted images and a pinhole camera; `groco import` \
                     undistorts a recording and writes the camera.toml of its undistorted frames",
                    file.distortion.model_name()
                ),
            });
        }
        Ok(file)
    }

    /// The ground plane in camera coordinates.
    pub fn ground_plane(&self) -> GroundPlane {
        self.mount.ground_plane().expect("validated at parse time")
    }

    /// The lens as calibrated: native intrinsics and distortion.
    pub fn lens(&self) -> LensCamera {
        LensCamera { intrinsics: self.intrinsics, distortion: self.distortion }
    }

    /// The camera this file describes, as a pinhole at the native intrinsics (with distortion,
    /// that is the camera of the images only once undistorted to these intrinsics).
    pub fn camera(&self) -> Camera {
        Camera::with_plane(self.intrinsics, self.ground_plane())
    }

    /// TOML text in the `ground_normal` + `height_m` form, with height, pitch and roll as a comment,
    /// and the `[distortion]` table unless it is `None`.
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
        ) + &distortion_toml(&self.distortion)
    }
}

/// The `[distortion]` table of `d` (empty for `None`).
fn distortion_toml(d: &Distortion) -> String {
    if *d == Distortion::None {
        return String::new();
    }
    let c: Vec<String> = d.coefficients().iter().map(|c| format!("{c:?}")).collect();
    format!("\n[distortion]\nmodel = \"{}\"\ncoefficients = [{}]\n", d.model_name(), c.join(", "))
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
    fn read_pinhole_refuses_a_distorted_camera() {
        let dir = tempfile::tempdir().unwrap();
        let plain = dir.path().join("plain.toml");
        std::fs::write(&plain, GOOD).unwrap();
        assert!(CameraFile::read_pinhole(&plain).unwrap().distortion.is_none());
        let lens = dir.path().join("lens.toml");
        std::fs::write(
            &lens,
            format!("{GOOD}\n[distortion]\nmodel = \"plumb_bob\"\ncoefficients = [-0.2, 0.05, 0.0, 0.0, 0.0]\n"),
        )
        .unwrap();
        assert!(!CameraFile::read(&lens).unwrap().distortion.is_none());
        let e = CameraFile::read_pinhole(&lens).unwrap_err().to_string();
        assert!(
            e.contains("lens.toml")
                && e.contains("[distortion]")
                && e.contains("plumb_bob")
                && e.contains("groco import"),
            "{e}"
        );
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

    const INTRINSICS: &str = "[intrinsics]\nfx = 700.0\nfy = 700.0\ncx = 320.0\ncy = 96.0\nwidth = 640\nheight = 192\n";

    fn pose_file(rotation_xyzw: &str, frame: &str) -> String {
        format!("{INTRINSICS}\n[mount]\ntranslation_m = [1.2, 0.1, 1.65]\nrotation_xyzw = {rotation_xyzw}\nframe = \"{frame}\"\n")
    }

    #[test]
    fn the_pose_form_gives_the_same_plane_as_the_angles_form() {
        let p = Path::new("cam.toml");
        // 3° down: a rotation of +3° about the body y axis (left), docs/conventions.md's worked example.
        let (s, c) = (1.5f64.to_radians().sin(), 1.5f64.to_radians().cos());
        let body = CameraFile::parse(&pose_file(&format!("[0.0, {s:?}, 0.0, {c:?}]"), "body"), p).unwrap();
        assert!(matches!(body.mount, CameraMount::Pose { frame: PoseFrame::Body, .. }));
        let angles =
            CameraFile::parse(&format!("{INTRINSICS}[mount]\nheight_m = 1.65\npitch_deg = -3.0\nroll_deg = 0.0\n"), p)
                .unwrap();
        let (a, b) = (body.ground_plane(), angles.ground_plane());
        assert!((a.normal_cam - b.normal_cam).norm() < 1e-12 && (a.height_m - b.height_m).abs() < 1e-12, "{a:?} {b:?}");
        // The optical frame of the same mount: q ⊗ (−0.5, 0.5, −0.5, 0.5).
        let optical = "[-0.51291714, 0.51291714, -0.48674019, 0.48674019]";
        let o = CameraFile::parse(&pose_file(optical, "optical"), p).unwrap().ground_plane();
        assert!((o.normal_cam - b.normal_cam).norm() < 1e-7 && o.height_m == 1.65, "{o:?} {b:?}");
        // The plane form written back reads as the same plane.
        let back = CameraFile::parse(&body.to_toml_plane_form(), p).unwrap().ground_plane();
        assert!((back.normal_cam - a.normal_cam).norm() < 1e-12);
    }

    #[test]
    fn bad_pose_mounts_give_clear_errors() {
        let p = Path::new("my/cam.toml");
        let level = "[0.0, 0.0, 0.0, 1.0]";
        let e = CameraFile::parse(&pose_file(level, "camera"), p).unwrap_err().to_string();
        assert!(e.contains("my/cam.toml") && e.contains("frame") && e.contains("\"camera\""), "{e}");
        let e = CameraFile::parse(&pose_file("[0.0, 0.0, 1.0]", "body"), p).unwrap_err().to_string();
        assert!(e.contains("rotation_xyzw must have 4 components, got 3"), "{e}");
        let e = CameraFile::parse(&pose_file("[0.0, 0.0, 0.0, 1.1]", "body"), p).unwrap_err().to_string();
        assert!(e.contains("rotation_xyzw") && e.contains("norm 1.1"), "{e}");
        let e = CameraFile::parse(&pose_file(level, "body").replace("1.65]", "-1.65]"), p).unwrap_err().to_string();
        assert!(e.contains("translation_m[2]") && e.contains("-1.65"), "{e}");
        let e =
            CameraFile::parse(&pose_file(level, "body").replace("frame = \"body\"\n", ""), p).unwrap_err().to_string();
        assert!(e.contains("missing key frame"), "{e}");
        let e = CameraFile::parse(&format!("{}height_m = 1.65\npitch_deg = 0.0\n", pose_file(level, "body")), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("excludes height_m, pitch_deg"), "{e}");
        let e = CameraFile::parse(&pose_file(level, "optical"), p).unwrap_err().to_string();
        assert!(e.contains("points up"), "{e}");
        let e = CameraFile::parse(&format!("{INTRINSICS}[mount]\npitch_deg = 0.0\nroll_deg = 0.0\n"), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing key height_m"), "{e}");
    }

    #[test]
    fn the_distortion_table() {
        let p = Path::new("my/cam.toml");
        assert_eq!(CameraFile::parse(GOOD, p).unwrap().distortion, Distortion::None);
        let with = |table: &str| CameraFile::parse(&format!("{GOOD}\n[distortion]\n{table}"), p);
        let c = with("model = \"plumb_bob\"\ncoefficients = [-0.1, 0.01, 0.001, -0.002, 0.0]\n").unwrap();
        assert_eq!(c.distortion, Distortion::RadialTangential { k1: -0.1, k2: 0.01, p1: 0.001, p2: -0.002, k3: 0.0 });
        assert_eq!(c.lens().distortion, c.distortion);
        let back = CameraFile::parse(&c.to_toml_plane_form(), p).unwrap();
        assert_eq!(back.distortion, c.distortion);
        let f = with("model = \"equidistant\"\ncoefficients = [0.01, -0.002, 0.0003, 0.0]\n").unwrap();
        assert!(matches!(f.distortion, Distortion::Equidistant { .. }));
        assert_eq!(with("model = \"none\"\n").unwrap().distortion, Distortion::None);
        let e = with("model = \"fish\"\ncoefficients = []\n").unwrap_err().to_string();
        assert!(e.contains("my/cam.toml") && e.contains("[distortion] model") && e.contains("\"fish\""), "{e}");
        let e = with("model = \"equidistant\"\ncoefficients = [0.1, 0.2]\n").unwrap_err().to_string();
        assert!(e.contains("[distortion]") && e.contains("got 2"), "{e}");
        let e = with("model = \"plumb_bob\"\ncoeffs = [0.1, 0.2, 0.0, 0.0]\n").unwrap_err().to_string();
        assert!(e.contains("coeffs"), "{e}");
        // k1 = −0.5 folds back at distorted radius 0.54; the corner of this image is at 0.47·… fine,
        // but with fx = 300 it is at 1.1.
        let e = CameraFile::parse(
            &format!(
                "{}\n[distortion]\nmodel = \"plumb_bob\"\ncoefficients = [-0.5, 0.0, 0.0, 0.0, 0.0]\n",
                GOOD.replace("700.0", "300.0")
            ),
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("[distortion]") && e.contains("folds back"), "{e}");
    }
}
