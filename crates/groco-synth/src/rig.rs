//! The sensor rig of a synthetic drive: the left/right colour cameras (KITTI cameras 2 and 3), the
//! rectified reference camera 0 and the LiDAR, mounted on the vehicle; its KITTI calibration,
//! ground plane and `camera.toml`. Frames: `docs/conventions.md` (vehicle: x forward, y left,
//! z up, origin on the ground; cameras: x right, y down, z forward).

use groco_core::geometry::camera_file::CameraFile;
use groco_core::geometry::{rot_x, rot_y, rot_z, CameraMount, GroundPlane, Intrinsics};
use groco_core::kitti::calib::KittiCalib;
use nalgebra::{Isometry3, Matrix3, Matrix3x4, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Camera 2 sits this far ahead of the LiDAR (KITTI: 0.27 m).
pub const CAMERA_FORWARD_OF_LIDAR_M: f64 = 0.27;
/// The LiDAR sits this far above camera 2 (KITTI: 1.73 m vs 1.65 m).
pub const LIDAR_ABOVE_CAMERA_M: f64 = 0.08;
/// The rectified reference camera 0 is this far to the right of camera 2 (KITTI: ~0.06 m).
pub const CAM0_RIGHT_OF_CAM2_M: f64 = 0.06;
/// Camera 3 is this far to the right of camera 2 (KITTI: 0.54 m).
pub const STEREO_BASELINE_M: f64 = 0.54;

/// Camera intrinsics and mount of a drive. The camera is a level camera looking along the
/// vehicle's x axis, rotated by `Ry(yaw)·Rz(roll)·Rx(pitch)` (camera axes; yaw about the vertical
/// applied last, so pitch and roll keep their `camera.toml` meaning: pitch > 0 looks up, roll > 0
/// turns clockwise seen from behind, yaw > 0 turns right).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraRig {
    pub intrinsics: Intrinsics,
    /// Height of camera 2's centre above the ground.
    pub height_m: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub yaw_deg: f64,
}

/// Named rigs of `groco synth --preset`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// KITTI's camera 2: 1242x375, f = 721.5377 px, 1.65 m, level.
    Kitti,
    /// DDAD's front camera: 1936x1216, f = 2180 px, 1.55 m.
    Ddad,
    /// KITTI intrinsics mounted higher and pitched down: 2.2 m, pitch −3°.
    Highcam,
}

impl Preset {
    pub fn rig(self) -> CameraRig {
        let kitti = Intrinsics { fx: 721.5377, fy: 721.5377, cx: 609.5593, cy: 172.854, width: 1242, height: 375 };
        match self {
            Preset::Kitti => {
                CameraRig { intrinsics: kitti, height_m: 1.65, pitch_deg: 0.0, roll_deg: 0.0, yaw_deg: 0.0 }
            }
            Preset::Ddad => CameraRig {
                intrinsics: Intrinsics { fx: 2180.0, fy: 2180.0, cx: 968.0, cy: 608.0, width: 1936, height: 1216 },
                height_m: 1.55,
                pitch_deg: 0.0,
                roll_deg: 0.0,
                yaw_deg: 0.0,
            },
            Preset::Highcam => {
                CameraRig { intrinsics: kitti, height_m: 2.2, pitch_deg: -3.0, roll_deg: 0.0, yaw_deg: 0.0 }
            }
        }
    }
}

/// Rotation taking level-camera axes (x right, y down, z forward) to vehicle axes.
fn vehicle_from_level() -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
}

fn isometry(r: Matrix3<f64>, t: Vector3<f64>) -> Isometry3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::from(t), q)
}

impl CameraRig {
    /// Orientation of the cameras relative to a level camera: `Ry(yaw)·Rz(roll)·Rx(pitch)`.
    pub fn level_from_camera(&self) -> Matrix3<f64> {
        rot_y(self.yaw_deg.to_radians()) * rot_z(self.roll_deg.to_radians()) * rot_x(self.pitch_deg.to_radians())
    }

    fn camera_rotation(&self) -> Matrix3<f64> {
        vehicle_from_level() * self.level_from_camera()
    }

    /// Centre of camera `cam` (0, 2 or 3) in the vehicle frame.
    fn camera_centre(&self, cam: usize) -> Vector3<f64> {
        let c2 = Vector3::new(CAMERA_FORWARD_OF_LIDAR_M, 0.0, self.height_m);
        let right = self.camera_rotation() * Vector3::x();
        match cam {
            0 => c2 + right * CAM0_RIGHT_OF_CAM2_M,
            3 => c2 + right * STEREO_BASELINE_M,
            _ => c2,
        }
    }

    /// Pose of camera `cam` (0, 2 or 3) in the vehicle frame (`X_vehicle = T·X_cam`).
    pub fn vehicle_from_cam(&self, cam: usize) -> Isometry3<f64> {
        isometry(self.camera_rotation(), self.camera_centre(cam))
    }

    /// Pose of the LiDAR in the vehicle frame: level, axes of the vehicle, above the origin.
    pub fn vehicle_from_velodyne(&self) -> Isometry3<f64> {
        Isometry3::translation(0.0, 0.0, self.lidar_height_m())
    }

