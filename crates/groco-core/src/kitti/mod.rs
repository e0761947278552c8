//! KITTI raw: split lists and the raw layout's paths ([`split`]), Monodepth2's lists built in
//! ([`named_splits`]), the calibration files ([`calib`]) and LiDAR ground truth ([`gt`]).

pub mod calib;
pub mod gt;
pub mod named_splits;
pub mod split;

pub use calib::{CalibError, KittiCalib};
pub use named_splits::{named_split, SPLIT_NAMES};
pub use split::*;
