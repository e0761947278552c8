//! The KITTI data pipeline: determinism, in-order threaded loading, flip / jitter / rotation
//! augmentation against closed forms, ground-prior modes (including GroCo's released
//! `example/ground.png`), τ, and clear errors for missing or bad files.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use groco_core::dataset::*;
use groco_core::geometry::camera_file::CameraFile;
use groco_core::geometry::ground::*;
use groco_core::geometry::rotation::RotationWarp;
use groco_core::geometry::ImageF32;
use groco_core::geometry::Intrinsics;
use groco_core::io::png::write_rgb8_png;
use groco_core::io::png::{read_grey8_png, write_depth_png};
use groco_core::kitti::calib::{raw_calib_texts, KittiCalib};
use groco_core::kitti::{parse_split, SplitLine};
use groco_core::testing::shared_data;
use groco_core::DepthMap;
use nalgebra::{Matrix3, Matrix3x4, Matrix4};

const NATIVE_W: usize = 160;
const NATIVE_H: usize = 48;
const DRIVE_A: &str = "2026_01_01/2026_01_01_drive_0001_sync"; // no camera.toml: GroCo mode
const DRIVE_B: &str = "2026_01_02/2026_01_02_drive_0002_sync"; // camera.toml: plane mode
const CAMERA_B: &str = "[intrinsics]\nfx = 100.0\nfy = 100.0\ncx = 79.5\ncy = 23.0\nwidth = 160\nheight = 48\n\n\
                        [mount]\nheight_m = 1.4\npitch_deg = -2.0\nroll_deg = 1.5\n";

fn small_calib() -> KittiCalib {
    let mut p = Matrix3x4::zeros();
    p[(0, 0)] = 100.0;
    p[(1, 1)] = 100.0;
    p[(0, 2)] = 79.5;
    p[(1, 2)] = 23.0;
    p[(2, 2)] = 1.0;
    p[(0, 3)] = 6.0;
    KittiCalib {
        p_rect: [Some(p), None, Some(p), None],
        r_rect_00: Matrix3::identity(),
        cam_from_velo: Matrix4::new(0., -1., 0., 0., 0., 0., -1., -0.08, 1., 0., 0., -0.27, 0., 0., 0., 1.),
        image_size: [Some((NATIVE_W, NATIVE_H)), None, Some((NATIVE_W, NATIVE_H)), None],
        source: "mem".into(),
    }
}

fn pattern(w: usize, h: usize, frame: u32) -> Vec<u8> {
    let mut rgb = Vec::with_capacity(w * h * 3);
    for v in 0..h {
        for u in 0..w {
            for c in 0..3 {
                rgb.push(((u * 13 + v * 7 + frame as usize * 31 + c * 85) % 256) as u8);
            }
        }
    }
    rgb
}

/// Two drives of frames 0..=4 at 160×48 (drive B with dense GT and a camera.toml).
fn small_tree() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let (c2c, v2c) = raw_calib_texts(&small_calib(), "01-Jan-2026 00:00:00");
    for drive in [DRIVE_A, DRIVE_B] {
        let date = root.join(drive.split('/').next().unwrap());
        std::fs::create_dir_all(&date).unwrap();
        std::fs::write(date.join("calib_cam_to_cam.txt"), &c2c).unwrap();
        std::fs::write(date.join("calib_velo_to_cam.txt"), &v2c).unwrap();
        let img_dir = root.join(drive).join("image_02/data");
        std::fs::create_dir_all(&img_dir).unwrap();
        for f in 0..5u32 {
            write_rgb8_png(&img_dir.join(format!("{f:010}.png")), NATIVE_W, NATIVE_H, &pattern(NATIVE_W, NATIVE_H, f))
                .unwrap();
        }
    }
    std::fs::write(root.join(DRIVE_B).join("camera.toml"), CAMERA_B).unwrap();
    let gt_dir = root.join(DRIVE_B).join("proj_depth/groundtruth/image_02");
    std::fs::create_dir_all(&gt_dir).unwrap();
    for f in 0..5u32 {
        let mut gt = DepthMap::zeros(NATIVE_W, NATIVE_H);
        for v in (0..NATIVE_H).step_by(3) {
            for u in (0..NATIVE_W).step_by(5) {
                gt.set(u, v, 2.0 + (u + v + f as usize) as f32 * 0.25);
            }
        }
        write_depth_png(&gt_dir.join(format!("{f:010}.png")), &gt).unwrap();
    }
    dir
}

fn lines(text: &str) -> Vec<SplitLine> {
    parse_split(text, Path::new("test_files.txt")).unwrap()
}

