//! KITTI calibration: the raw-data pair `calib_cam_to_cam.txt` + `calib_velo_to_cam.txt` (one per
//! date) and the object-benchmark single file (`P0..P3`, `R0_rect`, `Tr_velo_to_cam`). Both give
//! the same [`KittiCalib`].

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};

use crate::geometry::{Camera, GroundPlane, Intrinsics};
use crate::io::read_text_bounded;
use crate::limits::{check_image_size, MAX_TEXT_BYTES};

#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: malformed line {text:?}: expected `KEY: VALUES`")]
    MalformedLine { path: PathBuf, line: usize, text: String },
    #[error("{path}:{line}: key {key}: malformed number {token:?}")]
    MalformedNumber { path: PathBuf, line: usize, key: String, token: String },
    #[error("{path}: missing calibration key {key}")]
    MissingKey { path: PathBuf, key: String },
    #[error("{path}:{line}: key {key} has {got} values, expected {expected}")]
    WrongCount { path: PathBuf, line: usize, key: String, got: usize, expected: usize },
    #[error("{path}:{line}: key {key}: {reason}")]
    BadValue { path: PathBuf, line: usize, key: String, reason: String },
    #[error("{path}:{line}: key {key} is given twice (first on line {first_line}); a calibration key must be unique")]
    DuplicateKey { path: PathBuf, key: String, first_line: usize, line: usize },
    #[error("{path}: calibration has no camera {cam} (P_rect_0{cam} / P{cam})")]
    NoCamera { path: PathBuf, cam: usize },
    #[error("{0}: not a KITTI calibration directory (needs calib_cam_to_cam.txt and calib_velo_to_cam.txt) nor a calibration file")]
    NotCalibration(PathBuf),
    #[error("{path}: the velodyne→image matrix is singular")]
    Singular { path: PathBuf },
    #[error("{path}: camera {cam} image size is unknown (object-format calibration has no S_rect_0{cam}); give it explicitly")]
    NoImageSize { path: PathBuf, cam: usize },
    #[error("{path}: object-format calibration has no S_rect_0{cam} and no image was found beside it; pass --native-size W H")]
    NoNativeSize { path: PathBuf, cam: usize },
    #[error("reading the image size of {path}")]
    ImageSize { path: PathBuf, source: crate::io::png::PngError },
}

/// The value of one `KEY: VALUES` entry.
#[derive(Clone, Debug)]
enum Value {
    /// Whitespace-separated finite numbers.
    Numbers(Vec<f64>),
    /// It looked numeric, but this token is not a finite number.
    BadToken(String),
    /// Not numeric (such as `calib_time: 09-Jan-2012 13:57:47`); an error only where a number is asked for.
    Text(String),
}

/// One `KEY: VALUES` entry of a calibration file.
#[derive(Clone, Debug)]
struct Entry {
    key: String,
    line: usize,
    value: Value,
}

/// A parsed `KEY: VALUES` calibration file (Monodepth2's `read_calib_file` semantics: a value is
/// numeric when it consists only of `0-9 . e + -` and spaces; other values are text, kept for
/// error messages). A key given twice is an error, not the last one silently winning.
#[derive(Clone, Debug)]
pub struct KeyValues {
    path: PathBuf,
    entries: Vec<Entry>,
}

