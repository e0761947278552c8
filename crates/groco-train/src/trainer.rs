//! The training loop: data → model step → Adam, with logs, validation and checkpoints.
//!
//! Its phases, as in monodepth2's `Trainer`: the set-up (`Trainer::new`: run directory, data,
//! model, optimiser, resume), epochs (`run_epoch`) of optimisation steps (`step`), what follows each
//! step (`after_step`: log, validation, time budget, stop request, checkpoint) and the end
//! (`finish`: final checkpoint and summary). It prints nothing: messages go through the `log` crate
//! and progress to the caller's [`TrainObserver`]; a stop request (the binary's Ctrl-C) is a flag.
//!
//! Determinism: the data order and augmentation of every sample derive from (seed, epoch, index),
//! libtorch's generator is re-seeded from (seed, step, rank) before every step, and the optimiser
//! state is checkpointed, so a run resumed with `--resume` continues exactly where it stopped.
//!
//! Data parallel ([`TrainOptions::launch`], see `crate::distributed`): every rank steps on its shard
//! of the epoch, the gradients are averaged over the ranks before Adam, so the weights stay
//! identical; rank 0 alone validates and writes the run directory. The position is kept in samples,
//! so a run may resume with another world size.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use groco_core::dataset::{epoch_order, sample_seed, DatasetOptions, GtSource, KittiDataset, Loader};
use groco_core::kitti::{read_split, SplitLine};
use serde::Serialize;
use tch::{Device, Tensor};

use crate::adam::Adam;
use crate::checkpoint::{
    check_init, last_checkpoint_before, latest_step, load_checkpoint, load_init, roll_back_to, save_checkpoint,
    CheckpointError, InitCheckpoint, RunLock, TrainState, LOCK_FILE,
};
use crate::config::{Config, ThetaInit, RESUME_MAY_CHANGE};
use crate::distributed::{shard, DataParallel, DistError, LaunchEnv};
use crate::logs::RunLogger;
use crate::model::{LossTerms, Model, ModelBatch, ModelError, StepOutputs, POSE_GROUP};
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
    #[error(transparent)]
    Distributed(#[from] DistError),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(
        "loss term '{term}' is {value} at step {step} (epoch {epoch}{on_rank}); terms: {terms}. {last_good} \
         Usual causes: a learning rate too high for this batch size, a ground prior with inf/NaN \
         (check the camera description), or corrupt images."
    )]
    NonFinite {
        term: &'static str,
        value: f64,
        step: u64,
        epoch: u64,
        /// Where it happened in a data-parallel run (", rank 1 of 2"), else empty.
        on_rank: String,
        terms: String,
        last_good: String,
    },
    #[error("loss not finite at step {step} on rank(s) {ranks} of {world}: every rank stops. {last_good}")]
    NonFiniteElsewhere { step: u64, ranks: String, world: usize, last_good: String },
    #[error("rank(s) {ranks} of {world} failed their set-up, so every rank stops: {messages}")]
    PeerSetup { ranks: String, world: usize, messages: String },
    #[error(
        "rank {rank}'s config differs from rank 0's in: {changes}. Every rank must train the same config \
         (the same --config file and options)"
    )]
    ConfigMismatch { rank: usize, changes: String },
    #[error(
        "{what} tensor {tensor} is not finite (NaN or infinite) after step {step}: no checkpoint written. {last_good}"
    )]
    NonFiniteState { what: &'static str, tensor: String, step: u64, last_good: String },
    #[error(
        "--resume {run}: the config differs from the run's ({recorded}) in keys that decide what is \
         trained: {changes}. Only these may change on resume: {allowed}. Train with the new values \
         in a new run (another --out)"
    )]
    ResumeConfig { run: PathBuf, recorded: PathBuf, changes: String, allowed: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io { path: path.to_owned(), source }
}

/// What [`train`] tells its caller as it goes, e.g. to draw a progress bar. Messages (validation
/// results, the time budget, ...) go through the `log` crate instead. Every method defaults to nothing.
pub trait TrainObserver {
    /// The set-up is done; training starts (or resumes) at `step` of `total_steps`.
    fn started(&self, _step: u64, _total_steps: u64) {}
    /// An optimisation step is done.
    fn step(&self, _report: &StepReport<'_>) {}
    /// The loop is over, before the final checkpoint (not called when training fails).
    fn finished(&self) {}
}

/// One finished optimisation step, as reported to [`TrainObserver::step`].
pub struct StepReport<'a> {
    /// Steps done, this one included.
    pub step: u64,
    pub total_steps: u64,
    pub epoch: u64,
    pub terms: &'a LossTerms,
    /// On the steps written to the run log (every `train.log_every`, and the first): the mean total
    /// loss since the previous one. `None` on the other steps.
    pub logged_mean_loss: Option<f64>,
}

/// What to train, on what, into where.
pub struct TrainOptions {
    pub config: Config,
    pub data_root: PathBuf,
    pub split_dir: PathBuf,
    pub out_dir: PathBuf,
    pub resume: bool,
    pub device: Device,
    /// Told of the start, of every step and of the end (None: nothing is reported).
    pub observer: Option<Box<dyn TrainObserver>>,
    /// Stop after this wall-clock budget (seconds), checkpointing first.
    pub time_budget_s: Option<f64>,
    /// Set (by the binary's Ctrl-C handler, say) to stop after the current step with a checkpoint;
    /// the summary then says `interrupted`. Read after every step; the trainer never clears it.
    pub stop: Option<Arc<AtomicBool>>,
    /// This process as one rank of a data-parallel run (`None`: the only process).
    pub launch: Option<LaunchEnv>,
    /// Without `launch`: compute the shards of this many ranks one after another in every step and
    /// average their gradients (1 = off) -- a data-parallel run in one process, which the
    /// distributed tests compare against.
    pub emulate_world_size: usize,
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
    /// Data parallel: the world size and whether every rank ended with rank 0's parameters
    /// (checked bit for bit, by a hash of them, at the end).
    pub replicas: Option<Replicas>,
}

/// The end-of-run check of a data-parallel run's replicas.
#[derive(Clone, Debug, Serialize)]
pub struct Replicas {
    pub world_size: usize,
    pub identical: bool,
}