fn split_ab() -> Vec<SplitLine> {
    lines(&format!("{DRIVE_A} 1 l\n{DRIVE_A} 2 l\n{DRIVE_A} 3 l\n{DRIVE_B} 1 l\n{DRIVE_B} 2 l\n{DRIVE_B} 3 l\n"))
}

fn opts(height: usize, width: usize) -> DatasetOptions {
    DatasetOptions { height, width, ..DatasetOptions::default() }
}

fn open(root: &Path, lines: Vec<SplitLine>, o: DatasetOptions) -> KittiDataset {
    KittiDataset::open(root, lines, o).unwrap()
}

fn k_native() -> Intrinsics {
    Intrinsics::new(100.0, 100.0, 79.5, 23.0, NATIVE_W, NATIVE_H).unwrap()
}

fn camera_b_plane() -> groco_core::geometry::GroundPlane {
    CameraFile::parse(CAMERA_B, Path::new("camera.toml")).unwrap().ground_plane()
}

#[test]
fn same_seed_same_sample_different_seeds_differ() {
    let dir = small_tree();
    let o = DatasetOptions { rotation: Some(RotationAugmentation::default()), ..opts(24, 64) };
    let ds = open(dir.path(), split_ab(), o.clone());
    let again = open(dir.path(), split_ab(), DatasetOptions { cache_images: false, ..o });
    for i in 0..ds.len() {
        let a = ds.get(i, 7).unwrap();
        assert_eq!(a, ds.get(i, 7).unwrap());
        assert_eq!(a, again.get(i, 7).unwrap());
        assert_ne!(a, ds.get(i, 8).unwrap(), "sample {i}");
        assert_eq!(a.images.len(), 3);
        assert_eq!((a.images[0].width, a.images[0].height, a.images[0].data.len()), (64, 24, 3 * 64 * 24));
    }
    // On another thread too.
    let ds = Arc::new(ds);
    let d2 = Arc::clone(&ds);
    let there = std::thread::spawn(move || d2.get(4, 99).unwrap()).join().unwrap();
    assert_eq!(there, ds.get(4, 99).unwrap());
}

#[test]
fn loader_delivers_every_index_once_in_order_whatever_the_workers() {
    let dir = small_tree();
    let ds = Arc::new(open(dir.path(), split_ab(), DatasetOptions { frame_offsets: vec![0, -1], ..opts(12, 32) }));
    let order = epoch_order(ds.len(), 3, 1, true);
    assert_ne!(order, (0..6).collect::<Vec<_>>());
    let mut reference: Option<Vec<Batch>> = None;
    for workers in [0usize, 1, 3] {
        let seed_of = |i: usize| sample_seed(11, 1, i);
        let batches: Vec<Batch> = Loader::new(Arc::clone(&ds), order.clone(), 4, false, workers, 2, seed_of)
            .unwrap()
            .map(|b| b.unwrap())
            .collect();
        let seen: Vec<usize> = batches.iter().flat_map(|b| b.indices.clone()).collect();
        assert_eq!(seen, order, "workers {workers}");
        assert_eq!(batches.iter().map(|b| b.batch_size).collect::<Vec<_>>(), vec![4, 2]);
        let b = &batches[0];
        assert_eq!(b.images_shape(), [2, 4, 3, 12, 32]);
        assert_eq!(b.ground_shape(), [4, 1, 12, 32]);
        assert_eq!(b.images.len(), 2 * 4 * 3 * 12 * 32);
        // Layout [F][B][3][H][W]: frame 1 of the 3rd sample is that sample's images[1].
        let s = ds.get(b.indices[2], sample_seed(11, 1, b.indices[2])).unwrap();
        let plane = 3 * 12 * 32;
        assert_eq!(&b.images[(4 + 2) * plane..(4 + 3) * plane], &s.images[1].data[..]);
        assert_eq!(&b.images_aug[2 * plane..3 * plane], &s.images_aug[0].data[..]);
        assert_eq!(&b.ground_m[2 * 12 * 32..3 * 12 * 32], &s.ground_m[..]);
        assert_eq!(b.tau[2], s.tau as f32);
        match &reference {
            None => reference = Some(batches),
            Some(r) => assert_eq!(r, &batches, "workers {workers} changed a batch"),
        }
    }
    let dropped: Vec<usize> = Loader::new(Arc::clone(&ds), order.clone(), 4, true, 2, 1, |i| i as u64)
        .unwrap()
        .flat_map(|b| b.unwrap().indices)
        .collect();
    assert_eq!(dropped, order[..4]);
}

