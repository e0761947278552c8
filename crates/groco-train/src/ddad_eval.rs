//! DDAD evaluation in TRI's DGP layout (spec §5.5, paper Table 5): one row of metrics per camera.
//!
//! Protocol: the camera image resized (PIL-exact antialiased bilinear, as the KITTI loader) to the
//! network size (default [`DDAD_EVAL_SIZE`] = 320×192, any multiple of 32), the GroCo ground
//! prior of that camera from the vehicle-frame plane `z = 0` at the network size
//! ([`ground_prior_for`], zeroed beyond [`GROCO_MAX_DEPTH_M`]), GT = the sample's LiDAR projected
//! into the camera at its native size ([`project_lidar`]), the prediction resized bilinearly to
//! the GT size, mask `min_depth < gt < max_depth` (default `1e-3 < gt < 80`), no crop and no
//! median scaling ([`EvalOptions::default`]); the mean over images per camera.
//!
//! The work is split in two: [`plan_ddad`] reads the index and scene JSONs and checks which
//! images exist (cheap; its warnings can be printed before the model runs), and
//! [`DdadPlan::run`] streams over the samples in batches — per batch, each sweep is read once and
//! projected into every camera, native-size GT maps are dropped as soon as they are evaluated.
//! The network is a closure ([`DdadPredictor`]) so that tests run without a trained model;
//! [`model_predictor`] wraps [`Model::predict`].

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use groco_core::ddad::{
    ground_prior_for, project_lidar, DdadCamera, DdadDataset, DdadError, DdadScene, DDAD_EVAL_CAMERAS, DDAD_EVAL_SIZE,
};
use groco_core::eval::metrics::{
    evaluate_image, median_in_place, summarize, DepthMetrics, EvalOptions, EvalSummary, ImageEval, MetricsError,
};
use groco_core::eval::scale::mean_finite;
use groco_core::geometry::ground::{GroundOptions, GROCO_MAX_DEPTH_M};
use groco_core::geometry::{ImageF32, Rgb8};
use groco_core::io::image::{read_image_rgb8, resize_rgb8_antialiased, ImageError};
use groco_core::DepthMap;
use groco_nn::depth_net::{DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
use serde::Serialize;
use tch::{Kind, Tensor};

use crate::model::{Model, ModelError};

/// Errors of a DDAD evaluation; each names the scene, sample, camera or file at fault.
#[derive(Debug, thiserror::Error)]
pub enum DdadEvalError {
    #[error(transparent)]
    Ddad(#[from] DdadError),
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error("{path}: image is {width}x{height} but {scene} gives camera {camera} as {native_width}x{native_height}")]
    ImageSize {
        path: PathBuf,
        width: usize,
        height: usize,
        scene: PathBuf,
        camera: String,
        native_width: usize,
        native_height: usize,
    },
    #[error("camera {camera:?} is not calibrated (with images) in {scene} (it has: {})", available.join(", "))]
    UnknownCamera { camera: String, scene: PathBuf, available: Vec<String> },
    #[error("not a DDAD camera: {0:?} (expected CAMERA_XX, a number such as 01 or 5, or front, front_left, front_right, back)")]
    BadCameraName(String),
    #[error("{index}: split {split:?} is not in the index (it has: {})", available.join(", "))]
    UnknownSplit { index: PathBuf, split: String, available: Vec<String> },
    #[error("{index}: no sample to evaluate ({reason})")]
    NoSamples { index: PathBuf, reason: String },
    #[error("none of the cameras {} has an image file in the {samples} sample(s) selected{}", cameras.join(", "), example.as_ref().map(|p| format!(" (e.g. {} is missing)", p)).unwrap_or_default())]
    NoImages { cameras: Vec<String>, samples: usize, example: Option<String> },
    #[error("image {image}: {source}")]
    Metrics {
        image: String,
        #[source]
        source: MetricsError,
    },
    #[error("the predictor returned {got} prediction(s) for a batch of {expected} ({camera})")]
    PredictorCount { got: usize, expected: usize, camera: String },
    #[error("predictor input: {0}")]
    PredictorInput(String),
    #[error("invalid DDAD evaluation options: {0}")]
    Options(String),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("model output: {0}")]
    Tensor(#[from] groco_nn::TensorMapError),
}

/// What to evaluate and how. `Default`: the four Table 5 cameras, the DGP val split ("1"),
/// 320×192, `1e-3 < gt < 80` without median scaling, batches of 4, all samples, missing images
/// skipped with a warning.
#[derive(Clone, Debug, Serialize)]
pub struct DdadEvalOptions {
    /// Camera names (`CAMERA_01`, …), in table order; see [`parse_camera_list`].
    pub cameras: Vec<String>,
    /// DGP split id ("0" train, "1" val, "2" test); `None` = every scene of the index.
    pub split: Option<String>,
    /// Network input width (px); a positive multiple of 32.
    pub width: usize,
    /// Network input height (px); a positive multiple of 32 (the paper: 192).
    pub height: usize,
    /// Metric protocol (mask, clamp, optional median scaling, crop).
    pub eval: EvalOptions,
    /// Images per predictor call.
    pub batch_size: usize,
    /// Use at most this many samples (timestamps), in index order (0 = all).
    pub max_samples: usize,
    /// A listed image whose file is absent (or a sample without a datum of the camera) is counted
    /// in [`CameraReport::skipped`] with one warning per camera, instead of being an error.
    pub skip_missing_images: bool,
}

impl Default for DdadEvalOptions {
    fn default() -> Self {
        DdadEvalOptions {
            cameras: DDAD_EVAL_CAMERAS.iter().map(|c| c.to_string()).collect(),
            split: Some("1".into()),
            width: DDAD_EVAL_SIZE.0,
            height: DDAD_EVAL_SIZE.1,
            eval: EvalOptions::default(),
            batch_size: 4,
            max_samples: 0,
            skip_missing_images: true,
        }
    }
}

impl DdadEvalOptions {
    /// Checks the sizes, the camera list and the metric options.
    pub fn validate(&self) -> Result<(), DdadEvalError> {
        let ok = |x: usize| x > 0 && x.is_multiple_of(32);
        if !ok(self.width) || !ok(self.height) {
            return Err(DdadEvalError::Options(format!(
                "evaluation size {}x{}: width and height must be positive multiples of 32",
                self.width, self.height
            )));
        }
        groco_core::check_image_size(self.width, self.height, "evaluation size")
            .map_err(|e| DdadEvalError::Options(e.to_string()))?;
        if self.cameras.is_empty() {
            return Err(DdadEvalError::Options("no camera requested".into()));
        }
        for (i, c) in self.cameras.iter().enumerate() {
            if self.cameras[..i].contains(c) {
                return Err(DdadEvalError::Options(format!("camera {c} is requested twice")));
            }
        }
        self.eval.validate().map_err(|e| DdadEvalError::Options(e.to_string()))
    }
}

/// One camera's result: the Table 5 metrics and what explains them.
#[derive(Clone, Debug, Serialize)]
pub struct CameraReport {
    /// `CAMERA_XX`.
    pub camera: String,
    /// Mean over images of the metrics, plus the per-image values (names
    /// `<scene dir>/<camera>/<image file stem>`).
    pub summary: EvalSummary,
    /// Median over images of `median(gt) / median(pred)` on the masked pixels, prediction not
    /// scaled (1 = metric scale right).
    pub ratio_median: f64,
    /// Mean over images of the predictor's mean attention α' (NaN when it gives none).
    pub mean_attention: f64,
    /// Mean over images of the camera height above the vehicle-frame ground (m).
    pub height_m: f64,
    /// Selected samples whose image of this camera was absent (skipped).
    pub skipped: usize,
}

impl CameraReport {
    /// Number of images evaluated.
    pub fn images(&self) -> usize {
        self.summary.per_image.len()
    }
}

/// The result of [`DdadPlan::run`]: one report per camera with images (in the requested order).
#[derive(Clone, Debug, Serialize)]
pub struct DdadEvalReport {
    /// One report per camera with at least one image, in the requested order.
    pub cameras: Vec<CameraReport>,
    /// Requested cameras without any image file in the selected samples (not in the table).
    pub left_out: Vec<String>,
    /// The plan's warnings (missing scenes, missing images).
    pub warnings: Vec<String>,
    /// Samples selected (before per-camera skipping).
    pub samples: usize,
    /// The options used.
    pub options: DdadEvalOptions,
}

impl DdadEvalReport {
    /// Pretty JSON of the whole report (per-camera summaries with per-image values).
    pub fn to_json(&self) -> String {
        // Plain structs of numbers, strings and options: serialising cannot fail.
        serde_json::to_string_pretty(self).expect("DdadEvalReport serialises to JSON")
    }
}

/// One model prediction at (any size; normally) the network size.
#[derive(Clone, Debug)]
pub struct DdadPrediction {
    /// Fused metric depth (m).
    pub depth_m: DepthMap,
    /// Mean attention α' over the image; NaN when the model has none (Monodepth2 baseline).
    pub mean_attention: f64,
}

/// The network as a closure: RGB8 images at the network size and their ground priors (m, same
/// size, 0 = no ground) in, one prediction per image out.
pub trait DdadPredictor: FnMut(&[Rgb8], &[DepthMap]) -> Result<Vec<DdadPrediction>, DdadEvalError> {}
impl<F: FnMut(&[Rgb8], &[DepthMap]) -> Result<Vec<DdadPrediction>, DdadEvalError>> DdadPredictor for F {}

/// `"01,05,06,09"` → `CAMERA_01, …`. Each item may be `CAMERA_XX` (any case), a number (`1`,
/// `01`) or one of `front`, `front_left`, `front_right`, `back` (`-` or `_`).
pub fn parse_camera_list(text: &str) -> Result<Vec<String>, DdadEvalError> {
    text.split(',').map(str::trim).filter(|s| !s.is_empty()).map(camera_name).collect()
}

/// One item of [`parse_camera_list`].
pub fn camera_name(item: &str) -> Result<String, DdadEvalError> {
    let bad = || DdadEvalError::BadCameraName(item.to_string());
    let lower = item.trim().to_ascii_lowercase().replace('-', "_");
    let number = match lower.as_str() {
        "front" => Some(1),
        "front_left" => Some(5),
        "front_right" => Some(6),
        "back" => Some(9),
        s => {
            let digits = s.strip_prefix("camera_").unwrap_or(s);
            if digits.is_empty() || digits.len() > 2 || !digits.bytes().all(|b| b.is_ascii_digit()) {
                return Err(bad());
            }
            digits.parse::<u32>().ok()
        }
    };
    number.filter(|n| *n > 0).map(|n| format!("CAMERA_{n:02}")).ok_or_else(bad)
}

/// The Table 5 label of a camera: Front / Front-left / Front-right / Back, else its id.
pub fn camera_label(camera: &str) -> &str {
    match camera {
        "CAMERA_01" => "Front",
        "CAMERA_05" => "Front-left",
        "CAMERA_06" => "Front-right",
        "CAMERA_09" => "Back",
        other => other,
    }
}

/// Paper Table 5 as Markdown: `| Cam | AbsRel | SqRel | RMSE | RMSElog | δ1 | δ2 | δ3 |`, one row
/// per camera (3 decimals) and a `Mean` row = the unweighted mean over the cameras' rows.
pub fn table5(reports: &[CameraReport]) -> String {
    let mut s = String::from("| Cam | AbsRel | SqRel | RMSE | RMSElog | δ1 | δ2 | δ3 |\n|---|");
    s.push_str(&"---:|".repeat(7));
    s.push('\n');
    let row = |s: &mut String, label: &str, m: &DepthMetrics| {
        let _ = write!(s, "| {label} |");
        for v in m.to_array() {
            let _ = write!(s, " {v:.3} |");
        }
        s.push('\n');
    };
    for r in reports {
        row(&mut s, camera_label(&r.camera), &r.summary.mean);
    }
    let means: Vec<DepthMetrics> = reports.iter().map(|r| r.summary.mean).collect();
    if let Ok(mean) = DepthMetrics::mean(&means) {
        row(&mut s, "Mean", &mean);
    }
    s
}

/// One line per camera with what the table does not show: images, skipped, scale ratio,
/// attention, camera height.
pub fn camera_details(reports: &[CameraReport]) -> String {
    let mut s = String::new();
    for r in reports {
        let _ = writeln!(
            s,
            "{} ({}): {} images, {} skipped; ratio median(gt)/median(pred) {:.3}; mean attention {:.3}; camera height {:.3} m",
            camera_label(&r.camera),
            r.camera,
            r.images(),
            r.skipped,
            r.ratio_median,
            r.mean_attention,
            r.height_m
        );
    }
    s
}

/// A selected sample: indices into [`DdadPlan::scenes`] and that scene's `samples`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleRef {
    /// Index into [`DdadPlan::scenes`].
    pub scene: usize,
    /// Index into that scene's `samples`.
    pub sample: usize,
}

