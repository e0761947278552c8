//! Losses (groco_nn::losses): known values, finite-difference gradients in f64, and parity with
//! the PyTorch reference (`tools/ref/losses_ref.py`, fixtures `tests/fixtures/loss_*.safetensors`).

use groco_nn::losses::{
    depth_from_disp, disp_from_depth, edge_aware_smoothness, identity_noise_like, loss_const, loss_const_relative,
    loss_reg, mean_normalise, min_reprojection, photometric_error, photometric_error_to, smoothness, ssim_loss,
    upsample_to, PhotometricTarget, SSIM_WEIGHT,
};
use tch::{Device, Kind, Tensor};

mod common;
use common::*;

const F64: (Kind, Device) = (Kind::Double, Device::Cpu);

// ------------------------------------------------------------------------------------------ helpers

struct Lcg(u64);
impl Lcg {
    fn below(&mut self, n: usize) -> usize {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 33) as usize) % n
    }
}

fn random_indices(seed: u64, n: usize, count: usize) -> Vec<usize> {
    let mut lcg = Lcg(seed);
    (0..count).map(|_| lcg.below(n)).collect()
}

// ------------------------------------------------------------------------------------------ known values

#[test]
fn ssim_and_photometric_error_known_values() {
    tch::manual_seed(1);
    let x = Tensor::rand([2, 3, 6, 7], F64);
    let s = ssim_loss(&x, &x).unwrap();
    assert_eq!(s.size(), vec![2, 3, 6, 7]);
    assert!(scalar(&s.abs().max()) < 1e-12, "ssim_loss(x, x) = 0");
    // Constant images a, b: σ = 0, ssim = (2ab + C1)/(a² + b² + C1).
    let (a, b) = (0.2, 0.7);
    let ca = Tensor::full([1, 3, 4, 4], a, F64);
    let cb = Tensor::full([1, 3, 4, 4], b, F64);
    let c1 = 1e-4;
    let ssim = (2.0 * a * b + c1) / (a * a + b * b + c1);
    let expected_ssim = (1.0 - ssim) / 2.0;
    let got = ssim_loss(&ca, &cb).unwrap();
    assert!((scalar(&got.max()) - expected_ssim).abs() < 1e-12 && (scalar(&got.min()) - expected_ssim).abs() < 1e-12);
    let pe = photometric_error(&ca, &cb, SSIM_WEIGHT).unwrap();
    assert_eq!(pe.size(), vec![1, 1, 4, 4]);
    let expected_pe = 0.85 * expected_ssim + 0.15 * (b - a);
    assert!((scalar(&pe.mean(Kind::Double)) - expected_pe).abs() < 1e-12);
    // Errors, not panics.
    assert!(ssim_loss(&ca, &Tensor::zeros([1, 3, 4, 5], F64)).is_err());
    assert!(ssim_loss(&Tensor::zeros([1, 1, 1, 4], F64), &Tensor::zeros([1, 1, 1, 4], F64)).is_err());
    assert!(photometric_error(&ca, &Tensor::zeros([3, 4, 4], F64), 0.85).is_err());
}

#[test]
fn min_reprojection_known_values() {
    let map = |v: &[f64]| Tensor::from_slice(v).view([1, 1, 1, 3]);
    let reproj = [map(&[0.5, 0.1, 0.3]), map(&[0.4, 0.2, 0.9])];
    let ident = [map(&[0.2, 0.6, 0.35]), map(&[0.9, 0.6, 0.25])];
    let m = min_reprojection(&reproj, Some(&ident), None).unwrap();
    assert_eq!(to_vec(&m.loss_per_pixel), vec![0.2, 0.1, 0.25]);
    assert_eq!(to_vec(&m.identity_selected.to_kind(Kind::Double)), vec![1.0, 0.0, 1.0]);
    assert_eq!(to_vec(&m.selected_index), vec![0.0, 2.0, 1.0]);
    let m = min_reprojection(&reproj, None, None).unwrap();
    assert_eq!(to_vec(&m.loss_per_pixel), vec![0.4, 0.1, 0.3]);
    assert_eq!(to_vec(&m.identity_selected.to_kind(Kind::Double)), vec![0.0, 0.0, 0.0]);
    // Noise is N(0,1)·1e-5: adding +1 to identity_−1 raises it by exactly 1e-5.
    let noise = Tensor::cat(&[Tensor::ones([1, 1, 1, 3], F64), Tensor::zeros([1, 1, 1, 3], F64)], 1);
    let m = min_reprojection(&reproj, Some(&ident), Some(&noise)).unwrap();
    assert!((to_vec(&m.loss_per_pixel)[0] - (0.2 + 1e-5)).abs() < 1e-15);
    assert_eq!(identity_noise_like(&ident).unwrap().size(), vec![1, 2, 1, 3]);
    // Bad inputs.
    assert!(min_reprojection(&[], None, None).is_err());
    assert!(min_reprojection(&reproj, Some(&ident), Some(&Tensor::zeros([1, 1, 1, 3], F64))).is_err());
    assert!(min_reprojection(&[map(&[1.0, 2.0, 3.0]), Tensor::zeros([1, 1, 1, 4], F64)], None, None).is_err());
}

