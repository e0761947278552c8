//! groco-core: the tensor-free half of groco.
//!
//! Rooms: [`geometry`] (cameras, the ground prior, depth maps, images), [`kitti`] and [`ddad`]
//! (one reader per dataset), [`dataset`] (the training / evaluation pipeline), [`eval`] (metrics),
//! [`io`] (file codecs), [`limits`] (the resource limits of every reader). Nothing here depends
//! on libtorch, so it builds and tests in seconds.
//! Axes, units and pixel conventions: `docs/conventions.md`.

pub mod dataset;
pub mod ddad;
pub mod eval;
pub mod geometry;
pub mod io;
pub mod kitti;
pub mod limits;

pub use geometry::{Camera, CameraMount, DepthMap, GroundModel, Intrinsics, PixelAlignment};
pub use limits::{check_image_size, ImageSizeError};

/// Locating the real reference samples shipped in the repository's `data/` folder (KITTI, DDAD,
/// GroCo's example, Monodepth2's splits; provenance and licences in `data/README.md`) for tests
/// and benchmarks; `GROCO_SHARED_DATA` points them at another copy.
pub mod testing {
    use std::path::PathBuf;

    /// `$GROCO_SHARED_DATA`, else `<repo>/data`. Panics with a clear message when absent (tests
    /// that need the real samples must fail loudly, not skip).
    pub fn shared_data() -> PathBuf {
        let dir = std::env::var_os("GROCO_SHARED_DATA")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data"));
        assert!(
            dir.join("kitti_raw").is_dir(),
            "reference data not found at {} (the repository's data/ folder; GROCO_SHARED_DATA overrides it)",
            dir.display()
        );
        dir
    }
}