/// A hash of the trainable parameters' bytes, in name order (the same on every rank when the
/// replicas are identical; BatchNorm's running statistics are each rank's own, rank 0's saved).
fn parameter_hash(model: &Model) -> u64 {
    use std::hash::Hasher;
    let mut h = std::collections::hash_map::DefaultHasher::new();
    let trainable: std::collections::HashSet<usize> =
        model.vs.trainable_variables().iter().map(|t| t.data_ptr() as usize).collect();
    let mut named: Vec<(String, Tensor)> = model.vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, t) in named.into_iter().filter(|(_, t)| trainable.contains(&(t.data_ptr() as usize))) {
        h.write(name.as_bytes());
        let flat = t.detach().to_device(Device::Cpu).contiguous().view([-1]).to_kind(tch::Kind::Float);
        for v in Vec::<f32>::try_from(&flat).unwrap_or_default() {
            h.write_u32(v.to_bits());
        }
    }
    h.finish()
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
    /// `steps · batch_size / Σ step time` (of this rank: times the world size for all ranks).
    pub examples_per_s: f64,
    /// Data parallel: the median time of a step's collectives (the loss / flags all-reduce and the
    /// bucketed gradient all-reduce, flattening and copying back included) and the gradient bytes
    /// all-reduced per step.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub median_comm_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gradient_bytes: Option<u64>,
}

impl StepTiming {
    /// From per-step `(step_ms, wait_ms)`, skipping the first [`TIMING_WARMUP_STEPS`].
    pub fn from_steps(times: &[(f64, f64)], batch_size: usize) -> Option<Self> {
        let t = times.get(TIMING_WARMUP_STEPS..).filter(|t| !t.is_empty())?;
        let median = |mut v: Vec<f64>| groco_core::eval::metrics::median_in_place(&mut v).unwrap_or(f64::NAN);
        let total: f64 = t.iter().map(|x| x.0).sum();
        Some(StepTiming {
            steps: t.len(),
            batch_size,
            median_step_ms: median(t.iter().map(|x| x.0).collect()),
            mean_step_ms: total / t.len() as f64,
            median_data_wait_ms: median(t.iter().map(|x| x.1).collect()),
            examples_per_s: (t.len() * batch_size) as f64 / (total / 1e3),
            median_comm_ms: None,
            gradient_bytes: None,
        })
    }

    /// With the per-step collective times (the same steps as `from_steps`'s) and gradient bytes.
    pub fn with_comm(mut self, comm_ms: &[f64], gradient_bytes: u64) -> Self {
        let mut t: Vec<f64> = comm_ms.get(TIMING_WARMUP_STEPS..).unwrap_or_default().to_vec();
        self.median_comm_ms = groco_core::eval::metrics::median_in_place(&mut t);
        self.gradient_bytes = Some(gradient_bytes);
        self
    }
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

/// Validation dataset options derived from the training ones (no augmentation, with GT, and the
/// true ground mask where the data has class maps).
pub fn val_options(train: &DatasetOptions, gt: GtSource) -> DatasetOptions {
    let mut o = train.clone();
    o.train = false;
    o.gt = gt;
    o.ground_mask = true;
    o
}

fn seed_for_step(seed: u64, step: u64) -> i64 {
    (seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ step.wrapping_mul(0xBF58_476D_1CE4_E5B9)) as i64 & 0x7fff_ffff_ffff
}

/// libtorch's seed for `rank`'s part of `step` (rank 0's is [`seed_for_step`]'s).
fn seed_for_rank_step(seed: u64, step: u64, rank: usize) -> i64 {
    let mix = (rank as u64).wrapping_mul(0x94D0_49BB_1331_11EB) as i64;
    (seed_for_step(seed, step) ^ mix) & 0x7fff_ffff_ffff
}

/// Trains according to `opts`; returns when done, stopped (stop flag / time budget) or on error.
pub fn train(opts: &TrainOptions) -> Result<TrainSummary, TrainError> {
    Trainer::new(opts, None)?.run()
}

/// [`train`] of a new run whose weights start from the checkpoint `init` (a run directory or
/// weights file, e.g. an imported GroCo model): its depth network, and its pose network when that
/// is trained; fresh optimiser, step 0, τ and camera from `opts`. Refused with `opts.resume`, and
/// when the checkpoint's networks differ from the config's (the error lists the keys).
pub fn train_from(opts: &TrainOptions, init: Option<&Path>) -> Result<TrainSummary, TrainError> {
    Trainer::new(opts, init)?.run()
}

/// What the loop does after a step.
enum Flow {
    /// The next batch.
    Continue,
    /// The end of this epoch (all steps done): end-of-epoch work, then the final checkpoint.
    EndEpoch,
    /// Stopped (flag or time budget), checkpoint written: straight to the final checkpoint.
    Stop,
}

/// One training run: what the set-up built and where the loop stands.
struct Trainer<'a> {
    opts: &'a TrainOptions,
    /// The run directory's lock, held until the trainer is dropped (rank 0 / the only process).
    _lock: Option<RunLock>,
    t_start: Instant,
    train_ds: Arc<KittiDataset>,
    val_ds: Option<Arc<KittiDataset>>,
    /// The training dataset's options (augmentation on, no GT).
    dopts: DatasetOptions,
    val_opts: ValOptions,
    total_steps: u64,
    model: Model,
    adam: Adam,
    state: TrainState,
    /// The run's logs (rank 0 / the only process).
    logger: Option<RunLogger>,
    last_terms: Option<LossTerms>,
    last_val: Option<ValReport>,
    interrupted: bool,
    /// Sum and count of the total loss since the last logged step.
    window_sum: f64,
    window_n: u32,
    /// `(step_ms, data_wait_ms)` of every step of this process.
    step_times: Vec<(f64, f64)>,
    /// Data parallel: the time of every step's collectives, and the gradient bytes of a step.
    comm_ms: Vec<f64>,
    gradient_bytes: u64,
    /// This process's rank of a data-parallel run.
    dp: Option<DataParallel>,
    /// Ranks of the run (the data-parallel world, or `emulate_world_size`) and those this process
    /// computes (its own rank, or all of them when emulating).
    world: usize,
    local_ranks: Vec<usize>,
    /// The stop decisions of the current step, agreed by every rank (data parallel only).
    agreed: Option<Agreed>,
}

