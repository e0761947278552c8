//! The GroCo/KITTI ground prior reproduces GroCo's released `example/ground.png`, and the camera
//! mode agrees with it when given the same plane.

use groco_core::geometry::ground::*;
use groco_core::geometry::Rotation;
use groco_core::io::png::read_grey8_png;
use groco_core::kitti::calib::KittiCalib;
use groco_core::testing::shared_data;
use nalgebra::Matrix3;

fn kitti_prior(width: usize, height: usize) -> (groco_core::DepthMap, f64) {
    let calib = KittiCalib::load(&shared_data().join("kitti_raw/2011_09_26")).unwrap();
    let size = calib.image_size(2, None).unwrap();
    assert_eq!(size, (1242, 375));
    let k_native = calib.intrinsics(2, size).unwrap();
    let k_net = k_native.scaled_to(width, height);
    let a0 = calib.velo_from_image(2).unwrap();
    let form = groco_ground_form(&a0, &k_native, &k_net, &Matrix3::identity(), GROCO_GROUND_OFFSET_BELOW_LIDAR_M);
    (
        ground_prior(&form, &k_net, &GroundOptions::default()),
        groco_camera_height(&a0, GROCO_GROUND_OFFSET_BELOW_LIDAR_M),
    )
}

#[test]
fn reproduces_groco_example_ground_png_exactly() {
    let (g, h_c) = kitti_prior(640, 192);
    let (w, h, png) = read_grey8_png(&shared_data().join("groco_example/ground.png")).unwrap();
    assert_eq!((w, h), (640, 192));
    let ours = ground_to_u8(&g, GROCO_MAX_DEPTH_M);
    let diff: Vec<usize> = (0..ours.len()).filter(|&i| ours[i] != png[i]).collect();
    assert!(
        diff.is_empty(),
        "{} pixels differ, first at {:?}: ours {} theirs {}",
        diff.len(),
        diff.first().map(|&i| (i % w, i / w)),
        ours[diff[0]],
        png[diff[0]]
    );
    // Facts from the data README.
    assert_eq!(horizon_row(&g), Some(89));
    assert!((g.get(320, 191) as f64 - 5.907).abs() < 5e-4, "bottom centre {}", g.get(320, 191));
    assert!((h_c - 1.578).abs() < 5e-4, "height term {h_c}");
    // Share of valid pixels in the same prior: ~51.7 % have G > 0, ~48.6 % 0 < G ≤ 100
    // (docs/verification.md).
    let n = g.data_m.len() as f64;
    let pos = g.count_valid() as f64 / n;
    let le100 = g.data_m.iter().filter(|&&x| x > 0.0 && x <= 100.0).count() as f64 / n;
    assert!((pos - 0.517).abs() < 0.005 && (le100 - 0.486).abs() < 0.005, "{pos} {le100}");
}

#[test]
fn camera_mode_agrees_with_groco_mode_on_the_same_plane() {
    let calib = KittiCalib::load(&shared_data().join("kitti_raw/2011_09_26")).unwrap();
    let size = calib.image_size(2, None).unwrap();
    let k_native = calib.intrinsics(2, size).unwrap();
    let a0 = calib.velo_from_image(2).unwrap();
    let plane = calib.ground_plane(2, GROCO_GROUND_OFFSET_BELOW_LIDAR_M).unwrap();
    assert!((plane.height_m - groco_camera_height(&a0, GROCO_GROUND_OFFSET_BELOW_LIDAR_M)).abs() < 1e-3);
    for rot in [Rotation::default(), Rotation::new(-5.0, 0.0, 0.0), Rotation::new(0.0, 15.0, 3.0)] {
        let r = rot.matrix();
        let k_net = k_native.scaled_to(640, 192);
        let g1 = ground_prior(
            &groco_ground_form(&a0, &k_native, &k_net, &r, GROCO_GROUND_OFFSET_BELOW_LIDAR_M),
            &k_net,
            &GroundOptions::default(),
        );
        let g2 = ground_prior(&plane_ground_form(&plane, &k_net, &r), &k_net, &GroundOptions::default());
        let mut worst = 0f64;
        for (a, b) in g1.data_m.iter().zip(&g2.data_m) {
            assert_eq!(*a > 0.0, *b > 0.0, "valid masks differ under {rot:?}");
            if *a > 0.0 && *a < 200.0 {
                worst = worst.max(((a - b) / a).abs() as f64);
            }
        }
        assert!(worst < 1e-5, "relative difference {worst} under {rot:?}");
    }
}

#[test]
fn object_calibration_gives_the_same_prior() {
    let obj = KittiCalib::load(&shared_data().join("kitti_object_000114/000114_calib.txt")).unwrap();
    let k_native = obj.intrinsics(2, obj.image_size(2, Some((1242, 375))).unwrap()).unwrap();
    let k_net = k_native.scaled_to(640, 192);
    let form = groco_ground_form(
        &obj.velo_from_image(2).unwrap(),
        &k_native,
        &k_net,
        &Matrix3::identity(),
        GROCO_GROUND_OFFSET_BELOW_LIDAR_M,
    );
    let (g, _) = kitti_prior(640, 192);
    assert_eq!(ground_prior(&form, &k_net, &GroundOptions::default()), g);
}
