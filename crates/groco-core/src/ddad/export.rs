//! DDAD (DGP layout) → KITTI raw layout, so that groco's KITTI reader, trainer and evaluator run
//! on DDAD cameras unchanged: the camera-transfer experiment of the paper (Table 3: train on one
//! camera, evaluate on the others) becomes `groco ddad-export` + `groco train` + `groco eval`.
//!
//! Per scene and camera one drive `ddad_sSSS_camCC/ddad_sSSS_camCC_drive_0000_sync/` with:
//! `image_02/data/%010d.<jpg|png>` (the DGP image, hard-linked or copied; frame = sample index),
//! `proj_depth/groundtruth/image_02/%010d.png` (the sample's LiDAR projected into the camera at the
//! native size, KITTI uint16 depth×256, 0 = none), `camera.toml` (intrinsics + the vehicle-frame
//! ground `z = 0` as the camera's plane), and the date folder's `calib_cam_to_cam.txt` /
//! `calib_velo_to_cam.txt` (`P_rect_02 = [K | 0]`, the "velodyne" frame = the vehicle frame).
//! Split files list every frame whose two temporal neighbours exist: train cameras in
//! `train_files.txt`, test cameras in `val_files.txt` and `test_files.txt`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix3x4};

use crate::ddad::{ground_plane, project_lidar, DdadDataset, DdadError, DdadScene};
use crate::geometry::camera_file::CameraFile;
use crate::geometry::CameraMount;
use crate::io::png::write_depth_png;
use crate::kitti::calib::{raw_calib_texts, KittiCalib};

/// Why an export fails; each names the file, scene or camera at fault.
#[derive(Debug, thiserror::Error)]
pub enum DdadExportError {
    #[error(transparent)]
    Ddad(#[from] DdadError),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Png { path: PathBuf, message: String },
    #[error("{0}")]
    Options(String),
}

/// What to export.
#[derive(Clone, Debug)]
pub struct DdadExportOptions {
    /// Cameras whose frames go to `train_files.txt` (`CAMERA_01`, ...).
    pub train_cameras: Vec<String>,
    /// Cameras whose frames go to `val_files.txt` and `test_files.txt`.
    pub test_cameras: Vec<String>,
    /// DGP split id ("0" train, "1" val, "2" test); `None` = every scene of the index.
    pub split: Option<String>,
    /// Hard-link the images instead of copying them (falls back to a copy across file systems).
    pub link_images: bool,
}

/// What was written.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DdadExportSummary {
    /// Drives written (scene × camera with at least one image).
    pub drives: usize,
    /// Frames written (images with their GT).
    pub frames: usize,
    /// Lines of train / val / test split files.
    pub train_lines: usize,
    pub test_lines: usize,
    /// Warnings (missing scenes, cameras without images), one line each.
    pub warnings: Vec<String>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DdadExportError + '_ {
    move |source| DdadExportError::Io { path: path.to_path_buf(), source }
}

/// The short camera tag of drive names: `CAMERA_01` → `cam01`.
fn camera_tag(camera: &str) -> String {
    format!("cam{}", camera.trim_start_matches("CAMERA_").to_ascii_lowercase())
}

