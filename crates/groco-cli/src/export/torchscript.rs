//! `groco export --format torchscript`: the depth network with the GroCo fusion as a traced
//! TorchScript module (`torch.jit.load` in Python, `torch::jit::load` in C++), with the inputs and
//! outputs of the ONNX export (see `onnx.rs`): what `Model::predict` (`groco infer`) computes.
//!
//! `forward(image, ground_prior) -> (depth, attention)` for GroCo models: `image` N×3×H×W RGB in
//! [0, 1], `ground_prior` N×1×H×W metres (0 = no ground; values beyond `max_ground_depth_m` count
//! as none, zeroed in the graph as groco does), `depth` N×1×H×W metres clipped to [0.1, 100],
//! `attention` α masked by the prior. monodepth2 models: `forward(image) -> depth`.
//! `--camera-inputs`: `forward(image, fx, fy, cx, cy, height_m, pitch_deg, roll_deg) -> (depth,
//! attention, ground_prior)`, each camera value of shape [N] (pixels of the H×W input and the
//! mount of docs/conventions.md), the prior computed in the graph as the ONNX export does.
//!
//! The module is traced through groco's own forward (`Model::predict`, eval mode: BatchNorm on its
//! running statistics, scale 0 only) on the CPU in float32, the weights recorded as graph
//! constants, by `groco_nn::pth::trace_module` (libtorch's tracer as `tch::CModule::create_by_tracing`
//! drives it, but several outputs returned as one tuple, the inputs named, and the device the
//! trace pins tensor creations and conversions to replaced by the first input's). The batch size N
//! is free (no op of the forward reads it); H×W is fixed to the weights' input size. A JSON beside
//! the file (`MODEL.pt` → `MODEL.json`) holds the metadata: the keys of the ONNX export's
//! `metadata_props`, plus `outputs`, the trace's libtorch version and a `torchscript` note.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use groco_nn::depth_net::{clip_ground_prior, DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
use groco_train::checkpoint::{load_model, resolve_weights};
use groco_train::config::{Config, ModelKind};
use groco_train::model::Model;
use serde_json::{json, Map, Value};
use tch::{Device, Kind, Tensor};

use super::ExportArgs;

/// Names of the camera inputs of `--camera-inputs`, in the order of the ONNX export.
pub const CAMERA_INPUTS: [&str; 7] = ["fx", "fy", "cx", "cy", "height_m", "pitch_deg", "roll_deg"];

/// Writes `--out` (the module) and its metadata JSON, each atomically; existing files only with
/// `--force`.
pub fn export(a: &ExportArgs) -> Result<()> {
    let json_path = metadata_path(&a.out)?;
    for p in [&a.out, &json_path] {
        if p.is_dir() {
            bail!("--out {}: {} is a directory; give the path of the .pt file to write", a.out.display(), p.display());
        }
        if p.exists() && !a.force {
            bail!("--out {}: {} already exists (pass --force to replace it)", a.out.display(), p.display());
        }
    }
    let file = resolve_weights(&a.weights)?;
    let (mut model, cfg) = load_model(&file, Device::Cpu).with_context(|| format!("loading {}", file.display()))?;
    // Constants of the traced graph: the tracer refuses tensors that require grad.
    model.vs.freeze();
    let groco = model.kind == ModelKind::Groco;
    if a.camera_inputs && !groco {
        bail!("{}: --camera-inputs needs a GroCo model (architecture groco); this one is monodepth2", file.display());
    }
    let (h, w) = (cfg.data.dataset.height as i64, cfg.data.dataset.width as i64);
    let bytes =
        trace(&model, h, w, a.camera_inputs).with_context(|| format!("tracing {} to TorchScript", file.display()))?;
    groco_core::io::write_atomic(&a.out, &bytes).with_context(|| format!("writing {}", a.out.display()))?;

    let mut meta = metadata(&file, &cfg, groco, a.camera_inputs, "groco-torchscript-v1")?;
    meta.insert("outputs".into(), json!(outputs(groco, a.camera_inputs).join(",")));
    meta.insert("libtorch_version".into(), json!(groco_nn::LIBTORCH_VERSION));
    meta.insert(
        "torchscript".into(),
        json!(format!(
            "traced on the CPU in float32, eval mode; forward({}), inputs by position or name; batch N free, \
             H x W fixed; its ops run on the inputs' device, its weights where torch.jit.load's map_location puts them",
            inputs(groco, a.camera_inputs).join(", ")
        )),
    );
    let text = serde_json::to_string_pretty(&Value::Object(meta))? + "\n";
    groco_core::io::write_atomic(&json_path, text.as_bytes())
        .with_context(|| format!("writing {}", json_path.display()))?;
    println!(
        "{}: TorchScript ({} -> {}), {:.1} MB; metadata {}",
        a.out.display(),
        inputs(groco, a.camera_inputs).join(", "),
        outputs(groco, a.camera_inputs).join(", "),
        bytes.len() as f64 / 1e6,
        json_path.display()
    );
    Ok(())
}

