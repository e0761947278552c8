//! The network-size ground prior against the ray-cast depth of the road: with
//! `pixel_alignment = "exact"` it is unbiased once resized back to the image, with GroCo's
//! convention (rows of K scaled) it is too far by what the 0.24-row shift of the horizon
//! (`0.5·(1 − 192/375)` network rows) predicts: 0.4 % for the median road pixel at 2–60 m,
//! 0.8 % at 20 m, 1.6 % at 40 m; 1.2 % for the median road pixel at the demo's 96 rows.

use std::path::Path;

use groco_core::dataset::{DatasetOptions, GtSource, KittiDataset};
use groco_core::eval::metrics::median_in_place;
use groco_core::geometry::camera_file::CameraFile;
use groco_core::geometry::ground::{ground_prior, plane_ground_form, GroundOptions};
use groco_core::kitti::read_split;
use groco_core::{DepthMap, PixelAlignment};
use groco_synth::rig::Preset;
use groco_synth::world::DriveParams;
use groco_synth::writer::{write_world, SynthConfig};
use nalgebra::Matrix3;

fn no_progress(_: u64) {}

/// Median over road pixels at 2–60 m of ray-cast depth / network prior resized to the image, and
/// the median predicted by the horizon shift alone.
fn road_ratio(world: &Path, alignment: PixelAlignment, height: usize, width: usize) -> (f64, f64) {
    let lines = read_split(&world.join("splits/train_files.txt")).unwrap();
    let opts = DatasetOptions {
        frame_offsets: vec![0],
        train: false,
        gt: GtSource::Dense,
        pixel_alignment: alignment,
        height,
        width,
        ..DatasetOptions::default()
    };
    let ds = KittiDataset::open(world, lines, opts).unwrap();
    let (mut ratios, mut predicted) = (vec![], vec![]);
    for i in 0..ds.len() {
        let s = ds.get(i, 0).unwrap();
        let gt = s.gt_depth_m.unwrap();
        let (w, h) = (gt.width, gt.height);
        let up = DepthMap::from_vec(s.intrinsics.width, s.intrinsics.height, s.ground_m).resized_bilinear(w, h);
        // Road pixels: where the ray-cast depth is the analytic native-size prior of the camera.toml.
        let cam = CameraFile::read(&world.join(&s.line.drive).join("camera.toml")).unwrap();
        let k = cam.intrinsics;
        let native = ground_prior(
            &plane_ground_form(&cam.ground_plane(), &k, &Matrix3::identity()),
            &k,
            &GroundOptions::default(),
        );
        let shift = 0.5 * (1.0 - s.intrinsics.height as f64 / h as f64) / s.intrinsics.fy * k.fy; // native rows
        let horizon = k.cy - k.fy * cam.ground_plane().normal_cam.z / cam.ground_plane().normal_cam.y;
        for v in 0..h {
            for u in 0..w {
                let (d, g, p) = (gt.get(u, v) as f64, native.get(u, v) as f64, up.get(u, v) as f64);
                if (2.0..60.0).contains(&d) && g > 0.0 && ((d - g) / g).abs() < 1e-4 && p > 0.0 {
                    ratios.push(d / p);
                    let dv = v as f64 - horizon;
                    predicted.push(1.0 - shift / dv);
                }
            }
        }
    }
    // Close traffic of the varied style hides part of the road in some frames.
    assert!(ratios.len() > 30_000, "only {} road pixels", ratios.len());
    (median_in_place(&mut ratios).unwrap(), median_in_place(&mut predicted).unwrap())
}

#[test]
fn exact_alignment_removes_the_ground_priors_one_percent_bias() {
    let dir = tempfile::tempdir().unwrap();
    let world = dir.path().join("w");
    let cfg = SynthConfig {
        rig: Preset::Kitti.rig(),
        drives: 2,
        frames: 4,
        seed: 21,
        height_range_m: Some((1.4, 2.2)),
        pitch_range_deg: Some((-2.0, 2.0)),
        roll_range_deg: None,
        explicit: Default::default(),
        lidar: false,
        stereo: false,
        drive_params: DriveParams::default(),
    };
    write_world(&cfg, &world, false, &no_progress).unwrap();

    // KITTI's 192x640 and the demo's 96x320.
    for (h, w, at_most) in [(192, 640, 0.9975), (96, 320, 0.992)] {
        let (exact, _) = road_ratio(&world, PixelAlignment::Exact, h, w);
        assert!((exact - 1.0).abs() < 5e-4, "{h}x{w}, exact alignment: road ratio {exact}");

        let (groco, predicted) = road_ratio(&world, PixelAlignment::Groco, h, w);
        eprintln!("{h}x{w}: exact {exact:.5}, GroCo {groco:.5} (predicted {predicted:.5})");
        assert!(groco < at_most, "{h}x{w}: GroCo's convention should be too far on the road: ratio {groco}");
        assert!(
            (groco - predicted).abs() < 5e-4,
            "{h}x{w}, GroCo's convention: ratio {groco}, the horizon shift predicts {predicted}"
        );
    }
}

#[test]
fn exact_flip_mirrors_the_principal_point_about_the_pixel_centres() {
    let k = Preset::Kitti.rig().intrinsics.scaled_to(640, 192);
    // The mirrored image's pixel u is the original's W − 1 − u: the ray of (u, v) must be the
    // original ray of (W − 1 − u, v) with x negated.
    let f = k.flipped(PixelAlignment::Exact);
    for u in [0.0, 100.0, 639.0] {
        let a = f.ray(u, 50.0);
        let b = k.ray(639.0 - u, 50.0);
        assert!((a.x + b.x).abs() < 1e-12 && (a.y - b.y).abs() < 1e-12, "u = {u}: {a:?} vs {b:?}");
    }
    // GroCo's c_x ← W − c_x is one pixel off that.
    let g = k.flipped(PixelAlignment::Groco);
    assert!((g.cx - f.cx - 1.0).abs() < 1e-12);
    assert_eq!(k.resized(320, 96, PixelAlignment::Groco), k.scaled_to(320, 96));
    assert_eq!(k.resized(320, 96, PixelAlignment::Exact), k.resized_pixel_area(320, 96));
}
