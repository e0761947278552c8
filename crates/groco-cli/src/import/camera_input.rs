//! `groco import --camera FILE`: the recording's lens (intrinsics and distortion) and, when the
//! file has one, its mount: a camera.toml, a ROS camera_info / OpenCV YAML, or KITTI calibration.

use std::path::Path;

use anyhow::{bail, Context, Result};
use groco_core::geometry::calib_yaml::read_lens_calibration;
use groco_core::geometry::distortion::{Distortion, LensCamera};
use groco_core::geometry::ground::GROCO_GROUND_OFFSET_BELOW_LIDAR_M;
use groco_core::geometry::{CameraFile, CameraMount};
use groco_core::kitti::calib::{KeyValues, KittiCalib};

/// Which kind of file `--camera` named.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraFormat {
    CameraToml,
    Yaml,
    Kitti,
}

impl CameraFormat {
    pub fn name(self) -> &'static str {
        match self {
            CameraFormat::CameraToml => "camera.toml",
            CameraFormat::Yaml => "ROS camera_info / OpenCV YAML",
            CameraFormat::Kitti => "KITTI calib_cam_to_cam.txt",
        }
    }
}

/// A mount found in the camera file, and where it came from.
#[derive(Clone, Debug)]
pub struct FileMount {
    pub mount: CameraMount,
    pub what: String,
}

/// The camera of a recording, as `--camera` describes it.
#[derive(Clone, Debug)]
pub struct CameraInput {
    pub format: CameraFormat,
    pub lens: LensCamera,
    pub mount: Option<FileMount>,
}

/// Reads `--camera`: by extension `.toml` (camera.toml, its optional `[distortion]` and `[mount]`),
/// `.yaml`/`.yml` (no mount), or a KITTI `calib_cam_to_cam.txt` or its directory (rectified images:
/// `P_rect_02`, `S_rect_02`; with `calib_velo_to_cam.txt` beside it, GroCo's ground 1.65 m below
/// the LiDAR as the mount).
pub fn read_camera(path: &Path) -> Result<CameraInput> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let with = |format, lens, mount| CameraInput { format, lens, mount };
    if path.is_dir() {
        return read_kitti(path, &path.join("calib_cam_to_cam.txt")).map(|(l, m)| with(CameraFormat::Kitti, l, m));
    }
    match ext.as_deref() {
        Some("toml") => {
            let f = CameraFile::read(path).context("--camera")?;
            let lens = LensCamera { intrinsics: f.intrinsics, distortion: f.distortion };
            let mount = FileMount { mount: f.mount, what: format!("[mount] of {}", path.display()) };
            Ok(with(CameraFormat::CameraToml, lens, Some(mount)))
        }
        Some("yaml" | "yml") => {
            let lens = read_lens_calibration(path).context("--camera")?;
            Ok(with(CameraFormat::Yaml, lens, None))
        }
        Some("txt") => {
            let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            read_kitti(dir, path).map(|(l, m)| with(CameraFormat::Kitti, l, m))
        }
        _ => bail!(
            "--camera {}: unknown kind of camera file: expected camera.toml (.toml), a ROS camera_info or OpenCV \
             YAML (.yaml, .yml), or a KITTI calib_cam_to_cam.txt (or its directory)",
            path.display()
        ),
    }
}

/// Camera 2 of a KITTI raw calibration (rectified: no distortion) and, with `calib_velo_to_cam.txt`
/// in `dir`, GroCo's ground plane as its mount.
fn read_kitti(dir: &Path, c2c_path: &Path) -> Result<(LensCamera, Option<FileMount>)> {
    if !c2c_path.is_file() {
        bail!("--camera {}: no such KITTI calibration file", c2c_path.display());
    }
    let c2c = KeyValues::read(c2c_path).context("--camera")?;
    let v2c_path = dir.join("calib_velo_to_cam.txt");
    let has_velo = v2c_path.is_file();
    let v2c = if has_velo {
        KeyValues::read(&v2c_path).context("--camera")?
    } else {
        // Only the intrinsics are used: a neutral LiDAR transform stands in.
        KeyValues::parse("R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n", &v2c_path)?
    };
    let calib = KittiCalib::from_raw(&c2c, &v2c, c2c_path).context("--camera")?;
    let size = calib.image_size(2, None).context("--camera")?;
    let intrinsics = calib.intrinsics(2, size).context("--camera")?;
    let mount = if has_velo {
        let plane = calib.ground_plane(2, GROCO_GROUND_OFFSET_BELOW_LIDAR_M).context("--camera")?;
        let n = plane.normal_cam;
        Some(FileMount {
            mount: CameraMount::Plane { ground_normal: [n.x, n.y, n.z], height_m: plane.height_m },
            what: format!(
                "GroCo's ground {GROCO_GROUND_OFFSET_BELOW_LIDAR_M} m below the LiDAR of {}",
                v2c_path.display()
            ),
        })
    } else {
        None
    };
    Ok((LensCamera { intrinsics, distortion: Distortion::None }, mount))
}
