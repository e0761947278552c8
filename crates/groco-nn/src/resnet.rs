//! torchvision ResNet-18/34/50 encoder (paper §4.1), as GroCo's / monodepth2's `ResnetEncoder`.
//!
//! Module paths equal the PyTorch checkpoint keys: an encoder built at path `p` holds its torchvision
//! ResNet at `p/"encoder"` (`encoder.conv1.weight`, `encoder.bn1.running_mean`,
//! `encoder.layer1.0.conv1.weight`, `encoder.layer2.0.downsample.0.weight`, ...). The unused `fc` layer is
//! not created. ResNet-50 is "v1.5" (stride on the 3×3 conv of the first Bottleneck of layers 2–4).
//! PyTorch's `num_batches_tracked` BN counters are not created either (unused with momentum 0.1);
//! [`crate::weights`] ignores them in files.

use tch::nn;
use tch::Tensor;

use crate::prepacked_conv::{PostOp, PrepackedConv};

/// ResNet depth (number of layers).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum ResnetDepth {
    R18,
    R34,
    R50,
}

impl ResnetDepth {
    /// 18, 34 or 50.
    pub fn num_layers(self) -> u32 {
        match self {
            ResnetDepth::R18 => 18,
            ResnetDepth::R34 => 34,
            ResnetDepth::R50 => 50,
        }
    }

    /// From 18, 34 or 50.
    pub fn from_num_layers(n: u32) -> Result<Self, ResnetError> {
        match n {
            18 => Ok(ResnetDepth::R18),
            34 => Ok(ResnetDepth::R34),
            50 => Ok(ResnetDepth::R50),
            _ => Err(ResnetError::BadNumLayers(n)),
        }
    }

    /// Blocks per stage (torchvision).
    fn blocks(self) -> [usize; 4] {
        match self {
            ResnetDepth::R18 => [2, 2, 2, 2],
            ResnetDepth::R34 | ResnetDepth::R50 => [3, 4, 6, 3],
        }
    }

    /// Bottleneck blocks (expansion 4) instead of basic blocks.
    fn bottleneck(self) -> bool {
        self == ResnetDepth::R50
    }
}

/// Why an encoder could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ResnetError {
    #[error("unsupported ResNet depth {0} (expected 18, 34 or 50)")]
    BadNumLayers(u32),
    #[error("ResNet width_mult must be finite and > 0, got {0}")]
    BadWidthMult(f64),
    #[error("ResNet in_channels must be >= 1, got {0}")]
    BadInChannels(i64),
}

/// Encoder architecture.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResnetEncoderConfig {
    pub depth: ResnetDepth,
    /// Channels of conv1's input: 3 (RGB), 4 (RGB + ground, GroCo), 6 (two frames, pose).
    pub in_channels: i64,
    /// Channel multiplier: 1.0 = torchvision layout (can take ImageNet weights); 0.5 = half width, same keys,
    /// smaller shapes (CPU training).
    pub width_mult: f64,
}

/// `c·width_mult` rounded half away from zero, at least 1 (mirrors `scaled` in tools/ref/nets_ref.py).
pub fn scaled_channels(c: i64, width_mult: f64) -> i64 {
    ((c as f64 * width_mult + 0.5).floor() as i64).max(1)
}

/// torchvision conv init: kaiming_normal_(mode="fan_out", nonlinearity="relu"), no bias.
fn conv_no_bias(p: nn::Path, cin: i64, cout: i64, k: i64, stride: i64, padding: i64) -> nn::Conv2D {
    let cfg = nn::ConvConfig {
        stride,
        padding,
        bias: false,
        ws_init: nn::Init::Kaiming {
            dist: nn::init::NormalOrUniform::Normal,
            fan: nn::init::FanInOut::FanOut,
            non_linearity: nn::init::NonLinearity::ReLU,
        },
        ..Default::default()
    };
    nn::conv2d(p, cin, cout, k, cfg)
}

/// torchvision's BatchNorm ε.
const BN_EPS: f64 = 1e-5;

