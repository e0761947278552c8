//! Data-parallel `groco train` (issue 20), two ranks with Gloo on 127.0.0.1: the ranks end with
//! identical parameters, equal to one process that averages the two shards' gradients; rank 0
//! alone writes; resume with the same and with another world size; a killed or hung rank stops the
//! other with an error naming it; bad launch variables are clear errors.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{f32_tensors, s, Running};

/// A 2-drive x 20-frame synthetic world at 320x96 in `dir/world` (36 training lines).
fn world(dir: &Path) -> PathBuf {
    let w = dir.join("world");
    let o = common::groco(&[
        "synth",
        "--out",
        s(&w),
        "--drives",
        "2",
        "--frames",
        "20",
        "--width",
        "320",
        "--height",
        "96",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    w
}

/// A tiny GroCo (1/8-width ResNet-18, one scale, 64x128, batch 2 per rank, one thread, no
/// validation); `train` adds lines to `[train]`.
fn config(dir: &Path, train: &str) -> PathBuf {
    let p = dir.join("tiny.toml");
    let text = format!(
        "[model]\nkind = \"groco\"\nencoder = \"resnet18\"\nwidth_mult = 0.125\npose_width_mult = 0.125\n\
         theta_init = 3.0\ntranslation_scale = 1.0\n\n[loss]\nscales = 1\n\n[optim]\nlr = 5e-4\n\n\
         [train]\nmax_steps = 4\nbatch_size = 2\nworkers = 1\nlog_every = 1\nthreads = 1\ncheckpoint_every = 0\n{train}\n\n\
         [data]\nval_split = \"\"\n\n[data.dataset]\nheight = 64\nwidth = 128\nflip_prob = 0.0\njitter = {{ prob = 0.0 }}\n"
    );
    std::fs::write(&p, text).unwrap();
    p
}

fn train_args<'a>(cfg: &'a Path, world: &'a Path, run: &'a Path, steps: &'a str) -> Vec<&'a str> {
    vec!["train", "--config", s(cfg), "--data", s(world), "--out", s(run), "--max-steps", steps, "--no-progress"]
}

fn run_ok(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_groco")).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "groco {args:?} failed:\n{err}");
    err
}

/// The largest absolute difference between the float tensors of two weights files.
fn max_diff(a: &Path, b: &Path) -> f32 {
    let (a, b) = (f32_tensors(a), f32_tensors(b));
    assert_eq!(a.len(), b.len());
    let b: std::collections::HashMap<_, _> = b.into_iter().collect();
    a.iter()
        .flat_map(|(k, va)| va.iter().zip(&b[k]).map(|(x, y)| (x - y).abs()).collect::<Vec<_>>())
        .fold(0.0, f32::max)
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind(("127.0.0.1", 0)).unwrap().local_addr().unwrap().port()
}

/// torchrun's variables for `rank` of `world` at 127.0.0.1:`port`.
fn rank_env(rank: usize, world: usize, port: u16) -> Vec<(String, String)> {
    vec![
        ("RANK".into(), rank.to_string()),
        ("LOCAL_RANK".into(), rank.to_string()),
        ("WORLD_SIZE".into(), world.to_string()),
        ("MASTER_ADDR".into(), "127.0.0.1".into()),
        ("MASTER_PORT".into(), port.to_string()),
    ]
}

fn start_rank(args: &[&str], env: &[(String, String)]) -> Running {
    let env: Vec<(&str, &str)> = env.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
    Running::start_with_env(args, &env)
}

#[test]
fn two_ranks_keep_identical_parameters_equal_to_one_process_averaging_both_shards() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = config(dir.path(), "");
    let (two, one, plain) = (dir.path().join("two"), dir.path().join("one"), dir.path().join("plain"));
    let mut a = train_args(&cfg, &w, &two, "4");
    a.extend(["--nproc-per-node", "2"]);
    run_ok(&a);
    let summary = json(&two.join("summary.json"));
    assert_eq!(summary["replicas"]["world_size"], 2);
    assert_eq!(summary["replicas"]["identical"], true, "the ranks' parameters differ: {summary}");
    let state = json(&two.join("checkpoints/step_00000004/state.json"));
    assert_eq!((state["world_size"].as_u64(), state["samples_in_epoch"].as_u64()), (Some(2), Some(16)));

    // The reference: one process computing both ranks' shards and averaging their gradients.
    let mut b = train_args(&cfg, &w, &one, "4");
    b.extend(["--emulate-ranks", "2"]);
    run_ok(&b);
    let d = max_diff(&two.join("weights.safetensors"), &one.join("weights.safetensors"));
    eprintln!("2 ranks vs one process averaging the 2 shards: max |Δw| = {d:e}");
    assert!(d <= 1e-6, "max |Δw| = {d}");

    // And the test can fail: one rank alone (its shard only, batch 2) ends elsewhere.
    run_ok(&train_args(&cfg, &w, &plain, "4"));
    let d = max_diff(&two.join("weights.safetensors"), &plain.join("weights.safetensors"));
    assert!(d > 1e-4, "one process training alone matches the 2-rank run: max |Δw| = {d}");
}

#[test]
fn rank_0_alone_writes_and_torchrun_variables_start_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = config(dir.path(), "");
    let port = free_port();
    let (run0, run1) = (dir.path().join("run0"), dir.path().join("run1"));
    let r0 = start_rank(&train_args(&cfg, &w, &run0, "2"), &rank_env(0, 2, port));
    // Rank 1 is told another --out: it must not create it.
    let r1 = start_rank(&train_args(&cfg, &w, &run1, "2"), &rank_env(1, 2, port));
    let (s0, out0, err0) = r0.finish();
    let (s1, out1, err1) = r1.finish();
    assert!(s0.success() && s1.success(), "rank 0: {err0}\nrank 1: {err1}");
    assert!(run0.join("weights.safetensors").is_file());
    assert!(!run1.exists(), "rank 1 wrote {}", run1.display());
    assert!(out0.contains("done after 2 steps"), "{out0}");
    assert!(out1.trim().is_empty(), "rank 1 printed: {out1}");
}

