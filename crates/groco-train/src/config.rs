//! Training configuration: one TOML file (`configs/*.toml`) with `[model]`, `[loss]`, `[optim]`,
//! `[train]` and `[data]` tables. Every departure from the paper is a named option here, with the
//! paper's value as the default unless the option says otherwise.

use std::path::{Path, PathBuf};

use groco_core::dataset::DatasetOptions;
use serde::{Deserialize, Serialize};

/// Errors reading or checking a config file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config {path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// Which model is trained: GroCo (ground channel, attention, metric output) or the Monodepth2 baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    Groco,
    Monodepth2,
}

/// ResNet depth by name in configs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EncoderName {
    Resnet18,
    Resnet34,
    Resnet50,
}

impl EncoderName {
    pub fn resnet(self) -> groco_nn::resnet::ResnetDepth {
        match self {
            EncoderName::Resnet18 => groco_nn::resnet::ResnetDepth::R18,
            EncoderName::Resnet34 => groco_nn::resnet::ResnetDepth::R34,
            EncoderName::Resnet50 => groco_nn::resnet::ResnetDepth::R50,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            EncoderName::Resnet18 => "resnet18",
            EncoderName::Resnet34 => "resnet34",
            EncoderName::Resnet50 => "resnet50",
        }
    }
}

/// Initial value of GroCo's output scale θ (D̂ = softplus(x)·exp(θ)).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ThetaInit {
    /// A fixed value (the released code: 3.5, i.e. ≈ 23 m at init).
    Value(f64),
    /// `"median_ground"`: θ such that the initial depth equals the median valid ground-prior depth of
    /// the first training batch (feasibility.md: a frozen θ far from the data's scale hurts).
    Named(String),
}

/// `[model]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    pub kind: ModelKind,
    pub encoder: EncoderName,
    /// Channel width multiplier of the encoders (1.0 = torchvision; 0.5 halves every layer).
    pub width_mult: f64,
    /// torchvision-layout ImageNet weights (.safetensors) of `encoder` for the depth encoder (needs
    /// width_mult 1.0); also the pose encoder's when `pose_encoder` is the same architecture and
    /// `pose_pretrained` is unset.
    pub pretrained: Option<PathBuf>,
    /// torchvision-layout ImageNet weights of `pose_encoder` (needs pose_width_mult 1.0): the
    /// paper's ResNet-50 depth / ResNet-18 pose pair needs one file per architecture.
    pub pose_pretrained: Option<PathBuf>,
    pub theta_init: ThetaInit,
    /// Baseline only: disparity range of the sigmoid output.
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    pub pose_encoder: EncoderName,
    pub pose_width_mult: f64,
    /// PoseDecoder output scale of the axis-angle (Monodepth2: 0.01).
    pub rotation_scale: f64,
    /// PoseDecoder output scale of the translation (Monodepth2: 0.01; metric training wants ~1).
    pub translation_scale: f64,
}

impl ModelConfig {
    /// The ImageNet weights the pose encoder starts from: `pose_pretrained`, else `pretrained` when
    /// both encoders are the same architecture, else none (the pose encoder starts from scratch).
    pub fn pose_imagenet(&self) -> Option<&PathBuf> {
        self.pose_pretrained.as_ref().or(self.pretrained.as_ref().filter(|_| self.pose_encoder == self.encoder))
    }
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            kind: ModelKind::Groco,
            encoder: EncoderName::Resnet50,
            width_mult: 1.0,
            pretrained: None,
            pose_pretrained: None,
            theta_init: ThetaInit::Value(3.5),
            min_depth_m: 0.1,
            max_depth_m: 100.0,
            pose_encoder: EncoderName::Resnet18,
            pose_width_mult: 1.0,
            rotation_scale: 0.01,
            translation_scale: 0.01,
        }
    }
}

/// Which depth the edge-aware smoothness regularises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SmoothOn {
    /// 1/D_s of the fused full-resolution depth, the one the model outputs (the default).
    Fused,
    /// The network's own scale-s disparity at scale-s resolution (Monodepth2).
    Native,
}

/// The form of the ground constraint L_const.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConstForm {
    /// `α'²·|D̂ − G|` (paper eq. (6)).
    Absolute,
    /// `α'²·|D̂ − G|/G` (groco variant: every distance weighs the same; `groco_nn::losses::loss_const_relative`).
    Relative,
}

