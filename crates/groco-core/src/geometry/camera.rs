//! [`Camera`]: one camera — its native intrinsics and how its ground prior is computed — and every
//! answer the pipeline needs about it: intrinsics at the network size, the ground prior at any
//! size, rotation and flip, the camera height, τ and the ground plane. Each reader builds one
//! (`CameraFile::camera`, `KittiCalib::camera`, `DdadCamera::camera`).

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::ground::{
    groco_camera_height, groco_ground_form, ground_prior, plane_ground_form, tau_rule, GroundForm, GroundOptions,
};
use super::intrinsics::{Intrinsics, PixelAlignment};
use super::mount::GroundPlane;
use super::DepthMap;

/// How the prior of a camera is computed.
#[derive(Clone, Debug, PartialEq)]
pub enum GroundModel {
    /// GroCo's `get_ground` (paper §3.1, KITTI mode): the plane `z_velo = −offset_below_lidar_m`,
    /// through `A0 = M⁻¹`, the image→LiDAR map of the calibration's camera with intrinsics `k_calib`.
    Groco { velo_from_image: Matrix4<f64>, k_calib: Intrinsics, offset_below_lidar_m: f64 },
    /// A plane in camera coordinates (`camera.toml`, DDAD extrinsics).
    Plane(GroundPlane),
}

/// One camera: the intrinsics of the images it delivers (their native size) and its ground model.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Intrinsics at the size the frames come in.
    pub intrinsics: Intrinsics,
    pub ground: GroundModel,
}

impl Camera {
    pub fn new(intrinsics: Intrinsics, ground: GroundModel) -> Self {
        Self { intrinsics, ground }
    }

    /// A camera that sees the ground `plane` (camera coordinates).
    pub fn with_plane(intrinsics: Intrinsics, plane: GroundPlane) -> Self {
        Self { intrinsics, ground: GroundModel::Plane(plane) }
    }

    /// GroCo/KITTI mode: native intrinsics `k_calib` (from `P_rect`), its image→LiDAR map and the
    /// plane's offset below the LiDAR origin.
    pub fn groco(k_calib: Intrinsics, velo_from_image: Matrix4<f64>, offset_below_lidar_m: f64) -> Self {
        Self { intrinsics: k_calib, ground: GroundModel::Groco { velo_from_image, k_calib, offset_below_lidar_m } }
    }

    /// The same camera delivering its images resized to `width`×`height` (a pixel-area resize:
    /// [`Intrinsics::resized_pixel_area`]); the ground model keeps its own calibration.
    pub fn with_image_size(&self, width: usize, height: usize) -> Self {
        Self { intrinsics: self.intrinsics.resized_pixel_area(width, height), ground: self.ground.clone() }
    }

    /// Network-size intrinsics (unflipped) of the images resized to `width`×`height`.
    pub fn intrinsics_at(&self, width: usize, height: usize, alignment: PixelAlignment) -> Intrinsics {
        self.intrinsics.resized(width, height, alignment)
    }

    /// Height of the camera centre above the ground plane, metres (GroCo mode: `h_c = A0[2,3] + offset`).
    pub fn height_m(&self) -> f64 {
        match &self.ground {
            GroundModel::Groco { velo_from_image, offset_below_lidar_m, .. } => {
                groco_camera_height(velo_from_image, *offset_below_lidar_m)
            }
            GroundModel::Plane(p) => p.height_m,
        }
    }

    /// The ground plane in this camera's coordinates. GroCo mode: `z_velo = −offset` mapped
    /// through `A0·K_calib`, i.e. `n·X = h` with `n ∝ −(A0[2,0..3]·K_calib)`.
    pub fn ground_plane(&self) -> Result<GroundPlane, super::CameraError> {
        match &self.ground {
            GroundModel::Groco { velo_from_image, k_calib, offset_below_lidar_m } => {
                let row = Vector3::new(velo_from_image[(2, 0)], velo_from_image[(2, 1)], velo_from_image[(2, 2)]);
                let n = -(k_calib.matrix().transpose() * row);
                let h = groco_camera_height(velo_from_image, *offset_below_lidar_m);
                GroundPlane::new(n, h / n.norm())
            }
            GroundModel::Plane(p) => Ok(*p),
        }
    }

    /// The form of the prior for network intrinsics `k_net` (unflipped) of this camera rotated
    /// by `r` (`X_orig = r·X_rot`; identity without rotation augmentation).
    pub fn ground_form(&self, k_net: &Intrinsics, r: &Matrix3<f64>) -> GroundForm {
        match &self.ground {
            GroundModel::Groco { velo_from_image, k_calib, offset_below_lidar_m } => {
                groco_ground_form(velo_from_image, k_calib, k_net, r, *offset_below_lidar_m)
            }
            GroundModel::Plane(p) => plane_ground_form(p, k_net, r),
        }
    }