impl KeyValues {
    /// Parses calibration text; `path` names the file in errors. Never panics.
    pub fn parse(text: &str, path: &Path) -> Result<Self, CalibError> {
        let mut entries = Vec::new();
        // Key → the line it is first given on (a map: a long file must not take quadratic time).
        let mut first_lines: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() {
                continue;
            }
            let Some((key, value)) = line.split_once(':') else {
                return Err(CalibError::MalformedLine { path: path.into(), line: i + 1, text: raw.to_string() });
            };
            let key = key.trim();
            if key.is_empty() {
                return Err(CalibError::MalformedLine { path: path.into(), line: i + 1, text: raw.to_string() });
            }
            if let Some(&first_line) = first_lines.get(key) {
                return Err(CalibError::DuplicateKey {
                    path: path.into(),
                    key: key.to_string(),
                    first_line,
                    line: i + 1,
                });
            }
            first_lines.insert(key.to_string(), i + 1);
            let value = value.trim();
            let numeric_chars = value.chars().all(|c| c.is_ascii_digit() || ".e+- \t".contains(c) || c == 'E');
            let value = if !numeric_chars || value.is_empty() {
                Value::Text(value.to_string())
            } else {
                let mut nums = Vec::new();
                let mut bad = None;
                for tok in value.split_whitespace() {
                    match tok.parse::<f64>() {
                        Ok(x) if x.is_finite() => nums.push(x),
                        _ => {
                            bad = Some(tok.to_string());
                            break;
                        }
                    }
                }
                match bad {
                    Some(t) => Value::BadToken(t),
                    None => Value::Numbers(nums),
                }
            };
            entries.push(Entry { key: key.to_string(), line: i + 1, value });
        }
        Ok(Self { path: path.into(), entries })
    }

    /// Reads and parses a file (a regular file of at most [`MAX_TEXT_BYTES`]).
    pub fn read(path: &Path) -> Result<Self, CalibError> {
        let text = read_text_bounded(path, MAX_TEXT_BYTES, "a calibration file")
            .map_err(|source| CalibError::Io { path: path.into(), source })?;
        Self::parse(&text, path)
    }

    fn entry(&self, key: &str) -> Option<&Entry> {
        self.entries.iter().find(|e| e.key == key)
    }

    /// Whether the file has `key`, with any value (numbers or text).
    pub fn has(&self, key: &str) -> bool {
        self.entry(key).is_some()
    }

    /// The numbers of `key`, which must have exactly `n` values.
    pub fn numbers(&self, key: &str, n: usize) -> Result<Vec<f64>, CalibError> {
        let e = self.entry(key).ok_or_else(|| CalibError::MissingKey { path: self.path.clone(), key: key.into() })?;
        let v = match &e.value {
            Value::Numbers(v) => v,
            Value::BadToken(t) => {
                return Err(CalibError::MalformedNumber {
                    path: self.path.clone(),
                    line: e.line,
                    key: key.into(),
                    token: t.clone(),
                })
            }
            Value::Text(t) => {
                return Err(CalibError::BadValue {
                    path: self.path.clone(),
                    line: e.line,
                    key: key.into(),
                    reason: format!("expected {n} numbers, got the text {t:?}"),
                })
            }
        };
        if v.len() != n {
            return Err(CalibError::WrongCount {
                path: self.path.clone(),
                line: e.line,
                key: key.into(),
                got: v.len(),
                expected: n,
            });
        }
        Ok(v.clone())
    }

    fn line_of(&self, key: &str) -> usize {
        self.entry(key).map(|e| e.line).unwrap_or(0)
    }
}

fn mat3(v: &[f64]) -> Matrix3<f64> {
    Matrix3::from_row_slice(v)
}

fn mat34(v: &[f64]) -> Matrix3x4<f64> {
    Matrix3x4::from_row_slice(v)
}

/// Pads a 3×4 matrix to 4×4 with a bottom row `[0, 0, 0, 1]`.
pub fn pad34(m: &Matrix3x4<f64>) -> Matrix4<f64> {
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 4>(0, 0).copy_from(m);
    out
}

/// Pads a 3×3 matrix to 4×4 (identity elsewhere).
pub fn pad33(m: &Matrix3<f64>) -> Matrix4<f64> {
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(m);
    out
}