/// torchvision BN: weight 1, bias 0, momentum 0.1, eps 1e-5.
fn batch_norm(p: nn::Path, c: i64) -> nn::BatchNorm {
    let cfg = nn::BatchNormConfig {
        cudnn_enabled: true,
        eps: BN_EPS,
        momentum: 0.1,
        affine: true,
        ws_init: nn::Init::Const(1.0),
        bs_init: nn::Init::Const(0.0),
    };
    nn::batch_norm2d(p, c, cfg)
}

/// Records the tensors of a conv (`name.weight`) under torchvision-relative keys.
fn record_conv(named: &mut Vec<(String, Tensor)>, name: &str, c: &nn::Conv2D) {
    named.push((format!("{name}.weight"), c.ws.shallow_clone()));
}

/// Records the tensors of a BN layer under torchvision-relative keys.
fn record_bn(named: &mut Vec<(String, Tensor)>, name: &str, b: &nn::BatchNorm) {
    if let Some(w) = &b.ws {
        named.push((format!("{name}.weight"), w.shallow_clone()));
    }
    if let Some(bias) = &b.bs {
        named.push((format!("{name}.bias"), bias.shallow_clone()));
    }
    named.push((format!("{name}.running_mean"), b.running_mean.shallow_clone()));
    named.push((format!("{name}.running_var"), b.running_var.shallow_clone()));
}

/// conv → BN pair (`convN`/`bnN`, or `downsample.0`/`downsample.1`).
#[derive(Debug)]
struct ConvBn {
    conv: nn::Conv2D,
    bn: nn::BatchNorm,
    /// The conv's stride and padding (tch keeps its config private), for the folded forward.
    stride: i64,
    padding: i64,
    /// The pair folded into one convolution for evaluation-mode forwards (weight, bias), set by
    /// [`ResnetEncoder::fold_batch_norm`].
    folded: Option<(Tensor, Tensor)>,
    /// The folded convolution with its weight packed for oneDNN (CPU inference), set by
    /// [`ResnetEncoder::prepack_for_inference`].
    packed: Option<PrepackedConv>,
}

impl ConvBn {
    #[allow(clippy::too_many_arguments)]
    fn new(
        p: &nn::Path,
        prefix: &str,
        conv_name: &str,
        bn_name: &str,
        cin: i64,
        cout: i64,
        k: i64,
        stride: i64,
        named: &mut Vec<(String, Tensor)>,
    ) -> Self {
        let conv = conv_no_bias(p / conv_name, cin, cout, k, stride, k / 2);
        let bn = batch_norm(p / bn_name, cout);
        record_conv(named, &format!("{prefix}.{conv_name}"), &conv);
        record_bn(named, &format!("{prefix}.{bn_name}"), &bn);
        ConvBn { conv, bn, stride, padding: k / 2, folded: None, packed: None }
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        match (&self.folded, train) {
            (Some((w, b)), false) => x.conv2d(w, Some(b), [self.stride; 2], [self.padding; 2], [1, 1], 1),
            _ => x.apply(&self.conv).apply_t(&self.bn, train),
        }
    }

    /// `post(conv_bn(x) [+ other])`: one fused oneDNN call when packed (evaluation mode), else
    /// [`ConvBn::forward_t`], the add and an in-place ReLU.
    fn forward_post(&self, x: &Tensor, train: bool, other: Option<&Tensor>, post: PostOp) -> Tensor {
        if let (Some(p), false) = (&self.packed, train) {
            if let Some(y) = p.try_forward(x, other, post) {
                return y;
            }
        }
        let mut y = self.forward_t(x, train);
        if let Some(o) = other {
            y += o;
        }
        match post {
            PostOp::None => y,
            PostOp::Relu => y.relu_(),
        }
    }

    /// Packs the folded convolution (no-op when not folded or not a CPU float32 weight).
    fn prepack(&mut self) {
        self.packed = self.folded.as_ref().and_then(|(w, b)| PrepackedConv::new(w, Some(b), self.stride, self.padding));
    }

