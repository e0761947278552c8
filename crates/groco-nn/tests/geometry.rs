//! Geometry and view synthesis (groco_nn::geometry, groco_nn::warp): shapes, closed forms,
//! analytic renderings, finite-difference gradients in f64, and parity with the PyTorch reference
//! (`tools/ref/losses_ref.py`, fixture `tests/fixtures/loss_warp.safetensors`).

use groco_core::Intrinsics;
use groco_nn::geometry::{
    axis_angle_to_matrix, backproject, intrinsics_at_scale, intrinsics_tensor, inv_intrinsics_tensor,
    matrix_to_axis_angle, pixel_grid, pixels_to_grid, project, transformation_from_parameters, translation_matrix,
    PoseParameters,
};
use groco_nn::warp::{sample_border, warp_image, warp_image_with_coords};
use tch::{Device, Kind, Tensor};

mod common;
use common::*;

const F64: (Kind, Device) = (Kind::Double, Device::Cpu);

// ------------------------------------------------------------------------------------------ helpers

/// Small deterministic LCG for picking coordinates.
struct Lcg(u64);
impl Lcg {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next_f64() * n as f64) as usize % n
    }
}

fn kitti_like(width: usize, height: usize) -> Intrinsics {
    let (w, h) = (width as f64, height as f64);
    Intrinsics::new(0.58 * w, 1.92 * h, 0.5 * w, 0.5 * h, width, height).unwrap()
}

fn identity4(b: i64) -> Tensor {
    Tensor::eye(4, F64).unsqueeze(0).repeat([b, 1, 1])
}

// ------------------------------------------------------------------------------------------ geometry

#[test]
fn pixel_grid_is_homogeneous_row_major_integer_centres() {
    let g = pixel_grid(3, 4, F64);
    assert_eq!(g.size(), vec![3, 12]);
    for v in 0..3 {
        for u in 0..4 {
            let i = v * 4 + u;
            assert_eq!(g.double_value(&[0, i]), u as f64);
            assert_eq!(g.double_value(&[1, i]), v as f64);
            assert_eq!(g.double_value(&[2, i]), 1.0);
        }
    }
}

#[test]
fn shapes_of_backproject_project_and_grid() {
    let (b, h, w) = (2i64, 5i64, 7i64);
    let k = intrinsics_tensor(&[kitti_like(7, 5), kitti_like(7, 5)], F64).unwrap();
    let inv_k = inv_intrinsics_tensor(&[kitti_like(7, 5), kitti_like(7, 5)], F64).unwrap();
    let depth = Tensor::ones([b, 1, h, w], F64) * 3.0;
    let pts = backproject(&depth, &inv_k).unwrap();
    assert_eq!(pts.size(), vec![b, 3, h * w]);
    let uv = project(&pts, &k, &identity4(b), h, w).unwrap();
    assert_eq!(uv.size(), vec![b, h, w, 2]);
    assert_eq!(pixels_to_grid(&uv, h, w).unwrap().size(), vec![b, h, w, 2]);
    let m = transformation_from_parameters(&Tensor::zeros([b, 3], F64), &Tensor::zeros([b, 3], F64), false).unwrap();
    assert_eq!(m.size(), vec![b, 4, 4]);
    // Works in f32 too and keeps the kind.
    let uv32 = project(&pts.to_kind(Kind::Float), &k.to_kind(Kind::Float), &identity4(b).to_kind(Kind::Float), h, w);
    assert_eq!(uv32.unwrap().kind(), Kind::Float);
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let inv_k = Tensor::eye(3, F64).unsqueeze(0);
    assert!(backproject(&Tensor::ones([1, 2, 4, 4], F64), &inv_k).is_err());
    assert!(backproject(&Tensor::ones([2, 1, 4, 4], F64), &inv_k).is_err()); // batch mismatch
    assert!(backproject(&Tensor::ones([1, 1, 4, 4], (Kind::Int64, Device::Cpu)), &inv_k).is_err());
    let pts = Tensor::ones([1, 3, 16], F64);
    assert!(project(&pts, &inv_k, &identity4(1), 4, 5).is_err()); // N != H·W
    assert!(project(&pts, &inv_k, &Tensor::eye(3, F64).unsqueeze(0), 4, 4).is_err());
    assert!(pixels_to_grid(&Tensor::zeros([1, 4, 4, 2], F64), 1, 4).is_err());
    assert!(axis_angle_to_matrix(&Tensor::zeros([2, 4], F64)).is_err());
    assert!(transformation_from_parameters(&Tensor::zeros([2, 3], F64), &Tensor::zeros([1, 3], F64), true).is_err());
    assert!(intrinsics_tensor(&[], F64).is_err());
    assert!(sample_border(&Tensor::zeros([1, 3, 4, 4], F64), &Tensor::zeros([2, 4, 4, 2], F64)).is_err());
    let d = Tensor::ones([1, 1, 4, 4], F64);
    assert!(warp_image(&Tensor::zeros([1, 3, 4, 5], F64), &d, &inv_k, &inv_k, &identity4(1)).is_err());
}