#[test]
fn ground_losses_known_values() {
    // α' = 0.1 everywhere, τ = 0.25 → (0.15)²/0.0625 = 0.36; α' = 0.6 > τ = 0.5 → 0; batch mean 0.18.
    let att = Tensor::cat(&[Tensor::full([1, 1, 3, 4], 0.1, F64), Tensor::full([1, 1, 3, 4], 0.6, F64)], 0);
    let tau = Tensor::from_slice(&[0.25, 0.5]);
    assert!((scalar(&loss_reg(&att, &tau).unwrap()) - 0.18).abs() < 1e-12);
    assert!(loss_reg(&att, &Tensor::from_slice(&[0.25])).is_err());
    // L_const = mean(α'²·|D̂ − G|): α' = 0.1 / 0.6, |D̂ − G| = 2 → (0.01·2 + 0.36·2)/2 = 0.37.
    let d = Tensor::full([2, 1, 3, 4], 12.0, F64);
    let g = Tensor::full([2, 1, 3, 4], 10.0, F64);
    assert!((scalar(&loss_const(&att, &d, &g).unwrap()) - 0.37).abs() < 1e-12);
    // A constant low-res D̂ upsamples to the same constant.
    let d_low = Tensor::full([2, 1, 2, 2], 12.0, F64);
    assert!((scalar(&loss_const(&att, &d_low, &g).unwrap()) - 0.37).abs() < 1e-12);
    assert!(loss_const(&att, &Tensor::full([1, 1, 2, 2], 12.0, F64), &g).is_err());
    // Relative: |D̂ − G|/G = 0.2 → (0.01·0.2 + 0.36·0.2)/2 = 0.037; no prior (G = 0) costs nothing.
    assert!((scalar(&loss_const_relative(&att, &d, &g, 0.0).unwrap()) - 0.037).abs() < 1e-12);
    let g0 = Tensor::cat(&[Tensor::full([1, 1, 3, 4], 10.0, F64), Tensor::zeros([1, 1, 3, 4], F64)], 0);
    assert!((scalar(&loss_const_relative(&att, &d, &g0, 0.0).unwrap()) - 0.001).abs() < 1e-12);
    // A dead zone of 0.05: only 0.15 of the 0.2 counts; one of 0.25 leaves nothing.
    assert!((scalar(&loss_const_relative(&att, &d, &g, 0.05).unwrap()) - 0.02775).abs() < 1e-12);
    assert_eq!(scalar(&loss_const_relative(&att, &d, &g, 0.25).unwrap()), 0.0);
    assert!(loss_const_relative(&att, &Tensor::full([1, 1, 2, 2], 12.0, F64), &g, 0.0).is_err());
    // Disparity helpers, mean normalisation and upsampling.
    let depth = Tensor::from_slice(&[2.0, 4.0, 0.5, 10.0]).view([1, 1, 2, 2]);
    assert_eq!(to_vec(&disp_from_depth(&depth)), vec![0.5, 0.25, 2.0, 0.1]);
    assert_eq!(to_vec(&depth_from_disp(&disp_from_depth(&depth))), to_vec(&depth));
    let nd = mean_normalise(&depth).unwrap();
    assert!((scalar(&nd.mean(Kind::Double)) - 1.0).abs() < 1e-7);
    let up = upsample_to(&Tensor::from_slice(&[0.0, 1.0]).view([1, 1, 1, 2]), 1, 4).unwrap();
    // align_corners=False: source x = (u + 0.5)/2 − 0.5 → 0, 0.25, 0.75, 1 (clamped at the edges).
    assert_eq!(to_vec(&up), vec![0.0, 0.25, 0.75, 1.0]);
}

