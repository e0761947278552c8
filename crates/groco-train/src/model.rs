//! The trained model: depth network + pose network + the loss of one training step (the paper's
//! total loss, Sec. 3.2).
//!
//! Networks are pure functions of tensors (groco-nn); this module wires them with the view
//! synthesis and the losses. All parameters live in one `VarStore`: the depth network at the root
//! (keys = GroCo's `encoder.pth` / `depth.pth` keys) and the pose network under `pose_encoder.` and
//! `pose.` (keys = Monodepth2's `pose_encoder.pth` / `pose.pth` keys behind that prefix).

use groco_nn::depth_net::{DepthNet, DepthNetConfig, DepthOutputKind, DepthOutputs, THETA_GROUP};
use groco_nn::geometry::{intrinsics_tensor, inv_intrinsics_tensor, transformation_from_parameters};
use groco_nn::losses::{
    disp_from_depth, edge_aware_smoothness, edge_aware_smoothness_with, identity_noise_like, loss_const,
    loss_const_relative, loss_reg, min_reprojection, photometric_error_to, upsample_to, LossError, PhotometricTarget,
    SmoothnessWeights,
};
use groco_nn::photometric_fused::{min_reprojection_loss_fused, photometric_error_fused, FusedTarget};
use groco_nn::pose_net::{PoseNet, PoseNetConfig};
use groco_nn::warp::warp_image;
use tch::{nn, Device, Kind, Tensor};

use crate::config::{ConstForm, LossConfig, ModelConfig, ModelKind, SmoothOn};

/// Parameter group of the pose network (θ is [`THETA_GROUP`], everything else group 0).
pub const POSE_GROUP: usize = 2;

/// Errors of a model step.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model input: {0}")]
    Input(String),
    #[error("tensor op failed in {stage}: {message}")]
    Op { stage: &'static str, message: String },
}

fn op<E: std::fmt::Display>(stage: &'static str) -> impl Fn(E) -> ModelError {
    move |e| ModelError::Op { stage, message: e.to_string() }
}

/// One batch as tensors on the model's device. `images[i]` / `images_aug[i]` belong to
/// `frame_offsets[i]`; offset 0 (the target) must be present, plus at least one source.
pub struct ModelBatch {
    pub frame_offsets: Vec<i32>,
    /// Un-augmented frames `B×3×H×W` in [0, 1] (the photometric loss compares these).
    pub images: Vec<Tensor>,
    /// Colour-jittered frames fed to the networks.
    pub images_aug: Vec<Tensor>,
    /// Ground prior `B×1×H×W` in metres, 0 = no ground (already zeroed beyond its maximum).
    pub ground_m: Tensor,
    /// Network-resolution intrinsics `B×3×3` and inverses.
    pub k: Tensor,
    pub inv_k: Tensor,
    /// Per-sample attention proportion τ, `B`.
    pub tau: Tensor,
}

impl ModelBatch {
    /// Builds the tensors of a data-pipeline batch.
    pub fn from_batch(
        batch: &groco_core::dataset::Batch,
        frame_offsets: &[i32],
        device: Device,
    ) -> Result<Self, ModelError> {
        let (b, h, w) = (batch.batch_size as i64, batch.height as i64, batch.width as i64);
        let nf = frame_offsets.len();
        if batch.frames != nf {
            return Err(ModelError::Input(format!(
                "batch has {} frames, frame_offsets {:?}",
                batch.frames, frame_offsets
            )));
        }
        let frame_len = (b * 3 * h * w) as usize;
        if batch.images.len() != nf * frame_len || batch.images_aug.len() != nf * frame_len {
            return Err(ModelError::Input(format!(
                "batch images hold {} / {} values, expected {} frames x {frame_len}",
                batch.images.len(),
                batch.images_aug.len(),
                nf
            )));
        }
        let frames = |data: &[f32]| -> Vec<Tensor> {
            (0..nf)
                .map(|i| {
                    Tensor::from_slice(&data[i * frame_len..(i + 1) * frame_len]).view([b, 3, h, w]).to_device(device)
                })
                .collect()
        };
        let ground_m = Tensor::from_slice(&batch.ground_m).view([b, 1, h, w]).to_device(device);
        let opts = (Kind::Float, device);
        let k = intrinsics_tensor(&batch.intrinsics, opts).map_err(op("intrinsics"))?;
        let inv_k = inv_intrinsics_tensor(&batch.intrinsics, opts).map_err(op("intrinsics"))?;
        Ok(ModelBatch {
            frame_offsets: frame_offsets.to_vec(),
            images: frames(&batch.images),
            images_aug: frames(&batch.images_aug),
            ground_m,
            k,
            inv_k,
            tau: Tensor::from_slice(&batch.tau).to_device(device),
        })
    }

