//! The ground model of one camera of a dataset: GroCo/KITTI mode from the date's calibration or
//! a `camera.toml` plane (spec §1.2), evaluated analytically at any network intrinsics/rotation.

use nalgebra::{Matrix3, Matrix4};

use crate::camera::{GroundPlane, Intrinsics};
use crate::ground::{
    groco_camera_height, groco_ground_form, ground_prior, plane_ground_form, GroundForm, GroundOptions,
};
use crate::DepthMap;

/// How the prior of a camera is computed.
#[derive(Clone, Debug, PartialEq)]
pub enum GroundModel {
    /// GroCo's `get_ground`: the plane `z_velo = −offset_below_lidar_m`, through `A0 = M⁻¹`.
    Groco { image_to_velo: Matrix4<f64>, offset_below_lidar_m: f64 },
    /// A plane in camera coordinates (`camera.toml`).
    Plane(GroundPlane),
}

impl GroundModel {
    /// Height of the camera centre above the plane, metres (GroCo mode: `h_c = A0[2,3] + offset`).
    pub fn camera_height_m(&self) -> f64 {
        match self {
            GroundModel::Groco { image_to_velo, offset_below_lidar_m } => {
                groco_camera_height(image_to_velo, *offset_below_lidar_m)
            }
            GroundModel::Plane(p) => p.height_m,
        }
    }

    /// The form of the prior for network intrinsics `k_net` (unflipped) of a camera rotated by `r`
    /// (`X_orig = r·X_rot`), with `k_native` the full-resolution intrinsics of the calibration.
    pub fn form(&self, k_native: &Intrinsics, k_net: &Intrinsics, r: &Matrix3<f64>) -> GroundForm {
        match self {
            GroundModel::Groco { image_to_velo, offset_below_lidar_m } => {
                groco_ground_form(image_to_velo, k_native, k_net, r, *offset_below_lidar_m)
            }
            GroundModel::Plane(p) => plane_ground_form(p, k_net, r),
        }
    }

    /// The prior (metres, 0 = no ground, zeroed beyond `max_depth_m`, mirrored if `flip`) at `k_net`'s size.
    pub fn prior(
        &self,
        k_native: &Intrinsics,
        k_net: &Intrinsics,
        r: &Matrix3<f64>,
        max_depth_m: f64,
        flip: bool,
    ) -> DepthMap {
        ground_prior(&self.form(k_native, k_net, r), k_net, &GroundOptions { max_depth_m: Some(max_depth_m), flip })
    }
}
