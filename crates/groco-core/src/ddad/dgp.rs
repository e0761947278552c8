//! DDAD in TRI's DGP layout (paper §4.2, §4.5; sample scene: data/README.md): the dataset index,
//! scene and calibration JSON, LiDAR `.npz` sweeps, LiDAR → camera ground truth and the
//! vehicle-frame ground prior.
//!
//! Frames (`docs/conventions.md`): calibration extrinsics map sensor → vehicle,
//! `X_vehicle = R·X_sensor + t`; the vehicle frame is x forward, y left, z up with its origin on
//! the ground, so the ground is the plane `z_vehicle = 0`. Cameras are x right, y down, z forward.
//! The LiDAR extrinsic is the identity, so the `.npz` points are already in the vehicle frame.
//!
//! Parsing is lazy about files: a scene parses without touching its images or sweeps; a file that
//! is listed but absent is reported when it is asked for ([`DdadSample::image_path`],
//! [`read_lidar_npz`]), naming the file. Every malformed input gives a [`DdadError`] naming the
//! file and the JSON key (e.g. `data[3].datum.image.width`) and value at fault; nothing panics.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix4, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde_json::Value;

use crate::geometry::depth_map::DepthMap;
use crate::geometry::ground::GroundOptions;
use crate::geometry::{Camera, CameraError, GroundPlane, Intrinsics, PixelAlignment};
use crate::io::npy::{read_npz_with, NpyError};
use crate::io::{open_regular, read_bounded};
use crate::kitti::gt::{project_velodyne, DepthSource, GtError, GtMode};
use crate::limits::{check_image_size, ImageSizeError, MAX_JSON_BYTES, MAX_LIDAR_COLUMNS, MAX_LIDAR_POINTS};

/// Names tried, in order, for the dataset index inside a dataset root (DGP's unit-test name, then
/// the DDAD download's).
pub const DATASET_INDEX_NAMES: [&str; 2] = ["scene_dataset_v1.0.json", "ddad.json"];
/// DDAD's native image size (width, height).
pub const DDAD_NATIVE_SIZE: (usize, usize) = (1936, 1216);
/// The evaluation size (width, height): height 192 (paper §4.5), width 320 inferred (a multiple of 32
/// near DDAD's aspect, and the width at which the τ rule gives the paper's 0.5 for h = 1.65 m).
pub const DDAD_EVAL_SIZE: (usize, usize) = (320, 192);
/// The cameras GeDepth evaluates: front, front-left, front-right, back.
pub const DDAD_EVAL_CAMERAS: [&str; 4] = ["CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_09"];

#[derive(Debug, thiserror::Error)]
pub enum DdadError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: invalid JSON: {source}")]
    Json { path: PathBuf, source: serde_json::Error },
    #[error("{path}: key `{key}`: {problem}")]
    Key { path: PathBuf, key: String, problem: String },
    #[error("{index}: {} scene file(s) listed but not found: {}", missing.len(), list_paths(missing))]
    MissingScenes { index: PathBuf, missing: Vec<PathBuf> },
    #[error("{path}: no dataset index here (looked for {})", DATASET_INDEX_NAMES.join(", "))]
    NoIndex { path: PathBuf },
    #[error("{path}: {what} file not found (listed in {listed_in})")]
    MissingFile { path: PathBuf, what: String, listed_in: PathBuf },
    #[error("{scene}: sample {sample} has no image of camera {camera:?} (it has: {})", available.join(", "))]
    NoSuchCamera { scene: PathBuf, sample: usize, camera: String, available: Vec<String> },
    #[error("{path}: {reason}")]
    Npz { path: PathBuf, reason: String },
    #[error(transparent)]
    Npy(#[from] NpyError),
    #[error("{path}: key `{key}`: {source}")]
    Camera { path: PathBuf, key: String, source: CameraError },
    #[error("camera {camera}: {source}")]
    Mount { camera: String, source: CameraError },
    #[error(transparent)]
    Gt(#[from] GtError),
    /// A requested image size beyond [`crate::limits`].
    #[error(transparent)]
    Size(#[from] ImageSizeError),
}

fn list_paths(paths: &[PathBuf]) -> String {
    paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
}

pub type Result<T, E = DdadError> = std::result::Result<T, E>;

// ------------------------------------------------------------------------------------------------
// JSON walking with key paths for error messages

/// A JSON value together with the file it came from and its key path, so that every error can
/// say where it is.
#[derive(Clone)]
struct Node<'a> {
    file: &'a Path,
    key: String,
    v: &'a Value,
}

fn describe(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}…", s.chars().take(60).collect::<String>())
    } else {
        s
    }
}

