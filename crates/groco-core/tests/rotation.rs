//! GroCo's rotation augmentation (paper §3.3): crop sizes (GroCo's `warp_image`), homography /
//! intrinsics consistency, GT depth warp (GroCo's `warp_depth`), RGB warp and the training-rotation
//! draw.

use groco_core::geometry::rotation::{RotationError, RotationSampler, RotationWarp};
use groco_core::geometry::{Intrinsics, Rotation};
use groco_core::DepthMap;
use nalgebra::{Matrix3, Vector3};

fn kitti() -> Intrinsics {
    Intrinsics::new(721.5377, 721.5377, 609.5593, 172.854, 1242, 375).unwrap()
}

fn warp(p: f64, y: f64, r: f64) -> RotationWarp {
    RotationWarp::new(&kitti(), Rotation::new(p, y, r), 640, 192).unwrap()
}

// ---------------------------------------------------------------- crop and intrinsics

#[test]
fn kitti_crop_sizes_match_groco_warp_image() {
    // (rotation, exact crop found, the approximate crop worked out by hand from GroCo's
    // `warp_image` for a 1242×375 frame)
    let cases = [
        ((5.0, 0.0, 0.0), (212, 65, 818, 245), (816, 244)),
        ((0.0, 0.0, 5.0), (182, 56, 878, 263), (878, 263)),
        ((0.0, 0.0, -5.0), (182, 56, 878, 263), (878, 263)),
        ((0.0, 5.0, 0.0), (104, 32, 1034, 311), (1034, 311)),
        ((0.0, 15.0, 0.0), (277, 84, 688, 207), (688, 207)),
    ];
    for ((p, y, r), (cx, cy, cw, ch), (sw, sh)) in cases {
        let w = warp(p, y, r);
        assert_eq!((w.crop_x, w.crop_y, w.crop_width, w.crop_height), (cx, cy, cw, ch), "rotation {p} {y} {r}");
        assert!(cw.abs_diff(sw) <= 2 && ch.abs_diff(sh) <= 2, "rotation {p} {y} {r}: {cw}x{ch} vs GroCo ~{sw}x{sh}");
        assert!(!w.upscales());
    }
    // Pitch −5° is not symmetric to +5°: the principal point sits 14.6 rows above the image
    // centre, so the symmetric vertical crop is one row larger (66 vs 65), hence 6 px narrower
    // than the hand-worked "±5° → ~816×244" (which is 245/0.3 ≈ 816.7 for +5°).
    let w = warp(-5.0, 0.0, 0.0);
    assert_eq!((w.crop_x, w.crop_y, w.crop_width, w.crop_height), (216, 66, 810, 243));
    assert!(w.crop_width.abs_diff(816) <= 6 && w.crop_height.abs_diff(244) <= 1);
    // Yaw −15° (not among the hand-worked figures): asymmetric for the same reason, horizontally.
    let w = warp(0.0, -15.0, 0.0);
    assert_eq!((w.crop_width, w.crop_height), (702, 211));
}

#[test]
fn zero_rotation_crops_one_row_for_the_aspect_ratio() {
    let w = warp(0.0, 0.0, 0.0);
    // No black border, then 375/1242 = 0.3019 > 0.3: cy += floor((375 − 372.6)/2) = 1.
    assert_eq!((w.crop_x, w.crop_y, w.crop_width, w.crop_height), (0, 1, 1242, 373));
    assert!((w.homography - Matrix3::identity()).abs().max() < 1e-12);
}