#[test]
fn smoothness_known_values() {
    // Flat image (no edges): mean |∂x d| + mean |∂y d| for a ramp d = u (∂x = 1, ∂y = 0).
    let u = Tensor::arange(5, F64).view([1, 1, 1, 5]).expand([1, 1, 4, 5], false);
    let flat = Tensor::zeros([1, 3, 4, 5], F64);
    assert!((scalar(&smoothness(&u, &flat).unwrap()) - 1.0).abs() < 1e-12);
    // An image edge of height 1 in every channel down-weights by exp(−1).
    let edge = Tensor::arange(5, F64).view([1, 1, 1, 5]).expand([1, 3, 4, 5], false);
    assert!((scalar(&smoothness(&u, &edge).unwrap()) - (-1f64).exp()).abs() < 1e-12);
    // edge_aware_smoothness divides the disparity by its mean (2).
    assert!((scalar(&edge_aware_smoothness(&u, &flat).unwrap()) - 0.5).abs() < 1e-7);
    assert!(smoothness(&u, &Tensor::zeros([1, 3, 4, 4], F64)).is_err());
}

// ------------------------------------------------------------------------------------------ parity

#[test]
fn ssim_and_photometric_error_parity_with_pytorch() {
    let fx = fixture("loss_ssim.safetensors");
    let g = |n: &str| fx[n].to_kind(Kind::Double);
    let e1 = assert_close("ssim f64", &ssim_loss(&g("x"), &g("y")).unwrap(), &g("ssim"), 1e-6, 1e-7);
    let e2 = assert_close("pe f64", &photometric_error(&g("x"), &g("y"), 0.85).unwrap(), &g("pe"), 1e-6, 1e-7);
    assert_close("pe w=0.5 f64", &photometric_error(&g("x"), &g("y"), 0.5).unwrap(), &g("pe_w05"), 1e-6, 1e-7);
    let s32 = ssim_loss(&fx["x"], &fx["y"]).unwrap();
    assert_eq!(s32.kind(), Kind::Float);
    let e3 = assert_close("ssim f32", &s32, &g("ssim"), 1e-5, 1e-5);
    let e4 = assert_close("pe f32", &photometric_error(&fx["x"], &fx["y"], 0.85).unwrap(), &g("pe"), 1e-5, 1e-5);
    println!("ssim max|Δ| f64 {e1:.1e} f32 {e3:.1e}; pe f64 {e2:.1e} f32 {e4:.1e}");
}

/// A prepared target (its SSIM statistics computed once, as the training step shares them) gives
/// every comparison the PyTorch fixture's values and the same values and gradients as one-off calls.
#[test]
fn prepared_photometric_target_matches_pytorch_and_one_off_calls() {
    let fx = fixture("loss_ssim.safetensors");
    let g = |n: &str| fx[n].to_kind(Kind::Double);
    let y = g("y");
    let pt = PhotometricTarget::new(&y).unwrap();
    assert_close("pe_to f64", &photometric_error_to(&g("x"), &pt, 0.85).unwrap(), &g("pe"), 1e-6, 1e-7);
    for seed in 0..3 {
        let x = (g("x") + Tensor::randn(y.size(), F64) * 0.05 * seed as f64).clamp(0.0, 1.0).set_requires_grad(true);
        let shared = photometric_error_to(&x, &pt, 0.85).unwrap();
        let one_off = photometric_error(&x, &y, 0.85).unwrap();
        assert_close("shared vs one-off", &shared, &one_off, 1e-12, 1e-12);
        let w = Tensor::rand(shared.size(), F64);
        let ga = Tensor::run_backward(&[(&shared * &w).sum(Kind::Double)], &[&x], false, false).remove(0);
        let gb = Tensor::run_backward(&[(&one_off * &w).sum(Kind::Double)], &[&x], false, false).remove(0);
        assert_close("shared vs one-off gradient", &ga, &gb, 1e-12, 1e-12);
    }
    let wrong = Tensor::zeros([y.size()[0], y.size()[1], y.size()[2] + 1, y.size()[3]], F64);
    assert!(photometric_error_to(&wrong, &pt, 0.85).is_err(), "size mismatch with the prepared target is refused");
}