/// A requested camera and which selected samples have its image.
#[derive(Clone, Debug)]
pub struct PlannedCamera {
    /// `CAMERA_XX`.
    pub camera: String,
    /// Per entry of [`DdadPlan::samples`]: the image file exists.
    pub present: Vec<bool>,
    /// Samples without the image (listed-but-absent file or no datum).
    pub skipped: usize,
    /// The first absent image (path, or a description when the sample has no datum).
    pub first_missing: Option<String>,
}

impl PlannedCamera {
    /// Number of images to evaluate.
    pub fn images(&self) -> usize {
        self.present.iter().filter(|p| **p).count()
    }
}

/// What [`plan_ddad`] found: the scenes (JSON parsed, no image or sweep read), the selected
/// samples and, per camera, which images exist.
#[derive(Clone, Debug)]
pub struct DdadPlan {
    /// The (validated) options.
    pub options: DdadEvalOptions,
    /// The dataset index that was read.
    pub index_path: PathBuf,
    /// The selected scenes that were loaded, in index order.
    pub scenes: Vec<DdadScene>,
    /// The selected samples, in index then time order (at most `max_samples`).
    pub samples: Vec<SampleRef>,
    /// The requested cameras, in the requested order.
    pub cameras: Vec<PlannedCamera>,
    /// Missing scenes, cameras with missing images, cameras left out: one line each.
    pub warnings: Vec<String>,
}

