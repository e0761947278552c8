//! groco-nn's build script: the rpath and libtorch version of `build_common.rs` (shared with
//! groco-train), and the small C++ shim `csrc/prepacked_conv.cpp` (oneDNN convolutions with
//! pre-packed weights, see `src/prepacked_conv.rs`) compiled against libtorch's headers, as
//! torch-sys compiles its own wrapper.
use std::path::Path;

#[path = "build_common.rs"]
mod common;

fn main() {
    let root = common::main();
    compile_shim(&root);
}

/// Compiles `csrc/prepacked_conv.cpp` with libtorch's headers (`<root>/include`) and the C++ ABI
/// libtorch was built with (`LIBTORCH_CXX11_ABI`, as torch-sys reads it; 1 by default, as for
/// PyPI's torch 2.13 wheels).
fn compile_shim(root: &Path) {
    let src = "csrc/prepacked_conv.cpp";
    println!("cargo:rerun-if-changed={src}");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let include = root.join("include");
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_owned());
    cc::Build::new()
        .cpp(true)
        .file(src)
        .include(&include)
        .flag("-std=c++17")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .flag_if_supported("-Wno-unused-parameter")
        .flag_if_supported("-Wno-deprecated-declarations")
        .warnings(false)
        .compile("groco_prepacked_conv");
    // dlopen (in libc itself since glibc 2.34, in libdl before).
    println!("cargo:rustc-link-lib=dl");
}
