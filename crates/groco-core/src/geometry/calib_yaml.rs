//! The two calibration files robotics users have, read into a [`LensCamera`]: ROS `camera_info`
//! YAML (`camera_calibration`, `camera_info_manager`) and OpenCV `FileStorage` YAML (the
//! calibration samples, `cv::FileStorage << "camera_matrix" << K`). Models and coefficient order:
//! `docs/conventions.md`, "Lens distortion".
//!
//! ROS: `image_width`, `image_height`, `camera_matrix` and `distortion_coefficients` as
//! `{rows, cols, data}`, `distortion_model` one of `plumb_bob` (5 coefficients, or 4 with k3 = 0),
//! `rational_polynomial` (8, accepted only with k4 = k5 = k6 = 0) and `equidistant` (4);
//! `camera_name`, `rectification_matrix` and `projection_matrix` are not used.
//!
//! OpenCV: the first line `%YAML:1.0` (not valid YAML) is dropped; `camera_matrix` and
//! `distortion_coefficients` are `!!opencv-matrix {rows, cols, dt, data}`, keys match without
//! regard to case (the old tutorial writes `Camera_Matrix`, `image_Width`). The model follows
//! from the number of coefficients and an optional hint — `distortion_model: <name>` (ROS names,
//! or `fisheye`) or `fisheye_model` / `fisheye` (0 / 1, true / false, as the calibration sample
//! writes it): 5 → plumb_bob; 8, 12 or 14 → plumb_bob with the rational, thin-prism and tilt terms
//! all 0; 4 → needs the hint, since OpenCV's pinhole model with 4 is k1 k2 p1 p2 and its fisheye
//! model is k1 k2 k3 k4.

use std::path::{Path, PathBuf};

use yaml_rust2::parser::{Event, Parser};
use yaml_rust2::yaml::Hash;
use yaml_rust2::{Yaml, YamlLoader};

use super::distortion::{Distortion, DistortionError, LensCamera};
use super::intrinsics::Intrinsics;
use crate::io::read_text_bounded;
use crate::limits::MAX_TEXT_BYTES;

#[derive(Debug, thiserror::Error)]
pub enum CalibYamlError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a valid YAML file: {message}")]
    Syntax { path: PathBuf, message: String },
    #[error("{path}: missing key `{key}`{hint}")]
    Missing { path: PathBuf, key: String, hint: String },
    #[error("{path}: `{key}`: {message}")]
    Invalid { path: PathBuf, key: String, message: String },
}

/// Deepest nesting of mappings and sequences accepted (a calibration file needs 2).
const MAX_NESTING: usize = 16;

/// Reads a ROS `camera_info` or OpenCV `FileStorage` calibration file (a regular file of at most
/// [`MAX_TEXT_BYTES`]), telling them apart by OpenCV's `%YAML:1.0` header or `!!opencv-matrix` tags.
pub fn read_lens_calibration(path: &Path) -> Result<LensCamera, CalibYamlError> {
    let text = read_text_bounded(path, MAX_TEXT_BYTES, "a calibration file")
        .map_err(|source| CalibYamlError::Io { path: path.into(), source })?;
    if is_opencv_yaml(&text) {
        parse_opencv_yaml(&text, path)
    } else {
        parse_ros_camera_info(&text, path)
    }
}

/// True for OpenCV `FileStorage` text: a `%YAML:` first line or an `!!opencv-matrix` node.
pub fn is_opencv_yaml(text: &str) -> bool {
    let first = text.trim_start_matches('\u{feff}').lines().find(|l| !l.trim().is_empty()).unwrap_or("");
    first.trim_start().starts_with("%YAML:") || text.contains("!!opencv-matrix")
}

