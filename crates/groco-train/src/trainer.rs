//! The training loop: data → model step → Adam, with logs, validation and checkpoints.
//!
//! Determinism: the data order and augmentation of every sample derive from (seed, epoch, index),
//! libtorch's generator is re-seeded from (seed, step) before every step, and the optimiser state is
//! checkpointed, so a run resumed with `--resume` continues exactly where it stopped.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use groco_core::dataset::{epoch_order, sample_seed, DatasetOptions, GtSource, KittiDataset, Loader};
use groco_core::kitti::{read_split, SplitLine};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use tch::Device;

use crate::adam::Adam;
use crate::checkpoint::{load_checkpoint, save_checkpoint, CheckpointError, TrainState};
use crate::config::{Config, ThetaInit};
use crate::logs::RunLogger;
use crate::model::{LossTerms, Model, ModelBatch, ModelError, POSE_GROUP};
use crate::validate::{validate, ValOptions, ValReport, ValidateError};
use groco_nn::depth_net::THETA_GROUP;

/// Why training stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{0}")]
    Setup(String),
    #[error(transparent)]
    Data(#[from] groco_core::dataset::DatasetError),
    #[error(transparent)]
    Kitti(#[from] groco_core::kitti::KittiError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Validate(#[from] ValidateError),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(
        "loss term '{term}' is {value} at step {step} (epoch {epoch}); terms: {terms}. \
         The last checkpoint before it is intact. Usual causes: a learning rate too high for this \
         batch size, a ground prior with inf/NaN (check the camera description), or corrupt images."
    )]
    NonFinite { term: &'static str, value: f64, step: u64, epoch: u64, terms: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io { path: path.to_owned(), source }
}

/// What to train, on what, into where.
pub struct TrainOptions {
    pub config: Config,
    pub data_root: PathBuf,
    pub split_dir: PathBuf,
    pub out_dir: PathBuf,
    pub resume: bool,
    pub device: Device,
    /// Show a progress bar (else one log line per `log_every`).
    pub progress: bool,
    /// Stop after this wall-clock budget (seconds), checkpointing first.
    pub time_budget_s: Option<f64>,
}

/// The outcome of [`train`].
#[derive(Clone, Debug, Serialize)]
pub struct TrainSummary {
    pub steps: u64,
    pub epochs_done: u64,
    pub interrupted: bool,
    pub seconds: f64,
    pub last_terms: Option<LossTerms>,
    pub val: Option<ValReport>,
    pub run_dir: PathBuf,
    /// Speed of this process's steps (data wait + forward + backward + Adam), the first
    /// [`TIMING_WARMUP_STEPS`] excluded; `None` when it ran no more steps than that.
    pub timing: Option<StepTiming>,
}

/// Steps of a process excluded from [`StepTiming`] (allocator and oneDNN warm-up).
pub const TIMING_WARMUP_STEPS: usize = 5;

/// End-to-end training speed: each step timed from asking the loader for its batch to the end of
/// the optimiser update (logging, validation and checkpoints excluded).
#[derive(Clone, Debug, Serialize)]
pub struct StepTiming {
    pub steps: usize,
    pub batch_size: usize,
    pub median_step_ms: f64,
    pub mean_step_ms: f64,
    /// Median time spent waiting for the loader (0 when prefetching keeps up).
    pub median_data_wait_ms: f64,
    /// `steps · batch_size / Σ step time`.
    pub examples_per_s: f64,
}

impl StepTiming {
    /// From per-step `(step_ms, wait_ms)`, skipping the first [`TIMING_WARMUP_STEPS`].
    pub fn from_steps(times: &[(f64, f64)], batch_size: usize) -> Option<Self> {
        let t = times.get(TIMING_WARMUP_STEPS..).filter(|t| !t.is_empty())?;
        let median = |mut v: Vec<f64>| groco_core::metrics::median_in_place(&mut v).unwrap_or(f64::NAN);
        let total: f64 = t.iter().map(|x| x.0).sum();
        Some(StepTiming {
            steps: t.len(),
            batch_size,
            median_step_ms: median(t.iter().map(|x| x.0).collect()),
            mean_step_ms: total / t.len() as f64,
            median_data_wait_ms: median(t.iter().map(|x| x.1).collect()),
            examples_per_s: (t.len() * batch_size) as f64 / (total / 1e3),
        })
    }
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C handler once: the loop finishes its step, checkpoints and returns.
pub fn install_interrupt_handler() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = ctrlc::set_handler(|| {
            if INTERRUPTED.swap(true, Ordering::SeqCst) {
                eprintln!("\nsecond Ctrl-C: exiting without a final checkpoint");
                std::process::exit(130);
            }
            eprintln!("\nCtrl-C: finishing the current step and writing a checkpoint ...");
        });
    });
}

