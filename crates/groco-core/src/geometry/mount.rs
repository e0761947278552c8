//! Rotations (GroCo's pitch/yaw/roll order), the ground plane in camera coordinates and the
//! camera mount (height and orientation above a flat ground). Conventions: `docs/conventions.md`.

use nalgebra::{Matrix3, Vector3};

use super::intrinsics::CameraError;

/// A camera rotation given as GroCo's `--rotations PITCH YAW ROLL`, in degrees.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rotation {
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    pub roll_deg: f64,
}

impl Rotation {
    pub fn new(pitch_deg: f64, yaw_deg: f64, roll_deg: f64) -> Self {
        Self { pitch_deg, yaw_deg, roll_deg }
    }

    pub fn is_identity(&self) -> bool {
        self.pitch_deg == 0.0 && self.yaw_deg == 0.0 && self.roll_deg == 0.0
    }

    /// `R = Rz(roll)·Ry(yaw)·Rx(pitch)` (GroCo's `mono_dataset.py`; docs/conventions.md). It maps
    /// coordinates in the rotated camera to the original camera: `X_orig = R·X_rot`. Positive
    /// pitch: the camera looks up.
    pub fn matrix(&self) -> Matrix3<f64> {
        rot_z(self.roll_deg.to_radians()) * rot_y(self.yaw_deg.to_radians()) * rot_x(self.pitch_deg.to_radians())
    }
}

/// Rotation about the camera x axis (right) by `a` radians.
pub fn rot_x(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation about the camera y axis (down) by `a` radians.
pub fn rot_y(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about the camera z axis (forward) by `a` radians.
pub fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// The ground plane in camera coordinates: `{X : normal_cam · X = height_m}`, with `normal_cam` the
/// unit normal pointing from the camera down towards the ground and `height_m > 0` the distance
/// of the camera centre to the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundPlane {
    pub normal_cam: Vector3<f64>,
    pub height_m: f64,
}

impl GroundPlane {
    /// Validated constructor; the normal is normalised to unit length.
    pub fn new(normal_cam: Vector3<f64>, height_m: f64) -> Result<Self, CameraError> {
        let n = normal_cam.norm();
        if !(n.is_finite() && n > 1e-9) {
            return Err(CameraError::Mount(format!(
                "ground_normal must be a non-zero finite vector, got {normal_cam:?}"
            )));
        }
        if !(height_m.is_finite() && height_m > 0.0) {
            return Err(CameraError::Mount(format!("height_m must be a finite positive number, got {height_m}")));
        }
        Ok(Self { normal_cam: normal_cam / n, height_m })
    }

    /// The same plane seen from a camera rotated by `r` (`X_orig = r·X_rot`): `n_rot = rᵀ·n`.
    pub fn in_rotated_camera(&self, r: &Matrix3<f64>) -> Self {
        Self { normal_cam: r.transpose() * self.normal_cam, height_m: self.height_m }
    }

    /// Pitch and roll (degrees) of the camera that sees this plane, inverse of
    /// [`CameraMount::Angles`]: `n = (Rz(roll)·Rx(pitch))ᵀ·(0, 1, 0)`.
    pub fn pitch_roll_deg(&self) -> (f64, f64) {
        let n = self.normal_cam;
        // n = Rx(p)ᵀ·Rz(r)ᵀ·(0, 1, 0) = (sin r, cos r·cos p, −cos r·sin p)
        let roll = n.x.clamp(-1.0, 1.0).asin();
        let pitch = (-n.z).atan2(n.y);
        (pitch.to_degrees(), roll.to_degrees())
    }
}

/// How the camera sits above the ground (yaw never changes the ground prior).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraMount {
    /// Height above the ground and orientation relative to a level camera: the camera is a level
    /// camera rotated by `Rz(roll)·Rx(pitch)`; positive pitch looks up, positive roll turns the
    /// camera clockwise about its optical axis as seen from behind.
    Angles { height_m: f64, pitch_deg: f64, roll_deg: f64 },
    /// The ground plane in camera coordinates, `ground_normal · X = height_m`.
    Plane { ground_normal: [f64; 3], height_m: f64 },
    /// The camera's pose in a ground-aligned vehicle frame (REP-103: x forward, y left, z up, the
    /// xy-plane on the ground, as URDF/TF's `base_footprint`): `rotation_xyzw` is the unit
    /// quaternion (ROS order x y z w) rotating `frame` coordinates into the vehicle frame,
    /// `translation_m` the camera centre there; the height is `translation_m[2]`.
    Pose { translation_m: [f64; 3], rotation_xyzw: [f64; 4], frame: PoseFrame },
}