#[test]
fn dropping_the_loader_mid_epoch_returns_promptly() {
    let dir = small_tree();
    let ds = Arc::new(open(dir.path(), split_ab(), DatasetOptions { cache_images: false, ..opts(24, 64) }));
    let order: Vec<usize> = (0..600).map(|i| i % ds.len()).collect();
    let t = Instant::now();
    let mut loader = Loader::new(ds, order, 2, true, 3, 1, |i| i as u64).unwrap();
    assert_eq!(loader.num_batches(), 300);
    assert_eq!(loader.next().unwrap().unwrap().indices, vec![0, 1]);
    drop(loader);
    assert!(t.elapsed() < Duration::from_secs(5), "drop took {:?}", t.elapsed());
}

#[test]
fn flip_mirrors_images_ground_and_intrinsics() {
    let dir = small_tree();
    let base = DatasetOptions { jitter: None, ..opts(24, 64) };
    let plain = open(dir.path(), split_ab(), DatasetOptions { flip_prob: 0.0, ..base.clone() });
    let flip = open(dir.path(), split_ab(), DatasetOptions { flip_prob: 1.0, ..base });
    for i in [0, 4] {
        let (a, b) = (plain.get(i, 5).unwrap(), flip.get(i, 5).unwrap());
        assert!(!a.flipped && b.flipped);
        for (x, y) in a.images.iter().zip(&b.images) {
            assert_eq!(&x.flipped_horizontally(), y);
            assert_ne!(x, y);
        }
        assert_eq!(a.images, a.images_aug);
        let ga = DepthMap::from_vec(64, 24, a.ground_m.clone());
        assert_eq!(ga.flipped_horizontally().data_m, b.ground_m);
        assert!(a.ground_m.iter().any(|&g| g > 0.0));
        assert_eq!(b.intrinsics.cx, 64.0 - a.intrinsics.cx);
        assert_eq!((b.intrinsics.fx, b.intrinsics.cy), (a.intrinsics.fx, a.intrinsics.cy));
        assert_eq!(a.intrinsics, k_native().scaled_to(64, 24));
    }
    // Evaluation mode never flips or jitters, whatever the probabilities.
    let eval = open(
        dir.path(),
        split_ab(),
        DatasetOptions {
            train: false,
            flip_prob: 1.0,
            jitter: Some(ColorJitter { prob: 1.0, ..Default::default() }),
            ..opts(24, 64)
        },
    );
    let s = eval.get(0, 5).unwrap();
    assert!(!s.flipped && s.images == s.images_aug);
}

#[test]
fn ground_prior_follows_camera_toml_or_groco_mode() {
    let dir = small_tree();
    let ds = open(dir.path(), split_ab(), DatasetOptions { flip_prob: 0.0, ..opts(24, 64) });
    let k_net = k_native().scaled_to(64, 24);
    let gopts = GroundOptions { max_depth_m: Some(100.0), flip: false };
    // Drive B: camera.toml plane.
    let plane = camera_b_plane();
    let expect = ground_prior(&plane_ground_form(&plane, &k_net, &Matrix3::identity()), &k_net, &gopts);
    let s = ds.get(4, 1).unwrap();
    assert_eq!(s.ground_m, expect.data_m);
    assert!((s.camera_height_m - 1.4).abs() < 1e-12);
    assert!((s.tau - tau_rule(5.5, 1.4, 24, 64)).abs() < 1e-12);
    // Drive A: GroCo mode from its calibration.
    let a0 = small_calib().velo_from_image(2).unwrap();
    let form = groco_ground_form(&a0, &k_native(), &k_net, &Matrix3::identity(), 1.65);
    let s = ds.get(0, 1).unwrap();
    assert_eq!(s.ground_m, ground_prior(&form, &k_net, &gopts).data_m);
    assert!((s.camera_height_m - 1.57).abs() < 1e-9, "{}", s.camera_height_m);
    // An explicit GroCo offset overrides drive B's camera.toml.
    let g = open(
        dir.path(),
        split_ab(),
        DatasetOptions { ground: GroundSource::Groco { offset_below_lidar_m: 1.7 }, flip_prob: 0.0, ..opts(24, 64) },
    );
    assert!((g.get(4, 1).unwrap().camera_height_m - 1.62).abs() < 1e-9);
}

