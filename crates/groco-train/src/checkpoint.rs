//! Checkpoints: weights (safetensors with metadata), optimiser state and the training position,
//! written so that an interruption at any moment leaves a loadable run.
//!
//! Run directory layout:
//! ```text
//! RUN/config.toml                   the resolved configuration
//! RUN/weights.safetensors           latest weights (depth net at the root, pose under pose_encoder./pose.)
//! RUN/checkpoints/step_NNNNNNNN/    weights.safetensors, optimizer.safetensors, state.json
//! RUN/latest.json                   names the newest complete checkpoint directory (written last)
//! RUN/.lock                         flock-ed by the trainer using the run; holds its pid
//! ```
//! Each file is written atomically (temp + rename) and `latest.json` only after its checkpoint
//! directory is complete, so `--resume` never sees half a checkpoint. A checkpoint whose weights or
//! Adam moments hold a NaN or an infinity is never written ([`first_non_finite`]).

use std::collections::HashMap;
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use groco_nn::weights::{self, TensorSet, WeightsError};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::config::{Config, ModelConfig, ModelKind};
use crate::model::Model;

/// Errors saving or restoring a checkpoint / model.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("{what} tensor {tensor} is not finite (NaN or infinite) at step {step}: checkpoint not written")]
    NonFinite { what: &'static str, tensor: String, step: u64 },
    #[error(
        "run directory {run} is in use by another groco train ({holder}): wait for it to end, or \
         choose another --out"
    )]
    Locked { run: PathBuf, holder: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io { path: path.to_owned(), source }
}

/// Where training stands; saved with every checkpoint.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct TrainState {
    /// Optimiser steps done.
    pub step: u64,
    /// Epoch in progress and batches of it already done.
    pub epoch: u64,
    pub batch_in_epoch: u64,
    /// θ after initialisation (for the record).
    pub theta: Option<f64>,
    pub finished: bool,
    /// The step after which `optim.budget_decay_fraction` lowered the rates (None = not yet).
    #[serde(default)]
    pub budget_decay_step: Option<u64>,
    /// Total training loss of the last step before this checkpoint (always finite: a non-finite
    /// loss stops training before its update); None before the first step.
    #[serde(default)]
    pub loss: Option<f64>,
    /// Samples of the epoch in progress done by all ranks together (None in checkpoints from before
    /// data-parallel training: `batch_in_epoch` batches of one rank): where a resumed run goes on,
    /// whatever its world size.
    #[serde(default)]
    pub samples_in_epoch: Option<u64>,
    /// Ranks of the run that wrote the checkpoint (None: one, before data-parallel training).
    #[serde(default)]
    pub world_size: Option<u64>,
}

#[derive(Serialize, Deserialize)]
struct Latest {
    checkpoint: String,
    step: u64,
}

/// Weights-file metadata key saying whether the file's pose network was trained: absent = it was;
/// [`POSE_WEIGHTS_UNTRAINED`] = it is the untrained one of an import without pose weights.
pub const POSE_WEIGHTS_KEY: &str = "pose_weights";
/// [`POSE_WEIGHTS_KEY`]'s value for an untrained pose network (`train --init` does not load it).
pub const POSE_WEIGHTS_UNTRAINED: &str = "untrained";

/// Weights-file metadata: what the model is, so `eval`/`infer` can rebuild it.
pub fn weights_metadata(cfg: &Config, model: &Model, step: u64) -> HashMap<String, String> {
    let d = &cfg.data.dataset;
    let mut m = HashMap::new();
    m.insert("format".into(), "groco-weights-v1".into());
    m.insert(
        "architecture".into(),
        match cfg.model.kind {
            ModelKind::Groco => "groco".into(),
            ModelKind::Monodepth2 => "monodepth2".into(),
        },
    );
    m.insert("encoder".into(), cfg.model.encoder.as_str().into());
    m.insert("width_mult".into(), cfg.model.width_mult.to_string());
    m.insert("height".into(), d.height.to_string());
    m.insert("width".into(), d.width.to_string());
    m.insert("units".into(), "metres".into());
    m.insert("max_ground_depth_m".into(), d.max_ground_depth_m.to_string());
    m.insert("tau".into(), serde_json::to_string(&d.tau).unwrap_or_default());
    if let Some(t) = model.depth.theta() {
        m.insert("theta".into(), t.double_value(&[]).to_string());
    }
    m.insert("step".into(), step.to_string());
    m.insert("config".into(), cfg.to_toml());
    m
}

