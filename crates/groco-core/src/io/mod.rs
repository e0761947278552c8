//! File formats: NumPy `.npy`, KITTI depth-benchmark PNG, 8-bit PNG, atomic writes.

pub mod atomic;
pub mod colormap;
pub mod depth_png;
pub mod image;
pub mod npy;
pub mod plot;
pub mod ply;
pub mod rgb_png;
pub mod tensorboard;

pub use atomic::write_atomic;