#[test]
fn aspect_ratio_follows_the_requested_output() {
    let k = kitti();
    for (ow, oh) in [(640, 192), (1024, 320), (320, 192), (416, 128)] {
        for rot in [Rotation::new(0.0, 0.0, 0.0), Rotation::new(3.0, -7.0, 2.0), Rotation::new(0.0, 12.0, 0.0)] {
            let w = RotationWarp::new(&k, rot, ow, oh).unwrap();
            let ratio = oh as f64 / ow as f64;
            let got = w.crop_height as f64 / w.crop_width as f64;
            // The floor leaves at most 2 px (1 per side) of slack on the cropped side.
            let tol = (2.0 / w.crop_width as f64).max(2.0 / w.crop_height as f64) * 1.5;
            assert!((got / ratio - 1.0).abs() <= tol, "{ow}x{oh} {rot:?}: {}x{}", w.crop_width, w.crop_height);
            assert_eq!(w.crop_width, 1242 - 2 * w.crop_x);
            assert_eq!(w.crop_height, 375 - 2 * w.crop_y);
        }
    }
}

#[test]
fn crop_removes_the_black_borders() {
    // Every crop-border pixel of the warped native image comes from inside the native image
    // (up to the half pixel that GroCo's corner convention (0..W) and the rounding allow).
    for w in [warp(5.0, 0.0, 0.0), warp(-5.0, 0.0, 0.0), warp(0.0, 15.0, 0.0), warp(0.0, 0.0, 5.0)] {
        let (x0, y0) = (w.crop_x as f64, w.crop_y as f64);
        let (x1, y1) = (x0 + w.crop_width as f64 - 1.0, y0 + w.crop_height as f64 - 1.0);
        let mut border = vec![];
        for i in 0..=100 {
            let t = i as f64 / 100.0;
            border.extend([
                (x0 + t * (x1 - x0), y0),
                (x0 + t * (x1 - x0), y1),
                (x0, y0 + t * (y1 - y0)),
                (x1, y0 + t * (y1 - y0)),
            ]);
        }
        for (u, v) in border {
            let (un, vn) = w.unwarp_point(u, v).unwrap();
            assert!((-1.0..=1242.0).contains(&un) && (-1.0..=375.0).contains(&vn), "({u}, {v}) -> ({un}, {vn})");
        }
    }
}

#[test]
fn output_intrinsics_are_crop_then_scale() {
    let k = kitti();
    let w = warp(2.0, -9.0, 3.0);
    let e = k.cropped(w.crop_x, w.crop_y, w.crop_width, w.crop_height).scaled_to(640, 192);
    assert_eq!(w.k_out, e);
    assert_eq!((w.k_out.width, w.k_out.height), (640, 192));
    let sx = 640.0 / w.crop_width as f64;
    assert!((w.k_out.fx - k.fx * sx).abs() < 1e-9);
    assert!((w.k_out.cx - (k.cx - w.crop_x as f64) * sx).abs() < 1e-9);
    // The principal point stays roughly centred (symmetric crop).
    assert!((w.k_out.cx - 320.0).abs() < 15.0 && (w.k_out.cy - 96.0).abs() < 15.0);

    let f = w.flipped_k_out();
    assert_eq!(f.cx, 640.0 - w.k_out.cx);
    assert_eq!((f.fx, f.fy, f.cy), (w.k_out.fx, w.k_out.fy, w.k_out.cy));
    assert_eq!(w.k_out.flipped_horizontally().flipped_horizontally(), w.k_out);
}

#[test]
fn upscaling_is_reported_not_rejected() {
    let k = kitti();
    // A 1024x320 output is larger than the 15° yaw crop (688x207).
    let w = RotationWarp::new(&k, Rotation::new(0.0, 15.0, 0.0), 1024, 320).unwrap();
    assert!(w.upscales());
    assert!(!RotationWarp::new(&k, Rotation::new(0.0, 15.0, 0.0), 640, 192).unwrap().upscales());
}