/// `MODEL.pt` → `MODEL.json` (refused when that is `--out` itself).
pub fn metadata_path(out: &Path) -> Result<PathBuf> {
    let p = out.with_extension("json");
    if p == out || out.file_name().is_none() {
        bail!("--out {}: give a file name such as model.pt (the metadata goes beside it as .json)", out.display());
    }
    Ok(p)
}

/// The module's inputs, in call order.
fn inputs(groco: bool, camera_inputs: bool) -> Vec<&'static str> {
    match (groco, camera_inputs) {
        (false, _) => vec!["image"],
        (true, false) => vec!["image", "ground_prior"],
        (true, true) => [&["image"][..], &CAMERA_INPUTS[..]].concat(),
    }
}

/// The module's outputs, in order (one output: a tensor; several: a tuple).
fn outputs(groco: bool, camera_inputs: bool) -> Vec<&'static str> {
    match (groco, camera_inputs) {
        (false, _) => vec!["depth"],
        (true, false) => vec!["depth", "attention"],
        (true, true) => vec!["depth", "attention", "ground_prior"],
    }
}

/// The traced module's bytes: `Model::predict` after the prior's zeroing (or its computation from
/// the camera), outputs in the order of [`outputs`]. Example inputs: batch 1, a level camera's prior.
fn trace(model: &Model, h: i64, w: i64, camera_inputs: bool) -> Result<Vec<u8>> {
    let groco = model.kind == ModelKind::Groco;
    let max_ground = model.max_ground_depth_m;
    let opts = (Kind::Float, Device::Cpu);
    let image = (Tensor::arange(3 * h * w, opts).view([1, 3, h, w]) * (1.0 / (3 * h * w) as f64)).contiguous();
    let level = example_camera(h, w);
    let mut example = vec![image];
    if groco && camera_inputs {
        example.extend(level);
    } else if groco {
        example.push(tch::no_grad(|| camera_prior(&level, h, w, max_ground)));
    }
    let forward = |xs: &[Tensor]| -> Result<Vec<Tensor>, String> {
        tch::no_grad(|| {
            let rgb = &xs[0];
            let (prior, computed) = match (groco, camera_inputs) {
                (true, true) => {
                    let g = camera_prior(&xs[1..], h, w, max_ground);
                    (g.shallow_clone(), Some(g))
                }
                (true, false) => (clip_ground_prior(&xs[1], max_ground), None),
                // monodepth2: Model::predict reads only the prior's size.
                (false, _) => (Tensor::zeros([1, 1, h, w], opts), None),
            };
            let (depth, attention) =
                model.predict(rgb, &prior, DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M).map_err(|e| e.to_string())?;
            let mut out = vec![depth];
            if groco {
                out.push(attention.ok_or("the GroCo model gave no attention")?);
            }
            out.extend(computed);
            Ok(out)
        })
    };
    let name = if groco { "GrocoDepth" } else { "Monodepth2Depth" };
    Ok(groco_nn::pth::trace_module(name, &example, &inputs(groco, camera_inputs), forward)?)
}

/// A level camera 1.65 m above the ground with monodepth2's KITTI intrinsics at `w`×`h`, each
/// value a tensor of shape [1] (the order of [`CAMERA_INPUTS`]).
fn example_camera(h: i64, w: i64) -> Vec<Tensor> {
    let (w, h) = (w as f32, h as f32);
    [0.58 * w, 1.92 * h, 0.5 * w, 0.5 * h, 1.65, 0.0, 0.0].iter().map(|&v| Tensor::from_slice(&[v])).collect()
}

