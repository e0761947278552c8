//! `groco train`: self-supervised training from a TOML config (see configs/).

use std::cell::OnceCell;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Arc, OnceLock};

use anyhow::{bail, Context};
use clap::Args;
use groco_train::{train_from, Config, StepReport, TrainObserver, TrainOptions};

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
#[command(after_help = "Signals: SIGINT (Ctrl-C), SIGTERM and SIGUSR1 finish the current step, write a checkpoint \
and exit with 128 + the signal's number (130, 143, 138); --resume then continues bit for bit. A second signal \
exits at once (128 + its number) without a final checkpoint. A run directory is locked (RUN/.lock) while a \
trainer uses it; --resume may change only the run-control keys (budget, threads, workers, log / validation / \
image / checkpoint cadence, image cache).")]
pub struct TrainArgs {
    #[command(flatten)]
    pub source: TrainSource,
    /// Run directory for checkpoints and logs.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Start a new run from a checkpoint's weights (a run directory or weights file, e.g. one of
    /// `groco import-weights`): depth network, and pose network when trained; fresh optimiser,
    /// step 0, τ and camera from --config / --data. Its architecture must be the config's.
    #[arg(long, value_name = "WEIGHTS", conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Stop after N optimiser steps (overrides train.max_steps).
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Stop (with a checkpoint) after this many minutes of wall-clock time (finite, > 0).
    #[arg(long, value_parser = crate::common::positive_f64)]
    pub minutes: Option<f64>,
    /// No progress bar; one log line per train.log_every steps.
    #[arg(long)]
    pub no_progress: bool,
    /// Train data-parallel on this machine: start N ranks of groco (Gloo on the CPU), each with
    /// the configured batch (see docs/distributed.md).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=1024))]
    pub nproc_per_node: Option<u16>,
    /// With --nproc-per-node: the port of rank 0's store on 127.0.0.1 (default: a free one).
    #[arg(long, value_name = "PORT", requires = "nproc_per_node", value_parser = clap::value_parser!(u16).range(1..))]
    pub master_port: Option<u16>,
    /// Be one rank of a data-parallel run: read RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and
    /// MASTER_PORT (torchrun's), or SLURM's SLURM_PROCID / SLURM_NTASKS / SLURM_LOCALID; a missing
    /// variable is an error. Without it, a WORLD_SIZE above 1 in the environment has the same effect.
    #[arg(long, conflicts_with = "nproc_per_node")]
    pub distributed: bool,
    /// Compute N ranks' shards one after another in this one process and average their gradients:
    /// the single-process reference of the data-parallel tests (docs/distributed.md).
    #[arg(long, value_name = "N", hide = true, default_value_t = 1, conflicts_with_all = ["nproc_per_node", "distributed"])]
    pub emulate_ranks: usize,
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
    if let Some(n) = a.nproc_per_node.filter(|&n| n > 1) {
        let args: Vec<std::ffi::OsString> = std::env::args_os().skip(1).collect();
        return crate::launch::run(n as usize, a.master_port, &args);
    }
    let launch = groco_train::distributed::LaunchEnv::from_process(a.distributed)?;
    if a.distributed && launch.is_none() {
        log::info!("--distributed: WORLD_SIZE is 1, training as the only process");
    }
    let rank = launch.as_ref().map_or(0, |l| l.rank);
    if rank > 0 {
        // Rank 0 reports; the others speak only to warn or fail.
        log::set_max_level(log::LevelFilter::Warn);
    }
    let (mut config, data_root, split_dir, mut device) = a.source.load()?;
    if let (Some(l), tch::Device::Cuda(_)) = (&launch, device) {
        device = tch::Device::Cuda(l.local_rank);
    }
    if let Some(n) = a.max_steps {
        config.train.max_steps = Some(n);
    }
    // --threads / --max-steps went into the config: the same range checks apply to them.
    config.validate(&a.source.config).context("after --threads / --max-steps")?;
    let opts = TrainOptions {
        config,
        data_root,
        split_dir,
        out_dir: a.out.clone(),
        resume: a.resume,
        device,
        observer: (rank == 0).then(|| Box::new(TrainProgress::new(!a.no_progress)) as Box<dyn TrainObserver>),
        time_budget_s: a.minutes.map(|m| m * 60.0),
        stop: Some(interrupt_flag()),
        launch,
        emulate_world_size: a.emulate_ranks,
    };
    let s = train_from(&opts, a.init.as_deref())?;
    let signal = s.interrupted.then(stop_signal).flatten();
    if rank > 0 {
        if s.interrupted {
            std::process::exit(interrupted_exit_status(signal.unwrap_or(libc::SIGINT)));
        }
        return Ok(());
    }
    println!(
        "{} after {} steps ({:.1} min): {}",
        match signal {
            Some(sig) => format!("interrupted ({})", signal_name(sig)),
            None if s.interrupted => "interrupted".to_string(),
            None => "done".to_string(),
        },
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
    if s.interrupted {
        // The checkpoint is written: exit with the status that says "stopped by this signal", so a
        // scheduler or script can tell an interrupted run (resume it) from a finished one.
        let code = interrupted_exit_status(signal.unwrap_or(libc::SIGINT));
        println!("resume with --resume (exit status {code})");
        let _ = std::io::Write::flush(&mut std::io::stdout());
        log::logger().flush();
        std::process::exit(code);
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

/// The signals that stop a training run cleanly: Ctrl-C, a scheduler's pre-emption (SLURM,
/// Kubernetes) and SLURM's `--signal` warning ahead of the time limit.
pub const STOP_SIGNALS: [libc::c_int; 3] = [libc::SIGINT, libc::SIGTERM, libc::SIGUSR1];

/// The first stop signal of the current run (0 = none yet), for the exit status.
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

/// The exit status of a run stopped by `signal`: the shell's 128 + its number (SIGINT 130,
/// SIGTERM 143, SIGUSR1 138), so a scheduler or script sees the run was interrupted.
pub fn interrupted_exit_status(signal: libc::c_int) -> i32 {
    128 + signal
}

/// The stop signal received since the last [`interrupt_flag`] call, if any.
pub fn stop_signal() -> Option<libc::c_int> {
    Some(STOP_SIGNAL.load(Ordering::SeqCst)).filter(|&s| s != 0)
}

/// The stop flag for a training run, set by SIGINT (Ctrl-C), SIGTERM or SIGUSR1: the trainer
/// finishes its step, writes a checkpoint and returns; a second signal exits at once (`_exit`, status
/// 128 + its number) without running libtorch's exit-time destructors from a signal context.
/// Installs the handlers on the first call; every call clears the flag for the new run.
pub fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    let flag = FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in STOP_SIGNALS {
            let seen = Arc::clone(&flag);
            // SAFETY: the handler only does async-signal-safe things: atomics, write(2), _exit(2).
            let r = unsafe { signal_hook::low_level::register(sig, move || on_stop_signal(sig, &seen)) };
            if let Err(e) = r {
                log::warn!("cannot handle {}: {e}; it will stop training without a checkpoint", signal_name(sig));
            }
        }
        flag
    });
    flag.store(false, Ordering::SeqCst);
    STOP_SIGNAL.store(0, Ordering::SeqCst);
    Arc::clone(flag)
}