/// What every rank of a data-parallel run agrees on in a step (the sum over the ranks of each
/// rank's own view), so that all stop, decay or fail at the same step.
#[derive(Clone, Copy, Debug, Default)]
struct Agreed {
    stop: bool,
    over_budget: bool,
    decay_due: bool,
}

/// The VarStore's variables that are not trained (BatchNorm's running statistics).
fn buffers(vs: &tch::nn::VarStore) -> Vec<Tensor> {
    let trainable: std::collections::HashSet<usize> =
        vs.trainable_variables().iter().map(|t| t.data_ptr() as usize).collect();
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named.into_iter().filter(|(_, t)| !trainable.contains(&(t.data_ptr() as usize))).map(|(_, t)| t).collect()
}

/// Every variable of the VarStore, by name (the order every rank broadcasts them in).
fn all_variables(vs: &tch::nn::VarStore) -> Vec<Tensor> {
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named.into_iter().map(|(_, t)| t).collect()
}

impl<'a> Trainer<'a> {
    /// Set-up: with `opts.launch`, the rendezvous of the ranks first; then the run directory (locked
    /// and checked), datasets, model and optimiser, the resumed checkpoint; only then `config.toml`
    /// and the logs are written, then the initial θ. Every rank of a data-parallel run then takes rank
    /// 0's weights, optimiser state and position (after a check that all set-ups succeeded).
    fn new(opts: &'a TrainOptions, init: Option<&Path>) -> Result<Self, TrainError> {
        let cfg = &opts.config;
        if cfg.train.threads > 0 {
            tch::set_num_threads(cfg.train.threads as i32);
        }
        if opts.resume && init.is_some() {
            return Err(TrainError::Setup(
                "--init starts a new run from a checkpoint's weights, --resume continues a run: give one of them"
                    .into(),
            ));
        }
        if opts.launch.is_some() && opts.emulate_world_size > 1 {
            return Err(TrainError::Setup("emulate_world_size is for one process, not a distributed run".into()));
        }
        let timeout = std::time::Duration::from_secs(cfg.train.distributed_timeout_s);
        let dp = opts.launch.clone().map(|env| DataParallel::join(env, timeout)).transpose()?;
        if let Some(d) = &dp {
            log::info!(
                "rank {} of {} joined the Gloo group at {}:{}",
                d.rank(),
                d.world_size(),
                d.env.master_addr,
                d.env.master_port
            );
        }
        let set_up = Self::set_up(opts, init, dp.as_ref());
        let Some(dp) = dp else { return set_up };
        let (rank, world) = (dp.rank(), dp.world_size());
        let mut failed = vec![0.0; world];
        if let Err(e) = &set_up {
            failed[rank] = 1.0;
            dp.announce_failure(&e.to_string());
        }
        dp.sum_f64(&mut failed, 0)?;
        let mut t = set_up?;
        let others: Vec<usize> = (0..world).filter(|&r| failed[r] > 0.0).collect();
        if !others.is_empty() {
            let messages = others
                .iter()
                .map(|&r| format!("rank {r}: {}", dp.failure_of(r).unwrap_or_else(|| "(no message)".into())))
                .collect::<Vec<_>>()
                .join("; ");
            return Err(TrainError::PeerSetup {
                ranks: others.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(", "),
                world,
                messages,
            });
        }
        t.world = world;
        t.local_ranks = vec![rank];
        t.dp = Some(dp);
        t.sync_from_rank0()?;
        t.plan_steps();
        if rank == 0 && !opts.resume && cfg.train.checkpoint_every > 0 {
            t.checkpoint()?;
        }
        Ok(t)
    }

    /// The set-up of one process (see [`Trainer::new`]); ranks other than 0 of a data-parallel run
    /// read and write nothing in the run directory.
    fn set_up(opts: &'a TrainOptions, init: Option<&Path>, dp: Option<&DataParallel>) -> Result<Self, TrainError> {
        let cfg = &opts.config;
        let t_start = Instant::now();
        let writer = dp.is_none_or(|d| d.rank() == 0);
        // Before the run directory: a refused --init writes nothing. Other ranks get the weights from rank 0.
        let init = init.filter(|_| writer).map(|p| check_init(p, cfg)).transpose()?;
        let lock = if writer { Some(prepare_run_dir(opts)?) } else { None };
        let (train_ds, val_ds, dopts) = open_datasets(opts)?;
        if writer {
            warn_empty_ground(&train_ds);
        }
        let (model, mut adam) = build_model(opts, &dopts, init.as_ref())?;
        let state = if opts.resume && writer {
            load_checkpoint(&opts.out_dir, &model, &mut adam)?
        } else {
            TrainState::default()
        };
        let logger = if writer {
            // Every check passed: record the resolved config and open the logs.
            let cfg_path = opts.out_dir.join("config.toml");
            groco_core::io::write_atomic(&cfg_path, cfg.to_toml().as_bytes()).map_err(io(&cfg_path))?;
            Some(RunLogger::open(&opts.out_dir, opts.resume).map_err(io(&opts.out_dir))?)
        } else {
            None
        };
        let val_opts = ValOptions {
            max_depth_m: cfg.train.val_max_depth_m,
            trivial_constant_m: cfg.train.trivial_constant_m,
            batch_size: cfg.train.batch_size.min(8),
            max_images: cfg.train.val_max_images,
            ..ValOptions::default()
        };
        let world = opts.emulate_world_size.max(1);
        let mut t = Trainer {
            opts,
            _lock: lock,
            t_start,
            train_ds,
            val_ds: if writer { val_ds } else { None },
            dopts,
            val_opts,
            total_steps: 0,
            model,
            adam,
            state,
            logger,
            last_terms: None,
            last_val: None,
            interrupted: false,
            window_sum: 0.0,
            window_n: 0,
            step_times: Vec::new(),
            comm_ms: Vec::new(),
            gradient_bytes: 0,
            dp: None,
            world,
            local_ranks: (0..world).collect(),
            agreed: None,
        };
        if !writer {
            return Ok(t);
        }
        if let Some(theta) = t.model.depth.theta().filter(|_| init.is_some()) {
            let theta = theta.double_value(&[]);
            t.state.theta = Some(theta);
            log::info!("--init: θ = {theta:.4} from the checkpoint (model.theta_init not applied)");
        } else if !opts.resume && matches!(&cfg.model.theta_init, ThetaInit::Named(_)) {
            t.init_theta()?;
        }
        if dp.is_none() {
            t.plan_steps();
            if !opts.resume && cfg.train.checkpoint_every > 0 {
                // The initial weights: the good checkpoint to fall back on when the first steps diverge.
                t.checkpoint()?;
            }
        }
        Ok(t)
    }