#[test]
fn resume_continues_bit_for_bit_and_with_another_world_size_at_the_right_sample() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = config(dir.path(), "");
    let (straight, resumed) = (dir.path().join("straight"), dir.path().join("resumed"));
    let ranks2 = ["--nproc-per-node", "2"];
    let mut a = train_args(&cfg, &w, &straight, "5");
    a.extend(ranks2);
    run_ok(&a);
    let mut b = train_args(&cfg, &w, &resumed, "3");
    b.extend(ranks2);
    run_ok(&b);
    let at3 = json(&resumed.join("checkpoints/step_00000003/state.json"));
    assert_eq!(at3["samples_in_epoch"], 12);
    let one_rank = dir.path().join("one_rank");
    copy_dir(&resumed, &one_rank);
    let mut c = train_args(&cfg, &w, &resumed, "5");
    c.extend(ranks2);
    c.push("--resume");
    run_ok(&c);
    let d = max_diff(&straight.join("weights.safetensors"), &resumed.join("weights.safetensors"));
    assert_eq!(d, 0.0, "3 + 2 resumed steps differ from 5 straight ones");

    // The 2-rank checkpoint resumed by one process: it goes on from sample 12 of the epoch.
    let mut e = train_args(&cfg, &w, &one_rank, "4");
    e.push("--resume");
    run_ok(&e);
    let at4 = json(&one_rank.join("checkpoints/step_00000004/state.json"));
    assert_eq!((at4["world_size"].as_u64(), at4["samples_in_epoch"].as_u64()), (Some(1), Some(14)), "{at4}");
    assert_eq!(at4["epoch"], at3["epoch"]);
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else if e.file_name() != ".lock" {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// Two ranks started by hand (torchrun's variables) on a long run with `timeout_s`, once rank 0
/// has logged step 3.
fn two_ranks_at_step_3(dir: &Path, timeout_s: u32) -> (Running, Running) {
    let w = world(dir);
    let cfg = config(dir, &format!("distributed_timeout_s = {timeout_s}"));
    let port = free_port();
    let run = dir.join("run");
    let mut r0 = start_rank(&train_args(&cfg, &w, &run, "100000"), &rank_env(0, 2, port));
    let r1 = start_rank(&train_args(&cfg, &w, &run, "100000"), &rank_env(1, 2, port));
    r0.wait_for("step 3/");
    (r0, r1)
}

#[test]
fn a_killed_rank_makes_the_other_stop_with_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let (r0, r1) = two_ranks_at_step_3(dir.path(), 20);
    r1.signal(libc::SIGKILL);
    let t0 = Instant::now();
    let (status, _, err) = r0.finish();
    let _ = r1.finish();
    assert!(!status.success(), "rank 0 succeeded after its peer was killed:\n{err}");
    assert!(t0.elapsed() < Duration::from_secs(40), "rank 0 took {:?} to stop", t0.elapsed());
    assert!(err.contains("rank 0 of 2") && err.contains("rank 1 had finished"), "{err}");
}

