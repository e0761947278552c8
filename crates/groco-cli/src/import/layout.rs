//! The KITTI raw layout `groco import` writes (as `groco synth`): names of dates, drives and
//! frames, the calibration files and `camera.toml` from one pinhole camera and ground plane, and
//! the split lists.

use std::path::Path;

use anyhow::{bail, Context, Result};
use groco_core::geometry::distortion::Distortion;
use groco_core::geometry::ground::GROCO_GROUND_OFFSET_BELOW_LIDAR_M;
use groco_core::geometry::{CameraFile, CameraMount, GroundPlane};
use groco_core::kitti::calib::{raw_calib_texts, KittiCalib};
use groco_core::Intrinsics;
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};

/// Parses `--date YYYY_MM_DD` (a calendar day, KITTI's date directory name).
pub fn parse_date(s: &str) -> Result<String, String> {
    let bad = || format!("expected a date YYYY_MM_DD (KITTI's date directory name), got '{s}'");
    let parts: Vec<&str> = s.split('_').collect();
    if parts.len() != 3 || parts[0].len() != 4 || parts[1].len() != 2 || parts[2].len() != 2 {
        return Err(bad());
    }
    let nums: Vec<u32> = parts.iter().map(|p| p.parse::<u32>().map_err(|_| bad())).collect::<Result<_, _>>()?;
    let (y, m, d) = (nums[0], nums[1], nums[2]);
    let leap = (y % 4 == 0 && y % 100 != 0) || y % 400 == 0;
    let days = [31, if leap { 29 } else { 28 }, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31];
    if !(1..=12).contains(&m) || d == 0 || d > days[m as usize - 1] {
        return Err(bad());
    }
    Ok(s.to_string())
}

/// Today's date (UTC) as `YYYY_MM_DD`.
pub fn today() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}_{m:02}_{d:02}")
}

/// `DATE/DATE_drive_NNNN_sync` of drive `i` (from 0; numbered from 1).
pub fn drive_name(date: &str, i: usize) -> String {
    format!("{date}/{date}_drive_{:04}_sync", i + 1)
}

/// The frame file of kept frame `k` of a drive, relative to the drive directory.
pub fn frame_file(k: usize) -> String {
    format!("image_02/data/{k:010}.png")
}

/// Whether a top-level entry is one `groco import` writes (what `--force` may replace).
pub fn is_import_entry(path: &Path) -> bool {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let is_dir = path.is_dir();
    let date = name.len() == 10
        && name.bytes().enumerate().all(|(i, b)| if i == 4 || i == 7 { b == b'_' } else { b.is_ascii_digit() });
    match name.as_str() {
        "import.json" | "mount_check.png" => !is_dir,
        "splits" => is_dir,
        _ => is_dir && date,
    }
}

/// The LiDAR-frame transform of the written calibration: a virtual Velodyne (x forward, y left,
/// z up) 1.65 m above the ground below the camera, so that GroCo's KITTI-mode ground (`z_velo =
/// −1.65 m`) is the mount's plane too.
fn cam_from_velo(plane: &GroundPlane) -> Result<Matrix4<f64>> {
    let n = plane.normal_cam;
    let up = -n;
    let forward = Vector3::z() - n * n.z;
    if forward.norm() < 1e-6 {
        bail!("the camera looks straight down or up: no forward direction for the calibration's LiDAR frame");
    }
    let forward = forward.normalize();
    let left = up.cross(&forward);
    let r = Matrix3::from_columns(&[forward, left, up]);
    let t = n * (plane.height_m - GROCO_GROUND_OFFSET_BELOW_LIDAR_M);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    Ok(m)
}

/// The texts of `calib_cam_to_cam.txt`, `calib_velo_to_cam.txt` and the drives' `camera.toml`,
/// all from `k` (the undistorted, cropped camera) and `plane`: `P_rect_00 = P_rect_02 = [K | 0]`.
pub fn calibration_texts(k: &Intrinsics, plane: &GroundPlane) -> Result<(String, String, String)> {
    let mut p = Matrix3x4::zeros();
    p.fixed_view_mut::<3, 3>(0, 0).copy_from(&k.matrix());
    let calib = KittiCalib {
        p_rect: [Some(p), None, Some(p), None],
        r_rect_00: Matrix3::identity(),
        cam_from_velo: cam_from_velo(plane)?,
        image_size: [Some((k.width, k.height)), None, Some((k.width, k.height)), None],
        source: "groco import".into(),
    };
    let (c2c, v2c) = raw_calib_texts(&calib, "01-Jan-2026 00:00:00");
    let n = plane.normal_cam;
    let file = CameraFile {
        intrinsics: *k,
        mount: CameraMount::Plane { ground_normal: [n.x, n.y, n.z], height_m: plane.height_m },
        yaw_deg: None,
        distortion: Distortion::None,
    };
    Ok((c2c, v2c, file.to_toml_plane_form()))
}

