//! The depth network as ONNX nodes, read from the variables of groco's `VarStore` by their module
//! paths (GroCo's `encoder.pth` / `depth.pth` keys): the ResNet encoder with every BatchNorm folded
//! into its convolution (as `ResnetEncoder::fold_batch_norm`), the monodepth2 decoder, the
//! ground-attention head and the depth activation, mirroring groco-nn's forward op for op.

use std::collections::HashMap;

use anyhow::{bail, Context, Result};
use groco_nn::depth_decoder::{NUM_CH_DEC, NUM_SCALES};
use groco_nn::resnet::ResnetDepth;
use tch::{Kind, Tensor};

use super::builder::{Attr, Graph};

/// torchvision's BatchNorm ε (groco-nn's `resnet::BN_EPS`).
const BN_EPS: f64 = 1e-5;

/// The depth network's variables by VarStore key, with the file they came from (for messages).
pub struct Weights {
    vars: HashMap<String, Tensor>,
    source: String,
}

impl Weights {
    pub fn new(vars: HashMap<String, Tensor>, source: String) -> Self {
        Weights { vars, source }
    }

    /// The variable `key` as a contiguous CPU float32 tensor.
    fn get(&self, key: &str) -> Result<Tensor> {
        match self.vars.get(key) {
            Some(t) => Ok(t.to_device(tch::Device::Cpu).to_kind(Kind::Float).contiguous()),
            None => bail!("{}: the depth network has no variable '{key}'", self.source),
        }
    }

    fn has(&self, key: &str) -> bool {
        self.vars.contains_key(key)
    }
}

/// Shape and values of a float32 tensor.
fn data(t: &Tensor) -> Result<(Vec<i64>, Vec<f32>)> {
    let v = Vec::<f32>::try_from(t.flatten(0, -1)).context("reading a weight tensor")?;
    Ok((t.size(), v))
}

/// A Conv node with weight `w` (and bias `b`), square kernel, stride and zero padding.
fn conv(g: &mut Graph, x: &str, name: &str, w: &Tensor, b: Option<&Tensor>, stride: i64, pad: i64) -> Result<String> {
    let (wd, wv) = data(w)?;
    let wn = g.init_f32(&format!("{name}.weight"), &wd, &wv);
    let mut inputs = vec![x.to_owned(), wn];
    if let Some(b) = b {
        let (bd, bv) = data(b)?;
        inputs.push(g.init_f32(&format!("{name}.bias"), &bd, &bv));
    }
    let k = wd[2];
    let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
    Ok(g.node(
        "Conv",
        &refs,
        vec![
            ("kernel_shape", Attr::Ints(vec![k, wd[3]])),
            ("strides", Attr::Ints(vec![stride, stride])),
            ("pads", Attr::Ints(vec![pad; 4])),
            ("dilations", Attr::Ints(vec![1, 1])),
            ("group", Attr::Int(1)),
        ],
    ))
}

/// conv `conv_key` followed by BN `bn_key` in evaluation mode, folded into one Conv exactly as
/// groco-nn folds it: `W·γ/√(var+ε)`, bias `β − γ·mean/√(var+ε)` (float32, padding k/2).
fn conv_bn(g: &mut Graph, w: &Weights, x: &str, conv_key: &str, bn_key: &str, stride: i64) -> Result<String> {
    let cw = w.get(&format!("{conv_key}.weight"))?;
    let var = w.get(&format!("{bn_key}.running_var"))?;
    let mean = w.get(&format!("{bn_key}.running_mean"))?;
    let inv_std = (&var + BN_EPS).rsqrt();
    let gamma =
        if w.has(&format!("{bn_key}.weight")) { w.get(&format!("{bn_key}.weight"))? } else { inv_std.ones_like() };
    let beta = if w.has(&format!("{bn_key}.bias")) { w.get(&format!("{bn_key}.bias"))? } else { inv_std.zeros_like() };
    let scale = &gamma * &inv_std;
    let fw = (&cw * scale.view([-1, 1, 1, 1])).contiguous();
    let fb = beta - &mean * &scale;
    let pad = cw.size()[2] / 2;
    conv(g, x, conv_key, &fw, Some(&fb), stride, pad)
}