#[test]
fn identity_motion_maps_pixels_to_themselves_and_round_trips() {
    let (b, h, w) = (2i64, 6i64, 9i64);
    let intr = [kitti_like(9, 6), Intrinsics::new(7.0, 8.0, 4.2, 2.9, 9, 6).unwrap()];
    let k = intrinsics_tensor(&intr, F64).unwrap();
    let inv_k = inv_intrinsics_tensor(&intr, F64).unwrap();
    tch::manual_seed(1);
    let depth = Tensor::rand([b, 1, h, w], F64) * 30.0 + 1.0;
    let uv = project(&backproject(&depth, &inv_k).unwrap(), &k, &identity4(b), h, w).unwrap();
    let grid = pixel_grid(h, w, F64).narrow(0, 0, 2).transpose(0, 1).reshape([1, h, w, 2]).expand([b, h, w, 2], false);
    // project∘backproject = id up to the 1e-7 in the divide: rel error ≤ 1e-7/D.
    let err = assert_close("project∘backproject", &uv, &grid, 1e-6, 1e-12);
    assert!(err > 0.0 && err < 1e-5, "{err}");
}

#[test]
fn x_translation_of_1m_at_10m_shifts_u_by_fx_over_10() {
    let (h, w) = (8i64, 12i64);
    let intr = Intrinsics::new(37.0, 41.0, 6.3, 3.7, 12, 8).unwrap();
    let k = intrinsics_tensor(&[intr], F64).unwrap();
    let inv_k = inv_intrinsics_tensor(&[intr], F64).unwrap();
    let depth = Tensor::full([1, 1, h, w], 10.0, F64);
    let m = translation_matrix(&Tensor::from_slice(&[1.0f64, 0.0, 0.0]).view([1, 3])).unwrap();
    let uv = project(&backproject(&depth, &inv_k).unwrap(), &k, &m, h, w).unwrap();
    for v in 0..h {
        for u in 0..w {
            let (up, vp) = (uv.double_value(&[0, v, u, 0]), uv.double_value(&[0, v, u, 1]));
            let (ue, ve) = (u as f64 + 3.7, v as f64);
            // Exact except for the 1e-7 in p₂ + 1e-7 (relative 1e-8 here).
            assert!((up - ue).abs() <= 2e-8 * ue.abs() + 1e-12, "u' {up} vs {ue}");
            assert!((vp - ve).abs() <= 2e-8 * ve.abs() + 1e-12, "v' {vp} vs {ve}");
        }
    }
}

