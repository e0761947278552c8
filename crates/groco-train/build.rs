//! Same rpath / libtorch-version build script as groco-nn (its build_common.rs, shared).
#[path = "../groco-nn/build_common.rs"]
mod shared;

fn main() {
    shared::main();
}
