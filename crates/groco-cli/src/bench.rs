//! `groco bench`: timings of groco's kernels on real inputs, for side-by-side comparison with the
//! numpy / PyTorch references in `tools/ref/` (`scripts/bench.sh` runs both and prints the ratios).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use groco_core::geometry::ground::{GroundOptions, GROCO_GROUND_OFFSET_BELOW_LIDAR_M, GROCO_MAX_DEPTH_M};
use groco_core::geometry::{Camera, GroundPlane, PixelAlignment};
use groco_core::kitti::calib::KittiCalib;
use groco_core::kitti::gt::{velodyne_depth_map, DepthSource, GtMode};
use groco_core::kitti::read_velodyne;
use groco_train::config::{EncoderName, ModelKind};
use nalgebra::Matrix3;

use crate::device::DeviceArg;

/// `--encoder` of the network benchmarks: the depth network's ResNet.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum EncoderArg {
    Resnet18,
    Resnet34,
    Resnet50,
}

impl EncoderArg {
    pub fn name(self) -> EncoderName {
        match self {
            Self::Resnet18 => EncoderName::Resnet18,
            Self::Resnet34 => EncoderName::Resnet34,
            Self::Resnet50 => EncoderName::Resnet50,
        }
    }
}

/// `--model` of the network benchmarks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModelArg {
    Groco,
    Monodepth2,
}

impl ModelArg {
    pub fn kind(self) -> ModelKind {
        match self {
            Self::Groco => ModelKind::Groco,
            Self::Monodepth2 => ModelKind::Monodepth2,
        }
    }
}

/// The name as typed on the command line (`resnet18`, `monodepth2`), for reports.
macro_rules! display_as_value_name {
    ($($t:ty),*) => {$(
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.to_possible_value().expect("no skipped variant").get_name())
            }
        }
    )*};
}
display_as_value_name!(EncoderArg, ModelArg, StyleArg);

#[derive(Subcommand)]
pub enum BenchCommand {
    /// GroCo ground prior (GroCo/KITTI mode) at the given size.
    Ground(BenchGroundArgs),
    /// Velodyne → depth projection of one scan (Monodepth2 mode).
    Gt(BenchGtArgs),
    /// One synthetic frame with its dense depth (ray casting), KITTI preset size by default.
    Synth(BenchSynthArgs),
    /// One full training step (depth + pose forward, 4-scale warps, losses, backward, Adam) on
    /// synthetic tensors; compare with `tools/ref/train_step_ref.py`.
    TrainStep(BenchTrainStepArgs),
    /// End-to-end training speed: the trainer itself (worker-thread loading, augmentation, step)
    /// on a real data tree for a few steps, validation and checkpoints off; compare with
    /// `tools/ref/train_e2e_ref.py`.
    Train(BenchTrainArgs),
    /// Inference forwards of the depth network (`Model::predict`: eval mode, no grad, fusion with the
    /// ground prior, clip to [0.1, 100] m) on synthetic tensors; compare with `tools/ref/infer_ref.py`.
    Infer(BenchInferArgs),
    /// One data-parallel step's gradient all-reduce (Gloo over 127.0.0.1) for a model's gradient
    /// size, and the loopback's TCP bandwidth.
    Allreduce(crate::bench_allreduce::BenchAllreduceArgs),
}

#[derive(Args)]
pub struct BenchInferArgs {
    /// Depth encoder.
    #[arg(long, value_enum, default_value_t = EncoderArg::Resnet18)]
    pub encoder: EncoderArg,
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    #[arg(long, default_value_t = 192)]
    pub height: usize,
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Timed forwards (after the warm-up).
    #[arg(long, default_value_t = 20)]
    pub iters: usize,
    /// Untimed forwards first (allocator and oneDNN caches warm up).
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// libtorch intra-op threads (tch::set_num_threads; default: libtorch's).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Depth-encoder channel width multiplier.
    #[arg(long, default_value_t = 1.0)]
    pub width_mult: f64,
    /// groco (ground channel + attention) or monodepth2 (the baseline).
    #[arg(long, value_enum, default_value_t = ModelArg::Groco)]
    pub model: ModelArg,
    /// Write {median_ms, mean_ms, min_ms, images_per_s, iters, warmup, batch, height, width, encoder,
    /// model, width_mult, threads, device, parameters} here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub device: DeviceArg,
    /// Keep the default (NCHW) memory layout instead of the channels-last one eval/infer use
    /// (and no folding or packing either: the plain network).
    #[arg(long)]
    pub no_channels_last: bool,
    /// Channels-last and folded as eval/infer run it, but convolutions through libtorch's conv2d
    /// instead of oneDNN with pre-packed weights and fused ReLU / residual add.
    #[arg(long)]
    pub no_prepack: bool,
}