/// The KITTI calibration that groco uses: rectified projections, rectifying rotation, the
/// velodyne→camera-0 transform and (raw format only) the rectified image sizes.
#[derive(Clone, Debug, PartialEq)]
pub struct KittiCalib {
    /// `P_rect_0c` (raw) or `Pc` (object), c = 0..3; camera 2 (left colour) is required.
    pub p_rect: [Option<Matrix3x4<f64>>; 4],
    /// `R_rect_00` (raw) or `R0_rect` (object).
    pub r_rect_00: Matrix3<f64>,
    /// Velodyne → unrectified camera 0, `[R | T; 0 0 0 1]`.
    pub cam_from_velo: Matrix4<f64>,
    /// `S_rect_0c` as (width, height); absent in the object format.
    pub image_size: [Option<(usize, usize)>; 4],
    /// Where it was read from (directory or file), for messages.
    pub source: PathBuf,
}

impl KittiCalib {
    /// Loads a raw-data calibration directory (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`) or
    /// an object-benchmark calibration file.
    pub fn load(path: &Path) -> Result<Self, CalibError> {
        if path.is_dir() {
            let c2c = path.join("calib_cam_to_cam.txt");
            let v2c = path.join("calib_velo_to_cam.txt");
            if !c2c.exists() || !v2c.exists() {
                return Err(CalibError::NotCalibration(path.into()));
            }
            Self::from_raw(&KeyValues::read(&c2c)?, &KeyValues::read(&v2c)?, path)
        } else if path.exists() {
            // Read (or refused, when not a regular file) as an object-benchmark file.
            Self::from_object(&KeyValues::read(path)?, path)
        } else {
            Err(CalibError::Io {
                path: path.into(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory"),
            })
        }
    }

    /// From the parsed raw-data pair.
    pub fn from_raw(cam_to_cam: &KeyValues, cam_from_velo: &KeyValues, source: &Path) -> Result<Self, CalibError> {
        let mut p_rect = [None; 4];
        let mut image_size = [None; 4];
        for c in 0..4 {
            let key = format!("P_rect_0{c}");
            if c == 2 || cam_to_cam.has(&key) {
                p_rect[c] = Some(mat34(&cam_to_cam.numbers(&key, 12)?));
            }
            let skey = format!("S_rect_0{c}");
            if c == 2 || cam_to_cam.has(&skey) {
                let s = cam_to_cam.numbers(&skey, 2)?;
                let (w, h) = (s[0], s[1]);
                let bad = |reason: String| CalibError::BadValue {
                    path: cam_to_cam.path.clone(),
                    line: cam_to_cam.line_of(&skey),
                    key: skey.clone(),
                    reason,
                };
                if !(w >= 1.0 && h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 && w < 1e9 && h < 1e9) {
                    return Err(bad(format!("image size must be two positive integers, got {w} {h}")));
                }
                let (w, h) = (w as usize, h as usize);
                check_image_size(w, h, &skey).map_err(|e| bad(e.reason()))?;
                image_size[c] = Some((w, h));
            }
        }
        let r_rect_00 = mat3(&cam_to_cam.numbers("R_rect_00", 9)?);
        let r = mat3(&cam_from_velo.numbers("R", 9)?);
        let t = cam_from_velo.numbers("T", 3)?;
        let mut v = Matrix4::identity();
        v.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        v.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(t[0], t[1], t[2]));
        Ok(Self { p_rect, r_rect_00, cam_from_velo: v, image_size, source: source.into() })
    }

    /// From a parsed object-benchmark file (`P0..P3`, `R0_rect`, `Tr_velo_to_cam`).
    pub fn from_object(kv: &KeyValues, source: &Path) -> Result<Self, CalibError> {
        let mut p_rect = [None; 4];
        for (c, slot) in p_rect.iter_mut().enumerate() {
            let key = format!("P{c}");
            if c == 2 || kv.has(&key) {
                *slot = Some(mat34(&kv.numbers(&key, 12)?));
            }
        }
        let r_rect_00 = mat3(&kv.numbers("R0_rect", 9)?);
        let cam_from_velo = pad34(&mat34(&kv.numbers("Tr_velo_to_cam", 12)?));
        Ok(Self { p_rect, r_rect_00, cam_from_velo, image_size: [None; 4], source: source.into() })
    }

