//! `import.json`: what `groco import` read, kept and wrote (inputs, frame counts, camera, mount,
//! crop, distortion model), so that a training set says where it came from.

use groco_core::geometry::distortion::Distortion;
use groco_core::geometry::GroundPlane;
use groco_core::Intrinsics;
use serde::Serialize;

use super::crop::Crop;
use super::mount_check::GroundStats;

/// One input and the drive it became.
#[derive(Clone, Debug, Serialize)]
pub struct DriveSummary {
    pub input: String,
    /// `video` or `folder`.
    pub kind: &'static str,
    /// `DATE/DATE_drive_NNNN_sync`.
    pub drive: String,
    /// Frames of the input looked at (videos: after --fps; up to where --max-frames stopped).
    pub frames_read: usize,
    /// Of those, skipped by --stride.
    pub stride_skipped: usize,
    /// Dropped by the static-frame filter.
    pub static_dropped: usize,
    /// Written as the drive's frames.
    pub frames_kept: usize,
    pub train_targets: usize,
    pub val_targets: usize,
}

/// A distortion model and its coefficients by name.
#[derive(Clone, Debug, Serialize)]
pub struct DistortionSummary {
    pub model: &'static str,
    pub coefficients: std::collections::BTreeMap<&'static str, f64>,
}

impl DistortionSummary {
    pub fn of(d: &Distortion) -> Self {
        let names: &[&'static str] = match d {
            Distortion::None => &[],
            Distortion::RadialTangential { .. } => &["k1", "k2", "p1", "p2", "k3"],
            Distortion::Equidistant { .. } => &["k1", "k2", "k3", "k4"],
        };
        Self { model: d.model_name(), coefficients: names.iter().copied().zip(d.coefficients()).collect() }
    }
}

/// The camera: as calibrated, after undistortion and after the crop (the written one).
#[derive(Clone, Debug, Serialize)]
pub struct CameraSummary {
    pub file: String,
    pub format: &'static str,
    pub calibrated: Intrinsics,
    pub distortion: DistortionSummary,
    pub undistorted: Intrinsics,
    /// The intrinsics of the written frames (`camera.toml`, `P_rect_02`).
    pub written: Intrinsics,
}

/// The mount and what it gives on the written frames.
#[derive(Clone, Debug, Serialize)]
pub struct MountSummary {
    pub source: String,
    pub height_m: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    /// The camera-frame ground plane `ground_normal · X = height_m` (camera.toml's plane form).
    pub ground_normal: [f64; 3],
    #[serde(flatten)]
    pub ground: GroundStats,
}

impl MountSummary {
    pub fn new(source: &str, plane: &GroundPlane, ground: GroundStats) -> Self {
        // Rounding noise of a level mount (−1e-16°) is written as 0.
        let clean = |x: f64| if x.abs() < 1e-9 { 0.0 } else { x };
        let (pitch_deg, roll_deg) = plane.pitch_roll_deg();
        let (pitch_deg, roll_deg) = (clean(pitch_deg), clean(roll_deg));
        let n = plane.normal_cam;
        Self {
            source: source.to_string(),
            height_m: plane.height_m,
            pitch_deg,
            roll_deg,
            ground_normal: [n.x, n.y, n.z],
            ground,
        }
    }
}

/// How frames were chosen.
#[derive(Clone, Debug, Serialize)]
pub struct FrameOptions {
    pub fps: Option<f64>,
    pub stride: usize,
    pub max_frames: Option<usize>,
    pub static_filter: bool,
    pub static_threshold: f64,
    pub val_fraction: f64,
}

/// The whole of `import.json`.
#[derive(Clone, Debug, Serialize)]
pub struct ImportSummary {
    pub groco_version: &'static str,
    pub date: String,
    pub drives: Vec<DriveSummary>,
    pub camera: CameraSummary,
    pub mount: MountSummary,
    pub crop: Crop,
    pub frames: FrameOptions,
    pub train_lines: usize,
    pub val_lines: usize,
    /// The colours of `mount_check.png`.
    pub mount_check: String,
}