#[test]
fn bad_inputs_are_errors() {
    let k = kitti();
    let bad_k = Intrinsics { fx: -1.0, ..k };
    assert!(matches!(RotationWarp::new(&bad_k, Rotation::default(), 640, 192), Err(RotationError::Intrinsics(_))));
    assert!(matches!(RotationWarp::new(&k, Rotation::default(), 0, 192), Err(RotationError::OutputSize { .. })));
    assert!(matches!(
        RotationWarp::new(&k, Rotation::new(f64::NAN, 0.0, 0.0), 640, 192),
        Err(RotationError::NonFiniteAngles(_))
    ));
    let shear = Matrix3::new(1.0, 0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    assert!(matches!(RotationWarp::from_rotation_matrix(&k, shear, 640, 192), Err(RotationError::NotARotation(_))));
    let mirror = Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0));
    assert!(matches!(RotationWarp::from_rotation_matrix(&k, mirror, 640, 192), Err(RotationError::NotARotation(_))));
    // Yaw 60°: the left image corners (40° off-axis) end up behind the rotated camera.
    assert!(matches!(
        RotationWarp::new(&k, Rotation::new(0.0, 60.0, 0.0), 640, 192),
        Err(RotationError::CornerBehindCamera { .. })
    ));
    // Pitch 20° exceeds the vertical half field of view (~14°): nothing is left after the crop.
    let e = RotationWarp::new(&k, Rotation::new(20.0, 0.0, 0.0), 640, 192).unwrap_err();
    assert!(matches!(e, RotationError::EmptyCrop { .. }), "{e}");
    assert!(e.to_string().contains("rotation too large"));
    // Roll 45° on a 3.3:1 image: likewise.
    assert!(matches!(
        RotationWarp::new(&k, Rotation::new(0.0, 0.0, 45.0), 640, 192),
        Err(RotationError::EmptyCrop { .. })
    ));
}

// ---------------------------------------------------------------- point mappings

#[test]
fn homography_of_r_then_r_inverse_is_the_identity() {
    let k = kitti();
    for rot in [Rotation::new(5.0, 0.0, 0.0), Rotation::new(0.0, -15.0, 0.0), Rotation::new(3.0, 7.0, -4.0)] {
        let fwd = RotationWarp::new(&k, rot, 640, 192).unwrap();
        let back = RotationWarp::from_rotation_matrix(&k, fwd.rotation.transpose(), 640, 192).unwrap();
        assert!((back.homography * fwd.homography - Matrix3::identity()).abs().max() < 1e-12);
        for &(u, v) in &[(0.0, 0.0), (1241.0, 374.0), (600.3, 170.7), (100.0, 300.0)] {
            let (a, b) = fwd.warp_point(u, v).unwrap();
            let (u2, v2) = back.warp_point(a, b).unwrap();
            assert!((u2 - u).abs() < 1e-9 && (v2 - v).abs() < 1e-9);
            let (u3, v3) = fwd.unwarp_point(a, b).unwrap();
            assert!((u3 - u).abs() < 1e-9 && (v3 - v).abs() < 1e-9);
            let (o, p) = fwd.to_output(a, b);
            let (a2, b2) = fwd.from_output(o, p);
            assert!((a2 - a).abs() < 1e-9 && (b2 - b).abs() < 1e-9);
            let (n, m) = fwd.native_from_output(o, p).unwrap();
            assert!((n - u).abs() < 1e-9 && (m - v).abs() < 1e-9);
        }
    }
}

#[test]
fn warped_pixel_is_the_rotated_camera_view() {
    let k = kitti();
    let rot = Rotation::new(-4.0, 11.0, 2.5);
    let w = RotationWarp::new(&k, rot, 640, 192).unwrap();
    let r = rot.matrix();
    for x in [Vector3::new(2.0, 1.0, 15.0), Vector3::new(-8.0, 1.6, 20.0), Vector3::new(0.5, -2.0, 40.0)] {
        let (u, v) = k.project(&x);
        let x_rot = r.transpose() * x; // X_rot = R⁻¹·X_orig
        let (eu, ev) = k.project(&x_rot);
        let (wu, wv) = w.warp_point(u, v).unwrap();
        assert!((wu - eu).abs() < 1e-9 && (wv - ev).abs() < 1e-9);
        // And in the output image, with the output intrinsics (and flipped ones for a flip).
        let (ou, ov) = w.output_from_native(u, v).unwrap();
        let (pu, pv) = w.k_out.project(&x_rot);
        assert!((ou - pu).abs() < 1e-9 && (ov - pv).abs() < 1e-9);
        let (fu, fv) = w.flipped_k_out().project(&Vector3::new(-x_rot.x, x_rot.y, x_rot.z));
        assert!((fu - (640.0 - ou)).abs() < 1e-9 && (fv - ov).abs() < 1e-9);
    }
    // Positive pitch (camera looks up) moves content down.
    let up = warp(5.0, 0.0, 0.0);
    assert!(up.warp_point(k.cx, k.cy).unwrap().1 > k.cy + 50.0);
}

