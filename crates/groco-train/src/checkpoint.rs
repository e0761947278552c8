//! Checkpoints: weights (safetensors with metadata), optimiser state and the training position,
//! written so that an interruption at any moment leaves a loadable run.
//!
//! Run directory layout:
//! ```text
//! RUN/config.toml                   the resolved configuration
//! RUN/weights.safetensors           latest weights (depth net at the root, pose under pose_encoder./pose.)
//! RUN/checkpoints/step_NNNNNNNN/    weights.safetensors, optimizer.safetensors, state.json
//! RUN/latest.json                   names the newest complete checkpoint directory (written last)
//! ```
//! Each file is written atomically (temp + rename) and `latest.json` only after its checkpoint
//! directory is complete, so `--resume` never sees half a checkpoint.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use groco_nn::weights::{self, TensorSet, WeightsError};
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::adam::Adam;
use crate::config::{Config, ModelKind};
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
}

#[derive(Serialize, Deserialize)]
struct Latest {
    checkpoint: String,
    step: u64,
}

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

/// Saves weights + optimiser + state as `RUN/checkpoints/step_N/`, updates `RUN/weights.safetensors`
/// and then `RUN/latest.json`; keeps the newest `keep` checkpoint directories.
pub fn save_checkpoint(
    run: &Path,
    cfg: &Config,
    model: &Model,
    adam: &Adam,
    state: &TrainState,
    keep: usize,
) -> Result<PathBuf, CheckpointError> {
    let name = format!("step_{:08}", state.step);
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
    // The run's latest weights: a copy of the file just written (temp + rename, like every output).
    let dst = run.join("weights.safetensors");
    let tmp = run.join("weights.safetensors.tmp");
    std::fs::copy(dir.join("weights.safetensors"), &tmp).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &dst).map_err(io(&dst))?;
    let latest = run.join("latest.json");
    let text = serde_json::to_string(&Latest { checkpoint: name.clone(), step: state.step }).expect("serialises");
    groco_core::io::write_atomic(&latest, text.as_bytes()).map_err(io(&latest))?;
    // Prune older checkpoint directories.
    let ckdir = run.join("checkpoints");
    let mut dirs: Vec<String> = std::fs::read_dir(&ckdir)
        .map_err(io(&ckdir))?
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.starts_with("step_") && n != &name)
        .collect();
    dirs.sort();
    let excess = dirs.len().saturating_sub(keep.saturating_sub(1));
    for old in dirs.into_iter().take(excess) {
        let _ = std::fs::remove_dir_all(ckdir.join(old));
    }
    Ok(dir)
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
        message: "no groco config in the metadata (not a groco checkpoint; convert GroCo .pth weights with tools/ref/convert_torchvision.py and load them through the library)".into(),
    })?;
    let cfg = Config::parse(cfg_text, &file)?;
    let model = Model::new(&cfg.model, &cfg.loss, cfg.data.dataset.max_ground_depth_m, device)
        .map_err(|e| CheckpointError::Invalid { path: file.clone(), message: e.to_string() })?;
    weights::load_var_store(&file, &model.vs)?;
    Ok((model, cfg))
}
