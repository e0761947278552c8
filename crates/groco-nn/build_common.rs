//! Shared by the build scripts of groco-nn and groco-train: adds an rpath to libtorch's lib dir so
//! the crate's test/bench/example binaries run without LD_LIBRARY_PATH, and records the libtorch
//! version found next to that dir.
//!
//! torch-sys has `links = "tch"`, so its `cargo:libtorch_lib=DIR` arrives here as
//! DEP_TCH_LIBTORCH_LIB (only because torch-sys is a *direct* dependency of this crate).
use std::path::{Path, PathBuf};

/// Returns libtorch's root (the lib dir's parent: `include/` and `lib/` beside each other).
pub fn main() -> PathBuf {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=../groco-nn/build_common.rs");
    let lib = std::env::var("DEP_TCH_LIBTORCH_LIB").or_else(|_| std::env::var("DEP_TORCH_SYS_LIBTORCH_LIB"));
    let lib = lib.expect(
        "torch-sys did not report libtorch's lib dir (DEP_TCH_LIBTORCH_LIB); run scripts/setup.sh, \
         which installs the pinned libtorch and points LIBTORCH at it",
    );
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    println!("cargo:rustc-env=GROCO_LIBTORCH_LIB={lib}");

    // Official libtorch zips ship `build-version`; a Python wheel's torch/ has `version.py`.
    let root = Path::new(&lib).parent().unwrap_or(Path::new(&lib)).to_path_buf();
    let mut version = None;
    let build_version = root.join("build-version");
    let version_py = root.join("version.py");
    if let Ok(s) = std::fs::read_to_string(&build_version) {
        println!("cargo:rerun-if-changed={}", build_version.display());
        version = s.lines().next().map(|l| l.trim().to_owned());
    } else if let Ok(s) = std::fs::read_to_string(&version_py) {
        println!("cargo:rerun-if-changed={}", version_py.display());
        version = s.lines().find_map(|l| {
            let rest = l.trim().strip_prefix("__version__")?.trim_start().strip_prefix('=')?;
            Some(rest.trim().trim_matches(|c| c == '\'' || c == '"').to_owned())
        });
    }
    let version = version.filter(|v| !v.is_empty()).unwrap_or_else(|| "unknown".to_owned());
    println!("cargo:rustc-env=GROCO_LIBTORCH_VERSION={version}");
    root
}

/// Compiles `src` into the static library `lib` with libtorch's headers (`<root>/include` and its
/// C++ API directory) and the C++ ABI libtorch was built with (`LIBTORCH_CXX11_ABI`, as torch-sys
/// reads it; 1 by default, as for PyPI's torch 2.13 wheels), `extra_includes` searched first.
pub fn compile_shim(root: &Path, src: &str, lib: &str, extra_includes: &[&str]) {
    println!("cargo:rerun-if-changed={src}");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let include = root.join("include");
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_owned());
    let mut build = cc::Build::new();
    for dir in extra_includes {
        println!("cargo:rerun-if-changed={dir}");
        build.include(dir);
    }
    build
        .cpp(true)
        .file(src)
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .flag_if_supported("-Wno-unused-parameter")
        .flag_if_supported("-Wno-deprecated-declarations")
        .warnings(false)
        .compile(lib);
    // dlopen (in libc itself since glibc 2.34, in libdl before).
    println!("cargo:rustc-link-lib=dl");
}
