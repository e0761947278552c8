//! The depth network (paper §3.1, §4.1): ResNet encoder + monodepth2 decoder + GroCo's output activation
//! (softplus·exp(θ)) and ground-attention head, or the monodepth2 sigmoid-disparity baseline; the input
//! normalisation (docs/conventions.md, "Tensors, poses and view synthesis") and the prediction/ground
//! fusion (paper eq. (3)).
//!
//! Built at a path `p` (the trainer uses the VarStore root), the keys are GroCo's `encoder.pth` ∪
//! `depth.pth` keys: `encoder.*` ([`ResnetEncoder`]), `decoder.*` ([`DepthDecoder`]), `ground_attn.*`
//! ([`GroundAttention`]) and `scale_param` (θ, shape 1×1×1×1, in optimizer group [`THETA_GROUP`]).

use tch::nn;
use tch::{Kind, Tensor};

use crate::depth_decoder::{DepthDecoder, NUM_CH_DEC, NUM_SCALES};
use crate::ground_attention::GroundAttention;
use crate::resnet::{ResnetDepth, ResnetEncoder, ResnetEncoderConfig, ResnetError};

/// Optimizer group of θ (`scale_param`): the trainer gives it its own learning rate; all else is group 0.
pub const THETA_GROUP: usize = 1;

/// monodepth2's input normalisation `(x − 0.45) / 0.225`, applied to every encoder channel.
pub const INPUT_MEAN: f64 = 0.45;
/// See [`INPUT_MEAN`].
pub const INPUT_STD: f64 = 0.225;

/// The ground prior is divided by this (metres) before normalisation in [`DepthNet::forward_t`] (docs/conventions.md,
/// GroCo's `max_depth` = 100 m). Use [`DepthNet::forward_encoded_t`] with [`encoder_input`] for another value.
pub const GROUND_NORM_M: f64 = 100.0;

/// Default inference clip range of [`predict_metric_depth`] (GroCo's evaluation clips to [0.1, 100] m).
pub const DEFAULT_MIN_DEPTH_M: f64 = 0.1;
/// See [`DEFAULT_MIN_DEPTH_M`].
pub const DEFAULT_MAX_DEPTH_M: f64 = 100.0;

/// How the per-scale decoder output becomes depth.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum DepthOutputKind {
    /// GroCo: `D̂_s = softplus(out_s)·exp(θ)`, θ one learnable scalar (init 3.5 in GroCo).
    SoftplusExp { theta_init: f64 },
    /// monodepth2: `disp = sigmoid(out_s)`, `depth = 1/(1/max + (1/min − 1/max)·disp)`.
    SigmoidDisparity { min_depth_m: f64, max_depth_m: f64 },
}

/// Depth network architecture.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthNetConfig {
    pub encoder: ResnetDepth,
    /// Encoder width multiplier (1.0 = torchvision); the decoder widths stay monodepth2's.
    pub width_mult: f64,
    /// 4-channel encoder input (RGB + ground prior) instead of RGB.
    pub ground_input: bool,
    pub output: DepthOutputKind,
    /// Build the ground-attention head.
    pub attention: bool,
}

impl DepthNetConfig {
    /// GroCo: ground input, softplus·exp(θ) with θ₀ = 3.5, attention head.
    pub fn groco(encoder: ResnetDepth, width_mult: f64) -> Self {
        DepthNetConfig {
            encoder,
            width_mult,
            ground_input: true,
            output: DepthOutputKind::SoftplusExp { theta_init: 3.5 },
            attention: true,
        }
    }

    /// monodepth2 baseline: RGB input, sigmoid disparity in [0.1, 100] m, no attention.
    pub fn monodepth2(encoder: ResnetDepth, width_mult: f64) -> Self {
        DepthNetConfig {
            encoder,
            width_mult,
            ground_input: false,
            output: DepthOutputKind::SigmoidDisparity { min_depth_m: 0.1, max_depth_m: 100.0 },
            attention: false,
        }
    }
}

