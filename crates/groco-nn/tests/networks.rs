//! Network parity with PyTorch (fixtures from tools/ref/nets_ref.py) and init properties.
//!
//! Every parameter and buffer is filled, here and in nets_ref.py, with the same deterministic function
//! of (key, flat index) ([`fill_values`]); the fixtures hold only outputs (small tensors in full, larger
//! ones as 256 samples + mean + mean |x|). Tolerance: rel 1e-4 of the tensor's max |x|.

use std::collections::HashMap;
use std::path::PathBuf;

use groco_nn::depth_decoder::NUM_CH_DEC;
use groco_nn::depth_net::{
    encoder_input, fuse_with_ground, predict_metric_depth, DepthNet, DepthNetConfig, DepthNetError, DepthOutputKind,
    THETA_GROUP,
};
use groco_nn::ground_attention::GroundAttention;
use groco_nn::pose_net::{PoseNet, PoseNetConfig};
use groco_nn::resnet::{ResnetDepth, ResnetEncoder, ResnetEncoderConfig};
use groco_nn::weights::count_parameters;
use safetensors::SafeTensors;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

const H: i64 = 64;
const W: i64 = 96;
const REL_TOL: f64 = 1e-4;

// ---------------------------------------------------------------------------------------------------
// Deterministic fill, mirrors tools/ref/nets_ref.py
// ---------------------------------------------------------------------------------------------------

fn fnv1a32(key: &str) -> u32 {
    let mut h: u32 = 2166136261;
    for b in key.bytes() {
        h ^= b as u32;
        h = h.wrapping_mul(16777619);
    }
    h
}

fn hash_uniform(key: &str, n: usize) -> Vec<f64> {
    let seed = (fnv1a32(key) as u64) << 32;
    (0..n as u64)
        .map(|i| {
            let mut z = seed.wrapping_add(i).wrapping_add(0x9E3779B97F4A7C15);
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
            z ^= z >> 31;
            2.0 * ((z >> 40) as f64 / (1u64 << 24) as f64) - 1.0
        })
        .collect()
}

fn fill_values(key: &str, shape: &[i64]) -> Vec<f32> {
    let n: i64 = shape.iter().product();
    let u = hash_uniform(key, n as usize);
    let name = key.rsplit('.').next().unwrap();
    let f = |a: f64, b: f64| u.iter().map(|&x| (a + b * x) as f32).collect::<Vec<f32>>();
    match name {
        "scale_param" => f(3.0, 0.25),
        "running_var" => f(0.75, 0.25),
        "running_mean" | "bias" => f(0.0, 0.1),
        "weight" if shape.len() == 1 => f(1.0, 0.1),
        "weight" => f(0.0, (3.0 / (n / shape[0]) as f64).sqrt()),
        _ => panic!("no fill rule for {key}"),
    }
}

fn fill_var_store(vs: &VarStore) {
    tch::no_grad(|| {
        for (k, mut t) in vs.variables() {
            let v = fill_values(&k, &t.size());
            t.copy_(&Tensor::from_slice(&v).reshape(t.size()));
        }
    });
}

fn input_plain(key: &str, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = hash_uniform(key, n as usize).iter().map(|&x| x as f32).collect();
    Tensor::from_slice(&v).reshape(shape)
}

fn input_rgb(key: &str, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = hash_uniform(key, n as usize).iter().map(|&x| (0.5 + 0.5 * x) as f32).collect();
    Tensor::from_slice(&v).reshape(shape)
}

fn input_ground_m(key: &str, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let mask = hash_uniform(&format!("{key}.mask"), n as usize);
    let v: Vec<f32> = hash_uniform(key, n as usize)
        .iter()
        .zip(&mask)
        .map(|(&x, &m)| if m < -0.3 { 0.0 } else { (60.0 + 40.0 * x) as f32 })
        .collect();
    Tensor::from_slice(&v).reshape(shape)
}

// ---------------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------------

fn fixture_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

struct Fixture {
    tensors: HashMap<String, (Vec<usize>, Vec<u8>, safetensors::Dtype)>,
}

impl Fixture {
    fn open(name: &str) -> Fixture {
        let bytes = std::fs::read(fixture_path(name)).expect("fixture (run tools/ref/nets_ref.py)");
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let tensors =
            st.tensors().into_iter().map(|(k, v)| (k, (v.shape().to_vec(), v.data().to_vec(), v.dtype()))).collect();
        Fixture { tensors }
    }