#[test]
fn points_behind_the_rotated_camera_have_no_image() {
    let k = kitti();
    let w = RotationWarp::from_rotation_matrix(&k, Rotation::new(0.0, 89.0, 0.0).matrix(), 640, 192);
    assert!(w.is_err());
    let ok = warp(0.0, 15.0, 0.0);
    // A pixel whose ray makes more than 90° with the rotated optical axis.
    let far_left = -(k.fx * (76f64).to_radians().tan()) + k.cx;
    assert!(ok.warp_point(far_left, k.cy).is_none());
    assert!(ok.warp_point(f64::NAN, 0.0).is_none());
}

// ---------------------------------------------------------------- GT depth warp

/// Exact depth of the plane `n·X = dist` seen through every pixel of `k` (0 where not in front).
fn plane_depth(k: &Intrinsics, n: Vector3<f64>, dist: f64) -> DepthMap {
    let mut m = DepthMap::zeros(k.width, k.height);
    for v in 0..k.height {
        for u in 0..k.width {
            let den = n.dot(&k.ray(u as f64, v as f64));
            if den > 1e-9 {
                m.set(u, v, (dist / den) as f32);
            }
        }
    }
    m
}

#[test]
fn sparse_depth_points_land_at_the_projected_pixels() {
    let k = kitti();
    let rot = Rotation::new(3.0, -6.0, 2.0);
    let w = RotationWarp::new(&k, rot, 640, 192).unwrap();
    let r_inv = rot.matrix().transpose();
    let mut gt = DepthMap::zeros(1242, 375);
    let pts = [(300usize, 200usize, 12.5f32), (900, 250, 30.0), (620, 170, 55.0), (1000, 300, 7.25)];
    for &(u, v, d) in &pts {
        gt.set(u, v, d);
    }
    let out = w.warp_depth_uncropped(&gt).unwrap();
    assert_eq!(out.count_valid(), pts.len());
    for &(u, v, d) in &pts {
        let x_rot = r_inv * (k.ray(u as f64, v as f64) * d as f64);
        let (eu, ev) = k.project(&x_rot);
        let (iu, iv) = (eu.round_ties_even() as usize, ev.round_ties_even() as usize);
        assert!((out.get(iu, iv) as f64 - x_rot.z).abs() < 1e-5, "({u}, {v}) -> ({eu}, {ev})");
    }
    // The cropped map is the same map, shifted by the crop.
    let cropped = w.warp_depth(&gt).unwrap();
    assert_eq!((cropped.width, cropped.height), (w.crop_width, w.crop_height));
    for v in 0..w.crop_height {
        for u in 0..w.crop_width {
            assert_eq!(cropped.get(u, v), out.get(u + w.crop_x, v + w.crop_y));
        }
    }
}

