//! The fused photometric loss (groco_nn::photometric_fused) against libtorch's autograd of the
//! same equations (losses::photometric_error_to + min_reprojection + mean), in float64.

use groco_nn::losses::{min_reprojection, photometric_error_to, PhotometricTarget, SSIM_WEIGHT};
use groco_nn::photometric_fused::{min_reprojection_loss_fused, photometric_error_fused, FusedTarget};
use tch::{Device, Kind, Tensor};

mod common;
use common::*;

/// The tests seed libtorch's global generator: one at a time.
fn torch_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A target, and sources that resemble it (so SSIM spans its range and the minimum mixes terms).
fn images(b: i64, c: i64, h: i64, w: i64, n: usize, seed: i64) -> (Tensor, Vec<Tensor>) {
    tch::manual_seed(seed);
    let y = Tensor::rand([b, c, h, w], (Kind::Float, Device::Cpu));
    let xs = (0..n)
        .map(|_| {
            // Noise whose amplitude varies over the image, differently for every source.
            let amp = Tensor::rand([b, 1, h, w], (Kind::Float, Device::Cpu)) * 0.4;
            (&y + Tensor::randn([b, c, h, w], (Kind::Float, Device::Cpu)) * amp).clamp(0.0, 1.0)
        })
        .collect();
    (y, xs)
}

/// The libtorch path in float64: L = Σ_p w_p·min(identity + 1e-5·noise, pe(x_j)), and ∂L/∂x_j.
fn reference(
    y: &Tensor,
    xs: &[Tensor],
    grad_of: &[bool],
    identity: &[Tensor],
    noise: Option<&Tensor>,
    weight: Option<&Tensor>,
) -> (f64, Vec<Option<Tensor>>, f64) {
    let y64 = y.to_kind(Kind::Double);
    let pt = PhotometricTarget::new(&y64).unwrap();
    let x64: Vec<Tensor> =
        xs.iter().zip(grad_of).map(|(x, &g)| x.to_kind(Kind::Double).detach().set_requires_grad(g)).collect();
    let reproj: Vec<Tensor> = x64.iter().map(|x| photometric_error_to(x, &pt, SSIM_WEIGHT).unwrap()).collect();
    let id64: Vec<Tensor> = identity.iter().map(|t| t.to_kind(Kind::Double)).collect();
    let noise64 = noise.map(|n| n.to_kind(Kind::Double));
    let ids = if id64.is_empty() { None } else { Some(id64.as_slice()) };
    let mr = min_reprojection(&reproj, ids, noise64.as_ref()).unwrap();
    let loss = match weight {
        Some(w) => (&mr.loss_per_pixel * w.to_kind(Kind::Double)).sum(Kind::Double),
        None => mr.loss_per_pixel.mean(Kind::Double),
    };
    let frac = scalar(&mr.identity_selected.to_kind(Kind::Double).mean(Kind::Double));
    if grad_of.iter().any(|&g| g) {
        loss.backward();
    }
    let grads = x64.iter().zip(grad_of).map(|(x, &g)| g.then(|| x.grad())).collect();
    (scalar(&loss), grads, frac)
}

/// Runs the fused loss on f32 copies and returns (value, ∂L/∂x_j, identity fraction).
fn fused(
    y: &Tensor,
    xs: &[Tensor],
    grad_of: &[bool],
    identity: &[Tensor],
    noise: Option<&Tensor>,
    weight: Option<&Tensor>,
) -> (f64, Vec<Option<Tensor>>, f64) {
    let t = FusedTarget::new(y).expect("supported target");
    let xv: Vec<Tensor> = xs.iter().zip(grad_of).map(|(x, &g)| x.detach().copy().set_requires_grad(g)).collect();
    let r = min_reprojection_loss_fused(&xv, &t, SSIM_WEIGHT, identity, noise, weight).expect("supported input");
    assert_eq!(r.loss.size(), Vec::<i64>::new(), "a 0-d loss like Tensor::mean's");
    assert_eq!(r.loss.kind(), Kind::Float);
    if grad_of.iter().any(|&g| g) {
        r.loss.backward();
    }
    let grads = xv.iter().zip(grad_of).map(|(x, &g)| g.then(|| x.grad())).collect();
    (scalar(&r.loss), grads, r.identity_fraction)
}

fn compare(what: &str, a: (f64, Vec<Option<Tensor>>, f64), b: (f64, Vec<Option<Tensor>>, f64)) {
    // float32 SSIM near 1 loses ~1e-7 absolute per pixel to cancellation in (1 − S)/2.
    assert!((a.0 - b.0).abs() <= 2e-6 * b.0.abs() + 5e-7, "{what}: loss {} vs libtorch {}", a.0, b.0);
    assert_eq!(a.2, b.2, "{what}: identity fraction");
    for (j, (ga, gb)) in a.1.iter().zip(&b.1).enumerate() {
        match (ga, gb) {
            (Some(ga), Some(gb)) => {
                let scale = max_abs(gb);
                if scale == 0.0 {
                    // Never the minimum anywhere: no gradient on either side.
                    assert_eq!(max_abs(ga), 0.0, "{what}: source {j}");
                    continue;
                }
                assert_close(&format!("{what}: ∂L/∂x_{j}"), ga, gb, 0.0, 2e-4 * scale);
            }
            (None, None) => {}
            _ => panic!("{what}: source {j}: gradient presence differs"),
        }
    }
}