impl<'a> Node<'a> {
    fn root(file: &'a Path, v: &'a Value) -> Self {
        Self { file, key: String::new(), v }
    }

    fn err(&self, problem: impl Into<String>) -> DdadError {
        let key = if self.key.is_empty() { "<top level>".to_string() } else { self.key.clone() };
        DdadError::Key { path: self.file.to_path_buf(), key, problem: problem.into() }
    }

    fn wrong(&self, expected: &str) -> DdadError {
        self.err(format!("expected {expected}, got {}", describe(self.v)))
    }

    fn child_key(&self, k: &str) -> String {
        if self.key.is_empty() {
            k.to_string()
        } else {
            format!("{}.{k}", self.key)
        }
    }

    fn object(&self) -> Result<&'a serde_json::Map<String, Value>> {
        self.v.as_object().ok_or_else(|| self.wrong("an object"))
    }

    fn opt(&self, k: &str) -> Result<Option<Node<'a>>> {
        Ok(self.object()?.get(k).map(|v| Node { file: self.file, key: self.child_key(k), v }))
    }

    fn get(&self, k: &str) -> Result<Node<'a>> {
        self.opt(k)?.ok_or_else(|| Node { file: self.file, key: self.child_key(k), v: &Value::Null }.err("missing"))
    }

    fn items(&self) -> Result<Vec<Node<'a>>> {
        let a = self.v.as_array().ok_or_else(|| self.wrong("an array"))?;
        Ok(a.iter().enumerate().map(|(i, v)| Node { file: self.file, key: format!("{}[{i}]", self.key), v }).collect())
    }

    fn entries(&self) -> Result<Vec<(&'a str, Node<'a>)>> {
        Ok(self
            .object()?
            .iter()
            .map(|(k, v)| (k.as_str(), Node { file: self.file, key: self.child_key(k), v }))
            .collect())
    }

    fn str(&self) -> Result<&'a str> {
        self.v.as_str().ok_or_else(|| self.wrong("a string"))
    }

    fn f64(&self) -> Result<f64> {
        match self.v.as_f64() {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(self.wrong("a finite number")),
        }
    }

    /// A number that protobuf's JSON writer omits when it is 0 (pose and intrinsics leaves).
    fn f64_or_zero(&self, k: &str) -> Result<f64> {
        self.opt(k)?.map_or(Ok(0.0), |n| n.f64())
    }

    fn usize(&self) -> Result<usize> {
        self.v.as_u64().and_then(|x| usize::try_from(x).ok()).ok_or_else(|| self.wrong("a non-negative integer"))
    }

    /// A relative path below the directory it is resolved against (no absolute path, no `..`).
    fn rel_path(&self) -> Result<PathBuf> {
        let s = self.str()?;
        let p = PathBuf::from(s);
        if s.is_empty() || !p.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir)) {
            return Err(self.err(format!("expected a relative path inside the dataset, got {s:?}")));
        }
        Ok(p)
    }
}

/// Reads a DGP JSON file: a regular file of at most [`MAX_JSON_BYTES`].
fn read_json(path: &Path) -> Result<Value> {
    let bytes = read_bounded(path, MAX_JSON_BYTES, "a DGP JSON file")
        .map_err(|source| DdadError::Io { path: path.to_path_buf(), source })?;
    serde_json::from_slice(&bytes).map_err(|source| DdadError::Json { path: path.to_path_buf(), source })
}

