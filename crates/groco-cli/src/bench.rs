//! `groco bench`: timings of groco's kernels on real inputs, for side-by-side comparison with the
//! numpy references in `tools/ref/` (`scripts/bench.sh` runs both and prints the ratios).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::{Args, Subcommand};
use groco_core::calib::KittiCalib;
use groco_core::ground::*;
use groco_core::gt::{velodyne_depth_map, DepthSource, GtMode};
use groco_core::kitti::read_velodyne;
use nalgebra::Matrix3;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// GroCo ground prior (GroCo/KITTI mode) at the given size.
    Ground(BenchGroundArgs),
    /// Velodyne → depth projection of one scan (Monodepth2 mode).
    Gt(BenchGtArgs),
    /// One synthetic frame with its dense depth (ray casting), KITTI preset size by default.
    Synth(BenchSynthArgs),
}

#[derive(Args)]
pub struct BenchSynthArgs {
    #[arg(long, default_value_t = 1242)]
    pub width: usize,
    #[arg(long, default_value_t = 375)]
    pub height: usize,
    #[arg(long, default_value_t = 20)]
    pub iters: usize,
    /// Also time the LiDAR scan (64 beams x 4000 columns).
    #[arg(long)]
    pub lidar: bool,
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Args)]
pub struct BenchGroundArgs {
    #[arg(long)]
    pub calib: PathBuf,
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    #[arg(long, default_value_t = 192)]
    pub height: usize,
    #[arg(long, default_value_t = 200)]
    pub iters: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Args)]
pub struct BenchGtArgs {
    #[arg(long)]
    pub calib: PathBuf,
    #[arg(long)]
    pub velo: PathBuf,
    #[arg(long)]
    pub vel_depth: bool,
    #[arg(long, default_value_t = 50)]
    pub iters: usize,
    /// Time the projection alone (calibration and scan read once, outside the timing).
    #[arg(long)]
    pub projection_only: bool,
    /// Native image size W H for an object-format calibration.
    #[arg(long, num_args = 2, value_names = ["W", "H"])]
    pub native_size: Option<Vec<usize>>,
}

/// Median wall time in milliseconds of `iters` calls after `iters/10 + 1` warm-up calls.
fn time_ms(iters: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..iters / 10 + 1 {
        f();
    }
    let mut t: Vec<f64> = (0..iters.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Ground(a) => {
            if let Some(n) = a.threads {
                rayon::ThreadPoolBuilder::new().num_threads(n).build_global().ok();
            }
            let calib = KittiCalib::load(&a.calib)?;
            let k_native = crate::common::kitti_intrinsics(&calib, &a.calib, 2, None)?;
            let k_net = k_native.scaled_to(a.width, a.height);
            // Includes the per-sample matrix work GroCo does (inverse, product) and the render.
            let ms = time_ms(a.iters, || {
                let a0 = calib.image_to_velo(2).unwrap();
                let f =
                    groco_ground_form(&a0, &k_native, &k_net, &Matrix3::identity(), GROCO_GROUND_OFFSET_BELOW_LIDAR_M);
                std::hint::black_box(ground_prior(&f, &k_net, &GroundOptions::default()));
            });
            println!("ground prior {}x{}: threads={}", a.width, a.height, rayon::current_num_threads());
            println!("median_ms={ms:.4}");
        }
        BenchCommand::Synth(a) => {
            if let Some(n) = a.threads {
                rayon::ThreadPoolBuilder::new().num_threads(n).build_global().ok();
            }
            let mut rig = groco_synth::rig::Preset::Kitti.rig();
            rig.intrinsics = rig.intrinsics.scaled_to(a.width, a.height);
            let drive = groco_synth::world::Drive::generate(&groco_synth::world::DriveParams {
                frames: 64,
                ..Default::default()
            });
            let mut f = 0usize;
            let ms = time_ms(a.iters, || {
                f = (f + 1) % 64;
                let pose = drive.world_from_vehicle(f) * rig.vehicle_from_camera(2);
                std::hint::black_box(drive.render(f, &pose, &rig.intrinsics));
            });
            if a.lidar {
                let spec = groco_synth::lidar::LidarSpec::default();
                let lms = time_ms(a.iters.max(3) / 3, || {
                    f = (f + 1) % 64;
                    let pose = drive.world_from_vehicle(f) * rig.vehicle_from_velodyne();
                    std::hint::black_box(groco_synth::lidar::scan(&drive, f, &pose, &spec));
                });
                println!("lidar scan: {lms:.2} ms");
            }
            println!(
                "synthetic frame {}x{} (image + dense depth + classes), threads={}",
                a.width,
                a.height,
                rayon::current_num_threads()
            );
            println!("median_ms={ms:.3}");
        }
        BenchCommand::Gt(a) => {
            let calib = KittiCalib::load(&a.calib)?;
            let size = crate::common::native_size(&calib, &a.calib, 2, a.native_size.clone())?;
            let src = if a.vel_depth { DepthSource::VelodyneX } else { DepthSource::CameraZ };
            let points = read_velodyne(&a.velo)?;
            let ms = if a.projection_only {
                time_ms(a.iters, || {
                    std::hint::black_box(
                        velodyne_depth_map(&calib, &points, 2, size, GtMode::Monodepth2, src).unwrap(),
                    );
                })
            } else {
                // Includes reading the calibration and the scan, as Monodepth2's generate_depth_map does.
                time_ms(a.iters, || {
                    let calib = KittiCalib::load(&a.calib).unwrap();
                    let pts = read_velodyne(&a.velo).unwrap();
                    std::hint::black_box(velodyne_depth_map(&calib, &pts, 2, size, GtMode::Monodepth2, src).unwrap());
                })
            };
            let what = if a.projection_only { "projection only" } else { "including file reads" };
            println!("velodyne projection (monodepth2 mode, {}x{}, {what})", size.0, size.1);
            println!("median_ms={ms:.4}");
        }
    }
    Ok(())
}
