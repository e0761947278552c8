//! monodepth2 pose network (GroCo's is unreleased): a "separate_resnet" encoder on two frames concatenated on channels
//! + the `PoseDecoder` (squeeze 1×1+ReLU, 3×3+ReLU, 3×3+ReLU, 1×1 to 12, spatial mean, ×scale, pose 0).
//!
//! Keys as monodepth2's `pose_encoder.pth` (`encoder.conv1.weight`, ...) under `encoder_path` and
//! `pose.pth` (`net.0.weight` = squeeze, `net.1` / `net.2` = pose convs, `net.3` = the 12-channel conv)
//! under `decoder_path`; the trainer uses the prefixes `pose_encoder` and `pose`.

use tch::nn;
use tch::Tensor;

use crate::depth_decoder::torch_default_conv2d;
use crate::depth_net::{INPUT_MEAN, INPUT_STD};
use crate::resnet::{ResnetDepth, ResnetEncoder, ResnetEncoderConfig, ResnetError};

/// Pose network architecture.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseNetConfig {
    pub encoder: ResnetDepth,
    pub width_mult: f64,
    /// Frames concatenated on channels; only 2 (monodepth2 "pairs") is supported.
    pub num_input_frames: i64,
    /// Axis-angle output factor (monodepth2: 0.01).
    pub rotation_scale: f64,
    /// Translation output factor (monodepth2: 0.01; the metric configs use 1.0).
    pub translation_scale: f64,
}

impl PoseNetConfig {
    /// monodepth2 defaults: two frames, both scales 0.01.
    pub fn monodepth2(encoder: ResnetDepth, width_mult: f64) -> Self {
        PoseNetConfig { encoder, width_mult, num_input_frames: 2, rotation_scale: 0.01, translation_scale: 0.01 }
    }
}

/// Why a pose net could not be built or run.
#[derive(Debug, thiserror::Error)]
pub enum PoseNetError {
    #[error(transparent)]
    Resnet(#[from] ResnetError),
    #[error("only num_input_frames = 2 is supported, got {0}")]
    BadNumFrames(i64),
    #[error("pose output scales must be finite, got rotation {0}, translation {1}")]
    BadScale(f64, f64),
    #[error("expected two B×3×H×W frames of equal shape (H, W multiples of 32), got {0:?} and {1:?}")]
    BadShape(Vec<i64>, Vec<i64>),
}

/// The pose network.
#[derive(Debug)]
pub struct PoseNet {
    config: PoseNetConfig,
    encoder: ResnetEncoder,
    /// net.0 (squeeze), net.1, net.2, net.3 (12 channels).
    convs: Vec<nn::Conv2D>,
}

impl PoseNet {
    /// Builds the encoder at `encoder_path` (keys `<encoder_path>.encoder.*`, 3·num_input_frames input
    /// channels) and the decoder at `decoder_path` (keys `<decoder_path>.net.{0..3}.*`, PyTorch default init).
    pub fn new(encoder_path: &nn::Path, decoder_path: &nn::Path, cfg: &PoseNetConfig) -> Result<Self, PoseNetError> {
        if cfg.num_input_frames != 2 {
            return Err(PoseNetError::BadNumFrames(cfg.num_input_frames));
        }
        if !(cfg.rotation_scale.is_finite() && cfg.translation_scale.is_finite()) {
            return Err(PoseNetError::BadScale(cfg.rotation_scale, cfg.translation_scale));
        }
        let enc_cfg = ResnetEncoderConfig {
            depth: cfg.encoder,
            in_channels: 3 * cfg.num_input_frames,
            width_mult: cfg.width_mult,
        };
        let encoder = ResnetEncoder::new(encoder_path, &enc_cfg)?;
        let c4 = encoder.num_ch_enc()[4];
        let net = decoder_path / "net";
        let convs = vec![
            torch_default_conv2d(&net / 0, c4, 256, 1, 0),
            torch_default_conv2d(&net / 1, 256, 256, 3, 1),
            torch_default_conv2d(&net / 2, 256, 256, 3, 1),
            torch_default_conv2d(&net / 3, 256, 12, 1, 0),
        ];
        Ok(PoseNet { config: cfg.clone(), encoder, convs })
    }

    /// The architecture.
    pub fn config(&self) -> &PoseNetConfig {
        &self.config
    }

    /// The encoder (e.g. for [`crate::weights::load_imagenet_encoder`]).
    pub fn encoder(&self) -> &ResnetEncoder {
        &self.encoder
    }

    /// `(axisangle B×3, translation B×3)` of the motion between `frame_a` and `frame_b` (B×3×H×W in [0,1],
    /// temporal order). Panics on bad input; see [`PoseNet::f_forward_t`].
    pub fn forward_t(&self, frame_a: &Tensor, frame_b: &Tensor, train: bool) -> (Tensor, Tensor) {
        self.f_forward_t(frame_a, frame_b, train).unwrap_or_else(|e| panic!("PoseNet::forward_t: {e}"))
    }

    /// [`PoseNet::forward_t`] returning an error on bad shapes.
    pub fn f_forward_t(
        &self,
        frame_a: &Tensor,
        frame_b: &Tensor,
        train: bool,
    ) -> Result<(Tensor, Tensor), PoseNetError> {
        let (sa, sb) = (frame_a.size(), frame_b.size());
        if sa != sb || sa.len() != 4 || sa[1] != 3 || sa[2] % 32 != 0 || sa[3] % 32 != 0 || sa[2] == 0 || sa[3] == 0 {
            return Err(PoseNetError::BadShape(sa, sb));
        }
        let x = (Tensor::cat(&[frame_a, frame_b], 1) - INPUT_MEAN) / INPUT_STD;
        let f4 = self.encoder.forward_t(&x, train).pop().expect("five encoder features");
        let mut out = f4;
        for (i, c) in self.convs.iter().enumerate() {
            out = out.apply(c);
            if i < 3 {
                out = out.relu_();
            }
        }
        // mean over W then H (monodepth2 `.mean(3).mean(2)`), view (B, 2, 1, 6), keep pose 0.
        let out = out.mean_dim(3, false, None).mean_dim(2, false, None).view([-1, 2, 1, 6]);
        let pose0 = out.select(1, 0).select(1, 0);
        let axisangle = pose0.narrow(1, 0, 3) * self.config.rotation_scale;
        let translation = pose0.narrow(1, 3, 3) * self.config.translation_scale;
        Ok((axisangle, translation))
    }
}
