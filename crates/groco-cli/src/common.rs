//! Helpers shared by the subcommands: resolving camera geometry from CLI arguments, writing maps.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use groco_core::kitti::calib::KittiCalib;
use groco_core::geometry::Intrinsics;

/// Native (full-resolution) image size of camera `cam`: the explicit value, else `S_rect_0cam`, else
/// the size of the image next to an object-benchmark calibration file (`<id>_calib.txt` →
/// `<id>_image.png`, or `calib/<id>.txt` → `image_2/<id>.png`).
pub fn native_size(
    calib: &KittiCalib,
    path: &Path,
    cam: usize,
    explicit: Option<Vec<usize>>,
) -> Result<(usize, usize)> {
    if let Some(v) = explicit {
        return Ok((v[0], v[1]));
    }
    if let Ok(size) = calib.image_size(cam, None) {
        return Ok(size);
    }
    for candidate in sibling_images(path, cam) {
        if candidate.is_file() {
            return groco_core::io::png::png_size(&candidate)
                .with_context(|| format!("reading the image size of {}", candidate.display()));
        }
    }
    bail!(
        "{}: object-format calibration has no S_rect_0{cam} and no image was found beside it; pass --native-size W H",
        path.display()
    )
}

fn sibling_images(path: &Path, cam: usize) -> Vec<PathBuf> {
    let (Some(dir), Some(stem)) = (path.parent(), path.file_stem().and_then(|s| s.to_str())) else {
        return vec![];
    };
    let mut out = vec![];
    if let Some(id) = stem.strip_suffix("_calib") {
        out.push(dir.join(format!("{id}_image.png")));
    }
    if let Some(root) = dir.parent() {
        out.push(root.join(format!("image_{cam}")).join(format!("{stem}.png")));
    }
    out
}

/// Native intrinsics of camera `cam` of a KITTI calibration.
pub fn kitti_intrinsics(
    calib: &KittiCalib,
    path: &Path,
    cam: usize,
    explicit: Option<Vec<usize>>,
) -> Result<Intrinsics> {
    let size = native_size(calib, path, cam, explicit)?;
    Ok(calib.intrinsics(cam, size)?)
}

/// Checks an output size: both positive.
pub fn check_size(width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 {
        bail!("--width and --height must be positive, got {width}x{height}");
    }
    Ok(())
}

/// Checks a network input size: both positive multiples of 32 (the encoder's five halvings).
pub fn check_network_size(width: usize, height: usize) -> Result<()> {
    if height == 0 || width == 0 || !height.is_multiple_of(32) || !width.is_multiple_of(32) {
        bail!("--width {width} / --height {height}: both must be positive multiples of 32");
    }
    Ok(())
}

/// Prints a one-line summary of a depth map.
pub fn describe(name: &str, map: &groco_core::DepthMap) -> String {
    let valid: Vec<f32> = map.data_m.iter().copied().filter(|&d| d > 0.0).collect();
    if valid.is_empty() {
        return format!("{name}: {}x{}, no valid pixel", map.width, map.height);
    }
    let min = valid.iter().copied().fold(f32::INFINITY, f32::min);
    let max = valid.iter().copied().fold(0f32, f32::max);
    format!(
        "{name}: {}x{}, {} valid pixels ({:.1}%), {:.3}..{:.3} m",
        map.width,
        map.height,
        valid.len(),
        100.0 * valid.len() as f64 / map.data_m.len() as f64,
        min,
        max
    )
}