#[test]
fn depth_warp_drops_points_outside_and_zeros() {
    let w = warp(0.0, 10.0, 0.0);
    let mut gt = DepthMap::zeros(1242, 375);
    // Near the right edge: yaw right moves content left, stays. Near the left edge: leaves the image.
    gt.set(2, 200, 10.0);
    gt.set(1200, 200, 10.0);
    gt.set(600, 100, -3.0);
    gt.set(601, 100, f32::NAN);
    let out = w.warp_depth_uncropped(&gt).unwrap();
    assert_eq!(out.count_valid(), 1);
    assert!(w.warp_point(2.0, 200.0).unwrap().0 < 0.0);
    // Zero rotation leaves GT pixels where they are (then crops one row top and bottom).
    let id = warp(0.0, 0.0, 0.0);
    let mut gt = DepthMap::zeros(1242, 375);
    gt.set(5, 5, 4.0);
    gt.set(700, 300, 9.0);
    let c = id.warp_depth(&gt).unwrap();
    assert_eq!((c.width, c.height), (1242, 373));
    assert!((c.get(5, 4) - 4.0).abs() < 1e-5 && (c.get(700, 299) - 9.0).abs() < 1e-5);
    assert_eq!(c.count_valid(), 2);
}

#[test]
fn depth_collisions_keep_the_nearest_point() {
    let k = kitti();
    let w = warp(0.0, 15.0, 0.0);
    // Find two neighbouring native pixels that round to the same warped pixel (the homography
    // compresses the image towards the yaw direction).
    let target = |u: usize, v: usize| {
        let (a, b) = w.warp_point(u as f64, v as f64).unwrap();
        (a.round_ties_even() as i64, b.round_ties_even() as i64, a, b)
    };
    let v = 200;
    let u = (700..1200)
        .find(|&u| {
            let (a, b, x, y) = target(u, v);
            let (c, d, _, _) = target(u + 1, v);
            (a, b) == (c, d) && x >= 0.0 && y >= 0.0 && x < 1241.0 && y < 374.0
        })
        .expect("a collision");
    for (near, far) in [(6.0f32, 20.0f32), (20.0, 6.0)] {
        let mut gt = DepthMap::zeros(1242, 375);
        gt.set(u, v, near);
        gt.set(u + 1, v, far);
        let out = w.warp_depth_uncropped(&gt).unwrap();
        assert_eq!(out.count_valid(), 1);
        let z = |uu: usize, d: f32| (w.rotation.transpose() * (k.ray(uu as f64, v as f64) * d as f64)).z as f32;
        let expected = z(u, near).min(z(u + 1, far));
        let (a, b, _, _) = target(u, v);
        assert_eq!(out.get(a as usize, b as usize), expected);
    }
}

#[test]
fn dense_plane_depth_is_exact_in_the_rotated_camera_and_round_trips() {
    let k = kitti();
    let n = Vector3::new(0.2, 0.1, 1.0).normalize();
    let gt = plane_depth(&k, n, 10.0);
    for rot in [Rotation::new(5.0, 0.0, 0.0), Rotation::new(0.0, 15.0, 0.0), Rotation::new(3.0, -7.0, 4.0)] {
        let fwd = RotationWarp::new(&k, rot, 640, 192).unwrap();
        let back = RotationWarp::from_rotation_matrix(&k, fwd.rotation.transpose(), 640, 192).unwrap();
        let warped = fwd.warp_depth_uncropped(&gt).unwrap();

        // The warped map is the plane seen by the rotated camera, up to the ≤ 0.5 px rounding of
        // where each point is stored.
        let seen = plane_depth(&k, fwd.rotation.transpose() * n, 10.0);
        let mut worst = 0f64;
        for (a, b) in warped.data_m.iter().zip(&seen.data_m) {
            if *a > 0.0 {
                worst = worst.max((*a as f64 / *b as f64 - 1.0).abs());
            }
        }
        assert!(worst < 1e-3, "{rot:?}: rel err {worst}");
        // Inside the crop, the warp is nearly dense (holes only where the homography magnifies).
        let c = fwd.warp_depth(&gt).unwrap();
        let fill = c.count_valid() as f64 / (c.width * c.height) as f64;
        assert!(fill > 0.9, "{rot:?}: fill {fill}");

        // R then R⁻¹ gives the original depths back wherever both are defined.
        let round = back.warp_depth_uncropped(&warped).unwrap();
        let (mut n_ok, mut n_in, mut worst) = (0usize, 0usize, 0f64);
        for v in 0..375 {
            for u in 0..1242 {
                let (a, b) = fwd.warp_point(u as f64, v as f64).unwrap();
                if !(a > 1.0 && b > 1.0 && a < 1240.0 && b < 373.0 && u > 0 && v > 0 && u < 1241 && v < 374) {
                    continue;
                }
                n_in += 1;
                let d = round.get(u, v);
                if d > 0.0 {
                    n_ok += 1;
                    worst = worst.max((d as f64 / gt.get(u, v) as f64 - 1.0).abs());
                }
            }
        }
        assert!(worst < 1.5e-3, "{rot:?}: round-trip rel err {worst}");
        assert!(n_ok as f64 > 0.8 * n_in as f64, "{rot:?}: {n_ok} / {n_in} filled");
    }
}