/// The name of a stop signal, for messages.
pub fn signal_name(sig: libc::c_int) -> &'static str {
    match sig {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGUSR1 => "SIGUSR1",
        _ => "signal",
    }
}

/// Runs inside the signal handler: the first signal sets the flag (and says so), the next exits.
fn on_stop_signal(sig: libc::c_int, seen: &AtomicBool) {
    if seen.swap(true, Ordering::SeqCst) {
        write_stderr(b"\nsecond stop signal: exiting without a final checkpoint\n");
        signal_hook::low_level::exit(interrupted_exit_status(sig));
    }
    let _ = STOP_SIGNAL.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
    write_stderr(match sig {
        libc::SIGINT => b"\nCtrl-C (SIGINT): finishing the current step and writing a checkpoint ...\n".as_slice(),
        libc::SIGTERM => b"\nSIGTERM: finishing the current step and writing a checkpoint ...\n",
        libc::SIGUSR1 => b"\nSIGUSR1: finishing the current step and writing a checkpoint ...\n",
        _ => b"\nstop signal: finishing the current step and writing a checkpoint ...\n",
    });
}

/// `write(2)` to stderr: unlike `eprintln!` (which takes a lock), safe inside a signal handler.
fn write_stderr(msg: &[u8]) {
    // SAFETY: write(2) on a valid buffer; the result is ignored (nothing else can be done there).
    unsafe {
        let _ = libc::write(libc::STDERR_FILENO, msg.as_ptr().cast(), msg.len());
    }
}
