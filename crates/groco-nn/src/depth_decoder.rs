//! monodepth2 `DepthDecoder` (paper §4.1): reflection-padded 3×3 convs with bias, ELU, nearest ×2
//! upsampling, encoder skips; per-scale outputs s = 0..3.
//!
//! Module paths equal monodepth2/GroCo `depth.pth` keys: the ConvBlocks and output convs live in the
//! `decoder` ModuleList in the order of monodepth2's OrderedDict: `decoder.{2·(4−i)+j}.conv.conv.*` for
//! `upconv(i, j)` (i = 4..0, j = 0, 1) and `decoder.{10+s}.conv.*` for `outconv(s)`.

use tch::nn;
use tch::Tensor;

use crate::prepacked_conv::{self, PrepackedConv};

/// Decoder widths `num_ch_dec` (monodepth2), feat_0..feat_4.
pub const NUM_CH_DEC: [i64; 5] = [16, 32, 64, 128, 256];

/// Number of output scales (s = 0..3, scale s at H/2^s × W/2^s).
pub const NUM_SCALES: usize = 4;

/// A conv with PyTorch's default `nn.Conv2d` init: weight and bias U(±1/√fan_in)
/// (kaiming_uniform with a = √5), zero padding `padding`.
pub(crate) fn torch_default_conv2d(p: nn::Path, cin: i64, cout: i64, k: i64, padding: i64) -> nn::Conv2D {
    let bound = 1.0 / ((cin * k * k) as f64).sqrt();
    let cfg = nn::ConvConfig {
        padding,
        bias: true,
        ws_init: nn::Init::Uniform { lo: -bound, up: bound },
        bs_init: nn::Init::Uniform { lo: -bound, up: bound },
        ..Default::default()
    };
    nn::conv2d(p, cin, cout, k, cfg)
}

/// monodepth2 `Conv3x3`: ReflectionPad2d(1) + Conv2d(k=3, bias), the conv at `p/"conv"`.
#[derive(Debug)]
pub struct Conv3x3 {
    conv: nn::Conv2D,
    /// The conv packed for oneDNN CPU inference ([`Conv3x3::prepack_for_inference`]).
    packed: Option<PrepackedConv>,
}

impl Conv3x3 {
    /// Builds the conv at `p/"conv"` (PyTorch default init).
    pub fn new(p: &nn::Path, cin: i64, cout: i64) -> Self {
        Conv3x3 { conv: torch_default_conv2d(p / "conv", cin, cout, 3, 0), packed: None }
    }

    /// Reflection pad by 1, then the 3×3 conv.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        prepacked_conv::apply(&x.reflection_pad2d([1, 1, 1, 1]), &self.conv, self.packed.as_ref())
    }

    /// Packs the conv's current weight for forwards without gradient on the CPU
    /// ([`crate::prepacked_conv`]); later weight changes are not seen by them.
    pub fn prepack_for_inference(&mut self) {
        self.packed = PrepackedConv::from_conv(&self.conv, 1, 0);
    }
}

/// What the decoder computes.
#[derive(Debug)]
pub struct DecoderOutputs {
    /// Raw (pre-activation) output conv of scale s = 0..3, B×1×H/2^s×W/2^s.
    pub raw: Vec<Tensor>,
    /// The five decoder features in the attention head's order: feat_4 (H/16), feat_3, feat_2, feat_1,
    /// feat_0 (full resolution).
    pub features: Vec<Tensor>,
}

/// The monodepth2 depth decoder.
#[derive(Debug)]
pub struct DepthDecoder {
    /// `upconvs[k]` = ConvBlock `decoder.k` for k = 2·(4−i)+j.
    upconvs: Vec<Conv3x3>,
    /// `outconvs[s]` = `decoder.{10+s}`.
    outconvs: Vec<Conv3x3>,
}

impl DepthDecoder {
    /// Builds the decoder under `p/"decoder"`; `p` is the depth-net root (so keys are `decoder.0.conv.conv.weight`).
    pub fn new(p: &nn::Path, num_ch_enc: [i64; 5]) -> Self {
        let d = p / "decoder";
        let mut upconvs = Vec::with_capacity(10);
        for i in (0..5usize).rev() {
            let cin = if i == 4 { num_ch_enc[4] } else { NUM_CH_DEC[i + 1] };
            let k = upconvs.len();
            upconvs.push(Conv3x3::new(&(&d / k / "conv"), cin, NUM_CH_DEC[i]));
            let cin = NUM_CH_DEC[i] + if i > 0 { num_ch_enc[i - 1] } else { 0 };
            let k = upconvs.len();
            upconvs.push(Conv3x3::new(&(&d / k / "conv"), cin, NUM_CH_DEC[i]));
        }
        let outconvs = (0..NUM_SCALES).map(|s| Conv3x3::new(&(&d / (10 + s)), NUM_CH_DEC[s], 1)).collect();
        DepthDecoder { upconvs, outconvs }
    }

    /// Packs every conv for CPU inference ([`Conv3x3::prepack_for_inference`]).
    pub fn prepack_for_inference(&mut self) {
        self.upconvs.iter_mut().chain(&mut self.outconvs).for_each(Conv3x3::prepack_for_inference);
    }

    /// Decodes the encoder features f0..f4 (monodepth2's `forward` loop i = 4..0), all [`NUM_SCALES`] outputs.
    pub fn forward(&self, feats: &[Tensor]) -> DecoderOutputs {
        self.forward_scales(feats, NUM_SCALES)
    }

    /// [`DepthDecoder::forward`] computing only the output convs of scales `0..scales` (inference
    /// needs scale 0 alone; the features are the same). `scales` is clamped to 1..=[`NUM_SCALES`].
    pub fn forward_scales(&self, feats: &[Tensor], scales: usize) -> DecoderOutputs {
        let scales = scales.clamp(1, NUM_SCALES);
        let mut x = feats[4].shallow_clone();
        let mut features = Vec::with_capacity(5);
        let mut raw: Vec<Option<Tensor>> = (0..scales).map(|_| None).collect();
        for (step, i) in (0..5usize).rev().enumerate() {
            x = self.upconvs[2 * step].forward(&x).elu_();
            let (h, w) = (x.size()[2], x.size()[3]);
            x = x.upsample_nearest2d([2 * h, 2 * w], None, None);
            if i > 0 {
                x = Tensor::cat(&[&x, &feats[i - 1]], 1);
            }
            x = self.upconvs[2 * step + 1].forward(&x).elu_();
            if i < scales {
                raw[i] = Some(self.outconvs[i].forward(&x));
            }
            features.push(x.shallow_clone());
        }
        DecoderOutputs { raw: raw.into_iter().map(|t| t.expect("all scales computed")).collect(), features }
    }
}