#[derive(Args)]
pub struct BenchTrainArgs {
    /// Configuration (model, losses, batch, size, augmentation, workers), data, threads, device.
    #[command(flatten)]
    pub source: crate::train::TrainSource,
    /// Steps to run; the first 5 are not timed.
    #[arg(long, default_value_t = 45)]
    pub steps: u64,
    /// Loader worker threads (overrides train.workers).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Do not keep decoded, resized frames in memory (every sample decodes its PNGs, as
    /// Monodepth2's loader does).
    #[arg(long)]
    pub no_cache: bool,
    /// Write the timing ({steps, batch_size, median_step_ms, mean_step_ms, median_data_wait_ms,
    /// examples_per_s, and with several ranks world_size, examples_per_s_all_ranks, median_comm_ms,
    /// gradient_bytes}) here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Data parallel: N ranks of this benchmark on this machine (Gloo, the configured batch per
    /// rank; `--threads` per rank); compare with `tools/ref/train_ddp_ref.py` under torchrun.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=64))]
    pub nproc_per_node: Option<u16>,
}

#[derive(Args)]
pub struct BenchTrainStepArgs {
    /// Depth encoder (the pose encoder stays resnet18).
    #[arg(long, value_enum, default_value_t = EncoderArg::Resnet18)]
    pub encoder: EncoderArg,
    #[arg(long, default_value_t = 4)]
    pub batch: usize,
    #[arg(long, default_value_t = 192)]
    pub height: usize,
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Timed steps (after the warm-up).
    #[arg(long, default_value_t = 10)]
    pub iters: usize,
    /// Untimed steps first (allocator and oneDNN caches warm up).
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// libtorch intra-op threads (tch::set_num_threads; default: libtorch's).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Depth-encoder channel width multiplier.
    #[arg(long, default_value_t = 1.0)]
    pub width_mult: f64,
    /// Write {median_ms, mean_ms, min_ms, iters, batch, height, width, encoder, threads, device,
    /// channels_last} here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// groco (ground channel + attention) or monodepth2 (the baseline).
    #[arg(long, value_enum, default_value_t = ModelArg::Groco)]
    pub model: ModelArg,
    #[command(flatten)]
    pub device: DeviceArg,
    /// Also time forward+losses / backward / Adam separately and print their medians
    /// (synchronises the device between the phases).
    #[arg(long)]
    pub breakdown: bool,
    /// Keep the default (NCHW) memory layout instead of the channels-last one `groco train` uses
    /// on the CPU (`train.channels_last`).
    #[arg(long)]
    pub no_channels_last: bool,
    /// Compute the photometric losses with libtorch's ops instead of the fused CPU pass
    /// `groco train` uses (`train.fused_photometric`).
    #[arg(long)]
    pub no_fused_photometric: bool,
}

#[derive(Args)]
pub struct BenchSynthArgs {
    #[arg(long, default_value_t = 1242)]
    pub width: usize,
    #[arg(long, default_value_t = 375)]
    pub height: usize,
    #[arg(long, default_value_t = 20)]
    pub iters: usize,
    /// Also time the LiDAR scan (64 beams x 4000 columns).
    #[arg(long)]
    pub lidar: bool,
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of the timed drive (its road, buildings and cars), as `groco synth --seed`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// World style of the timed drive (classic = the original look).
    #[arg(long, value_enum, default_value_t = StyleArg::Varied)]
    pub style: StyleArg,
}

/// `--style` of `bench synth`: a [`groco_synth::world::StylePreset`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum StyleArg {
    Classic,
    Varied,
    Harsh,
}

impl StyleArg {
    fn preset(self) -> groco_synth::world::StylePreset {
        use groco_synth::world::StylePreset;
        match self {
            Self::Classic => StylePreset::Classic,
            Self::Varied => StylePreset::Varied,
            Self::Harsh => StylePreset::Harsh,
        }
    }
}