/// Why a depth net could not be built or run.
#[derive(Debug, thiserror::Error)]
pub enum DepthNetError {
    #[error(transparent)]
    Resnet(#[from] ResnetError),
    #[error("bad depth range: need 0 < min_depth_m ({min}) < max_depth_m ({max})")]
    BadDepthRange { min: f64, max: f64 },
    #[error("theta_init must be finite, got {0}")]
    BadTheta(f64),
    #[error("expected {what} of shape {expected}, got {got:?}")]
    BadShape { what: &'static str, expected: String, got: Vec<i64> },
    #[error("this depth net takes a ground prior (ground_input = true) but none was given")]
    MissingGround,
    #[error("max_ground_depth_m must be > 0, got {0}")]
    BadGroundNorm(f64),
    #[error("libtorch error: {0}")]
    Torch(#[from] tch::TchError),
}

/// What [`DepthNet::forward_t`] returns.
#[derive(Debug)]
pub struct DepthOutputs {
    /// D̂_s in metres (GroCo) or monodepth2's disparity-derived depth, scale s at H/2^s × W/2^s, s = 0..3
    /// (s = 0..scales−1 from the `*_scales_t` forwards).
    pub depth_m: Vec<Tensor>,
    /// The sigmoid outputs (baseline); empty for GroCo.
    pub disparity: Vec<Tensor>,
    /// α, B×1×H×W (attention head only).
    pub attention: Option<Tensor>,
}

/// Encoder input (docs/conventions.md): `concat(rgb, ground_m / max_ground_depth_m)` (or rgb alone), then
/// `(x − 0.45)/0.225` on every channel. `ground_m` must already be zeroed beyond the max (0 = invalid,
/// see [`clip_ground_prior`]), so an invalid pixel enters as −2.
pub fn encoder_input(rgb: &Tensor, ground_m: Option<&Tensor>, max_ground_depth_m: f64) -> Tensor {
    let x = match ground_m {
        Some(g) => Tensor::cat(&[rgb.shallow_clone(), g / max_ground_depth_m], 1),
        None => rgb.shallow_clone(),
    };
    (x - INPUT_MEAN) / INPUT_STD
}

/// Ground values beyond `max_m` set to 0 (invalid) — zeroed, not clamped, as GroCo does (docs/conventions.md).
pub fn clip_ground_prior(ground_m: &Tensor, max_m: f64) -> Tensor {
    ground_m.where_self(&ground_m.le(max_m), &ground_m.zeros_like())
}

/// Paper eq. (3) fusion: `α' = α·[G>0]`, `D = (1−α')·D̂ + α'·G`. `depth_m` (B×1×h×w) may be lower-res: it is
/// first upsampled bilinearly (align_corners=False) to G's size. Returns `(D, α')`. Panics on
/// incompatible shapes; see [`f_fuse_with_ground`].
pub fn fuse_with_ground(depth_m: &Tensor, attention: &Tensor, ground_m: &Tensor) -> (Tensor, Tensor) {
    f_fuse_with_ground(depth_m, attention, ground_m).unwrap_or_else(|e| panic!("fuse_with_ground: {e}"))
}

/// [`fuse_with_ground`] returning an error on bad shapes.
pub fn f_fuse_with_ground(
    depth_m: &Tensor,
    attention: &Tensor,
    ground_m: &Tensor,
) -> Result<(Tensor, Tensor), DepthNetError> {
    let gs = ground_m.size();
    if gs.len() != 4 || gs[1] != 1 {
        return Err(DepthNetError::BadShape { what: "ground_m", expected: "B×1×H×W".into(), got: gs });
    }
    let ds = depth_m.size();
    if ds.len() != 4 || ds[0] != gs[0] || ds[1] != 1 {
        return Err(DepthNetError::BadShape { what: "depth_m", expected: format!("{}×1×h×w", gs[0]), got: ds });
    }
    let a_s = attention.size();
    if a_s != gs {
        return Err(DepthNetError::BadShape { what: "attention", expected: format!("{gs:?}"), got: a_s });
    }
    let up = if ds[2..] != gs[2..] {
        depth_m.f_upsample_bilinear2d([gs[2], gs[3]], false, None, None)?
    } else {
        depth_m.shallow_clone()
    };
    let masked = attention * ground_m.gt(0.0).to_kind(attention.kind());
    let fused = (1.0 - &masked) * up + &masked * ground_m;
    Ok((fused, masked))
}

/// The depth network.
#[derive(Debug)]
pub struct DepthNet {
    config: DepthNetConfig,
    encoder: ResnetEncoder,
    decoder: DepthDecoder,
    attention: Option<GroundAttention>,
    theta: Option<Tensor>,
}

impl DepthNet {
    /// Builds the network at `p` (keys `encoder.*`, `decoder.*`, `ground_attn.*`, `scale_param`).
    pub fn new(p: &nn::Path, cfg: &DepthNetConfig) -> Result<Self, DepthNetError> {
        match cfg.output {
            DepthOutputKind::SoftplusExp { theta_init } if !theta_init.is_finite() => {
                return Err(DepthNetError::BadTheta(theta_init))
            }
            DepthOutputKind::SigmoidDisparity { min_depth_m, max_depth_m }
                if !(min_depth_m > 0.0 && max_depth_m > min_depth_m && max_depth_m.is_finite()) =>
            {
                return Err(DepthNetError::BadDepthRange { min: min_depth_m, max: max_depth_m })
            }
            _ => {}
        }
        let enc_cfg = ResnetEncoderConfig {
            depth: cfg.encoder,
            in_channels: if cfg.ground_input { 4 } else { 3 },
            width_mult: cfg.width_mult,
        };
        let encoder = ResnetEncoder::new(p, &enc_cfg)?;
        let decoder = DepthDecoder::new(p, encoder.num_ch_enc());
        let attention = cfg.attention.then(|| GroundAttention::new(&(p / "ground_attn"), NUM_CH_DEC));
        let theta = match cfg.output {
            DepthOutputKind::SoftplusExp { theta_init } => {
                Some(p.set_group(THETA_GROUP).var("scale_param", &[1, 1, 1, 1], nn::Init::Const(theta_init)))
            }
            DepthOutputKind::SigmoidDisparity { .. } => None,
        };
        Ok(DepthNet { config: cfg.clone(), encoder, decoder, attention, theta })
    }

    /// The architecture.
    pub fn config(&self) -> &DepthNetConfig {
        &self.config
    }

    /// Folds the encoder's BatchNorms into its convolutions for evaluation-mode forwards
    /// ([`ResnetEncoder::fold_batch_norm`]).
    pub fn fold_batch_norm(&mut self) {
        self.encoder.fold_batch_norm();
    }

    /// Folds the encoder's BatchNorms and packs every convolution's weight for oneDNN
    /// ([`crate::prepacked_conv`]; CPU float32 only, otherwise a no-op beyond the fold): forwards without
    /// gradient then skip the per-call weight reorder and fuse ReLUs and residual adds. Call once the
    /// weights are final (inference only).
    pub fn prepack_for_inference(&mut self) {
        self.encoder.prepack_for_inference();
        self.decoder.prepack_for_inference();
        if let Some(a) = &mut self.attention {
            a.prepack_for_inference();
        }
    }

    /// The encoder (e.g. for [`crate::weights::load_imagenet_encoder`]).
    pub fn encoder(&self) -> &ResnetEncoder {
        &self.encoder
    }

    /// θ (`scale_param`, 1×1×1×1) for the softplus·exp(θ) output, None for the baseline.
    pub fn theta(&self) -> Option<Tensor> {
        self.theta.as_ref().map(Tensor::shallow_clone)
    }

    /// Forward pass: `rgb` B×3×H×W in [0,1], `ground_m` B×1×H×W metres (zeroed beyond 100 m, 0 = invalid;
    /// required iff `ground_input`, ignored otherwise), H and W multiples of 32. Panics on bad input; see
    /// [`DepthNet::f_forward_t`].
    pub fn forward_t(&self, rgb: &Tensor, ground_m: Option<&Tensor>, train: bool) -> DepthOutputs {
        self.f_forward_t(rgb, ground_m, train).unwrap_or_else(|e| panic!("DepthNet::forward_t: {e}"))
    }

    /// [`DepthNet::forward_t`] with the depths of scales `0..scales` only (panics on bad input).
    pub fn forward_scales_t(
        &self,
        rgb: &Tensor,
        ground_m: Option<&Tensor>,
        train: bool,
        scales: usize,
    ) -> DepthOutputs {
        self.f_forward_scales_t(rgb, ground_m, train, scales)
            .unwrap_or_else(|e| panic!("DepthNet::forward_scales_t: {e}"))
    }

    /// [`DepthNet::forward_t`] returning an error on bad input shapes / a missing ground prior.
    pub fn f_forward_t(
        &self,
        rgb: &Tensor,
        ground_m: Option<&Tensor>,
        train: bool,
    ) -> Result<DepthOutputs, DepthNetError> {
        self.f_forward_scales_t(rgb, ground_m, train, NUM_SCALES)
    }

    /// The normalised encoder input of `rgb` (+ `ground_m`), after checking their shapes.
    fn checked_encoder_input(&self, rgb: &Tensor, ground_m: Option<&Tensor>) -> Result<Tensor, DepthNetError> {
        let rs = rgb.size();
        if rs.len() != 4 || rs[1] != 3 || rs[2] % 32 != 0 || rs[3] % 32 != 0 || rs[2] == 0 || rs[3] == 0 {
            return Err(DepthNetError::BadShape {
                what: "rgb",
                expected: "B×3×H×W, H and W multiples of 32".into(),
                got: rs,
            });
        }
        let ground = if self.config.ground_input {
            let g = ground_m.ok_or(DepthNetError::MissingGround)?;
            let gs = g.size();
            if gs != [rs[0], 1, rs[2], rs[3]] {
                return Err(DepthNetError::BadShape {
                    what: "ground_m",
                    expected: format!("{}×1×{}×{}", rs[0], rs[2], rs[3]),
                    got: gs,
                });
            }
            Some(g)
        } else {
            None
        };
        Ok(encoder_input(rgb, ground, GROUND_NORM_M))
    }

    /// Forward from an already normalised encoder input (see [`encoder_input`]), B×C×H×W with C = 4 or 3.
    pub fn forward_encoded_t(&self, x: &Tensor, train: bool) -> DepthOutputs {
        self.forward_encoded_scales_t(x, train, NUM_SCALES)
    }

    /// [`DepthNet::f_forward_t`] computing only the depths of scales `0..scales` (1 for inference:
    /// the same scale-0 depth and attention without the coarser outputs).
    pub fn f_forward_scales_t(
        &self,
        rgb: &Tensor,
        ground_m: Option<&Tensor>,
        train: bool,
        scales: usize,
    ) -> Result<DepthOutputs, DepthNetError> {
        let x = self.checked_encoder_input(rgb, ground_m)?;
        Ok(self.forward_encoded_scales_t(&x, train, scales))
    }

    /// [`DepthNet::forward_encoded_t`] with the depths of scales `0..scales` only.
    pub fn forward_encoded_scales_t(&self, x: &Tensor, train: bool, scales: usize) -> DepthOutputs {
        let feats = self.encoder.forward_t(x, train);
        let dec = self.decoder.forward_scales(&feats, scales);
        let attention = self.attention.as_ref().map(|a| a.forward(&dec.features));
        let (depth_m, disparity) = match (&self.config.output, &self.theta) {
            (DepthOutputKind::SoftplusExp { .. }, Some(theta)) => {
                let scale = theta.exp();
                (dec.raw.iter().map(|r| r.softplus() * &scale).collect(), Vec::new())
            }
            (DepthOutputKind::SigmoidDisparity { min_depth_m, max_depth_m }, _) => {
                let disp: Vec<Tensor> = dec.raw.iter().map(Tensor::sigmoid).collect();
                let depth = disp.iter().map(|d| disp_to_depth_m(d, *min_depth_m, *max_depth_m)).collect();
                (depth, disp)
            }
            (DepthOutputKind::SoftplusExp { .. }, None) => unreachable!("θ is created for SoftplusExp"),
        };
        DepthOutputs { depth_m, disparity, attention }
    }
}

/// monodepth2 `disp_to_depth`: `1/(1/max + (1/min − 1/max)·disp)`.
pub fn disp_to_depth_m(disp: &Tensor, min_depth_m: f64, max_depth_m: f64) -> Tensor {
    let (lo, hi) = (1.0 / max_depth_m, 1.0 / min_depth_m);
    (disp * (hi - lo) + lo).reciprocal()
}

/// Inference (eval mode, no grad): D̂₀ fused with the ground prior where the net has an attention head and
/// `ground_m` is given (paper eq. (3)), clipped to `[min_depth_m, max_depth_m]`. B×1×H×W metres.
pub fn predict_metric_depth(
    net: &DepthNet,
    rgb: &Tensor,
    ground_m: Option<&Tensor>,
    min_depth_m: f64,
    max_depth_m: f64,
) -> Result<Tensor, DepthNetError> {
    if !(min_depth_m > 0.0 && max_depth_m > min_depth_m) {
        return Err(DepthNetError::BadDepthRange { min: min_depth_m, max: max_depth_m });
    }
    tch::no_grad(|| {
        let out = net.f_forward_scales_t(rgb, ground_m, false, 1)?;
        let d0 = out.depth_m[0].shallow_clone();
        let depth = match (&out.attention, ground_m) {
            (Some(a), Some(g)) => f_fuse_with_ground(&d0, a, g)?.0,
            _ => d0,
        };
        Ok(depth.clamp(min_depth_m, max_depth_m).to_kind(Kind::Float))
    })
}