/// Parses ROS `camera_info` YAML; `path` names the file in errors.
pub fn parse_ros_camera_info(text: &str, path: &Path) -> Result<LensCamera, CalibYamlError> {
    let root = load_mapping(text, path)?;
    let doc = Doc { path, root: &root };
    let (width, height) = doc.image_size()?;
    let k = doc.matrix("camera_matrix", Some((3, 3)))?;
    let intrinsics = doc.intrinsics("camera_matrix", &k.data, width, height)?;
    let model = doc.string(
        "distortion_model",
        " (a ROS camera_info file names its model: plumb_bob, rational_polynomial or equidistant)",
    )?;
    let coefficients = doc.vector("distortion_coefficients")?;
    let distortion = match model.as_str() {
        "plumb_bob" | "rational_polynomial" | "equidistant" => Distortion::from_model(&model, &coefficients)
            .map_err(|e| doc.invalid("distortion_coefficients", distortion_message(&e)))?,
        other => {
            return Err(doc.invalid(
                "distortion_model",
                format!(
                    "unknown model {other:?}: groco reads plumb_bob, rational_polynomial (with k4 = k5 = k6 = 0) \
                     and equidistant"
                ),
            ))
        }
    };
    doc.lens(intrinsics, distortion)
}

/// Parses OpenCV `FileStorage` YAML (module doc: the model rule); `path` names the file in errors.
pub fn parse_opencv_yaml(text: &str, path: &Path) -> Result<LensCamera, CalibYamlError> {
    let root = load_mapping(strip_opencv_header(text), path)?;
    let doc = Doc { path, root: &root };
    let (width, height) = doc.image_size()?;
    let k = doc.matrix("camera_matrix", Some((3, 3)))?;
    let intrinsics = doc.intrinsics("camera_matrix", &k.data, width, height)?;
    let coefficients = doc.vector("distortion_coefficients")?;
    let hint = doc.model_hint()?;
    let distortion =
        opencv_distortion(&coefficients, hint).map_err(|message| doc.invalid("distortion_coefficients", message))?;
    doc.lens(intrinsics, distortion)
}

/// The model an OpenCV file asks for, if it says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ModelHint {
    Pinhole,
    Fisheye,
}

/// The distortion of OpenCV coefficients given the file's hint (module doc: the rule).
fn opencv_distortion(c: &[f64], hint: Option<ModelHint>) -> Result<Distortion, String> {
    let fisheye_count = || format!("the fisheye model takes 4 coefficients (k1 k2 k3 k4), got {}: {c:?}", c.len());
    let d = match (c.len(), hint) {
        (4, Some(ModelHint::Fisheye)) => Distortion::from_model("fisheye", c),
        (4, Some(ModelHint::Pinhole)) => Distortion::from_model("plumb_bob", c),
        (4, None) => {
            return Err(format!(
                "4 coefficients {c:?} are ambiguous: OpenCV's pinhole model reads them as k1 k2 p1 p2, its fisheye \
                 model as k1 k2 k3 k4; add `distortion_model: plumb_bob` or `distortion_model: fisheye` to the file"
            ))
        }
        (_, Some(ModelHint::Fisheye)) => return Err(fisheye_count()),
        (5, _) => Distortion::from_model("plumb_bob", c),
        (8 | 12 | 14, _) => Distortion::radial_tangential_prefix("OpenCV", c),
        (n, _) => return Err(format!("expected 4, 5, 8, 12 or 14 coefficients, got {n}: {c:?}")),
    };
    d.map_err(|e| distortion_message(&e))
}

/// A distortion error's message for a key of a calibration file.
fn distortion_message(e: &DistortionError) -> String {
    e.to_string()
}

/// Drops OpenCV's `%YAML:1.0` first line (and a leading byte-order mark).
fn strip_opencv_header(text: &str) -> &str {
    let text = text.trim_start_matches('\u{feff}');
    let first = text.lines().next().unwrap_or("");
    if first.trim_start().starts_with("%YAML") {
        &text[text.find('\n').map_or(text.len(), |i| i + 1)..]
    } else {
        text
    }
}