#[test]
fn kitti_sample_reproduces_groco_example_ground_and_tau_rule() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let date = root.join("2011_09_26");
    std::fs::create_dir_all(&date).unwrap();
    for f in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt"] {
        std::fs::copy(shared_data().join("kitti_raw/2011_09_26").join(f), date.join(f)).unwrap();
    }
    let drive = "2011_09_26/2011_09_26_drive_0002_sync";
    let img = root.join(drive).join("image_02/data/0000000069.png");
    std::fs::create_dir_all(img.parent().unwrap()).unwrap();
    write_rgb8_png(&img, 1242, 375, &vec![90u8; 1242 * 375 * 3]).unwrap();
    let split = lines(&format!("{drive} 0000000069 l\n"));
    let o = DatasetOptions { frame_offsets: vec![0], ..DatasetOptions::eval(192, 640) };
    let s = open(root, split.clone(), o.clone()).get(0, 0).unwrap();
    let (w, h, png) = read_grey8_png(&shared_data().join("groco_example/ground.png")).unwrap();
    assert_eq!((w, h), (640, 192));
    let ours = ground_to_u8(&DepthMap::from_vec(640, 192, s.ground_m.clone()), 100.0);
    assert_eq!(ours.iter().zip(&png).filter(|(a, b)| a != b).count(), 0);
    assert!((s.camera_height_m - 1.578).abs() < 5e-4);
    assert!((s.tau - 5.5 * 192.0 / (4.0 * s.camera_height_m * 640.0)).abs() < 1e-12);
    assert!(s.images[0].data.iter().all(|&x| x == 90.0 / 255.0));
    // The same images with a 1.65 m camera.toml for every drive: τ = 0.25 at 192×640.
    let cam = root.join("cam.toml");
    std::fs::write(&cam, CAMERA_B.replace("height_m = 1.4", "height_m = 1.65")).unwrap();
    let s = open(root, split, DatasetOptions { ground: GroundSource::Camera { path: cam }, ..o }).get(0, 0).unwrap();
    assert!((s.tau - 0.25).abs() < 1e-12, "{}", s.tau);
}

#[test]
fn rotation_uses_k_out_and_the_analytic_rotated_prior() {
    let dir = small_tree();
    let o = DatasetOptions {
        rotation: Some(RotationAugmentation { pitch_deg: 5.0, yaw_deg: 10.0, roll_deg: 5.0, released_yaw_bug: false }),
        gt: GtSource::Dense,
        ..opts(24, 64)
    };
    let split = lines(&format!("{DRIVE_B} 1 l\n{DRIVE_B} 2 l\n{DRIVE_A} 3 l\n"));
    let ds = open(dir.path(), split.clone(), DatasetOptions { gt: GtSource::None, ..o.clone() });
    let with_gt = open(dir.path(), split[..2].to_vec(), o);
    let plane = camera_b_plane();
    let a0 = small_calib().velo_from_image(2).unwrap();
    let (mut flipped, mut axes) = (0, [false; 3]);
    for seed in 0..24u64 {
        for i in 0..3 {
            let s = ds.get(i, seed).unwrap();
            let rot = s.rotation;
            assert_eq!(
                [rot.pitch_deg != 0.0, rot.yaw_deg != 0.0, rot.roll_deg != 0.0].iter().filter(|&&x| x).count(),
                1
            );
            axes[0] |= rot.pitch_deg != 0.0;
            axes[1] |= rot.yaw_deg != 0.0;
            axes[2] |= rot.roll_deg != 0.0;
            assert!(rot.pitch_deg.abs() <= 5.0 && rot.yaw_deg.abs() <= 10.0 && rot.roll_deg.abs() <= 5.0);
            let warp = RotationWarp::new(&k_native(), rot, 64, 24).unwrap();
            let k_out = if s.flipped { warp.k_out.flipped_horizontally() } else { warp.k_out };
            assert_eq!(s.intrinsics, k_out);
            let r = rot.matrix();
            let form = if i < 2 {
                // n' = Rᵀn, then the unrotated plane form at k_out.
                plane_ground_form(&plane.in_rotated_camera(&r), &warp.k_out, &Matrix3::identity())
            } else {
                groco_ground_form(&a0, &k_native(), &warp.k_out, &r, 1.65)
            };
            let expect = ground_prior(&form, &warp.k_out, &GroundOptions { max_depth_m: Some(100.0), flip: s.flipped });
            let worst =
                s.ground_m.iter().zip(&expect.data_m).map(|(a, b)| (a - b).abs() / b.max(1.0)).fold(0f32, f32::max);
            assert!(worst < 1e-5, "seed {seed} sample {i}: {worst}");
            flipped += s.flipped as usize;
            // Images: the warp of the native frame.
            let native = pattern(NATIVE_W, NATIVE_H, ds.line(i).unwrap().frame);
            let warped = warp.warp_image_rgb(&native, NATIVE_W, NATIVE_H).unwrap();
            let img = ImageF32::from_rgb8(&groco_core::geometry::Rgb8 { width: 64, height: 24, data: warped });
            assert_eq!(s.images[0], if s.flipped { img.flipped_horizontally() } else { img });
            if i < 2 {
                let g = with_gt.get(i, seed).unwrap().gt_depth_m.unwrap();
                let raw = groco_core::io::png::read_depth_png(
                    &dir.path().join(DRIVE_B).join(format!("proj_depth/groundtruth/image_02/{:010}.png", i + 1)),
                )
                .unwrap();
                let w = warp.warp_depth(&raw).unwrap();
                assert_eq!(g, if s.flipped { w.flipped_horizontally() } else { w });
                assert_eq!((g.width, g.height), (warp.crop_width, warp.crop_height));
            }
        }
    }
    assert!(axes.iter().all(|&a| a), "{axes:?}");
    assert!(flipped > 10 && flipped < 62, "{flipped} of 72 flipped");
}