    /// Every rank takes rank 0's config check, weights and BatchNorm statistics, optimiser state
    /// and position (weights by broadcast; the position through the store).
    fn sync_from_rank0(&mut self) -> Result<(), TrainError> {
        let Some(dp) = &self.dp else { return Ok(()) };
        let cfg_text = self.cfg().to_toml();
        let shared = dp.share_from_rank0("config", Some(cfg_text.as_bytes()), 0)?;
        if dp.rank() != 0 {
            let theirs = Config::parse_unchecked(&String::from_utf8_lossy(&shared), Path::new("rank 0's config"))
                .map_err(CheckpointError::from)?;
            let mut mine = self.cfg().clone();
            // Each machine may keep the data in its own place.
            mine.data.root.clone_from(&theirs.data.root);
            mine.data.split_dir.clone_from(&theirs.data.split_dir);
            let changes: Vec<String> = mine
                .changes_from(&theirs)
                .into_iter()
                .filter(|c| !c.allowed_on_resume())
                .map(|c| c.to_string())
                .collect();
            if !changes.is_empty() {
                return Err(TrainError::ConfigMismatch { rank: dp.rank(), changes: changes.join("; ") });
            }
        }
        let mut tensors = all_variables(&self.model.vs);
        tensors.extend(self.adam.state_tensors().into_iter().map(|(_, t)| t));
        dp.broadcast_from_rank0(&tensors, self.state.step)?;
        self.adam.sync_step_from_state();
        let state = serde_json::to_vec(&self.state).expect("state serialises");
        let state = dp.share_from_rank0("state", Some(&state), self.state.step)?;
        self.state = serde_json::from_slice(&state)
            .map_err(|e| TrainError::Setup(format!("rank 0's training state does not parse: {e}")))?;
        Ok(())
    }

    /// The number of steps of the run (`train.max_steps`, else what is left of `train.epochs` at
    /// this world size from the current position); a finished run resumed with more steps goes on.
    fn plan_steps(&mut self) {
        let cfg = self.cfg();
        let b = cfg.train.batch_size;
        let n = self.train_ds.len();
        self.total_steps = match cfg.train.max_steps {
            Some(m) => m,
            None => {
                let epochs = cfg.train.epochs as u64;
                let per_epoch = shard::steps_left(n, 0, self.world, b) as u64;
                if self.state.epoch >= epochs {
                    self.state.step
                } else {
                    let this = shard::steps_left(n, self.samples_done(), self.world, b) as u64;
                    self.state.step + this + (epochs - self.state.epoch - 1) * per_epoch
                }
            }
        };
        if self.opts.resume {
            if self.state.step < self.total_steps {
                self.state.finished = false;
            } else if self.is_writer() {
                log::info!(
                    "run {} already reached step {} of {}",
                    self.opts.out_dir.display(),
                    self.state.step,
                    self.total_steps
                );
            }
        }
    }

    /// Samples of the current epoch done by every rank together.
    fn samples_done(&self) -> usize {
        self.state.samples_in_epoch.unwrap_or(self.state.batch_in_epoch * self.cfg().train.batch_size as u64) as usize
    }

    /// Rank 0 of a data-parallel run, or the only process: the one that validates and writes.
    fn is_writer(&self) -> bool {
        self.dp.as_ref().is_none_or(|d| d.rank() == 0)
    }

