//! `groco ground`: the ground-depth prior of a KITTI calibration (GroCo mode) or a camera.toml.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use groco_core::geometry::camera_file::CameraFile;
use groco_core::geometry::ground::{
    ground_to_u8, horizon_row, GroundOptions, GROCO_GROUND_OFFSET_BELOW_LIDAR_M, GROCO_MAX_DEPTH_M, PATHWAY_WIDTH_M,
};
use groco_core::geometry::rotation::RotationWarp;
use groco_core::geometry::{Camera, Intrinsics, PixelAlignment, Rotation};
use groco_core::io::npy::write_depth_npy;
use groco_core::io::png::write_grey8_png;
use groco_core::kitti::calib::KittiCalib;
use groco_core::DepthMap;
use nalgebra::Matrix3;

use crate::common::{finite_f64, positive_f64};

#[derive(Args, Debug)]
pub struct GroundArgs {
    /// KITTI raw calibration directory (calib_cam_to_cam.txt + calib_velo_to_cam.txt) or object-benchmark calib file.
    #[arg(long, conflicts_with = "camera", required_unless_present = "camera")]
    pub calib: Option<PathBuf>,
    /// A camera.toml (intrinsics + mount); the intrinsics are scaled to --width x --height.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Output width in pixels (network resolution).
    #[arg(long)]
    pub width: usize,
    /// Output height in pixels.
    #[arg(long)]
    pub height: usize,
    /// Rotation augmentation PITCH YAW ROLL in degrees (GroCo's --rotations): prior of the rotated, cropped camera.
    #[arg(long, num_args = 3, value_names = ["PITCH", "YAW", "ROLL"], allow_negative_numbers = true, value_parser = finite_f64)]
    pub rotations: Option<Vec<f64>>,
    /// Zero values above this depth in metres (GroCo zeroes > 100 m).
    #[arg(long = "max-depth", value_parser = positive_f64, allow_negative_numbers = true)]
    pub max_depth_m: Option<f64>,
    /// Mirror the prior left-right (computed in the unflipped geometry).
    #[arg(long)]
    pub flip: bool,
    /// Camera index of a KITTI calibration (2 = left colour, 3 = right colour).
    #[arg(long, default_value_t = 2)]
    pub cam: usize,
    /// GroCo mode: the ground plane is this many metres below the LiDAR origin (finite; negative
    /// = above it).
    #[arg(long, default_value_t = GROCO_GROUND_OFFSET_BELOW_LIDAR_M, value_parser = finite_f64, allow_negative_numbers = true)]
    pub ground_offset: f64,
    /// Native image size W H when the calibration does not give it (object format without an image beside it).
    #[arg(long, num_args = 2, value_names = ["W", "H"])]
    pub native_size: Option<Vec<usize>>,
    /// Output .npy (float32, H x W, metres).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write GroCo's 8-bit encoding floor(G'/M*255), M = --max-depth or 100 m.
    #[arg(long)]
    pub png: Option<PathBuf>,
}

/// What `groco ground` computed, for printing.
pub struct GroundResult {
    pub map: DepthMap,
    /// The camera the prior is of, at its native size.
    pub camera: Camera,
    pub k_net: Intrinsics,
}

/// Computes the prior described by the arguments.
pub fn compute(a: &GroundArgs) -> Result<GroundResult> {
    crate::common::check_size(a.width, a.height)?;
    let rotation = match &a.rotations {
        Some(v) => Rotation::new(v[0], v[1], v[2]),
        None => Rotation::default(),
    };
    let opts = GroundOptions { max_depth_m: a.max_depth_m, flip: a.flip };
    let camera = match &a.camera {
        Some(path) => CameraFile::read_pinhole(path)?.camera(),
        None => {
            let path = a.calib.as_ref().expect("clap requires --calib or --camera");
            let explicit = a.native_size.as_deref().map(|v| (v[0], v[1]));
            KittiCalib::load(path)?.camera_at_native_size(a.cam, explicit, a.ground_offset)?
        }
    };
    // Network intrinsics (GroCo's plain scaling) and the rotation of the network camera relative
    // to the native one.
    let (k_net, r) = if a.rotations.is_some() {
        let warp = RotationWarp::new(&camera.intrinsics, rotation, a.width, a.height)
            .with_context(|| format!("rotation {rotation:?}"))?;
        (warp.k_out, warp.rotation)
    } else {
        (camera.intrinsics_at(a.width, a.height, PixelAlignment::Groco), Matrix3::identity())
    };
    let map = camera.ground_prior(&k_net, &r, &opts);
    Ok(GroundResult { map, camera, k_net })
}

pub fn run(a: GroundArgs) -> Result<()> {
    let res = compute(&a)?;
    write_depth_npy(&a.out, &res.map)?;
    if let Some(png) = &a.png {
        let max = a.max_depth_m.unwrap_or(GROCO_MAX_DEPTH_M);
        write_grey8_png(png, res.map.width, res.map.height, &ground_to_u8(&res.map, max))?;
    }
    let k = &res.k_net;
    println!("{}", crate::common::describe("ground prior", &res.map));
    println!("camera height above the plane: {:.4} m", res.camera.height_m());
    println!(
        "network intrinsics: fx={:.4} fy={:.4} cx={:.4} cy={:.4} ({}x{})",
        k.fx, k.fy, k.cx, k.cy, k.width, k.height
    );
    match horizon_row(&res.map) {
        Some(v) => println!("first row with ground: {v}"),
        None => eprintln!("warning: the prior is empty: the camera sees no ground (looking up, or a wrong mount?)"),
    }
    println!("tau rule (5.5 m pathway): {:.4}", res.camera.tau(PATHWAY_WIDTH_M, a.width, a.height));
    println!("wrote {}", a.out.display());
    if let Some(p) = &a.png {
        println!("wrote {}", p.display());
    }
    Ok(())
}