#[test]
fn eval_rotation_is_fixed_and_gt_dir_finds_a_separate_benchmark_tree() {
    let dir = small_tree();
    let rot = groco_core::geometry::Rotation::new(-5.0, 0.0, 3.0);
    let o = DatasetOptions { train: false, eval_rotation: Some(rot), gt: GtSource::Dense, ..opts(24, 64) };
    let split = lines(&format!("{DRIVE_B} 1 l\n{DRIVE_B} 2 l\n"));
    let ds = open(dir.path(), split.clone(), o.clone());
    let warp = RotationWarp::new(&k_native(), rot, 64, 24).unwrap();
    let plane = camera_b_plane();
    let form = plane_ground_form(&plane.in_rotated_camera(&rot.matrix()), &warp.k_out, &Matrix3::identity());
    let expect = ground_prior(&form, &warp.k_out, &GroundOptions { max_depth_m: Some(100.0), flip: false });
    for seed in [0u64, 7, 99] {
        for i in 0..2 {
            let s = ds.get(i, seed).unwrap();
            // The same rotation for every sample and seed, no flip, no jitter.
            assert_eq!(s.rotation, rot);
            assert!(!s.flipped);
            assert_eq!(s.intrinsics, warp.k_out);
            assert_eq!(s.images, s.images_aug);
            let worst =
                s.ground_m.iter().zip(&expect.data_m).map(|(a, b)| (a - b).abs() / b.max(1.0)).fold(0f32, f32::max);
            assert!(worst < 1e-5, "{worst}");
            let raw = groco_core::io::png::read_depth_png(
                &dir.path().join(DRIVE_B).join(format!("proj_depth/groundtruth/image_02/{:010}.png", i + 1)),
            )
            .unwrap();
            assert_eq!(s.gt_depth_m.unwrap(), warp.warp_depth(&raw).unwrap());
        }
    }
    // Training mode with an augmentation draws instead of using the fixed rotation.
    let aug = RotationAugmentation { pitch_deg: 5.0, ..Default::default() };
    let t = open(dir.path(), split.clone(), DatasetOptions { train: true, rotation: Some(aug), ..o.clone() });
    assert!((0..8).any(|seed| t.get(0, seed).unwrap().rotation != rot));
    // Out-of-range fixed rotations are refused, naming the field.
    let bad = DatasetOptions { eval_rotation: Some(groco_core::geometry::Rotation::new(0.0, f64::NAN, 0.0)), ..o };
    let e = KittiDataset::open(dir.path(), split.clone(), bad).unwrap_err().to_string();
    assert!(e.contains("eval_rotation.yaw_deg"), "{e}");

    // The GT moved into a depth-benchmark tree (`<gt_dir>/train/<drive name>/proj_depth/...`).
    let bench = tempfile::tempdir().unwrap();
    let name = DRIVE_B.split('/').nth(1).unwrap();
    let src = dir.path().join(DRIVE_B).join("proj_depth");
    let dst = bench.path().join("train").join(name).join("proj_depth/groundtruth/image_02");
    std::fs::create_dir_all(&dst).unwrap();
    for f in 0..5u32 {
        let from = src.join(format!("groundtruth/image_02/{f:010}.png"));
        let mut m = groco_core::io::png::read_depth_png(&from).unwrap();
        m.data_m.iter_mut().for_each(|d| *d *= 2.0);
        write_depth_png(&dst.join(format!("{f:010}.png")), &m).unwrap();
    }
    let plain = DatasetOptions { train: false, gt: GtSource::Dense, ..opts(24, 64) };
    let merged = open(dir.path(), split.clone(), plain.clone());
    let sep =
        open(dir.path(), split.clone(), DatasetOptions { gt_dir: Some(bench.path().to_path_buf()), ..plain.clone() });
    let (a, b) = (merged.get(1, 0).unwrap().gt_depth_m.unwrap(), sep.get(1, 0).unwrap().gt_depth_m.unwrap());
    assert!(a.count_valid() > 0);
    for (x, y) in a.data_m.iter().zip(&b.data_m) {
        assert!((y - 2.0 * x).abs() <= 1.0 / 256.0, "{x} {y}");
    }
    // A drive missing from the benchmark tree is named at open time.
    let gone = DatasetOptions { gt_dir: Some(bench.path().join("train")), ..plain };
    let e = KittiDataset::open(dir.path(), lines(&format!("{DRIVE_A} 1 l\n")), gone).unwrap_err().to_string();
    assert!(e.contains("2026_01_01_drive_0001_sync/proj_depth/groundtruth/image_02/0000000001.png"), "{e}");
}