#[derive(Args)]
pub struct BenchGroundArgs {
    #[arg(long)]
    pub calib: PathBuf,
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    #[arg(long, default_value_t = 192)]
    pub height: usize,
    #[arg(long, default_value_t = 200)]
    pub iters: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Args)]
pub struct BenchGtArgs {
    #[arg(long)]
    pub calib: PathBuf,
    #[arg(long)]
    pub velo: PathBuf,
    #[arg(long)]
    pub vel_depth: bool,
    #[arg(long, default_value_t = 50)]
    pub iters: usize,
    /// Time the projection alone (calibration and scan read once, outside the timing).
    #[arg(long)]
    pub projection_only: bool,
    /// Native image size W H for an object-format calibration.
    #[arg(long, num_args = 2, value_names = ["W", "H"])]
    pub native_size: Option<Vec<usize>>,
}

/// Median wall time in milliseconds of `iters` calls after `iters/10 + 1` warm-up calls.
fn time_ms(iters: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..iters / 10 + 1 {
        f();
    }
    let mut t: Vec<f64> = (0..iters.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Ground(a) => {
            if let Some(n) = a.threads {
                rayon::ThreadPoolBuilder::new().num_threads(n).build_global().ok();
            }
            let calib = KittiCalib::load(&a.calib)?;
            let size = calib.native_size(2, None)?;
            let k_net = calib.camera(2, size, GROCO_GROUND_OFFSET_BELOW_LIDAR_M)?.intrinsics_at(
                a.width,
                a.height,
                PixelAlignment::Groco,
            );
            // Includes the per-sample matrix work GroCo does (inverse, product) and the render.
            let ms = time_ms(a.iters, || {
                let camera = calib.camera(2, size, GROCO_GROUND_OFFSET_BELOW_LIDAR_M).unwrap();
                std::hint::black_box(camera.ground_prior(&k_net, &Matrix3::identity(), &GroundOptions::default()));
            });
            println!("ground prior {}x{}: threads={}", a.width, a.height, rayon::current_num_threads());
            println!("median_ms={ms:.4}");
        }
        BenchCommand::Synth(a) => {
            if let Some(n) = a.threads {
                rayon::ThreadPoolBuilder::new().num_threads(n).build_global().ok();
            }
            let mut rig = groco_synth::rig::Preset::Kitti.rig();
            rig.intrinsics = rig.intrinsics.resized(a.width, a.height, PixelAlignment::Groco);
            let started = std::time::Instant::now();
            let drive = groco_synth::world::Drive::generate(&groco_synth::world::DriveParams {
                seed: a.seed,
                frames: 64,
                style: a.style.preset().style(),
                ..Default::default()
            });
            let generate_ms = started.elapsed().as_secs_f64() * 1e3;
            let mut f = 0usize;
            let ms = time_ms(a.iters, || {
                f = (f + 1) % 64;
                let pose = drive.world_from_vehicle(f) * rig.vehicle_from_cam(2);
                std::hint::black_box(drive.render(f, &pose, &rig.intrinsics));
            });
            if a.lidar {
                let spec = groco_synth::lidar::LidarSpec::default();
                let lms = time_ms(a.iters.max(3) / 3, || {
                    f = (f + 1) % 64;
                    let pose = drive.world_from_vehicle(f) * rig.vehicle_from_velodyne();
                    std::hint::black_box(groco_synth::lidar::scan(&drive, f, &pose, &spec));
                });
                println!("lidar scan: {lms:.2} ms");
            }
            println!(
                "synthetic frame {}x{} (image + dense depth + classes), seed={}, style={}, threads={}",
                a.width,
                a.height,
                a.seed,
                a.style,
                rayon::current_num_threads()
            );
            println!("drive generation (64 frames): {generate_ms:.1} ms");
            println!("median_ms={ms:.3}");
        }
        BenchCommand::TrainStep(a) => bench_train_step(&a)?,
        BenchCommand::Train(a) => bench_train(&a)?,
        BenchCommand::Infer(a) => bench_infer(&a)?,
        BenchCommand::Allreduce(a) => crate::bench_allreduce::run(&a)?,
        BenchCommand::Gt(a) => {
            let calib = KittiCalib::load(&a.calib)?;
            let size = calib.native_size(2, a.native_size.as_deref().map(|v| (v[0], v[1])))?;
            let src = if a.vel_depth { DepthSource::VelodyneX } else { DepthSource::CameraZ };
            let points = read_velodyne(&a.velo)?;
            let ms = if a.projection_only {
                time_ms(a.iters, || {
                    std::hint::black_box(
                        velodyne_depth_map(&calib, &points, 2, size, GtMode::Monodepth2, src).unwrap(),
                    );
                })
            } else {
                // Includes reading the calibration and the scan, as Monodepth2's generate_depth_map does.
                time_ms(a.iters, || {
                    let calib = KittiCalib::load(&a.calib).unwrap();
                    let pts = read_velodyne(&a.velo).unwrap();
                    std::hint::black_box(velodyne_depth_map(&calib, &pts, 2, size, GtMode::Monodepth2, src).unwrap());
                })
            };
            let what = if a.projection_only { "projection only" } else { "including file reads" };
            println!("velodyne projection (monodepth2 mode, {}x{}, {what})", size.0, size.1);
            println!("median_ms={ms:.4}");
        }
    }
    Ok(())
}

