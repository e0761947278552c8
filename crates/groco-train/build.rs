//! Same rpath / libtorch-version build script as groco-nn (its file, shared).
#[path = "../groco-nn/build.rs"]
mod shared;

fn main() {
    shared::main();
}