    /// `P_rect_0cam` (3×4).
    pub fn p_rect(&self, cam: usize) -> Result<Matrix3x4<f64>, CalibError> {
        self.p_rect.get(cam).copied().flatten().ok_or_else(|| CalibError::NoCamera { path: self.source.clone(), cam })
    }

    /// Rectified image size (width, height) of camera `cam` (`S_rect_0cam`), or `fallback`.
    pub fn image_size(&self, cam: usize, fallback: Option<(usize, usize)>) -> Result<(usize, usize), CalibError> {
        self.image_size
            .get(cam)
            .copied()
            .flatten()
            .or(fallback)
            .ok_or_else(|| CalibError::NoImageSize { path: self.source.clone(), cam })
    }

    /// Native (full-resolution) image size of camera `cam`: `explicit` if given, else
    /// `S_rect_0cam`, else the size of the image beside an object-benchmark calibration file
    /// ([`sibling_images`]). The object format carries no image size, hence the fallbacks.
    pub fn native_size(&self, cam: usize, explicit: Option<(usize, usize)>) -> Result<(usize, usize), CalibError> {
        if let Some(size) = explicit {
            return Ok(size);
        }
        if let Ok(size) = self.image_size(cam, None) {
            return Ok(size);
        }
        for candidate in sibling_images(&self.source, cam) {
            if candidate.is_file() {
                return crate::io::png::png_size(&candidate)
                    .map_err(|source| CalibError::ImageSize { path: candidate, source });
            }
        }
        Err(CalibError::NoNativeSize { path: self.source.clone(), cam })
    }

    /// Camera `cam` in GroCo/KITTI mode at its [native size](Self::native_size).
    pub fn camera_at_native_size(
        &self,
        cam: usize,
        explicit: Option<(usize, usize)>,
        offset_below_lidar_m: f64,
    ) -> Result<Camera, CalibError> {
        self.camera(cam, self.native_size(cam, explicit)?, offset_below_lidar_m)
    }

    /// Native intrinsics of camera `cam` (from `P_rect_0cam`) at its rectified image size.
    pub fn intrinsics(&self, cam: usize, size: (usize, usize)) -> Result<Intrinsics, CalibError> {
        let p = self.p_rect(cam)?;
        let k: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
        Intrinsics::from_matrix(&k, size.0, size.1).map_err(|e| CalibError::BadValue {
            path: self.source.clone(),
            line: 0,
            key: format!("P_rect_0{cam}"),
            reason: e.to_string(),
        })
    }

    /// `M = P_rect_0cam(4×4) · R_rect_00(4×4) · T_velo→cam`: maps a homogeneous velodyne point to
    /// `[u·z, v·z, z, 1]` in full-resolution rectified pixels of camera `cam`.
    pub fn image_from_velo(&self, cam: usize) -> Result<Matrix4<f64>, CalibError> {
        Ok(pad34(&self.p_rect(cam)?) * pad33(&self.r_rect_00) * self.cam_from_velo)
    }
    /// Camera `cam` at its native `size` in GroCo/KITTI mode: intrinsics from `P_rect_0cam`, the
    /// ground `offset_below_lidar_m` below the LiDAR origin.
    pub fn camera(&self, cam: usize, size: (usize, usize), offset_below_lidar_m: f64) -> Result<Camera, CalibError> {
        Ok(Camera::groco(self.intrinsics(cam, size)?, self.velo_from_image(cam)?, offset_below_lidar_m))
    }

    /// GroCo's `cam_to_world`: `A0 = M⁻¹`, mapping `[u·z, v·z, z, 1]` to velodyne xyz1.
    pub fn velo_from_image(&self, cam: usize) -> Result<Matrix4<f64>, CalibError> {
        self.image_from_velo(cam)?.try_inverse().ok_or_else(|| CalibError::Singular { path: self.source.clone() })
    }

