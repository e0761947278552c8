//! DDAD in TRI's DGP layout: the scene / calibration / LiDAR reader ([`dgp`]) and the export of
//! DDAD cameras to groco's KITTI-style training layout ([`export`]).

pub mod dgp;
pub mod export;

pub use dgp::*;
