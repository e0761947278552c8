//! The training losses (paper §3.2, eqs. (4), (6), (7)), one function per equation: Monodepth2's photometric
//! error, per-pixel minimum with auto-masking and edge-aware smoothness, and GroCo's attention
//! regularisation and ground constraint. All work in f32 and f64 and keep the autograd graph.

use crate::geometry::{check_shape, GeometryError};
use tch::{Kind, Tensor};

/// SSIM stabilisers `C1 = 0.01²`, `C2 = 0.03²` (colours in [0, 1]).
pub const SSIM_C1: f64 = 0.01 * 0.01;
/// See [`SSIM_C1`].
pub const SSIM_C2: f64 = 0.03 * 0.03;
/// Weight of the SSIM term in the photometric error (Monodepth2's α = 0.85).
pub const SSIM_WEIGHT: f64 = 0.85;
/// Standard deviation of the tie-break noise added to the identity reprojection errors.
pub const IDENTITY_NOISE_STD: f64 = 1e-5;
/// Epsilon of the disparity mean normalisation.
pub const MEAN_NORMALISE_EPS: f64 = 1e-7;

/// Why a loss function rejected its input.
#[derive(Debug, thiserror::Error)]
pub enum LossError {
    #[error(transparent)]
    Shape(#[from] GeometryError),
    #[error("{name}: {message}")]
    Mismatch { name: &'static str, message: String },
}

fn mismatch(name: &'static str, message: String) -> LossError {
    LossError::Mismatch { name, message }
}

fn check_4d(name: &'static str, t: &Tensor) -> Result<Vec<i64>, LossError> {
    Ok(check_shape(name, t, &[None, None, None, None], "B×C×H×W")?)
}

fn check_same(name: &'static str, a: &Tensor, b: &Tensor) -> Result<Vec<i64>, LossError> {
    let sa = check_4d(name, a)?;
    let sb = check_4d(name, b)?;
    if sa != sb {
        return Err(mismatch(name, format!("shapes differ: {sa:?} vs {sb:?}")));
    }
    Ok(sa)
}

/// 3×3 mean of every channel, stride 1, no padding (`avg_pool2d(3, 1)` on a pre-padded input),
/// as a depthwise convolution: the same sums, faster on the CPU than libtorch's NCHW `avg_pool2d`
/// forward and backward (docs/speed.md, "groco-nn kernels").
fn box3(t: &Tensor) -> Tensor {
    let c = t.size()[1];
    let k = Tensor::full([c, 1, 3, 3], 1.0 / 9.0, (t.kind(), t.device()));
    t.conv2d(&k, None::<Tensor>, [1, 1], [0, 0], [1, 1], c)
}

/// The statistics SSIM needs of its second argument (reflection-padded image, 3×3 mean μ_y and
/// variance σ_y²), computed once and shared by every comparison against the same target: the
/// training step compares its target frame with 2 identity and 8 warped images per step.
#[derive(Debug)]
pub struct SsimTarget {
    padded: Tensor,
    mu: Tensor,
    sigma: Tensor,
    size: Vec<i64>,
}

impl SsimTarget {
    /// Statistics of `y: B×C×H×W` (H, W ≥ 2). Differentiable in `y`.
    pub fn new(y: &Tensor) -> Result<Self, LossError> {
        let s = check_4d("ssim_loss y", y)?;
        if s[2] < 2 || s[3] < 2 {
            return Err(mismatch("ssim_loss", format!("reflection padding needs H, W >= 2, got {s:?}")));
        }
        let padded = y.reflection_pad2d([1, 1, 1, 1]);
        let c = s[1];
        let stats = box3(&Tensor::cat(&[&padded, &(&padded * &padded)], 1));
        let mu = stats.narrow(1, 0, c);
        let sigma = stats.narrow(1, c, c) - &mu * &mu;
        Ok(SsimTarget { padded, mu, sigma, size: s })
    }
}

/// Structural dissimilarity (monodepth2's `SSIM`), per pixel and channel, `B×C×H×W`:
/// reflection-pad `x, y` by 1, `μ, σ², σ_xy` by 3×3 mean pooling (stride 1),
/// `ssim = ((2μxμy + C1)(2σxy + C2)) / ((μx² + μy² + C1)(σx² + σy² + C2))`,
/// `ssim_loss = clamp((1 − ssim)/2, 0, 1)`. H, W ≥ 2.
pub fn ssim_loss(x: &Tensor, y: &Tensor) -> Result<Tensor, LossError> {
    ssim_loss_to(x, &SsimTarget::new(y)?)
}

/// [`ssim_loss`] of `x` against a target whose statistics are already computed.
pub fn ssim_loss_to(x: &Tensor, y: &SsimTarget) -> Result<Tensor, LossError> {
    let s = check_4d("ssim_loss x", x)?;
    if s != y.size {
        return Err(mismatch("ssim_loss (x, y)", format!("shapes differ: {s:?} vs {:?}", y.size)));
    }
    let c = s[1];
    let xp = x.reflection_pad2d([1, 1, 1, 1]);
    let stats = box3(&Tensor::cat(&[&xp, &(&xp * &xp), &(&xp * &y.padded)], 1));
    let mu_x = stats.narrow(1, 0, c);
    let sigma_x = stats.narrow(1, c, c) - &mu_x * &mu_x;
    let sigma_xy = stats.narrow(1, 2 * c, c) - &mu_x * &y.mu;
    let n = (2.0 * &mu_x * &y.mu + SSIM_C1) * (2.0 * sigma_xy + SSIM_C2);
    let d = (&mu_x * &mu_x + &y.mu * &y.mu + SSIM_C1) * (sigma_x + &y.sigma + SSIM_C2);
    let ssim: Tensor = n / d;
    Ok(((1f64 - ssim) / 2f64).clamp(0f64, 1f64))
}

/// A photometric-error target: the image and its [`SsimTarget`] statistics.
#[derive(Debug)]
pub struct PhotometricTarget<'a> {
    image: &'a Tensor,
    ssim: SsimTarget,
}

impl<'a> PhotometricTarget<'a> {
    /// Prepares `target: B×C×H×W` for repeated [`photometric_error_to`] calls.
    pub fn new(target: &'a Tensor) -> Result<Self, LossError> {
        Ok(PhotometricTarget { image: target, ssim: SsimTarget::new(target)? })
    }
}

/// Photometric error (monodepth2's `compute_reprojection_loss`), `B×1×H×W`:
/// `pe(a, b) = w·mean_c ssim_loss(a, b) + (1 − w)·mean_c |a − b|`, `w` = [`SSIM_WEIGHT`] (0.85).
pub fn photometric_error(pred: &Tensor, target: &Tensor, ssim_weight: f64) -> Result<Tensor, LossError> {
    photometric_error_to(pred, &PhotometricTarget::new(target)?, ssim_weight)
}

/// [`photometric_error`] against a prepared target (same values, the target's SSIM statistics
/// computed once).
pub fn photometric_error_to(pred: &Tensor, target: &PhotometricTarget, ssim_weight: f64) -> Result<Tensor, LossError> {
    check_same("photometric_error (pred, target)", pred, target.image)?;
    let l1 = (pred - target.image).abs().mean_dim(1, true, None::<Kind>);
    let ssim = ssim_loss_to(pred, &target.ssim)?.mean_dim(1, true, None::<Kind>);
    Ok(ssim_weight * ssim + (1.0 - ssim_weight) * l1)
}

/// The per-pixel minimum of [`min_reprojection`].
#[derive(Debug)]
pub struct MinReprojection {
    /// `min(identity_f + noise, …, reproj_f, …)` per pixel, `B×1×H×W` (L_photo = its mean).
    pub loss_per_pixel: Tensor,
    /// Bool `B×1×H×W`: true where an identity (unwarped) term is the minimum, i.e. the pixel is
    /// auto-masked (no gradient reaches the networks). All false without automasking.
    pub identity_selected: Tensor,
    /// Int64 `B×1×H×W`: index of the minimum in `[identity…, reprojection…]` (identity terms first).
    pub selected_index: Tensor,
}

/// `N(0, 1)` samples shaped like the concatenated identity errors (`B×n×H×W`), from libtorch's
/// global generator (seed it with `tch::manual_seed`); pass to [`min_reprojection`].
pub fn identity_noise_like(identity: &[Tensor]) -> Result<Tensor, LossError> {
    let first = identity.first().ok_or_else(|| mismatch("identity_noise_like", "no identity errors".into()))?;
    let s = check_4d("identity_noise_like identity", first)?;
    Ok(Tensor::randn([s[0], identity.len() as i64, s[2], s[3]], (first.kind(), first.device())))
}

/// Per-pixel minimum with auto-masking (monodepth2's `compute_losses`):
/// `L = min(identity_−1 + ε, identity_+1 + ε, reproj_−1, reproj_+1)` per pixel, with
/// `identity_f = pe(I_f, I₀)` (unwarped source), `ε = 1e-5·N(0,1)` (`identity_noise`: standard
/// normal samples `B×n_identity×H×W`, scaled here by [`IDENTITY_NOISE_STD`]; `None` = no noise).
/// `reprojection`: the `pe(warp_f, I₀)`, each `B×1×H×W`; `identity = None` = no automasking.
pub fn min_reprojection(
    reprojection: &[Tensor],
    identity: Option<&[Tensor]>,
    identity_noise: Option<&Tensor>,
) -> Result<MinReprojection, LossError> {
    let first = reprojection.first().ok_or_else(|| mismatch("min_reprojection", "no reprojection errors".into()))?;
    let s = check_shape("min_reprojection reprojection", first, &[None, Some(1), None, None], "B×1×H×W")?;
    let identity = identity.unwrap_or(&[]);
    for t in reprojection.iter().chain(identity) {
        let st = check_4d("min_reprojection error", t)?;
        if st != s {
            return Err(mismatch("min_reprojection", format!("error maps must all be {s:?}, got {st:?}")));
        }
    }
    let n_identity = identity.len() as i64;
    let mut all = Vec::with_capacity(reprojection.len() + identity.len());
    if n_identity > 0 {
        let mut id = Tensor::cat(identity, 1);
        if let Some(noise) = identity_noise {
            let expected = vec![s[0], n_identity, s[2], s[3]];
            if noise.size() != expected {
                return Err(mismatch(
                    "min_reprojection",
                    format!("identity_noise must be {expected:?}, got {:?}", noise.size()),
                ));
            }
            id += noise.to_kind(first.kind()) * IDENTITY_NOISE_STD;
        }
        all.push(id);
    }
    all.push(Tensor::cat(reprojection, 1));
    let (loss_per_pixel, selected_index) = Tensor::cat(&all, 1).min_dim(1, true);
    let identity_selected = selected_index.lt(n_identity);
    Ok(MinReprojection { loss_per_pixel, identity_selected, selected_index })
}

/// Per-image mean normalisation of a disparity (monodepth2's `compute_losses`): `nd = d / (mean_{H,W}(d) + 1e-7)`,
/// `disp: B×1×H×W` → same shape.
pub fn mean_normalise(disp: &Tensor) -> Result<Tensor, LossError> {
    check_4d("mean_normalise disp", disp)?;
    let mean = disp.mean_dim([2i64, 3].as_slice(), true, None::<Kind>);
    Ok(disp / (mean + MEAN_NORMALISE_EPS))
}

/// Edge-aware smoothness of a disparity as given (monodepth2's `get_smooth_loss`, no mean
/// normalisation): `mean(|∂x d|·exp(−mean_c|∂x I|)) + mean(|∂y d|·exp(−mean_c|∂y I|))`, forward
/// differences, each mean over its own `(W−1)`/`(H−1)`-sized map. `disp: B×1×h×w`,
/// `image: B×C×h×w` → scalar. See [`edge_aware_smoothness`] for the mean-normalised loss.
pub fn smoothness(disp: &Tensor, image: &Tensor) -> Result<Tensor, LossError> {
    smoothness_with(disp, &SmoothnessWeights::new(&image.to_kind(disp.kind()))?)
}

/// The image half of [`smoothness`], `exp(−mean_c|∂x I|)` and `exp(−mean_c|∂y I|)`: computed once
/// and shared when several disparities are regularised against the same image (the four
/// scales' fused full-resolution depths, groco-train's `SmoothOn::Fused`).
#[derive(Debug)]
pub struct SmoothnessWeights {
    wx: Tensor,
    wy: Tensor,
    size: Vec<i64>,
}

impl SmoothnessWeights {
    /// Weights of `image: B×C×h×w` (h, w ≥ 2), in its own kind.
    pub fn new(image: &Tensor) -> Result<Self, LossError> {
        let is = check_4d("smoothness image", image)?;
        if is[2] < 2 || is[3] < 2 {
            return Err(mismatch("smoothness", format!("image {is:?} must be at least 2×2")));
        }
        let (h, w) = (is[2], is[3]);
        let wx = (image.narrow(3, 0, w - 1) - image.narrow(3, 1, w - 1)).abs().mean_dim(1, true, None::<Kind>);
        let wy = (image.narrow(2, 0, h - 1) - image.narrow(2, 1, h - 1)).abs().mean_dim(1, true, None::<Kind>);
        Ok(SmoothnessWeights { wx: (-wx).exp(), wy: (-wy).exp(), size: is })
    }
}

/// [`smoothness`] of `disp: B×1×h×w` against prepared image weights.
pub fn smoothness_with(disp: &Tensor, weights: &SmoothnessWeights) -> Result<Tensor, LossError> {
    let ds = check_shape("smoothness disp", disp, &[None, Some(1), None, None], "B×1×h×w")?;
    let is = &weights.size;
    if ds[0] != is[0] || ds[2] != is[2] || ds[3] != is[3] || ds[2] < 2 || ds[3] < 2 {
        return Err(mismatch("smoothness", format!("disp {ds:?} and image {is:?} must share B, h, w (>= 2)")));
    }
    let (h, w) = (ds[2], ds[3]);
    let kind = disp.kind();
    let sx = (disp.narrow(3, 0, w - 1) - disp.narrow(3, 1, w - 1)).abs() * weights.wx.to_kind(kind);
    let sy = (disp.narrow(2, 0, h - 1) - disp.narrow(2, 1, h - 1)).abs() * weights.wy.to_kind(kind);
    Ok(sx.mean(None::<Kind>) + sy.mean(None::<Kind>))
}

/// `L_smooth` of paper eq. (7): [`smoothness`] of [`mean_normalise`]`(disp)` (Monodepth2 applies it to the
/// native-scale disparity and the image at that scale; the caller weights it by `1/2^s`).
pub fn edge_aware_smoothness(disp: &Tensor, image: &Tensor) -> Result<Tensor, LossError> {
    smoothness(&mean_normalise(disp)?, image)
}

/// [`edge_aware_smoothness`] against prepared image weights.
pub fn edge_aware_smoothness_with(disp: &Tensor, weights: &SmoothnessWeights) -> Result<Tensor, LossError> {
    smoothness_with(&mean_normalise(disp)?, weights)
}

/// Attention regularisation (paper eq. (4)): `L_reg = batch_mean( max(0, τ_b − mean_{HW} α'_b)² / τ_b² )`,
/// `attention_masked: B×1×H×W` (the masked `α' = α·[G > 0]`), `tau: B` per sample (> 0) → scalar.
pub fn loss_reg(attention_masked: &Tensor, tau: &Tensor) -> Result<Tensor, LossError> {
    let s = check_shape("loss_reg attention_masked", attention_masked, &[None, Some(1), None, None], "B×1×H×W")?;
    check_shape("loss_reg tau", tau, &[Some(s[0])], &format!("[{}] (one τ per sample)", s[0]))?;
    let tau = tau.to_kind(attention_masked.kind());
    let mean = attention_masked.mean_dim([1i64, 2, 3].as_slice(), false, None::<Kind>);
    let hinge = (&tau - mean).relu();
    Ok((&hinge * &hinge / (&tau * &tau)).mean(None::<Kind>))
}

/// Ground constraint (paper eq. (6)): `L_const = (1/N) Σ_i α'_i²·|D̂_i − G_i|` over all `B·H·W` pixels,
/// gradients to both α' and D̂ (no stop-gradient), G constant (detached). `attention_masked,
/// ground_m: B×1×H×W`; `depth_raw_m: B×1×h×w` is first upsampled to H×W ([`upsample_to`]) if smaller.
pub fn loss_const(attention_masked: &Tensor, depth_raw_m: &Tensor, ground_m: &Tensor) -> Result<Tensor, LossError> {
    let s = check_same("loss_const (attention_masked, ground_m)", attention_masked, ground_m)?;
    if s[1] != 1 {
        return Err(mismatch("loss_const", format!("attention_masked must be B×1×H×W, got {s:?}")));
    }
    let ds = check_shape("loss_const depth_raw_m", depth_raw_m, &[Some(s[0]), Some(1), None, None], "B×1×h×w")?;
    let depth = if ds[2] != s[2] || ds[3] != s[3] {
        upsample_to(depth_raw_m, s[2], s[3])?
    } else {
        depth_raw_m.shallow_clone()
    };
    let ground = ground_m.detach().to_kind(depth.kind());
    Ok((attention_masked * attention_masked * (depth - ground).abs()).mean(None::<Kind>))
}

/// groco variant of the ground constraint, relative: `(1/N) Σ_i α'_i²·|D̂_i − G_i| / G_i` where the
/// prior is valid (`G > 0`; 0 elsewhere, where α' is 0 anyway). The paper's absolute form weighs a
/// metre of disagreement the same at 5 m and at 50 m, so the cheapest attended pixels are the
/// nearest rows whatever stands on them; relative, a car at 5 m on ground the prior puts at 8 m
/// costs as much as one at 50 m on ground at 80 m. `tolerance` ≥ 0 is a dead zone: a relative
/// disagreement up to it costs nothing (`max(0, |D̂ − G|/G − tolerance)`), so attention on ground the
/// depth already agrees with is left to the photometric loss. Shapes and gradients as [`loss_const`].
pub fn loss_const_relative(
    attention_masked: &Tensor,
    depth_raw_m: &Tensor,
    ground_m: &Tensor,
    tolerance: f64,
) -> Result<Tensor, LossError> {
    let s = check_same("loss_const_relative (attention_masked, ground_m)", attention_masked, ground_m)?;
    if s[1] != 1 {
        return Err(mismatch("loss_const_relative", format!("attention_masked must be B×1×H×W, got {s:?}")));
    }
    let ds =
        check_shape("loss_const_relative depth_raw_m", depth_raw_m, &[Some(s[0]), Some(1), None, None], "B×1×h×w")?;
    let depth = if ds[2] != s[2] || ds[3] != s[3] {
        upsample_to(depth_raw_m, s[2], s[3])?
    } else {
        depth_raw_m.shallow_clone()
    };
    let ground = ground_m.detach().to_kind(depth.kind());
    let valid = ground.gt(0.0).to_kind(depth.kind());
    let inv_ground = valid / ground.clamp_min(1e-3);
    let rel = (depth - &ground).abs() * inv_ground;
    let rel = if tolerance > 0.0 { (rel - tolerance).relu() } else { rel };
    Ok((attention_masked * attention_masked * rel).mean(None::<Kind>))
}

/// Disparity of a depth map, `1/D` (GroCo predicts metric depth directly, paper §4.1).
pub fn disp_from_depth(depth_m: &Tensor) -> Tensor {
    depth_m.reciprocal()
}

/// Depth of a disparity map, `1/d`.
pub fn depth_from_disp(disp: &Tensor) -> Tensor {
    disp.reciprocal()
}

/// Bilinear resize of `x: B×C×h×w` to `B×C×height×width`, `align_corners=False` (PyTorch's
/// `F.interpolate(x, size, mode="bilinear")`, as Monodepth2 upsamples its multi-scale outputs).
pub fn upsample_to(x: &Tensor, height: i64, width: i64) -> Result<Tensor, LossError> {
    check_4d("upsample_to x", x)?;
    if height < 1 || width < 1 {
        return Err(mismatch("upsample_to", format!("target size must be positive, got {height}x{width}")));
    }
    let s = x.size();
    if s[2] == height && s[3] == width {
        // Same size: bilinear with align_corners=False is the identity (weights 1 and 0).
        return Ok(x.shallow_clone());
    }
    Ok(x.upsample_bilinear2d([height, width], false, None::<f64>, None::<f64>))
}