    fn cfg(&self) -> &'a Config {
        &self.opts.config
    }

    /// θ from the ground of the first training batch (`model.theta_init` names a rule).
    fn init_theta(&mut self) -> Result<(), TrainError> {
        let bs = self.cfg().train.batch_size;
        let order = epoch_order(self.train_ds.len(), self.cfg().train.seed, 0, true);
        let idx: Vec<usize> = order[..bs].to_vec();
        let loader = Loader::new(Arc::clone(&self.train_ds), idx, bs, false, 0, 1, |_| 0)?;
        if let Some(b) = loader.into_iter().next() {
            let mb = ModelBatch::from_batch(&b?, &self.dopts.frame_offsets, self.opts.device)?;
            self.state.theta = self.model.init_theta_from_ground(&mb);
        }
        Ok(())
    }

    /// The loop over epochs, then [`Trainer::finish`].
    fn run(mut self) -> Result<TrainSummary, TrainError> {
        if let Some(o) = &self.opts.observer {
            o.started(self.state.step, self.total_steps);
        }
        if let Err(e) = self.run_epochs() {
            if let Some(dp) = &self.dp {
                // The other ranks' next collective fails; they print this.
                dp.announce_failure(&e.to_string());
            }
            return Err(e);
        }
        self.finish()
    }

    fn run_epochs(&mut self) -> Result<(), TrainError> {
        while self.state.step < self.total_steps && !self.state.finished {
            if let Flow::Stop = self.run_epoch()? {
                break;
            }
        }
        Ok(())
    }

    /// The rest of the current epoch: its shuffled order from the batch it stands at, one step per
    /// batch. Returns [`Flow::Stop`] when stopped, else [`Flow::Continue`].
    fn run_epoch(&mut self) -> Result<Flow, TrainError> {
        let cfg = self.cfg();
        let epoch = self.state.epoch;
        self.set_learning_rates(epoch);
        let order = epoch_order(self.train_ds.len(), cfg.train.seed, epoch, true);
        let consumed = self.samples_done();
        let seed = cfg.train.seed;
        // One loader per rank this process computes, over its shard of what is left of the epoch.
        let mut shards = Vec::with_capacity(self.local_ranks.len());
        for &rank in &self.local_ranks {
            let loader = Loader::new(
                Arc::clone(&self.train_ds),
                shard::rank_shard(&order, consumed, self.world, rank),
                cfg.train.batch_size,
                true,
                cfg.train.workers,
                cfg.train.prefetch,
                move |i| sample_seed(seed, epoch, i),
            )?;
            shards.push(loader.into_iter());
        }
        'batches: loop {
            let t_ask = Instant::now();
            let mut mbs = Vec::with_capacity(shards.len());
            for batches in shards.iter_mut() {
                let Some(batch) = batches.next() else { break 'batches };
                mbs.push(ModelBatch::from_batch(&batch?, &self.dopts.frame_offsets, self.opts.device)?);
            }
            let wait_ms = t_ask.elapsed().as_secs_f64() * 1e3;
            let (terms, outputs) = self.step(&mbs, epoch, t_ask, wait_ms)?;
            match self.after_step(&mbs[0], terms, &outputs, epoch)? {
                Flow::Continue => {}
                Flow::EndEpoch => break,
                Flow::Stop => return Ok(Flow::Stop),
            }
        }
        self.end_epoch(epoch)?;
        Ok(Flow::Continue)
    }

    /// StepLR rates of `epoch`, times `gamma` once the time-budget decay has happened.
    fn set_learning_rates(&mut self, epoch: u64) {
        let o = &self.cfg().optim;
        let mut decay = if o.step_epochs > 0 { o.gamma.powi((epoch / o.step_epochs as u64) as i32) } else { 1.0 };
        if self.state.budget_decay_step.is_some() {
            decay *= o.gamma;
        }
        self.adam.set_lr(0, o.lr * decay);
        self.adam.set_lr(THETA_GROUP, o.theta_lr.unwrap_or(o.lr) * decay);
        self.adam.set_lr(POSE_GROUP, o.pose_lr.unwrap_or(o.lr) * decay);
    }

    /// One optimisation step: for each rank this process computes, libtorch's generator seeded from
    /// (seed, step, rank), forward and loss, backward; the gradients averaged over the ranks; Adam.
    /// A non-finite loss term on any rank is an error on every rank (the last checkpoint stays intact).
    fn step(
        &mut self,
        mbs: &[ModelBatch],
        epoch: u64,
        t_ask: Instant,
        wait_ms: f64,
    ) -> Result<(LossTerms, StepOutputs), TrainError> {
        let step = self.state.step;
        self.adam.zero_grad();
        let mut sum = vec![0.0; LossTerms::LEN];
        let mut first_outputs = None;
        let mut pending_backward = None;
        let mut own_failure = None;
        let mut kept_buffers: Option<Vec<Tensor>> = None;
        for (k, (mb, &rank)) in mbs.iter().zip(&self.local_ranks).enumerate() {
            tch::manual_seed(seed_for_rank_step(self.cfg().train.seed, step, rank));
            let (loss, terms, outputs) = self.model.step_loss(mb, step, true)?;
            if let Some((term, value)) = terms.first_non_finite() {
                let on_rank = if self.world > 1 { format!(", rank {rank} of {}", self.world) } else { String::new() };
                let err = TrainError::NonFinite {
                    term,
                    value,
                    step,
                    epoch,
                    on_rank,
                    terms: serde_json::to_string(&terms).unwrap_or_default(),
                    last_good: self.last_good(),
                };
                if self.dp.is_none() {
                    return Err(err);
                }
                own_failure = Some(err);
            }
            for (s, v) in sum.iter_mut().zip(terms.to_vec()) {
                *s += v;
            }
            if self.dp.is_some() {
                pending_backward = Some(loss);
            } else {
                loss.backward();
            }
            if k == 0 {
                first_outputs = Some(outputs);
                if mbs.len() > 1 {
                    // BatchNorm's running statistics are rank 0's, as in a data-parallel run.
                    kept_buffers = Some(tch::no_grad(|| buffers(&self.model.vs).iter().map(|t| t.copy()).collect()));
                }
            }
        }
        if let Some(kept) = kept_buffers {
            tch::no_grad(|| {
                for (mut t, k) in buffers(&self.model.vs).into_iter().zip(kept) {
                    t.copy_(&k);
                }
            });
        }
        let mut terms = LossTerms::from_slice(&sum);
        if self.dp.is_some() {
            let t = Instant::now();
            self.agree(step, &mut sum, own_failure)?;
            let mut comm_s = t.elapsed().as_secs_f64();
            let adam = &self.adam;
            let dp = self.dp.as_mut().expect("data parallel");
            dp.arm_reducer(|| adam.parameters(), step)?;
            if let Some(loss) = pending_backward {
                loss.backward();
            }
            let t = Instant::now();
            dp.finish_reducer(step)?;
            comm_s += t.elapsed().as_secs_f64();
            self.comm_ms.push(comm_s * 1e3);
            if self.gradient_bytes == 0 {
                self.gradient_bytes = self.adam.gradients().iter().map(|g| (g.numel() * 4) as u64).sum();
            }
        } else if self.world > 1 {
            // Emulated ranks: libtorch summed their gradients; the mean.
            tch::no_grad(|| {
                for mut g in self.adam.gradients() {
                    let _ = g.g_div_scalar_(self.world as f64);
                }
            });
        }
        if self.world > 1 {
            terms = LossTerms::from_slice(&sum.iter().map(|v| v / self.world as f64).collect::<Vec<_>>());
        }
        self.adam.step();
        if let Some(dp) = &self.dp {
            dp.report_step(step + 1);
        }
        self.step_times.push((t_ask.elapsed().as_secs_f64() * 1e3, wait_ms));
        let done = self.samples_done() as u64;
        self.state.step += 1;
        self.state.batch_in_epoch += 1;
        self.state.samples_in_epoch = Some(done + (self.cfg().train.batch_size * self.world) as u64);
        self.state.world_size = Some(self.world as u64);
        self.state.loss = Some(terms.total);
        Ok((terms, first_outputs.expect("at least one shard")))
    }

    /// Data parallel: one all-reduce of every rank's loss terms (summed into `sum`), of which ranks
    /// have a non-finite loss, and of each rank's stop request, time budget and budget decay, so
    /// that every rank stops, decays or fails at the same step.
    fn agree(&mut self, step: u64, sum: &mut Vec<f64>, own_failure: Option<TrainError>) -> Result<(), TrainError> {
        let Some(dp) = &self.dp else { return Ok(()) };
        let (n, world) = (sum.len(), self.world);
        let elapsed = self.t_start.elapsed().as_secs_f64();
        let over_budget = self.opts.time_budget_s.is_some_and(|b| elapsed >= b);
        let decay_due = match (self.opts.time_budget_s, self.state.budget_decay_step) {
            (Some(b), None) => {
                let f = self.cfg().optim.budget_decay_fraction;
                f > 0.0 && elapsed >= f * b
            }
            _ => false,
        };
        let mut v = std::mem::take(sum);
        v.resize(n + world + 3, 0.0);
        if own_failure.is_some() {
            v[n + dp.rank()] = 1.0;
        }
        v[n + world] = self.stop_flag_set() as u8 as f64;
        v[n + world + 1] = over_budget as u8 as f64;
        v[n + world + 2] = decay_due as u8 as f64;
        dp.sum_f64(&mut v, step)?;
        if let Some(e) = own_failure {
            return Err(e);
        }
        let failed: Vec<String> = (0..world).filter(|&r| v[n + r] > 0.0).map(|r| r.to_string()).collect();
        if !failed.is_empty() {
            return Err(TrainError::NonFiniteElsewhere {
                step,
                ranks: failed.join(", "),
                world,
                last_good: self.last_good(),
            });
        }
        self.agreed = Some(Agreed {
            stop: v[n + world] > 0.0,
            over_budget: v[n + world + 1] > 0.0,
            decay_due: v[n + world + 2] > 0.0,
        });
        v.truncate(n);
        *sum = v;
        Ok(())
    }

    /// After a step, in this order: log it, validate, apply the time-budget decay, stop (flag or
    /// budget), checkpoint.
    fn after_step(
        &mut self,
        mb: &ModelBatch,
        terms: LossTerms,
        outputs: &StepOutputs,
        epoch: u64,
    ) -> Result<Flow, TrainError> {
        self.log_step(&terms, epoch);
        let image_every = self.cfg().train.image_every;
        if let Some(logger) =
            self.logger.as_mut().filter(|_| image_every > 0 && self.state.step.is_multiple_of(image_every))
        {
            logger.images(self.state.step, mb, outputs);
        }
        self.last_terms = Some(terms);
        if self.validation_due() {
            self.run_validation(epoch)?;
        }
        self.budget_decay(epoch);
        if self.stop_if_requested(epoch)? {
            return Ok(Flow::Stop);
        }
        let every = self.cfg().train.checkpoint_every;
        if every > 0 && self.state.step.is_multiple_of(every) {
            self.checkpoint()?;
        }
        Ok(if self.state.step >= self.total_steps { Flow::EndEpoch } else { Flow::Continue })
    }

    /// Tells the observer of the step and, every `train.log_every` steps (and the first), writes
    /// it to the run log.
    fn log_step(&mut self, terms: &LossTerms, epoch: u64) {
        let step = self.state.step;
        self.window_sum += terms.total;
        self.window_n += 1;
        let logged = step.is_multiple_of(self.cfg().train.log_every.max(1)) || step == 1;
        if let Some(logger) = self.logger.as_mut().filter(|_| logged) {
            logger.step(step, epoch, self.adam.lr(0), terms, self.t_start.elapsed().as_secs_f64());
        }
        if let Some(o) = &self.opts.observer {
            let logged_mean_loss = logged.then(|| self.window_sum / self.window_n as f64);
            o.step(&StepReport { step, total_steps: self.total_steps, epoch, terms, logged_mean_loss });
        }
        if logged {
            self.window_sum = 0.0;
            self.window_n = 0;
        }
    }

    /// Whether this step is one of every `train.val_every`.
    fn validation_due(&self) -> bool {
        let every = self.cfg().train.val_every;
        every > 0 && self.state.step.is_multiple_of(every)
    }

    /// Validates on the val split (when there is one), logs and reports it, and keeps it as the last.
    fn run_validation(&mut self, epoch: u64) -> Result<(), TrainError> {
        let Some(ds) = &self.val_ds else { return Ok(()) };
        let r = validate(&self.model, ds, &self.val_opts, |_, _, _| {})?;
        if let Some(logger) = self.logger.as_mut() {
            logger.val(self.state.step, epoch, &r);
        }
        log::info!("step {}: {}", self.state.step, r.summary_line());
        self.last_val = Some(r);
        Ok(())
    }

    /// With a time budget, lowers every rate once by `optim.gamma` when `optim.budget_decay_fraction`
    /// of it has passed: for the steps after this one (the log shows the rate this step ran with).
    fn budget_decay(&mut self, epoch: u64) {
        let (Some(budget), None) = (self.opts.time_budget_s, self.state.budget_decay_step) else { return };
        let o = &self.cfg().optim;
        let f = o.budget_decay_fraction;
        let due = match self.agreed {
            Some(a) => a.decay_due,
            None => f > 0.0 && self.t_start.elapsed().as_secs_f64() >= f * budget,
        };
        if due {
            self.state.budget_decay_step = Some(self.state.step);
            self.set_learning_rates(epoch);
            log::info!(
                "learning rates x{} after step {} ({:.0} % of the time budget)",
                o.gamma,
                self.state.step,
                f * 100.0
            );
        }
    }

    fn stop_flag_set(&self) -> bool {
        self.opts.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst))
    }

    /// On a stop request or at the end of the time budget: validates the budgeted end (unless this
    /// step just was), checkpoints and returns true.
    fn stop_if_requested(&mut self, epoch: u64) -> Result<bool, TrainError> {
        let (stop, over_budget) = match self.agreed {
            Some(a) => (a.stop, a.over_budget),
            None => (
                self.stop_flag_set(),
                self.opts.time_budget_s.is_some_and(|b| self.t_start.elapsed().as_secs_f64() >= b),
            ),
        };
        if !(stop || over_budget) {
            return Ok(false);
        }
        self.interrupted = stop;
        if over_budget {
            log::info!("time budget reached at step {}", self.state.step);
            // The end of a budgeted run is validated too (unless it just was), so the summary and the
            // curves show the model the run ends with.
            if !self.interrupted && !self.validation_due() {
                self.run_validation(epoch)?;
            }
        }
        self.checkpoint()?;
        Ok(true)
    }

    /// Writes a checkpoint of the current step; weights or moments that are not finite stop
    /// training instead, naming the last good checkpoint.
    fn checkpoint(&self) -> Result<(), TrainError> {
        if !self.is_writer() {
            return Ok(());
        }
        match save_checkpoint(&self.opts.out_dir, self.cfg(), &self.model, &self.adam, &self.state, 2) {
            Ok(_) => Ok(()),
            Err(CheckpointError::NonFinite { what, tensor, step }) => {
                Err(TrainError::NonFiniteState { what, tensor, step, last_good: self.last_good() })
            }
            Err(e) => Err(e.into()),
        }
    }

    /// After the weights of the current step (`state.step`) gave a non-finite loss or are not
    /// finite themselves: names the newest checkpoint below this step (finite weights, and a finite
    /// loss from them) and makes it the run's current one again if `latest.json` named a later one.
    fn last_good(&self) -> String {
        if !self.is_writer() {
            return "Rank 0 names the last good checkpoint.".into();
        }
        let run = &self.opts.out_dir;
        let Some(good) = last_checkpoint_before(run, self.state.step) else {
            let latest = match latest_step(run) {
                Some(s) if s >= self.state.step => {
                    format!(
                        " ({} names step {s}, whose weights give this: do not resume it)",
                        run.join("latest.json").display()
                    )
                }
                _ => String::new(),
            };
            return format!(
                "No checkpoint of {} before step {} has finite weights and loss{latest}.",
                run.display(),
                self.state.step
            );
        };
        let loss = good.state.loss.map(|l| format!(", training loss {l:.6}")).unwrap_or_default();
        let mut msg = format!(
            "The last good checkpoint (finite weights and loss) is {} (step {}{loss})",
            good.dir.display(),
            good.state.step
        );
        if latest_step(run).is_some_and(|s| s >= self.state.step) {
            match roll_back_to(run, &good) {
                Ok(()) => msg.push_str("; latest.json and weights.safetensors name it again"),
                Err(e) => msg.push_str(&format!("; could not make it the current one: {e}")),
            }
        }
        msg.push_str(
            ". Resumed with the same settings, training repeats these steps exactly: lower optim.lr in a new run.",
        );
        msg
    }

    /// Moves on to the next epoch unless all steps are done; validates when validation is per epoch,
    /// and after the last step.
    fn end_epoch(&mut self, epoch: u64) -> Result<(), TrainError> {
        if self.state.step < self.total_steps {
            self.state.epoch += 1;
            self.state.batch_in_epoch = 0;
            self.state.samples_in_epoch = Some(0);
        }
        if self.cfg().train.val_every == 0 || self.state.step >= self.total_steps {
            self.run_validation(epoch)?;
        }
        Ok(())
    }

    /// Data parallel: whether every rank holds rank 0's parameters (a hash of them broadcast from
    /// rank 0, the mismatches summed); a mismatch is reported, as a warning, by every rank.
    fn check_replicas(&self) -> Result<Option<Replicas>, TrainError> {
        let Some(dp) = &self.dp else { return Ok(None) };
        let mine = parameter_hash(&self.model) as i64;
        let rank0 = Tensor::from_slice(&[mine]);
        dp.broadcast_from_rank0(std::slice::from_ref(&rank0), self.state.step)?;
        let mut differ = vec![(rank0.int64_value(&[0]) != mine) as u8 as f64];
        dp.sum_f64(&mut differ, self.state.step)?;
        let identical = differ[0] == 0.0;
        if !identical {
            log::warn!("{} of {} ranks ended with parameters that differ from rank 0's", differ[0], dp.world_size());
        }
        Ok(Some(Replicas { world_size: dp.world_size(), identical }))
    }

    /// The final checkpoint (marked finished when all steps are done), the logs closed and
    /// `summary.json` written.
    fn finish(mut self) -> Result<TrainSummary, TrainError> {
        if let Some(o) = &self.opts.observer {
            o.finished();
        }
        let replicas = self.check_replicas()?;
        if !self.interrupted && self.state.step >= self.total_steps {
            self.state.finished = true;
        }
        self.checkpoint()?;
        if let Some(logger) = self.logger.as_mut() {
            logger.finish();
        }
        let run = &self.opts.out_dir;
        let summary = TrainSummary {
            steps: self.state.step,
            epochs_done: self.state.epoch,
            interrupted: self.interrupted,
            seconds: self.t_start.elapsed().as_secs_f64(),
            last_terms: self.last_terms.take(),
            val: self.last_val.take(),
            run_dir: run.clone(),
            timing: StepTiming::from_steps(&self.step_times, self.cfg().train.batch_size).map(|t| {
                if self.dp.is_some() {
                    t.with_comm(&self.comm_ms, self.gradient_bytes)
                } else {
                    t
                }
            }),
            replicas,
        };
        if self.is_writer() {
            let sp = run.join("summary.json");
            let text = serde_json::to_string_pretty(&summary).expect("summary serialises");
            groco_core::io::write_atomic(&sp, text.as_bytes()).map_err(io(&sp))?;
        }
        log::logger().flush();
        Ok(summary)
    }
}

