//! `groco train`: self-supervised training from a TOML config (see configs/).

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use groco_train::{train, Config, TrainOptions};

/// The configuration and data of a training run (shared by `groco train` and `groco bench train`).
#[derive(Args)]
pub struct TrainSource {
    /// Training configuration (configs/kitti.toml, configs/synth.toml, configs/overfit.toml, ...).
    #[arg(long)]
    pub config: PathBuf,
    /// KITTI-raw-layout data root (overrides the config's data.root).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Directory with the split files (default: data.split_dir, else <data>/splits).
    #[arg(long)]
    pub split_dir: Option<PathBuf>,
    /// libtorch threads (overrides train.threads).
    #[arg(long)]
    pub threads: Option<usize>,
    /// cpu or cuda (cuda:N for a given GPU).
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

impl TrainSource {
    /// Reads the config, applies `--threads`, resolves the data root and split directory
    /// ([`resolve_data`]) and the device.
    pub fn load(&self) -> anyhow::Result<(Config, PathBuf, PathBuf, tch::Device)> {
        let mut config = Config::read(&self.config)?;
        if let Some(t) = self.threads {
            config.train.threads = t;
        }
        let (data_root, split_dir) = resolve_data(&mut config, self.data.as_ref(), self.split_dir.as_ref())?;
        let device = parse_device(&self.device)?;
        Ok((config, data_root, split_dir, device))
    }
}

#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub source: TrainSource,
    /// Run directory for checkpoints and logs.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Stop after N optimiser steps (overrides train.max_steps).
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Stop (with a checkpoint) after this many minutes of wall-clock time.
    #[arg(long)]
    pub minutes: Option<f64>,
    /// No progress bar; one log line per train.log_every steps.
    #[arg(long)]
    pub no_progress: bool,
}

/// Parses `cpu`, `cuda`, `cuda:N`, with a clear error when CUDA is not usable.
pub fn parse_device(s: &str) -> anyhow::Result<tch::Device> {
    match s {
        "cpu" => Ok(tch::Device::Cpu),
        _ if s == "cuda" || s.starts_with("cuda:") => {
            let index: usize =
                if s == "cuda" { 0 } else { s[5..].parse().with_context(|| format!("bad device '{s}'"))? };
            // Before anything asks libtorch about CUDA: it caches its first answer.
            groco_nn::cuda::load_cuda_backend().with_context(|| format!("--device {s}"))?;
            if !tch::Cuda::is_available() {
                bail!(
                    "--device {s}: libtorch's CUDA backend is loaded but sees no CUDA device (no NVIDIA GPU \
                     or driver on this machine; README, \"GPU\")"
                );
            }
            let n = tch::Cuda::device_count();
            if index as i64 >= n {
                bail!("--device {s}: this machine has {n} CUDA device(s), cuda:0 to cuda:{}", n - 1);
            }
            Ok(tch::Device::Cuda(index))
        }
        _ => bail!("unknown device '{s}' (expected cpu, cuda or cuda:N)"),
    }
}

/// The data root and split directory: `--data` / `--split-dir`, else the config's, else `<data>/splits`
/// (written back into the config so the run's config.toml records them).
pub fn resolve_data(
    config: &mut Config,
    data: Option<&PathBuf>,
    split_dir: Option<&PathBuf>,
) -> anyhow::Result<(PathBuf, PathBuf)> {
    let data_root = data
        .cloned()
        .or_else(|| config.data.root.clone())
        .context("no data root: pass --data ROOT or set data.root in the config")?;
    if !data_root.is_dir() {
        bail!("data root {} is not a directory", data_root.display());
    }
    let split_dir =
        split_dir.cloned().or_else(|| config.data.split_dir.clone()).unwrap_or_else(|| data_root.join("splits"));
    config.data.root = Some(data_root.clone());
    config.data.split_dir = Some(split_dir.clone());
    Ok((data_root, split_dir))
}

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let (mut config, data_root, split_dir, device) = a.source.load()?;
    if let Some(n) = a.max_steps {
        config.train.max_steps = Some(n);
    }
    let opts = TrainOptions {
        config,
        data_root,
        split_dir,
        out_dir: a.out.clone(),
        resume: a.resume,
        device,
        progress: !a.no_progress,
        time_budget_s: a.minutes.map(|m| m * 60.0),
    };
    let s = train(&opts)?;
    println!(
        "{} after {} steps ({:.1} min): {}",
        if s.interrupted { "interrupted" } else { "done" },
        s.steps,
        s.seconds / 60.0,
        s.run_dir.display()
    );
    if let Some(t) = &s.timing {
        println!(
            "speed: {:.2} examples/s, median step {:.0} ms (of which waiting for data {:.1} ms)",
            t.examples_per_s, t.median_step_ms, t.median_data_wait_ms
        );
    }
    if let Some(v) = &s.val {
        println!("{}", v.summary_line());
    }
    Ok(())
}
