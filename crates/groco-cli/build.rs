//! rpath to libtorch's lib dir, so `groco` and its test binaries run without LD_LIBRARY_PATH.
//! Needs torch-sys as a *direct* dependency: its `cargo:libtorch_lib=DIR` arrives as
//! DEP_TCH_LIBTORCH_LIB (torch-sys has `links = "tch"`). Same logic as crates/groco-nn/build.rs.
//!
//! The RUNPATH is `<libtorch lib>:$ORIGIN/../lib/groco/torch/lib`: the checkout's libtorch first,
//! then the installed layout. `scripts/install.sh` points the installed copy's DT_RUNPATH at the
//! `$ORIGIN` suffix of that same string (scripts/set_origin_runpath.py), so no patchelf is needed.
fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB").or_else(|_| std::env::var("DEP_TORCH_SYS_LIBTORCH_LIB")) {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}:$ORIGIN/../lib/groco/torch/lib");
    }
}