#[test]
fn depth_and_image_size_mismatches_are_errors() {
    let w = warp(5.0, 0.0, 0.0);
    assert!(matches!(w.warp_depth(&DepthMap::zeros(1241, 376)), Err(RotationError::SizeMismatch { .. })));
    assert!(matches!(w.warp_depth_uncropped(&DepthMap::zeros(10, 10)), Err(RotationError::SizeMismatch { .. })));
    assert!(matches!(w.warp_image_rgb(&[0; 30], 10, 1), Err(RotationError::SizeMismatch { .. })));
    assert!(matches!(w.warp_image_rgb(&[0; 100], 1242, 375), Err(RotationError::BufferLength { .. })));
    let broken = DepthMap { width: 1242, height: 375, data_m: vec![1.0; 10] };
    assert!(matches!(w.warp_depth(&broken), Err(RotationError::BufferLength { .. })));
}

// ---------------------------------------------------------------- RGB warp

fn checker(w: usize, h: usize, cell: usize) -> Vec<u8> {
    let mut img = vec![0u8; w * h * 3];
    for v in 0..h {
        for u in 0..w {
            let on = ((u / cell) + (v / cell)) & 1 == 0;
            let o = (v * w + u) * 3;
            img[o..o + 3].copy_from_slice(&if on { [255, 200, 30] } else { [10, 40, 90] });
        }
    }
    img
}

#[test]
fn zero_rotation_at_crop_size_is_the_crop() {
    let k = kitti();
    let img: Vec<u8> = (0..1242 * 375 * 3usize).map(|i| ((i * 7919) % 251) as u8).collect();
    let w = RotationWarp::new(&k, Rotation::default(), 1242, 373).unwrap();
    assert_eq!((w.crop_x, w.crop_y, w.crop_width, w.crop_height), (0, 1, 1242, 373));
    let out = w.warp_image_rgb(&img, 1242, 375).unwrap();
    assert_eq!(out.len(), 1242 * 373 * 3);
    assert!(out == img[1242 * 3..1242 * 374 * 3], "the warp must be the crop, rows 1..374");
}

