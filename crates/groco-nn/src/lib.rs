//! groco-nn: the tensor half of groco, on tch 0.26 / libtorch 2.13.0.
//!
//! Networks (module paths equal the PyTorch checkpoint keys), the differentiable view synthesis
//! and the losses of GroCo / Monodepth2. `tensor_map` converts [`groco_core::DepthMap`] to and
//! from `tch::Tensor`; [`libtorch_info`] reports what libtorch this binary runs on.
//!
//! libtorch comes from `scripts/setup.sh` (`<repo>/.libtorch`, LIBTORCH set by
//! `.cargo/config.toml`); `build.rs` adds an rpath so test binaries need no LD_LIBRARY_PATH.

// Networks (paper §3.1, §4.1).
pub mod depth_decoder;
pub mod depth_net;
pub mod ground_attention;
pub mod pose_net;
pub mod prepacked_conv;
pub mod resnet;
pub mod upsample_sum;
pub mod weights;
// View synthesis and losses (paper §3.2).
pub mod geometry;
pub mod losses;
pub mod photometric_fused;
pub mod warp;

pub mod tensor_map;

// `torch.save`-format `.pth` files (GroCo's encoder.pth / depth.pth export).
pub mod pth;

// libtorch's CUDA backend, loaded on demand.
pub mod cuda;

pub use tensor_map::{depth_map_to_tensor, tensor_to_depth_map, TensorMapError};
/// libtorch version as found at build time next to the linked lib dir
/// (`build-version` or `version.py`), e.g. `2.13.0+cu130`; `"unknown"` if it could not be read.
pub const LIBTORCH_VERSION: &str = env!("GROCO_LIBTORCH_VERSION");

/// The libtorch lib dir this crate was linked against (and that its rpath names).
pub const LIBTORCH_LIB_DIR: &str = env!("GROCO_LIBTORCH_LIB");

/// What libtorch this process runs on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LibtorchInfo {
    /// Build-time libtorch version, see [`LIBTORCH_VERSION`] (libtorch has no runtime query for it).
    pub version: String,
    /// Build-time libtorch lib dir, see [`LIBTORCH_LIB_DIR`].
    pub lib_dir: String,
    /// Why libtorch's CUDA backend could not be loaded ([`cuda::load_cuda_backend`]); None when loaded.
    pub cuda_backend_error: Option<String>,
    /// `torch::cuda::is_available()` once the backend is loaded: false on a machine without an
    /// NVIDIA GPU and driver, or when the backend could not be loaded.
    pub cuda_available: bool,
    pub cuda_device_count: i64,
    /// Intra-op CPU threads (`at::get_num_threads()`).
    pub num_threads: i32,
}

impl std::fmt::Display for LibtorchInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "libtorch {} ({}), cuda_available={}, cuda_devices={}, threads={}",
            self.version, self.lib_dir, self.cuda_available, self.cuda_device_count, self.num_threads
        )
    }
}

/// Queries the linked libtorch (loading its CUDA backend first, see [`cuda`]).
pub fn libtorch_info() -> LibtorchInfo {
    let cuda_backend_error = cuda::load_cuda_backend().err().map(|e| e.to_string());
    LibtorchInfo {
        version: LIBTORCH_VERSION.to_owned(),
        lib_dir: LIBTORCH_LIB_DIR.to_owned(),
        cuda_backend_error,
        cuda_available: tch::Cuda::is_available(),
        cuda_device_count: tch::Cuda::device_count(),
        num_threads: tch::get_num_threads(),
    }
}