    fn f32s(&self, key: &str) -> Option<Vec<f32>> {
        let (_, d, dt) = self.tensors.get(key)?;
        assert_eq!(*dt, safetensors::Dtype::F32, "{key}");
        Some(d.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
    }

    fn f64s(&self, key: &str) -> Vec<f64> {
        let (_, d, dt) = &self.tensors[key];
        assert_eq!(*dt, safetensors::Dtype::F64, "{key}");
        d.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
    }

    fn i64s(&self, key: &str) -> Vec<i64> {
        let (_, d, _) = self.tensors.get(key).unwrap_or_else(|| panic!("fixture has no {key}"));
        d.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap())).collect()
    }

    /// Asserts that `t` equals the recorded PyTorch tensor `name` (shape, values / samples, mean, mean |x|).
    fn check(&self, name: &str, t: &Tensor) {
        let shape = self.i64s(&format!("{name}.shape"));
        assert_eq!(t.size(), shape, "{name}: shape");
        let flat = Vec::<f32>::try_from(t.detach().to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1)).unwrap();
        let n = flat.len();
        let (got, want): (Vec<f32>, Vec<f32>) = if let Some(full) = self.f32s(&format!("{name}.full")) {
            (flat.clone(), full)
        } else {
            let samples = self.f32s(&format!("{name}.samples")).unwrap();
            let m = samples.len();
            ((0..m).map(|k| flat[k * n / m]).collect(), samples)
        };
        let scale = want.iter().fold(0f64, |a, &x| a.max(x.abs() as f64)).max(1e-12);
        let max_err = got.iter().zip(&want).fold(0f64, |a, (&g, &w)| a.max((g as f64 - w as f64).abs()));
        assert!(max_err <= REL_TOL * scale, "{name}: max |rust - torch| = {max_err:e} > {REL_TOL} * {scale}");
        let stats = self.f64s(&format!("{name}.stats"));
        let mean = flat.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
        let abs_mean = flat.iter().map(|&x| (x as f64).abs()).sum::<f64>() / n as f64;
        assert!((mean - stats[0]).abs() <= REL_TOL * stats[1], "{name}: mean {mean} vs torch {}", stats[0]);
        assert!((abs_mean - stats[1]).abs() <= REL_TOL * stats[1], "{name}: mean|x| {abs_mean} vs torch {}", stats[1]);
    }
}

// ---------------------------------------------------------------------------------------------------
// Parity
// ---------------------------------------------------------------------------------------------------

#[test]
fn resnet_encoders_match_pytorch() {
    let fx = Fixture::open("nets_encoders.safetensors");
    let cases = [
        ("r18", ResnetDepth::R18, 4, 1.0, [64, 64, 128, 256, 512]),
        ("r34", ResnetDepth::R34, 4, 1.0, [64, 64, 128, 256, 512]),
        ("r50", ResnetDepth::R50, 4, 1.0, [64, 256, 512, 1024, 2048]),
        ("r18_w05", ResnetDepth::R18, 4, 0.5, [32, 32, 64, 128, 256]),
        ("r50_w05", ResnetDepth::R50, 3, 0.5, [32, 128, 256, 512, 1024]),
    ];
    for (name, depth, in_channels, width_mult, ch) in cases {
        let vs = VarStore::new(Device::Cpu);
        let enc = ResnetEncoder::new(&vs.root(), &ResnetEncoderConfig { depth, in_channels, width_mult }).unwrap();
        assert_eq!(enc.num_ch_enc(), ch, "{name}");
        fill_var_store(&vs);
        let x = input_plain("input.encoder", &[1, in_channels, H, W]);
        let feats = tch::no_grad(|| enc.forward_t(&x, false));
        assert_eq!(feats.len(), 5);
        for (i, f) in feats.iter().enumerate() {
            let s = 2i64 << i;
            assert_eq!(f.size(), [1, ch[i], H / s, W / s], "{name} f{i}");
            fx.check(&format!("{name}.f{i}"), f);
        }
        // Folded and packed for oneDNN (fused ReLU / residual add), on NCHW and channels-last inputs.
        let mut enc = enc;
        enc.prepack_for_inference();
        for x in [x.shallow_clone(), channels_last(&x)] {
            let packed = tch::no_grad(|| enc.forward_t(&x, false));
            for (i, f) in packed.iter().enumerate() {
                fx.check(&format!("{name}.f{i}"), f);
                let diff = (f - &feats[i]).abs().max().double_value(&[]);
                let scale = feats[i].abs().max().double_value(&[]);
                assert!(diff <= 1e-4 * scale, "{name} f{i}: packed vs plain differ by {diff} (max {scale})");
            }
        }
    }
}

fn groco_r18(vs: &VarStore) -> DepthNet {
    let net = DepthNet::new(&vs.root(), &DepthNetConfig::groco(ResnetDepth::R18, 1.0)).unwrap();
    fill_var_store(vs);
    net
}

