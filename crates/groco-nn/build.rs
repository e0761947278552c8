//! groco-nn's build script: the rpath and libtorch version of `build_common.rs` (shared with
//! groco-train), and the small C++ shims `csrc/prepacked_conv.cpp` (oneDNN convolutions with
//! pre-packed weights, see `src/prepacked_conv.rs`) and `csrc/pickle_save.cpp` (`torch.save`-format
//! files, see `src/pth.rs`) compiled against libtorch's headers, as torch-sys compiles its own wrapper.
#[path = "build_common.rs"]
mod common;

fn main() {
    let root = common::main();
    common::compile_shim(&root, "csrc/prepacked_conv.cpp", "groco_prepacked_conv", &[]);
    common::compile_shim(&root, "csrc/pickle_save.cpp", "groco_pickle_save", &[]);
}