/// KITTI-like intrinsics at `width`×`height`: Monodepth2's normalised KITTI matrix
/// (fx = 0.58·W, fy = 1.92·H, principal point at the centre).
fn kitti_like_intrinsics(width: usize, height: usize) -> Result<groco_core::Intrinsics> {
    let (w, h) = (width as f64, height as f64);
    Ok(groco_core::Intrinsics::new(0.58 * w, 1.92 * h, 0.5 * w, 0.5 * h, width, height)?)
}

/// The ground prior `B×1×H×W` (metres) of a level camera 1.65 m above a flat road with KITTI-like
/// intrinsics: 0 above the horizon and beyond 100 m (GroCo's maximum), the same for every sample.
fn flat_ground_m(b: usize, h: usize, w: usize, device: tch::Device) -> Result<tch::Tensor> {
    let k = kitti_like_intrinsics(w, h)?;
    let plane = GroundPlane::new(nalgebra::Vector3::new(0.0, 1.0, 0.0), GROCO_GROUND_OFFSET_BELOW_LIDAR_M)?;
    let camera = Camera::with_plane(k, plane);
    let g = camera.ground_prior(
        &k,
        &Matrix3::identity(),
        &GroundOptions { max_depth_m: Some(GROCO_MAX_DEPTH_M), flip: false },
    );
    let (bi, hi, wi) = (b as i64, h as i64, w as i64);
    Ok(tch::Tensor::from_slice(&g.data_m).view([1, 1, hi, wi]).repeat([bi, 1, 1, 1]).to_device(device))
}

/// A synthetic training batch: random frames in [0, 1] for offsets 0, −1, +1, the flat-ground
/// prior of a level camera 1.65 m above the road (0 above the horizon and beyond 100 m),
/// KITTI-like intrinsics and τ = 0.25.
fn synthetic_batch(b: usize, h: usize, w: usize, device: tch::Device) -> Result<groco_train::model::ModelBatch> {
    use tch::{Kind, Tensor};
    let k = kitti_like_intrinsics(w, h)?;
    let ground_m = flat_ground_m(b, h, w, device)?;
    let (bi, hi, wi) = (b as i64, h as i64, w as i64);
    let opts = (Kind::Float, device);
    let frame_offsets = vec![0, -1, 1];
    let images: Vec<Tensor> = frame_offsets.iter().map(|_| Tensor::rand([bi, 3, hi, wi], opts)).collect();
    // Colour jitter is data loading, outside the step: the "augmented" frames are a brightness change.
    let images_aug = images.iter().map(|t| (t * 1.05).clamp(0.0, 1.0)).collect();
    let ks = vec![k; b];
    Ok(groco_train::model::ModelBatch {
        frame_offsets,
        images,
        images_aug,
        ground_m,
        k: groco_nn::geometry::intrinsics_tensor(&ks, opts)?,
        inv_k: groco_nn::geometry::inv_intrinsics_tensor(&ks, opts)?,
        tau: Tensor::full([bi], 0.25, opts),
    })
}