#[test]
fn colour_jitter_closed_forms() {
    let img = |px: &[[f32; 3]]| {
        let n = px.len();
        let mut data = vec![0f32; 3 * n];
        for (i, p) in px.iter().enumerate() {
            for c in 0..3 {
                data[c * n + i] = p[c];
            }
        }
        ImageF32 { width: n, height: 1, data }
    };
    let mut a = img(&[[0.5, 0.2, 0.9], [0.1, 0.0, 0.6]]);
    adjust_brightness(&mut a, 1.5);
    assert_eq!(a.data, vec![0.75, 0.15, 0.3, 0.0, 1.0, 0.90000004]);
    let mut s = img(&[[0.9, 0.2, 0.4], [0.0, 1.0, 0.0]]);
    adjust_saturation(&mut s, 0.0);
    let grey = [0.2989 * 0.9 + 0.587 * 0.2 + 0.114 * 0.4, 0.587f32];
    for (i, g) in grey.iter().enumerate() {
        for c in 0..3 {
            assert!((s.get(c, i, 0) - g).abs() < 1e-6);
        }
    }
    let mut c = img(&[[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]);
    adjust_contrast(&mut c, 0.5); // mean grey 0.49995 → x/2 + 0.249975
    assert!((c.get(0, 0, 0) - (0.5 + 0.5 * 0.49995)).abs() < 1e-6 && (c.get(2, 1, 0) - 0.5 * 0.49995).abs() < 1e-6);
    let mut h = img(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.3, 0.3, 0.3]]);
    adjust_hue(&mut h, 0.5);
    assert_eq!(h.data, img(&[[0.0, 1.0, 1.0], [1.0, 0.0, 1.0], [0.3, 0.3, 0.3]]).data);
    let (hh, ss, vv) = rgb_to_hsv(0.2, 0.6, 0.4);
    let (r, g, b) = hsv_to_rgb(hh, ss, vv);
    assert!(
        (r - 0.2).abs() < 1e-6 && (g - 0.6).abs() < 1e-6 && (b - 0.4).abs() < 1e-6 && (hh - 5.0 / 12.0).abs() < 1e-6
    );
    // Draws: factors within range, an order that is a permutation, deterministic.
    use rand::SeedableRng;
    let j = ColorJitter { prob: 1.0, ..ColorJitter::default() };
    for seed in 0..50 {
        let p = j.draw(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed)).unwrap();
        assert_eq!(Some(p), j.draw(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed)));
        let mut o = p.order;
        o.sort();
        assert_eq!(o, [0, 1, 2, 3]);
        for f in [p.brightness, p.contrast, p.saturation] {
            assert!((0.8..=1.2).contains(&f));
        }
        assert!(p.hue.abs() <= 0.1);
    }
    assert!(ColorJitter { prob: 0.0, ..j }.draw(&mut rand_chacha::ChaCha8Rng::seed_from_u64(1)).is_none());
}