/// The first tensor of the model (parameters and buffers) or of Adam's moments holding a NaN or an
/// infinity, as `("weights" | "optimizer", name)`. One f64 sum per floating-point tensor: the sum
/// of f32 values cannot overflow an f64, so it is finite exactly when every element is.
pub fn first_non_finite(model: &Model, adam: &Adam) -> Option<(&'static str, String)> {
    if let Some(k) = first_non_finite_weight(model) {
        return Some(("weights", k));
    }
    adam.state_tensors().into_iter().find(|(_, t)| !is_finite_tensor(t)).map(|(k, _)| ("optimizer", k))
}

/// The name of the first (in key order) weight or buffer of `model` holding a NaN or an infinity.
pub fn first_non_finite_weight(model: &Model) -> Option<String> {
    let mut vars: Vec<(String, Tensor)> = model.vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars.into_iter().find(|(_, t)| !is_finite_tensor(t)).map(|(k, _)| k)
}

/// Whether every element is finite: their f64 sum is finite exactly then (one reduction).
fn is_finite_tensor(t: &Tensor) -> bool {
    !matches!(t.kind(), Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16)
        || tch::no_grad(|| t.sum(Kind::Double).double_value(&[])).is_finite()
}

/// Saves weights + optimiser + state as `RUN/checkpoints/step_N/`, updates `RUN/weights.safetensors`
/// and then `RUN/latest.json`; keeps the newest `keep` checkpoint directories (at least 2: the one
/// before the new one is the last whose weights are known to give a finite loss). Refuses, writing
/// nothing, when a weight or moment is not finite ([`CheckpointError::NonFinite`]).
pub fn save_checkpoint(
    run: &Path,
    cfg: &Config,
    model: &Model,
    adam: &Adam,
    state: &TrainState,
    keep: usize,
) -> Result<PathBuf, CheckpointError> {
    if let Some((what, tensor)) = first_non_finite(model, adam) {
        return Err(CheckpointError::NonFinite { what, tensor, step: state.step });
    }
    let name = checkpoint_name(state.step);
    let dir = run.join("checkpoints").join(&name);
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let meta = weights_metadata(cfg, model, state.step);
    weights::save_var_store(&dir.join("weights.safetensors"), &model.vs, &meta)?;
    let mut opt = TensorSet::new();
    for (k, t) in adam.state_tensors() {
        opt.insert(k, t)?;
    }
    weights::save(&dir.join("optimizer.safetensors"), &opt, &HashMap::new())?;
    let state_path = dir.join("state.json");
    let state_json = serde_json::to_string_pretty(state).expect("state serialises");
    groco_core::io::write_atomic(&state_path, state_json.as_bytes()).map_err(io(&state_path))?;
    publish(run, &name, state.step)?;
    // Prune older checkpoint directories.
    let ckdir = run.join("checkpoints");
    let mut dirs: Vec<String> = std::fs::read_dir(&ckdir)
        .map_err(io(&ckdir))?
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.starts_with("step_") && n != &name)
        .collect();
    dirs.sort();
    let excess = dirs.len().saturating_sub(keep.max(2) - 1);
    for old in dirs.into_iter().take(excess) {
        let _ = std::fs::remove_dir_all(ckdir.join(old));
    }
    Ok(dir)
}

/// `step_NNNNNNNN`: the directory name of the checkpoint at `step`.
pub fn checkpoint_name(step: u64) -> String {
    format!("step_{step:08}")
}

/// Makes checkpoint `name` the run's current one: `RUN/weights.safetensors` becomes a copy of its
/// weights (temp + rename), then `RUN/latest.json` names it.
fn publish(run: &Path, name: &str, step: u64) -> Result<(), CheckpointError> {
    let dir = run.join("checkpoints").join(name);
    let dst = run.join("weights.safetensors");
    let tmp = run.join("weights.safetensors.tmp");
    std::fs::copy(dir.join("weights.safetensors"), &tmp).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &dst).map_err(io(&dst))?;
    let latest = run.join("latest.json");
    let text = serde_json::to_string(&Latest { checkpoint: name.to_owned(), step }).expect("serialises");
    groco_core::io::write_atomic(&latest, text.as_bytes()).map_err(io(&latest))
}

/// A complete checkpoint directory of a run and its state.
#[derive(Clone, Debug)]
pub struct CheckpointInfo {
    pub dir: PathBuf,
    pub name: String,
    pub state: TrainState,
}

