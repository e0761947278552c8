//! groco-core: the tensor-free half of groco.
//!
//! Camera geometry, the GroCo ground-depth prior, KITTI / DDAD readers, ground-truth
//! generation and evaluation metrics. Nothing here depends on libtorch, so it builds and
//! tests in seconds. Axes, units and pixel conventions: `docs/conventions.md`.

pub mod calib;
pub mod camera;
pub mod camera_file;
pub mod dataset;
pub mod ddad;
pub mod ddad_export;
pub mod depth_map;
pub mod ground;
pub mod gt;
pub mod io;
pub mod kitti;
pub mod metrics;
pub mod pointcloud;
pub mod rotation;

pub use camera::{CameraMount, Intrinsics, PixelAlignment};
pub use depth_map::DepthMap;

/// Locating the project's shared reference data (`../shared/data` beside the repository) for
/// tests and benchmarks; `GROCO_SHARED_DATA` overrides it.
pub mod testing {
    use std::path::PathBuf;

    /// `$GROCO_SHARED_DATA`, else `<repo>/../shared/data`. Panics with a clear message when absent
    /// (tests that need the real samples must fail loudly, not skip).
    pub fn shared_data() -> PathBuf {
        let dir = std::env::var_os("GROCO_SHARED_DATA")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
        assert!(
            dir.join("kitti_raw").is_dir(),
            "shared reference data not found at {} (set GROCO_SHARED_DATA)",
            dir.display()
        );
        dir
    }
}
