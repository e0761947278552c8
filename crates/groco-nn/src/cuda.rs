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

/// `libtorch_cuda.so` beside the `libtorch_cpu.so` this process loaded (an installed groco's own
/// copy, scripts/install.sh), else beside the one it was built against.
pub fn cuda_backend_path() -> PathBuf {
    let maps = std::fs::read_to_string("/proc/self/maps").unwrap_or_default();
    loaded_library_dir(&maps, "libtorch_cpu.so")
        .unwrap_or_else(|| PathBuf::from(crate::LIBTORCH_LIB_DIR))
        .join("libtorch_cuda.so")
}

/// The directory of the mapped file named `name` in a `/proc/self/maps` listing.
fn loaded_library_dir(maps: &str, name: &str) -> Option<PathBuf> {
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .map(std::path::Path::new)
        .find(|p| p.file_name().is_some_and(|f| f == name))
        .and_then(|p| p.parent().map(PathBuf::from))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loaded_libtorch_directory_is_read_from_the_maps() {
        let maps = "7f00-7f01 r-xp 00000000 08:01 12 /opt/groco/lib/groco/torch/lib/libtorch_cpu.so\n\
                    7f02-7f03 r--p 00000000 08:01 13 /usr/lib/libc.so.6\n";
        assert_eq!(loaded_library_dir(maps, "libtorch_cpu.so"), Some(PathBuf::from("/opt/groco/lib/groco/torch/lib")));
        assert_eq!(loaded_library_dir(maps, "libtorch_cuda.so"), None);
        assert_eq!(loaded_library_dir("7f00-7f01 rw-p 00000000 00:00 0\n", "libtorch_cpu.so"), None);
        // This test binary has libtorch loaded: the path found is the one it runs with.
        let here = cuda_backend_path();
        assert!(here.parent().unwrap().join("libtorch_cpu.so").is_file(), "{}", here.display());
    }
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
