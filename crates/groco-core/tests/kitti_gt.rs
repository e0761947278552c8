//! KITTI readers and velodyne GT against the shared real data: Monodepth2's own
//! `generate_depth_map` output for object frame 000114 is reproduced from both calibration forms.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use groco_core::io::npy::read_depth_npy;
use groco_core::kitti::calib::KittiCalib;
use groco_core::kitti::gt::*;
use groco_core::kitti::*;
use groco_core::testing::shared_data;
use groco_core::DepthMap;
use nalgebra::{Matrix3, Matrix3x4, Matrix4};

fn obj(name: &str) -> PathBuf {
    shared_data().join("kitti_object_000114").join(name)
}

fn raw_calib() -> KittiCalib {
    KittiCalib::load(&shared_data().join("kitti_raw/2011_09_26")).unwrap()
}

/// Asserts the same non-zero mask and returns (max |a − b| over the mask, pixels bit-identical).
fn compare(ours: &DepthMap, theirs: &DepthMap, what: &str) -> (f32, usize) {
    assert_eq!((ours.width, ours.height), (theirs.width, theirs.height), "{what}: size");
    let mut max = 0.0f32;
    let mut same = 0;
    let mut mask_diff = Vec::new();
    for (i, (&a, &b)) in ours.data_m.iter().zip(&theirs.data_m).enumerate() {
        if (a != 0.0) != (b != 0.0) {
            mask_diff.push((i % ours.width, i / ours.width, a, b));
        }
        max = max.max((a - b).abs());
        same += usize::from(a.to_bits() == b.to_bits());
    }
    assert!(
        mask_diff.is_empty(),
        "{what}: {} mask differences, first (u, v, ours, theirs) {:?}",
        mask_diff.len(),
        &mask_diff[..mask_diff.len().min(5)]
    );
    (max, same)
}

#[test]
fn reproduces_monodepth2_generate_depth_map_from_raw_and_object_calibration() {
    let points = read_velodyne(&obj("000114.bin")).unwrap();
    assert_eq!(points.len(), 1920032 / 16);
    let raw = raw_calib();
    let object = KittiCalib::load(&obj("000114_calib.txt")).unwrap();
    let size = raw.image_size(2, None).unwrap();
    assert_eq!(size, (1242, 375));
    for vel_depth in [true, false] {
        let theirs = read_depth_npy(&obj(&format!(
            "000114_md2gt_cam2_veldepth{}.npy",
            if vel_depth { "True" } else { "False" }
        )))
        .unwrap();
        assert_eq!(theirs.count_valid(), 19464);
        let source = if vel_depth { DepthSource::VelodyneX } else { DepthSource::CameraZ };
        for (name, calib, size) in [("raw", &raw, size), ("object", &object, (1242, 375))] {
            let ours = velodyne_depth_map(calib, &points, 2, size, GtMode::Monodepth2, source).unwrap();
            assert_eq!(ours.count_valid(), 19464, "{name} vel_depth={vel_depth}");
            let (max, same) = compare(&ours, &theirs, &format!("{name} vel_depth={vel_depth}"));
            println!(
                "md2 gt {name} calib, vel_depth={vel_depth}: max |diff| = {max:e} m, bit-identical pixels {same}/{}",
                ours.data_m.len()
            );
            assert!(max <= 1e-4, "{name} vel_depth={vel_depth}: max diff {max}");
        }
        // The file-level convenience (calibration directory + .bin) gives the same map.
        let ours =
            generate_depth_map(&shared_data().join("kitti_raw/2011_09_26"), &obj("000114.bin"), 2, vel_depth).unwrap();
        assert!(compare(&ours, &theirs, "generate_depth_map").0 <= 1e-4);
    }
}

#[test]
fn object_calibration_file_equals_raw_directory_exactly() {
    let raw = raw_calib();
    let object = KittiCalib::load(&obj("000114_calib.txt")).unwrap();
    assert!(raw.p_rect[2].is_some());
    assert_eq!(object.p_rect[2], raw.p_rect[2]);
    assert_eq!(object.r_rect_00, raw.r_rect_00);
    assert_eq!(object.cam_from_velo, raw.cam_from_velo);
    assert_eq!(object.image_from_velo(2).unwrap(), raw.image_from_velo(2).unwrap());
    // The object format has no S_rect: asking for its size is an error, never 1242x375 by default.
    assert!(object.image_size(2, None).is_err());
}

