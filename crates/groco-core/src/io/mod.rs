//! File codecs: PNG (KITTI depth, grey, RGB), colour image decoding and resizing, NumPy
//! `.npy` / `.npz`, PLY point clouds, colour previews, atomic writes,
//! and the safe opening of input files ([`open_regular`], bounded reads).

pub mod atomic;
pub mod colormap;
pub mod image;
pub mod input;
pub mod npy;
pub mod ply;
pub mod png;

pub use atomic::write_atomic;
pub use input::{open_regular, read_bounded, read_text_bounded, resolve_path};