    /// Eval-mode BN after a bias-free conv is the conv with weight `W·γ/√(var+ε)` (per output
    /// channel) and bias `β − γ·mean/√(var+ε)`; the weight keeps the conv weight's memory layout.
    fn fold(&mut self) {
        let bn = &self.bn;
        let inv_std = (&bn.running_var + BN_EPS).rsqrt();
        let gamma = bn.ws.as_ref().map_or_else(|| inv_std.ones_like(), |g| g.shallow_clone());
        let beta = bn.bs.as_ref().map_or_else(|| inv_std.zeros_like(), |b| b.shallow_clone());
        let scale = &gamma * &inv_std;
        let w = &self.conv.ws * scale.view([-1, 1, 1, 1]);
        let b = beta - &bn.running_mean * &scale;
        self.folded = Some((w.detach(), b.detach()));
        // A packed copy of an earlier fold would be stale.
        self.packed = None;
    }
}

/// A torchvision BasicBlock (two 3×3) or Bottleneck (1×1, 3×3 with the stride, 1×1 ×4).
#[derive(Debug)]
struct Block {
    convs: Vec<ConvBn>,
    downsample: Option<ConvBn>,
}

impl Block {
    #[allow(clippy::too_many_arguments)]
    fn new(
        p: &nn::Path,
        prefix: &str,
        bottleneck: bool,
        inplanes: i64,
        planes: i64,
        stride: i64,
        downsample: bool,
        named: &mut Vec<(String, Tensor)>,
    ) -> Self {
        let convs = if bottleneck {
            vec![
                ConvBn::new(p, prefix, "conv1", "bn1", inplanes, planes, 1, 1, named),
                ConvBn::new(p, prefix, "conv2", "bn2", planes, planes, 3, stride, named),
                ConvBn::new(p, prefix, "conv3", "bn3", planes, planes * 4, 1, 1, named),
            ]
        } else {
            vec![
                ConvBn::new(p, prefix, "conv1", "bn1", inplanes, planes, 3, stride, named),
                ConvBn::new(p, prefix, "conv2", "bn2", planes, planes, 3, 1, named),
            ]
        };
        let expansion = if bottleneck { 4 } else { 1 };
        let downsample = downsample.then(|| {
            let d = p / "downsample";
            ConvBn::new(&d, &format!("{prefix}.downsample"), "0", "1", inplanes, planes * expansion, 1, stride, named)
        });
        Block { convs, downsample }
    }

    /// `relu(convs(x) + identity)`; the last conv, the residual add and the ReLU are one oneDNN call
    /// when packed.
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let identity = match &self.downsample {
            Some(d) => d.forward_post(x, train, None, PostOp::None),
            None => x.shallow_clone(),
        };
        let mut out = x.shallow_clone();
        let last = self.convs.len() - 1;
        for (i, c) in self.convs.iter().enumerate() {
            out = if i != last {
                c.forward_post(&out, train, None, PostOp::Relu)
            } else {
                c.forward_post(&out, train, Some(&identity), PostOp::Relu)
            };
        }
        out
    }

    fn convs_mut(&mut self) -> impl Iterator<Item = &mut ConvBn> {
        self.convs.iter_mut().chain(self.downsample.as_mut())
    }
}

/// The ResNet encoder: `forward_t` returns the five features f0..f4 (as monodepth2's `ResnetEncoder.forward`).
#[derive(Debug)]
pub struct ResnetEncoder {
    config: ResnetEncoderConfig,
    stem: ConvBn,
    layers: Vec<Vec<Block>>,
    num_ch_enc: [i64; 5],
    /// Every variable under torchvision-relative keys (`conv1.weight`, `layer1.0.bn1.running_var`, ...).
    named: Vec<(String, Tensor)>,
}