/// The five encoder features f0..f4 of the normalised input `x` (torchvision ResNet at `encoder.*`).
pub fn encoder(g: &mut Graph, w: &Weights, x: &str, depth: ResnetDepth) -> Result<Vec<String>> {
    let relu = |g: &mut Graph, v: String| g.un("Relu", &v);
    let stem = conv_bn(g, w, x, "encoder.conv1", "encoder.bn1", 2)?;
    let f0 = relu(g, stem);
    let mut y = g.node(
        "MaxPool",
        &[&f0],
        vec![
            ("kernel_shape", Attr::Ints(vec![3, 3])),
            ("strides", Attr::Ints(vec![2, 2])),
            ("pads", Attr::Ints(vec![1; 4])),
        ],
    );
    let mut feats = vec![f0];
    let (blocks, bottleneck) = match depth {
        ResnetDepth::R18 => ([2, 2, 2, 2], false),
        ResnetDepth::R34 => ([3, 4, 6, 3], false),
        ResnetDepth::R50 => ([3, 4, 6, 3], true),
    };
    for (li, &n) in blocks.iter().enumerate() {
        for bi in 0..n {
            let p = format!("encoder.layer{}.{bi}", li + 1);
            let stride = if bi == 0 && li > 0 { 2 } else { 1 };
            let identity = if w.has(&format!("{p}.downsample.0.weight")) {
                conv_bn(g, w, &y, &format!("{p}.downsample.0"), &format!("{p}.downsample.1"), stride)?
            } else {
                y.clone()
            };
            // Bottleneck (v1.5): the stride is on the 3×3 conv2; BasicBlock: on conv1.
            let strides: &[i64] = if bottleneck { &[1, stride, 1] } else { &[stride, 1] };
            let mut out = y.clone();
            for (ci, &s) in strides.iter().enumerate() {
                let c = conv_bn(g, w, &out, &format!("{p}.conv{}", ci + 1), &format!("{p}.bn{}", ci + 1), s)?;
                out = if ci + 1 < strides.len() {
                    relu(g, c)
                } else {
                    let sum = g.bin("Add", &c, &identity);
                    relu(g, sum)
                };
            }
            y = out;
        }
        feats.push(y.clone());
    }
    Ok(feats)
}

/// monodepth2 `Conv3x3` at `key`: reflection pad 1, then the 3×3 conv with bias.
fn conv3x3(g: &mut Graph, w: &Weights, x: &str, key: &str) -> Result<String> {
    let pads = g.init_i64("pads_reflect", &[0, 0, 1, 1, 0, 0, 1, 1]);
    let padded = g.node("Pad", &[x, &pads], vec![("mode", Attr::Str("reflect"))]);
    let (cw, cb) = (w.get(&format!("{key}.weight"))?, w.get(&format!("{key}.bias"))?);
    conv(g, &padded, key, &cw, Some(&cb), 1, 0)
}

/// `Resize` of `x` by `scale` on H and W: `nearest` (torch's `upsample_nearest2d`: asymmetric,
/// floor) or `linear` with align_corners (the attention head's bilinear upsampling).
fn resize(g: &mut Graph, x: &str, scale: f32, linear: bool) -> String {
    let scales = g.init_f32("scales", &[4], &[1.0, 1.0, scale, scale]);
    let attrs = if linear {
        vec![("mode", Attr::Str("linear")), ("coordinate_transformation_mode", Attr::Str("align_corners"))]
    } else {
        vec![
            ("mode", Attr::Str("nearest")),
            ("coordinate_transformation_mode", Attr::Str("asymmetric")),
            ("nearest_mode", Attr::Str("floor")),
        ]
    };
    g.node("Resize", &[x, "", &scales], attrs)
}