#[test]
fn axis_angle_to_matrix_is_a_rotation_matching_the_closed_form() {
    let theta = 30f64.to_radians();
    let r = axis_angle_to_matrix(&Tensor::from_slice(&[0.0, 0.0, theta]).view([1, 3])).unwrap();
    let (c, s) = (theta.cos(), theta.sin());
    let expected = Tensor::from_slice(&[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]).view([1, 3, 3]);
    assert_close("Rz(30°)", &r, &expected, 0.0, 1e-6);

    tch::manual_seed(2);
    let v = Tensor::randn([16, 3], F64) * 0.8;
    let r = axis_angle_to_matrix(&v).unwrap();
    let rrt = r.matmul(&r.transpose(1, 2));
    assert_close("R·Rᵀ = I", &rrt, &Tensor::eye(3, F64).expand([16, 3, 3], false), 0.0, 1e-6);
    let det = Tensor::linalg_det(&r);
    assert_close("det R = 1", &det, &Tensor::ones([16], F64), 0.0, 1e-6);
    // Rotating the axis leaves it fixed; zero vector gives I.
    let axis_rotated = r.matmul(&v.unsqueeze(2)).squeeze_dim(2);
    assert_close("R·v = v", &axis_rotated, &v, 0.0, 1e-6);
    let r0 = axis_angle_to_matrix(&Tensor::zeros([1, 3], F64)).unwrap();
    assert_close("R(0) = I", &r0, &Tensor::eye(3, F64).unsqueeze(0), 0.0, 0.0);
}

#[test]
fn matrix_to_axis_angle_inverts_axis_angle_to_matrix() {
    tch::manual_seed(3);
    let dir = Tensor::randn([12, 3], F64);
    let dir = &dir / dir.norm_scalaropt_dim(2, [1], true);
    let angles = Tensor::linspace(1e-4, 2.8, 12, F64).unsqueeze(1);
    let v = Tensor::cat(&[dir * angles, Tensor::zeros([1, 3], F64)], 0);
    let back = matrix_to_axis_angle(&axis_angle_to_matrix(&v).unwrap()).unwrap();
    assert_close("axis-angle round trip", &back, &v, 0.0, 1e-6);
}

#[test]
fn inverted_transformation_is_the_matrix_inverse() {
    tch::manual_seed(4);
    let aa = Tensor::randn([4, 3], F64) * 0.3;
    let t = Tensor::randn([4, 3], F64);
    let m = transformation_from_parameters(&aa, &t, false).unwrap();
    let mi = transformation_from_parameters(&aa, &t, true).unwrap();
    assert_close("M_inv·M = I", &mi.matmul(&m), &identity4(4), 0.0, 1e-6);
    assert_close("M_inv = inv(M)", &mi, &Tensor::linalg_inv(&m), 0.0, 1e-6);
    // M = T·R: the translation column is t and the rotation block is R.
    assert_close("M[:3,3] = t", &m.narrow(1, 0, 3).select(2, 3), &t, 0.0, 1e-15);
    let r = axis_angle_to_matrix(&aa).unwrap();
    assert_close("M[:3,:3] = R", &m.narrow(1, 0, 3).narrow(2, 0, 3), &r, 0.0, 1e-15);
    // PoseParameters picks invert for f < 0.
    let pose = PoseParameters { axisangle: aa.shallow_clone(), translation: t.shallow_clone() };
    assert_close("pose f=+1", &pose.cam_from_cam(1).unwrap(), &m, 0.0, 0.0);
    assert_close("pose f=-1", &pose.cam_from_cam(-1).unwrap(), &mi, 0.0, 0.0);
}

