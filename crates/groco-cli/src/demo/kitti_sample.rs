//! `groco demo`, part 1, on the real KITTI reference sample: the GroCo ground prior (checked
//! against GroCo's released one), the LiDAR ground truth, and how well the prior alone predicts
//! metric depth where it is valid. Writes PNGs and a contact sheet.

use std::path::Path;

use anyhow::{Context, Result};
use groco_core::eval::metrics::{compute_depth_metrics, DepthMetrics};
use groco_core::geometry::ground::*;
use groco_core::io::colormap::depth_to_magma_rgb;
use groco_core::io::image::read_image_rgb8;
use groco_core::io::npy::write_depth_npy;
use groco_core::io::png::write_rgb8_png;
use groco_core::io::png::{read_grey8_png, write_depth_png, write_grey8_png};
use groco_core::kitti::calib::KittiCalib;
use groco_core::kitti::gt::{velodyne_depth_map, DepthSource, GtMode};
use groco_core::kitti::read_velodyne;
use groco_core::{DepthMap, PixelAlignment};
use nalgebra::Matrix3;

/// Grows each valid LiDAR pixel into a (2r+1)² square so sparse GT is visible in a preview.
fn dilate(map: &DepthMap, r: usize) -> DepthMap {
    let mut out = map.clone();
    for v in 0..map.height {
        for u in 0..map.width {
            let d = map.get(u, v);
            if d <= 0.0 {
                continue;
            }
            for y in v.saturating_sub(r)..(v + r + 1).min(map.height) {
                for x in u.saturating_sub(r)..(u + r + 1).min(map.width) {
                    let o = out.get(x, y);
                    if o == 0.0 || (map.get(x, y) == 0.0 && d < o) {
                        out.set(x, y, d);
                    }
                }
            }
        }
    }
    out
}

fn print_metrics(title: &str, m: &DepthMetrics, n: usize) {
    println!("{title} ({n} LiDAR pixels):");
    println!("  abs_rel  sq_rel    rmse rmse_log      a1      a2      a3");
    println!(
        "  {:7.3} {:7.3} {:7.3} {:8.3} {:7.3} {:7.3} {:7.3}",
        m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3
    );
}

/// Part 1: the ground prior and LiDAR GT of the shared real KITTI sample.
pub fn kitti_sample(data: &Path, out: &Path) -> Result<()> {
    let calib_dir = data.join("kitti_raw/2011_09_26");
    let sample = data.join("kitti_object_000114");
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let calib = KittiCalib::load(&calib_dir).with_context(|| "the demo needs the shared KITTI sample (--data)")?;
    let native = calib.image_size(2, None)?;
    let camera = calib.camera(2, native, GROCO_GROUND_OFFSET_BELOW_LIDAR_M)?;

    // 1. The GroCo prior at the network resolution, compared with GroCo's released one.
    let g = camera.ground_prior_at(640, 192, PixelAlignment::Groco, None);
    write_depth_npy(&out.join("ground_640x192.npy"), &g)?;
    let enc = ground_to_u8(&g, GROCO_MAX_DEPTH_M);
    write_grey8_png(&out.join("ground_640x192.png"), 640, 192, &enc)?;
    println!("== GroCo ground prior, KITTI 2011_09_26 camera 2, 640x192");
    println!("{}", crate::common::describe("prior", &g));
    println!("camera height above the plane (h_c): {:.4} m", camera.height_m());
    match horizon_row(&g) {
        Some(v) => println!("first row with ground: {v}; bottom-centre depth: {:.3} m", g.get(320, 191)),
        None => println!("the prior is empty"),
    }
    let released = data.join("groco_example/ground.png");
    if let Ok((w, h, theirs)) = read_grey8_png(&released) {
        let same = enc.iter().zip(&theirs).filter(|(x, y)| x == y).count();
        println!("equal to GroCo's released ground.png: {same}/{} pixels ({w}x{h})", theirs.len());
    }

    // 2. LiDAR ground truth of frame 000114 (Monodepth2 convention, camera z).
    let pts = read_velodyne(&sample.join("000114.bin"))?;
    let gt = velodyne_depth_map(&calib, &pts, 2, native, GtMode::Monodepth2, DepthSource::CameraZ)?;
    write_depth_npy(&out.join("gt_000114.npy"), &gt)?;
    write_depth_png(&out.join("gt_000114.png"), &gt)?;
    println!("\n== LiDAR ground truth, frame 000114 ({} points)", pts.len());
    println!("{}", crate::common::describe("gt", &gt));

    // 3. The prior alone as a metric depth predictor, at native resolution, where it is valid.
    let g_native = camera.ground_prior(
        &camera.intrinsics,
        &Matrix3::identity(),
        &GroundOptions { max_depth_m: Some(80.0), flip: false },
    );
    let (mut gv, mut pv) = (vec![], vec![]);
    for (gt_d, p) in gt.data_m.iter().zip(&g_native.data_m) {
        if *gt_d > 1e-3 && *gt_d < 80.0 && *p > 0.0 {
            gv.push(*gt_d as f64);
            pv.push(*p as f64);
        }
    }
    let m = compute_depth_metrics(&gv, &pv)?;
    println!();
    print_metrics(
        "== The flat-ground prior alone vs LiDAR, where the prior is valid (road, and objects standing on it)",
        &m,
        gv.len(),
    );
    let near: Vec<usize> = (0..gv.len()).filter(|&i| (pv[i] - gv[i]).abs() / gv[i] < 0.1).collect();
    println!(
        "  {:.1}% of those LiDAR points are within 10% of the prior: the road; the rest are cars, walls, poles —",
        100.0 * near.len() as f64 / gv.len() as f64
    );
    println!("  what the depth network must learn.");

    // 4. Pictures.
    let img = read_image_rgb8(&sample.join("000114_image.png"))?;
    if (img.width, img.height) != native {
        anyhow::bail!(
            "000114_image.png is {}x{}, the calibration says {}x{}",
            img.width,
            img.height,
            native.0,
            native.1
        );
    }
    let prior_rgb = depth_to_magma_rgb(&g_native, 0.95);
    let gt_rgb = depth_to_magma_rgb(&dilate(&gt, 1), 0.95);
    write_rgb8_png(&out.join("ground_000114_viz.png"), native.0, native.1, &prior_rgb)?;
    write_rgb8_png(&out.join("gt_000114_viz.png"), native.0, native.1, &gt_rgb)?;
    let mut sheet = Vec::with_capacity(img.data.len() * 3);
    sheet.extend_from_slice(&img.data);
    sheet.extend_from_slice(&prior_rgb);
    sheet.extend_from_slice(&gt_rgb);
    let sheet_path = out.join("demo.png");
    write_rgb8_png(&sheet_path, native.0, native.1 * 3, &sheet)?;
    println!(
        "\nwrote {} (image / ground prior / LiDAR GT) and the .npy/.png maps in {}",
        sheet_path.display(),
        out.display()
    );
    Ok(())
}
