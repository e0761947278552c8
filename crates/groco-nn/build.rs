//! groco-nn's build script: the rpath and libtorch version of `build_common.rs` (shared with
//! groco-train), and the small C++ shims `csrc/prepacked_conv.cpp` (oneDNN convolutions with
//! pre-packed weights, see `src/prepacked_conv.rs`) and `csrc/pickle_save.cpp` (`torch.save`-format
//! files, see `src/pth.rs`) compiled against libtorch's headers, as torch-sys compiles its own wrapper.
use std::path::Path;

#[path = "build_common.rs"]
mod common;

fn main() {
    let root = common::main();
    compile_shim(&root, "csrc/prepacked_conv.cpp", "groco_prepacked_conv");
    compile_shim(&root, "csrc/pickle_save.cpp", "groco_pickle_save");
}

/// Compiles `src` into the static library `lib` with libtorch's headers (`<root>/include` and its
/// C++ API directory) and the C++ ABI libtorch was built with (`LIBTORCH_CXX11_ABI`, as torch-sys
/// reads it; 1 by default, as for PyPI's torch 2.13 wheels).
fn compile_shim(root: &Path, src: &str, lib: &str) {
    println!("cargo:rerun-if-changed={src}");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let include = root.join("include");
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_owned());
    cc::Build::new()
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