#[test]
fn groco_depth_net_eval_matches_pytorch() {
    let fx = Fixture::open("nets_depth.safetensors");
    let vs = VarStore::new(Device::Cpu);
    let net = groco_r18(&vs);
    let rgb = input_rgb("input.rgb", &[1, 3, H, W]);
    let ground = input_ground_m("input.ground", &[1, 1, H, W]);
    let out = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), false));
    assert_eq!(out.depth_m.len(), 4);
    assert!(out.disparity.is_empty());
    for (s, d) in out.depth_m.iter().enumerate() {
        assert_eq!(d.size(), [1, 1, H >> s, W >> s]);
        fx.check(&format!("groco_r18.depth{s}"), d);
    }
    let att = out.attention.as_ref().unwrap();
    fx.check("groco_r18.attention", att);
    let (fused, masked) = tch::no_grad(|| fuse_with_ground(&out.depth_m[1], att, &ground));
    fx.check("groco_r18.fused_from_scale1", &fused);
    // α' is exactly 0 where G = 0.
    let invalid = ground.eq(0.0);
    assert_eq!(masked.masked_select(&invalid).abs().max().double_value(&[]), 0.0);
    let pred = predict_metric_depth(&net, &rgb, Some(&ground), 0.1, 100.0).unwrap();
    fx.check("groco_r18.predicted", &pred);
}

#[test]
fn scale_zero_forward_equals_the_full_forward_at_scale_zero() {
    let vs = VarStore::new(Device::Cpu);
    let net = groco_r18(&vs);
    let rgb = input_rgb("input.rgb", &[1, 3, H, W]);
    let ground = input_ground_m("input.ground", &[1, 1, H, W]);
    let full = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), false));
    for scales in [1, 2, 4] {
        let part = tch::no_grad(|| net.forward_scales_t(&rgb, Some(&ground), false, scales));
        assert_eq!(part.depth_m.len(), scales);
        for s in 0..scales {
            assert_eq!((&part.depth_m[s] - &full.depth_m[s]).abs().max().double_value(&[]), 0.0, "scale {s}");
        }
        let (a, b) = (part.attention.as_ref().unwrap(), full.attention.as_ref().unwrap());
        assert_eq!((a - b).abs().max().double_value(&[]), 0.0);
    }
    // Bad shapes are still errors on this path.
    assert!(net.f_forward_scales_t(&rgb.narrow(3, 0, 20), Some(&ground), false, 1).is_err());
}

/// `t` stored channels-last (NHWC memory, NCHW shape), as `Model::use_channels_last` stores weights.
fn channels_last(t: &Tensor) -> Tensor {
    t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

#[test]
fn fused_upsample_sum_equals_libtorch_upsample_and_add() {
    use groco_nn::upsample_sum::add_upsampled_bilinear_;
    tch::manual_seed(3);
    // (base N, C, H, W; coarse sizes): ordinary levels, a level at full size (identity taps), a
    // single-pixel level, a single-row output.
    let cases = [
        ([2i64, 16, 24, 40], vec![(3i64, 5i64), (6, 10), (12, 20), (24, 40)]),
        ([1, 5, 9, 13], vec![(1, 1), (4, 7), (9, 13)]),
        ([1, 3, 1, 7], vec![(1, 2), (1, 7)]),
    ];
    for (b, sizes) in cases {
        let base = channels_last(&Tensor::randn(b, (Kind::Float, Device::Cpu)));
        let xs: Vec<Tensor> = sizes
            .iter()
            .map(|&(h, w)| channels_last(&Tensor::randn([b[0], b[1], h, w], (Kind::Float, Device::Cpu))))
            .collect();
        let mut want = base.copy();
        for x in &xs {
            want += x.upsample_bilinear2d([b[2], b[3]], true, None, None);
        }
        let mut got = base.copy();
        assert!(add_upsampled_bilinear_(&mut got, &xs), "{b:?}: the fast path declined");
        let diff = (&got - &want).abs().max().double_value(&[]);
        assert!(diff <= 1e-5, "{b:?} {sizes:?}: fused vs libtorch differ by {diff}");
        // A wrong answer would be far off: the sum moves every value by O(1).
        assert!((&got - &base).abs().mean(Kind::Float).double_value(&[]) > 0.1);
    }
    // Declined, `base` untouched: NCHW storage, a channel mismatch, float64, a gradient.
    let base = channels_last(&Tensor::randn([1, 4, 8, 8], (Kind::Float, Device::Cpu)));
    let x = channels_last(&Tensor::randn([1, 4, 4, 4], (Kind::Float, Device::Cpu)));
    let declined = |mut b: Tensor, xs: &[Tensor]| {
        let before = b.copy();
        let done = add_upsampled_bilinear_(&mut b, xs);
        !done && (&b - &before).abs().max().double_value(&[]) == 0.0
    };
    assert!(declined(base.contiguous(), &[x.copy()]));
    assert!(declined(base.copy(), &[x.contiguous()]));
    assert!(declined(base.copy(), &[channels_last(&Tensor::randn([1, 3, 4, 4], (Kind::Float, Device::Cpu)))]));
    assert!(!add_upsampled_bilinear_(&mut base.to_kind(Kind::Double), &[x.to_kind(Kind::Double)]));
    assert!(declined(base.copy(), &[x.copy().set_requires_grad(true)]));
    // An input that shares memory with `base` (a shallow clone) is left to libtorch.
    let b2 = base.copy();
    assert!(declined(b2.shallow_clone(), &[b2.shallow_clone()]));
}

#[test]
fn channels_last_inference_attention_matches_pytorch() {
    // Channels-last weights and inputs without gradients take the fused upsample-sum path of the
    // attention head; the values are still PyTorch's.
    let fx = Fixture::open("nets_depth.safetensors");
    let vs = VarStore::new(Device::Cpu);
    let net = groco_r18(&vs);
    tch::no_grad(|| {
        for (_, mut v) in vs.variables() {
            if v.dim() == 4 {
                v.set_data(&channels_last(&v));
            }
        }
    });
    let rgb = channels_last(&input_rgb("input.rgb", &[1, 3, H, W]));
    let ground = channels_last(&input_ground_m("input.ground", &[1, 1, H, W]));
    let out = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), false));
    let att = out.attention.as_ref().unwrap();
    fx.check("groco_r18.attention", att);
    // And the same as the libtorch path of a plain (NCHW) network.
    let vs2 = VarStore::new(Device::Cpu);
    let plain = groco_r18(&vs2);
    let ref_att = tch::no_grad(|| {
        plain.forward_t(
            &input_rgb("input.rgb", &[1, 3, H, W]),
            Some(&input_ground_m("input.ground", &[1, 1, H, W])),
            false,
        )
    });
    let diff = (att - ref_att.attention.as_ref().unwrap()).abs().max().double_value(&[]);
    assert!(diff <= 1e-5, "channels-last inference attention vs plain: {diff}");
}