/// `[loss]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    pub scales: usize,
    pub ssim_weight: f64,
    pub automask: bool,
    pub smoothness: f64,
    pub smooth_on: SmoothOn,
    pub lambda_const: f64,
    pub lambda_reg: f64,
    /// Compute L_const at every scale (averaged) instead of only at scale 0.
    pub const_per_scale: bool,
    pub const_form: ConstForm,
    /// With `const_form = "relative"`: relative disagreement |D̂ − G|/G that costs nothing (0 = none).
    pub const_tolerance: f64,
    /// groco variant: L_const trains the attention only (D̂ detached in it), so D̂ is not pulled
    /// towards the prior where the attention wrongly covers an object (false = paper).
    pub const_detach_depth: bool,
    /// Clamp the warped depth to this range before back-projection (numerical safety).
    pub warp_min_depth_m: f64,
    pub warp_max_depth_m: f64,
    /// groco addition, 0 = off (paper): weight of the ground-homography pose loss, the photometric
    /// error of the views warped with the *ground prior* as depth on valid ground pixels. It gives the
    /// pose network a metric motion cue that does not depend on the (still wrong) predicted depth.
    pub ground_warp: f64,
    /// Linearly fade the ground-warp weight to `ground_warp_final` over this many steps (0 = constant).
    pub ground_warp_fade_steps: u64,
    pub ground_warp_final: f64,
    /// groco addition: for steps below this, the main photometric loss does not train the pose
    /// network (its poses are detached there), so the pose learns its metric motion from the
    /// ground warp alone while the depth learns structure against that motion (0 = never: paper).
    pub detach_pose_steps: u64,
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig {
            scales: 4,
            ssim_weight: 0.85,
            automask: true,
            smoothness: 1e-3,
            smooth_on: SmoothOn::Fused,
            lambda_const: 0.1,
            lambda_reg: 0.1,
            const_per_scale: true,
            const_form: ConstForm::Absolute,
            const_tolerance: 0.0,
            const_detach_depth: false,
            warp_min_depth_m: 0.1,
            warp_max_depth_m: 100.0,
            ground_warp: 0.0,
            ground_warp_fade_steps: 0,
            ground_warp_final: 0.0,
            detach_pose_steps: 0,
        }
    }
}

impl LossConfig {
    /// Weight of the ground-warp pose loss at `step`.
    pub fn ground_warp_at(&self, step: u64) -> f64 {
        if self.ground_warp_fade_steps == 0 {
            return self.ground_warp;
        }
        let t = (step as f64 / self.ground_warp_fade_steps as f64).min(1.0);
        self.ground_warp + (self.ground_warp_final - self.ground_warp) * t
    }
}

/// `[optim]`: Adam with per-group learning rates and a StepLR schedule.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    pub lr: f64,
    /// Learning rate of θ (None = same as `lr`).
    pub theta_lr: Option<f64>,
    /// Learning rate of the pose network (None = same as `lr`).
    pub pose_lr: Option<f64>,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// StepLR: multiply every rate by `gamma` every `step_epochs` epochs (0 = never).
    pub step_epochs: usize,
    pub gamma: f64,
    /// With a time budget (`--minutes`): multiply every rate by `gamma` once, when this fraction of
    /// the budget has passed (0 = never), so a budgeted run ends at a lower rate whatever its
    /// machine's speed. The step is kept in the checkpoint: `--resume` goes on at the lowered rates.
    pub budget_decay_fraction: f64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            lr: 1e-4,
            theta_lr: None,
            pose_lr: None,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step_epochs: 15,
            gamma: 0.1,
            budget_decay_fraction: 0.0,
        }
    }
}