/// Checks the run directory (a checkpoint to resume, else empty or absent), creates it and locks it
/// ([`RunLock`]); on resume, checks the config against the run's. Writes nothing else: `config.toml`
/// and the logs follow once every check has passed.
fn prepare_run_dir(opts: &TrainOptions) -> Result<RunLock, TrainError> {
    let run = &opts.out_dir;
    let not_empty = || -> Result<bool, TrainError> {
        Ok(run.exists()
            && std::fs::read_dir(run).map_err(io(run))?.any(|e| e.is_ok_and(|e| e.file_name() != LOCK_FILE)))
    };
    let refuse_not_empty = || {
        TrainError::Setup(format!(
            "output directory {} exists and is not empty; choose another --out, or --resume it",
            run.display()
        ))
    };
    if opts.resume {
        if !run.join("latest.json").is_file() {
            return Err(TrainError::Setup(format!("--resume: {} has no checkpoint (latest.json)", run.display())));
        }
        // Before the lock, so that a refused resume writes nothing at all (not even the lock's pid).
        check_resume_config(opts)?;
    } else if not_empty()? {
        return Err(refuse_not_empty());
    }
    std::fs::create_dir_all(run).map_err(io(run))?;
    let lock = RunLock::acquire(run)?;
    if !opts.resume && not_empty()? {
        // Another trainer filled it between the first check and the lock.
        return Err(refuse_not_empty());
    }
    Ok(lock)
}