/// The camera frame whose pose a [`CameraMount::Pose`] gives (REP-103 / REP-105 names).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseFrame {
    /// The optical frame, groco's camera frame: x right, y down, z forward (ROS `*_optical_frame`).
    Optical,
    /// A REP-103 camera link: x forward, y left, z up.
    Body,
}

/// Largest accepted deviation of a quaternion's norm from 1 (six printed decimals are ~1e-6 off).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// `body_from_optical`: optical coordinates (x right, y down, z forward) into REP-103 body
/// coordinates (x forward, y left, z up); its columns are the optical axes in the body frame.
pub fn body_from_optical() -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
}

/// The rotation matrix of a quaternion in ROS order `[x, y, z, w]`, normalised; refuses a
/// non-finite one or a norm more than [`QUATERNION_NORM_TOLERANCE`] from 1.
pub fn rotation_from_xyzw(q: [f64; 4]) -> Result<Matrix3<f64>, CameraError> {
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if !(norm.is_finite() && (norm - 1.0).abs() <= QUATERNION_NORM_TOLERANCE) {
        return Err(CameraError::Mount(format!(
            "rotation_xyzw must be a unit quaternion [x, y, z, w], got {q:?} with norm {norm}"
        )));
    }
    let [x, y, z, w] = q.map(|c| c / norm);
    Ok(Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - z * w),
        2.0 * (x * z + y * w),
        2.0 * (x * y + z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - x * w),
        2.0 * (x * z - y * w),
        2.0 * (y * z + x * w),
        1.0 - 2.0 * (x * x + y * y),
    ))
}

/// The ground plane of a camera posed in a ground-aligned REP-103 vehicle frame: normal
/// `R_vehicle_from_opticalᵀ·(0, 0, −1)`, height `translation_m[2]` (> 0).
fn pose_ground_plane(
    translation_m: [f64; 3],
    rotation_xyzw: [f64; 4],
    frame: PoseFrame,
) -> Result<GroundPlane, CameraError> {
    if !translation_m.iter().all(|t| t.is_finite()) {
        return Err(CameraError::Mount(format!("translation_m must be finite, got {translation_m:?}")));
    }
    let height_m = translation_m[2];
    if height_m <= 0.0 {
        return Err(CameraError::Mount(format!(
            "translation_m[2] is the camera's height above the ground (z up) and must be > 0, got {height_m}"
        )));
    }
    let vehicle_from_frame = rotation_from_xyzw(rotation_xyzw)?;
    let vehicle_from_optical = match frame {
        PoseFrame::Optical => vehicle_from_frame,
        PoseFrame::Body => vehicle_from_frame * body_from_optical(),
    };
    GroundPlane::new(vehicle_from_optical.transpose() * Vector3::new(0.0, 0.0, -1.0), height_m)
}