#[test]
fn intrinsics_tensors_match_intrinsics_and_scale_per_level() {
    let a = Intrinsics::new(371.2, 368.6, 320.0, 96.0, 640, 192).unwrap();
    let b = a.flipped_horizontally();
    let k = intrinsics_tensor(&[a, b], F64).unwrap();
    let inv_k = inv_intrinsics_tensor(&[a, b], F64).unwrap();
    assert_eq!(k.size(), vec![2, 3, 3]);
    assert_eq!(k.double_value(&[0, 0, 0]), 371.2);
    assert_eq!(k.double_value(&[0, 1, 1]), 368.6);
    assert_eq!(k.double_value(&[1, 0, 2]), 320.0);
    assert_eq!(k.double_value(&[0, 1, 2]), 96.0);
    assert_eq!(k.double_value(&[0, 2, 2]), 1.0);
    assert_eq!(k.double_value(&[0, 0, 1]), 0.0);
    assert_close("K⁻¹·K = I", &inv_k.matmul(&k), &Tensor::eye(3, F64).expand([2, 3, 3], false), 0.0, 1e-12);
    let s2 = intrinsics_at_scale(&[a], 2);
    assert_eq!((s2[0].width, s2[0].height), (160, 48));
    assert!((s2[0].fx - 371.2 / 4.0).abs() < 1e-12 && (s2[0].cy - 24.0).abs() < 1e-12);
    assert_eq!(intrinsics_tensor(&[a], (Kind::Float, Device::Cpu)).unwrap().kind(), Kind::Float);
}

// ------------------------------------------------------------------------------------------ warp

#[test]
fn sampling_at_integer_coordinates_returns_the_pixels() {
    tch::manual_seed(5);
    let (h, w) = (5i64, 7i64);
    let img = Tensor::rand([2, 3, h, w], F64);
    // Sample every pixel at a permuted location: out[.., i, j] = img[.., v(i,j), u(i,j)].
    let mut lcg = Lcg(11);
    let mut coords = Vec::new();
    let mut expect = Vec::new();
    let data = to_vec(&img);
    for b in 0..2 {
        for _ in 0..(h * w) {
            let (u, v) = (lcg.below(w as usize), lcg.below(h as usize));
            coords.extend([u as f64, v as f64]);
            expect.push((b, u, v));
        }
    }
    let uv = Tensor::from_slice(&coords).view([2, h, w, 2]);
    let out = to_vec(&sample_border(&img, &uv).unwrap());
    for (n, &(b, u, v)) in expect.iter().enumerate() {
        let (i, j) = ((n as i64 % (h * w)) / w, n as i64 % w);
        for c in 0..3 {
            let got = out[(((b * 3 + c) * h + i) * w + j) as usize];
            let want = data[(((b * 3 + c) * h + v as i64) * w + u as i64) as usize];
            assert!((got - want).abs() < 1e-12, "pixel ({u},{v}) c{c}: {got} vs {want}");
        }
    }
}

#[test]
fn sampling_at_half_pixels_averages_and_outside_takes_the_border() {
    tch::manual_seed(6);
    let img = Tensor::rand([1, 2, 4, 5], F64);
    let px = |c: i64, v: i64, u: i64| img.double_value(&[0, c, v, u]);
    // (u, v) list → sampled values.
    let pts = [(1.5, 2.0), (3.0, 0.5), (2.5, 1.5), (-3.0, 2.0), (9.0, 1.0), (2.0, -2.0), (-1.0, 7.5)];
    let flat: Vec<f64> = pts.iter().flat_map(|&(u, v)| [u, v]).collect();
    let uv = Tensor::from_slice(&flat).view([1, 1, pts.len() as i64, 2]);
    let out = sample_border(&img, &uv).unwrap();
    for c in 0..2 {
        let got = |i: i64| out.double_value(&[0, c, 0, i]);
        assert!((got(0) - (px(c, 2, 1) + px(c, 2, 2)) / 2.0).abs() < 1e-12);
        assert!((got(1) - (px(c, 0, 3) + px(c, 1, 3)) / 2.0).abs() < 1e-12);
        let quad = (px(c, 1, 2) + px(c, 1, 3) + px(c, 2, 2) + px(c, 2, 3)) / 4.0;
        assert!((got(2) - quad).abs() < 1e-12);
        assert!((got(3) - px(c, 2, 0)).abs() < 1e-12, "left border");
        assert!((got(4) - px(c, 1, 4)).abs() < 1e-12, "right border");
        assert!((got(5) - px(c, 0, 2)).abs() < 1e-12, "top border");
        assert!((got(6) - px(c, 3, 0)).abs() < 1e-12, "bottom-left corner");
    }
}