/// Reads the index at `root` and the selected scenes, checks every requested camera is
/// calibrated in every scene, and finds which images exist. Errors: no index (naming `root`),
/// an unknown split, no sample, a camera not calibrated (naming camera and scene), a missing
/// image without `skip_missing_images` (naming the file), no image at all for any camera.
pub fn plan_ddad(root: &Path, opts: &DdadEvalOptions) -> Result<DdadPlan, DdadEvalError> {
    opts.validate()?;
    let ds = DdadDataset::open(root)?;
    let mut warnings: Vec<String> = ds.missing_warning().into_iter().collect();
    let files = match &opts.split {
        Some(id) => {
            if !ds.splits.contains_key(id) {
                return Err(DdadEvalError::UnknownSplit {
                    index: ds.index_path.clone(),
                    split: id.clone(),
                    available: ds.splits.keys().cloned().collect(),
                });
            }
            ds.split_scene_files(id)
        }
        None => ds.scene_files(),
    };
    if files.is_empty() {
        let which = opts.split.as_ref().map_or_else(|| "the index".to_string(), |s| format!("split {s:?}"));
        return Err(DdadEvalError::NoSamples {
            index: ds.index_path.clone(),
            reason: format!("no scene file of {which} exists"),
        });
    }

    let mut scenes = Vec::new();
    let mut samples = Vec::new();
    let limit = if opts.max_samples > 0 { opts.max_samples } else { usize::MAX };
    for f in &files {
        if samples.len() >= limit {
            break;
        }
        let scene = DdadScene::load(f)?;
        for cam in &opts.cameras {
            if !scene.cameras.contains_key(cam) {
                return Err(DdadEvalError::UnknownCamera {
                    camera: cam.clone(),
                    scene: scene.path.clone(),
                    available: scene.cameras.keys().cloned().collect(),
                });
            }
        }
        let si = scenes.len();
        for k in 0..scene.samples.len().min(limit - samples.len()) {
            samples.push(SampleRef { scene: si, sample: k });
        }
        scenes.push(scene);
    }
    if samples.is_empty() {
        return Err(DdadEvalError::NoSamples {
            index: ds.index_path.clone(),
            reason: format!("the {} scene(s) selected have no samples", scenes.len()),
        });
    }

    let mut cameras = Vec::new();
    for cam in &opts.cameras {
        let mut planned = PlannedCamera { camera: cam.clone(), present: Vec::new(), skipped: 0, first_missing: None };
        for r in &samples {
            let smp = &scenes[r.scene].samples[r.sample];
            match smp.image_path(cam) {
                Ok(_) => planned.present.push(true),
                Err(e) if opts.skip_missing_images => {
                    planned.present.push(false);
                    planned.skipped += 1;
                    if planned.first_missing.is_none() {
                        planned.first_missing = Some(match (&e, smp.images.get(cam)) {
                            (DdadError::MissingFile { path, .. }, _) | (_, Some(path)) => path.display().to_string(),
                            _ => format!("{} sample {} ({})", smp.scene_path.display(), smp.index, e),
                        });
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
        let n = samples.len();
        let first = planned.first_missing.as_deref().unwrap_or("");
        if planned.skipped == n {
            warnings.push(format!(
                "warning: {cam}: no image file in the {n} selected sample(s) (e.g. {first}); camera left out"
            ));
        } else if planned.skipped > 0 {
            warnings.push(format!(
                "warning: {cam}: {} of {n} selected sample(s) have no image file (first: {first}); skipped",
                planned.skipped
            ));
        }
        cameras.push(planned);
    }
    if cameras.iter().all(|c| c.images() == 0) {
        return Err(DdadEvalError::NoImages {
            cameras: opts.cameras.clone(),
            samples: samples.len(),
            example: cameras.iter().find_map(|c| c.first_missing.clone()),
        });
    }
    Ok(DdadPlan { options: opts.clone(), index_path: ds.index_path, scenes, samples, cameras, warnings })
}

/// [`plan_ddad`] then [`DdadPlan::run`].
pub fn evaluate_ddad(
    root: &Path,
    opts: &DdadEvalOptions,
    predict: impl DdadPredictor,
    progress: impl FnMut(usize, usize),
) -> Result<DdadEvalReport, DdadEvalError> {
    plan_ddad(root, opts)?.run(predict, progress)
}

/// `f` over `items` on up to `available_parallelism` scoped threads, results in input order.
fn par_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(items.len());
    if threads <= 1 {
        return items.iter().map(f).collect();
    }
    let f = &f;
    let mut parts: Vec<Vec<(usize, R)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| s.spawn(move || (t..items.len()).step_by(threads).map(|i| (i, f(&items[i]))).collect::<Vec<_>>()))
            .collect();
        // A worker only panics on a bug; re-raise it here.
        handles.into_iter().map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    let mut out: Vec<(usize, R)> = parts.drain(..).flatten().collect();
    out.sort_by_key(|(i, _)| *i);
    out.into_iter().map(|(_, r)| r).collect()
}

/// Per-camera accumulation while running.
struct CameraAcc {
    per_image: Vec<(String, ImageEval)>,
    ratios: Vec<f64>,
    attention: Vec<f64>,
    heights: Vec<f64>,
}

/// The unscaled ratio `median(gt) / median(pred)` on the masked pixels of an image (NaN when
/// degenerate), through the metrics' own mask.
fn scale_ratio(gt: &DepthMap, pred_gt: &DepthMap, eval: &EvalOptions, done: &ImageEval) -> f64 {
    if let Some(r) = done.ratio {
        return r;
    }
    let o = EvalOptions { median_scaling: true, ..*eval };
    evaluate_image(gt, pred_gt, &o).ok().and_then(|e| e.ratio).unwrap_or(f64::NAN)
}

impl DdadPlan {
    /// Number of (sample, camera) images that [`DdadPlan::run`] evaluates.
    pub fn images(&self) -> usize {
        self.cameras.iter().map(PlannedCamera::images).sum()
    }

    fn image_name(&self, r: SampleRef, camera: &str) -> String {
        let scene = &self.scenes[r.scene];
        let smp = &scene.samples[r.sample];
        let dir = scene.dir.file_name().map_or_else(|| scene.dir.display().to_string(), |d| d.to_string_lossy().into());
        let stem = smp
            .images
            .get(camera)
            .and_then(|p| p.file_stem())
            .map_or_else(|| format!("sample{}", smp.index), |s| s.to_string_lossy().into_owned());
        format!("{dir}/{camera}/{stem}")
    }

    /// The network input of one image: read, size-checked against the calibration, resized.
    fn network_image(&self, r: SampleRef, cam: &DdadCamera) -> Result<Rgb8, DdadEvalError> {
        let scene = &self.scenes[r.scene];
        let path = scene.samples[r.sample].image_path(&cam.name)?;
        let img = read_image_rgb8(path)?;
        let (nw, nh) = (cam.intrinsics.width, cam.intrinsics.height);
        if (img.width, img.height) != (nw, nh) {
            return Err(DdadEvalError::ImageSize {
                path: path.to_path_buf(),
                width: img.width,
                height: img.height,
                scene: scene.path.clone(),
                camera: cam.name.clone(),
                native_width: nw,
                native_height: nh,
            });
        }
        Ok(resize_rgb8_antialiased(&img, self.options.width, self.options.height))
    }

    /// Runs `predict` over every planned image in batches of `batch_size` samples and evaluates
    /// it against the projected LiDAR. `progress(done, total)` is called after every batch
    /// (images). Any error (unreadable image or sweep, a GT without valid pixel, a predictor
    /// failure) stops the run and names the image.
    pub fn run(
        &self,
        mut predict: impl DdadPredictor,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<DdadEvalReport, DdadEvalError> {
        let o = &self.options;
        let total = self.images();
        let ground_opts = GroundOptions { max_depth_m: Some(GROCO_MAX_DEPTH_M), flip: false };
        let mut grounds: HashMap<(usize, String), DepthMap> = HashMap::new();
        let mut accs: Vec<CameraAcc> = self
            .cameras
            .iter()
            .map(|_| CameraAcc {
                per_image: Vec::new(),
                ratios: Vec::new(),
                attention: Vec::new(),
                heights: Vec::new(),
            })
            .collect();
        let mut done = 0usize;
        let batch = o.batch_size.max(1);
        let positions: Vec<usize> = (0..self.samples.len()).collect();
        for chunk in positions.chunks(batch) {
            // Each sweep of the batch once, shared by the cameras (only for samples with an image).
            let wanted: Vec<usize> =
                chunk.iter().copied().filter(|&i| self.cameras.iter().any(|c| c.present[i])).collect();
            let loaded = par_map(&wanted, |&i| {
                let r = self.samples[i];
                self.scenes[r.scene].samples[r.sample].lidar_points_vehicle()
            });
            let mut points: HashMap<usize, Vec<[f64; 3]>> = HashMap::new();
            for (i, p) in wanted.iter().zip(loaded) {
                points.insert(*i, p?);
            }

            for (ci, planned) in self.cameras.iter().enumerate() {
                let items: Vec<usize> = chunk.iter().copied().filter(|&i| planned.present[i]).collect();
                if items.is_empty() {
                    continue;
                }
                let cam_of = |i: usize| -> &DdadCamera {
                    // Checked in plan_ddad: every scene calibrates every requested camera.
                    &self.scenes[self.samples[i].scene].cameras[&planned.camera]
                };
                let images: Vec<Rgb8> = par_map(&items, |&i| self.network_image(self.samples[i], cam_of(i)))
                    .into_iter()
                    .collect::<Result<_, _>>()?;
                let mut ground_batch = Vec::with_capacity(items.len());
                for &i in &items {
                    let key = (self.samples[i].scene, planned.camera.clone());
                    if !grounds.contains_key(&key) {
                        let g = ground_prior_for(cam_of(i), o.width, o.height, &ground_opts)?;
                        grounds.insert(key.clone(), g);
                    }
                    ground_batch.push(grounds[&key].clone());
                }
                let preds = predict(&images, &ground_batch)?;
                drop(images);
                if preds.len() != items.len() {
                    return Err(DdadEvalError::PredictorCount {
                        got: preds.len(),
                        expected: items.len(),
                        camera: planned.camera.clone(),
                    });
                }
                let jobs: Vec<(usize, &DdadPrediction)> = items.iter().copied().zip(preds.iter()).collect();
                let results = par_map(&jobs, |&(i, pred)| -> Result<(ImageEval, f64), DdadEvalError> {
                    let cam = cam_of(i);
                    let name = || self.image_name(self.samples[i], &planned.camera);
                    let gt = project_lidar(&points[&i], cam, cam.intrinsics.width, cam.intrinsics.height)?;
                    let p = &pred.depth_m;
                    if p.width == 0 || p.height == 0 || p.data_m.len() != p.width * p.height {
                        return Err(DdadEvalError::PredictorInput(format!(
                            "{}: the predictor returned a malformed {}x{} map with {} values",
                            name(),
                            p.width,
                            p.height,
                            p.data_m.len()
                        )));
                    }
                    let non_finite = p.data_m.iter().filter(|d| !d.is_finite()).count();
                    if non_finite > 0 {
                        return Err(DdadEvalError::PredictorInput(format!(
                            "{}: {non_finite} of {} predicted depths are not finite (NaN or infinite)",
                            name(),
                            p.data_m.len()
                        )));
                    }
                    let pred_gt = if (p.width, p.height) == (gt.width, gt.height) {
                        p.clone()
                    } else {
                        p.resized_bilinear(gt.width, gt.height)
                    };
                    let e = evaluate_image(&gt, &pred_gt, &o.eval)
                        .map_err(|source| DdadEvalError::Metrics { image: name(), source })?;
                    let ratio = scale_ratio(&gt, &pred_gt, &o.eval, &e);
                    Ok((e, ratio))
                });
                let acc = &mut accs[ci];
                for ((&i, pred), res) in items.iter().zip(&preds).zip(results) {
                    let (e, ratio) = res?;
                    acc.per_image.push((self.image_name(self.samples[i], &planned.camera), e));
                    acc.ratios.push(ratio);
                    acc.attention.push(pred.mean_attention);
                    acc.heights.push(cam_of(i).height_m());
                }
                done += items.len();
                progress(done, total);
            }
            drop(points);
        }

        let mut cameras = Vec::new();
        let mut left_out = Vec::new();
        for (planned, acc) in self.cameras.iter().zip(accs) {
            if acc.per_image.is_empty() {
                left_out.push(planned.camera.clone());
                continue;
            }
            let summary = summarize(acc.per_image, &o.eval)
                .map_err(|source| DdadEvalError::Metrics { image: planned.camera.clone(), source })?;
            let mut finite: Vec<f64> = acc.ratios.iter().copied().filter(|r| r.is_finite()).collect();
            cameras.push(CameraReport {
                camera: planned.camera.clone(),
                summary,
                ratio_median: median_in_place(&mut finite).unwrap_or(f64::NAN),
                mean_attention: mean_finite(acc.attention.iter().copied()),
                height_m: mean_finite(acc.heights.iter().copied()),
                skipped: planned.skipped,
            });
        }
        Ok(DdadEvalReport {
            cameras,
            left_out,
            warnings: self.warnings.clone(),
            samples: self.samples.len(),
            options: o.clone(),
        })
    }
}

/// [`Model::predict`] as a [`DdadPredictor`]: the batch as one `B×3×H×W` tensor in `[0, 1]`
/// (RGB8 / 255) and `B×1×H×W` ground (m) on the model's device, the fused depth clipped to
/// [[`DEFAULT_MIN_DEPTH_M`], [`DEFAULT_MAX_DEPTH_M`]], and the mean of α' per image.
pub fn model_predictor(model: &Model) -> impl DdadPredictor + '_ {
    move |images: &[Rgb8], grounds: &[DepthMap]| {
        if images.len() != grounds.len() || images.is_empty() {
            return Err(DdadEvalError::PredictorInput(format!(
                "{} images but {} ground priors (need the same, non-zero, number)",
                images.len(),
                grounds.len()
            )));
        }
        let (w, h) = (images[0].width, images[0].height);
        let n = w * h;
        let mut rgb = Vec::with_capacity(images.len() * 3 * n);
        let mut ground = Vec::with_capacity(images.len() * n);
        for (k, (img, g)) in images.iter().zip(grounds).enumerate() {
            if (img.width, img.height) != (w, h) || (g.width, g.height) != (w, h) || img.data.len() != 3 * n {
                return Err(DdadEvalError::PredictorInput(format!(
                    "item {k}: image {}x{} ({} bytes) and ground {}x{} in a {w}x{h} batch",
                    img.width,
                    img.height,
                    img.data.len(),
                    g.width,
                    g.height
                )));
            }
            rgb.extend(ImageF32::from_rgb8(img).data);
            ground.extend_from_slice(&g.data_m);
        }
        let (b, hh, ww) = (images.len() as i64, h as i64, w as i64);
        let dev = model.device();
        let rgb_t = Tensor::from_slice(&rgb).view([b, 3, hh, ww]).to_device(dev);
        let ground_t = Tensor::from_slice(&ground).view([b, 1, hh, ww]).to_device(dev);
        let (depth, att) = model.predict(&rgb_t, &ground_t, DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M)?;
        let depth = depth.to_device(tch::Device::Cpu);
        let att = att.map(|a| a.to_device(tch::Device::Cpu));
        (0..images.len() as i64)
            .map(|k| {
                let depth_m = groco_nn::tensor_to_depth_map(&depth.get(k))?;
                let mean_attention = att.as_ref().map_or(f64::NAN, |a| a.get(k).mean(Kind::Float).double_value(&[]));
                Ok(DdadPrediction { depth_m, mean_attention })
            })
            .collect()
    }
}