impl CameraMount {
    /// The ground plane in this camera's coordinates.
    pub fn ground_plane(&self) -> Result<GroundPlane, CameraError> {
        match *self {
            CameraMount::Angles { height_m, pitch_deg, roll_deg } => {
                if !(pitch_deg.is_finite() && roll_deg.is_finite()) {
                    return Err(CameraError::Mount(format!("pitch/roll must be finite, got {pitch_deg}, {roll_deg}")));
                }
                let r = Rotation::new(pitch_deg, 0.0, roll_deg).matrix();
                GroundPlane::new(r.transpose() * Vector3::new(0.0, 1.0, 0.0), height_m)
            }
            CameraMount::Plane { ground_normal, height_m } => GroundPlane::new(Vector3::from(ground_normal), height_m),
            CameraMount::Pose { translation_m, rotation_xyzw, frame } => {
                pose_ground_plane(translation_m, rotation_xyzw, frame)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_order_and_signs() {
        // Positive pitch: the optical axis of the rotated camera points up (negative y).
        let axis = Rotation::new(5.0, 0.0, 0.0).matrix() * Vector3::z();
        assert!(axis.y < 0.0 && (axis.y + 5f64.to_radians().sin()).abs() < 1e-12);
        // Positive yaw: the optical axis turns right (positive x).
        let axis = Rotation::new(0.0, 5.0, 0.0).matrix() * Vector3::z();
        assert!(axis.x > 0.0);
        // Order Rz·Ry·Rx.
        let r = Rotation::new(3.0, 7.0, -2.0).matrix();
        let e = rot_z((-2f64).to_radians()) * rot_y(7f64.to_radians()) * rot_x(3f64.to_radians());
        assert!((r - e).abs().max() < 1e-15);
        assert!((r * r.transpose() - Matrix3::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn mount_angles_give_expected_plane() {
        let p = CameraMount::Angles { height_m: 1.65, pitch_deg: 0.0, roll_deg: 0.0 }.ground_plane().unwrap();
        assert!((p.normal_cam - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-15);
        // Looking up by 3 degrees: the ground normal leans backwards (negative z).
        let p = CameraMount::Angles { height_m: 2.2, pitch_deg: 3.0, roll_deg: -4.0 }.ground_plane().unwrap();
        assert!(p.normal_cam.z < 0.0);
        let (pitch, roll) = p.pitch_roll_deg();
        assert!((pitch - 3.0).abs() < 1e-12 && (roll + 4.0).abs() < 1e-12, "{pitch} {roll}");
        // Plane form is normalised.
        let q = CameraMount::Plane { ground_normal: [0.0, 2.0, 0.0], height_m: 1.5 }.ground_plane().unwrap();
        assert_eq!(q.normal_cam, Vector3::new(0.0, 1.0, 0.0));
        assert!(CameraMount::Plane { ground_normal: [0.0; 3], height_m: 1.5 }.ground_plane().is_err());
        assert!(CameraMount::Angles { height_m: -1.0, pitch_deg: 0.0, roll_deg: 0.0 }.ground_plane().is_err());
    }

    /// Quaternion `[x, y, z, w]` of a rotation by `deg` about a unit `axis`.
    fn quat(axis: [f64; 3], deg: f64) -> [f64; 4] {
        let (s, c) = (0.5 * deg.to_radians()).sin_cos();
        [axis[0] * s, axis[1] * s, axis[2] * s, c]
    }

    /// Hamilton product `a ⊗ b` (apply `b`, then `a`), `[x, y, z, w]`.
    fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
        let ([ax, ay, az, aw], [bx, by, bz, bw]) = (a, b);
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    }

    /// The optical frame's orientation in the body frame (ROS's usual `(-0.5, 0.5, -0.5, 0.5)`).
    const OPTICAL_IN_BODY: [f64; 4] = [-0.5, 0.5, -0.5, 0.5];

    fn pose(t: [f64; 3], q: [f64; 4], frame: PoseFrame) -> GroundPlane {
        CameraMount::Pose { translation_m: t, rotation_xyzw: q, frame }.ground_plane().unwrap()
    }

    fn same_plane(a: &GroundPlane, b: &GroundPlane) -> bool {
        (a.normal_cam - b.normal_cam).norm() < 1e-12 && (a.height_m - b.height_m).abs() < 1e-12
    }

    #[test]
    fn pose_of_a_level_camera() {
        assert!((rotation_from_xyzw(OPTICAL_IN_BODY).unwrap() - body_from_optical()).abs().max() < 1e-15);
        let level = pose([0.3, 0.0, 1.5], [0.0, 0.0, 0.0, 1.0], PoseFrame::Body);
        assert!((level.normal_cam - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-15 && level.height_m == 1.5);
        assert!(same_plane(&level, &pose([0.3, 0.0, 1.5], OPTICAL_IN_BODY, PoseFrame::Optical)));
        // Yaw and the camera's x, y position do not move the ground.
        let yawed = pose([2.0, -1.0, 1.5], quat([0.0, 0.0, 1.0], 30.0), PoseFrame::Body);
        assert!(same_plane(&level, &yawed));
    }

    #[test]
    fn pose_pitch_and_roll_agree_with_the_angles_form() {
        // REP-103: a positive rotation about y (left) turns x (forward) down.
        let down5 = pose([0.0, 0.0, 1.65], quat([0.0, 1.0, 0.0], 5.0), PoseFrame::Body);
        let angles = CameraMount::Angles { height_m: 1.65, pitch_deg: -5.0, roll_deg: 0.0 }.ground_plane().unwrap();
        assert!(same_plane(&down5, &angles), "{down5:?} {angles:?}");
        assert!(down5.normal_cam.z > 0.0);
        // A positive rotation about x (forward) lifts y (left): the right side dips, groco's roll > 0.
        let roll = pose([0.0, 0.0, 1.65], quat([1.0, 0.0, 0.0], 4.0), PoseFrame::Body);
        let angles = CameraMount::Angles { height_m: 1.65, pitch_deg: 0.0, roll_deg: 4.0 }.ground_plane().unwrap();
        assert!(same_plane(&roll, &angles), "{roll:?} {angles:?}");
        // Both: Rz(roll)·Rx(pitch) is roll about forward after pitch about −left.
        let q = qmul(quat([1.0, 0.0, 0.0], -2.5), quat([0.0, 1.0, 0.0], -3.0));
        let both = pose([0.0, 0.0, 2.2], q, PoseFrame::Body);
        let angles = CameraMount::Angles { height_m: 2.2, pitch_deg: 3.0, roll_deg: -2.5 }.ground_plane().unwrap();
        assert!(same_plane(&both, &angles), "{both:?} {angles:?}");
        // The optical frame of the same physical mount: q_vehicle_from_optical = q · q_body_from_optical.
        let optical = pose([0.0, 0.0, 2.2], qmul(q, OPTICAL_IN_BODY), PoseFrame::Optical);
        assert!(same_plane(&both, &optical), "{both:?} {optical:?}");
    }

    #[test]
    fn bad_poses_are_refused_with_the_value() {
        let m = |t: [f64; 3], q: [f64; 4]| {
            CameraMount::Pose { translation_m: t, rotation_xyzw: q, frame: PoseFrame::Body }.ground_plane()
        };
        let e = m([0.0, 0.0, -1.2], [0.0, 0.0, 0.0, 1.0]).unwrap_err().to_string();
        assert!(e.contains("translation_m[2]") && e.contains("-1.2"), "{e}");
        let e = m([0.0, 0.0, 1.2], [0.0, 0.0, 0.0, 2.0]).unwrap_err().to_string();
        assert!(e.contains("rotation_xyzw") && e.contains("norm 2"), "{e}");
        assert!(m([0.0, 0.0, 1.2], [0.0, 0.0, 0.0, f64::NAN]).is_err());
        assert!(m([f64::INFINITY, 0.0, 1.2], [0.0, 0.0, 0.0, 1.0]).is_err());
        // Within tolerance: normalised.
        let p = m([0.0, 0.0, 1.2], [0.0, 0.0, 0.0, 1.0005]).unwrap();
        assert!((p.normal_cam - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    }
}
