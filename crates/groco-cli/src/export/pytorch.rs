//! `groco export --format pytorch`: a directory in GroCo's (and monodepth2's) released layout, so
//! that their PyTorch code loads a groco model:
//!
//! - `encoder.pth`: the depth encoder's state_dict (`encoder.conv1.weight`, `encoder.bn1.*`,
//!   `encoder.layerL.B.*`, with every BatchNorm's `num_batches_tracked`), the unused torchvision
//!   `encoder.fc.weight` / `encoder.fc.bias` as zeros (torchvision's ResNet has them, so a strict
//!   `load_state_dict` wants them), and monodepth2's `height`, `width` (ints) and `use_stereo`
//!   (False);
//! - `depth.pth`: the decoder's state_dict (`decoder.N.conv.conv.*`, `decoder.N.conv.*`) and, for
//!   GroCo models, the ground-attention head `ground_attn.conv{0..4,final}.*` and θ `scale_param`
//!   (1×1×1×1);
//! - `metadata.json`: the metadata of the other exports (input size, τ, θ, units, ...) and the
//!   keys of each file.
//!
//! groco's VarStore paths are these keys already (groco-nn); the values are written bit-exactly
//! (float32, contiguous CPU tensors, `requires_grad` off) by libtorch's serializer
//! (`groco_nn::pth`), loadable with `torch.load(path, weights_only=True)`.
//!
//! The directory is written whole or not at all: into a temporary sibling, then renamed; with
//! `--force` an existing directory is replaced only when it holds nothing but these three files.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use groco_nn::pth::{self, PthValue};
use groco_train::checkpoint::{load_model, resolve_weights};
use groco_train::config::ModelKind;
use serde_json::{json, Value};
use tch::{Device, Kind, Tensor};

use super::ExportArgs;

/// The files of the export directory.
pub const ENCODER_FILE: &str = "encoder.pth";
pub const DEPTH_FILE: &str = "depth.pth";
pub const METADATA_FILE: &str = "metadata.json";

/// torchvision's ImageNet classifier width: the rows of the unused `encoder.fc`.
const FC_CLASSES: i64 = 1000;