    fn index_of(&self, offset: i32) -> Option<usize> {
        self.frame_offsets.iter().position(|&o| o == offset)
    }
}

/// Scalar values of one step, for logs and the NaN diagnosis.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LossTerms {
    pub total: f64,
    pub photometric: f64,
    pub smoothness: f64,
    pub loss_const: f64,
    pub loss_reg: f64,
    pub ground_warp: f64,
    pub ground_warp_weight: f64,
    pub mean_attention: f64,
    pub theta: f64,
    /// Mean |t| of the predicted frame-to-frame translation (metres once the scale is metric).
    pub pose_translation_m: f64,
    /// Fraction of pixels where an identity (unwarped) error won the minimum: automasked.
    pub automasked: f64,
}

impl LossTerms {
    /// Number of terms (the length of [`LossTerms::to_vec`]).
    pub const LEN: usize = 11;

    /// The terms in declaration order (to average them over ranks).
    pub fn to_vec(&self) -> Vec<f64> {
        vec![
            self.total,
            self.photometric,
            self.smoothness,
            self.loss_const,
            self.loss_reg,
            self.ground_warp,
            self.ground_warp_weight,
            self.mean_attention,
            self.theta,
            self.pose_translation_m,
            self.automasked,
        ]
    }

    /// The inverse of [`LossTerms::to_vec`].
    pub fn from_slice(v: &[f64]) -> Self {
        LossTerms {
            total: v[0],
            photometric: v[1],
            smoothness: v[2],
            loss_const: v[3],
            loss_reg: v[4],
            ground_warp: v[5],
            ground_warp_weight: v[6],
            mean_attention: v[7],
            theta: v[8],
            pose_translation_m: v[9],
            automasked: v[10],
        }
    }

    /// The first non-finite term, by name.
    pub fn first_non_finite(&self) -> Option<(&'static str, f64)> {
        [
            ("photometric", self.photometric),
            ("smoothness", self.smoothness),
            ("loss_const", self.loss_const),
            ("loss_reg", self.loss_reg),
            ("ground_warp", self.ground_warp),
            ("total", self.total),
        ]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
    }
}

/// Outputs of one training forward that the trainer may log as images.
pub struct StepOutputs {
    pub depth_fused_m: Tensor,
    pub attention: Option<Tensor>,
}

/// Depth + pose networks with their losses.
pub struct Model {
    pub kind: ModelKind,
    pub vs: nn::VarStore,
    pub depth: DepthNet,
    pub pose: PoseNet,
    pub model_cfg: ModelConfig,
    pub loss_cfg: LossConfig,
    pub max_ground_depth_m: f64,
    /// Convolution weights and the networks' inputs in channels-last (NHWC) memory order, set by
    /// [`Model::use_channels_last`] (training) or [`Model::prepare_for_inference`].
    channels_last: bool,
    /// Photometric losses through `groco_nn::photometric_fused` where it supports the tensors
    /// (CPU float32), libtorch's ops otherwise or when false (`train.fused_photometric`).
    pub fused_photometric: bool,
}

/// The same tensor (same shape, same values) stored channels-last (NHWC strides), which
/// libtorch's CPU convolutions (oneDNN) run faster; other ops keep the layout.
pub fn to_channels_last(t: &Tensor) -> Tensor {
    t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// The target frame prepared for the step's photometric comparisons: for the fused CPU pass (when
/// enabled and supported) and, only once some comparison falls back to them, for libtorch's ops.
struct PhotoTargets<'a> {
    image: &'a Tensor,
    fused: Option<FusedTarget>,
    libtorch: std::cell::OnceCell<PhotometricTarget<'a>>,
}

