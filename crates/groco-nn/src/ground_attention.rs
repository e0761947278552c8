//! GroCo's ground-attention head ("LightNeck", paper §4.1): one full-resolution attention map α from all
//! five decoder features.
//!
//! Keys as GroCo's `depth.pth`: `ground_attn.conv0..conv4.{weight,bias}`, `ground_attn.convfinal.*`
//! (`conv0` reads feat_4 (256 ch), `conv4` reads feat_0 (16 ch)).

use tch::nn;
use tch::Tensor;

use crate::depth_decoder::torch_default_conv2d;
use crate::prepacked_conv::{self, PrepackedConv};

/// Initial bias of the final conv: α ≈ sigmoid(−3) ≈ 0.047 at init.
pub const ATTENTION_FINAL_BIAS_INIT: f64 = -3.0;

/// The attention head.
#[derive(Debug)]
pub struct GroundAttention {
    /// conv0..conv4 (zero padding 1, bias, to `num_ch_dec[0]` channels).
    convs: Vec<nn::Conv2D>,
    convfinal: nn::Conv2D,
    /// conv0..conv4 then convfinal packed for oneDNN CPU inference
    /// ([`GroundAttention::prepack_for_inference`]); empty until then.
    packed: Vec<Option<PrepackedConv>>,
}

impl GroundAttention {
    /// Builds the head at `p` (the caller passes `root/"ground_attn"`); `num_ch_dec` = decoder widths
    /// feat_0..feat_4. PyTorch default init, final bias −3.
    pub fn new(p: &nn::Path, num_ch_dec: [i64; 5]) -> Self {
        let hidden = num_ch_dec[0];
        let convfinal = torch_default_conv2d(p / "convfinal", hidden, 1, 3, 1);
        tch::no_grad(|| {
            if let Some(b) = &convfinal.bs {
                let _ = b.shallow_clone().fill_(ATTENTION_FINAL_BIAS_INIT);
            }
        });
        // conv_k reads x_k = feat_{4-k}, whose width is num_ch_dec[4-k].
        let convs =
            (0..5).map(|k| torch_default_conv2d(p / format!("conv{k}"), num_ch_dec[4 - k], hidden, 3, 1)).collect();
        GroundAttention { convs, convfinal, packed: Vec::new() }
    }

    /// Packs the six convs' current weights for forwards without gradient on the CPU
    /// ([`crate::prepacked_conv`]); later weight changes are not seen by them.
    pub fn prepack_for_inference(&mut self) {
        self.packed = self.convs.iter().chain([&self.convfinal]).map(|c| PrepackedConv::from_conv(c, 1, 1)).collect();
    }

    /// `x.apply(conv k)` (k = 5: convfinal), packed when prepared for inference.
    fn conv(&self, k: usize, x: &Tensor) -> Tensor {
        let conv = if k == 5 { &self.convfinal } else { &self.convs[k] };
        prepacked_conv::apply(x, conv, self.packed.get(k).and_then(Option::as_ref))
    }

    /// α = sigmoid(convfinal(Σ_k up(conv_k(x_k)))), B×1×H×W at the resolution of the last feature.
    /// `features` = [feat_4, feat_3, feat_2, feat_1, feat_0] (as [`crate::depth_decoder::DecoderOutputs`]).
    pub fn forward(&self, features: &[Tensor]) -> Tensor {
        self.logits(features).sigmoid()
    }

    /// The pre-sigmoid attention logits.
    pub fn logits(&self, features: &[Tensor]) -> Tensor {
        let full = &features[4];
        let (h, w) = (full.size()[2], full.size()[3]);
        let mut z = self.conv(4, full);
        if z.requires_grad() {
            // Training: libtorch's ops, in this order (it fixes autograd's order of accumulation).
            for (x, conv) in features[..4].iter().zip(&self.convs[..4]) {
                z += x.apply(conv).upsample_bilinear2d([h, w], true, None, None);
            }
        } else {
            // Inference: on channels-last CPU tensors the upsample-and-add runs as one pass.
            let coarse: Vec<Tensor> = features[..4].iter().enumerate().map(|(k, x)| self.conv(k, x)).collect();
            if !crate::upsample_sum::add_upsampled_bilinear_(&mut z, &coarse) {
                for y in &coarse {
                    z += y.upsample_bilinear2d([h, w], true, None, None);
                }
            }
        }
        self.conv(5, &z)
    }
}
