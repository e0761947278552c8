//! The KITTI training / evaluation data pipeline (docs/training.md, Data), tensor-free.
//!
//! * [`KittiDataset`] opens a split of a KITTI raw tree (checking up front that every frame
//!   exists) and turns an index and a seed into a [`Sample`]: the frames at network size
//!   (decoded PNG/JPEG, resized with PIL's antialiased bilinear filter, as GroCo's torchvision
//!   loader does), the colour-jittered copies, the analytic ground prior G, the network
//!   intrinsics, τ and the camera height, optionally the native-resolution GT.
//! * Augmentations (training only): horizontal flip (Monodepth2's: frames and G mirrored,
//!   `c_x ← W − c_x`), torchvision `ColorJitter` drawn once per sample for all frames, GroCo's
//!   rotation augmentation (paper §3.3: `RotationWarp` homography + symmetric crop + resize, intrinsics
//!   `k_out`, G recomputed analytically for the rotated camera).
//! * [`Loader`] collates samples into [`Batch`]es on worker threads, in order.
//!
//! Ground source per drive ([`GroundSource::Auto`]): `<root>/<drive>/camera.toml` when present
//! (data written by `groco synth`), else GroCo/KITTI mode from the date's calibration.

mod augment;
mod loader;
mod options;
mod sample;

pub use augment::{
    adjust_brightness, adjust_contrast, adjust_hue, adjust_saturation, hsv_to_rgb, rgb_to_hsv, JitterParams,
};
pub use loader::{epoch_order, sample_seed, Batch, Loader};
pub use options::{ColorJitter, DatasetOptions, GroundSource, GtSource, RotationAugmentation, TauSetting};
pub use sample::{KittiDataset, Sample};

use std::path::PathBuf;

use crate::geometry::Rotation;

/// Why the dataset cannot be opened or a sample / batch cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("invalid dataset options: {0}")]
    Options(String),
    #[error("{count} of {total} split lines name missing files; the first:{listing}")]
    MissingFiles { count: usize, total: usize, listing: String },
    #[error(transparent)]
    Kitti(#[from] crate::kitti::KittiError),
    #[error(transparent)]
    Calib(#[from] crate::kitti::calib::CalibError),
    #[error(transparent)]
    CameraFile(#[from] crate::geometry::camera_file::CameraFileError),
    #[error(transparent)]
    Image(#[from] crate::io::image::ImageError),
    #[error(transparent)]
    Png(#[from] crate::io::png::PngError),
    #[error(transparent)]
    Gt(#[from] crate::kitti::gt::GtError),
    #[error("{path} (split {line}) is {width}x{height}, the calibration says {expected_width}x{expected_height}")]
    ImageSize {
        path: PathBuf,
        line: String,
        width: usize,
        height: usize,
        expected_width: usize,
        expected_height: usize,
    },
    #[error("split {line}: rotation {rotation:?}: {source}")]
    Rotation { line: String, rotation: Rotation, source: Box<crate::geometry::rotation::RotationError> },
    #[error("sample index {index} is out of range (dataset of {len} samples)")]
    IndexOutOfRange { index: usize, len: usize },
    #[error("cannot collate: {0}")]
    Collate(String),
    #[error("data loader: {0}")]
    WorkerPanic(String),
    #[error("data loader stopped")]
    Stopped,
}