/// Texture painted on the plane Z = PLANE_Z_M of frame 0, smooth on the pixel scale.
fn texture(x: f64, y: f64) -> f64 {
    0.5 + 0.2 * (1.3 * x + 0.4).sin() + 0.2 * (0.9 * y).cos() + 0.1 * (0.7 * (x + y)).sin()
}
const PLANE_Z_M: f64 = 10.0;

/// Renders the textured fronto-parallel plane (Z = 10 m in frame 0) as seen by a camera whose
/// points map from frame 0 by `m` (row-major 4×4): X_f = R·X_0 + t.
fn render_plane(intr: &Intrinsics, m: &[f64]) -> Tensor {
    let (w, h) = (intr.width, intr.height);
    let r = |i: usize, j: usize| m[i * 4 + j];
    let t = [m[3], m[7], m[11]];
    let mut img = vec![0.0; w * h];
    for v in 0..h {
        for u in 0..w {
            let ray = [(u as f64 - intr.cx) / intr.fx, (v as f64 - intr.cy) / intr.fy, 1.0];
            // X_0 = Rᵀ(s·ray − t); pick s with X_0.z = Z.
            let rt = |vec: [f64; 3], j: usize| r(0, j) * vec[0] + r(1, j) * vec[1] + r(2, j) * vec[2];
            let s = (PLANE_Z_M + rt(t, 2)) / rt(ray, 2);
            let p = [s * ray[0] - t[0], s * ray[1] - t[1], s * ray[2] - t[2]];
            img[v * w + u] = texture(rt(p, 0), rt(p, 1));
        }
    }
    Tensor::from_slice(&img).view([1, 1, h as i64, w as i64])
}

#[test]
fn warping_a_textured_plane_with_true_depth_and_pose_reproduces_the_target() {
    let intr = kitti_like(64, 48);
    let (h, w) = (48i64, 64i64);
    let k = intrinsics_tensor(&[intr], F64).unwrap();
    let inv_k = inv_intrinsics_tensor(&[intr], F64).unwrap();
    let aa = Tensor::from_slice(&[0.02, -0.03, 0.01]).view([1, 3]);
    let t_true = Tensor::from_slice(&[0.3, -0.1, 0.5]).view([1, 3]);
    let m_true = transformation_from_parameters(&aa, &t_true, false).unwrap();
    let target = render_plane(&intr, &to_vec(&identity4(1)));
    let source = render_plane(&intr, &to_vec(&m_true));
    let depth = Tensor::full([1, 1, h, w], PLANE_Z_M, F64);
    let err = |m: &Tensor| {
        let warped = warp_image_with_coords(&source, &depth, &inv_k, &k, m).unwrap();
        let uv = &warped.source_uv;
        let (u, v) = (uv.select(3, 0), uv.select(3, 1));
        let inside =
            u.ge(0.0).logical_and(&u.le((w - 1) as f64)).logical_and(&v.ge(0.0)).logical_and(&v.le((h - 1) as f64));
        let inside = inside.unsqueeze(1).to_kind(Kind::Double);
        let n = scalar(&inside.sum(Kind::Double));
        assert!(n > 0.5 * (h * w) as f64, "most pixels must be visible, got {n}");
        scalar(&(((&warped.image - &target).abs() * &inside).sum(Kind::Double))) / n
    };
    let e_true = err(&m_true);
    let e_zero = err(&transformation_from_parameters(&aa, &Tensor::zeros([1, 3], F64), false).unwrap());
    let e_half = err(&transformation_from_parameters(&aa, &(&t_true * 0.5), false).unwrap());
    let e_inv = err(&transformation_from_parameters(&aa, &t_true, true).unwrap());
    println!("plane warp mean |err|: true {e_true:.2e}, t=0 {e_zero:.2e}, t/2 {e_half:.2e}, inverted {e_inv:.2e}");
    assert!(e_true < 2.5e-3, "true pose must reproduce the target (bilinear error only), got {e_true}");
    for e in [e_zero, e_half, e_inv] {
        assert!(e > 10.0 * e_true, "a wrong pose must be much worse: {e} vs {e_true}");
    }
}