/// `[train]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub epochs: usize,
    /// Stop after this many optimiser steps (overrides `epochs` when set).
    pub max_steps: Option<u64>,
    pub batch_size: usize,
    pub seed: u64,
    /// Data loading worker threads and prefetched batches.
    pub workers: usize,
    pub prefetch: usize,
    /// libtorch intra-op threads (0 = libtorch's default).
    pub threads: usize,
    pub log_every: u64,
    /// Checkpoint every N steps (0 = only at the end). With N > 0 a fresh run also checkpoints its
    /// initial weights (step 0): the good checkpoint to fall back on if the first steps diverge.
    pub checkpoint_every: u64,
    /// Validate every N steps (0 = only at the end of each epoch).
    pub val_every: u64,
    /// Number of validation lines used (0 = all).
    pub val_max_images: usize,
    /// Write TensorBoard images every N steps (0 = never).
    pub image_every: u64,
    /// Constant used for the "ground prior where valid, constant elsewhere" reference predictor.
    pub trivial_constant_m: f64,
    /// Validation depth cap (KITTI protocol: 80 m).
    pub val_max_depth_m: f64,
    /// Keep convolution weights and network inputs channels-last (NHWC) on the CPU, the layout
    /// oneDNN's convolutions run fastest on: the same network to float rounding. Not applied on
    /// CUDA (untested there).
    pub channels_last: bool,
    /// Compute each scale's photometric loss (SSIM + L1, per-pixel minimum, mean) and its gradient
    /// in one hand-written CPU pass (`groco_nn::photometric_fused`) instead of libtorch's ops, for
    /// speed: the same loss and gradients to float rounding. CPU float32 only; elsewhere the
    /// libtorch ops run regardless.
    pub fused_photometric: bool,
    /// Data parallel: how long the rendezvous and every collective may wait for the other ranks
    /// before every rank stops with an error naming the one that stopped or hangs (seconds).
    pub distributed_timeout_s: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 20,
            max_steps: None,
            batch_size: 12,
            seed: 0,
            workers: 2,
            prefetch: 4,
            threads: 0,
            log_every: 10,
            checkpoint_every: 1000,
            val_every: 0,
            val_max_images: 0,
            image_every: 0,
            trivial_constant_m: 20.0,
            val_max_depth_m: 80.0,
            channels_last: true,
            fused_photometric: true,
            distributed_timeout_s: 1800,
        }
    }
}

/// `[data]`: where the frames are and how they are prepared.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// KITTI-raw-layout root (real KITTI or `groco synth` output); `--data` overrides.
    pub root: Option<PathBuf>,
    /// Directory with train_files.txt / val_files.txt; `--split-dir` overrides. Default: `<root>/splits`.
    pub split_dir: Option<PathBuf>,
    pub train_split: String,
    /// Validation split file name; empty = no validation.
    pub val_split: String,
    /// Use only the first N training lines (0 = all): the overfit config.
    pub max_train_lines: usize,
    /// Sizes, augmentation, ground source, τ (see groco_core::dataset::DatasetOptions).
    pub dataset: DatasetOptions,
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            root: None,
            split_dir: None,
            train_split: "train_files.txt".into(),
            val_split: "val_files.txt".into(),
            max_train_lines: 0,
            dataset: DatasetOptions::default(),
        }
    }
}

/// The whole configuration file.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub model: ModelConfig,
    pub loss: LossConfig,
    pub optim: OptimConfig,
    pub train: TrainConfig,
    pub data: DataConfig,
}