#[test]
fn exact_mode_agrees_with_monodepth2_up_to_the_one_pixel_shift() {
    // Exact pixel (u, v) = Monodepth2 pixel (u − 1, v − 1); interior duplicates resolve the same way.
    let points = read_velodyne(&obj("000114.bin")).unwrap();
    let raw = raw_calib();
    let (w, h) = raw.image_size(2, None).unwrap();
    let md2 = velodyne_depth_map(&raw, &points, 2, (w, h), GtMode::Monodepth2, DepthSource::CameraZ).unwrap();
    let ex = velodyne_depth_map(&raw, &points, 2, (w, h), GtMode::Exact, DepthSource::CameraZ).unwrap();
    assert!(ex.data_m.iter().all(|&d| d >= 0.0 && d.is_finite()));
    let (mut agree, mut total) = (0usize, 0usize);
    for v in 1..h - 1 {
        for u in 2..w - 1 {
            let a = ex.get(u, v);
            let b = md2.get(u - 1, v - 1);
            if a != 0.0 || b != 0.0 {
                total += 1;
                agree += usize::from(a == b);
            }
        }
    }
    println!("exact vs monodepth2 (shifted by one pixel): {agree}/{total} pixels identical");
    assert!(total > 19000 && agree as f64 >= 0.999 * total as f64, "{agree}/{total}");
}

