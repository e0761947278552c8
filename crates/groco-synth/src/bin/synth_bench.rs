//! Render-speed benchmark of the synthetic world: a KITTI-size frame (1242×375, f = 721.5377,
//! camera 1.65 m above the ground, level, looking along the vehicle's x axis) with its dense depth.
//! Prints per-run times and `median_ms=`. Usage:
//! `synth_bench [runs] [seed] [threads] [png_dir] [png_frame]` (threads 0 = rayon's default); with
//! `png_dir`, also writes frame `png_frame`'s colour, depth (magma on disparity) and class images.

use std::time::Instant;

use groco_core::geometry::Intrinsics;
use groco_synth::{Drive, DriveParams};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let runs: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(15);
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let threads: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(0);
    if threads > 0 {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().expect("thread pool");
    }
    let k = Intrinsics { fx: 721.5377, fy: 721.5377, cx: 609.5593, cy: 172.854, width: 1242, height: 375 };
    let t0 = Instant::now();
    let drive = Drive::generate(&DriveParams { seed, frames: 200, ..Default::default() });
    let gen_ms = t0.elapsed().as_secs_f64() * 1e3;
    // Camera axes in the vehicle frame: x_cam = −y_veh, y_cam = −z_veh, z_cam = x_veh.
    let vehicle_from_cam = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 1.65),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::new(
            0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0,
        ))),
    );
    if let Some(dir) = args.get(4) {
        let f = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(0usize).min(drive.num_frames() - 1);
        let out = drive.render(f, &(drive.world_from_vehicle(f) * vehicle_from_cam), &k);
        write_pngs(std::path::Path::new(dir), seed, f, &k, &out);
    }
    let mut times = Vec::new();
    for r in 0..runs {
        let f = (r * 13) % drive.num_frames();
        let pose = drive.world_from_vehicle(f) * vehicle_from_cam;
        let t = Instant::now();
        let out = drive.render(f, &pose, &k);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        std::hint::black_box(&out);
        println!("frame {f:3}: {ms:7.2} ms");
        times.push(ms);
    }
    if times.is_empty() {
        return;
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let median = times[times.len() / 2];
    let px = (k.width * k.height) as f64;
    println!(
        "generate_ms={gen_ms:.1} threads={} pixels={} median_ms={median:.2} ns_per_pixel_per_thread={:.0}",
        rayon::current_num_threads(),
        px as usize,
        median * 1e6 / px * rayon::current_num_threads() as f64
    );
}

fn write_pngs(dir: &std::path::Path, seed: u64, f: usize, k: &Intrinsics, out: &groco_synth::RenderedFrame) {
    use groco_core::io::colormap::depth_to_magma_rgb;
    use groco_core::io::png::write_rgb8_png;
    std::fs::create_dir_all(dir).expect("png dir");
    let (w, h) = (k.width, k.height);
    write_rgb8_png(&dir.join(format!("synth_s{seed}_f{f}_rgb.png")), w, h, &out.rgb).expect("png");
    write_rgb8_png(&dir.join(format!("synth_s{seed}_f{f}_depth.png")), w, h, &depth_to_magma_rgb(&out.depth, 0.95))
        .expect("png");
    const PAL: [[u8; 3]; 9] = [
        [70, 130, 180],
        [128, 64, 128],
        [255, 255, 255],
        [244, 35, 232],
        [250, 170, 30],
        [70, 70, 70],
        [0, 0, 142],
        [153, 153, 153],
        [220, 220, 0],
    ];
    let cls: Vec<u8> = out.class.iter().flat_map(|&c| PAL[c as usize % 9]).collect();
    write_rgb8_png(&dir.join(format!("synth_s{seed}_f{f}_class.png")), w, h, &cls).expect("png");
}