impl Config {
    /// Parses TOML text (`path` only names the file in errors) and checks the values.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: Config =
            toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        Self::parse(&text, path)
    }

    /// Parses TOML text without [`Config::validate`]: for comparing with a run's recorded config.
    pub fn parse_unchecked(text: &str, path: &Path) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# config could not be serialised: {e}\n"))
    }

    /// Range checks of every numeric key (finite, in range, ordered) with messages naming the key
    /// and value; the `[data.dataset]` table is checked by [`DatasetOptions::validate`].
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        self.check().map_err(|message| ConfigError::Invalid { path: path.to_owned(), message })
    }

    fn check(&self) -> Result<(), String> {
        let m = &self.model;
        in_range("model.width_mult", m.width_mult, Above(0.0), AtMost(4.0))?;
        in_range("model.pose_width_mult", m.pose_width_mult, Above(0.0), AtMost(4.0))?;
        if m.pretrained.is_some() && m.width_mult != 1.0 {
            return Err(format!("model.pretrained needs width_mult = 1.0 (torchvision layout), not {}", m.width_mult));
        }
        if m.pose_imagenet().is_some() && m.pose_width_mult != 1.0 {
            return Err(format!(
                "model.{} initialises the pose encoder and needs pose_width_mult = 1.0 (torchvision layout), not {}",
                if m.pose_pretrained.is_some() { "pose_pretrained" } else { "pretrained" },
                m.pose_width_mult
            ));
        }
        match &m.theta_init {
            ThetaInit::Named(n) if n != "median_ground" => {
                return Err(format!("model.theta_init = \"{n}\": expected a number or \"median_ground\""));
            }
            // θ is a log-depth scale: exp(±20) is far outside any scene.
            ThetaInit::Value(v) => in_range("model.theta_init", *v, AtLeast(-20.0), AtMost(20.0))?,
            ThetaInit::Named(_) => {}
        }
        in_range("model.min_depth_m", m.min_depth_m, Above(0.0), Below(f64::INFINITY))?;
        in_range("model.max_depth_m", m.max_depth_m, Above(m.min_depth_m), Below(f64::INFINITY))
            .map_err(|e| format!("{e} (model.min_depth_m = {})", m.min_depth_m))?;
        in_range("model.rotation_scale", m.rotation_scale, Above(0.0), Below(f64::INFINITY))?;
        in_range("model.translation_scale", m.translation_scale, Above(0.0), Below(f64::INFINITY))?;

        let l = &self.loss;
        if !(1..=4).contains(&l.scales) {
            return Err(format!("loss.scales = {} must be 1..=4", l.scales));
        }
        in_range("loss.ssim_weight", l.ssim_weight, AtLeast(0.0), AtMost(1.0))?;
        in_range("loss.const_tolerance", l.const_tolerance, AtLeast(0.0), Below(1.0))?;
        if l.const_tolerance > 0.0 && l.const_form != ConstForm::Relative {
            return Err(format!(
                "loss.const_tolerance = {} needs loss.const_form = \"relative\" (a relative dead zone)",
                l.const_tolerance
            ));
        }
        for (k, v) in [
            ("loss.smoothness", l.smoothness),
            ("loss.lambda_const", l.lambda_const),
            ("loss.lambda_reg", l.lambda_reg),
            ("loss.ground_warp", l.ground_warp),
            ("loss.ground_warp_final", l.ground_warp_final),
        ] {
            in_range(k, v, AtLeast(0.0), Below(f64::INFINITY))?;
        }
        in_range("loss.warp_min_depth_m", l.warp_min_depth_m, Above(0.0), Below(f64::INFINITY))?;
        in_range("loss.warp_max_depth_m", l.warp_max_depth_m, Above(l.warp_min_depth_m), Below(f64::INFINITY))
            .map_err(|e| format!("{e} (loss.warp_min_depth_m = {})", l.warp_min_depth_m))?;

        let o = &self.optim;
        for (k, v) in [("optim.lr", Some(o.lr)), ("optim.theta_lr", o.theta_lr), ("optim.pose_lr", o.pose_lr)] {
            if let Some(v) = v {
                in_range(k, v, Above(0.0), Below(f64::INFINITY))?;
            }
        }
        // torch.optim.Adam's ranges; β₂ = 1 would divide by 1 − β₂ᵗ = 0, and ε = 0 gives 0/0 where
        // a gradient is zero.
        in_range("optim.beta1", o.beta1, AtLeast(0.0), Below(1.0))?;
        in_range("optim.beta2", o.beta2, AtLeast(0.0), Below(1.0))?;
        in_range("optim.eps", o.eps, Above(0.0), AtMost(1.0))?;
        // A StepLR / budget decay factor: it lowers the rates (1 = no decay).
        in_range("optim.gamma", o.gamma, Above(0.0), AtMost(1.0))?;
        in_range("optim.budget_decay_fraction", o.budget_decay_fraction, AtLeast(0.0), Below(1.0))?;

        let t = &self.train;
        if t.batch_size == 0 {
            return Err("train.batch_size = 0 must be >= 1".into());
        }
        if t.epochs == 0 && t.max_steps.is_none() {
            return Err("train.epochs = 0 and no train.max_steps: nothing to train".into());
        }
        if t.max_steps == Some(0) {
            return Err("train.max_steps = 0 must be >= 1 (nothing to train)".into());
        }
        for (k, v, max) in [("train.threads", t.threads, 1024), ("train.workers", t.workers, 1024)] {
            if v > max {
                return Err(format!("{k} = {v} must be at most {max}"));
            }
        }
        if t.distributed_timeout_s == 0 {
            return Err("train.distributed_timeout_s = 0 must be >= 1".into());
        }
        in_range("train.trivial_constant_m", t.trivial_constant_m, Above(0.0), Below(f64::INFINITY))?;
        // Above the validation's minimum depth (1 mm, the KITTI protocol's 0.001 m).
        in_range("train.val_max_depth_m", t.val_max_depth_m, Above(1e-3), Below(f64::INFINITY))?;

        let data = &self.data;
        if data.train_split.trim().is_empty() {
            return Err("data.train_split is empty: name the training split file".into());
        }
        let d = &data.dataset;
        if !d.height.is_multiple_of(32) || !d.width.is_multiple_of(32) || d.height == 0 || d.width == 0 {
            return Err(format!(
                "data.dataset height x width = {}x{} must be non-zero multiples of 32",
                d.height, d.width
            ));
        }
        // At 1/32 a side of 1 pixel cannot be reflection-padded by the decoder's 3x3 convolutions.
        if d.height < 64 || d.width < 64 || d.height > MAX_INPUT_SIDE_PX || d.width > MAX_INPUT_SIDE_PX {
            return Err(format!(
                "data.dataset height x width = {}x{}: each side must be in [64, {MAX_INPUT_SIDE_PX}] pixels",
                d.height, d.width
            ));
        }
        if !d.frame_offsets.contains(&0) || d.frame_offsets.len() < 2 {
            return Err(format!(
                "data.dataset.frame_offsets = {:?} must hold the target frame 0 and at least one neighbour",
                d.frame_offsets
            ));
        }
        d.validate().map_err(|e| format!("data.dataset: {e}"))
    }
}