/// A DGP pose `{rotation {qw, qx, qy, qz}, translation {x, y, z}}` as the isometry it maps with.
fn parse_pose(n: &Node) -> Result<Isometry3<f64>> {
    let r = n.get("rotation")?;
    let t = n.get("translation")?;
    let q = Quaternion::new(r.f64_or_zero("qw")?, r.f64_or_zero("qx")?, r.f64_or_zero("qy")?, r.f64_or_zero("qz")?);
    let norm = q.norm();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(
            r.err(format!("quaternion (qw, qx, qy, qz) = {:?} has norm {norm}, expected 1", q.coords.as_slice()))
        );
    }
    let rot = UnitQuaternion::from_quaternion(q);
    let tr = Translation3::new(t.f64_or_zero("x")?, t.f64_or_zero("y")?, t.f64_or_zero("z")?);
    Ok(Isometry3::from_parts(tr, rot))
}

// ------------------------------------------------------------------------------------------------
// Dataset index

/// The DGP dataset index (`scene_dataset_v1.0.json` / `ddad.json`): split id → scene JSON files.
/// Split ids are DGP's `DatasetSplit` numbers: "0" train, "1" val, "2" test.
#[derive(Clone, Debug)]
pub struct DdadDataset {
    /// The dataset root; scene filenames are relative to it.
    pub root: PathBuf,
    /// The index file that was read.
    pub index_path: PathBuf,
    /// Split id → scene JSON paths (root-joined) as listed, missing ones included.
    pub splits: BTreeMap<String, Vec<PathBuf>>,
    /// Listed scene files that do not exist, each once, in order of first listing.
    pub missing: Vec<PathBuf>,
}

impl DdadDataset {
    /// Reads the index at `root` (a dataset directory, or the index file itself). Listed scenes
    /// that are absent go to [`DdadDataset::missing`] (see [`DdadDataset::missing_warning`]).
    pub fn open(root: &Path) -> Result<Self> {
        let (root, index_path) = if root.is_file() {
            let dir = root.parent().map(Path::to_path_buf).unwrap_or_default();
            (dir, root.to_path_buf())
        } else {
            let found = DATASET_INDEX_NAMES.iter().map(|n| root.join(n)).find(|p| p.is_file());
            match found {
                Some(p) => (root.to_path_buf(), p),
                None => return Err(DdadError::NoIndex { path: root.to_path_buf() }),
            }
        };
        let json = read_json(&index_path)?;
        let top = Node::root(&index_path, &json);
        let mut splits = BTreeMap::new();
        let mut missing = Vec::new();
        let mut seen = HashSet::new();
        for (id, split) in top.get("scene_splits")?.entries()? {
            let mut files = Vec::new();
            for f in split.get("filenames")?.items()? {
                let path = root.join(f.rel_path()?);
                if seen.insert(path.clone()) && !path.is_file() {
                    missing.push(path.clone());
                }
                files.push(path);
            }
            splits.insert(id.to_string(), files);
        }
        Ok(Self { root, index_path, splits, missing })
    }

    /// [`DdadDataset::open`], but a listed scene that is absent is an error naming it.
    pub fn open_strict(root: &Path) -> Result<Self> {
        let ds = Self::open(root)?;
        if ds.missing.is_empty() {
            Ok(ds)
        } else {
            Err(DdadError::MissingScenes { index: ds.index_path, missing: ds.missing })
        }
    }

    /// A one-line warning naming the missing scene files, `None` when all are present.
    pub fn missing_warning(&self) -> Option<String> {
        (!self.missing.is_empty()).then(|| {
            format!(
                "warning: {}: {} listed scene file(s) not found, skipped: {}",
                self.index_path.display(),
                self.missing.len(),
                list_paths(&self.missing)
            )
        })
    }

    /// The scene files that exist, each once, in index order (all splits).
    pub fn scene_files(&self) -> Vec<PathBuf> {
        let mut seen = HashSet::new();
        let missing: HashSet<_> = self.missing.iter().collect();
        self.splits.values().flatten().filter(|p| !missing.contains(p) && seen.insert((*p).clone())).cloned().collect()
    }