/// `--resume`: the config must equal the run's recorded `config.toml` except in the run-control
/// keys of [`RESUME_MAY_CHANGE`]; the refusal names every other changed key with both values.
fn check_resume_config(opts: &TrainOptions) -> Result<(), TrainError> {
    let run = &opts.out_dir;
    let recorded = run.join("config.toml");
    let text = std::fs::read_to_string(&recorded).map_err(io(&recorded))?;
    let mut old = Config::parse_unchecked(&text, &recorded).map_err(CheckpointError::from)?;
    // The same directories named differently (relative / absolute, links) are no change.
    let same_dir = |a: &Option<PathBuf>, b: &Option<PathBuf>| match (a, b) {
        (Some(a), Some(b)) => a == b || a.canonicalize().ok().is_some_and(|a| b.canonicalize().ok() == Some(a)),
        _ => false,
    };
    let new = &opts.config;
    if same_dir(&old.data.root, &new.data.root) {
        old.data.root.clone_from(&new.data.root);
    }
    if same_dir(&old.data.split_dir, &new.data.split_dir) {
        old.data.split_dir.clone_from(&new.data.split_dir);
    }
    let (allowed, refused): (Vec<_>, Vec<_>) = new.changes_from(&old).into_iter().partition(|c| c.allowed_on_resume());
    if !refused.is_empty() {
        return Err(TrainError::ResumeConfig {
            run: run.clone(),
            recorded,
            changes: refused.iter().map(|c| c.to_string()).collect::<Vec<_>>().join("; "),
            allowed: RESUME_MAY_CHANGE.join(", "),
        });
    }
    if !allowed.is_empty() {
        let list = allowed.iter().map(|c| c.to_string()).collect::<Vec<_>>().join("; ");
        log::info!("resuming {} with changed run settings: {list}", run.display());
    }
    Ok(())
}

