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
}