    /// The existing scene files of split `id` ("0" train, "1" val, "2" test); empty if unknown.
    pub fn split_scene_files(&self, id: &str) -> Vec<PathBuf> {
        let missing: HashSet<_> = self.missing.iter().collect();
        self.splits.get(id).map_or_else(Vec::new, |v| v.iter().filter(|p| !missing.contains(p)).cloned().collect())
    }
}

// ------------------------------------------------------------------------------------------------
// Scene

/// One calibrated camera: intrinsics at the native image size and its mount on the vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct DdadCamera {
    /// `CAMERA_01`, …
    pub name: String,
    /// Pinhole intrinsics at the native size given by the scene's image datums (1936×1216).
    pub intrinsics: Intrinsics,
    /// Camera → vehicle: `X_vehicle = vehicle_from_cam · X_camera`.
    pub vehicle_from_cam: Isometry3<f64>,
}

impl DdadCamera {
    /// Vehicle → camera, the inverse of [`DdadCamera::vehicle_from_cam`].
    pub fn cam_from_vehicle(&self) -> Isometry3<f64> {
        self.vehicle_from_cam.inverse()
    }

    /// The camera centre's height above the vehicle-frame ground `z = 0`.
    pub fn height_m(&self) -> f64 {
        self.vehicle_from_cam.translation.vector.z
    }

    /// The optical axis (camera z) as a unit vector in the vehicle frame.
    pub fn optical_axis_vehicle(&self) -> Vector3<f64> {
        self.vehicle_from_cam.rotation * Vector3::z()
    }

    /// This camera as a [`Camera`]: native intrinsics and the vehicle-frame ground `z = 0`.
    pub fn camera(&self) -> Result<Camera> {
        Ok(Camera::with_plane(self.intrinsics, ground_plane(self)?))
    }
}

/// One timestamp of a scene: a LiDAR sweep and the camera images taken with it.
#[derive(Clone, Debug, PartialEq)]
pub struct DdadSample {
    /// Position in the scene's `samples` list.
    pub index: usize,
    /// The sample's `id.timestamp` (ISO 8601 text, as in the JSON).
    pub timestamp: String,
    /// Key of the calibration file (`calibration/<key>.json`).
    pub calibration_key: String,
    /// The LiDAR datum's sensor name (`LIDAR`).
    pub lidar_name: String,
    /// The sweep's `.npz` (not checked for existence until read).
    pub lidar_path: PathBuf,
    /// LiDAR sensor → vehicle (identity in DDAD).
    pub lidar_vehicle_from_sensor: Isometry3<f64>,
    /// The LiDAR datum's pose (sensor → world), when the datum has one.
    pub world_from_lidar: Option<Isometry3<f64>>,
    /// Camera name → image file (not checked for existence until asked for).
    pub images: BTreeMap<String, PathBuf>,
    /// Camera name → the image datum's pose (camera → world), for datums that have one. In the
    /// sample data `world_from_camera = world_from_lidar · vehicle_from_cam` exactly.
    pub world_from_camera: BTreeMap<String, Isometry3<f64>>,
    /// The scene JSON this sample comes from (for error messages).
    pub scene_path: PathBuf,
}

impl DdadSample {
    /// The image of `camera`, checked to exist: an error names the missing file.
    pub fn image_path(&self, camera: &str) -> Result<&Path> {
        let p = self.images.get(camera).ok_or_else(|| DdadError::NoSuchCamera {
            scene: self.scene_path.clone(),
            sample: self.index,
            camera: camera.to_string(),
            available: self.images.keys().cloned().collect(),
        })?;
        check_listed_file(p, &format!("{camera} image"), &self.scene_path)?;
        Ok(p)
    }