    /// Transform velodyne → rectified camera-`cam` frame (metric, origin at that camera's centre).
    /// `P_rect_0c = K·[I | t]` gives `t = K⁻¹·P[:, 3]`.
    pub fn rect_cam_from_velo(&self, cam: usize) -> Result<Matrix4<f64>, CalibError> {
        let p = self.p_rect(cam)?;
        let k: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
        let kinv = k.try_inverse().ok_or_else(|| CalibError::Singular { path: self.source.clone() })?;
        let t = kinv * p.fixed_view::<3, 1>(0, 3).into_owned();
        let mut shift = Matrix4::identity();
        shift.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        Ok(shift * pad33(&self.r_rect_00) * self.cam_from_velo)
    }

    /// GroCo's ground plane `z_velo = −offset_below_lidar_m` expressed in rectified camera-`cam`
    /// coordinates (the [`GroundPlane`] form of `camera.toml`).
    pub fn ground_plane(&self, cam: usize, offset_below_lidar_m: f64) -> Result<GroundPlane, CalibError> {
        let m = self.rect_cam_from_velo(cam)?;
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let t: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
        // X_velo = Rᵀ(X_c − t); plane: (0,0,−1)·X_velo = offset  ⇒  n_c·X_c = offset + n_c·t.
        let n = r * Vector3::new(0.0, 0.0, -1.0);
        let h = offset_below_lidar_m + n.dot(&t);
        GroundPlane::new(n, h).map_err(|e| CalibError::BadValue {
            path: self.source.clone(),
            line: 0,
            key: "Tr_velo_to_cam".into(),
            reason: format!("the camera is not above GroCo's ground plane: {e}"),
        })
    }
}

/// The images an object-benchmark calibration file may sit beside: `<id>_calib.txt` →
/// `<id>_image.png`, and `calib/<id>.txt` → `image_<cam>/<id>.png`.
pub fn sibling_images(path: &Path, cam: usize) -> Vec<PathBuf> {
    let (Some(dir), Some(stem)) = (path.parent(), path.file_stem().and_then(|s| s.to_str())) else {
        return vec![];
    };
    let mut out = vec![];
    if let Some(id) = stem.strip_suffix("_calib") {
        out.push(dir.join(format!("{id}_image.png")));
    }
    if let Some(root) = dir.parent() {
        out.push(root.join(format!("image_{cam}")).join(format!("{stem}.png")));
    }
    out
}

