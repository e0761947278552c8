//! KITTI raw: Monodepth2's split lists and the raw layout's paths ([`split`]), the calibration
//! files ([`calib`]) and LiDAR ground truth ([`gt`]).

pub mod calib;
pub mod gt;
pub mod split;

pub use calib::{CalibError, KittiCalib};
pub use split::*;