#[test]
fn min_reprojection_parity_with_pytorch() {
    let fx = fixture("loss_minreproj.safetensors");
    for kind in [Kind::Double, Kind::Float] {
        let g = |n: &str| fx[n].to_kind(kind);
        let (rep, id) = (g("reprojection"), g("identity"));
        let rl = [rep.narrow(1, 0, 1), rep.narrow(1, 1, 1)];
        let il = [id.narrow(1, 0, 1), id.narrow(1, 1, 1)];
        let tol = if kind == Kind::Double { 1e-7 } else { 1e-6 };
        let m = min_reprojection(&rl, Some(&il), Some(&g("noise"))).unwrap();
        assert_close("automask loss", &m.loss_per_pixel, &fx["auto_loss"], 0.0, tol);
        assert_eq!(to_vec(&m.selected_index), to_vec(&fx["auto_index"]), "automask index ({kind:?})");
        assert_eq!(
            to_vec(&m.identity_selected.to_kind(Kind::Double)),
            to_vec(&fx["auto_identity_selected"]),
            "identity mask ({kind:?})"
        );
        let n_id = scalar(&m.identity_selected.to_kind(Kind::Double).sum(Kind::Double));
        assert!(n_id > 100.0 && n_id < 1400.0, "mask must have both values, got {n_id}");
        let m = min_reprojection(&rl, Some(&il), None).unwrap();
        assert_close("automask loss, no noise", &m.loss_per_pixel, &fx["auto_nonoise_loss"], 0.0, tol);
        let m = min_reprojection(&rl, None, None).unwrap();
        assert_close("no automask loss", &m.loss_per_pixel, &fx["noauto_loss"], 0.0, tol);
        assert_eq!(to_vec(&m.selected_index), to_vec(&fx["noauto_index"]));
        assert!(scalar(&m.identity_selected.to_kind(Kind::Double).sum(Kind::Double)) == 0.0);
    }
}

#[test]
fn smoothness_and_ground_losses_parity_with_pytorch() {
    let fx = fixture("loss_ground.safetensors");
    for kind in [Kind::Double, Kind::Float] {
        let g = |n: &str| fx[n].to_kind(kind);
        let (rtol, atol): (f64, f64) = if kind == Kind::Double { (1e-9, 1e-7) } else { (1e-5, 1e-5) };
        let (disp, image) = (g("disp"), g("image"));
        assert_close("mean_normalise", &mean_normalise(&disp).unwrap(), &fx["mean_normalised"], rtol.max(1e-6), atol);
        assert_close("smoothness", &smoothness(&disp, &image).unwrap(), &fx["smoothness"], rtol, 1e-9);
        let eas = edge_aware_smoothness(&disp, &image).unwrap();
        assert_close("edge_aware_smoothness", &eas, &fx["edge_aware_smoothness"], rtol, 1e-9);
        let (att, tau) = (g("attention_masked"), g("tau"));
        let reg = loss_reg(&att, &tau).unwrap();
        assert!(scalar(&reg) > 1e-3, "fixture must have an active hinge");
        assert_close("loss_reg", &reg, &fx["loss_reg"], rtol, 1e-9);
        let up = upsample_to(&g("depth_raw_m"), 24, 32).unwrap();
        assert_close("upsample_to", &up, &fx["depth_raw_upsampled"], rtol.max(1e-7), atol);
        let lc = loss_const(&att, &g("depth_raw_m"), &g("ground_m")).unwrap();
        assert_close("loss_const", &lc, &fx["loss_const"], rtol, 1e-9);
        println!("{kind:?}: smooth {:.6} reg {:.6} const {:.6}", scalar(&eas), scalar(&reg), scalar(&lc));
    }
}

// ------------------------------------------------------------------------------------------ gradients

#[test]
fn ssim_and_photometric_error_gradients_match_finite_differences() {
    let fx = fixture("loss_ssim.safetensors");
    let (x, y) = (fx["x"].to_kind(Kind::Double), fx["y"].to_kind(Kind::Double));
    tch::manual_seed(2);
    let w = Tensor::randn(x.size(), F64);
    let idx = random_indices(5, x.numel(), 12);
    let f = |t: &Tensor| (ssim_loss(t, &y).unwrap() * &w).sum(Kind::Double);
    let gs = grad_check("d ssim / dx", &f, &x, &idx, 1e-6);
    assert!(gs.iter().all(|g| g.abs() > 1e-8), "{gs:?}");
    let w1 = w.narrow(1, 0, 1);
    let f = |t: &Tensor| (photometric_error(t, &y, 0.85).unwrap() * &w1).sum(Kind::Double);
    grad_check("d pe / dx", &f, &x, &idx, 1e-6);
}