/// Serialises a calibration as KITTI raw `calib_cam_to_cam.txt` / `calib_velo_to_cam.txt` text with
/// every key of the real files (`S_0c`, `K_0c`, `D_0c`, `R_0c`, `T_0c`, `S_rect_0c`, `R_rect_0c`,
/// `P_rect_0c` per camera; undistorted cameras, `R_0c = I`, `T_0c = K⁻¹·P_rect_0c[:, 3]`), numbers in
/// `%.12e` so that what is read back equals what was written to ~1e-12.
pub fn raw_calib_texts(calib: &KittiCalib, calib_time: &str) -> (String, String) {
    let fmt = |v: &[f64]| v.iter().map(|x| format!("{x:.12e}")).collect::<Vec<_>>().join(" ");
    let mut c2c = format!("calib_time: {calib_time}\ncorner_dist: {}\n", fmt(&[9.95e-2]));
    for c in 0..4 {
        let Some(p) = calib.p_rect[c] else { continue };
        let k: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
        let t = k.try_inverse().map(|ki| ki * p.fixed_view::<3, 1>(0, 3).into_owned()).unwrap_or_else(Vector3::zeros);
        let size = calib.image_size[c].map(|(w, h)| [w as f64, h as f64]);
        let r_rect = if c == 0 { calib.r_rect_00 } else { Matrix3::identity() };
        let row_major3 = |m: &Matrix3<f64>| m.transpose().as_slice().to_vec();
        if let Some(sz) = size {
            c2c.push_str(&format!("S_0{c}: {}\n", fmt(&sz)));
        }
        c2c.push_str(&format!("K_0{c}: {}\n", fmt(&row_major3(&k))));
        c2c.push_str(&format!("D_0{c}: {}\n", fmt(&[0.0; 5])));
        c2c.push_str(&format!("R_0{c}: {}\n", fmt(&row_major3(&Matrix3::identity()))));
        c2c.push_str(&format!("T_0{c}: {}\n", fmt(t.as_slice())));
        if let Some(sz) = size {
            c2c.push_str(&format!("S_rect_0{c}: {}\n", fmt(&sz)));
        }
        c2c.push_str(&format!("R_rect_0{c}: {}\n", fmt(&row_major3(&r_rect))));
        c2c.push_str(&format!("P_rect_0{c}: {}\n", fmt(p.transpose().as_slice())));
    }
    let r: Matrix3<f64> = calib.cam_from_velo.fixed_view::<3, 3>(0, 0).into_owned();
    let t: Vector3<f64> = calib.cam_from_velo.fixed_view::<3, 1>(0, 3).into_owned();
    let v2c = format!(
        "calib_time: {calib_time}\nR: {}\nT: {}\ndelta_f: {}\ndelta_c: {}\n",
        fmt(r.transpose().as_slice()),
        fmt(t.as_slice()),
        fmt(&[0.0, 0.0]),
        fmt(&[0.0, 0.0])
    );
    (c2c, v2c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_values_are_skipped_numbers_parsed() {
        let kv = KeyValues::parse(
            "calib_time: 09-Jan-2012 13:57:47\nR: 1 0 0 0 1 0 0 0 1\nT: 1.5e-1 -2 3\n\n",
            Path::new("c.txt"),
        )
        .unwrap();
        assert!(kv.has("calib_time"));
        assert_eq!(kv.numbers("T", 3).unwrap(), vec![0.15, -2.0, 3.0]);
    }

    #[test]
    fn a_text_value_where_numbers_belong_is_a_bad_value_not_a_missing_key() {
        let kv = KeyValues::parse("R: 1 0 0\nT: one two three\n", Path::new("d/v2c.txt")).unwrap();
        let e = kv.numbers("T", 3).unwrap_err();
        assert!(matches!(e, CalibError::BadValue { line: 2, .. }), "{e:?}");
        let e = e.to_string();
        assert!(e.contains("d/v2c.txt:2") && e.contains("key T") && e.contains("\"one two three\""), "{e}");
        assert!(!e.contains("missing"), "{e}");
    }

    #[test]
    fn a_duplicated_key_is_refused_with_both_lines() {
        let e = KeyValues::parse("T: 1 2 3\nR: 1 0 0 0 1 0 0 0 1\n\nT: 4 5 6\n", Path::new("c.txt")).unwrap_err();
        assert!(matches!(e, CalibError::DuplicateKey { first_line: 1, line: 4, .. }), "{e:?}");
        let e = e.to_string();
        assert!(e.starts_with("c.txt:4: key T is given twice (first on line 1)"), "{e}");
    }

    #[test]
    fn a_long_file_parses_in_linear_time() {
        // 200k distinct keys: a quadratic duplicate check would take minutes.
        let text: String = (0..200_000).map(|i| format!("K{i}: 1 2 3\n")).collect();
        let t = std::time::Instant::now();
        let kv = KeyValues::parse(&text, Path::new("long.txt")).unwrap();
        assert!(t.elapsed() < std::time::Duration::from_secs(10), "{:?}", t.elapsed());
        assert_eq!(kv.numbers("K199999", 3).unwrap(), vec![1.0, 2.0, 3.0]);
    }

    #[test]
    fn the_shipped_calibration_files_have_unique_keys() {
        let data = crate::testing::shared_data();
        for f in [
            "kitti_raw/2011_09_26/calib_cam_to_cam.txt",
            "kitti_raw/2011_09_26/calib_velo_to_cam.txt",
            "kitti_raw/2011_09_26/calib_imu_to_velo.txt",
            "kitti_object_000114/000114_calib.txt",
        ] {
            KeyValues::read(&data.join(f)).unwrap();
        }
    }

    #[test]
    fn errors_name_file_line_and_value() {
        let kv = KeyValues::parse("A: 1 2\nB: 1.0 1..2 3\n", Path::new("x/calib.txt")).unwrap();
        let e = kv.numbers("B", 3).unwrap_err().to_string();
        assert!(e.contains("x/calib.txt:2") && e.contains("1..2"), "{e}");
        let e = kv.numbers("A", 3).unwrap_err().to_string();
        assert!(e.contains(":1") && e.contains("2 values, expected 3"), "{e}");
        let e = kv.numbers("P_rect_02", 12).unwrap_err().to_string();
        assert!(e.contains("missing calibration key P_rect_02"), "{e}");
        let e = KeyValues::parse("A: 1\nno colon here\n", Path::new("f.txt")).unwrap_err().to_string();
        assert!(e.contains("f.txt:2") && e.contains("no colon here"), "{e}");
    }

    #[test]
    fn native_size_falls_back_to_the_image_beside_an_object_file() {
        let dir = tempfile::tempdir().unwrap();
        let text = "P0: 700 0 600 0 0 700 180 0 0 0 1 0\nP2: 700 0 600 44.8 0 700 180 0 0 0 1 0\n\
                    R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n";
        let file = dir.path().join("7_calib.txt");
        std::fs::write(&file, text).unwrap();
        let calib = KittiCalib::load(&file).unwrap();
        assert_eq!(calib.native_size(2, Some((10, 20))).unwrap(), (10, 20));
        let e = calib.native_size(2, None).unwrap_err().to_string();
        assert!(e.ends_with("7_calib.txt: object-format calibration has no S_rect_02 and no image was found beside it; pass --native-size W H"), "{e}");
        crate::io::png::write_grey8_png(&dir.path().join("7_image.png"), 12, 5, &[0; 60]).unwrap();
        assert_eq!(calib.native_size(2, None).unwrap(), (12, 5));
        let cam = calib.camera_at_native_size(2, None, 1.65).unwrap();
        assert_eq!((cam.intrinsics.width, cam.intrinsics.height), (12, 5));
        assert_eq!(cam, calib.camera(2, (12, 5), 1.65).unwrap());
        // calib/<id>.txt → image_<cam>/<id>.png
        assert_eq!(sibling_images(Path::new("obj/calib/000114.txt"), 3), vec![PathBuf::from("obj/image_3/000114.png")]);
    }

    #[test]
    fn raw_text_round_trip() {
        let mut p = Matrix3x4::zeros();
        p[(0, 0)] = 700.0;
        p[(1, 1)] = 700.0;
        p[(0, 2)] = 600.0;
        p[(1, 2)] = 180.0;
        p[(2, 2)] = 1.0;
        p[(0, 3)] = 44.8;
        let calib = KittiCalib {
            p_rect: [Some(p), None, Some(p), None],
            r_rect_00: Matrix3::identity(),
            cam_from_velo: Matrix4::new(0., -1., 0., 0.1, 0., 0., -1., 0.2, 1., 0., 0., -0.3, 0., 0., 0., 1.),
            image_size: [Some((1200, 360)), None, Some((1200, 360)), None],
            source: "mem".into(),
        };
        let (a, b) = raw_calib_texts(&calib, "01-Jan-2026 00:00:00");
        assert!(a.contains("K_02: ") && a.contains("D_02: ") && a.contains("T_00: ") && !a.contains("P_rect_01"));
        let back = KittiCalib::from_raw(
            &KeyValues::parse(&a, Path::new("a")).unwrap(),
            &KeyValues::parse(&b, Path::new("b")).unwrap(),
            Path::new("mem"),
        )
        .unwrap();
        assert_eq!(back, calib);
    }
}