/// Refuses what a calibration file never needs and a loader would expand without bound:
/// aliases (`*name`) and nesting deeper than [`MAX_NESTING`].
fn check_structure(text: &str) -> Result<(), String> {
    let mut parser = Parser::new_from_str(text);
    let mut depth = 0usize;
    loop {
        let (event, mark) = parser.next_token().map_err(|e| e.to_string())?;
        match event {
            Event::StreamEnd => return Ok(()),
            Event::Alias(_) => {
                return Err(format!("aliases (*name) are not accepted in a calibration file (line {})", mark.line()))
            }
            Event::SequenceStart(..) | Event::MappingStart(..) => {
                depth += 1;
                if depth > MAX_NESTING {
                    return Err(format!("nested deeper than {MAX_NESTING} levels (line {})", mark.line()));
                }
            }
            Event::SequenceEnd | Event::MappingEnd => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
}

/// The first YAML document of `text`, which must be a mapping.
fn load_mapping(text: &str, path: &Path) -> Result<Hash, CalibYamlError> {
    let syntax = |message: String| CalibYamlError::Syntax { path: path.into(), message };
    check_structure(text).map_err(syntax)?;
    let docs = YamlLoader::load_from_str(text).map_err(|e| syntax(e.to_string()))?;
    match docs.into_iter().next() {
        Some(Yaml::Hash(h)) => Ok(h),
        Some(other) => Err(syntax(format!("the top level is {}, not a mapping of keys", show(&other)))),
        None => Err(syntax("the file holds no YAML document".into())),
    }
}

/// A short description of a YAML value for messages.
fn show(y: &Yaml) -> String {
    match y {
        Yaml::Real(s) => s.clone(),
        Yaml::Integer(i) => i.to_string(),
        Yaml::String(s) => format!("{s:?}"),
        Yaml::Boolean(b) => b.to_string(),
        Yaml::Array(a) => format!("a list of {}", a.len()),
        Yaml::Hash(_) => "a mapping".into(),
        Yaml::Null => "nothing (null)".into(),
        Yaml::Alias(_) | Yaml::BadValue => "an unreadable value".into(),
    }
}

/// A finite number (integer or real) or an error message naming the value.
fn number(y: &Yaml) -> Result<f64, String> {
    let v = match y {
        Yaml::Integer(i) => *i as f64,
        Yaml::Real(_) => y.as_f64().ok_or_else(|| format!("expected a number, got {}", show(y)))?,
        _ => return Err(format!("expected a number, got {}", show(y))),
    };
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("expected a finite number, got {}", show(y)))
    }
}

/// A `{rows, cols, data}` matrix, data row-major.
struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

/// The top-level mapping of one file, with errors that name it.
struct Doc<'a> {
    path: &'a Path,
    root: &'a Hash,
}