impl ResnetEncoder {
    /// Builds the encoder with its torchvision ResNet at `p/"encoder"` (torchvision init) on `p`'s device.
    pub fn new(p: &nn::Path, cfg: &ResnetEncoderConfig) -> Result<Self, ResnetError> {
        if !(cfg.width_mult.is_finite() && cfg.width_mult > 0.0) {
            return Err(ResnetError::BadWidthMult(cfg.width_mult));
        }
        if cfg.in_channels < 1 {
            return Err(ResnetError::BadInChannels(cfg.in_channels));
        }
        let e = p / "encoder";
        let mut named = Vec::new();
        let w = |c: i64| scaled_channels(c, cfg.width_mult);
        let stem_ch = w(64);
        let conv1 = conv_no_bias(&e / "conv1", cfg.in_channels, stem_ch, 7, 2, 3);
        let bn1 = batch_norm(&e / "bn1", stem_ch);
        record_conv(&mut named, "conv1", &conv1);
        record_bn(&mut named, "bn1", &bn1);
        let stem = ConvBn { conv: conv1, bn: bn1, stride: 2, padding: 3, folded: None, packed: None };
        let bottleneck = cfg.depth.bottleneck();
        let expansion = if bottleneck { 4 } else { 1 };
        let mut inplanes = stem_ch;
        let mut layers = Vec::with_capacity(4);
        let mut num_ch_enc = [stem_ch, 0, 0, 0, 0];
        for (li, (&n_blocks, base)) in cfg.depth.blocks().iter().zip([64, 128, 256, 512]).enumerate() {
            let planes = w(base);
            let stride = if li == 0 { 1 } else { 2 };
            let lp = &e / format!("layer{}", li + 1);
            let mut blocks = Vec::with_capacity(n_blocks);
            for bi in 0..n_blocks {
                let prefix = format!("layer{}.{bi}", li + 1);
                let (s, ds) =
                    if bi == 0 { (stride, stride != 1 || inplanes != planes * expansion) } else { (1, false) };
                blocks.push(Block::new(&(&lp / bi), &prefix, bottleneck, inplanes, planes, s, ds, &mut named));
                inplanes = planes * expansion;
            }
            num_ch_enc[li + 1] = inplanes;
            layers.push(blocks);
        }
        Ok(ResnetEncoder { config: cfg.clone(), stem, layers, num_ch_enc, named })
    }

    /// The five features `[f0 (stride 2), f1 (/4), f2 (/8), f3 (/16), f4 (/32)]` of an ALREADY NORMALISED
    /// input `x` (B×in_channels×H×W, H and W multiples of 32). `train`: BN uses batch statistics and updates
    /// its running stats (momentum 0.1).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Vec<Tensor> {
        let f0 = self.stem.forward_post(x, train, None, PostOp::Relu);
        let mut feats = Vec::with_capacity(5);
        let mut y = f0.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        feats.push(f0);
        for blocks in &self.layers {
            for b in blocks {
                y = b.forward_t(&y, train);
            }
            feats.push(y.shallow_clone());
        }
        feats
    }

    /// Folds every BatchNorm into the convolution before it, for evaluation-mode forwards (training
    /// forwards ignore the folded copies). Call once the weights are final: a later change of the
    /// weights is not seen by evaluation forwards until this is called again.
    pub fn fold_batch_norm(&mut self) {
        tch::no_grad(|| {
            self.stem.fold();
            self.layers.iter_mut().flatten().flat_map(Block::convs_mut).for_each(ConvBn::fold);
        });
    }

    /// Folds the BatchNorms ([`ResnetEncoder::fold_batch_norm`]) and packs every folded convolution
    /// for oneDNN ([`crate::prepacked_conv`]): evaluation forwards without gradient on the CPU then
    /// run each convolution with its ReLU, and each block's last one with the residual add and ReLU,
    /// as one call on a weight reordered once. Same values to float rounding.
    pub fn prepack_for_inference(&mut self) {
        self.fold_batch_norm();
        self.stem.prepack();
        self.layers.iter_mut().flatten().flat_map(Block::convs_mut).for_each(ConvBn::prepack);
    }

    /// Channels of f0..f4: `[64, 64, 128, 256, 512]` (R18/34), `[64, 256, 512, 1024, 2048]` (R50), scaled by
    /// width_mult.
    pub fn num_ch_enc(&self) -> [i64; 5] {
        self.num_ch_enc
    }

    /// The architecture this encoder was built with.
    pub fn config(&self) -> &ResnetEncoderConfig {
        &self.config
    }

    /// Every variable (parameters and BN running stats) under its torchvision key (`conv1.weight`, ...),
    /// i.e. the VarStore key without the `<p>.encoder.` prefix. Used to load ImageNet weights.
    pub fn named_tensors(&self) -> &[(String, Tensor)] {
        &self.named
    }
}