    /// The sweep's points in the vehicle frame (the LiDAR extrinsic applied).
    pub fn lidar_points_vehicle(&self) -> Result<Vec<[f64; 3]>> {
        check_listed_file(&self.lidar_path, &format!("{} point cloud", self.lidar_name), &self.scene_path)?;
        let mut pts = read_lidar_npz(&self.lidar_path)?;
        let t = &self.lidar_vehicle_from_sensor;
        if *t != Isometry3::identity() {
            for p in &mut pts {
                let q = t * nalgebra::Point3::new(p[0], p[1], p[2]);
                *p = [q.x, q.y, q.z];
            }
        }
        Ok(pts)
    }
}

/// A file a scene lists: missing is [`DdadError::MissingFile`], present but not a regular file
/// (a FIFO, a device) an I/O error naming it.
fn check_listed_file(path: &Path, what: &str, listed_in: &Path) -> Result<()> {
    if !path.exists() {
        return Err(DdadError::MissingFile {
            path: path.to_path_buf(),
            what: what.to_string(),
            listed_in: listed_in.into(),
        });
    }
    open_regular(path).map(drop).map_err(|source| DdadError::Io { path: path.to_path_buf(), source })
}

/// A DGP scene: its samples in order and its calibrated cameras.
#[derive(Clone, Debug)]
pub struct DdadScene {
    /// The scene JSON.
    pub path: PathBuf,
    /// The scene directory; datum filenames and `calibration/` are relative to it.
    pub dir: PathBuf,
    /// The calibration file all samples use.
    pub calibration_path: PathBuf,
    pub samples: Vec<DdadSample>,
    /// Camera name → camera, for every camera that has image datums in the scene.
    pub cameras: BTreeMap<String, DdadCamera>,
}

enum DatumKind {
    Image { filename: PathBuf, width: usize, height: usize, pose: Option<Isometry3<f64>> },
    PointCloud { filename: PathBuf, pose: Option<Isometry3<f64>> },
    Other,
}

struct Datum {
    name: String,
    key_path: String,
    kind: DatumKind,
}

fn parse_datum(n: &Node) -> Result<(String, Datum)> {
    let name = n.get("id")?.get("name")?.str()?.to_string();
    let key = n.get("key")?.str()?.to_string();
    let d = n.get("datum")?;
    let kind = if let Some(img) = d.opt("image")? {
        let filename = img.get("filename")?.rel_path()?;
        let width = img.get("width")?.usize()?;
        let height = img.get("height")?.usize()?;
        let pose = img.opt("pose")?.map(|p| parse_pose(&p)).transpose()?;
        DatumKind::Image { filename, width, height, pose }
    } else if let Some(pc) = d.opt("point_cloud")? {
        let filename = pc.get("filename")?.rel_path()?;
        let fmt = pc.get("point_format")?;
        let fields: Vec<&str> = fmt.items()?.iter().map(|f| f.str()).collect::<Result<_>>()?;
        if fields.len() < 3 || fields[..3] != ["X", "Y", "Z"] {
            return Err(fmt.err(format!("expected the columns to start with X, Y, Z, got {fields:?}")));
        }
        let pose = pc.opt("pose")?.map(|p| parse_pose(&p)).transpose()?;
        DatumKind::PointCloud { filename, pose }
    } else {
        DatumKind::Other
    };
    Ok((key, Datum { name, key_path: n.key.clone(), kind }))
}

/// Calibration file: sensor name → (extrinsic sensor → vehicle, intrinsics node key, fx, fy, cx, cy).
struct Calibration {
    path: PathBuf,
    sensors: HashMap<String, (Isometry3<f64>, String, [f64; 4])>,
}