/// The ground prior N×1×H×W of the camera `cam` = [fx, fy, cx, cy, height_m, pitch_deg,
/// roll_deg] (each [N]), groco-core's camera-mode prior: the ground normal
/// `n = (sin r, cos r·cos p, −cos r·sin p)` (docs/conventions.md, camera mount) and
/// `G(u, v) = h / (n·K⁻¹[u, v, 1])`, 0 where that is not positive, not finite or beyond `max_m`.
/// The same formula as the ONNX export's `camera::ground_prior`.
pub fn camera_prior(cam: &[Tensor], h: i64, w: i64, max_m: f64) -> Tensor {
    let c: Vec<Tensor> = cam.iter().map(|t| t.to_kind(Kind::Float).reshape([-1, 1, 1, 1])).collect();
    let (fx, fy, cx, cy, height) = (&c[0], &c[1], &c[2], &c[3], &c[4]);
    let deg = std::f64::consts::PI / 180.0;
    let (p, r) = (&c[5] * deg, &c[6] * deg);
    let (nx, ny, nz) = (r.sin(), r.cos() * p.cos(), -(r.cos() * p.sin()));
    let a = nx / fx;
    let b = ny / fy;
    let c0 = nz - &a * cx - &b * cy;
    let opts = (Kind::Float, Device::Cpu);
    let u = Tensor::arange(w, opts).view([1, 1, 1, w]);
    let v = Tensor::arange(h, opts).view([1, 1, h, 1]);
    let den = &a * u + (&b * v + c0);
    let g = height / den;
    // NaN fails both comparisons; ±inf fails one of them.
    let ok = g.gt(0.0).logical_and(&g.le(max_m));
    g.where_self(&ok, &g.zeros_like())
}

/// The metadata of an export of `file`, `format` naming the export: the keys of the ONNX export's
/// `metadata_props`, numbers as JSON numbers and τ as its JSON object.
pub(super) fn metadata(
    file: &Path,
    cfg: &Config,
    groco: bool,
    camera_inputs: bool,
    format: &str,
) -> Result<Map<String, Value>> {
    let wm = groco_nn::weights::read_metadata(file)?;
    let from = |k: &str| wm.get(k).cloned().unwrap_or_default();
    let number = |k: &str| -> Value {
        let s = from(k);
        s.parse::<i64>().map(Value::from).or_else(|_| s.parse::<f64>().map(Value::from)).unwrap_or(if s.is_empty() {
            Value::Null
        } else {
            Value::String(s)
        })
    };
    let d = &cfg.data.dataset;
    let tau = serde_json::from_str::<Value>(&from("tau")).unwrap_or(Value::Null);
    let mut m = Map::new();
    let mut put = |k: &str, v: Value| {
        m.insert(k.to_owned(), v);
    };
    put("format", json!(format));
    put("groco_version", json!(env!("CARGO_PKG_VERSION")));
    put("architecture", json!(if groco { "groco" } else { "monodepth2" }));
    put("encoder", json!(cfg.model.encoder.as_str()));
    put("width_mult", json!(cfg.model.width_mult));
    put("input_height", json!(d.height));
    put("input_width", json!(d.width));
    put("inputs", json!(inputs(groco, camera_inputs).join(",")));
    put("image", json!("N x 3 x H x W float32 RGB in [0, 1], resized to H x W (pixel-area)"));
    put("units", json!("metres"));
    put(
        "depth",
        json!(format!(
            "N x 1 x H x W metres along the optical axis, clipped to [{DEFAULT_MIN_DEPTH_M}, {DEFAULT_MAX_DEPTH_M}]"
        )),
    );
    put("max_ground_depth_m", json!(d.max_ground_depth_m));
    put("tau", tau);
    put("theta", number("theta"));
    put("training_step", number("step"));
    put("source_weights", json!(file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()));
    put(
        "intrinsics_convention",
        json!(
            "pixels of the H x W network input, pixel centres at integer coordinates (u = column \
             0..W-1, v = row 0..H-1); from a W0 x H0 image: fx*W/W0, fy*H/H0, (cx+0.5)*W/W0-0.5, \
             (cy+0.5)*H/H0-0.5 (docs/conventions.md)"
        ),
    );
    if groco {
        put("attention", json!("N x 1 x H x W ground attention in [0, 1], 0 where the prior is 0"));
        put(
            "ground_prior",
            json!(
                "N x 1 x H x W metres: depth where each pixel's ray meets the ground plane, 0 = no ground \
                 (values > max_ground_depth_m are taken as 0)"
            ),
        );
    }
    if camera_inputs {
        put(
            "camera",
            json!(
                "fx, fy, cx, cy (pixels, intrinsics_convention), height_m (camera centre above the ground, > 0), \
                 pitch_deg (> 0 looks up), roll_deg (> 0 clockwise seen from behind): each of shape [N] \
                 (docs/conventions.md, camera mount)"
            ),
        );
    }
    Ok(m)
}