/// Waits for the queued kernels of `device` (a no-op on the CPU), so that wall times are complete.
fn sync_device(device: tch::Device) {
    if let tch::Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// Median, mean and minimum of `t` (non-empty).
fn stats_ms(t: &[f64]) -> (f64, f64, f64) {
    let mut s = t.to_vec();
    s.sort_by(f64::total_cmp);
    let median = if s.len() % 2 == 1 { s[s.len() / 2] } else { 0.5 * (s[s.len() / 2 - 1] + s[s.len() / 2]) };
    (median, s.iter().sum::<f64>() / s.len() as f64, s[0])
}

/// The benchmarked model, freshly initialised (seed 0) after the shared argument checks, with the
/// libtorch thread count set: what `train-step` and `infer` both time.
#[allow(clippy::too_many_arguments)]
fn bench_model(
    encoder: EncoderArg,
    model: ModelArg,
    height: usize,
    width: usize,
    batch: usize,
    iters: usize,
    width_mult: f64,
    device: &DeviceArg,
    threads: Option<usize>,
) -> Result<(groco_train::Model, tch::Device)> {
    use groco_train::config::{LossConfig, ModelConfig};
    check_net_args(height, width, batch, iters, width_mult)?;
    let (encoder, kind) = (encoder.name(), model.kind());
    let device = device.resolve()?;
    if let Some(n) = threads {
        tch::set_num_threads(n as i32);
    }
    tch::manual_seed(0);
    let model_cfg = ModelConfig { kind, encoder, width_mult, ..ModelConfig::default() };
    Ok((groco_train::Model::new(&model_cfg, &LossConfig::default(), GROCO_MAX_DEPTH_M, device)?, device))
}

/// `groco bench train-step`: warmed-up wall time of the trainer's step
/// (`Model::step_loss` + `backward` + `Adam::step`), exactly as `groco_train::trainer` runs it.
fn bench_train(a: &BenchTrainArgs) -> Result<()> {
    if a.steps <= groco_train::trainer::TIMING_WARMUP_STEPS as u64 {
        anyhow::bail!(
            "--steps {} leaves nothing to time (the first {} are warm-up)",
            a.steps,
            groco_train::trainer::TIMING_WARMUP_STEPS
        );
    }
    if let Some(n) = a.nproc_per_node.filter(|&n| n > 1) {
        let args: Vec<std::ffi::OsString> = std::env::args_os().skip(1).collect();
        return crate::launch::run(n as usize, None, &args);
    }
    let launch = groco_train::distributed::LaunchEnv::from_process(false)?;
    let (rank, world) = launch.as_ref().map_or((0, 1), |l| (l.rank, l.world_size));
    let (mut config, data_root, split_dir, device) = a.source.load()?;
    config.train.max_steps = Some(a.steps);
    if let Some(w) = a.workers {
        config.train.workers = w;
    }
    if a.no_cache {
        config.data.dataset.cache_images = false;
    }
    // Only the steps: no validation, checkpoints, images; θ initialisation kept (it is setup).
    config.data.val_split = String::new();
    config.train.val_every = 0;
    config.train.checkpoint_every = 0;
    config.train.image_every = 0;
    let tmp = tempfile::tempdir().context("cannot create a temporary run directory")?;
    let opts = groco_train::TrainOptions {
        config: config.clone(),
        data_root,
        split_dir,
        out_dir: tmp.path().join("run"),
        resume: false,
        device,
        observer: (rank == 0)
            .then(|| Box::new(crate::train::TrainProgress::new(false)) as Box<dyn groco_train::TrainObserver>),
        time_budget_s: None,
        stop: Some(crate::train::interrupt_flag()),
        launch,
        emulate_world_size: 1,
    };
    let s = groco_train::train(&opts)?;
    if rank > 0 {
        return Ok(());
    }
    let t = s.timing.context("no timed steps")?;
    let threads = tch::get_num_threads();
    println!(
        "train end to end {:?} {:?} width_mult {} batch {} {}x{}: {} timed steps, threads={threads}, workers={}, cache={}",
        config.model.kind,
        config.model.encoder,
        config.model.width_mult,
        t.batch_size,
        config.data.dataset.height,
        config.data.dataset.width,
        t.steps,
        config.train.workers,
        config.data.dataset.cache_images
    );
    println!(
        "mean {:.1} ms/step, {:.2} examples/s, median data wait {:.1} ms",
        t.mean_step_ms, t.examples_per_s, t.median_data_wait_ms
    );
    let mut json = serde_json::to_value(&t)?;
    if world > 1 {
        let all = t.examples_per_s * world as f64;
        println!(
            "{world} ranks x batch {}: {all:.2} examples/s over all ranks; collectives median {:.1} ms/step for {:.1} MB of gradients",
            t.batch_size,
            t.median_comm_ms.unwrap_or(f64::NAN),
            t.gradient_bytes.unwrap_or(0) as f64 / 1e6
        );
        json["world_size"] = world.into();
        json["examples_per_s_all_ranks"] = all.into();
    }
    if let Some(path) = &a.json {
        std::fs::write(path, serde_json::to_string_pretty(&json)? + "\n")
            .with_context(|| format!("cannot write --json {}", path.display()))?;
    }
    println!("median_ms={:.3}", t.median_step_ms);
    Ok(())
}

fn bench_train_step(a: &BenchTrainStepArgs) -> Result<()> {
    let (mut model, device) =
        bench_model(a.encoder, a.model, a.height, a.width, a.batch, a.iters, a.width_mult, &a.device, a.threads)?;
    // As `groco train` runs it on the CPU, unless asked not to.
    let channels_last = !a.no_channels_last && device == tch::Device::Cpu;
    if channels_last {
        model.use_channels_last();
    }
    model.fused_photometric = !a.no_fused_photometric;
    let mut adam = groco_train::adam::Adam::new(&[(&model.vs, "", 0)], 0.9, 0.999, 1e-8);
    let batch = synthetic_batch(a.batch, a.height, a.width, device)?;

    // One step as the trainer runs it; returns (forward+losses, backward, adam) milliseconds.
    let mut step = |i: u64| -> Result<[f64; 3]> {
        let t0 = Instant::now();
        adam.zero_grad();
        let (loss, terms, _) = model.step_loss(&batch, i, true)?;
        if let Some((term, v)) = terms.first_non_finite() {
            anyhow::bail!("loss term {term} is {v} at benchmark step {i}");
        }
        if a.breakdown {
            sync_device(device);
        }
        let t1 = Instant::now();
        loss.backward();
        if a.breakdown {
            sync_device(device);
        }
        let t2 = Instant::now();
        adam.step();
        sync_device(device);
        let t3 = Instant::now();
        let ms = |x: Instant, y: Instant| (y - x).as_secs_f64() * 1e3;
        Ok([ms(t0, t1), ms(t1, t2), ms(t2, t3)])
    };
    for i in 0..a.warmup {
        step(i as u64)?;
    }
    let mut total = Vec::with_capacity(a.iters);
    let mut phases: [Vec<f64>; 3] = Default::default();
    for i in 0..a.iters {
        let p = step((a.warmup + i) as u64)?;
        let t: f64 = p.iter().sum();
        if a.breakdown {
            println!("iter {i}: {t:.2} ms (forward+losses {:.2}, backward {:.2}, adam {:.2})", p[0], p[1], p[2]);
        } else {
            println!("iter {i}: {t:.2} ms");
        }
        total.push(t);
        for (v, x) in phases.iter_mut().zip(p) {
            v.push(x);
        }
    }
    let (median, mean, min) = stats_ms(&total);
    let threads = tch::get_num_threads();
    println!(
        "train step {} {} width_mult {} batch {} {}x{} on {:?}, threads={threads}, {} parameter tensors, {}, {}",
        a.model,
        a.encoder,
        a.width_mult,
        a.batch,
        a.height,
        a.width,
        device,
        adam.num_params(),
        if channels_last { "channels-last" } else { "NCHW" },
        if a.no_fused_photometric { "libtorch photometric ops" } else { "fused photometric loss" },
    );
    if a.breakdown {
        let m: Vec<f64> = phases.iter().map(|v| stats_ms(v).0).collect();
        println!("median phases: forward+losses {:.2} ms, backward {:.2} ms, adam {:.2} ms", m[0], m[1], m[2]);
    }
    if let Some(path) = &a.json {
        let j = serde_json::json!({
            "median_ms": median, "mean_ms": mean, "min_ms": min, "iters": a.iters, "batch": a.batch,
            "height": a.height, "width": a.width, "encoder": a.encoder.to_string(), "threads": threads,
            "device": a.device.as_str(), "channels_last": channels_last,
            "fused_photometric": !a.no_fused_photometric,
        });
        std::fs::write(path, serde_json::to_string_pretty(&j)? + "\n")
            .with_context(|| format!("cannot write --json {}", path.display()))?;
    }
    println!("median_ms={median:.3}");
    Ok(())
}

/// The checks the network benchmarks share: H and W positive multiples of 32, batch and
/// iterations ≥ 1, a positive width multiplier.
fn check_net_args(height: usize, width: usize, batch: usize, iters: usize, width_mult: f64) -> Result<()> {
    crate::common::check_network_size(width, height)?;
    if batch == 0 || iters == 0 {
        anyhow::bail!("--batch and --iters must be at least 1 (got batch {batch}, iters {iters})");
    }
    if !(width_mult.is_finite() && width_mult > 0.0) {
        anyhow::bail!("--width-mult must be positive and finite, got {width_mult}");
    }
    Ok(())
}

/// Trainable parameters of the depth network of `model` (its VarStore minus the pose network under
/// `pose_encoder.` / `pose.`; BN running statistics excluded), as PyTorch's `parameters()` counts them.
fn depth_net_parameter_count(model: &groco_train::Model) -> i64 {
    model
        .vs
        .variables()
        .iter()
        .filter(|(name, t)| !name.starts_with("pose_encoder.") && !name.starts_with("pose.") && t.requires_grad())
        .map(|(_, t)| t.numel() as i64)
        .sum()
}

/// `groco bench infer`: warmed-up wall time of one inference forward of the depth network exactly as
/// `groco eval` / `groco infer` run it (`Model::predict`: eval mode, no grad, fused with the ground
/// prior, clipped to [0.1, 100] m) on a synthetic batch (random RGB, the level-camera flat-ground prior).
fn bench_infer(a: &BenchInferArgs) -> Result<()> {
    use groco_nn::depth_net::{DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
    use tch::{Kind, Tensor};
    let (mut model, device) =
        bench_model(a.encoder, a.model, a.height, a.width, a.batch, a.iters, a.width_mult, &a.device, a.threads)?;
    let parameters = depth_net_parameter_count(&model);
    let (b, h, w) = (a.batch as i64, a.height as i64, a.width as i64);
    let rgb = Tensor::rand([b, 3, h, w], (Kind::Float, device));
    let ground_m = flat_ground_m(a.batch, a.height, a.width, device)?;
    // As `groco eval` / `groco infer` run it (channels-last weights and inputs), unless asked not to.
    if !a.no_channels_last {
        model.prepare_for_inference_with(!a.no_prepack);
    }

    // One forward as eval/infer run it, completed on the device; returns its milliseconds.
    let forward = || -> Result<f64> {
        let t0 = Instant::now();
        let (depth_m, _) = model.predict(&rgb, &ground_m, DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M)?;
        sync_device(device);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        if depth_m.size() != [b, 1, h, w] {
            anyhow::bail!("predicted depth has shape {:?}, expected [{b}, 1, {h}, {w}]", depth_m.size());
        }
        Ok(ms)
    };
    for _ in 0..a.warmup {
        forward()?;
    }
    let mut total = Vec::with_capacity(a.iters);
    for i in 0..a.iters {
        let t = forward()?;
        println!("iter {i}: {t:.2} ms");
        total.push(t);
    }
    let (median, mean, min) = stats_ms(&total);
    let threads = tch::get_num_threads();
    let images_per_s = a.batch as f64 * 1e3 / median;
    println!(
        "infer {} {} width_mult {} batch {} {}x{} on {:?}, threads={threads}, {parameters} depth-network parameters, \
         {images_per_s:.2} images/s",
        a.model, a.encoder, a.width_mult, a.batch, a.height, a.width, device,
    );
    if let Some(path) = &a.json {
        let j = serde_json::json!({
            "median_ms": median, "mean_ms": mean, "min_ms": min, "images_per_s": images_per_s,
            "iters": a.iters, "warmup": a.warmup, "batch": a.batch, "height": a.height, "width": a.width,
            "encoder": a.encoder.to_string(), "model": a.model.to_string(), "width_mult": a.width_mult, "threads": threads,
            "device": a.device.as_str(), "parameters": parameters, "channels_last": !a.no_channels_last,
            "prepacked": !a.no_channels_last && !a.no_prepack,
        });
        std::fs::write(path, serde_json::to_string_pretty(&j)? + "\n")
            .with_context(|| format!("cannot write --json {}", path.display()))?;
    }
    println!("median_ms={median:.3}");
    Ok(())
}
