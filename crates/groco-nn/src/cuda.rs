//! libtorch's CUDA backend, loaded when a command asks for a CUDA device.
//!
//! The binaries link `libtorch_cpu` only: the linker drops `libtorch_cuda` because no symbol of it is
//! used, and its CUDA hooks register themselves from static initialisers when it is loaded. So it
//! is `dlopen`ed here, from the libtorch the binary was built against, before anything asks libtorch
//! about CUDA (libtorch caches the answer of its first question). Loading fails with the loader's
//! message when libtorch_cuda's own libraries (cuBLAS, cuDNN, NCCL, ...) are not installed:
//! `scripts/setup.sh` installs them with `GROCO_CUDA=1` (docs/training.md, "GPU").

use std::ffi::{c_char, c_int, CStr, CString};
use std::path::PathBuf;
use std::sync::OnceLock;

extern "C" {
    fn groco_dlopen_global(path: *const c_char, err: *mut *mut c_char) -> c_int;
    fn groco_prepacked_conv_free_message(msg: *mut c_char);
}

/// Why libtorch's CUDA backend is not loaded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CudaBackendError {
    #[error("this libtorch has no CUDA backend ({0} does not exist: a CPU-only build)")]
    CpuOnlyBuild(PathBuf),
    #[error(
        "libtorch's CUDA backend {path} could not be loaded: {message} (its CUDA libraries are missing? \
         `GROCO_CUDA=1 bash scripts/setup.sh` installs them)"
    )]
    Load { path: PathBuf, message: String },
}

/// `libtorch_cuda.so` beside the libtorch_cpu this binary was built against.
pub fn cuda_backend_path() -> PathBuf {
    PathBuf::from(crate::LIBTORCH_LIB_DIR).join("libtorch_cuda.so")
}

/// Loads libtorch's CUDA backend once per process (later calls return the first result). Call it
/// before `tch::Cuda::is_available()` or anything else that asks libtorch about CUDA.
pub fn load_cuda_backend() -> Result<(), CudaBackendError> {
    static LOADED: OnceLock<Result<(), CudaBackendError>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let path = cuda_backend_path();
            if !path.is_file() {
                return Err(CudaBackendError::CpuOnlyBuild(path));
            }
            let c_path = CString::new(path.to_string_lossy().as_bytes())
                .map_err(|_| CudaBackendError::Load { path: path.clone(), message: "NUL in path".into() })?;
            let mut err: *mut c_char = std::ptr::null_mut();
            // SAFETY: a NUL-terminated path; the shim returns a malloc'd message on failure.
            if unsafe { groco_dlopen_global(c_path.as_ptr(), &mut err) } == 1 {
                return Ok(());
            }
            let message = if err.is_null() {
                "dlopen failed".to_owned()
            } else {
                // SAFETY: NUL-terminated, allocated by the shim, freed by its own free.
                let m = unsafe { CStr::from_ptr(err) }.to_string_lossy().into_owned();
                unsafe { groco_prepacked_conv_free_message(err) };
                m
            };
            Err(CudaBackendError::Load { path, message })
        })
        .clone()
}