#[test]
fn folded_batch_norm_gives_the_pytorch_outputs_and_leaves_training_alone() {
    let fx = Fixture::open("nets_depth.safetensors");
    let vs = VarStore::new(Device::Cpu);
    let mut net = groco_r18(&vs);
    let rgb = input_rgb("input.rgb", &[1, 3, H, W]);
    let ground = input_ground_m("input.ground", &[1, 1, H, W]);
    let before = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), false));
    net.fold_batch_norm();
    let after = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), false));
    for (s, d) in after.depth_m.iter().enumerate() {
        fx.check(&format!("groco_r18.depth{s}"), d);
        let diff = (d - &before.depth_m[s]).abs().max().double_value(&[]);
        let scale = before.depth_m[s].abs().max().double_value(&[]);
        assert!(diff <= 1e-4 * scale, "scale {s}: folded vs BN differ by {diff}");
    }
    fx.check("groco_r18.attention", after.attention.as_ref().unwrap());
    // Training forwards ignore the folded copies: batch statistics, as before folding.
    let vs2 = VarStore::new(Device::Cpu);
    let plain = groco_r18(&vs2);
    let a = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), true));
    let b = tch::no_grad(|| plain.forward_t(&rgb, Some(&ground), true));
    assert_eq!((&a.depth_m[0] - &b.depth_m[0]).abs().max().double_value(&[]), 0.0);
}