#[test]
fn jitter_parameters_are_shared_by_all_frames_of_a_sample() {
    let dir = small_tree();
    let jitter = ColorJitter { prob: 1.0, brightness: 0.5, contrast: 0.0, saturation: 0.0, hue: 0.0 };
    let ds = open(dir.path(), split_ab(), DatasetOptions { jitter: Some(jitter), ..opts(24, 64) });
    let mut factors = vec![];
    for seed in 0..4 {
        let s = ds.get(1, seed).unwrap();
        // The brightness factor, from an unclamped pixel of frame 0.
        let k = (0..s.images[0].data.len()).find(|&k| (0.2..0.5).contains(&s.images[0].data[k])).unwrap();
        let b = s.images_aug[0].data[k] / s.images[0].data[k];
        assert!((0.5..=1.5).contains(&b));
        for (x, y) in s.images.iter().zip(&s.images_aug) {
            for (p, q) in x.data.iter().zip(&y.data) {
                assert!(((p * b).clamp(0.0, 1.0) - q).abs() < 2e-6);
            }
        }
        factors.push(b);
    }
    assert!(factors.windows(2).all(|w| w[0] != w[1]), "{factors:?}");
}

#[test]
fn missing_frames_are_reported_by_path_and_line() {
    let dir = small_tree();
    let split = lines(&format!("{DRIVE_A} 2 l\n{DRIVE_A} 4 l\n{DRIVE_B} 0 l\n"));
    let e = KittiDataset::open(dir.path(), split.clone(), opts(24, 64)).unwrap_err().to_string();
    assert!(e.contains("2 of 3 split lines"), "{e}");
    assert!(e.contains("line 2") && e.contains("image_02/data/0000000005.png"), "{e}");
    assert!(e.contains("line 3") && e.contains("out of range"), "{e}");
    // Dense GT demanded where there is none (drive A).
    let o = DatasetOptions { frame_offsets: vec![0], gt: GtSource::Dense, ..opts(24, 64) };
    let e = KittiDataset::open(dir.path(), split[..1].to_vec(), o).unwrap_err().to_string();
    assert!(e.contains("line 1") && e.contains("proj_depth/groundtruth/image_02/0000000002.png"), "{e}");
    // A date without calibration: the error names the calibration directory.
    let date = dir.path().join("2026_01_01");
    std::fs::remove_file(date.join("calib_velo_to_cam.txt")).unwrap();
    let e = KittiDataset::open(dir.path(), split[..1].to_vec(), opts(24, 64)).unwrap_err().to_string();
    assert!(e.contains(&date.display().to_string()), "{e}");
    // Options are checked first.
    let e = KittiDataset::open(dir.path(), vec![], opts(0, 64)).unwrap_err().to_string();
    assert!(e.contains("height and width"), "{e}");
}

#[test]
fn bad_images_give_errors_naming_the_file_and_the_loader_goes_on() {
    let dir = small_tree();
    let small: PathBuf = dir.path().join(DRIVE_A).join("image_02/data/0000000001.png");
    write_rgb8_png(&small, 80, 24, &pattern(80, 24, 1)).unwrap();
    let corrupt: PathBuf = dir.path().join(DRIVE_B).join("image_02/data/0000000003.png");
    std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\ngarbage").unwrap();
    let split = lines(&format!("{DRIVE_A} 1 l\n{DRIVE_A} 3 l\n{DRIVE_B} 3 l\n"));
    let ds = Arc::new(open(dir.path(), split, DatasetOptions { frame_offsets: vec![0], ..opts(24, 64) }));
    let e = ds.get(0, 0).unwrap_err().to_string();
    assert!(e.contains(&small.display().to_string()) && e.contains("80x24") && e.contains("160x48"), "{e}");
    let e = ds.get(2, 0).unwrap_err().to_string();
    assert!(e.contains(&corrupt.display().to_string()), "{e}");
    assert!(ds.get(3, 0).unwrap_err().to_string().contains("out of range"));
    for workers in [0, 2] {
        let out: Vec<_> =
            Loader::new(Arc::clone(&ds), vec![0, 1, 2], 1, false, workers, 1, |i| i as u64).unwrap().collect();
        assert_eq!(out.len(), 3);
        assert!(out[0].is_err() && out[2].is_err());
        assert_eq!(out[1].as_ref().unwrap().indices, vec![1]);
    }
}

#[test]
fn epoch_orders_and_seeds() {
    let a = epoch_order(100, 1, 0, true);
    let mut sorted = a.clone();
    sorted.sort();
    assert_eq!(sorted, (0..100).collect::<Vec<_>>());
    assert_eq!(a, epoch_order(100, 1, 0, true));
    assert_ne!(a, epoch_order(100, 1, 1, true));
    assert_ne!(a, epoch_order(100, 2, 0, true));
    assert_eq!(epoch_order(5, 1, 0, false), vec![0, 1, 2, 3, 4]);
    let seeds: std::collections::HashSet<u64> =
        (0..3).flat_map(|e| (0..100).map(move |i| sample_seed(7, e, i))).collect();
    assert_eq!(seeds.len(), 300);
}

