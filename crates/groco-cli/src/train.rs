//! `groco train`: self-supervised training from a TOML config (see configs/).

use std::cell::OnceCell;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use anyhow::{bail, Context};
use clap::Args;
use groco_train::{train, Config, StepReport, TrainObserver, TrainOptions};

use crate::device::DeviceArg;
use indicatif::{ProgressBar, ProgressStyle};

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
    #[command(flatten)]
    pub device: DeviceArg,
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
        let device = self.device.resolve()?;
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
        observer: Some(Box::new(TrainProgress::new(!a.no_progress))),
        time_budget_s: a.minutes.map(|m| m * 60.0),
        stop: Some(interrupt_flag()),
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

/// Training progress on the terminal: a progress bar on stderr, with the trainer's messages printed
/// above it, or (without the bar) one line per logged step.
pub struct TrainProgress {
    show_bar: bool,
    bar: OnceCell<ProgressBar>,
}

impl TrainProgress {
    pub fn new(show_bar: bool) -> Self {
        TrainProgress { show_bar, bar: OnceCell::new() }
    }
}

impl TrainObserver for TrainProgress {
    fn started(&self, step: u64, total_steps: u64) {
        if !self.show_bar {
            return;
        }
        let pb = ProgressBar::new(total_steps);
        pb.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps ETA {eta} {msg}")
                .expect("template")
                .progress_chars("=> "),
        );
        pb.set_position(step);
        crate::logger::show_above(Some(pb.clone()));
        let _ = self.bar.set(pb);
    }

    fn step(&self, r: &StepReport<'_>) {
        let t = r.terms;
        if let Some(pb) = self.bar.get() {
            pb.set_position(r.step);
            pb.set_message(format!(
                "loss {:.4} photo {:.4} |t| {:.2} m θ {:.3} α {:.3}",
                t.total, t.photometric, t.pose_translation_m, t.theta, t.mean_attention
            ));
        } else if let (false, Some(mean)) = (self.show_bar, r.logged_mean_loss) {
            eprintln!(
                "step {}/{} epoch {} loss {:.4} (mean {:.4}) photo {:.4} |t| {:.3} m θ {:.3} α' {:.3}",
                r.step,
                r.total_steps,
                r.epoch,
                t.total,
                mean,
                t.photometric,
                t.pose_translation_m,
                t.theta,
                t.mean_attention
            );
        }
    }

    fn finished(&self) {
        if let Some(pb) = self.bar.get() {
            pb.finish_and_clear();
            crate::logger::show_above(None);
        }
    }
}

impl Drop for TrainProgress {
    /// Training failed (or finished): messages are no longer printed above this bar.
    fn drop(&mut self) {
        if self.bar.get().is_some() {
            crate::logger::show_above(None);
        }
    }
}

/// The stop flag for a training run, set by Ctrl-C: the trainer finishes its step, writes a
/// checkpoint and returns; a second Ctrl-C exits at once. Installs the handler on the first call;
/// every call clears the flag for the new run.
pub fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    let flag = FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let seen = Arc::clone(&flag);
        let _ = ctrlc::set_handler(move || {
            if seen.swap(true, Ordering::SeqCst) {
                eprintln!("\nsecond Ctrl-C: exiting without a final checkpoint");
                std::process::exit(130);
            }
            eprintln!("\nCtrl-C: finishing the current step and writing a checkpoint ...");
        });
        flag
    });
    flag.store(false, Ordering::SeqCst);
    Arc::clone(flag)
}
