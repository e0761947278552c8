//! What an evaluation takes whatever the dataset: the model, the data, the depth range, the
//! network size, batching and where the JSON report goes.

use std::path::PathBuf;

/// The `groco eval` arguments both datasets use (see `EvalFlags` for each one's meaning).
pub struct Shared {
    pub weights: PathBuf,
    pub data: PathBuf,
    /// KITTI: a split file; DDAD: a DGP split id.
    pub split: Option<String>,
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    pub median_scaling: bool,
    pub width: Option<usize>,
    pub height: Option<usize>,
    /// 0 = all.
    pub max_images: usize,
    pub batch: usize,
    pub json: Option<PathBuf>,
}
