//! `groco export --format onnx`: the depth network with the GroCo fusion as a standard ONNX model
//! (opset 17, BatchNorm folded, dynamic batch N, fixed H×W = the weights' input size).
//!
//! Inputs `image` (N×3×H×W RGB in [0, 1]) and `ground_prior` (N×1×H×W metres, 0 = no ground;
//! values beyond `max_ground_depth_m` count as none, as groco zeroes them); outputs `depth`
//! (N×1×H×W metres, clipped to [0.1, 100]) and `attention` (α masked by the prior) — what
//! `Model::predict` (`groco infer`) computes. monodepth2 models take `image` only and give `depth`.
//! `--camera-inputs` replaces `ground_prior` by the camera (per image: fx, fy, cx, cy in pixels of
//! the H×W input, height_m, pitch_deg, roll_deg as docs/conventions.md) and computes the prior in
//! the graph, also given as output `ground_prior`. Outputs in the TorchScript export's order:
//! depth, attention, ground_prior. Verified against groco's forward by tract
//! (tests/export_onnx.rs) and ONNX Runtime (tools/ref/onnx_check.py); docs/export.md.
//!
//! The graph is generated from the model groco loads (`groco_train::checkpoint::load_model`): its
//! VarStore variables by module path, wired as groco-nn's forward ([`net`]). The protobuf types
//! are `tract_onnx::pb` (prost-generated from ONNX's own `onnx.proto`, public in tract-onnx, a
//! maintained ONNX runtime that the export test also runs the file with), encoded with
//! `prost::Message::encode`: no hand-written protobuf.

mod builder;
mod camera;
mod net;

use std::collections::HashMap;

use anyhow::{bail, Context, Result};
use groco_nn::depth_net::{DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M, GROUND_NORM_M, INPUT_MEAN, INPUT_STD};
use groco_train::checkpoint::{load_model, resolve_weights};
use groco_train::config::ModelKind;
use prost::Message;
use tract_onnx::pb::{ModelProto, OperatorSetIdProto, StringStringEntryProto};

use builder::{Attr, Dim, Graph};

use super::ExportArgs;

/// The ONNX operator set the graph uses (Resize with `scales`, Pad with a `pads` input, Clip
/// with min/max inputs).
pub const OPSET: i64 = 17;
/// IR version matching [`OPSET`] (ONNX 1.12).
const IR_VERSION: i64 = 8;

/// Names of the camera inputs of `--camera-inputs`, in the order of docs/cli.md.
pub const CAMERA_INPUTS: [&str; 7] = ["fx", "fy", "cx", "cy", "height_m", "pitch_deg", "roll_deg"];

/// Writes `--out` (atomically; an existing file only with `--force`).
pub fn export(a: &ExportArgs) -> Result<()> {
    if a.out.is_dir() {
        bail!("--out {}: is a directory; give the path of the .onnx file to write", a.out.display());
    }
    if a.out.exists() && !a.force {
        bail!("--out {}: already exists (pass --force to replace it)", a.out.display());
    }
    // `--force` must not replace the weights being exported (resolved: `.`, `..`, symlinks).
    let weights = resolve_weights(&a.weights).ok().and_then(|w| w.canonicalize().ok());
    if let (Ok(out), Some(weights)) = (a.out.canonicalize(), weights) {
        if out == weights {
            bail!("--out {}: is the weights file being exported; give another path", a.out.display());
        }
    }
    let bytes = build(a).with_context(|| format!("exporting {} to ONNX", a.weights.display()))?;
    groco_core::io::write_atomic(&a.out, &bytes).with_context(|| format!("writing {}", a.out.display()))?;
    println!("{}: ONNX opset {OPSET}, {:.1} MB", a.out.display(), bytes.len() as f64 / 1e6);
    Ok(())
}