fn read_calibration(path: &Path) -> Result<Calibration> {
    let json = read_json(path)?;
    let top = Node::root(path, &json);
    let names = top.get("names")?;
    let names_items = names.items()?;
    let ext = top.get("extrinsics")?.items()?;
    let intr = top.get("intrinsics")?.items()?;
    if ext.len() != names_items.len() || intr.len() != names_items.len() {
        return Err(names.err(format!(
            "{} names but {} extrinsics and {} intrinsics (the arrays are parallel)",
            names_items.len(),
            ext.len(),
            intr.len()
        )));
    }
    let mut sensors = HashMap::new();
    for ((n, e), k) in names_items.iter().zip(&ext).zip(&intr) {
        let name = n.str()?.to_string();
        let pose = parse_pose(e)?;
        let vals = [k.f64_or_zero("fx")?, k.f64_or_zero("fy")?, k.f64_or_zero("cx")?, k.f64_or_zero("cy")?];
        let skew = k.f64_or_zero("skew")?;
        if skew.abs() > 1e-9 * vals[0].abs().max(1.0) {
            return Err(k.get("skew")?.err(format!("non-zero skew {skew} is not supported")));
        }
        if sensors.insert(name.clone(), (pose, k.key.clone(), vals)).is_some() {
            return Err(n.err(format!("sensor {name:?} is listed twice")));
        }
    }
    Ok(Calibration { path: path.to_path_buf(), sensors })
}

impl DdadScene {
    /// Parses a scene JSON and its calibration; images and sweeps are not opened.
    pub fn load(path: &Path) -> Result<Self> {
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let json = read_json(path)?;
        let top = Node::root(path, &json);

        let mut datums: HashMap<String, Datum> = HashMap::new();
        for d in top.get("data")?.items()? {
            let (key, datum) = parse_datum(&d)?;
            if datums.contains_key(&key) {
                return Err(d.get("key")?.err(format!("duplicate datum key {key:?}")));
            }
            datums.insert(key, datum);
        }

        let sample_nodes = top.get("samples")?.items()?;
        let mut calib: Option<(String, Calibration)> = None;
        let mut samples = Vec::with_capacity(sample_nodes.len());
        // Camera name → native image size, checked to agree across datums.
        let mut sizes: BTreeMap<String, (usize, usize, String)> = BTreeMap::new();
        for (index, s) in sample_nodes.iter().enumerate() {
            let timestamp = s.get("id")?.get("timestamp")?.str()?.to_string();
            let ck = s.get("calibration_key")?;
            let calibration_key = ck.str()?.to_string();
            match &calib {
                None => {
                    let name = Path::new(&calibration_key);
                    if calibration_key.is_empty() || name.components().count() != 1 || name.is_absolute() {
                        return Err(ck.err(format!("not a calibration key: {calibration_key:?}")));
                    }
                    let p = dir.join("calibration").join(format!("{calibration_key}.json"));
                    check_listed_file(&p, "calibration", path)?;
                    calib = Some((calibration_key.clone(), read_calibration(&p)?));
                }
                Some((k, _)) if *k != calibration_key => {
                    return Err(ck.err(format!(
                        "sample uses calibration {calibration_key:?} but an earlier one uses {k:?}; \
                         one calibration per scene is supported"
                    )));
                }
                Some(_) => {}
            }
            let cal = &calib.as_ref().expect("set above").1;

            let mut lidar: Option<(String, PathBuf, Option<Isometry3<f64>>)> = None;
            let mut images = BTreeMap::new();
            let mut world_from_camera = BTreeMap::new();
            let datum_keys = s.get("datum_keys")?;
            for dk in datum_keys.items()? {
                let key = dk.str()?;
                let datum = datums.get(key).ok_or_else(|| dk.err(format!("no datum in `data` has key {key:?}")))?;
                match &datum.kind {
                    DatumKind::Image { filename, width, height, pose } => {
                        let (w, h, at) =
                            sizes.entry(datum.name.clone()).or_insert((*width, *height, datum.key_path.clone()));
                        if (*w, *h) != (*width, *height) {
                            return Err(DdadError::Key {
                                path: path.to_path_buf(),
                                key: format!("{}.datum.image", datum.key_path),
                                problem: format!("{} image is {width}x{height} but {at} says {w}x{h}", datum.name),
                            });
                        }
                        if images.insert(datum.name.clone(), dir.join(filename)).is_some() {
                            return Err(dk.err(format!("second {} image in one sample", datum.name)));
                        }
                        if let Some(pose) = pose {
                            world_from_camera.insert(datum.name.clone(), *pose);
                        }
                    }
                    DatumKind::PointCloud { filename, pose } => {
                        if let Some((other, ..)) = &lidar {
                            return Err(dk.err(format!(
                                "second point cloud ({}) in one sample, after {other}; one LiDAR per sample is supported",
                                datum.name
                            )));
                        }
                        lidar = Some((datum.name.clone(), dir.join(filename), *pose));
                    }
                    DatumKind::Other => {}
                }
            }
            let (lidar_name, lidar_path, world_from_lidar) =
                lidar.ok_or_else(|| datum_keys.err("no point_cloud datum in this sample"))?;
            let lidar_vehicle_from_sensor =
                cal.sensors.get(&lidar_name).map(|c| c.0).ok_or_else(|| sensor_missing(cal, &lidar_name))?;
            samples.push(DdadSample {
                index,
                timestamp,
                calibration_key,
                lidar_name,
                lidar_path,
                lidar_vehicle_from_sensor,
                world_from_lidar,
                images,
                world_from_camera,
                scene_path: path.to_path_buf(),
            });
        }

        let calibration_path = calib.as_ref().map(|c| c.1.path.clone()).unwrap_or_default();
        let mut cameras = BTreeMap::new();
        if let Some((_, cal)) = &calib {
            for (name, (w, h, _)) in &sizes {
                let (pose, key, [fx, fy, cx, cy]) = cal.sensors.get(name).ok_or_else(|| sensor_missing(cal, name))?;
                let intrinsics = Intrinsics::new(*fx, *fy, *cx, *cy, *w, *h).map_err(|source| DdadError::Camera {
                    path: cal.path.clone(),
                    key: key.clone(),
                    source,
                })?;
                cameras.insert(name.clone(), DdadCamera { name: name.clone(), intrinsics, vehicle_from_cam: *pose });
            }
        }
        Ok(Self { path: path.to_path_buf(), dir, calibration_path, samples, cameras })
    }

