//! groco-train's build script: the rpath and libtorch version of groco-nn's `build_common.rs`, and
//! the C++ shim `csrc/c10d.cpp` over libtorch's distributed engine (see `src/distributed/c10d.rs`),
//! with `csrc/gloo_decls` standing in for gloo's headers, which the torch wheel does not ship.
#[path = "../groco-nn/build_common.rs"]
mod shared;

fn main() {
    let root = shared::main();
    shared::compile_shim(&root, "csrc/c10d.cpp", "groco_c10d", &["csrc/gloo_decls"]);
}