/// The encoded ONNX model of `--weights`.
fn build(a: &ExportArgs) -> Result<Vec<u8>> {
    let file = resolve_weights(&a.weights)?;
    let source = file.display().to_string();
    let (model, cfg) = tch::no_grad(|| load_model(&file, tch::Device::Cpu))?;
    let (h, w) = (cfg.data.dataset.height as i64, cfg.data.dataset.width as i64);
    let groco = model.kind == ModelKind::Groco;
    if a.camera_inputs && !groco {
        bail!("{source}: --camera-inputs needs a GroCo model (architecture groco); this one is monodepth2");
    }
    let max_ground = cfg.data.dataset.max_ground_depth_m;
    let vars: HashMap<String, tch::Tensor> =
        model.vs.variables().into_iter().filter(|(k, _)| !k.starts_with("pose")).collect();
    let weights = net::Weights::new(vars, source.clone());

    let mut g = Graph::default();
    let map = |c: i64| [Dim::Batch, Dim::Fixed(c), Dim::Fixed(h), Dim::Fixed(w)];
    let image = g.input("image", &map(3));
    let prior = if !groco {
        None
    } else if a.camera_inputs {
        let cam: Vec<String> = CAMERA_INPUTS.iter().map(|n| g.input(n, &[Dim::Batch])).collect();
        Some(camera::ground_prior(&mut g, &cam, h, w, max_ground as f32))
    } else {
        let raw = g.input("ground_prior", &map(1));
        Some(camera::zero_beyond(&mut g, &raw, max_ground as f32))
    };
    // Encoder input (docs/conventions.md): concat(rgb, G/100), then (x − 0.45)/0.225.
    let x = match &prior {
        Some(p) => {
            let gn = g.bin_c("Div", p, GROUND_NORM_M as f32);
            g.node("Concat", &[&image, &gn], vec![("axis", Attr::Int(1))])
        }
        None => image.clone(),
    };
    let x = g.bin_c("Sub", &x, INPUT_MEAN as f32);
    let x = g.bin_c("Div", &x, INPUT_STD as f32);
    let feats = net::encoder(&mut g, &weights, &x, cfg.model.encoder.resnet())?;
    let dec = net::decoder(&mut g, &weights, &feats)?;
    let mut attention = None;
    let depth = if groco {
        let sp = net::softplus(&mut g, &dec.raw0);
        let scale = g.scalar(net::exp_theta(&weights)?);
        let d_hat = g.bin("Mul", &sp, &scale);
        // Paper eq. (3): α' = α·[G>0], D = (1−α')·D̂ + α'·G.
        let p = prior.as_deref().expect("GroCo has a prior");
        let alpha = net::attention(&mut g, &weights, &dec.features)?;
        let zero = g.scalar(0.0);
        let has = g.bin("Greater", p, &zero);
        let mask = g.node("Cast", &[&has], vec![("to", Attr::Int(1))]);
        let am = g.bin("Mul", &alpha, &mask);
        attention = Some(am.clone());
        let one = g.scalar(1.0);
        let keep = g.bin("Sub", &one, &am);
        let pred = g.bin("Mul", &keep, &d_hat);
        let gnd = g.bin("Mul", &am, p);
        g.bin("Add", &pred, &gnd)
    } else {
        let (lo, hi) = (1.0 / cfg.model.max_depth_m, 1.0 / cfg.model.min_depth_m);
        let disp = g.un("Sigmoid", &dec.raw0);
        let s = g.bin_c("Mul", &disp, (hi - lo) as f32);
        let s = g.bin_c("Add", &s, lo as f32);
        g.un("Reciprocal", &s)
    };
    let (lo, hi) = (g.scalar(DEFAULT_MIN_DEPTH_M as f32), g.scalar(DEFAULT_MAX_DEPTH_M as f32));
    let clipped = g.node("Clip", &[&depth, &lo, &hi], vec![]);
    // Outputs in the order of the TorchScript export: depth, attention, the in-graph prior.
    g.output(&clipped, "depth", &map(1));
    if let Some(att) = &attention {
        g.output(att, "attention", &map(1));
    }
    if a.camera_inputs {
        let p = prior.as_deref().expect("--camera-inputs has a prior");
        g.output(p, "ground_prior", &map(1));
    }

    let meta = metadata(&file, &cfg, groco, a.camera_inputs, h, w)?;
    let proto = ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
        producer_name: "groco".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: "groco metric monocular depth (GroCo, ECCV 2024); see metadata_props".into(),
        graph: Some(g.finish(if groco { "groco_depth" } else { "monodepth2_depth" })),
        metadata_props: meta.into_iter().map(|(key, value)| StringStringEntryProto { key, value }).collect(),
        ..Default::default()
    };
    Ok(proto.encode_to_vec())
}

