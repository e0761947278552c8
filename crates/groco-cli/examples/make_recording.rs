//! A stand-in for a user's dash-cam recording, for the README's "Your camera" walk-through: the
//! frames of a `groco synth` drive as a lens with plumb_bob distortion would have seen them, and a
//! ROS camera_info YAML of that lens (the camera is the synthetic one, zoomed 1.25× so that every
//! distorted pixel sees inside the synthetic frame).
//!
//! `cargo run --release --example make_recording -- DRIVE_DIR OUT_DIR` writes
//! `OUT_DIR/frames/NNNNNN.png` and `OUT_DIR/camera_info.yaml`, and prints the drive's true mount
//! as `groco import` flags. `scripts/example_recording.sh` makes the mp4 from the frames.
//!
//! `... --example make_recording -- gt DRIVE_DIR IMPORTED_CAMERA_TOML OUT_DIR` writes the drive's
//! dense GT depth in the imported (undistorted) camera's pixels, `NNNNNNNNNN.npy` per frame (the
//! same ray, so the same z; nearest synthetic pixel), for `groco eval-depth`.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use groco_core::geometry::distortion::{render_distorted, Distortion, LensCamera};
use groco_core::geometry::CameraFile;
use groco_core::io::image::read_image_rgb8;
use groco_core::io::npy::write_depth_npy;
use groco_core::io::png::{read_depth_png, write_rgb8_png};
use groco_core::{DepthMap, Intrinsics};

/// The lens's distortion: k1 k2 p1 p2 k3 (barrel, as a wide dash-cam lens).
const PLUMB_BOB: [f64; 5] = [-0.25, 0.07, 0.001, -0.0008, 0.0];
/// The lens's focal length over the synthetic camera's.
const ZOOM: f64 = 1.25;

fn main() -> Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    if args.first().is_some_and(|a| a.as_os_str() == "gt") {
        let [_, drive, camera, out] = args.as_slice() else {
            bail!("usage: make_recording gt DRIVE_DIR IMPORTED_CAMERA_TOML OUT_DIR")
        };
        return write_gt(drive, camera, out);
    }
    let [drive, out] = args.as_slice() else { bail!("usage: make_recording DRIVE_DIR OUT_DIR") };
    let synth = CameraFile::read(&drive.join("camera.toml"))?;
    let k = synth.intrinsics;
    let lens_k = Intrinsics { fx: k.fx * ZOOM, fy: k.fy * ZOOM, ..k };
    let [k1, k2, p1, p2, k3] = PLUMB_BOB;
    let lens = LensCamera { intrinsics: lens_k, distortion: Distortion::RadialTangential { k1, k2, p1, p2, k3 } };
    let frames_dir = out.join("frames");
    std::fs::create_dir_all(&frames_dir).with_context(|| format!("creating {}", frames_dir.display()))?;
    let mut f = 0;
    loop {
        let src = drive.join(format!("image_02/data/{f:010}.png"));
        if !src.is_file() {
            break;
        }
        let img = render_distorted(&read_image_rgb8(&src)?, &k, &lens)?;
        write_rgb8_png(&frames_dir.join(format!("{f:06}.png")), img.width, img.height, &img.data)?;
        f += 1;
    }
    if f == 0 {
        bail!("{}: no frames in image_02/data", drive.display());
    }
    let list = |v: &[f64]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ");
    let yaml = format!(
        "image_width: {}\nimage_height: {}\ncamera_name: dashcam\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\n\
         distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{}]\n",
        k.width,
        k.height,
        list(&[lens_k.fx, 0.0, lens_k.cx, 0.0, lens_k.fy, lens_k.cy, 0.0, 0.0, 1.0]),
        list(&PLUMB_BOB),
    );
    std::fs::write(out.join("camera_info.yaml"), yaml)?;
    let plane = synth.ground_plane();
    let (pitch, roll) = plane.pitch_roll_deg();
    println!("{f} frames -> {}", frames_dir.display());
    println!("--height-m {:.3} --pitch-deg {pitch:.2} --roll-deg {roll:.2}", plane.height_m);
    Ok(())
}

/// The synthetic dense GT of every frame, re-sampled at the imported camera's pixels.
fn write_gt(drive: &std::path::Path, camera: &std::path::Path, out: &std::path::Path) -> Result<()> {
    let k_s = CameraFile::read(&drive.join("camera.toml"))?.intrinsics;
    let k_i = CameraFile::read(camera)?.intrinsics;
    std::fs::create_dir_all(out)?;
    let mut f = 0;
    loop {
        let src = drive.join(format!("proj_depth/groundtruth/image_02/{f:010}.png"));
        if !src.is_file() {
            break;
        }
        let gt = read_depth_png(&src)?;
        let mut map = DepthMap::zeros(k_i.width, k_i.height);
        for v in 0..k_i.height {
            for u in 0..k_i.width {
                let r = k_i.ray(u as f64, v as f64);
                let (us, vs) = k_s.project(&r);
                let (us, vs) = (us.round(), vs.round());
                if us >= 0.0 && vs >= 0.0 && (us as usize) < gt.width && (vs as usize) < gt.height {
                    map.data_m[v * k_i.width + u] = gt.data_m[vs as usize * gt.width + us as usize];
                }
            }
        }
        write_depth_npy(&out.join(format!("{f:010}.npy")), &map)?;
        f += 1;
    }
    println!("{f} GT maps -> {}", out.display());
    Ok(())
}