    /// The camera `name`, or an error listing the calibrated ones.
    pub fn camera(&self, name: &str) -> Result<&DdadCamera> {
        self.cameras.get(name).ok_or_else(|| DdadError::Key {
            path: self.calibration_path.clone(),
            key: "names".into(),
            problem: format!(
                "no calibrated camera {name:?} with images in {} (have: {})",
                self.path.display(),
                self.cameras.keys().cloned().collect::<Vec<_>>().join(", ")
            ),
        })
    }
}

fn sensor_missing(cal: &Calibration, name: &str) -> DdadError {
    let mut have: Vec<_> = cal.sensors.keys().cloned().collect();
    have.sort();
    DdadError::Key {
        path: cal.path.clone(),
        key: "names".into(),
        problem: format!("no sensor {name:?} (have: {})", have.join(", ")),
    }
}

// ------------------------------------------------------------------------------------------------
// LiDAR

/// The X, Y, Z columns of a DDAD LiDAR sweep (`.npz` key `data`, float N×4 `X Y Z INTENSITY`),
/// in the LiDAR sensor frame — which in DDAD is the vehicle frame (identity extrinsic). The
/// shape and dtype are checked on the array's header, before its data is decompressed: at most
/// [`MAX_LIDAR_POINTS`] points of 3 to [`MAX_LIDAR_COLUMNS`] float columns.
pub fn read_lidar_npz(path: &Path) -> Result<Vec<[f64; 3]>> {
    let bad = |reason: String| NpyError::Npz { path: path.to_path_buf(), reason };
    let a = read_npz_with(path, "data", MAX_LIDAR_POINTS * MAX_LIDAR_COLUMNS, |h| {
        let [n, c] = h.shape[..] else {
            return Err(bad(format!("array \"data\": expected shape (N, 4) (X, Y, Z, INTENSITY), got {:?}", h.shape)));
        };
        if !(3..=MAX_LIDAR_COLUMNS).contains(&c) {
            return Err(bad(format!(
                "array \"data\": expected shape (N, 4) (X, Y, Z, INTENSITY; 3 to {MAX_LIDAR_COLUMNS} columns), got {:?}",
                h.shape
            )));
        }
        if n > MAX_LIDAR_POINTS {
            return Err(NpyError::TooLarge {
                path: path.to_path_buf(),
                reason: format!(
                    "array \"data\" of shape {:?} has {n} points, over the limit of {MAX_LIDAR_POINTS} a sweep",
                    h.shape
                ),
            });
        }
        if h.descr != "<f8" && h.descr != "<f4" {
            return Err(bad(format!("array \"data\": expected float64 or float32, got dtype {:?}", h.descr)));
        }
        Ok(())
    })?;
    let cols = a.shape[1];
    Ok(a.data.chunks_exact(cols).map(|r| [r[0], r[1], r[2]]).collect())
}