/// What the decoder gives: the raw scale-0 output and the five features for the attention head
/// (feat_4 at H/16 first, feat_0 at full resolution last).
pub struct Decoded {
    pub raw0: String,
    pub features: Vec<String>,
}

/// The monodepth2 decoder on f0..f4 (`decoder.{k}.conv.conv.*`, output conv `decoder.10.conv.*`).
pub fn decoder(g: &mut Graph, w: &Weights, feats: &[String]) -> Result<Decoded> {
    let mut x = feats[4].clone();
    let mut features = Vec::with_capacity(5);
    let mut raw0 = None;
    for (step, i) in (0..5usize).rev().enumerate() {
        let c = conv3x3(g, w, &x, &format!("decoder.{}.conv.conv", 2 * step))?;
        let e = g.node("Elu", &[&c], vec![("alpha", Attr::Float(1.0))]);
        x = resize(g, &e, 2.0, false);
        if i > 0 {
            x = g.node("Concat", &[&x, &feats[i - 1]], vec![("axis", Attr::Int(1))]);
        }
        let c = conv3x3(g, w, &x, &format!("decoder.{}.conv.conv", 2 * step + 1))?;
        x = g.node("Elu", &[&c], vec![("alpha", Attr::Float(1.0))]);
        if i == 0 {
            raw0 = Some(conv3x3(g, w, &x, "decoder.10.conv")?);
        }
        features.push(x.clone());
    }
    debug_assert!(NUM_SCALES >= 1 && NUM_CH_DEC.len() == 5);
    Ok(Decoded { raw0: raw0.expect("scale 0 is decoded last"), features })
}

/// GroCo's ground-attention head (`ground_attn.*`): `α = sigmoid(convfinal(conv4(feat_0) +
/// Σ_k up(conv_k(feat_{4−k}))))`, up = bilinear with align_corners, added in groco's order.
pub fn attention(g: &mut Graph, w: &Weights, features: &[String]) -> Result<String> {
    let zconv = |g: &mut Graph, x: &str, key: &str| -> Result<String> {
        let (cw, cb) = (w.get(&format!("{key}.weight"))?, w.get(&format!("{key}.bias"))?);
        conv(g, x, key, &cw, Some(&cb), 1, 1)
    };
    let mut z = zconv(g, &features[4], "ground_attn.conv4")?;
    for (k, f) in features[..4].iter().enumerate() {
        let c = zconv(g, f, &format!("ground_attn.conv{k}"))?;
        // feat_{4−k} is at H/2^(4−k).
        let up = resize(g, &c, (1u32 << (4 - k)) as f32, true);
        z = g.bin("Add", &z, &up);
    }
    let logits = zconv(g, &z, "ground_attn.convfinal")?;
    Ok(g.un("Sigmoid", &logits))
}

/// `softplus(x)` as `relu(x) + log1p(exp(−|x|))`, with log1p by Kahan's `y·ln(u)/(u−1)`, `u = 1+y`
/// (exact to a few ulps where a plain `ln(1+y)` loses the small values; no overflow for large x).
pub fn softplus(g: &mut Graph, x: &str) -> String {
    let a = g.un("Abs", x);
    let na = g.un("Neg", &a);
    let y = g.un("Exp", &na);
    let u = g.bin_c("Add", &y, 1.0);
    let d = g.bin_c("Sub", &u, 1.0);
    let ln = g.un("Log", &u);
    let num = g.bin("Mul", &y, &ln);
    let ratio = g.bin("Div", &num, &d);
    let zero = g.scalar(0.0);
    let exact = g.bin("Equal", &d, &zero);
    let l1p = g.node("Where", &[&exact, &y, &ratio], vec![]);
    let r = g.un("Relu", x);
    g.bin("Add", &r, &l1p)
}

/// The depth network's f32 constant `exp(θ)` (computed as groco-nn does: `theta.exp()`).
pub fn exp_theta(w: &Weights) -> Result<f32> {
    let t = w.get("scale_param")?.exp();
    Ok(t.double_value(&[0, 0, 0, 0]) as f32)
}
