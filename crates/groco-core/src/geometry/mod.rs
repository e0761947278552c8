//! Camera geometry: intrinsics, mounts and rotations, the [`Camera`] noun that answers every
//! question about one camera, the GroCo ground prior, the rotation-augmentation warp, depth maps,
//! point clouds and the in-memory image types. Axes, units and pixel conventions:
//! `docs/conventions.md`.

pub mod calib_yaml;
pub mod camera;
pub mod camera_file;
pub mod depth_map;
pub mod distortion;
pub mod ground;
pub mod image;
pub mod intrinsics;
pub mod mount;
pub mod pointcloud;
pub mod rotation;

pub use camera::{Camera, GroundModel};
pub use camera_file::{CameraFile, CameraFileError};
pub use depth_map::DepthMap;
pub use distortion::{render_distorted, Distortion, DistortionError, LensCamera, Undistorter};
pub use image::{ImageF32, Rgb8};
pub use intrinsics::{CameraError, Intrinsics, PixelAlignment};
pub use mount::{rot_x, rot_y, rot_z, CameraMount, GroundPlane, PoseFrame, Rotation};