#[test]
fn warp_parity_with_pytorch() {
    let fx = fixture("loss_warp.safetensors");
    let g = |n: &str| fx[n].to_kind(Kind::Double);
    let m_fwd = transformation_from_parameters(&g("axisangle"), &g("translation"), false).unwrap();
    let m_inv = transformation_from_parameters(&g("axisangle"), &g("translation"), true).unwrap();
    assert_close("cam_from_cam fwd", &m_fwd, &g("cam_from_cam_fwd"), 0.0, 1e-12);
    assert_close("cam_from_cam inv", &m_inv, &g("cam_from_cam_inv"), 0.0, 1e-12);
    for (m, img, uv) in [(&m_fwd, "warped_fwd", "uv_fwd"), (&m_inv, "warped_inv", "uv_inv")] {
        let out = warp_image_with_coords(&g("source"), &g("depth_m"), &g("inv_k"), &g("k"), m).unwrap();
        let e_uv = assert_close(uv, &out.source_uv, &g(uv), 1e-6, 1e-5);
        let e_img = assert_close(img, &out.image, &g(img), 1e-6, 1e-6);
        // f32 path (training kind) against the same reference.
        let f = |n: &str| fx[n].shallow_clone();
        let out32 =
            warp_image_with_coords(&f("source"), &f("depth_m"), &f("inv_k"), &f("k"), &m.to_kind(Kind::Float)).unwrap();
        assert_eq!(out32.image.kind(), Kind::Float);
        let e32 = assert_close(img, &out32.image, &g(img), 1e-5, 1e-5);
        println!("{img}: f64 max|Δ| image {e_img:.1e} uv {e_uv:.1e}; f32 image {e32:.1e}");
    }
}

#[test]
fn warp_gradients_match_finite_differences() {
    let fx = fixture("loss_warp.safetensors");
    let g = |n: &str| fx[n].to_kind(Kind::Double);
    let (source, depth, inv_k, k) = (g("source"), g("depth_m"), g("inv_k"), g("k"));
    let (aa, t) = (g("axisangle"), g("translation"));
    tch::manual_seed(7);
    let weights = Tensor::randn(source.size(), F64);
    let objective = |img: Tensor| (img * &weights).sum(Kind::Double);
    let mut lcg = Lcg(99);
    for invert in [false, true] {
        let m = transformation_from_parameters(&aa, &t, invert).unwrap();
        // w.r.t. depth, random pixels.
        let idx: Vec<usize> = (0..12).map(|_| lcg.below(depth.numel())).collect();
        let f_depth = |d: &Tensor| objective(warp_image(&source, d, &inv_k, &k, &m).unwrap());
        let gd = grad_check("d warp / d depth", &f_depth, &depth, &idx, 1e-6);
        assert!(gd.iter().filter(|x| x.abs() > 1e-6).count() >= 6, "depth gradients mostly zero: {gd:?}");
        // w.r.t. the pose parameters through transformation_from_parameters.
        let f_aa = |a: &Tensor| {
            objective(
                warp_image(&source, &depth, &inv_k, &k, &transformation_from_parameters(a, &t, invert).unwrap())
                    .unwrap(),
            )
        };
        let f_t = |tt: &Tensor| {
            objective(
                warp_image(&source, &depth, &inv_k, &k, &transformation_from_parameters(&aa, tt, invert).unwrap())
                    .unwrap(),
            )
        };
        let all: Vec<usize> = (0..6).collect();
        let ga = grad_check("d warp / d axisangle", &f_aa, &aa, &all, 1e-7);
        let gt = grad_check("d warp / d translation", &f_t, &t, &all, 1e-7);
        assert!(ga.iter().chain(&gt).all(|x| x.abs() > 1e-6), "pose gradients must be non-zero: {ga:?} {gt:?}");
    }
}