/// Writes a file of the staged tree, creating its directory.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// The split lines of a drive of `frames` kept frames: the last `round(val_fraction·frames)`
/// frames (at least 3 when any) are the validation tail; each part lists its frames that have
/// both neighbours inside it. Returns (train lines, val lines).
pub fn split_lines(drive: &str, frames: usize, val_fraction: f64) -> (Vec<String>, Vec<String>) {
    let mut tail = (frames as f64 * val_fraction).round() as usize;
    if tail < 3 || frames - tail.min(frames) < 3 {
        tail = 0;
    }
    let head = frames - tail;
    let line = |f: usize| format!("{drive} {f} l");
    let train = (1..head.saturating_sub(1)).map(line).collect();
    let val = if tail > 0 { (head + 1..frames - 1).map(line).collect() } else { vec![] };
    (train, val)
}

#[cfg(test)]
mod tests {
    use super::*;
    use groco_core::geometry::CameraFile;
    use groco_core::kitti::calib::KeyValues;

    #[test]
    fn dates_names_and_entries() {
        assert_eq!(parse_date("2024_02_29"), Ok("2024_02_29".into()));
        assert!(parse_date("2023_02_29").unwrap_err().contains("'2023_02_29'"));
        assert!(parse_date("2024-01-01").is_err());
        assert!(parse_date(&today()).is_ok());
        assert_eq!(drive_name("2026_01_01", 0), "2026_01_01/2026_01_01_drive_0001_sync");
        assert_eq!(frame_file(12), "image_02/data/0000000012.png");
    }

    #[test]
    fn splits_keep_both_neighbours_inside_their_part() {
        let (t, v) = split_lines("d", 20, 0.1);
        // 20 frames, 10 %: a tail of 2 is too short, all frames train.
        assert_eq!((t.len(), v.len()), (18, 0));
        let (t, v) = split_lines("d", 40, 0.1);
        assert_eq!(t.first().unwrap(), "d 1 l");
        assert_eq!(t.last().unwrap(), "d 34 l");
        assert_eq!(v, ["d 37 l", "d 38 l"]);
        let (t, v) = split_lines("d", 3, 0.5);
        assert_eq!((t, v), (vec!["d 1 l".to_string()], vec![]));
    }

    #[test]
    fn the_calibration_and_camera_toml_describe_one_camera_and_one_ground() {
        let k = Intrinsics::new(210.5, 209.0, 161.25, 40.75, 320, 90).unwrap();
        let plane = CameraMount::Angles { height_m: 1.3, pitch_deg: -4.0, roll_deg: 1.5 }.ground_plane().unwrap();
        let (c2c, v2c, toml) = calibration_texts(&k, &plane).unwrap();
        let calib = KittiCalib::from_raw(
            &KeyValues::parse(&c2c, Path::new("c2c")).unwrap(),
            &KeyValues::parse(&v2c, Path::new("v2c")).unwrap(),
            Path::new("mem"),
        )
        .unwrap();
        let kc = calib.intrinsics(2, calib.image_size(2, None).unwrap()).unwrap();
        let file = CameraFile::parse(&toml, Path::new("camera.toml")).unwrap();
        assert_eq!(file.intrinsics, k);
        for (a, b) in [(kc.fx, k.fx), (kc.fy, k.fy), (kc.cx, k.cx), (kc.cy, k.cy)] {
            assert!((a - b).abs() <= 1e-10 * b.abs(), "{a} vs {b}");
        }
        // GroCo's KITTI-mode plane of the calibration is the mount's plane.
        let groco = calib.ground_plane(2, GROCO_GROUND_OFFSET_BELOW_LIDAR_M).unwrap();
        assert!((groco.normal_cam - plane.normal_cam).norm() < 1e-9, "{groco:?} vs {plane:?}");
        assert!((groco.height_m - plane.height_m).abs() < 1e-9);
        let fp = file.ground_plane();
        assert!((fp.normal_cam - plane.normal_cam).norm() < 1e-12 && (fp.height_m - plane.height_m).abs() < 1e-12);
    }
}