/// `metadata_props`: what a deployment needs to feed the model and read its output.
fn metadata(
    file: &std::path::Path,
    cfg: &groco_train::config::Config,
    groco: bool,
    camera_inputs: bool,
    h: i64,
    w: i64,
) -> Result<Vec<(String, String)>> {
    let wm = groco_nn::weights::read_metadata(file)?;
    let from = |k: &str| wm.get(k).cloned().unwrap_or_default();
    let inputs = match (groco, camera_inputs) {
        (false, _) => "image".to_owned(),
        (true, false) => "image,ground_prior".to_owned(),
        (true, true) => format!("image,{}", CAMERA_INPUTS.join(",")),
    };
    let outputs = match (groco, camera_inputs) {
        (false, _) => "depth",
        (true, false) => "depth,attention",
        (true, true) => "depth,attention,ground_prior",
    };
    let mut m = vec![
        ("format", "groco-onnx-v1".to_owned()),
        ("groco_version", env!("CARGO_PKG_VERSION").to_owned()),
        ("architecture", if groco { "groco" } else { "monodepth2" }.to_owned()),
        ("encoder", cfg.model.encoder.as_str().to_owned()),
        ("width_mult", cfg.model.width_mult.to_string()),
        ("input_height", h.to_string()),
        ("input_width", w.to_string()),
        ("inputs", inputs),
        ("outputs", outputs.to_owned()),
        ("image", "N x 3 x H x W float32 RGB in [0, 1], resized to H x W (pixel-area)".to_owned()),
        ("units", "metres".to_owned()),
        ("depth", format!("N x 1 x H x W metres along the optical axis, clipped to [{DEFAULT_MIN_DEPTH_M}, {DEFAULT_MAX_DEPTH_M}]")),
        ("max_ground_depth_m", cfg.data.dataset.max_ground_depth_m.to_string()),
        ("tau", from("tau")),
        ("theta", from("theta")),
        ("training_step", from("step")),
        ("source_weights", file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()),
        (
            "intrinsics_convention",
            "pixels of the H x W network input, pixel centres at integer coordinates (u = column \
             0..W-1, v = row 0..H-1); from a W0 x H0 image: fx*W/W0, fy*H/H0, (cx+0.5)*W/W0-0.5, \
             (cy+0.5)*H/H0-0.5 (docs/conventions.md)"
                .to_owned(),
        ),
    ];
    if groco {
        m.push(("attention", "N x 1 x H x W ground attention in [0, 1], 0 where the prior is 0".to_owned()));
        m.push((
            "ground_prior",
            "N x 1 x H x W metres: depth where each pixel's ray meets the ground plane, 0 = no ground \
             (values > max_ground_depth_m are taken as 0)"
                .to_owned(),
        ));
    }
    if camera_inputs {
        m.push((
            "camera",
            "fx, fy, cx, cy (pixels, intrinsics_convention), height_m (camera centre above the ground, > 0), \
             pitch_deg (> 0 looks up), roll_deg (> 0 clockwise seen from behind): each of shape [N] \
             (docs/conventions.md, camera mount)"
                .to_owned(),
        ));
    }
    Ok(m.into_iter().map(|(k, v)| (k.to_owned(), v)).collect())
}
