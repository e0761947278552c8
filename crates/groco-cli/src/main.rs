//! `groco`: metric self-supervised monocular depth (GroCo) — command-line entry point.

mod bench;
mod bench_allreduce;
mod common;
mod curves;
mod ddad_export;
mod demo;
mod device;
mod eval;
mod eval_depth;
mod export;
mod ground;
mod gt;
mod import;
mod import_weights;
mod infer;
mod infer_stream;
mod launch;
mod logger;
mod synth;
mod train;
mod transfer;

use clap::{Parser, Subcommand};

/// mimalloc keeps freed multi-megabyte buffers (depth maps, scans) for reuse instead of returning
/// them to the OS: glibc's mmap/munmap of each map cost more page faults than the projection itself.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(name = "groco", version, about = "Metric monocular depth from camera height (GroCo, ECCV 2024)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Compute the ground-depth prior G (metres, 0 = no ground) of a KITTI calibration or camera.toml.
    Ground(ground::GroundArgs),
    /// Project a Velodyne scan into a depth map, or export GT depth maps for a split.
    Gt(gt::GtArgs),
    /// Generate the built-in synthetic driving world in KITTI raw layout (images, dense GT, LiDAR, splits).
    Synth(synth::SynthArgs),
    /// Train GroCo (or the monodepth2 baseline) self-supervised from monocular video.
    Train(train::TrainArgs),
    /// Evaluate a trained model: KITTI protocols (eigen, eigen_benchmark, dense), rotations, DDAD.
    Eval(eval::EvalArgs),
    /// Metric depth for your images from your camera (camera.toml) or a KITTI calibration.
    Infer(infer::InferArgs),
    /// Evaluate predicted depth maps (.npy) against GT (.npy or KITTI PNG).
    EvalDepth(eval_depth::EvalDepthArgs),
    /// The transfer protocol: a model on its training world, on unseen worlds of other styles and
    /// cameras, and on the real KITTI frame; attention against the true ground, with pictures.
    Transfer(transfer::TransferArgs),
    /// Export a trained model for deployment: ONNX, TorchScript or GroCo's PyTorch .pth layout.
    Export(export::ExportArgs),
    /// Draw the learning curves of a training run as a PNG.
    Curves(curves::CurvesArgs),
    /// Turn a recording (videos or frame folders) and its calibration into a training set.
    Import(import::ImportArgs),
    /// Convert released GroCo / Monodepth2 PyTorch weights (.pth) into a groco checkpoint.
    ImportWeights(import_weights::ImportWeightsArgs),
    /// Export DDAD (DGP layout) cameras as a KITTI-raw-layout tree for training and evaluation.
    DdadExport(ddad_export::DdadExportArgs),
    /// Time groco's kernels (prints `median_ms=...` last).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Run the demo: train GroCo and the monodepth2 baseline on a synthetic world and compare (~25 min).
    Demo(demo::DemoArgs),
    /// Print versions, libtorch and CUDA availability.
    Info,
}

/// libgomp (libtorch's OpenMP) busy-waits between parallel regions by default, which starves the
/// data loader's threads on the same cores (docs/training.md). It reads OMP_WAIT_POLICY only when
/// it loads, so the commands that run networks set it and re-exec once; the others skip the
/// second start-up.
fn ensure_passive_omp_wait() {
    use std::os::unix::process::CommandExt;
    if std::env::var_os("OMP_WAIT_POLICY").is_some() {
        return;
    }
    let args: Vec<String> = std::env::args().skip(1).take(2).collect();
    let runs_networks = match args.first().map(String::as_str) {
        Some("train" | "demo" | "eval" | "infer" | "transfer" | "export") => true,
        Some("bench") => args.get(1).is_some_and(|c| matches!(c.as_str(), "train" | "train-step" | "infer")),
        _ => false,
    };
    if !runs_networks {
        return;
    }
    let Ok(exe) = std::env::current_exe() else { return };
    let err =
        std::process::Command::new(exe).args(std::env::args_os().skip(1)).env("OMP_WAIT_POLICY", "PASSIVE").exec();
    eprintln!("warning: could not re-exec with OMP_WAIT_POLICY=PASSIVE ({err}); continuing");
}

fn main() {
    ensure_passive_omp_wait();
    logger::init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Ground(a) => ground::run(a),
        Command::Gt(a) => gt::run(a),
        Command::EvalDepth(a) => eval_depth::run(a),
        Command::DdadExport(a) => ddad_export::run(a),
        Command::Curves(a) => curves::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Transfer(a) => transfer::run(a),
        Command::Export(a) => export::run(a),
        Command::Import(a) => import::run(a),
        Command::ImportWeights(a) => import_weights::run(a),
        Command::Infer(a) => infer::run(a),
        Command::Bench(c) => bench::run(c),
        Command::Demo(a) => demo::run(a),
        Command::Info => info(),
    };
    if let Err(e) = result {
        eprintln!("error: {}", error_chain(&e));
        std::process::exit(1);
    }
}

/// The error and its causes, `: `-separated, leaving out a cause whose text the message already
/// contains (many errors show their source in their own message; `{:#}` would print it twice).
fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

fn info() -> anyhow::Result<()> {
    let t = groco_nn::libtorch_info();
    println!("groco {}", env!("CARGO_PKG_VERSION"));
    println!("libtorch {}", t.version);
    println!("cuda available: {} ({} devices)", t.cuda_available, t.cuda_device_count);
    if let Some(e) = &t.cuda_backend_error {
        println!("cuda backend: {e}");
    }
    println!("threads: {}", t.num_threads);
    Ok(())
}
