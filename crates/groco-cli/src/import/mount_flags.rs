//! The mount flags of `groco import` (`--height-m --pitch-deg --roll-deg`, or `--mount-pose` with
//! `--pose-frame`) and the ground plane they give, over the camera file's `[mount]`.

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use groco_core::geometry::{CameraMount, GroundPlane, PoseFrame};

use super::camera_input::FileMount;
use crate::common::{finite_f64, positive_f64};

/// The frame `--mount-pose` gives the pose of (REP-103).
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum PoseFrameArg {
    /// The camera's optical frame (x right, y down, z forward).
    Optical,
    /// The camera's body frame (x forward, y left, z up).
    Body,
}

/// `--mount-pose "x y z qx qy qz qw"`: translation (metres) and unit quaternion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MountPose {
    pub translation_m: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

/// Parses `x y z qx qy qz qw` (seven finite numbers, blank- or comma-separated; the quaternion's
/// norm is checked with the mount).
pub fn parse_mount_pose(s: &str) -> Result<MountPose, String> {
    let parts: Vec<&str> = s.split(|c: char| c.is_whitespace() || c == ',').filter(|p| !p.is_empty()).collect();
    let bad = || format!("expected seven numbers \"x y z qx qy qz qw\" (metres, unit quaternion), got '{s}'");
    if parts.len() != 7 {
        return Err(bad());
    }
    let mut v = [0f64; 7];
    for (slot, p) in v.iter_mut().zip(&parts) {
        *slot = p.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(bad)?;
    }
    Ok(MountPose { translation_m: [v[0], v[1], v[2]], rotation_xyzw: [v[3], v[4], v[5], v[6]] })
}

/// How the camera sits above the ground: these flags override the camera file's `[mount]`.
#[derive(Args, Debug, Clone)]
pub struct MountFlags {
    /// Camera centre above the ground, metres (required when the camera file has no mount).
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub height_m: Option<f64>,
    /// Camera pitch, degrees (> 0 looks up; default 0, or the file's).
    #[arg(long, value_parser = finite_f64, allow_negative_numbers = true)]
    pub pitch_deg: Option<f64>,
    /// Camera roll, degrees (> 0 clockwise about the optical axis seen from behind; default 0, or the file's).
    #[arg(long, value_parser = finite_f64, allow_negative_numbers = true)]
    pub roll_deg: Option<f64>,
    /// The camera's pose "x y z qx qy qz qw" in a ground-aligned vehicle frame (REP-103: x forward,
    /// y left, z up, the ground at z = 0), instead of --height-m/--pitch-deg/--roll-deg.
    #[arg(long, value_parser = parse_mount_pose, allow_hyphen_values = true,
          conflicts_with_all = ["height_m", "pitch_deg", "roll_deg"], value_name = "X Y Z QX QY QZ QW")]
    pub mount_pose: Option<MountPose>,
    /// Which camera frame --mount-pose places: optical (x right, y down, z forward) or body
    /// (x forward, y left, z up).
    #[arg(long, value_enum, default_value_t = PoseFrameArg::Optical, requires = "mount_pose")]
    pub pose_frame: PoseFrameArg,
}

/// The resolved mount: the ground plane and a description of where it came from.
#[derive(Clone, Debug)]
pub struct ResolvedMount {
    pub plane: GroundPlane,
    pub source: String,
}

impl MountFlags {
    fn any_angle_flag(&self) -> bool {
        self.height_m.is_some() || self.pitch_deg.is_some() || self.roll_deg.is_some()
    }

    /// The mount: `--mount-pose`, else the file's `[mount]` with any of `--height-m --pitch-deg
    /// --roll-deg` replacing its value, else those flags alone (`--height-m` required, pitch and
    /// roll 0 by default); an error when there is none.
    pub fn resolve(&self, file: Option<&FileMount>, camera_flag: &str) -> Result<ResolvedMount> {
        let (mount, source) = if let Some(p) = &self.mount_pose {
            let frame = match self.pose_frame {
                PoseFrameArg::Optical => PoseFrame::Optical,
                PoseFrameArg::Body => PoseFrame::Body,
            };
            let mount = CameraMount::Pose { translation_m: p.translation_m, rotation_xyzw: p.rotation_xyzw, frame };
            let frame_name = self.pose_frame.to_possible_value().expect("no skipped variants").get_name().to_owned();
            (mount, format!("--mount-pose (--pose-frame {frame_name})"))
        } else if let Some(f) = file {
            if !self.any_angle_flag() {
                (f.mount, f.what.clone())
            } else {
                let plane = f.mount.ground_plane().with_context(|| f.what.clone())?;
                let (pitch, roll) = plane.pitch_roll_deg();
                let mount = CameraMount::Angles {
                    height_m: self.height_m.unwrap_or(plane.height_m),
                    pitch_deg: self.pitch_deg.unwrap_or(pitch),
                    roll_deg: self.roll_deg.unwrap_or(roll),
                };
                (mount, format!("{} overridden by {}", f.what, self.flag_names()))
            }
        } else {
            let Some(height_m) = self.height_m else {
                bail!(
                    "{camera_flag} has no mount: give the camera's height above the ground with --height-m M \
                     (and --pitch-deg, --roll-deg when not level), or its pose with --mount-pose \"x y z qx qy qz qw\""
                );
            };
            let mount = CameraMount::Angles {
                height_m,
                pitch_deg: self.pitch_deg.unwrap_or(0.0),
                roll_deg: self.roll_deg.unwrap_or(0.0),
            };
            (mount, self.flag_names())
        };
        let plane = mount.ground_plane().with_context(|| format!("the mount from {source}"))?;
        if plane.normal_cam.y <= 0.0 {
            bail!(
                "the mount from {source} puts the ground above the camera (ground normal {:?} in camera coordinates, \
                 y down): check the signs of the pose or angles",
                plane.normal_cam.as_slice()
            );
        }
        Ok(ResolvedMount { plane, source })
    }

    fn flag_names(&self) -> String {
        let mut v = Vec::new();
        for (name, val) in
            [("--height-m", self.height_m), ("--pitch-deg", self.pitch_deg), ("--roll-deg", self.roll_deg)]
        {
            if let Some(x) = val {
                v.push(format!("{name} {x}"));
            }
        }
        v.join(" ")
    }
}
