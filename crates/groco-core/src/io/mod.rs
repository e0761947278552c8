//! File formats: NumPy `.npy`, KITTI depth-benchmark PNG, 8-bit PNG, atomic writes.

pub mod atomic;
pub mod depth_png;
pub mod npy;

pub use atomic::write_atomic;