/// Synthetic calibration: identity rectification, velodyne axes (x fwd, y left, z up) → camera
/// (x right, y down, z fwd), fx = fy = 100, cx = 50, cy = 40, camera 2 at the origin.
fn synthetic_calib() -> KittiCalib {
    let p = Matrix3x4::new(100.0, 0.0, 50.0, 0.0, 0.0, 100.0, 40.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    KittiCalib {
        p_rect: [None, None, Some(p), None],
        r_rect_00: Matrix3::identity(),
        cam_from_velo: Matrix4::new(0., -1., 0., 0., 0., 0., -1., 0., 1., 0., 0., 0., 0., 0., 0., 1.),
        image_size: [None, None, Some((100, 80)), None],
        source: "synthetic".into(),
    }
}

/// A velodyne point for camera coordinates (X right, Y down, Z forward).
fn from_cam(x: f32, y: f32, z: f32) -> [f32; 4] {
    [z, -x, -y, 0.5]
}

#[test]
fn exact_mode_known_values() {
    let c = synthetic_calib();
    // Camera (1, 0.5, 10) → u = 100·0.1 + 50 = 60, v = 100·0.05 + 40 = 45.
    let pts = [from_cam(1.0, 0.5, 10.0)];
    for source in [DepthSource::CameraZ, DepthSource::VelodyneX] {
        let d = velodyne_depth_map(&c, &pts, 2, (100, 80), GtMode::Exact, source).unwrap();
        assert_eq!(d.count_valid(), 1);
        assert_eq!(d.get(60, 45), 10.0);
    }
    // Monodepth2 puts the same point one pixel up-left.
    let d = velodyne_depth_map(&c, &pts, 2, (100, 80), GtMode::Monodepth2, DepthSource::CameraZ).unwrap();
    assert_eq!((d.count_valid(), d.get(59, 44)), (1, 10.0));
    // Two points on the same pixel (same ray, and a slightly offset one): the nearer is kept
    // whatever the order.
    let far = from_cam(2.0, 1.0, 20.0);
    let near = from_cam(0.5, 0.25, 5.0);
    let off = from_cam(0.501, 0.2501, 5.0); // u = 60.02, still pixel 60
    for pts in [[far, near, off], [near, far, off], [off, far, near]] {
        let d = velodyne_depth_map(&c, &pts, 2, (100, 80), GtMode::Exact, DepthSource::CameraZ).unwrap();
        assert_eq!(d.count_valid(), 1);
        assert_eq!(d.get(60, 45), 5.0);
    }
    // Behind the camera, outside the image, NaN: dropped.
    let pts =
        [from_cam(0.0, 0.0, -5.0), from_cam(10.0, 0.0, 1.0), [f32::NAN, 0.0, 0.0, 0.0], [f32::INFINITY, 1.0, 1.0, 0.0]];
    for mode in [GtMode::Exact, GtMode::Monodepth2] {
        let d = velodyne_depth_map(&c, &pts, 2, (100, 80), mode, DepthSource::CameraZ).unwrap();
        assert_eq!(d.count_valid(), 0, "{mode:?}");
    }
    // Pixel centre convention: u = 0.49 → 0, u = 99.4 → 99; 99.6 leaves the image.
    let at_u = |u: f32| from_cam((u - 50.0) / 100.0 * 10.0, 0.0, 10.0);
    let d = velodyne_depth_map(
        &c,
        &[at_u(0.49), at_u(99.4), at_u(99.6)],
        2,
        (100, 80),
        GtMode::Exact,
        DepthSource::CameraZ,
    )
    .unwrap();
    assert_eq!((d.count_valid(), d.get(0, 40), d.get(99, 40)), (2, 10.0, 10.0));
    // A calibration without the requested camera is an error, not a panic.
    assert!(velodyne_depth_map(&c, &[], 3, (100, 80), GtMode::Exact, DepthSource::CameraZ).is_err());
}

#[test]
fn short_velodyne_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("short.bin");
    std::fs::write(&f, [0u8; 17]).unwrap();
    let e = read_velodyne(&f).unwrap_err().to_string();
    assert!(e.contains("short.bin") && e.contains("17 bytes"), "{e}");
    let e = read_velodyne(&dir.path().join("absent.bin")).unwrap_err().to_string();
    assert!(e.contains("absent.bin"), "{e}");
    // Larger than the 64 KiB read buffer: streamed reading equals decoding the bytes at once, and
    // a partial point at the end is reported with the total size.
    let bytes: Vec<u8> = (0..16 * 5000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect();
    let f = dir.path().join("big.bin");
    std::fs::write(&f, &bytes).unwrap();
    let pts = read_velodyne(&f).unwrap();
    assert_eq!(pts.len(), 5000);
    let same = pts
        .iter()
        .flatten()
        .zip(parse_velodyne(&bytes, &f).unwrap().iter().flatten())
        .all(|(a, b)| a.to_bits() == b.to_bits());
    assert!(same);
    let mut longer = bytes.clone();
    longer.extend_from_slice(&[1, 2, 3, 4, 5]);
    std::fs::write(&f, &longer).unwrap();
    let e = read_velodyne(&f).unwrap_err().to_string();
    assert!(e.contains("big.bin") && e.contains("80005 bytes"), "{e}");
}

#[test]
fn shared_splits_parse() {
    let s = shared_data().join("splits");
    let eigen = read_split(&s.join("eigen/test_files.txt")).unwrap();
    assert_eq!(eigen.len(), 697);
    assert_eq!(eigen[0].drive, "2011_09_26/2011_09_26_drive_0002_sync");
    assert_eq!((eigen[0].frame, eigen[0].side, eigen[0].line), (69, Side::Left, 1));
    assert_eq!(eigen[0].date(), "2011_09_26");
    assert_eq!(read_split(&s.join("eigen_benchmark/test_files.txt")).unwrap().len(), 652);
    let train = read_split(&s.join("eigen_zhou/train_files.txt")).unwrap();
    assert_eq!(train.len(), 39810);
    assert_eq!((train[0].frame, train[0].side, train[0].cam_index()), (473, Side::Right, 3));
    assert_eq!(train[1].date(), "2011_09_29");
    assert_eq!(read_split(&s.join("eigen_zhou/val_files.txt")).unwrap().len(), 4424);
}

#[test]
fn split_errors_name_file_and_line() {
    let e = parse_split("2011_09_26/d 1 l\n2011_09_26/d 2 x\n", Path::new("splits/t.txt")).unwrap_err().to_string();
    assert!(e.contains("splits/t.txt:2") && e.contains("\"x\""), "{e}");
    let e = parse_split("\n\n2011_09_26/d 1 l extra\n", Path::new("t.txt")).unwrap_err().to_string();
    assert!(e.contains("t.txt:3") && e.contains("got 4"), "{e}");
    let e = parse_split("2011_09_26/d one l\n", Path::new("t.txt")).unwrap_err().to_string();
    assert!(e.contains("t.txt:1") && e.contains("\"one\""), "{e}");
    let e = read_split(Path::new("/nonexistent/split.txt")).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/split.txt"), "{e}");
}

#[test]
fn neighbours_on_a_temp_tree() {
    let root = tempfile::tempdir().unwrap();
    let drive = "2011_09_26/2011_09_26_drive_0001_sync";
    let data = root.path().join(drive).join("image_02/data");
    std::fs::create_dir_all(&data).unwrap();
    for f in 0..3 {
        std::fs::write(data.join(format!("{f:010}.png")), b"").unwrap();
    }
    std::fs::write(data.join("0000000003.jpg"), b"").unwrap();
    let text = format!("{drive} 1 l\n{drive} 2 l\n{drive} 0 l\n{drive} 1 r\n");
    let split = parse_split(&text, Path::new("t.txt")).unwrap();
    let n = neighbours(root.path(), &split[0], &[0, -1, 1]).unwrap();
    assert_eq!(n, vec![data.join("0000000001.png"), data.join("0000000000.png"), data.join("0000000002.png")]);
    // .jpg is found when there is no .png.
    assert_eq!(neighbours(root.path(), &split[1], &[1]).unwrap(), vec![data.join("0000000003.jpg")]);
    // frame 0 − 1 < 0.
    let e = neighbours(root.path(), &split[2], &[0, -1, 1]).unwrap_err().to_string();
    assert!(e.contains("line 3") && e.contains("0-1"), "{e}");
    // Missing frame 4; missing right camera.
    let e = neighbours(root.path(), &split[1], &[0, 2]).unwrap_err().to_string();
    assert!(e.contains("line 2") && e.contains("frame 4") && e.contains("0000000004.png"), "{e}");
    let e = neighbours(root.path(), &split[3], &[0]).unwrap_err().to_string();
    assert!(e.contains("image_03"), "{e}");
    assert_eq!(image_path(root.path(), &split[0], 0, "png").unwrap(), data.join("0000000001.png"));
}

#[test]
fn calib_cache_loads_each_date_once() {
    let cache = CalibCache::new();
    let root = shared_data().join("kitti_raw");
    let a = cache.get(&root, "2011_09_26").unwrap();
    let b = cache.get(&root, "2011_09_26").unwrap();
    assert!(Arc::ptr_eq(&a, &b));
    assert_eq!(cache.len(), 1);
    assert_eq!(cache.image_size(&root, "2011_09_26", 2).unwrap(), (1242, 375));
    assert_eq!(cache.image_size(&root, "2011_09_26", 3).unwrap(), (1242, 375));
    let line =
        SplitLine { drive: "2011_09_26/2011_09_26_drive_0002_sync".into(), frame: 69, side: Side::Left, line: 1 };
    assert!(Arc::ptr_eq(&cache.for_line(&root, &line).unwrap(), &a));
    let e = cache.get(&root, "2011_09_30").unwrap_err().to_string();
    assert!(e.contains("2011_09_30"), "{e}");
    assert_eq!(cache.len(), 1);
}

/// Timing of the projection (figures: docs/speed.md):
/// `cargo test --release -p groco-core --test kitti_gt -- --ignored --nocapture`; compare with
/// `python tools/ref/md2_gt.py --calib <shared>/kitti_raw/2011_09_26 --velo <shared>/kitti_object_000114/000114.bin --vel-depth`.
#[test]
#[ignore]
fn bench_monodepth2_gt() {
    let points = read_velodyne(&obj("000114.bin")).unwrap();
    let raw = raw_calib();
    for (mode, source) in [
        (GtMode::Monodepth2, DepthSource::VelodyneX),
        (GtMode::Monodepth2, DepthSource::CameraZ),
        (GtMode::Exact, DepthSource::CameraZ),
    ] {
        let mut times = Vec::new();
        for _ in 0..50 {
            let t = std::time::Instant::now();
            let d = velodyne_depth_map(&raw, &points, 2, (1242, 375), mode, source).unwrap();
            times.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(d);
        }
        times.sort_by(|a, b| a.total_cmp(b));
        println!("{mode:?} {source:?}: median_ms={:.3}", times[times.len() / 2]);
    }
    // As one Monodepth2 generate_depth_map call: read calibration and scan, then project.
    let mut times = Vec::new();
    for _ in 0..50 {
        let t = std::time::Instant::now();
        let d = generate_depth_map(&shared_data().join("kitti_raw/2011_09_26"), &obj("000114.bin"), 2, true).unwrap();
        times.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(d);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    println!("generate_depth_map (files + projection): median_ms={:.3}", times[times.len() / 2]);
}