/// Warns once per camera of the training set whose ground prior is empty at the network size (it
/// looks up, or its mount is wrong): its frames give GroCo no ground and no metric scale.
fn warn_empty_ground(ds: &KittiDataset) {
    let o = ds.options();
    let mut seen: Vec<*const groco_core::geometry::Camera> = Vec::new();
    for i in 0..ds.len() {
        let Some(cam) = ds.camera(i) else { continue };
        if seen.contains(&std::ptr::from_ref(cam)) {
            continue;
        }
        seen.push(std::ptr::from_ref(cam));
        let prior = cam.ground_prior_at(o.width, o.height, o.pixel_alignment, Some(o.max_ground_depth_m));
        if prior.count_valid() == 0 {
            let line = ds.line(i).map(|l| l.to_string()).unwrap_or_default();
            log::warn!(
                "the ground prior of training line '{line}' (and its drive's other lines) is empty at {}x{}: \
                 the camera sees no ground (looking up, or a wrong mount), so these frames give no metric scale",
                o.width,
                o.height
            );
        }
    }
}

type Datasets = (Arc<KittiDataset>, Option<Arc<KittiDataset>>, DatasetOptions);

/// The training dataset (augmented, at least one batch), the validation one (when the val split
/// exists and has GT) and the training dataset's options.
fn open_datasets(opts: &TrainOptions) -> Result<Datasets, TrainError> {
    let cfg = &opts.config;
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
    Ok((train_ds, val_ds, dopts))
}

/// The model (seeded initialisation, ImageNet weights when configured, CPU layout options) and its
/// Adam optimiser.
/// With `init` (`--init`), its weights replace the depth network's (and the pose network's when
/// they are trained) after the ImageNet ones.
fn build_model(
    opts: &TrainOptions,
    dopts: &DatasetOptions,
    init: Option<&InitCheckpoint>,
) -> Result<(Model, Adam), TrainError> {
    let cfg = &opts.config;
    tch::manual_seed(seed_for_step(cfg.train.seed, u64::MAX));
    let mut model = Model::new(&cfg.model, &cfg.loss, dopts.max_ground_depth_m, opts.device)?;
    let (mut depth_init, mut pose_init) =
        (cfg.model.pretrained.as_deref(), cfg.model.pose_imagenet().map(|p| p.as_path()));
    if let Some(init) = init {
        // The checkpoint's weights replace these: ImageNet's are not loaded for nothing.
        depth_init = None;
        if init.pose_trained {
            pose_init = None;
        }
        let pose = if init.pose_trained {
            "the pose network too".to_string()
        } else if pose_init.is_some() {
            format!(
                "the checkpoint has no trained pose network: the pose encoder starts from ImageNet ({})",
                cfg.model.pose_encoder.as_str()
            )
        } else {
            "the checkpoint has no trained pose network: the pose network starts from scratch (set \
             model.pose_pretrained for ImageNet weights)"
                .to_string()
        };
        log::info!("--init {}: the depth network's weights; {pose}", init.file.display());
        let d = &init.config.data.dataset;
        if (d.width, d.height) != (dopts.width, dopts.height) {
            log::info!(
                "--init: the checkpoint was trained at {}x{}, this run trains at {}x{}",
                d.width,
                d.height,
                dopts.width,
                dopts.height
            );
        }
    } else if depth_init.is_some() && pose_init.is_none() {
        log::info!(
            "model.pretrained initialises the depth encoder ({}); the pose encoder ({}) starts from scratch \
             (set model.pose_pretrained to ImageNet weights of that architecture)",
            cfg.model.encoder.as_str(),
            cfg.model.pose_encoder.as_str()
        );
    }
    model.load_imagenet(depth_init, pose_init)?;
    if let Some(init) = init {
        load_init(init, &model)?;
    }
    if cfg.train.channels_last && opts.device == tch::Device::Cpu {
        model.use_channels_last();
    }
    model.fused_photometric = cfg.train.fused_photometric;
    let adam = Adam::new(&[(&model.vs, "", 0)], cfg.optim.beta1, cfg.optim.beta2, cfg.optim.eps);
    Ok((model, adam))
}