/// Reads a split file of `split_dir`, with a clear error when absent.
pub fn read_split_file(split_dir: &Path, name: &str) -> Result<Vec<SplitLine>, TrainError> {
    let p = split_dir.join(name);
    if !p.is_file() {
        return Err(TrainError::Setup(format!("split file {} not found", p.display())));
    }
    Ok(read_split(&p)?)
}

/// GT source for validation: dense benchmark PNGs when the first line has one, else projected LiDAR,
/// else none.
pub fn detect_gt(root: &Path, lines: &[SplitLine]) -> GtSource {
    let Some(first) = lines.first() else { return GtSource::None };
    if groco_core::kitti::depth_gt_path(root, first).is_file() {
        GtSource::Dense
    } else if groco_core::kitti::velodyne_path(root, &first.drive, first.frame).is_file() {
        GtSource::Velodyne
    } else {
        GtSource::None
    }
}

/// Validation dataset options derived from the training ones (no augmentation, with GT).
pub fn val_options(train: &DatasetOptions, gt: GtSource) -> DatasetOptions {
    let mut o = train.clone();
    o.train = false;
    o.gt = gt;
    o
}

/// A message above the progress bar, or on stderr when the bar is hidden.
fn say(pb: &ProgressBar, msg: String) {
    if pb.is_hidden() {
        eprintln!("{msg}");
    } else {
        pb.println(msg);
    }
}

fn seed_for_step(seed: u64, step: u64) -> i64 {
    (seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ step.wrapping_mul(0xBF58_476D_1CE4_E5B9)) as i64 & 0x7fff_ffff_ffff
}