// ------------------------------------------------------------------------------------------------
// Ground truth and ground prior

/// Sparse depth GT: vehicle-frame points projected into `camera` at `width`×`height` (its native
/// intrinsics resized with GroCo's convention, as the prior of [`ground_prior_for`]). Camera z-depth, points with z ≤ 0 dropped,
/// pixel `round(u), round(v)` (integer pixel centres), nearest point per pixel — groco's
/// corrected KITTI projection ([`GtMode::Exact`]).
pub fn project_lidar(
    points_vehicle: &[[f64; 3]],
    camera: &DdadCamera,
    width: usize,
    height: usize,
) -> Result<DepthMap> {
    check_image_size(width, height, "DDAD ground-truth size")?;
    let k = camera.intrinsics.resized(width, height, PixelAlignment::Groco);
    let m = image_from_vehicle(camera, &k);
    let pts: Vec<[f32; 4]> = points_vehicle.iter().map(|p| [p[0] as f32, p[1] as f32, p[2] as f32, 0.0]).collect();
    Ok(project_velodyne(&m, &pts, (width, height), GtMode::Exact, DepthSource::CameraZ)?)
}

/// `K·[R|t]` vehicle → pixels (`[u·z, v·z, z, 1]`) for intrinsics `k` of `camera`.
pub fn image_from_vehicle(camera: &DdadCamera, k: &Intrinsics) -> Matrix4<f64> {
    let mut kk = Matrix4::identity();
    kk.fixed_view_mut::<3, 3>(0, 0).copy_from(&k.matrix());
    kk * camera.cam_from_vehicle().to_homogeneous()
}

/// The vehicle-frame ground `z = 0` in `camera`'s frame: normal `R_cam←vehicle·(0, 0, −1)`
/// (pointing down), height = the camera centre's vehicle z. Errors when the camera is not above it.
pub fn ground_plane(camera: &DdadCamera) -> Result<GroundPlane> {
    let normal = camera.vehicle_from_cam.rotation.inverse() * Vector3::new(0.0, 0.0, -1.0);
    GroundPlane::new(normal, camera.height_m())
        .map_err(|source| DdadError::Mount { camera: camera.name.clone(), source })
}

/// The GroCo ground prior G of `camera` at `width`×`height` (intrinsics scaled from native with
/// GroCo's convention, as its DDAD evaluation does).
pub fn ground_prior_for(camera: &DdadCamera, width: usize, height: usize, opts: &GroundOptions) -> Result<DepthMap> {
    check_image_size(width, height, "DDAD ground-prior size")?;
    let cam = camera.camera()?;
    let k = cam.intrinsics_at(width, height, PixelAlignment::Groco);
    Ok(cam.ground_prior(&k, &Matrix3::identity(), opts))
}

/// A short human summary of a scene's cameras (height, where the optical axis points).
pub fn describe_cameras(scene: &DdadScene) -> String {
    let mut s = String::new();
    for c in scene.cameras.values() {
        let a = c.optical_axis_vehicle();
        let k = &c.intrinsics;
        let _ = writeln!(
            s,
            "{}: {}x{} fx {:.1} fy {:.1} cx {:.1} cy {:.1}; height {:.3} m; optical axis (vehicle) [{:.3}, {:.3}, {:.3}], yaw {:.1}°",
            c.name,
            k.width,
            k.height,
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            c.height_m(),
            a.x,
            a.y,
            a.z,
            a.y.atan2(a.x).to_degrees()
        );
    }
    s
}