impl<'a> PhotoTargets<'a> {
    fn new(image: &'a Tensor, fused: bool) -> Self {
        let fused = if fused { FusedTarget::new(image) } else { None };
        PhotoTargets { image, fused, libtorch: std::cell::OnceCell::new() }
    }

    /// libtorch's target statistics, computed on first use.
    fn libtorch(&self) -> Result<&PhotometricTarget<'a>, LossError> {
        if let Some(t) = self.libtorch.get() {
            return Ok(t);
        }
        let t = PhotometricTarget::new(self.image)?;
        Ok(self.libtorch.get_or_init(|| t))
    }

    /// `pe(source, target)` without gradient (the identity errors of auto-masking).
    fn identity_error(&self, source: &Tensor, ssim_weight: f64) -> Result<Tensor, LossError> {
        match self.fused.as_ref().and_then(|ft| photometric_error_fused(source, ft, ssim_weight)) {
            Some(e) => Ok(e),
            None => photometric_error_to(source, self.libtorch()?, ssim_weight),
        }
    }
}

/// One scale's photometric loss `Σ_p w_p · min(identity + ε, pe(warped_j, target))` with
/// `w_p = 1/(B·H·W)` (the mean) or `pixel_weight`, and the fraction of auto-masked pixels: through
/// the fused CPU pass where it supports the tensors, else libtorch's ops.
fn min_reprojection_loss(
    warped: &[Tensor],
    targets: &PhotoTargets,
    lc: &LossConfig,
    identity: &[Tensor],
    noise: Option<&Tensor>,
    pixel_weight: Option<&Tensor>,
) -> Result<(Tensor, f64), LossError> {
    let id = if lc.automask { identity } else { &[] };
    let noise = if id.is_empty() { None } else { noise };
    if let Some(r) = targets
        .fused
        .as_ref()
        .and_then(|ft| min_reprojection_loss_fused(warped, ft, lc.ssim_weight, id, noise, pixel_weight))
    {
        return Ok((r.loss, r.identity_fraction));
    }
    let reproj: Vec<Tensor> = warped
        .iter()
        .map(|w| photometric_error_to(w, targets.libtorch()?, lc.ssim_weight))
        .collect::<Result<_, _>>()?;
    let mr = min_reprojection(&reproj, (!id.is_empty()).then_some(id), noise)?;
    let fraction = mr.identity_selected.to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
    let loss = match pixel_weight {
        Some(w) => (mr.loss_per_pixel * w).sum(Kind::Float),
        None => mr.loss_per_pixel.mean(Kind::Float),
    };
    Ok((loss, fraction))
}

impl Model {
    /// Builds freshly initialised networks on `device` (call `tch::manual_seed` before for
    /// reproducible initial weights).
    pub fn new(
        model_cfg: &ModelConfig,
        loss_cfg: &LossConfig,
        max_ground_depth_m: f64,
        device: Device,
    ) -> Result<Self, ModelError> {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let depth_cfg = depth_net_config(model_cfg);
        let depth = DepthNet::new(&root, &depth_cfg).map_err(op("depth network"))?;
        let pose_root = root.set_group(POSE_GROUP);
        let pose_cfg = PoseNetConfig {
            encoder: model_cfg.pose_encoder.resnet(),
            width_mult: model_cfg.pose_width_mult,
            num_input_frames: 2,
            rotation_scale: model_cfg.rotation_scale,
            translation_scale: model_cfg.translation_scale,
        };
        let pose = PoseNet::new(&(&pose_root / "pose_encoder"), &(&pose_root / "pose"), &pose_cfg)
            .map_err(op("pose network"))?;
        Ok(Model {
            kind: model_cfg.kind,
            vs,
            depth,
            pose,
            model_cfg: model_cfg.clone(),
            loss_cfg: loss_cfg.clone(),
            max_ground_depth_m,
            channels_last: false,
            fused_photometric: true,
        })
    }