/// The newest complete checkpoint of `run` (weights, optimiser and a readable `state.json`) with
/// a step below `before_step`. After a non-finite loss at the forward pass of step `s`, the
/// checkpoints below `s` are the good ones: their weights are finite (never written otherwise) and
/// gave finite losses (training got past them); the one at `s` itself gave the non-finite loss.
pub fn last_checkpoint_before(run: &Path, before_step: u64) -> Option<CheckpointInfo> {
    let ckdir = run.join("checkpoints");
    let mut names: Vec<String> = std::fs::read_dir(&ckdir)
        .ok()?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.strip_prefix("step_").and_then(|s| s.parse::<u64>().ok()).is_some_and(|s| s < before_step))
        .collect();
    names.sort();
    names.into_iter().rev().find_map(|name| {
        let dir = ckdir.join(&name);
        let complete = ["weights.safetensors", "optimizer.safetensors"].iter().all(|f| dir.join(f).is_file());
        let state: TrainState = serde_json::from_str(&std::fs::read_to_string(dir.join("state.json")).ok()?).ok()?;
        (complete && state.step < before_step && state.loss.is_none_or(f64::is_finite)).then_some(CheckpointInfo {
            dir,
            name,
            state,
        })
    })
}

/// The step `RUN/latest.json` names, if it is readable.
pub fn latest_step(run: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(run.join("latest.json")).ok()?;
    serde_json::from_str::<Latest>(&text).ok().map(|l| l.step)
}

/// Makes `info` the run's current checkpoint again (`weights.safetensors`, `latest.json`), after a
/// later one turned out to give a non-finite loss.
pub fn roll_back_to(run: &Path, info: &CheckpointInfo) -> Result<(), CheckpointError> {
    publish(run, &info.name, info.state.step)
}

/// The name of the lock file in a run directory.
pub const LOCK_FILE: &str = ".lock";

/// An exclusive advisory lock (`flock`) on `RUN/.lock`, held by the trainer using the run. The OS
/// drops it when the process ends however it ends (kill -9 included), so no lock is ever stale.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
}

impl RunLock {
    /// Locks `run` (which must exist) and writes this process's pid into the lock file; refuses
    /// with [`CheckpointError::Locked`], naming the holder's pid, when another process holds it.
    pub fn acquire(run: &Path) -> Result<Self, CheckpointError> {
        let path = run.join(LOCK_FILE);
        let mut file =
            OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io(&path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                let holder = match text.trim().parse::<u32>() {
                    Ok(pid) => format!("pid {pid}"),
                    Err(_) => "pid not yet written".to_owned(),
                };
                return Err(CheckpointError::Locked { run: run.to_owned(), holder });
            }
            Err(TryLockError::Error(e)) => return Err(io(&path)(e)),
        }
        file.set_len(0).map_err(io(&path))?;
        writeln!(file, "{}", std::process::id()).map_err(io(&path))?;
        Ok(RunLock { _file: file })
    }
}

/// Restores weights, optimiser state and position from `RUN/latest.json`.
pub fn load_checkpoint(run: &Path, model: &Model, adam: &mut Adam) -> Result<TrainState, CheckpointError> {
    let latest = run.join("latest.json");
    let text = std::fs::read_to_string(&latest).map_err(io(&latest))?;
    let l: Latest = serde_json::from_str(&text)
        .map_err(|e| CheckpointError::Invalid { path: latest.clone(), message: e.to_string() })?;
    let dir = run.join("checkpoints").join(&l.checkpoint);
    weights::load_var_store(&dir.join("weights.safetensors"), &model.vs)?;
    let mut opt = TensorSet::new();
    for (k, t) in adam.state_tensors() {
        opt.insert(k, t)?;
    }
    let lo = weights::LoadOptions { ignore_suffixes: vec![], ignore_prefixes: vec![] };
    weights::load(&dir.join("optimizer.safetensors"), &opt, &lo)?;
    adam.sync_step_from_state();
    let sp = dir.join("state.json");
    let st = std::fs::read_to_string(&sp).map_err(io(&sp))?;
    serde_json::from_str(&st).map_err(|e| CheckpointError::Invalid { path: sp, message: e.to_string() })
}

/// Resolves `--weights RUN_DIR_OR_FILE` to a weights file.
pub fn resolve_weights(path: &Path) -> Result<PathBuf, CheckpointError> {
    if path.is_dir() {
        let f = path.join("weights.safetensors");
        if f.is_file() {
            return Ok(f);
        }
        return Err(CheckpointError::Invalid {
            path: path.to_owned(),
            message: "is a directory without weights.safetensors (not a groco run directory)".into(),
        });
    }
    if path.is_file() {
        return Ok(path.to_owned());
    }
    Err(CheckpointError::Invalid { path: path.to_owned(), message: "no such run directory or weights file".into() })
}