#[test]
fn prepacked_network_gives_the_pytorch_outputs_and_only_without_gradient() {
    let fx = Fixture::open("nets_depth.safetensors");
    let vs = VarStore::new(Device::Cpu);
    let mut net = groco_r18(&vs);
    tch::no_grad(|| {
        for (_, mut v) in vs.variables() {
            if v.dim() == 4 {
                v.set_data(&channels_last(&v));
            }
        }
    });
    let rgb = channels_last(&input_rgb("input.rgb", &[1, 3, H, W]));
    let ground = channels_last(&input_ground_m("input.ground", &[1, 1, H, W]));
    net.fold_batch_norm();
    let folded = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), false));
    net.prepack_for_inference();
    let packed = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), false));
    for (s, d) in packed.depth_m.iter().enumerate() {
        fx.check(&format!("groco_r18.depth{s}"), d);
        let diff = (d - &folded.depth_m[s]).abs().max().double_value(&[]);
        assert!(diff <= 1e-4 * folded.depth_m[s].abs().max().double_value(&[]), "scale {s}: {diff}");
    }
    fx.check("groco_r18.attention", packed.attention.as_ref().unwrap());
    // With autograd recording, the packed (constant) weights are not used: the output has a graph
    // back to the parameters, and training forwards are those of a plain network.
    let with_grad = net.forward_t(&rgb, Some(&ground), false);
    assert!(with_grad.depth_m[0].requires_grad());
    with_grad.depth_m[0].mean(Kind::Float).backward();
    let g = vs.variables()["decoder.0.conv.conv.weight"].grad();
    assert!(g.defined() && g.abs().max().double_value(&[]) > 0.0, "no gradient reached the decoder");
    let diff = (&with_grad.depth_m[0] - &packed.depth_m[0]).abs().max().double_value(&[]);
    assert!(diff <= 1e-4 * packed.depth_m[0].abs().max().double_value(&[]));
    let vs2 = VarStore::new(Device::Cpu);
    let plain = groco_r18(&vs2);
    let a = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), true));
    let b = tch::no_grad(|| plain.forward_t(&rgb, Some(&ground), true));
    let diff = (&a.depth_m[0] - &b.depth_m[0]).abs().max().double_value(&[]);
    assert!(diff <= 1e-5 * b.depth_m[0].abs().max().double_value(&[]), "training forward: {diff}");
}

#[test]
fn groco_depth_net_train_mode_matches_pytorch() {
    let fx = Fixture::open("nets_depth.safetensors");
    let vs = VarStore::new(Device::Cpu);
    let net = groco_r18(&vs);
    let rgb = input_rgb("input.rgb_b2", &[2, 3, H, W]);
    let ground = input_ground_m("input.ground_b2", &[2, 1, H, W]);
    let out = net.forward_t(&rgb, Some(&ground), true);
    for (s, d) in out.depth_m.iter().enumerate() {
        fx.check(&format!("groco_r18_train.depth{s}"), d);
    }
    fx.check("groco_r18_train.attention", out.attention.as_ref().unwrap());
    // BN running stats updated with momentum 0.1 (unbiased batch variance), as PyTorch.
    let vars = vs.variables();
    for k in [
        "encoder.bn1.running_mean",
        "encoder.bn1.running_var",
        "encoder.layer4.1.bn2.running_mean",
        "encoder.layer4.1.bn2.running_var",
    ] {
        fx.check(&format!("groco_r18_train.{k}"), &vars[k]);
    }
    // And the output is differentiable w.r.t. θ.
    out.depth_m[0].mean(Kind::Float).backward();
    let g = net.theta().unwrap().grad();
    assert!(g.defined() && g.double_value(&[0, 0, 0, 0]).abs() > 0.0);
}

#[test]
fn monodepth2_baseline_matches_pytorch() {
    let fx = Fixture::open("nets_depth.safetensors");
    let vs = VarStore::new(Device::Cpu);
    let cfg = DepthNetConfig::monodepth2(ResnetDepth::R18, 1.0);
    assert_eq!(cfg.output, DepthOutputKind::SigmoidDisparity { min_depth_m: 0.1, max_depth_m: 100.0 });
    let net = DepthNet::new(&vs.root(), &cfg).unwrap();
    fill_var_store(&vs);
    assert!(net.theta().is_none());
    let rgb = input_rgb("input.rgb", &[1, 3, H, W]);
    let out = tch::no_grad(|| net.forward_t(&rgb, None, false));
    assert!(out.attention.is_none());
    for s in 0..4 {
        fx.check(&format!("md2_r18.depth{s}"), &out.depth_m[s]);
        fx.check(&format!("md2_r18.disp{s}"), &out.disparity[s]);
    }
}

#[test]
fn pose_net_matches_pytorch() {
    let fx = Fixture::open("nets_depth.safetensors");
    let vs = VarStore::new(Device::Cpu);
    let root = vs.root();
    let net =
        PoseNet::new(&(&root / "pose_encoder"), &(&root / "pose"), &PoseNetConfig::monodepth2(ResnetDepth::R18, 1.0))
            .unwrap();
    fill_var_store(&vs);
    let fa = input_rgb("input.frame_a", &[2, 3, H, W]);
    let fb = input_rgb("input.frame_b", &[2, 3, H, W]);
    let (aa, tr) = tch::no_grad(|| net.forward_t(&fa, &fb, false));
    assert_eq!(aa.size(), [2, 3]);
    assert_eq!(tr.size(), [2, 3]);
    fx.check("pose_r18.axisangle", &aa);
    fx.check("pose_r18.translation", &tr);

    // The metric configuration (translation_scale 1.0) only rescales the translation, by exactly 100.
    let vs2 = VarStore::new(Device::Cpu);
    let cfg = PoseNetConfig { translation_scale: 1.0, ..PoseNetConfig::monodepth2(ResnetDepth::R18, 1.0) };
    let net2 = PoseNet::new(&(&vs2.root() / "pose_encoder"), &(&vs2.root() / "pose"), &cfg).unwrap();
    fill_var_store(&vs2);
    let (aa2, tr2) = tch::no_grad(|| net2.forward_t(&fa, &fb, false));
    assert!(aa2.allclose(&aa, 0.0, 0.0, false));
    assert!(tr2.allclose(&(&tr * 100.0), 1e-5, 1e-9, false));
}