/// The keys `--resume` may change: run control only (the step budget, threads, data-loading
/// workers, logging / validation / image / checkpoint cadence, the image cache). Every other key
/// decides what is trained (model, loss, optimiser, data) and must match the run's config.
pub const RESUME_MAY_CHANGE: &[&str] = &[
    "train.epochs",
    "train.max_steps",
    "train.threads",
    "train.workers",
    "train.prefetch",
    "train.log_every",
    "train.checkpoint_every",
    "train.val_every",
    "train.val_max_images",
    "train.image_every",
    "train.distributed_timeout_s",
    "data.dataset.cache_images",
    "data.dataset.cache_max_mib",
];

/// One key whose value differs between two configs (values as TOML text; "(unset)" = absent).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigChange {
    pub key: String,
    pub old: String,
    pub new: String,
}

impl ConfigChange {
    /// Whether `--resume` may make this change ([`RESUME_MAY_CHANGE`]).
    pub fn allowed_on_resume(&self) -> bool {
        RESUME_MAY_CHANGE.contains(&self.key.as_str())
    }
}

impl std::fmt::Display for ConfigChange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {} -> {}", self.key, self.old, self.new)
    }
}

impl Config {
    /// Every leaf key (dotted as in the TOML, e.g. `optim.lr`) whose value differs from `old`'s,
    /// in key order.
    pub fn changes_from(&self, old: &Config) -> Vec<ConfigChange> {
        let (a, b) = (leaves(old), leaves(self));
        let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
        let unset = || "(unset)".to_string();
        keys.into_iter()
            .filter(|k| a.get(*k) != b.get(*k))
            .map(|k| ConfigChange {
                key: k.clone(),
                old: a.get(k).cloned().unwrap_or_else(unset),
                new: b.get(k).cloned().unwrap_or_else(unset),
            })
            .collect()
    }
}

/// The config as dotted key → TOML value text (tables flattened; arrays kept whole).
fn leaves(cfg: &Config) -> std::collections::BTreeMap<String, String> {
    fn walk(prefix: &str, v: &toml::Value, out: &mut std::collections::BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    walk(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_owned(), other.to_string());
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    if let Ok(v) = toml::Value::try_from(cfg) {
        walk("", &v, &mut out);
    }
    out
}

/// The largest network input side accepted (8× KITTI's 640 px width: beyond any trained model).
pub const MAX_INPUT_SIDE_PX: usize = 5120;

/// A lower bound of [`in_range`]: strictly above or at least.
#[derive(Clone, Copy)]
enum Lower {
    Above(f64),
    AtLeast(f64),
}

/// An upper bound of [`in_range`]: strictly below or at most.
#[derive(Clone, Copy)]
enum Upper {
    Below(f64),
    AtMost(f64),
}

use Lower::{Above, AtLeast};
use Upper::{AtMost, Below};

/// Checks that `value` is finite and within the bounds; the error names `key`, the value and the range.
fn in_range(key: &str, value: f64, lo: Lower, hi: Upper) -> Result<(), String> {
    let lo_ok = match lo {
        Above(b) => value > b,
        AtLeast(b) => value >= b,
    };
    let hi_ok = match hi {
        Below(b) => value < b,
        AtMost(b) => value <= b,
    };
    if value.is_finite() && lo_ok && hi_ok {
        return Ok(());
    }
    let (open, lo_v) = match lo {
        Above(b) => ("(", b),
        AtLeast(b) => ("[", b),
    };
    let (close, hi_v) = match hi {
        Below(b) => (")", b),
        AtMost(b) => ("]", b),
    };
    let hi_text = if hi_v.is_infinite() { "inf".to_string() } else { hi_v.to_string() };
    Err(format!("{key} = {value} must be a finite number in {open}{lo_v}, {hi_text}{close}"))
}