/// Rebuilds a trained model from a weights file (or run directory) and its metadata.
/// Returns the model and the configuration it was trained with.
pub fn load_model(path: &Path, device: Device) -> Result<(Model, Config), CheckpointError> {
    let file = resolve_weights(path)?;
    let meta = weights::read_metadata(&file)?;
    let cfg_text = meta.get("config").ok_or_else(|| CheckpointError::Invalid {
        path: file.clone(),
        message: "no groco config in the metadata (not a groco checkpoint; import GroCo / Monodepth2 .pth weights with `groco import-weights`)".into(),
    })?;
    let cfg = Config::parse(cfg_text, &file)?;
    let model = Model::new(&cfg.model, &cfg.loss, cfg.data.dataset.max_ground_depth_m, device)
        .map_err(|e| CheckpointError::Invalid { path: file.clone(), message: e.to_string() })?;
    weights::load_var_store(&file, &model.vs)?;
    Ok((model, cfg))
}

/// A checkpoint to start a new run from (`groco train --init`), checked against the run's config.
#[derive(Clone, Debug)]
pub struct InitCheckpoint {
    /// The weights file.
    pub file: PathBuf,
    /// The configuration it was trained (or imported) with.
    pub config: Config,
    /// Whether its pose network is trained (loaded) or not (the run's starts from scratch / ImageNet).
    pub pose_trained: bool,
}

/// The model keys whose values decide the tensors' shapes: `(key, checkpoint value, config value)`
/// for each that differs (the pose network's only when `with_pose`).
pub fn architecture_differences(
    ckpt: &ModelConfig,
    cfg: &ModelConfig,
    with_pose: bool,
) -> Vec<(String, String, String)> {
    let kind = |k: ModelKind| match k {
        ModelKind::Groco => "groco".to_string(),
        ModelKind::Monodepth2 => "monodepth2".to_string(),
    };
    let mut keys = vec![
        ("model.kind", kind(ckpt.kind), kind(cfg.kind)),
        ("model.encoder", ckpt.encoder.as_str().to_string(), cfg.encoder.as_str().to_string()),
        ("model.width_mult", ckpt.width_mult.to_string(), cfg.width_mult.to_string()),
    ];
    if with_pose {
        keys.push(("model.pose_encoder", ckpt.pose_encoder.as_str().into(), cfg.pose_encoder.as_str().into()));
        keys.push(("model.pose_width_mult", ckpt.pose_width_mult.to_string(), cfg.pose_width_mult.to_string()));
    }
    keys.into_iter().filter(|(_, a, b)| a != b).map(|(k, a, b)| (k.to_string(), a, b)).collect()
}

/// Reads the checkpoint `path` (a run directory or weights file) for `--init` and refuses it when
/// its networks differ from `cfg`'s model, listing every differing key with both values. The pose
/// network's architecture matters only when the checkpoint's pose network is trained.
pub fn check_init(path: &Path, cfg: &Config) -> Result<InitCheckpoint, CheckpointError> {
    let file = resolve_weights(path)?;
    let meta = weights::read_metadata(&file)?;
    let text = meta.get("config").ok_or_else(|| CheckpointError::Invalid {
        path: file.clone(),
        message: "no groco config in the metadata (not a groco checkpoint; import GroCo / Monodepth2 .pth \
                  weights with `groco import-weights` first)"
            .into(),
    })?;
    let config = Config::parse(text, &file)?;
    let pose_trained = meta.get(POSE_WEIGHTS_KEY).map(String::as_str) != Some(POSE_WEIGHTS_UNTRAINED);
    let diff = architecture_differences(&config.model, &cfg.model, pose_trained);
    if !diff.is_empty() {
        let list: Vec<String> = diff.iter().map(|(k, a, b)| format!("{k}: {a} (checkpoint) vs {b} (config)")).collect();
        return Err(CheckpointError::Invalid {
            path: file,
            message: format!(
                "--init: the checkpoint's architecture differs from the config's [model]: {}. Set these keys \
                 in the config to the checkpoint's values",
                list.join("; ")
            ),
        });
    }
    Ok(InitCheckpoint { file, config, pose_trained })
}

/// Loads an [`InitCheckpoint`]'s weights into `model`: the depth network, and the pose network when
/// the checkpoint's is trained (else `model`'s is left as it is). Strict: every tensor must fit.
pub fn load_init(init: &InitCheckpoint, model: &Model) -> Result<(), CheckpointError> {
    let mut set = TensorSet::from_var_store(&model.vs);
    let pose = ["pose_encoder.", "pose."];
    let mut opts = weights::LoadOptions::default();
    if !init.pose_trained {
        set.retain(|k| !pose.iter().any(|p| k.starts_with(p)));
        opts.ignore_prefixes = pose.iter().map(|p| p.to_string()).collect();
    }
    weights::load(&init.file, &set, &opts)?;
    Ok(())
}