// ---------------------------------------------------------------------------------------------------
// Keys, shapes, parameter counts
// ---------------------------------------------------------------------------------------------------

fn rust_keys(vs: &VarStore) -> Vec<(String, Vec<i64>)> {
    let mut v: Vec<(String, Vec<i64>)> = vs.variables().into_iter().map(|(k, t)| (k, t.size())).collect();
    v.sort();
    v
}

fn torch_keys(json: &serde_json::Value, name: &str) -> Vec<(String, Vec<i64>)> {
    let mut v: Vec<(String, Vec<i64>)> = json[name]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let shape = e[1].as_array().unwrap().iter().map(|d| d.as_i64().unwrap()).collect();
            (e[0].as_str().unwrap().to_owned(), shape)
        })
        // PyTorch's BN counters are not created (unused with momentum 0.1); the loader ignores them.
        .filter(|(k, _)| !k.ends_with("num_batches_tracked"))
        .collect();
    v.sort();
    v
}

#[test]
fn variable_keys_and_shapes_equal_pytorch_state_dict() {
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(fixture_path("nets_keys.json")).unwrap()).unwrap();
    for (name, depth) in [("groco_r18", ResnetDepth::R18), ("groco_r50", ResnetDepth::R50)] {
        let vs = VarStore::new(Device::Cpu);
        DepthNet::new(&vs.root(), &DepthNetConfig::groco(depth, 1.0)).unwrap();
        assert_eq!(rust_keys(&vs), torch_keys(&json, name), "{name}");
        let n = count_parameters(&vs);
        assert_eq!(n, json[format!("{name}.num_params")].as_i64().unwrap(), "{name} parameter count");
        println!("{name}: {n} trainable parameters");
        if depth == ResnetDepth::R50 {
            // Spec §2.1: ≈ 32.6 M (34.6 M with the unused fc).
            assert!((n as f64 - 32.6e6).abs() < 0.05e6, "R50 GroCo depth net has {n} params");
        }
    }
    let vs = VarStore::new(Device::Cpu);
    DepthNet::new(&vs.root(), &DepthNetConfig::monodepth2(ResnetDepth::R18, 1.0)).unwrap();
    assert_eq!(rust_keys(&vs), torch_keys(&json, "md2_r18"));
    let vs = VarStore::new(Device::Cpu);
    let root = vs.root();
    PoseNet::new(&(&root / "pose_encoder"), &(&root / "pose"), &PoseNetConfig::monodepth2(ResnetDepth::R18, 1.0))
        .unwrap();
    let keys = rust_keys(&vs);
    assert_eq!(keys, torch_keys(&json, "pose_r18"));
    assert!(keys.iter().any(|(k, s)| k == "pose.net.3.weight" && s == &[12, 256, 1, 1]));
    assert!(keys.iter().any(|(k, s)| k == "pose_encoder.encoder.conv1.weight" && s == &[64, 6, 7, 7]));
}

// ---------------------------------------------------------------------------------------------------
// Init properties
// ---------------------------------------------------------------------------------------------------

#[test]
fn theta_is_its_init_value_in_its_own_group() {
    let vs = VarStore::new(Device::Cpu);
    let cfg = DepthNetConfig {
        output: DepthOutputKind::SoftplusExp { theta_init: 2.25 },
        ..DepthNetConfig::groco(ResnetDepth::R18, 0.5)
    };
    let net = DepthNet::new(&vs.root(), &cfg).unwrap();
    let theta = net.theta().unwrap();
    assert_eq!(theta.size(), [1, 1, 1, 1]);
    assert_eq!(theta.double_value(&[0, 0, 0, 0]), 2.25);
    assert!(theta.requires_grad());
    let vars = vs.variables_.lock().unwrap();
    let in_group: Vec<_> = vars.trainable_variables.iter().filter(|v| v.group == THETA_GROUP).collect();
    assert_eq!(in_group.len(), 1);
    assert_eq!(in_group[0].tensor.data_ptr(), theta.data_ptr());
    assert!(vars.trainable_variables.iter().filter(|v| v.group != THETA_GROUP).all(|v| v.group == 0));
}

