//! `groco bench infer` and `groco bench train`: output convention (`median_ms=` last), JSON fields,
//! parameter count and errors.

use std::process::{Command, Output};

use groco_nn::depth_net::{DepthNet, DepthNetConfig};
use groco_nn::resnet::ResnetDepth;

fn groco(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groco")).args(args).output().expect("running groco")
}

fn ok(args: &[&str]) -> String {
    let o = groco(args);
    assert!(o.status.success(), "groco {args:?} failed:\n{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The value of the last stdout line, which must be `median_ms=<positive float>`.
fn last_median_ms(stdout: &str) -> f64 {
    let last = stdout.lines().last().expect("some output");
    let v: f64 = last.strip_prefix("median_ms=").unwrap_or_else(|| panic!("last line {last:?}")).parse().unwrap();
    assert!(v.is_finite() && v > 0.0, "{last}");
    v
}

/// Trainable parameters of a freshly built groco-nn DepthNet of `cfg` (independent of the bench's count).
fn depth_net_parameters(cfg: &DepthNetConfig) -> i64 {
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    DepthNet::new(&vs.root(), cfg).unwrap();
    groco_nn::weights::count_parameters(&vs)
}

const SMALL: [&str; 14] = [
    "bench",
    "infer",
    "--encoder",
    "resnet18",
    "--width-mult",
    "0.25",
    "--batch",
    "2",
    "--height",
    "64",
    "--width",
    "128",
    "--iters",
    "2",
];

#[test]
fn bench_infer_prints_median_last_and_writes_json() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("infer.json");
    let mut args = SMALL.to_vec();
    args.extend(["--warmup", "1", "--threads", "1", "--json", json.to_str().unwrap()]);
    let out = ok(&args);
    let median = last_median_ms(&out);
    assert_eq!(out.lines().filter(|l| l.starts_with("iter ")).count(), 2, "{out}");

    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(j["batch"], 2);
    assert_eq!(j["height"], 64);
    assert_eq!(j["width"], 128);
    assert_eq!(j["iters"], 2);
    assert_eq!(j["warmup"], 1);
    assert_eq!(j["threads"], 1);
    assert_eq!(j["encoder"], "resnet18");
    assert_eq!(j["model"], "groco");
    assert_eq!(j["device"], "cpu");
    assert_eq!(j["width_mult"], 0.25);
    assert_eq!(j["channels_last"], true);
    assert_eq!(j["prepacked"], true);
    let jm = j["median_ms"].as_f64().unwrap();
    assert!((jm - median).abs() < 1e-3, "json {jm} vs printed {median}");
    let (mean, min) = (j["mean_ms"].as_f64().unwrap(), j["min_ms"].as_f64().unwrap());
    assert!(min > 0.0 && min <= jm && min <= mean, "min {min} median {jm} mean {mean}");
    assert!((j["images_per_s"].as_f64().unwrap() - 2e3 / jm).abs() < 1e-9);

    let expected = depth_net_parameters(&DepthNetConfig::groco(ResnetDepth::R18, 0.25));
    // = the PyTorch count: `.venv/bin/python tools/ref/infer_ref.py --encoder resnet18 --width-mult 0.25
    //   --check-params --iters 1 --height 64 --width 128` prints 2448086.
    assert_eq!(expected, 2_448_086);
    assert_eq!(j["parameters"], expected);
    assert!(out.contains(&format!("{expected} depth-network parameters")), "{out}");
}

#[test]
fn bench_infer_monodepth2_runs() {
    let mut args = SMALL.to_vec();
    args.extend(["--warmup", "0", "--model", "monodepth2"]);
    args.push("--no-prepack");
    let out = ok(&args);
    last_median_ms(&out);
    let expected = depth_net_parameters(&DepthNetConfig::monodepth2(ResnetDepth::R18, 0.25));
    // PyTorch: `infer_ref.py --model monodepth2 --encoder resnet18 --width-mult 0.25 --check-params` → 2375652.
    assert_eq!(expected, 2_375_652);
    assert!(out.contains("infer monodepth2 resnet18"), "{out}");
    assert!(out.contains(&format!("{expected} depth-network parameters")), "{out}");
}

#[test]
fn bench_infer_rejects_unknown_encoder() {
    let o = groco(&["bench", "infer", "--encoder", "resnet99", "--iters", "1"]);
    assert!(!o.status.success(), "resnet99 should fail");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("resnet99"), "{err}");
    assert!(o.stdout.is_empty(), "nothing timed: {}", String::from_utf8_lossy(&o.stdout));
}

/// `groco bench train`: the trainer's own loop on a tiny world; the first 5 steps are warm-up.
#[test]
fn bench_train_times_the_trainer_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let world = dir.path().join("world");
    let w = world.to_str().unwrap();
    ok(&["synth", "--out", w, "--drives", "2", "--frames", "6", "--width", "320", "--height", "96"]);
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/overfit.toml");
    let json = dir.path().join("train.json");
    let args = ["bench", "train", "--config", config, "--data", w, "--threads", "1", "--json", json.to_str().unwrap()];
    let mut a = args.to_vec();
    a.extend(["--steps", "8"]);
    let out = ok(&a);
    let median = last_median_ms(&out);
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(j["steps"], 3, "8 steps minus 5 warm-up: {j}");
    assert_eq!(j["batch_size"], 2, "overfit.toml's batch: {j}");
    assert!((j["median_step_ms"].as_f64().unwrap() - median).abs() < 1e-3, "{j} vs {median}");
    let (mean, eps) = (j["mean_step_ms"].as_f64().unwrap(), j["examples_per_s"].as_f64().unwrap());
    assert!((eps * mean / 1e3 - 2.0).abs() < 1e-9, "examples/s = batch / mean step: {j}");
    assert!(j["median_data_wait_ms"].as_f64().unwrap() >= 0.0 && j["median_data_wait_ms"].as_f64().unwrap() <= median);
    // Nothing left to time, and a data root that is not there, are named.
    let mut a = args.to_vec();
    a.extend(["--steps", "5"]);
    let o = groco(&a);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("warm-up"));
    let missing = dir.path().join("no_world");
    let o = groco(&["bench", "train", "--config", config, "--data", missing.to_str().unwrap()]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("no_world"));
}