#[test]
fn smoothness_gradients_match_finite_differences() {
    let fx = fixture("loss_ground.safetensors");
    let (disp, image) = (fx["disp"].to_kind(Kind::Double), fx["image"].to_kind(Kind::Double));
    let idx = random_indices(6, disp.numel(), 12);
    let f = |d: &Tensor| smoothness(d, &image).unwrap();
    let g1 = grad_check("d smoothness / d disp", &f, &disp, &idx, 1e-6);
    let f = |d: &Tensor| edge_aware_smoothness(d, &image).unwrap();
    let g2 = grad_check("d edge_aware_smoothness / d disp", &f, &disp, &idx, 1e-6);
    assert!(g1.iter().chain(&g2).all(|g| g.abs() > 1e-8));
}

#[test]
fn loss_reg_gradients_match_finite_differences_and_vanish_when_inactive() {
    let fx = fixture("loss_ground.safetensors");
    let (att, tau) = (fx["attention_masked"].to_kind(Kind::Double), fx["tau"].to_kind(Kind::Double));
    let hw = att.numel() / 2;
    let f = |a: &Tensor| loss_reg(a, &tau).unwrap();
    // Sample 0 is active (τ = 0.25 > mean α' ≈ 0.1): d/dα = −2(τ − m)/(τ²·B·HW) < 0, all equal.
    let active = random_indices(7, hw, 6);
    let ga = grad_check("d loss_reg / d α' (active)", &f, &att, &active, 1e-6);
    let m = scalar(&att.narrow(0, 0, 1).mean(Kind::Double));
    let expected = -2.0 * (0.25 - m) / (0.25 * 0.25 * 2.0 * hw as f64);
    assert!(ga.iter().all(|g| (g - expected).abs() < 1e-9 * expected.abs()), "{ga:?} vs {expected}");
    // Sample 1 is inactive (mean α' > τ = 0.5): zero gradient.
    let inactive: Vec<usize> = random_indices(8, hw, 4).into_iter().map(|i| i + hw).collect();
    let gi = grad_check("d loss_reg / d α' (inactive)", &f, &att, &inactive, 1e-6);
    assert!(gi.iter().all(|g| *g == 0.0), "{gi:?}");
}

#[test]
fn loss_const_gradients_reach_both_attention_and_depth() {
    let fx = fixture("loss_ground.safetensors");
    let g = |n: &str| fx[n].to_kind(Kind::Double);
    let (att, depth, ground) = (g("attention_masked"), g("depth_raw_m"), g("ground_m"));
    // Random pixels in the ground region (rows ≥ 8 of 24), where α' and G are non-zero.
    let ground_px: Vec<usize> =
        random_indices(9, 2 * 16 * 32, 8).into_iter().map(|i| (i / 512) * 768 + 256 + i % 512).collect();
    let f = |a: &Tensor| loss_const(a, &depth, &ground).unwrap();
    let ga = grad_check("d loss_const / d α'", &f, &att, &ground_px, 1e-6);
    assert!(ga.iter().all(|x| x.abs() > 1e-8), "α' gradient must be non-zero: {ga:?}");
    // Low-res raw depth (12×16, upsampled inside): rows ≥ 5 map onto attended ground pixels.
    let dpx: Vec<usize> =
        random_indices(10, 2 * 7 * 16, 8).into_iter().map(|i| (i / 112) * 192 + 80 + i % 112).collect();
    let f = |d: &Tensor| loss_const(&att, d, &ground).unwrap();
    let gd = grad_check("d loss_const / d D̂", &f, &depth, &dpx, 1e-6);
    assert!(gd.iter().all(|x| x.abs() > 1e-8), "D̂ gradient must be non-zero: {gd:?}");
    // G is a constant: no gradient flows into it.
    let gv = ground.detach().copy().set_requires_grad(true);
    let a = att.detach().copy().set_requires_grad(true);
    loss_const(&a, &depth, &gv).unwrap().backward();
    assert!(!gv.grad().defined(), "ground_m must get no gradient");
    assert!(a.grad().defined());
    // The relative form: the same gradient checks.
    let f = |a: &Tensor| loss_const_relative(a, &depth, &ground, 0.0).unwrap();
    let ga = grad_check("d loss_const_relative / d α'", &f, &att, &ground_px, 1e-6);
    assert!(ga.iter().all(|x| x.abs() > 1e-8), "α' gradient must be non-zero: {ga:?}");
    let f = |d: &Tensor| loss_const_relative(&att, d, &ground, 0.0).unwrap();
    let gd = grad_check("d loss_const_relative / d D̂", &f, &depth, &dpx, 1e-6);
    assert!(gd.iter().all(|x| x.abs() > 1e-8), "D̂ gradient must be non-zero: {gd:?}");
}