#[test]
fn encoder_init_is_torchvision() {
    let vs = VarStore::new(Device::Cpu);
    let enc = ResnetEncoder::new(
        &vs.root(),
        &ResnetEncoderConfig { depth: ResnetDepth::R18, in_channels: 3, width_mult: 1.0 },
    )
    .unwrap();
    let v = vs.variables();
    assert!(!v.keys().any(|k| k.contains("fc")));
    assert_eq!(v["encoder.bn1.weight"].min().double_value(&[]), 1.0);
    assert_eq!(v["encoder.layer2.0.bn2.bias"].abs().max().double_value(&[]), 0.0);
    assert_eq!(v["encoder.bn1.running_var"].min().double_value(&[]), 1.0);
    // kaiming_normal fan_out relu: std = sqrt(2 / (out·k·k)); layer4 3×3 convs have 512·9 fan_out, 2.36M weights.
    let w = &v["encoder.layer4.1.conv2.weight"];
    let std = w.std(true).double_value(&[]);
    let want = (2.0f64 / (512.0 * 9.0)).sqrt();
    assert!((std / want - 1.0).abs() < 0.01, "std {std} vs {want}");
    assert_eq!(enc.named_tensors().len(), v.len());
}

#[test]
fn attention_at_init_on_zero_features_is_sigmoid_of_closed_form() {
    let vs = VarStore::new(Device::Cpu);
    let head = GroundAttention::new(&(vs.root() / "ground_attn"), NUM_CH_DEC);
    let feats: Vec<Tensor> =
        (0..5).map(|k| Tensor::zeros([1, NUM_CH_DEC[4 - k], 4 << k, 6 << k], (Kind::Float, Device::Cpu))).collect();
    let a = tch::no_grad(|| head.forward(&feats));
    assert_eq!(a.size(), [1, 1, 64, 96]);
    let v = vs.variables();
    assert_eq!(v["ground_attn.convfinal.bias"].double_value(&[0]), -3.0);
    // Zero features: every y_k is its bias, z = Σ_k b_k (per channel); at an interior pixel
    // α = sigmoid(b_final + Σ_c z_c Σ_ij w_final[0, c, i, j]).
    let z: Tensor = (0..5).map(|k| v[&format!("ground_attn.conv{k}.bias")].shallow_clone()).sum::<Tensor>();
    let wsum = v["ground_attn.convfinal.weight"].sum_dim_intlist(&[2i64, 3][..], false, Kind::Float).squeeze_dim(0);
    let logit = -3.0 + (z * wsum).sum(Kind::Float).double_value(&[]);
    let want = 1.0 / (1.0 + (-logit).exp());
    let got = a.double_value(&[0, 0, 10, 20]);
    assert!((got - want).abs() < 1e-6, "α {got} vs closed form {want}");
    // ... which is ≈ sigmoid(−3) = 0.0474 for PyTorch-default-initialised convs, everywhere.
    assert!((a - 0.047425873).abs().max().double_value(&[]) < 0.03);
}

#[test]
fn outputs_at_default_init_have_expected_magnitudes() {
    tch::manual_seed(7);
    let vs = VarStore::new(Device::Cpu);
    let net = DepthNet::new(&vs.root(), &DepthNetConfig::groco(ResnetDepth::R18, 0.5)).unwrap();
    let rgb = input_rgb("init.rgb", &[1, 3, H, W]);
    let ground = input_ground_m("init.ground", &[1, 1, H, W]);
    let out = tch::no_grad(|| net.forward_t(&rgb, Some(&ground), false));
    // softplus(≈0)·exp(3.5) ≈ 23 m (θ₀ = 3.5, GroCo's `scale_param` init), strictly positive.
    let d = &out.depth_m[0];
    assert!(d.min().double_value(&[]) > 0.0);
    let mean = d.mean(Kind::Float).double_value(&[]);
    assert!((5.0..60.0).contains(&mean), "mean depth at init {mean}");
    let a = out.attention.unwrap().mean(Kind::Float).double_value(&[]);
    assert!((0.01..0.15).contains(&a), "mean attention at init {a}");

    let vs = VarStore::new(Device::Cpu);
    let pose = PoseNet::new(
        &(vs.root() / "pose_encoder"),
        &(vs.root() / "pose"),
        &PoseNetConfig::monodepth2(ResnetDepth::R18, 0.5),
    )
    .unwrap();
    let (aa, tr) = tch::no_grad(|| pose.forward_t(&rgb, &input_rgb("init.rgb2", &[1, 3, H, W]), false));
    for (name, t) in [("axisangle", aa), ("translation", tr)] {
        let m = t.abs().max().double_value(&[]);
        assert!(m > 0.0 && m < 0.05, "{name} magnitude at init {m}");
    }
}