/// Exports `root` (a DGP dataset) into `out` in KITTI raw layout (see the module doc). `out` must
/// not exist or be empty; `progress(done, total)` is called per scene.
pub fn export_kitti_layout(
    root: &Path,
    out: &Path,
    opts: &DdadExportOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<DdadExportSummary, DdadExportError> {
    if opts.train_cameras.is_empty() && opts.test_cameras.is_empty() {
        return Err(DdadExportError::Options("no camera to export (give train and/or test cameras)".into()));
    }
    if let Some(c) = opts.train_cameras.iter().find(|c| opts.test_cameras.contains(c)) {
        return Err(DdadExportError::Options(format!("{c} is both a train and a test camera")));
    }
    let ds = DdadDataset::open(root)?;
    let mut summary = DdadExportSummary::default();
    summary.warnings.extend(ds.missing_warning());
    let scenes = match &opts.split {
        Some(id) => {
            if !ds.splits.contains_key(id) {
                return Err(DdadExportError::Options(format!(
                    "{}: no split {id:?} (it has: {})",
                    ds.index_path.display(),
                    ds.splits.keys().cloned().collect::<Vec<_>>().join(", ")
                )));
            }
            ds.split_scene_files(id)
        }
        None => ds.scene_files(),
    };
    if scenes.is_empty() {
        return Err(DdadExportError::Options(format!("{}: no scene file present", ds.index_path.display())));
    }
    let mut splits: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    let cameras: Vec<(&String, bool)> =
        opts.train_cameras.iter().map(|c| (c, true)).chain(opts.test_cameras.iter().map(|c| (c, false))).collect();
    // Every scene and camera checked before anything is written, so a bad camera name or a broken
    // scene leaves no half-written tree.
    for scene_path in &scenes {
        let scene = DdadScene::load(scene_path)?;
        for &(camera, _) in &cameras {
            ground_plane(scene.camera(camera)?)?;
        }
    }
    for (si, scene_path) in scenes.iter().enumerate() {
        let scene = DdadScene::load(scene_path)?;
        for &(camera, train) in &cameras {
            let cam = scene.camera(camera)?;
            let date = format!("ddad_s{si:03}_{}", camera_tag(camera));
            let drive = format!("{date}/{date}_drive_0000_sync");
            let mut present = Vec::with_capacity(scene.samples.len());
            for s in &scene.samples {
                present.push(s.images.get(camera).is_some_and(|p| p.is_file()));
            }
            if !present.iter().any(|&p| p) {
                summary.warnings.push(format!(
                    "warning: {}: no image of {camera} present, camera left out of this scene",
                    scene_path.display()
                ));
                continue;
            }
            let date_dir = out.join(&date);
            let drive_dir = out.join(&drive);
            for d in ["image_02/data", "proj_depth/groundtruth/image_02"] {
                std::fs::create_dir_all(drive_dir.join(d)).map_err(io_err(&drive_dir))?;
            }
            let k = cam.intrinsics;
            let mut p = Matrix3x4::zeros();
            p.fixed_view_mut::<3, 3>(0, 0).copy_from(&k.matrix());
            let calib = KittiCalib {
                p_rect: [Some(p), None, Some(p), None],
                r_rect_00: Matrix3::identity(),
                cam_from_velo: cam.cam_from_vehicle().to_homogeneous(),
                image_size: [Some((k.width, k.height)), None, Some((k.width, k.height)), None],
                source: scene_path.clone(),
            };
            let (c2c, v2c) = raw_calib_texts(&calib, "01-Jan-2019 00:00:00");
            for (name, text) in [("calib_cam_to_cam.txt", c2c), ("calib_velo_to_cam.txt", v2c)] {
                let path = date_dir.join(name);
                crate::io::write_atomic(&path, text.as_bytes()).map_err(io_err(&path))?;
            }
            let plane = ground_plane(cam)?;
            let cf = CameraFile {
                intrinsics: k,
                mount: CameraMount::Plane {
                    ground_normal: [plane.normal_cam.x, plane.normal_cam.y, plane.normal_cam.z],
                    height_m: plane.height_m,
                },
                yaw_deg: None,
                distortion: Default::default(),
            };
            let toml_path = drive_dir.join("camera.toml");
            crate::io::write_atomic(&toml_path, cf.to_toml_plane_form().as_bytes()).map_err(io_err(&toml_path))?;
            for (i, s) in scene.samples.iter().enumerate() {
                if !present[i] {
                    continue;
                }
                let src = s.image_path(camera)?;
                let ext = src.extension().and_then(|e| e.to_str()).unwrap_or("png").to_ascii_lowercase();
                let ext = if ext == "jpeg" { "jpg".to_string() } else { ext };
                let dst = drive_dir.join(format!("image_02/data/{i:010}.{ext}"));
                let linked = opts.link_images && std::fs::hard_link(src, &dst).is_ok();
                if !linked {
                    std::fs::copy(src, &dst).map_err(io_err(&dst))?;
                }
                let gt = project_lidar(&s.lidar_points_vehicle()?, cam, k.width, k.height)?;
                let gt_path = drive_dir.join(format!("proj_depth/groundtruth/image_02/{i:010}.png"));
                write_depth_png(&gt_path, &gt)
                    .map_err(|e| DdadExportError::Png { path: gt_path.clone(), message: e.to_string() })?;
                summary.frames += 1;
            }
            summary.drives += 1;
            for i in 1..present.len().saturating_sub(1) {
                if present[i - 1] && present[i] && present[i + 1] {
                    let line = format!("{drive} {i} l");
                    if train {
                        splits.entry("train").or_default().push(line);
                    } else {
                        splits.entry("val").or_default().push(line.clone());
                        splits.entry("test").or_default().push(line);
                    }
                }
            }
        }
        progress(si + 1, scenes.len());
    }
    if summary.drives == 0 {
        return Err(DdadExportError::Options(format!(
            "no image of the cameras {} in {}",
            cameras.iter().map(|(c, _)| c.as_str()).collect::<Vec<_>>().join(", "),
            root.display()
        )));
    }
    summary.train_lines = splits.get("train").map_or(0, Vec::len);
    summary.test_lines = splits.get("test").map_or(0, Vec::len);
    for name in ["train", "val", "test"] {
        let path = out.join(format!("splits/{name}_files.txt"));
        let lines = splits.get(name).cloned().unwrap_or_default();
        let text = if lines.is_empty() { String::new() } else { lines.join("\n") + "\n" };
        std::fs::create_dir_all(out.join("splits")).map_err(io_err(out))?;
        crate::io::write_atomic(&path, text.as_bytes()).map_err(io_err(&path))?;
    }
    Ok(summary)
}
