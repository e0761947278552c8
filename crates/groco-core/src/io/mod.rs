//! File codecs: PNG (KITTI depth, grey, RGB), colour image decoding and resizing, NumPy
//! `.npy` / `.npz`, PLY point clouds, colour previews, atomic writes.

pub mod atomic;
pub mod colormap;
pub mod image;
pub mod npy;
pub mod ply;
pub mod png;

pub use atomic::write_atomic;