// ---------------------------------------------------------------------------------------------------
// Input normalisation, fusion, errors
// ---------------------------------------------------------------------------------------------------

#[test]
fn encoder_input_normalises_rgb_and_ground_over_max() {
    let rgb = Tensor::from_slice(&[0.0f32, 0.45, 1.0]).reshape([1, 3, 1, 1]);
    let g = Tensor::from_slice(&[0.0f32]).reshape([1, 1, 1, 1]);
    let x = encoder_input(&rgb, Some(&g), 100.0);
    let got = Vec::<f32>::try_from(x.flatten(0, -1)).unwrap();
    let want = [-2.0f32, 0.0, 0.55 / 0.225, -2.0];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{got:?} vs {want:?}");
    }
    let g6 = Tensor::from_slice(&[6.0f32]).reshape([1, 1, 1, 1]);
    let x = encoder_input(&rgb, Some(&g6), 100.0);
    assert!((x.double_value(&[0, 3, 0, 0]) - (0.06 - 0.45) / 0.225).abs() < 1e-6);
    assert_eq!(encoder_input(&rgb, None, 100.0).size(), [1, 3, 1, 1]);
    let clipped = groco_nn::depth_net::clip_ground_prior(&Tensor::from_slice(&[50.0f32, 100.0, 150.0]), 100.0);
    assert_eq!(Vec::<f32>::try_from(clipped).unwrap(), [50.0, 100.0, 0.0]);
}

#[test]
fn fusion_is_the_closed_form() {
    // D̂ 1×1×1×2 upsampled (align_corners=False) to 1×1×2×4: columns [a, .75a+.25b, .25a+.75b, b].
    let d = Tensor::from_slice(&[10.0f32, 20.0]).reshape([1, 1, 1, 2]);
    let a = Tensor::from_slice(&[0.5f32, 0.5, 0.25, 1.0, 0.5, 0.5, 0.5, 0.5]).reshape([1, 1, 2, 4]);
    let g = Tensor::from_slice(&[4.0f32, 0.0, 8.0, 2.0, 0.0, 0.0, 0.0, 0.0]).reshape([1, 1, 2, 4]);
    let (fused, masked) = fuse_with_ground(&d, &a, &g);
    let up = [10.0f32, 12.5, 17.5, 20.0];
    let am = [0.5f32, 0.0, 0.25, 1.0];
    let gv = [4.0f32, 0.0, 8.0, 2.0];
    let want: Vec<f32> = (0..4).map(|i| (1.0 - am[i]) * up[i] + am[i] * gv[i]).chain(up).collect();
    let got = Vec::<f32>::try_from(fused.flatten(0, -1)).unwrap();
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() < 1e-5, "{got:?} vs {want:?}");
    }
    let m = Vec::<f32>::try_from(masked.flatten(0, -1)).unwrap();
    assert_eq!(&m[..4], &am);
    assert!(groco_nn::depth_net::f_fuse_with_ground(&d, &a.narrow(3, 0, 2), &g).is_err());
}

#[test]
fn bad_inputs_are_errors() {
    let vs = VarStore::new(Device::Cpu);
    let net = DepthNet::new(&vs.root(), &DepthNetConfig::groco(ResnetDepth::R18, 0.5)).unwrap();
    let rgb = Tensor::zeros([1, 3, 64, 96], (Kind::Float, Device::Cpu));
    assert!(matches!(net.f_forward_t(&rgb, None, false), Err(DepthNetError::MissingGround)));
    let odd = Tensor::zeros([1, 3, 60, 96], (Kind::Float, Device::Cpu));
    let g = Tensor::zeros([1, 1, 60, 96], (Kind::Float, Device::Cpu));
    assert!(matches!(net.f_forward_t(&odd, Some(&g), false), Err(DepthNetError::BadShape { what: "rgb", .. })));
    let g_bad = Tensor::zeros([1, 1, 32, 96], (Kind::Float, Device::Cpu));
    assert!(matches!(
        net.f_forward_t(&rgb, Some(&g_bad), false),
        Err(DepthNetError::BadShape { what: "ground_m", .. })
    ));
    assert!(predict_metric_depth(&net, &rgb, None, 10.0, 1.0).is_err());
    let bad = ResnetEncoderConfig { depth: ResnetDepth::R18, in_channels: 3, width_mult: 0.0 };
    assert!(ResnetEncoder::new(&vs.root().sub("x"), &bad).is_err());
    let cfg = PoseNetConfig { num_input_frames: 3, ..PoseNetConfig::monodepth2(ResnetDepth::R18, 1.0) };
    assert!(PoseNet::new(&vs.root().sub("pe"), &vs.root().sub("p"), &cfg).is_err());
}