#[test]
fn checker_rotated_and_back_matches_away_from_edges() {
    let k = kitti();
    let cell = 24;
    let img = checker(1242, 375, cell);
    for rot in [Rotation::new(5.0, 0.0, 0.0), Rotation::new(0.0, 0.0, -5.0), Rotation::new(2.0, 10.0, 3.0)] {
        let probe = RotationWarp::new(&k, rot, 640, 192).unwrap();
        // Rotate, keeping the crop at full resolution (output = crop size).
        // (The crop may differ by a column pair from `probe`'s: the floor of the aspect step
        // sits on an exact integer here. Any crop does for this test.)
        let w1 = RotationWarp::new(&k, rot, probe.crop_width, probe.crop_height).unwrap();
        let img1 = w1.warp_image_rgb(&img, 1242, 375).unwrap();
        // Rotate back, from the rotated image's own intrinsics, to an output of the same size.
        let k1 = w1.k_out;
        let w2 = RotationWarp::from_rotation_matrix(&k1, w1.rotation.transpose(), k1.width, k1.height).unwrap();
        let img2 = w2.warp_image_rgb(&img1, k1.width, k1.height).unwrap();
        // img2 shows the original orientation with intrinsics k2: native pixel = K0·k2⁻¹·p.
        let k2 = w2.k_out;
        let (mut n, mut bad) = (0usize, 0usize);
        for v in 0..k2.height {
            for u in 0..k2.width {
                let x = (u as f64 - k2.cx) / k2.fx * k.fx + k.cx;
                let y = (v as f64 - k2.cy) / k2.fy * k.fy + k.cy;
                let (mx, my) = (x.rem_euclid(cell as f64), y.rem_euclid(cell as f64));
                let interior = mx > 3.0 && mx < cell as f64 - 3.0 && my > 3.0 && my < cell as f64 - 3.0;
                let inside = u >= 3 && v >= 3 && u + 3 < k2.width && v + 3 < k2.height;
                if !(interior && inside) {
                    continue;
                }
                n += 1;
                let (xi, yi) = (x.round() as usize, y.round() as usize);
                let a = &img2[(v * k2.width + u) * 3..][..3];
                let b = &img[(yi * 1242 + xi) * 3..][..3];
                if a.iter().zip(b).any(|(p, q)| p.abs_diff(*q) > 2) {
                    bad += 1;
                }
            }
        }
        assert!(n > 10_000, "{rot:?}: only {n} pixels compared");
        assert_eq!(bad, 0, "{rot:?}: {bad} of {n} interior pixels differ");
    }
}

#[test]
fn image_warp_agrees_with_the_output_intrinsics() {
    // A Gaussian blob at the projection of a 3-D point must appear, in the 640x192 output, at the
    // projection of the rotated point with k_out.
    let k = kitti();
    let x = Vector3::new(1.0, 0.8, 18.0);
    let (u0, v0) = k.project(&x);
    let sigma = 4.0;
    let mut img = vec![0u8; 1242 * 375 * 3];
    for v in 0..375 {
        for u in 0..1242 {
            let r2 = (u as f64 - u0).powi(2) + (v as f64 - v0).powi(2);
            let g = (255.0 * (-r2 / (2.0 * sigma * sigma)).exp()).round() as u8;
            img[(v * 1242 + u) * 3..][..3].copy_from_slice(&[g, g, g]);
        }
    }
    for rot in [Rotation::new(-5.0, 0.0, 0.0), Rotation::new(0.0, 15.0, 0.0), Rotation::new(3.0, -7.0, 4.0)] {
        let w = RotationWarp::new(&k, rot, 640, 192).unwrap();
        let out = w.warp_image_rgb(&img, 1242, 375).unwrap();
        let (eu, ev) = w.k_out.project(&(w.rotation.transpose() * x));
        assert!(eu > 30.0 && eu < 610.0 && ev > 30.0 && ev < 162.0, "blob too close to the border");
        let (mut s, mut su, mut sv) = (0.0, 0.0, 0.0);
        for v in 0..192 {
            for u in 0..640 {
                let g = out[(v * 640 + u) * 3] as f64;
                s += g;
                su += g * u as f64;
                sv += g * v as f64;
            }
        }
        let (cu, cv) = (su / s, sv / s);
        assert!((cu - eu).abs() < 0.05 && (cv - ev).abs() < 0.05, "{rot:?}: centroid ({cu}, {cv}) vs ({eu}, {ev})");
    }
}