pub fn export(a: &ExportArgs) -> Result<()> {
    if a.camera_inputs {
        bail!("--camera-inputs applies to --format onnx / torchscript, not to the .pth weights of --format pytorch");
    }
    check_out(&a.out, a.force)?;
    let file = resolve_weights(&a.weights)?;
    let (model, cfg) =
        tch::no_grad(|| load_model(&file, Device::Cpu)).with_context(|| format!("loading {}", file.display()))?;
    let groco = model.kind == ModelKind::Groco;
    let step: i64 = groco_nn::weights::read_metadata(&file)?.get("step").and_then(|s| s.parse().ok()).unwrap_or(0);

    let mut vars: Vec<(String, Tensor)> =
        model.vs.variables().into_iter().filter(|(k, _)| !k.starts_with("pose")).collect();
    vars.sort_by(|x, y| x.0.cmp(&y.0));
    let plain = |t: &Tensor| t.detach().to_device(Device::Cpu).contiguous().copy();
    let mut encoder = Vec::new();
    let mut depth = Vec::new();
    for (k, t) in &vars {
        if k.starts_with("encoder.") {
            encoder.push((k.clone(), PthValue::Tensor(plain(t))));
            if let Some(bn) = k.strip_suffix(".running_var") {
                encoder.push((format!("{bn}.num_batches_tracked"), PthValue::Tensor(Tensor::from(step))));
            }
        } else {
            depth.push((k.clone(), PthValue::Tensor(plain(t))));
        }
    }
    if encoder.is_empty() || depth.is_empty() {
        bail!("{}: the model has no encoder.* or no decoder weights", file.display());
    }
    let fc_in = model.depth.encoder().num_ch_enc()[4];
    encoder.push((
        "encoder.fc.weight".into(),
        PthValue::Tensor(Tensor::zeros([FC_CLASSES, fc_in], (Kind::Float, Device::Cpu))),
    ));
    encoder.push(("encoder.fc.bias".into(), PthValue::Tensor(Tensor::zeros([FC_CLASSES], (Kind::Float, Device::Cpu)))));
    encoder.push(("height".into(), PthValue::Int(cfg.data.dataset.height as i64)));
    encoder.push(("width".into(), PthValue::Int(cfg.data.dataset.width as i64)));
    encoder.push(("use_stereo".into(), PthValue::Bool(false)));

    let mut meta = super::torchscript::metadata(&file, &cfg, groco, false, "groco-pytorch-v1")?;
    let keys = |entries: &[(String, PthValue)]| -> Value {
        entries.iter().map(|(k, _)| Value::from(k.as_str())).collect::<Vec<_>>().into()
    };
    meta.insert(
        "files".into(),
        json!({
            ENCODER_FILE: {
                "what": "depth encoder state_dict (torchvision ResNet under encoder.*; encoder.fc.* are unused zeros) + height, width, use_stereo",
                "in_channels": if groco { 4 } else { 3 },
                "keys": keys(&encoder),
            },
            DEPTH_FILE: {
                "what": if groco {
                    "depth decoder state_dict (decoder.*) + ground-attention head (ground_attn.*) + theta (scale_param)"
                } else {
                    "depth decoder state_dict (decoder.*)"
                },
                "keys": keys(&depth),
            },
        }),
    );
    meta.insert(
        "output".into(),
        json!(if groco {
            "depth = softplus(outconv0) * exp(scale_param); fused with the ground prior by the attention: (1 - a') * depth + a' * G, a' = a * [G > 0]"
        } else {
            "disp = sigmoid(outconv0); depth = 1 / (1/max_depth + (1/min_depth - 1/max_depth) * disp)"
        }),
    );
    if !groco {
        meta.insert("min_depth_m".into(), json!(cfg.model.min_depth_m));
        meta.insert("max_depth_m".into(), json!(cfg.model.max_depth_m));
    }
    let meta_text = serde_json::to_string_pretty(&Value::Object(meta))? + "\n";

    let parent = parent_dir(&a.out);
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = a.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .tempdir_in(parent)
        .with_context(|| format!("creating a temporary directory in {}", parent.display()))?;
    pth::save(&tmp.path().join(ENCODER_FILE), &encoder)?;
    pth::save(&tmp.path().join(DEPTH_FILE), &depth)?;
    groco_core::io::write_atomic(&tmp.path().join(METADATA_FILE), meta_text.as_bytes())
        .with_context(|| format!("writing {METADATA_FILE} in {}", tmp.path().display()))?;
    replace_dir(tmp, &a.out)?;
    println!(
        "{}: {ENCODER_FILE} ({} entries), {DEPTH_FILE} ({} entries), {METADATA_FILE}",
        a.out.display(),
        encoder.len(),
        depth.len()
    );
    Ok(())
}

fn parent_dir(p: &Path) -> &Path {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// `--out` must be absent, or (with `--force`) a directory holding only an earlier export's files.
fn check_out(out: &Path, force: bool) -> Result<()> {
    if out.file_name().is_none() {
        bail!("--out {}: give the path of the directory to write", out.display());
    }
    if !out.exists() {
        return Ok(());
    }
    if !out.is_dir() {
        bail!("--out {}: exists and is not a directory (--format pytorch writes a directory)", out.display());
    }
    if !force {
        bail!("--out {}: already exists (pass --force to replace it)", out.display());
    }
    let ours = [ENCODER_FILE, DEPTH_FILE, METADATA_FILE];
    for e in std::fs::read_dir(out).with_context(|| format!("reading {}", out.display()))? {
        let name = e.with_context(|| format!("reading {}", out.display()))?.file_name();
        if !ours.iter().any(|o| name == *o) {
            bail!(
                "--out {}: --force replaces only an earlier groco export --format pytorch, and this directory \
                 holds {:?}; nothing written",
                out.display(),
                name.to_string_lossy()
            );
        }
    }
    Ok(())
}

/// Moves the complete temporary directory to `out`, an earlier export there moved aside first
/// and removed after.
fn replace_dir(tmp: tempfile::TempDir, out: &Path) -> Result<()> {
    let old: Option<PathBuf> = if out.exists() {
        let aside = tmp.path().with_extension("old");
        std::fs::rename(out, &aside).with_context(|| format!("moving the earlier {} aside", out.display()))?;
        Some(aside)
    } else {
        None
    };
    let src = tmp.keep();
    if let Err(e) = std::fs::rename(&src, out) {
        if let Some(aside) = &old {
            let _ = std::fs::rename(aside, out);
        }
        let _ = std::fs::remove_dir_all(&src);
        return Err(anyhow!("writing {}: {e}", out.display()));
    }
    if let Some(aside) = old {
        std::fs::remove_dir_all(&aside).with_context(|| format!("removing the earlier export {}", aside.display()))?;
    }
    Ok(())
}