    /// The prior at `k_net`'s size (metres, 0 = no ground), post-processed by `opts`.
    pub fn ground_prior(&self, k_net: &Intrinsics, r: &Matrix3<f64>, opts: &GroundOptions) -> DepthMap {
        ground_prior(&self.ground_form(k_net, r), k_net, opts)
    }

    /// The unrotated prior at `width`×`height`, zeroed beyond `max_depth_m` if given.
    pub fn ground_prior_at(
        &self,
        width: usize,
        height: usize,
        alignment: PixelAlignment,
        max_depth_m: Option<f64>,
    ) -> DepthMap {
        let k_net = self.intrinsics_at(width, height, alignment);
        self.ground_prior(&k_net, &Matrix3::identity(), &GroundOptions { max_depth_m, flip: false })
    }

    /// τ rule (paper §3.2) for this camera's height at a `width`×`height` network input.
    pub fn tau(&self, pathway_width_m: f64, width: usize, height: usize) -> f64 {
        tau_rule(pathway_width_m, self.height_m(), height, width)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mount::CameraMount;

    fn kitti_k() -> Intrinsics {
        Intrinsics::new(721.5377, 721.5377, 609.5593, 172.854, 1242, 375).unwrap()
    }

    /// A GroCo-mode camera whose LiDAR sits `lidar_up_m` above a level camera (velo x forward,
    /// y left, z up; camera x right, y down, z forward): the plane must come out level at
    /// `offset − lidar_up`.
    fn level_groco(lidar_up_m: f64, offset: f64) -> Camera {
        let k = kitti_k();
        // velo_from_cam: X_velo = (z_cam, −x_cam, −y_cam + lidar_up)
        let mut velo_from_cam = Matrix4::zeros();
        velo_from_cam[(0, 2)] = 1.0;
        velo_from_cam[(1, 0)] = -1.0;
        velo_from_cam[(2, 1)] = -1.0;
        velo_from_cam[(2, 3)] = lidar_up_m;
        velo_from_cam[(3, 3)] = 1.0;
        let mut k_inv = Matrix4::identity();
        k_inv.fixed_view_mut::<3, 3>(0, 0).copy_from(&k.inverse_matrix());
        Camera::groco(k, velo_from_cam * k_inv, offset)
    }

    #[test]
    fn groco_and_plane_modes_agree_on_a_level_camera() {
        let g = level_groco(0.08, 1.65);
        assert!((g.height_m() - 1.73).abs() < 1e-12);
        let plane = g.ground_plane().unwrap();
        assert!((plane.normal_cam - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12, "{plane:?}");
        assert!((plane.height_m - 1.73).abs() < 1e-12);
        let p = Camera::with_plane(kitti_k(), plane);
        for align in [PixelAlignment::Groco, PixelAlignment::Exact] {
            let (a, b) =
                (g.ground_prior_at(640, 192, align, Some(100.0)), p.ground_prior_at(640, 192, align, Some(100.0)));
            let worst = a.data_m.iter().zip(&b.data_m).map(|(x, y)| (x - y).abs() / y.max(1e-3)).fold(0f32, f32::max);
            assert!(worst < 1e-5, "{worst}");
        }
    }

    #[test]
    fn image_size_changes_intrinsics_not_the_ground() {
        let g = level_groco(0.0, 1.65);
        let half = g.with_image_size(621, 187);
        assert_eq!(half.intrinsics, kitti_k().resized_pixel_area(621, 187));
        assert_eq!(half.ground, g.ground);
        // The prior at a network size depends only on the network intrinsics.
        let k_net = kitti_k().resized_pixel_area(320, 96);
        let (a, b) = (
            g.ground_prior(&k_net, &Matrix3::identity(), &GroundOptions::default()),
            half.ground_prior(&k_net, &Matrix3::identity(), &GroundOptions::default()),
        );
        assert_eq!(a, b);
    }

    #[test]
    fn tau_and_height_follow_the_mount() {
        let plane = CameraMount::Angles { height_m: 1.65, pitch_deg: -2.0, roll_deg: 0.0 }.ground_plane().unwrap();
        let c = Camera::with_plane(kitti_k(), plane);
        assert_eq!(c.height_m(), 1.65);
        assert!((c.tau(5.5, 640, 192) - 0.25).abs() < 1e-12);
        assert_eq!(c.intrinsics_at(640, 192, PixelAlignment::Groco), kitti_k().scaled_to(640, 192));
        assert_eq!(c.intrinsics_at(640, 192, PixelAlignment::Exact), kitti_k().resized_pixel_area(640, 192));
    }
}