#[test]
fn fused_min_reprojection_matches_libtorch_autograd() {
    let _guard = torch_lock();
    let (b, c, h, w) = (2, 3, 7, 9);
    let (y, xs) = images(b, c, h, w, 4, 3);
    // Identity errors of two "unwarped" sources, and the tie-break noise.
    let pt = PhotometricTarget::new(&y).unwrap();
    let identity: Vec<Tensor> = xs[2..].iter().map(|x| photometric_error_to(x, &pt, SSIM_WEIGHT).unwrap()).collect();
    let noise = Tensor::randn([b, 2, h, w], (Kind::Float, Device::Cpu));
    let warped = &xs[..2];
    let both = [true, true];

    let r = reference(&y, warped, &both, &identity, Some(&noise), None);
    assert!(r.2 > 0.05 && r.2 < 0.95, "the test wants a mix of auto-masked and warped pixels, got {}", r.2);
    assert!(r.1.iter().all(|g| max_abs(g.as_ref().unwrap()) > 0.0), "each source must win somewhere");
    compare("mean, automasked", fused(&y, warped, &both, &identity, Some(&noise), None), r);

    // Per-pixel weights (the ground-warp loss: valid pixels / their count).
    let valid = Tensor::rand([b, 1, h, w], (Kind::Float, Device::Cpu)).gt(0.4).to_kind(Kind::Float);
    let wt = &valid / valid.sum(Kind::Float);
    compare(
        "weighted",
        fused(&y, warped, &both, &identity, Some(&noise), Some(&wt)),
        reference(&y, warped, &both, &identity, Some(&noise), Some(&wt)),
    );

    // No auto-masking, and one source without gradient (e.g. detached pose): it still competes.
    let one = [false, true];
    let r = reference(&y, warped, &one, &[], None, None);
    assert_eq!(r.2, 0.0);
    compare("no automask", fused(&y, warped, &one, &[], None, None), r);
}

#[test]
fn fused_loss_handles_the_smallest_planes_and_one_channel() {
    let _guard = torch_lock();
    for (b, c, h, w) in [(1, 1, 2, 2), (1, 3, 2, 5), (3, 1, 6, 2), (1, 2, 3, 3)] {
        let (y, xs) = images(b, c, h, w, 3, 11 + h * w);
        let identity = vec![photometric_error_to(&xs[2], &PhotometricTarget::new(&y).unwrap(), SSIM_WEIGHT).unwrap()];
        let noise = Tensor::randn([b, 1, h, w], (Kind::Float, Device::Cpu));
        let what = format!("{b}x{c}x{h}x{w}");
        let g = [true, true];
        compare(
            &what,
            fused(&y, &xs[..2], &g, &identity, Some(&noise), None),
            reference(&y, &xs[..2], &g, &identity, Some(&noise), None),
        );
    }
}

#[test]
fn fused_photometric_error_map_matches_libtorch_and_declines_what_it_cannot_do() {
    let _guard = torch_lock();
    let (y, xs) = images(2, 3, 12, 17, 1, 5);
    let t = FusedTarget::new(&y).unwrap();
    let got = photometric_error_fused(&xs[0], &t, SSIM_WEIGHT).unwrap();
    let want = photometric_error_to(
        &xs[0].to_kind(Kind::Double),
        &PhotometricTarget::new(&y.to_kind(Kind::Double)).unwrap(),
        SSIM_WEIGHT,
    )
    .unwrap();
    assert_eq!(got.size(), vec![2, 1, 12, 17]);
    assert_close("pe map", &got, &want, 1e-5, 1e-6);
    // Not for: a target with gradient, f64, 1-pixel-high planes, a source needing a gradient or of
    // another shape, a wrong-shaped identity map.
    assert!(FusedTarget::new(&y.set_requires_grad(true)).is_none());
    assert!(FusedTarget::new(&y.to_kind(Kind::Double)).is_none());
    assert!(FusedTarget::new(&Tensor::rand([1, 3, 1, 8], (Kind::Float, Device::Cpu))).is_none());
    let xg = xs[0].detach().copy().set_requires_grad(true);
    assert!(photometric_error_fused(&xg, &t, SSIM_WEIGHT).is_none());
    assert!(photometric_error_fused(&xs[0].narrow(3, 0, 16), &t, SSIM_WEIGHT).is_none());
    let bad_identity = [Tensor::zeros([2, 1, 12, 16], (Kind::Float, Device::Cpu))];
    assert!(min_reprojection_loss_fused(&[xg], &t, SSIM_WEIGHT, &bad_identity, None, None).is_none());
}