#[test]
fn a_hung_rank_makes_the_other_stop_within_the_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let (r0, r1) = two_ranks_at_step_3(dir.path(), 4);
    r1.signal(libc::SIGSTOP);
    let t0 = Instant::now();
    let (status, _, err) = r0.finish();
    r1.signal(libc::SIGKILL);
    let _ = r1.finish();
    assert!(!status.success(), "rank 0 succeeded with its peer stopped:\n{err}");
    assert!(t0.elapsed() < Duration::from_secs(30), "rank 0 took {:?} to stop", t0.elapsed());
    assert!(err.contains("distributed_timeout_s = 4"), "{err}");
}

#[test]
fn bad_launch_variables_are_clear_errors_and_world_size_1_trains_plainly() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = config(dir.path(), "distributed_timeout_s = 3");
    let run = dir.path().join("run");
    let args = train_args(&cfg, &w, &run, "1");
    let fails = |env: &[(String, String)], extra: &[&str]| -> String {
        let mut a = args.clone();
        a.extend(extra);
        let o = Command::new(env!("CARGO_BIN_EXE_groco"))
            .args(&a)
            .envs(env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .output()
            .unwrap();
        assert!(!o.status.success(), "succeeded with {env:?}");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let mut env = rank_env(0, 2, 29500);
    env[4].1 = "http".into();
    let e = fails(&env, &[]);
    assert!(e.contains("MASTER_PORT") && e.contains("http"), "{e}");
    let e = fails(&[], &["--distributed"]);
    assert!(e.contains("WORLD_SIZE"), "{e}");
    let mut env = rank_env(0, 2, 29500);
    env.remove(3);
    let e = fails(&env, &[]);
    assert!(e.contains("MASTER_ADDR"), "{e}");
    // A port in use: rank 0 names it.
    let taken = std::net::TcpListener::bind(("127.0.0.1", 0)).unwrap();
    let port = taken.local_addr().unwrap().port();
    let e = fails(&rank_env(0, 2, port), &[]);
    assert!(e.contains(&format!("127.0.0.1:{port}")), "{e}");
    // Rank 1 with nobody serving: it gives up after the timeout.
    let t0 = Instant::now();
    let e = fails(&rank_env(1, 2, free_port()), &[]);
    assert!(e.contains("could not meet the other ranks"), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());
    assert!(!run.exists(), "a refused start wrote {}", run.display());
    // WORLD_SIZE=1: plain training.
    let o = Command::new(env!("CARGO_BIN_EXE_groco")).args(&args).env("WORLD_SIZE", "1").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(run.join("weights.safetensors").is_file());
}

#[test]
fn a_diverging_run_stops_every_rank_and_leaves_only_finite_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = config(dir.path(), "");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, text.replace("lr = 5e-4", "lr = 1e3").replace("checkpoint_every = 0", "checkpoint_every = 1"))
        .unwrap();
    let run = dir.path().join("run");
    let mut a = train_args(&cfg, &w, &run, "200");
    a.extend(["--nproc-per-node", "2"]);
    let t0 = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_groco")).args(&a).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "a lr of 1e3 must diverge within 200 steps on 2 ranks: {err}");
    assert!(t0.elapsed() < Duration::from_secs(120), "took {:?}", t0.elapsed());
    assert!(err.contains("not finite") || err.contains("is NaN") || err.contains("is inf"), "{err}");
    // Both ranks stopped with an error (the launcher waited for both), each naming the rank.
    assert!(err.matches("error:").count() >= 2, "{err}");
    for e in std::fs::read_dir(run.join("checkpoints")).unwrap() {
        let d = e.unwrap().path();
        for f in ["weights.safetensors", "optimizer.safetensors"] {
            assert!(f32_tensors(&d.join(f)).iter().all(|(_, v)| v.iter().all(|x| x.is_finite())), "{}", d.display());
        }
    }
}