#[test]
fn options_from_toml() {
    let o: DatasetOptions = toml::from_str(
        "height = 96\nwidth = 320\nframe_offsets = [0, 1]\njitter = { prob = 0.0 }\n\
         rotation = { pitch_deg = 3.0 }\nground = { groco = { offset_below_lidar_m = 1.7 } }\n\
         tau = { fixed = 0.3 }\ngt = \"velodyne\"\n",
    )
    .unwrap();
    assert_eq!((o.height, o.width, o.frame_offsets.clone()), (96, 320, vec![0, 1]));
    assert_eq!(o.jitter.unwrap().prob, 0.0);
    assert_eq!(o.jitter.unwrap().brightness, 0.2);
    assert_eq!(o.rotation.unwrap(), RotationAugmentation { pitch_deg: 3.0, ..Default::default() });
    assert_eq!(o.ground, GroundSource::Groco { offset_below_lidar_m: 1.7 });
    assert_eq!(
        (o.tau, o.gt, o.flip_prob, o.max_ground_depth_m),
        (TauSetting::Fixed(0.3), GtSource::Velodyne, 0.5, 100.0)
    );
    let d: DatasetOptions = toml::from_str("ground = \"auto\"\n").unwrap();
    assert_eq!(d, DatasetOptions::default());
    assert_eq!(d.tau, TauSetting::Rule { pathway_width_m: 5.5 });
    let e = toml::from_str::<DatasetOptions>("heigth = 3\n").unwrap_err().to_string();
    assert!(e.contains("heigth"), "{e}");
    let bad = DatasetOptions { jitter: Some(ColorJitter { hue: 0.7, ..Default::default() }), ..Default::default() };
    assert!(bad.validate().unwrap_err().contains("hue"));
}

#[test]
fn ground_mask_is_the_class_maps_ground_at_network_size_and_follows_the_flip() {
    let dir = small_tree();
    let root = dir.path();
    // Frame 2 of drive B: by column, car (6) | road (1) | curb (4) | sidewalk (3).
    let class_of = |u: usize| match u {
        0..=39 => 6u8,
        40..=79 => 1,
        80..=119 => 4,
        _ => 3,
    };
    let classes: Vec<u8> = (0..NATIVE_H).flat_map(|_| (0..NATIVE_W).map(class_of)).collect();
    let class_dir = root.join(DRIVE_B).join("class/image_02");
    std::fs::create_dir_all(&class_dir).unwrap();
    groco_core::io::png::write_grey8_png(&class_dir.join("0000000002.png"), NATIVE_W, NATIVE_H, &classes).unwrap();
    let two = lines(&format!("{DRIVE_B} 2 l\n{DRIVE_B} 3 l\n"));
    let base = DatasetOptions { jitter: None, flip_prob: 0.0, ground_mask: true, ..opts(24, 80) };
    let ds = open(root, two.clone(), base.clone());
    let mask = ds.get(0, 1).unwrap().ground_mask.expect("a class map exists");
    // Network pixel u samples native column 2u + 1 (its centre): ground = road or sidewalk.
    let expect: Vec<u8> =
        (0..24).flat_map(|_| (0..80).map(|u| u8::from(matches!(class_of(2 * u + 1), 1 | 3)))).collect();
    assert_eq!(mask, expect);
    // No class map for frame 3; none asked for; mirrored with the frames.
    assert!(ds.get(1, 1).unwrap().ground_mask.is_none());
    let off = open(root, two.clone(), DatasetOptions { ground_mask: false, ..base.clone() });
    assert!(off.get(0, 1).unwrap().ground_mask.is_none());
    let flipped = open(root, two, DatasetOptions { flip_prob: 1.0, ..base }).get(0, 1).unwrap();
    assert!(flipped.flipped);
    let mirrored: Vec<u8> = expect.chunks(80).flat_map(|r| r.iter().rev().copied()).collect();
    assert_eq!(flipped.ground_mask.unwrap(), mirrored);
    // A class map of another size is an error naming the file, not a silently wrong mask.
    let bad = class_dir.join("0000000003.png");
    groco_core::io::png::write_grey8_png(&bad, 8, 4, &[1; 32]).unwrap();
    let ds = open(root, lines(&format!("{DRIVE_B} 3 l\n")), DatasetOptions { ground_mask: true, ..opts(24, 80) });
    let e = ds.get(0, 1).unwrap_err().to_string();
    assert!(e.contains("0000000003.png") && e.contains("8x4"), "{e}");
}