    /// Height of the LiDAR above the ground.
    pub fn lidar_height_m(&self) -> f64 {
        self.height_m + LIDAR_ABOVE_CAMERA_M
    }

    /// The ground plane in camera-2 (and camera-3) coordinates.
    pub fn ground_plane(&self) -> GroundPlane {
        self.mount().ground_plane().expect("validated rig")
    }

    pub fn mount(&self) -> CameraMount {
        CameraMount::Angles { height_m: self.height_m, pitch_deg: self.pitch_deg, roll_deg: self.roll_deg }
    }

    /// The drive's `camera.toml` content.
    pub fn camera_file(&self) -> CameraFile {
        CameraFile {
            intrinsics: self.intrinsics,
            mount: self.mount(),
            yaw_deg: Some(self.yaw_deg),
            distortion: Default::default(),
        }
    }

    /// KITTI calibration of the rig: `R_rect_00 = I`, `P_rect_0c = K·[I | t_c]` with `t_c` the
    /// offset of camera 0's centre in camera c (KITTI's structure), `cam_from_velo` = camera 0 from
    /// LiDAR, all cameras `S_rect` = the image size.
    pub fn calibration(&self) -> KittiCalib {
        let k = self.intrinsics.matrix();
        let p = |cam: usize| {
            // X_cam_c = X_cam0 + t_c, with t_c = −(centre of c in camera-0 coordinates).
            let c0 = self.vehicle_from_cam(0);
            let centre_in_cam0 = c0.inverse_transform_point(&self.camera_centre(cam).into());
            let t = -centre_in_cam0.coords;
            let mut kt = Matrix3x4::zeros();
            kt.fixed_view_mut::<3, 3>(0, 0).copy_from(&k);
            kt.fixed_view_mut::<3, 1>(0, 3).copy_from(&(k * t));
            kt
        };
        let cam_from_velo: Matrix4<f64> =
            (self.vehicle_from_cam(0).inverse() * self.vehicle_from_velodyne()).to_homogeneous();
        let size = Some((self.intrinsics.width, self.intrinsics.height));
        KittiCalib {
            p_rect: [Some(p(0)), None, Some(p(2)), Some(p(3))],
            r_rect_00: Matrix3::identity(),
            cam_from_velo,
            image_size: [size, None, size, size],
            source: "synthetic rig".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn rig() -> CameraRig {
        CameraRig { height_m: 1.9, pitch_deg: -2.5, roll_deg: 1.5, yaw_deg: 3.0, ..Preset::Kitti.rig() }
    }

    #[test]
    fn calibration_is_consistent_with_the_poses() {
        let r = rig();
        let calib = r.calibration();
        for cam in [2usize, 3] {
            // KITTI's camera-c frame from the written matrices equals the rig's pose.
            let from_calib = calib.rect_cam_from_velo(cam).unwrap();
            let from_rig = (r.vehicle_from_cam(cam).inverse() * r.vehicle_from_velodyne()).to_homogeneous();
            assert!((from_calib - from_rig).abs().max() < 1e-12, "cam {cam}");
        }
        // P_rect_02 has KITTI's structure: K·[I | (0.06, 0, 0)].
        let p2 = calib.p_rect(2).unwrap();
        assert!((p2[(0, 3)] - r.intrinsics.fx * CAM0_RIGHT_OF_CAM2_M).abs() < 1e-9 && p2[(1, 3)].abs() < 1e-9);
        let p3 = calib.p_rect(3).unwrap();
        let tx = p3[(0, 3)] / r.intrinsics.fx;
        assert!((tx + STEREO_BASELINE_M - CAM0_RIGHT_OF_CAM2_M).abs() < 1e-12);
    }

    #[test]
    fn ground_plane_agrees_with_groco_mode_and_the_pose() {
        let r = rig();
        let plane = r.ground_plane();
        // GroCo/KITTI mode with the plane at the LiDAR's true height gives the same plane.
        let groco = r.calibration().ground_plane(2, r.lidar_height_m()).unwrap();
        assert!((groco.normal_cam - plane.normal_cam).norm() < 1e-12);
        assert!((groco.height_m - plane.height_m).abs() < 1e-12);
        // A camera point on the plane lands at vehicle z = 0.
        let t = r.vehicle_from_cam(2);
        let x = plane.normal_cam * plane.height_m + plane.normal_cam.cross(&Vector3::x()) * 3.0;
        assert!((t.transform_point(&Point3::from(x)).z).abs() < 1e-12);
        // Yaw does not change the plane; pitch up tilts the normal backwards.
        let yawed = CameraRig { yaw_deg: 20.0, ..r }.ground_plane();
        assert!((yawed.normal_cam - plane.normal_cam).norm() < 1e-15);
        let camera_up = CameraRig { pitch_deg: 5.0, roll_deg: 0.0, ..r };
        let axis = camera_up.vehicle_from_cam(2).rotation * Vector3::z();
        assert!(axis.z > 0.08, "pitch > 0 must look up: {axis:?}");
    }
}