    /// Loads torchvision-layout ImageNet weights into both encoders (ground channel of the depth
    /// encoder's conv1 set to 0, the pose encoder's conv1 = [W, W]/2).
    /// ImageNet weights (torchvision layout) into the depth encoder and / or the pose encoder.
    pub fn load_imagenet(
        &self,
        depth: Option<&std::path::Path>,
        pose: Option<&std::path::Path>,
    ) -> Result<(), ModelError> {
        if let Some(p) = depth {
            groco_nn::weights::load_imagenet_encoder(self.depth.encoder(), p)
                .map_err(op("model.pretrained (depth encoder)"))?;
        }
        if let Some(p) = pose {
            groco_nn::weights::load_imagenet_encoder(self.pose.encoder(), p)
                .map_err(op("pose encoder ImageNet weights"))?;
        }
        Ok(())
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    fn ground_input<'a>(&self, ground_m: &'a Tensor) -> Option<&'a Tensor> {
        match self.kind {
            ModelKind::Groco => Some(ground_m),
            ModelKind::Monodepth2 => None,
        }
    }

    /// Depth-network forward on the target frame.
    pub fn depth_forward(&self, rgb: &Tensor, ground_m: &Tensor, train: bool) -> DepthOutputs {
        let (rgb, ground_m) = (self.net_input(rgb), self.net_input(ground_m));
        self.depth.forward_t(&rgb, self.ground_input(&ground_m), train)
    }

    /// A network input in the networks' memory order: channels-last after
    /// [`Model::use_channels_last`], else the tensor itself. Same shape and values either way.
    fn net_input(&self, t: &Tensor) -> Tensor {
        if self.channels_last {
            to_channels_last(t)
        } else {
            t.shallow_clone()
        }
    }

    /// Stores every 4-D weight channels-last and feeds the networks channels-last inputs, for faster
    /// CPU training with oneDNN: the same network (values to float rounding; checkpoints are
    /// written in the usual order). Call before creating the optimiser, so its state takes the same
    /// layout.
    pub fn use_channels_last(&mut self) {
        tch::no_grad(|| {
            for (_, mut v) in self.vs.variables() {
                if v.dim() == 4 {
                    let t = to_channels_last(&v);
                    v.set_data(&t);
                }
            }
        });
        self.channels_last = true;
    }

    /// Whether the weights and network inputs are channels-last ([`Model::use_channels_last`]).
    pub fn is_channels_last(&self) -> bool {
        self.channels_last
    }

    /// Full-resolution depth at scale `s`: fused with the ground for GroCo (the paper's ground
    /// attention, Sec. 3.1: `D_s = (1−α')·up(D̂_s) + α'·G`), upsampled for the baseline.
    /// Returns (depth, α').
    fn depth_at_scale(
        &self,
        out: &DepthOutputs,
        s: usize,
        ground_m: &Tensor,
    ) -> Result<(Tensor, Option<Tensor>), ModelError> {
        let (h, w) = (ground_m.size()[2], ground_m.size()[3]);
        let up = upsample_to(&out.depth_m[s], h, w).map_err(op("upsample"))?;
        match (&out.attention, self.kind) {
            (Some(alpha), ModelKind::Groco) => {
                let mask = ground_m.gt(0.0).to_kind(alpha.kind());
                let alpha_m = alpha * mask;
                let fused = (1.0 - &alpha_m) * &up + &alpha_m * ground_m;
                Ok((fused, Some(alpha_m)))
            }
            _ => Ok((up, None)),
        }
    }

    /// Stores every 4-D weight channels-last, makes [`Model::predict`] feed channels-last inputs,
    /// folds the encoder's BatchNorms into its convolutions and packs every depth-network convolution
    /// for oneDNN (CPU; fused ReLUs and residual adds): faster CPU inference (docs/speed.md), same
    /// values to float rounding. Call after the weights are loaded, for evaluation and inference only
    /// (training ignores the folded and packed copies).
    pub fn prepare_for_inference(&mut self) {
        self.prepare_for_inference_with(true);
    }

    /// [`Model::prepare_for_inference`], packing the convolutions only if `prepack` (A/B benchmarks).
    pub fn prepare_for_inference_with(&mut self, prepack: bool) {
        self.use_channels_last();
        if prepack {
            self.depth.prepack_for_inference();
        } else {
            self.depth.fold_batch_norm();
        }
    }

    /// Metric depth for evaluation and inference: the fused scale-0 depth (paper Sec. 3.1) clipped
    /// to [min_m, max_m], and the masked attention α'.
    pub fn predict(
        &self,
        rgb: &Tensor,
        ground_m: &Tensor,
        min_m: f64,
        max_m: f64,
    ) -> Result<(Tensor, Option<Tensor>), ModelError> {
        tch::no_grad(|| {
            let (rgb, ground_m) = (&self.net_input(rgb), &self.net_input(ground_m));
            // Scale 0 only: the coarser outputs are not used for inference.
            let out = self.depth.forward_scales_t(rgb, self.ground_input(ground_m), false, 1);
            let (d, a) = self.depth_at_scale(&out, 0, ground_m)?;
            Ok((d.clamp(min_m, max_m), a))
        })
    }

    /// Poses `cam_T_cam(0→f)` for every source offset, predicted from the augmented frames in
    /// temporal order. Returns the matrices and the mean |t|.
    fn poses(&self, batch: &ModelBatch, train: bool) -> Result<(Vec<(usize, Tensor)>, Tensor), ModelError> {
        let t0 = batch.index_of(0).ok_or_else(|| ModelError::Input("frame offset 0 (target) missing".into()))?;
        let mut out = Vec::new();
        let mut t_norms = Vec::new();
        let frames: Vec<Tensor> = batch.images_aug.iter().map(|t| self.net_input(t)).collect();
        for (i, &f) in batch.frame_offsets.iter().enumerate() {
            if f == 0 {
                continue;
            }
            let (a, b) = if f < 0 { (i, t0) } else { (t0, i) };
            let (axisangle, translation) = self.pose.forward_t(&frames[a], &frames[b], train);
            t_norms.push(translation.norm_scalaropt_dim(2.0, [1i64].as_slice(), false).mean(Kind::Float));
            let m = transformation_from_parameters(&axisangle, &translation, f < 0).map_err(op("pose matrix"))?;
            out.push((i, m));
        }
        if out.is_empty() {
            return Err(ModelError::Input("no source frame (frame_offsets has only 0)".into()));
        }
        let t_mean = Tensor::stack(&t_norms, 0).mean(Kind::Float);
        Ok((out, t_mean))
    }

    /// One training forward: the total loss (paper Sec. 3.2; a scalar with gradients) and its terms.
    pub fn step_loss(
        &self,
        batch: &ModelBatch,
        step: u64,
        train: bool,
    ) -> Result<(Tensor, LossTerms, StepOutputs), ModelError> {
        let lc = &self.loss_cfg;
        let t0 = batch.index_of(0).ok_or_else(|| ModelError::Input("frame offset 0 (target) missing".into()))?;
        let target = &batch.images[t0];
        let out = self.depth_forward(&batch.images_aug[t0], &batch.ground_m, train);
        if out.depth_m.len() < lc.scales {
            return Err(ModelError::Input(format!(
                "network gives {} scales, loss wants {}",
                out.depth_m.len(),
                lc.scales
            )));
        }
        let (poses, t_mean) = self.poses(batch, train)?;
        // The target's SSIM statistics, shared by every photometric error of the step.
        let targets = PhotoTargets::new(target, self.fused_photometric);

        // Identity reprojection errors (automasking), shared by every scale.
        let identity: Vec<Tensor> = if lc.automask {
            poses
                .iter()
                .map(|(i, _)| targets.identity_error(&batch.images[*i], lc.ssim_weight))
                .collect::<Result<_, _>>()
                .map_err(op("identity error"))?
        } else {
            Vec::new()
        };
        let noise = if lc.automask { Some(identity_noise_like(&identity).map_err(op("noise"))?) } else { None };
        let main_poses: Vec<(usize, Tensor)> = if step < lc.detach_pose_steps {
            poses.iter().map(|(i, m)| (*i, m.detach())).collect()
        } else {
            poses.iter().map(|(i, m)| (*i, m.shallow_clone())).collect()
        };

        let mut photo_sum = Tensor::zeros([], (Kind::Float, self.device()));
        let mut smooth_sum = Tensor::zeros([], (Kind::Float, self.device()));
        let mut const_sum = Tensor::zeros([], (Kind::Float, self.device()));
        let mut automasked = 0.0;
        // The target's edge weights, shared by the four full-resolution smoothness terms.
        let smooth_w = match lc.smooth_on {
            SmoothOn::Fused => Some(SmoothnessWeights::new(target).map_err(op("smoothness"))?),
            SmoothOn::Native => None,
        };
        let mut fused0 = None;
        let mut alpha0 = None;
        for s in 0..lc.scales {
            let (d_s, alpha_m) = self.depth_at_scale(&out, s, &batch.ground_m)?;
            let d_warp = d_s.clamp(lc.warp_min_depth_m, lc.warp_max_depth_m);
            let mut warped = Vec::with_capacity(main_poses.len());
            for (i, m) in &main_poses {
                warped.push(warp_image(&batch.images[*i], &d_warp, &batch.inv_k, &batch.k, m).map_err(op("warp"))?);
            }
            let (photo_s, automasked_s) = min_reprojection_loss(&warped, &targets, lc, &identity, noise.as_ref(), None)
                .map_err(op("photometric"))?;
            photo_sum = photo_sum + photo_s;
            if s == 0 {
                automasked = automasked_s;
            }
            let scale_w = 1.0 / (1u32 << s) as f64;
            let sm = match (lc.smooth_on, self.kind) {
                (SmoothOn::Fused, _) => {
                    edge_aware_smoothness_with(&disp_from_depth(&d_s), smooth_w.as_ref().expect("fused weights"))
                }
                (SmoothOn::Native, _) => {
                    let disp = if out.disparity.len() > s {
                        out.disparity[s].shallow_clone()
                    } else {
                        disp_from_depth(&out.depth_m[s])
                    };
                    let (hs, ws) = (disp.size()[2], disp.size()[3]);
                    let img = target.upsample_bilinear2d([hs, ws], false, None, None);
                    edge_aware_smoothness(&disp, &img)
                }
            }
            .map_err(op("smoothness"))?;
            smooth_sum = smooth_sum + sm * scale_w;
            if let Some(a) = &alpha_m {
                if lc.const_per_scale || s == 0 {
                    let d =
                        if lc.const_detach_depth { out.depth_m[s].detach() } else { out.depth_m[s].shallow_clone() };
                    let c = match lc.const_form {
                        ConstForm::Absolute => loss_const(a, &d, &batch.ground_m),
                        ConstForm::Relative => loss_const_relative(a, &d, &batch.ground_m, lc.const_tolerance),
                    }
                    .map_err(op("loss_const"))?;
                    const_sum = const_sum + c;
                }
            }
            if s == 0 {
                fused0 = Some(d_s.detach());
                alpha0 = alpha_m.as_ref().map(|a| a.shallow_clone());
            }
        }
        let n = lc.scales as f64;
        let photo = photo_sum / n;
        let smooth = smooth_sum / n;
        let constv = if lc.const_per_scale { const_sum / n } else { const_sum };
        let mut total = &photo + &smooth * lc.smoothness;
        let mut terms = LossTerms::default();
        if self.kind == ModelKind::Groco {
            let alpha_m =
                alpha0.as_ref().ok_or_else(|| ModelError::Input("GroCo model produced no attention".into()))?;
            let reg = loss_reg(alpha_m, &batch.tau).map_err(op("loss_reg"))?;
            total = total + &constv * lc.lambda_const + &reg * lc.lambda_reg;
            terms.loss_const = constv.double_value(&[]);
            terms.loss_reg = reg.double_value(&[]);
            terms.mean_attention = alpha_m.mean(Kind::Float).double_value(&[]);
        }
        let gw_weight = lc.ground_warp_at(step);
        if gw_weight > 0.0 {
            let gw = self.ground_warp_loss(batch, &targets, &poses, &identity, noise.as_ref())?;
            terms.ground_warp = gw.double_value(&[]);
            total = total + gw * gw_weight;
        }
        terms.ground_warp_weight = gw_weight;
        terms.total = total.double_value(&[]);
        terms.photometric = photo.double_value(&[]);
        terms.smoothness = smooth.double_value(&[]);
        terms.theta = self.depth.theta().map(|t| t.double_value(&[])).unwrap_or(f64::NAN);
        terms.pose_translation_m = t_mean.double_value(&[]);
        terms.automasked = automasked;
        let outputs = StepOutputs { depth_fused_m: fused0.expect("scale 0"), attention: alpha0.map(|a| a.detach()) };
        Ok((total, terms, outputs))
    }

    /// groco's ground-homography pose loss: the per-pixel minimum photometric error of the
    /// sources warped with the ground prior G as depth (a plane-induced homography, metric because
    /// G is), averaged over valid ground pixels. Only the pose receives gradients. Cars and other
    /// objects standing on the road violate the plane; the per-pixel minimum and automasking limit
    /// their pull, as they do for moving objects in the main loss.
    fn ground_warp_loss(
        &self,
        batch: &ModelBatch,
        targets: &PhotoTargets,
        poses: &[(usize, Tensor)],
        identity: &[Tensor],
        noise: Option<&Tensor>,
    ) -> Result<Tensor, ModelError> {
        let lc = &self.loss_cfg;
        let valid = batch.ground_m.gt(0.0).to_kind(Kind::Float);
        let depth = &batch.ground_m * &valid + (1.0 - &valid) * 10.0;
        let mut warped = Vec::new();
        for (i, m) in poses {
            warped.push(warp_image(&batch.images[*i], &depth, &batch.inv_k, &batch.k, m).map_err(op("ground warp"))?);
        }
        // The mean over valid ground pixels as per-pixel weights valid/n.
        let weight = &valid / valid.sum(Kind::Float).clamp_min(1.0);
        let (loss, _) =
            min_reprojection_loss(&warped, targets, lc, identity, noise, Some(&weight)).map_err(op("ground warp"))?;
        Ok(loss)
    }

    /// Sets θ so that the median of the initial scale-0 depth D̂₀ over valid ground pixels equals the
    /// median of the ground prior there (`theta_init = "median_ground"`). Returns the new θ.
    pub fn init_theta_from_ground(&self, batch: &ModelBatch) -> Option<f64> {
        let theta = self.depth.theta()?;
        let t0 = batch.index_of(0)?;
        let ratio = tch::no_grad(|| {
            let out = self.depth_forward(&batch.images_aug[t0], &batch.ground_m, false);
            let (h, w) = (batch.ground_m.size()[2], batch.ground_m.size()[3]);
            let d = upsample_to(&out.depth_m[0], h, w).ok()?;
            let mask = batch.ground_m.gt(0.0);
            let g = batch.ground_m.masked_select(&mask);
            let p = d.masked_select(&mask);
            if g.numel() == 0 {
                return None;
            }
            Some(g.median().double_value(&[]) / p.median().double_value(&[]))
        })?;
        if !(ratio.is_finite() && ratio > 0.0) {
            return None;
        }
        let new = theta.double_value(&[]) + ratio.ln();
        let mut t = theta;
        tch::no_grad(|| {
            let _ = t.fill_(new);
        });
        Some(new)
    }
}

/// The depth-network configuration of a model config.
pub fn depth_net_config(m: &ModelConfig) -> DepthNetConfig {
    let theta_init = match &m.theta_init {
        crate::config::ThetaInit::Value(v) => *v,
        crate::config::ThetaInit::Named(_) => 3.5,
    };
    match m.kind {
        ModelKind::Groco => DepthNetConfig {
            encoder: m.encoder.resnet(),
            width_mult: m.width_mult,
            ground_input: true,
            output: DepthOutputKind::SoftplusExp { theta_init },
            attention: true,
        },
        ModelKind::Monodepth2 => DepthNetConfig {
            encoder: m.encoder.resnet(),
            width_mult: m.width_mult,
            ground_input: false,
            output: DepthOutputKind::SigmoidDisparity { min_depth_m: m.min_depth_m, max_depth_m: m.max_depth_m },
            attention: false,
        },
    }
}

/// Learning-rate group ids used by the trainer: (group, which) pairs.
pub const GROUPS: [(usize, &str); 3] = [(0, "depth"), (THETA_GROUP, "theta"), (POSE_GROUP, "pose")];