#[test]
fn outside_the_native_image_is_black() {
    // A small camera rolled by 8°: the crop removes every black border pixel.
    let k = Intrinsics::new(100.0, 100.0, 50.0, 30.0, 101, 61).unwrap();
    let w = RotationWarp::new(&k, Rotation::new(0.0, 0.0, 8.0), 100, 60).unwrap();
    let img = vec![200u8; 101 * 61 * 3];
    let out = w.warp_image_rgb(&img, 101, 61).unwrap();
    // The crop removed the black borders: everything is the native colour.
    assert!(out.iter().all(|&c| c == 200));
    // With the crop undone by hand, the rolled image's corner lies outside the native image
    // and is black.
    let mut w2 = w.clone();
    w2.crop_x = 0;
    w2.crop_y = 0;
    w2.crop_width = 101;
    w2.crop_height = 61;
    let out = w2.warp_image_rgb(&img, 101, 61).unwrap();
    assert_eq!(&out[..3], &[0, 0, 0], "a rolled image's corner is black before the crop");
}

// ---------------------------------------------------------------- training rotations

#[test]
fn sampler_branches() {
    let s = RotationSampler::paper();
    assert_eq!(s, RotationSampler::default());
    assert_eq!((s.pitch_deg, s.yaw_deg, s.roll_deg, s.yaw_as_released), (5.0, 15.0, 5.0, false));
    // Pitch branch, u_axis < 1/3.
    assert_eq!(s.sample(0.1, 0.75), Rotation::new(2.5, 0.0, 0.0));
    assert_eq!(s.sample(0.0, 0.0), Rotation::new(-5.0, 0.0, 0.0));
    // Yaw branch, 1/3 ≤ u_axis < 2/3.
    assert_eq!(s.sample(0.5, 0.25), Rotation::new(0.0, -7.5, 0.0));
    assert_eq!(s.sample(1.0 / 3.0, 1.0), Rotation::new(0.0, 15.0, 0.0));
    // Roll branch, u_axis ≥ 2/3.
    assert_eq!(s.sample(2.0 / 3.0, 0.5), Rotation::new(0.0, 0.0, 0.0));
    assert_eq!(s.sample(0.9, 0.9), Rotation::new(0.0, 0.0, 5.0 * (0.9 * 2.0 - 1.0)));
    // Released code: the yaw branch gives no rotation; the others are unchanged.
    let r = RotationSampler { yaw_as_released: true, ..s };
    assert!(r.sample(0.5, 0.9).is_identity());
    assert!(r.sample(0.4, 0.0).is_identity());
    assert_eq!(r.sample(0.1, 0.75), s.sample(0.1, 0.75));
    assert_eq!(r.sample(0.9, 0.1), s.sample(0.9, 0.1));
    // Out-of-range and NaN uniforms are clamped / neutral, never panic.
    assert_eq!(s.sample(-3.0, 7.0), Rotation::new(5.0, 0.0, 0.0));
    assert_eq!(s.sample(f64::NAN, f64::NAN), Rotation::new(0.0, 0.0, 0.0));
}

#[test]
fn sampler_picks_one_axis_a_third_of_the_time() {
    let s = RotationSampler::paper();
    let mut counts = [0usize; 3];
    let n = 3000;
    for i in 0..n {
        let u_axis = (i as f64 + 0.5) / n as f64;
        let u_amp = ((i * 7919) % n) as f64 / n as f64;
        let r = s.sample(u_axis, u_amp);
        let nonzero = [r.pitch_deg, r.yaw_deg, r.roll_deg].map(|a| a != 0.0);
        assert!(nonzero.iter().filter(|&&b| b).count() <= 1);
        assert!(r.pitch_deg.abs() <= 5.0 && r.yaw_deg.abs() <= 15.0 && r.roll_deg.abs() <= 5.0);
        let axis = if u_axis < 1.0 / 3.0 {
            0
        } else if u_axis < 2.0 / 3.0 {
            1
        } else {
            2
        };
        counts[axis] += 1;
        // Each sampled rotation is a valid warp for KITTI 640x192 without upscaling.
        if i % 100 == 0 {
            let w = RotationWarp::new(&kitti(), r, 640, 192).unwrap();
            assert!(!w.upscales(), "{r:?}");
        }
    }
    assert_eq!(counts, [1000, 1000, 1000]);
}