impl Doc<'_> {
    fn invalid(&self, key: &str, message: String) -> CalibYamlError {
        CalibYamlError::Invalid { path: self.path.into(), key: key.to_string(), message }
    }

    /// The lens, refused (naming `distortion_coefficients`) if its model folds back inside the image.
    fn lens(&self, intrinsics: Intrinsics, distortion: Distortion) -> Result<LensCamera, CalibYamlError> {
        let lens = LensCamera { intrinsics, distortion };
        lens.check_invertible().map_err(|e| self.invalid("distortion_coefficients", e.to_string()))?;
        Ok(lens)
    }

    fn missing(&self, key: &str, hint: &str) -> CalibYamlError {
        CalibYamlError::Missing { path: self.path.into(), key: key.to_string(), hint: hint.to_string() }
    }

    /// The value of `key` in `map`, matching without regard to ASCII case; error if two match.
    fn lookup<'h>(&self, map: &'h Hash, key: &str, full_key: &str) -> Result<Option<&'h Yaml>, CalibYamlError> {
        let mut found = map.iter().filter(|(k, _)| k.as_str().is_some_and(|s| s.eq_ignore_ascii_case(key)));
        let first = found.next();
        if let (Some((a, _)), Some((b, _))) = (first, found.next()) {
            return Err(self.invalid(full_key, format!("given twice (as {} and {})", show(a), show(b))));
        }
        Ok(first.map(|(_, v)| v))
    }

    fn get(&self, key: &str) -> Result<Option<&Yaml>, CalibYamlError> {
        self.lookup(self.root, key, key)
    }

    fn require(&self, key: &str, hint: &str) -> Result<&Yaml, CalibYamlError> {
        self.get(key)?.ok_or_else(|| self.missing(key, hint))
    }

    fn string(&self, key: &str, hint: &str) -> Result<String, CalibYamlError> {
        match self.require(key, hint)? {
            Yaml::String(s) => Ok(s.trim().to_string()),
            other => Err(self.invalid(key, format!("expected a model name, got {}", show(other)))),
        }
    }

    /// A positive integer `key` (at most `i64::MAX`).
    fn positive_int(&self, key: &str) -> Result<usize, CalibYamlError> {
        match self.require(key, "")? {
            Yaml::Integer(i) if *i > 0 => Ok(*i as usize),
            other => Err(self.invalid(key, format!("expected a positive integer (pixels), got {}", show(other)))),
        }
    }

    /// `image_width` × `image_height`, within [`crate::limits`].
    fn image_size(&self) -> Result<(usize, usize), CalibYamlError> {
        let (w, h) = (self.positive_int("image_width")?, self.positive_int("image_height")?);
        crate::limits::check_image_size(w, h, "image_width x image_height")
            .map_err(|e| self.invalid("image_width", e.reason()))?;
        Ok((w, h))
    }

    /// A positive integer entry `sub` of the matrix mapping `key`.
    fn matrix_dim(&self, map: &Hash, key: &str, sub: &str) -> Result<usize, CalibYamlError> {
        let full = format!("{key}.{sub}");
        match self.lookup(map, sub, &full)? {
            Some(Yaml::Integer(i)) if *i > 0 && *i <= 64 => Ok(*i as usize),
            Some(other) => {
                Err(self.invalid(&full, format!("expected a positive integer up to 64, got {}", show(other))))
            }
            None => Err(self.missing(&full, "")),
        }
    }

    /// The `{rows, cols, data}` matrix `key` (ROS, or OpenCV's `!!opencv-matrix`), of the shape
    /// `expect` if given.
    fn matrix(&self, key: &str, expect: Option<(usize, usize)>) -> Result<Matrix, CalibYamlError> {
        let map = match self.require(key, "")? {
            Yaml::Hash(h) => h,
            other => {
                return Err(
                    self.invalid(key, format!("expected a mapping with rows, cols and data, got {}", show(other)))
                )
            }
        };
        let (rows, cols) = (self.matrix_dim(map, key, "rows")?, self.matrix_dim(map, key, "cols")?);
        if let Some((r, c)) = expect {
            if (rows, cols) != (r, c) {
                return Err(self.invalid(key, format!("expected rows × cols = {r} × {c}, got {rows} × {cols}")));
            }
        }
        let data_key = format!("{key}.data");
        let items = match self.lookup(map, "data", &data_key)? {
            Some(Yaml::Array(a)) => a,
            Some(other) => {
                return Err(self.invalid(&data_key, format!("expected a list of numbers, got {}", show(other))))
            }
            None => return Err(self.missing(&data_key, "")),
        };
        if items.len() != rows * cols {
            return Err(self.invalid(
                &data_key,
                format!("rows × cols = {rows} × {cols} = {} values, but data has {}", rows * cols, items.len()),
            ));
        }
        let data = items
            .iter()
            .enumerate()
            .map(|(i, y)| number(y).map_err(|m| self.invalid(&format!("{data_key}[{i}]"), m)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Matrix { rows, cols, data })
    }

    /// A coefficient vector: a 1 × n or n × 1 matrix.
    fn vector(&self, key: &str) -> Result<Vec<f64>, CalibYamlError> {
        let m = self.matrix(key, None)?;
        if m.rows != 1 && m.cols != 1 {
            return Err(self.invalid(key, format!("expected a 1 × n or n × 1 vector, got {} × {}", m.rows, m.cols)));
        }
        Ok(m.data)
    }

    /// Pinhole intrinsics from a row-major 3×3 `K = [fx 0 cx; 0 fy cy; 0 0 1]` (no skew).
    fn intrinsics(&self, key: &str, k: &[f64], width: usize, height: usize) -> Result<Intrinsics, CalibYamlError> {
        let (fx, skew, cx, fy, cy) = (k[0], k[1], k[2], k[4], k[5]);
        if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(self.invalid(key, format!("expected [fx, 0, cx, 0, fy, cy, 0, 0, 1], got {k:?}")));
        }
        if skew.abs() > 1e-9 * fx.abs() {
            return Err(self.invalid(key, format!("skew K[0][1] = {skew} is not supported (expected 0)")));
        }
        Intrinsics::new(fx, fy, cx, cy, width, height).map_err(|e| self.invalid(key, e.to_string()))
    }

    /// The model hint of an OpenCV file: `distortion_model`, `fisheye_model` or `fisheye`.
    fn model_hint(&self) -> Result<Option<ModelHint>, CalibYamlError> {
        let mut hint: Option<(ModelHint, &str)> = None;
        if let Some(y) = self.get("distortion_model")? {
            let h = match y.as_str().map(str::trim) {
                Some("plumb_bob" | "radtan" | "rational_polynomial" | "pinhole") => ModelHint::Pinhole,
                Some("equidistant" | "fisheye") => ModelHint::Fisheye,
                _ => {
                    return Err(self.invalid(
                        "distortion_model",
                        format!(
                            "unknown model {}: expected plumb_bob, rational_polynomial, equidistant or fisheye",
                            show(y)
                        ),
                    ))
                }
            };
            hint = Some((h, "distortion_model"));
        }
        for key in ["fisheye_model", "fisheye"] {
            let Some(y) = self.get(key)? else { continue };
            let h = match y {
                Yaml::Boolean(true) | Yaml::Integer(1) => ModelHint::Fisheye,
                Yaml::Boolean(false) | Yaml::Integer(0) => ModelHint::Pinhole,
                other => return Err(self.invalid(key, format!("expected 0, 1, true or false, got {}", show(other)))),
            };
            if let Some((prev, prev_key)) = hint {
                if prev != h {
                    return Err(self.invalid(key, format!("{} contradicts `{prev_key}`", show(y))));
                }
            }
            hint = Some((h, key));
        }
        Ok(hint.map(|(h, _)| h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// As `camera_calibration` (ROS Noetic / Humble) writes `ost.yaml`.
    const ROS: &str = "image_width: 1280
image_height: 720
camera_name: head_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [911.09467, 0., 652.26904, 0., 909.71021, 361.40015, 0., 0., 1.]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.321385, 0.114872, 0.000839, -0.000600, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1., 0., 0., 0., 1., 0., 0., 0., 1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [719.89209, 0., 657.85675, 0., 0., 826.25549, 361.72299, 0., 0., 0., 1., 0.]
";

    /// As OpenCV's `samples/cpp/calibration.cpp` writes `out_camera_data.yml`.
    const OPENCV: &str = "%YAML:1.0
---
calibration_time: \"Sat 20 Jul 2024 10:12:31 CEST\"
nframes: 13
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 2.5000000000000000e-02
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.3591573396163199e+02, 0., 3.4228315473308373e+02, 0.,
       5.3591573396163199e+02, 2.3557082909788173e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -2.6637260909660682e-01, -3.8588898922304653e-02,
       1.7831947042852964e-03, -2.8122100441115472e-04,
       2.3839153080878486e-01 ]
avg_reprojection_error: 3.9259098975581364e-01
per_view_reprojection_errors: !!opencv-matrix
   rows: 2
   cols: 1
   dt: f
   data: [ 1.92965463e-01, 1.18204820e+00 ]
";

    fn p() -> &'static Path {
        Path::new("calib/cam0.yaml")
    }

    fn err_ros(text: &str) -> String {
        parse_ros_camera_info(text, p()).unwrap_err().to_string()
    }

    fn err_cv(text: &str) -> String {
        parse_opencv_yaml(text, p()).unwrap_err().to_string()
    }

    #[test]
    fn reads_a_ros_camera_info_file() {
        let l = parse_ros_camera_info(ROS, p()).unwrap();
        assert_eq!(l.intrinsics, Intrinsics::new(911.09467, 909.71021, 652.26904, 361.40015, 1280, 720).unwrap());
        assert_eq!(
            l.distortion,
            Distortion::RadialTangential { k1: -0.321385, k2: 0.114872, p1: 0.000839, p2: -0.0006, k3: 0.0 }
        );
        let eq = ROS.replace("plumb_bob", "equidistant").replace(
            "cols: 5\n  data: [-0.321385, 0.114872, 0.000839, -0.000600, 0.000000]",
            "cols: 4\n  data: [0.1, -0.02, 0.003, 0]",
        );
        let l = parse_ros_camera_info(&eq, p()).unwrap();
        assert_eq!(l.distortion, Distortion::Equidistant { k1: 0.1, k2: -0.02, k3: 0.003, k4: 0.0 });
        let rational = ROS.replace("plumb_bob", "rational_polynomial").replace(
            "cols: 5\n  data: [-0.321385, 0.114872, 0.000839, -0.000600, 0.000000]",
            "cols: 8\n  data: [-0.3, 0.1, 0.001, -0.0006, 0.01, 0, 0, 0]",
        );
        let l = parse_ros_camera_info(&rational, p()).unwrap();
        assert_eq!(l.distortion, Distortion::RadialTangential { k1: -0.3, k2: 0.1, p1: 0.001, p2: -0.0006, k3: 0.01 });
        assert!(!is_opencv_yaml(ROS));
    }

    #[test]
    #[allow(clippy::excessive_precision)] // the file's own digits
    fn reads_an_opencv_file_storage_file() {
        assert!(is_opencv_yaml(OPENCV));
        let l = parse_opencv_yaml(OPENCV, p()).unwrap();
        let k = &l.intrinsics;
        assert_eq!(
            (k.fx, k.cx, k.cy, k.width, k.height),
            (535.91573396163199, 342.28315473308373, 235.57082909788173, 640, 480)
        );
        assert_eq!(
            l.distortion,
            Distortion::RadialTangential {
                k1: -0.26637260909660682,
                k2: -0.038588898922304653,
                p1: 0.0017831947042852964,
                p2: -0.00028122100441115472,
                k3: 0.23839153080878486
            }
        );
        // The old tutorial's capitalised keys, 8 coefficients with zero rational terms.
        let old = OPENCV
            .replace("camera_matrix", "Camera_Matrix")
            .replace("image_width", "image_Width")
            .replace("rows: 5\n   cols: 1", "rows: 1\n   cols: 8")
            .replace("2.3839153080878486e-01 ]", "2.3839153080878486e-01, 0., 0., 0. ]");
        assert_eq!(parse_opencv_yaml(&old, p()).unwrap().distortion, l.distortion);
    }

    #[test]
    fn four_opencv_coefficients_need_a_model_hint() {
        // A fisheye calibration (cv::fisheye::calibrate) written without a model name.
        let four = OPENCV.replace("rows: 5\n", "rows: 4\n").replace(
            "[ -2.6637260909660682e-01, -3.8588898922304653e-02,\n       1.7831947042852964e-03, -2.8122100441115472e-04,\n       2.3839153080878486e-01 ]",
            "[ 5.0e-02, -1.0e-02, 3.0e-03, -1.0e-03 ]",
        );
        let e = err_cv(&four);
        assert!(
            e.contains("calib/cam0.yaml") && e.contains("distortion_coefficients") && e.contains("ambiguous"),
            "{e}"
        );
        assert!(e.contains("distortion_model: plumb_bob") && e.contains("fisheye"), "{e}");
        let fish = parse_opencv_yaml(&four.replace("flags: 0\n", "flags: 0\nfisheye_model: 1\n"), p()).unwrap();
        assert!(matches!(fish.distortion, Distortion::Equidistant { k1, .. } if k1 == 0.05));
        let pin =
            parse_opencv_yaml(&four.replace("flags: 0\n", "flags: 0\ndistortion_model: plumb_bob\n"), p()).unwrap();
        assert!(matches!(pin.distortion, Distortion::RadialTangential { k3, .. } if k3 == 0.0));
        let e = err_cv(&OPENCV.replace("flags: 0\n", "flags: 0\nfisheye: true\n"));
        assert!(e.contains("distortion_coefficients") && e.contains("fisheye model takes 4"), "{e}");
        let e = err_cv(&four.replace("flags: 0\n", "flags: 0\nfisheye: 1\ndistortion_model: plumb_bob\n"));
        assert!(e.contains("`fisheye`") && e.contains("contradicts"), "{e}");
        let e = err_cv(&four.replace("flags: 0\n", "flags: 0\ndistortion_model: kb8\n"));
        assert!(e.contains("`distortion_model`") && e.contains("\"kb8\""), "{e}");
    }

    #[test]
    fn bad_ros_files_name_file_key_and_value() {
        let e = err_ros(&ROS.replace("image_height: 720\n", ""));
        assert!(e.contains("calib/cam0.yaml") && e.contains("missing key `image_height`"), "{e}");
        let e = err_ros(&ROS.replace("distortion_model: plumb_bob\n", ""));
        assert!(e.contains("calib/cam0.yaml") && e.contains("`distortion_model`"), "{e}");
        let e = err_ros(&ROS.replace("distortion_model: plumb_bob", "distortion_model: kannala_brandt8"));
        assert!(
            e.contains("calib/cam0.yaml") && e.contains("`distortion_model`") && e.contains("kannala_brandt8"),
            "{e}"
        );
        let e = err_ros(&ROS.replacen("rows: 3\n  cols: 3", "rows: 3\n  cols: 4", 1));
        assert!(e.contains("calib/cam0.yaml") && e.contains("`camera_matrix`") && e.contains("3 × 4"), "{e}");
        let e = err_ros(&ROS.replace("909.71021", "fy"));
        assert!(e.contains("calib/cam0.yaml") && e.contains("`camera_matrix.data[4]`") && e.contains("\"fy\""), "{e}");
        let e = err_ros(&ROS.replace(", 0.000000]", "]"));
        assert!(e.contains("`distortion_coefficients.data`") && e.contains("data has 4"), "{e}");
        let e = err_ros(&ROS.replace("plumb_bob", "equidistant"));
        assert!(e.contains("`distortion_coefficients`") && e.contains("4 (k1 k2 k3 k4)") && e.contains("got 5"), "{e}");
    }

    #[test]
    fn more_bad_files() {
        let e = err_ros(&ROS.replace("-0.321385", ".nan"));
        assert!(e.contains("`distortion_coefficients.data[0]`") && e.contains("finite"), "{e}");
        let e = err_ros(&ROS.replace("image_width: 1280", "image_width: -5"));
        assert!(e.contains("`image_width`") && e.contains("-5"), "{e}");
        let e = err_ros(&ROS.replace(
            "cols: 5\n  data: [-0.321385, 0.114872, 0.000839, -0.000600, 0.000000]",
            "cols: 6\n  data: [1, 2, 3, 4, 5, 6]",
        ));
        assert!(e.contains("`distortion_coefficients`") && e.contains("got 6"), "{e}");
        let e = err_ros(&ROS.replace("plumb_bob", "rational_polynomial").replace(
            "cols: 5\n  data: [-0.321385, 0.114872, 0.000839, -0.000600, 0.000000]",
            "cols: 8\n  data: [-0.3, 0.1, 0.001, -0.0006, 0.01, 0.2, 0, 0]",
        ));
        assert!(e.contains("`distortion_coefficients`") && e.contains("[0.2, 0.0, 0.0]"), "{e}");
        let e = err_ros(&ROS.replace("-0.321385, 0.114872", "-0.9, 0.0"));
        assert!(
            e.contains("calib/cam0.yaml") && e.contains("`distortion_coefficients`") && e.contains("folds back"),
            "{e}"
        );
        let e = err_ros(&ROS.replace("911.09467, 0., 652", "911.09467, 2.5, 652"));
        assert!(e.contains("`camera_matrix`") && e.contains("skew"), "{e}");
        let e = err_ros("image_width: [1, 2\n");
        assert!(e.contains("calib/cam0.yaml") && e.contains("not a valid YAML"), "{e}");
        let e = err_ros("- 1\n- 2\n");
        assert!(e.contains("not a mapping"), "{e}");
        let e = err_ros("a: &x [1, 2]\nb: *x\n");
        assert!(e.contains("aliases"), "{e}");
        let deep = format!("a: {}1{}\n", "[".repeat(40), "]".repeat(40));
        assert!(err_ros(&deep).contains("nested deeper"));
        let e = err_cv(
            &OPENCV.replace("camera_matrix: !!opencv-matrix", "Camera_Matrix: 3\ncamera_matrix: !!opencv-matrix"),
        );
        assert!(e.contains("given twice"), "{e}");
        let e = err_cv(&OPENCV.replace("   rows: 5\n   cols: 1", "   rows: 5\n   cols: 2"));
        assert!(e.contains("`distortion_coefficients`") || e.contains("distortion_coefficients.data"), "{e}");
        let e =
            err_cv(&OPENCV.replace("distortion_coefficients: !!opencv-matrix", "distortion_coefs: !!opencv-matrix"));
        assert!(e.contains("calib/cam0.yaml: missing key `distortion_coefficients`"), "{e}");
    }

    #[test]
    fn mutated_files_never_panic() {
        // Deterministic byte mutations of both files: every parse returns, Ok or Err.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let alphabet = b" \n:-[]{},.0123456789e+!%&*#'\"abcdwhxyz_";
        for base in [ROS, OPENCV] {
            for _ in 0..1500 {
                let mut bytes = base.as_bytes().to_vec();
                for _ in 0..1 + next() % 4 {
                    let i = (next() % bytes.len() as u64) as usize;
                    match next() % 3 {
                        0 => bytes[i] = alphabet[(next() % alphabet.len() as u64) as usize],
                        1 => drop(bytes.remove(i)),
                        _ => bytes.insert(i, alphabet[(next() % alphabet.len() as u64) as usize]),
                    }
                }
                let text = String::from_utf8_lossy(&bytes);
                let _ = parse_ros_camera_info(&text, p());
                let _ = parse_opencv_yaml(&text, p());
            }
        }
    }

    #[test]
    fn read_detects_the_format() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("ost.yaml"), dir.path().join("out_camera_data.yml"));
        std::fs::write(&a, ROS).unwrap();
        std::fs::write(&b, OPENCV).unwrap();
        assert_eq!(read_lens_calibration(&a).unwrap(), parse_ros_camera_info(ROS, &a).unwrap());
        assert_eq!(read_lens_calibration(&b).unwrap(), parse_opencv_yaml(OPENCV, &b).unwrap());
        let e = read_lens_calibration(&dir.path().join("nope.yaml")).unwrap_err().to_string();
        assert!(e.contains("nope.yaml"), "{e}");
    }
}