/// Trains according to `opts`; returns when done, interrupted (Ctrl-C / time budget) or on error.
pub fn train(opts: &TrainOptions) -> Result<TrainSummary, TrainError> {
    let cfg = &opts.config;
    let t_start = Instant::now();
    install_interrupt_handler();
    INTERRUPTED.store(false, Ordering::SeqCst);
    if cfg.train.threads > 0 {
        tch::set_num_threads(cfg.train.threads as i32);
    }

    // Run directory.
    let run = &opts.out_dir;
    if opts.resume {
        if !run.join("latest.json").is_file() {
            return Err(TrainError::Setup(format!("--resume: {} has no checkpoint (latest.json)", run.display())));
        }
    } else if run.exists() && std::fs::read_dir(run).map_err(io(run))?.next().is_some() {
        return Err(TrainError::Setup(format!(
            "output directory {} exists and is not empty; choose another --out, or --resume it",
            run.display()
        )));
    }
    std::fs::create_dir_all(run).map_err(io(run))?;
    let cfg_path = run.join("config.toml");
    groco_core::io::write_atomic(&cfg_path, cfg.to_toml().as_bytes()).map_err(io(&cfg_path))?;

    // Data.
    let mut train_lines = read_split_file(&opts.split_dir, &cfg.data.train_split)?;
    if cfg.data.max_train_lines > 0 {
        train_lines.truncate(cfg.data.max_train_lines);
    }
    let mut dopts = cfg.data.dataset.clone();
    dopts.train = true;
    dopts.gt = GtSource::None;
    let train_ds = Arc::new(KittiDataset::open(&opts.data_root, train_lines, dopts.clone())?);
    if train_ds.len() < cfg.train.batch_size {
        return Err(TrainError::Setup(format!(
            "{} training lines, fewer than one batch of {}",
            train_ds.len(),
            cfg.train.batch_size
        )));
    }
    let val_lines = if cfg.data.val_split.is_empty() {
        Ok(Vec::new())
    } else {
        read_split_file(&opts.split_dir, &cfg.data.val_split)
    };
    let val_ds = match val_lines {
        Ok(lines) if !lines.is_empty() => {
            let gt = detect_gt(&opts.data_root, &lines);
            if matches!(gt, GtSource::None) {
                None
            } else {
                Some(Arc::new(KittiDataset::open(&opts.data_root, lines, val_options(&dopts, gt))?))
            }
        }
        _ => None,
    };
    let batches_per_epoch = (train_ds.len() / cfg.train.batch_size) as u64;
    let total_steps = cfg.train.max_steps.unwrap_or(batches_per_epoch * cfg.train.epochs as u64);

    // Model and optimiser.
    tch::manual_seed(seed_for_step(cfg.train.seed, u64::MAX));
    let mut model = Model::new(&cfg.model, &cfg.loss, dopts.max_ground_depth_m, opts.device)?;
    if let Some(p) = &cfg.model.pretrained {
        model.load_imagenet(p)?;
    }
    if cfg.train.channels_last && opts.device == tch::Device::Cpu {
        model.use_channels_last();
    }
    model.fused_photometric = cfg.train.fused_photometric;
    let mut adam = Adam::new(&[(&model.vs, "", 0)], cfg.optim.beta1, cfg.optim.beta2, cfg.optim.eps);
    let mut state = TrainState::default();
    let mut logger = RunLogger::open(run, opts.resume).map_err(io(run))?;
    if opts.resume {
        state = load_checkpoint(run, &model, &mut adam)?;
        if state.step < total_steps {
            // A finished run resumed with more steps (a larger max_steps / epochs) goes on.
            state.finished = false;
        } else {
            eprintln!("run {} already reached step {} of {total_steps}", run.display(), state.step);
        }
    } else if matches!(&cfg.model.theta_init, ThetaInit::Named(_)) {
        let order = epoch_order(train_ds.len(), cfg.train.seed, 0, true);
        let idx: Vec<usize> = order[..cfg.train.batch_size].to_vec();
        let loader = Loader::new(Arc::clone(&train_ds), idx, cfg.train.batch_size, false, 0, 1, |_| 0)?;
        if let Some(b) = loader.into_iter().next() {
            let mb = ModelBatch::from_batch(&b?, &dopts.frame_offsets, opts.device)?;
            state.theta = model.init_theta_from_ground(&mb);
        }
    }

    let set_lrs = |adam: &mut Adam, epoch: u64, state: &TrainState| {
        let o = &cfg.optim;
        let mut decay = if o.step_epochs > 0 { o.gamma.powi((epoch / o.step_epochs as u64) as i32) } else { 1.0 };
        if state.budget_decay_step.is_some() {
            decay *= o.gamma;
        }
        adam.set_lr(0, o.lr * decay);
        adam.set_lr(THETA_GROUP, o.theta_lr.unwrap_or(o.lr) * decay);
        adam.set_lr(POSE_GROUP, o.pose_lr.unwrap_or(o.lr) * decay);
    };

    let pb = if opts.progress {
        let pb = ProgressBar::new(total_steps);
        pb.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps ETA {eta} {msg}")
                .expect("template")
                .progress_chars("=> "),
        );
        pb.set_position(state.step);
        pb
    } else {
        ProgressBar::hidden()
    };

    let val_opts = ValOptions {
        max_depth_m: cfg.train.val_max_depth_m,
        trivial_constant_m: cfg.train.trivial_constant_m,
        batch_size: cfg.train.batch_size.min(8),
        max_images: cfg.train.val_max_images,
        ..ValOptions::default()
    };
    // Validates on the val split (when there is one), logs and prints it, and keeps it as the last.
    let run_val = |model: &Model,
                   logger: &mut RunLogger,
                   last_val: &mut Option<ValReport>,
                   step: u64,
                   epoch: u64|
     -> Result<(), TrainError> {
        let Some(ds) = &val_ds else { return Ok(()) };
        let r = validate(model, ds, &val_opts, |_, _, _| {})?;
        logger.val(step, epoch, &r);
        say(&pb, format!("step {step}: {}", r.summary_line()));
        *last_val = Some(r);
        Ok(())
    };

    let mut last_terms = None;
    let mut last_val = None;
    let mut interrupted = false;
    let mut window_sum = 0.0;
    let mut window_n = 0u32;
    let mut step_times: Vec<(f64, f64)> = Vec::new();
    'epochs: while state.step < total_steps && !state.finished {
        let epoch = state.epoch;
        set_lrs(&mut adam, epoch, &state);
        let order = epoch_order(train_ds.len(), cfg.train.seed, epoch, true);
        let skip = (state.batch_in_epoch as usize * cfg.train.batch_size).min(order.len());
        let seed = cfg.train.seed;
        let loader = Loader::new(
            Arc::clone(&train_ds),
            order[skip..].to_vec(),
            cfg.train.batch_size,
            true,
            cfg.train.workers,
            cfg.train.prefetch,
            move |i| sample_seed(seed, epoch, i),
        )?;
        let mut batches = loader.into_iter();
        loop {
            let t_ask = Instant::now();
            let Some(batch) = batches.next() else { break };
            let wait_ms = t_ask.elapsed().as_secs_f64() * 1e3;
            let batch = batch?;
            let mb = ModelBatch::from_batch(&batch, &dopts.frame_offsets, opts.device)?;
            tch::manual_seed(seed_for_step(cfg.train.seed, state.step));
            adam.zero_grad();
            let (loss, terms, outputs) = model.step_loss(&mb, state.step, true)?;
            if let Some((term, value)) = terms.first_non_finite() {
                return Err(TrainError::NonFinite {
                    term,
                    value,
                    step: state.step,
                    epoch,
                    terms: serde_json::to_string(&terms).unwrap_or_default(),
                });
            }
            loss.backward();
            adam.step();
            step_times.push((t_ask.elapsed().as_secs_f64() * 1e3, wait_ms));
            state.step += 1;
            state.batch_in_epoch += 1;
            window_sum += terms.total;
            window_n += 1;
            pb.set_position(state.step);
            pb.set_message(format!(
                "loss {:.4} photo {:.4} |t| {:.2} m θ {:.3} α {:.3}",
                terms.total, terms.photometric, terms.pose_translation_m, terms.theta, terms.mean_attention
            ));
            if state.step % cfg.train.log_every.max(1) == 0 || state.step == 1 {
                logger.step(state.step, epoch, adam.lr(0), &terms, t_start.elapsed().as_secs_f64());
                if !opts.progress {
                    eprintln!(
                        "step {}/{} epoch {} loss {:.4} (mean {:.4}) photo {:.4} |t| {:.3} m θ {:.3} α' {:.3}",
                        state.step,
                        total_steps,
                        epoch,
                        terms.total,
                        window_sum / window_n as f64,
                        terms.photometric,
                        terms.pose_translation_m,
                        terms.theta,
                        terms.mean_attention
                    );
                }
                window_sum = 0.0;
                window_n = 0;
            }
            if cfg.train.image_every > 0 && state.step % cfg.train.image_every == 0 {
                logger.images(state.step, &mb, &outputs);
            }
            last_terms = Some(terms);
            if cfg.train.val_every > 0 && state.step % cfg.train.val_every == 0 {
                run_val(&model, &mut logger, &mut last_val, state.step, epoch)?;
            }
            // Rates for the steps after this one (the log above shows the rate this step ran with).
            if let (Some(budget), None) = (opts.time_budget_s, state.budget_decay_step) {
                let f = cfg.optim.budget_decay_fraction;
                if f > 0.0 && t_start.elapsed().as_secs_f64() >= f * budget {
                    state.budget_decay_step = Some(state.step);
                    set_lrs(&mut adam, epoch, &state);
                    say(
                        &pb,
                        format!(
                            "learning rates x{} after step {} ({:.0} % of the time budget)",
                            cfg.optim.gamma,
                            state.step,
                            f * 100.0
                        ),
                    );
                }
            }
            let over_budget = opts.time_budget_s.is_some_and(|b| t_start.elapsed().as_secs_f64() >= b);
            if INTERRUPTED.load(Ordering::SeqCst) || over_budget {
                interrupted = INTERRUPTED.load(Ordering::SeqCst);
                if over_budget {
                    say(&pb, format!("time budget reached at step {}", state.step));
                    // The end of a budgeted run is validated too (unless it just was), so the summary
                    // and the curves show the model the run ends with.
                    let just_validated = cfg.train.val_every > 0 && state.step % cfg.train.val_every == 0;
                    if !interrupted && !just_validated {
                        run_val(&model, &mut logger, &mut last_val, state.step, epoch)?;
                    }
                }
                save_checkpoint(run, cfg, &model, &adam, &state, 2)?;
                break 'epochs;
            }
            if cfg.train.checkpoint_every > 0 && state.step % cfg.train.checkpoint_every == 0 {
                save_checkpoint(run, cfg, &model, &adam, &state, 2)?;
            }
            if state.step >= total_steps {
                break;
            }
        }
        if state.step < total_steps {
            state.epoch += 1;
            state.batch_in_epoch = 0;
        }
        if cfg.train.val_every == 0 || state.step >= total_steps {
            run_val(&model, &mut logger, &mut last_val, state.step, epoch)?;
        }
    }
    pb.finish_and_clear();
    if !interrupted && state.step >= total_steps {
        state.finished = true;
    }
    save_checkpoint(run, cfg, &model, &adam, &state, 2)?;
    logger.finish();
    let summary = TrainSummary {
        steps: state.step,
        epochs_done: state.epoch,
        interrupted,
        seconds: t_start.elapsed().as_secs_f64(),
        last_terms,
        val: last_val,
        run_dir: run.clone(),
        timing: StepTiming::from_steps(&step_times, cfg.train.batch_size),
    };
    let sp = run.join("summary.json");
    let text = serde_json::to_string_pretty(&summary).expect("summary serialises");
    groco_core::io::write_atomic(&sp, text.as_bytes()).map_err(io(&sp))?;
    let _ = std::io::stderr().flush();
    Ok(summary)
}
