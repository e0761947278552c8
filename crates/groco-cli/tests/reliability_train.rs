//! Reliability of `groco train` (issue 19): SIGTERM / SIGUSR1 / SIGINT checkpoint and exit with
//! 128 + the signal's number and `--resume` continues bit for bit; a second signal exits at once;
//! a diverging learning rate never leaves a non-finite checkpoint and names a good one; one
//! trainer per run directory (a kill -9-ed one does not block); `--resume` refuses a changed
//! config and writes nothing; nonsense flags are refused; a camera that sees no ground is warned of.

mod common;

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use common::{f32_tensors, Running};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn groco(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groco")).args(args).output().expect("running groco")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A 2-drive x 6-frame synthetic world at 320x96 in `dir/world`.
fn world(dir: &Path) -> PathBuf {
    let w = dir.join("world");
    let o = groco(&["synth", "--out", s(&w), "--drives", "2", "--frames", "6", "--width", "320", "--height", "96"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    w
}

/// A tiny GroCo (1/8-width ResNet-18, one scale, 64x128, batch 1, one thread): ~0.2 s a step.
/// `optim` and `train` are extra lines of the `[optim]` and `[train]` tables.
fn tiny_config(dir: &Path, name: &str, optim: &str, train: &str) -> PathBuf {
    let p = dir.join(name);
    let text = format!(
        "[model]\nkind = \"groco\"\nencoder = \"resnet18\"\nwidth_mult = 0.125\npose_width_mult = 0.125\n\
         theta_init = 3.0\ntranslation_scale = 1.0\n\n[loss]\nscales = 1\n\n[optim]\n{optim}\n\n\
         [train]\nmax_steps = 6\nbatch_size = 1\nworkers = 1\nlog_every = 1\nthreads = 1\nval_max_images = 1\n{train}\n\n\
         [data]\nmax_train_lines = 4\nval_split = \"\"\n\n[data.dataset]\nheight = 64\nwidth = 128\n\
         flip_prob = 0.0\njitter = {{ prob = 0.0 }}\n"
    );
    std::fs::write(&p, text).unwrap();
    p
}

fn train_args<'a>(config: &'a Path, world: &'a Path, run: &'a Path, steps: &'a str, resume: bool) -> Vec<&'a str> {
    let mut a = vec![
        "train",
        "--config",
        s(config),
        "--data",
        s(world),
        "--out",
        s(run),
        "--max-steps",
        steps,
        "--no-progress",
    ];
    if resume {
        a.push("--resume");
    }
    a
}

/// Every file under `dir` with its bytes (the run directory's complete state).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// The step `RUN/latest.json` names.
fn latest_step(run: &Path) -> u64 {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("latest.json")).unwrap()).unwrap();
    v["step"].as_u64().unwrap()
}

fn all_finite(path: &Path) -> bool {
    f32_tensors(path).iter().all(|(_, v)| v.iter().all(|x| x.is_finite()))
}

#[test]
fn stop_signals_checkpoint_exit_with_their_status_and_resume_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = tiny_config(dir.path(), "tiny.toml", "lr = 5e-4", "checkpoint_every = 0");
    // The straight run of 6 steps.
    let straight = dir.path().join("straight");
    let o = groco(&train_args(&cfg, &w, &straight, "6", false));
    assert!(o.status.success(), "{}", text(&o.stderr));
    let reference = std::fs::read(straight.join("weights.safetensors")).unwrap();
    for (sig, name, code) in
        [(libc::SIGTERM, "SIGTERM", 143), (libc::SIGUSR1, "SIGUSR1", 138), (libc::SIGINT, "SIGINT", 130)]
    {
        let run = dir.path().join(format!("run_{name}"));
        let mut t = Running::start(&train_args(&cfg, &w, &run, "6", false));
        t.wait_for("step 1/6");
        t.signal(sig);
        let (status, out, err) = t.finish();
        assert_eq!(status.code(), Some(code), "{name}: {status:?}\n{out}\n{err}");
        assert!(out.contains(&format!("interrupted ({name}) after")), "{name}: {out}");
        let said = if sig == libc::SIGINT { "Ctrl-C (SIGINT)".to_string() } else { name.to_string() };
        assert!(err.contains(&format!("{said}: finishing the current step")), "{name}: {err}");
        let k = latest_step(&run);
        assert!((1..6).contains(&k), "{name}: checkpoint at step {k}");
        assert!(run.join(format!("checkpoints/step_{k:08}/optimizer.safetensors")).is_file());
        // Resumed to step 6: the same bytes as the straight run (weights and metadata).
        let o = groco(&train_args(&cfg, &w, &run, "6", true));
        assert!(o.status.success(), "{name}: {}", text(&o.stderr));
        assert!(text(&o.stdout).contains("done after 6 steps"), "{}", text(&o.stdout));
        let resumed = std::fs::read(run.join("weights.safetensors")).unwrap();
        assert!(resumed == reference, "{name}: the resumed run's weights differ from the straight run's");
    }
}

#[test]
fn a_second_signal_exits_at_once_without_abort() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = tiny_config(dir.path(), "tiny.toml", "lr = 5e-4", "checkpoint_every = 0");
    let run = dir.path().join("run");
    let mut t = Running::start(&train_args(&cfg, &w, &run, "1000", false));
    t.wait_for("step 1/1000");
    // SIGTERM and SIGINT at once: the kernel may hand them over in either order. The first one
    // asks for a checkpoint; the second exits at once with its own status, which tells that exit
    // from the checkpointed one (128 + the first's number).
    t.signal(libc::SIGTERM);
    t.signal(libc::SIGINT);
    let t0 = Instant::now();
    let (status, out, err) = t.finish();
    assert!(t0.elapsed() < Duration::from_secs(20), "took {:?}", t0.elapsed());
    assert_eq!(status.signal(), None, "killed by a signal (abort?): {status:?}\n{err}");
    let second = if err.contains("SIGTERM: finishing the current step") { 130 } else { 143 };
    assert!(err.contains("finishing the current step"), "{err}");
    assert_eq!(status.code(), Some(second), "{status:?}\n{out}\n{err}");
    assert!(!out.contains("interrupted ("), "no final checkpoint and summary after a second signal: {out}");
    assert!(err.contains("second stop signal: exiting without a final checkpoint"), "{err}");
    assert!(!err.contains("panicked") && !err.contains("terminate called"), "{err}");
}

#[test]
fn a_diverging_learning_rate_leaves_no_poisoned_checkpoint_and_names_a_good_one() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = tiny_config(dir.path(), "diverge.toml", "lr = 1e3", "checkpoint_every = 1");
    let run = dir.path().join("run");
    let o = groco(&train_args(&cfg, &w, &run, "200", false));
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "a lr of 1e3 must diverge within 200 steps: {err}");
    assert!(err.contains("is not finite") || err.contains("loss term"), "{err}");
    // The message names the last good checkpoint; it exists, its weights are finite, and the run's
    // current checkpoint and weights are it.
    let at = err.find("The last good checkpoint (finite weights and loss) is ").expect(&err);
    let rest = &err[at..];
    let named = rest.split_whitespace().nth(9).unwrap();
    let good = PathBuf::from(named);
    assert!(good.join("weights.safetensors").is_file(), "{named}: {err}");
    assert!(all_finite(&good.join("weights.safetensors")) && all_finite(&good.join("optimizer.safetensors")));
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(good.join("state.json")).unwrap()).unwrap();
    let k = state["step"].as_u64().unwrap();
    assert!(state["loss"].as_f64().is_some_and(f64::is_finite) || k == 0, "{state}");
    assert_eq!(latest_step(&run), k, "latest.json must name the good checkpoint");
    assert_eq!(
        std::fs::read(run.join("weights.safetensors")).unwrap(),
        std::fs::read(good.join("weights.safetensors")).unwrap()
    );
    // No checkpoint anywhere holds a non-finite weight or moment.
    for e in std::fs::read_dir(run.join("checkpoints")).unwrap() {
        let d = e.unwrap().path();
        assert!(
            all_finite(&d.join("weights.safetensors")) && all_finite(&d.join("optimizer.safetensors")),
            "{}",
            d.display()
        );
    }
    // Resumed for one step from it, the loss is finite (its weights give a finite loss; the
    // update after it may diverge again, deterministically).
    let logged_before = std::fs::read_to_string(run.join("log.jsonl")).unwrap().lines().count();
    let next = (k + 1).to_string();
    let o = groco(&train_args(&cfg, &w, &run, &next, true));
    let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
    let first: serde_json::Value = log
        .lines()
        .skip(logged_before)
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["type"] == "train")
        .unwrap_or_else(|| panic!("the resumed run logged no step: {}", text(&o.stderr)));
    assert_eq!(first["step"].as_u64(), Some(k + 1), "{first}");
    assert!(first["terms"]["total"].as_f64().is_some_and(f64::is_finite), "{first}");
}

#[test]
fn one_trainer_per_run_directory_and_a_killed_ones_lock_does_not_block() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = tiny_config(dir.path(), "tiny.toml", "lr = 5e-4", "checkpoint_every = 1");
    let run = dir.path().join("run");
    let mut a = Running::start(&train_args(&cfg, &w, &run, "1000", false));
    a.wait_for("step 2/1000");
    let pid = a.child.id();
    // A second trainer (resuming the same run) is refused, naming the directory and the holder.
    let o = groco(&train_args(&cfg, &w, &run, "1000", true));
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains(&format!("in use by another groco train (pid {pid})")) && err.contains(s(&run)), "{err}");
    // kill -9: the lock dies with its process; the next trainer resumes.
    a.signal(libc::SIGKILL);
    let (status, _, _) = a.finish();
    assert_eq!(status.signal(), Some(libc::SIGKILL));
    let next = (latest_step(&run) + 1).to_string();
    let o = groco(&train_args(&cfg, &w, &run, &next, true));
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains(&format!("done after {next} steps")), "{}", text(&o.stdout));
    // The lock file names its last holder (the resumed trainer), for the next refusal's message.
    assert!(std::fs::read_to_string(run.join(".lock")).unwrap().trim().parse::<u32>().is_ok());
}

#[test]
fn resume_refuses_a_changed_config_writing_nothing_and_accepts_run_control_changes() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = tiny_config(dir.path(), "a.toml", "lr = 5e-4", "checkpoint_every = 0");
    let run = dir.path().join("run");
    let o = groco(&train_args(&cfg, &w, &run, "2", false));
    assert!(o.status.success(), "{}", text(&o.stderr));
    let before = snapshot(&run);
    // Learning rate and batch size changed: refused, naming both with old and new values.
    let changed = tiny_config(dir.path(), "b.toml", "lr = 1e-3", "checkpoint_every = 0\nbatch_size = 2");
    let changed_text = std::fs::read_to_string(&changed).unwrap().replacen("batch_size = 1\n", "", 1);
    std::fs::write(&changed, changed_text).unwrap();
    let o = groco(&train_args(&changed, &w, &run, "4", true));
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("optim.lr: 0.0005 -> 0.001"), "{err}");
    assert!(err.contains("train.batch_size: 1 -> 2"), "{err}");
    assert!(!err.contains("train.max_steps: "), "max_steps may change: {err}");
    assert!(snapshot(&run) == before, "a refused resume must not write into the run");
    // Run-control keys (max_steps, log and checkpoint cadence, threads) may change.
    let control = tiny_config(dir.path(), "c.toml", "lr = 5e-4", "checkpoint_every = 1");
    let control_text = std::fs::read_to_string(&control).unwrap().replace("log_every = 1", "log_every = 2");
    std::fs::write(&control, control_text).unwrap();
    let o = groco(&train_args(&control, &w, &run, "3", true));
    assert!(o.status.success(), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(err.contains("changed run settings") && err.contains("train.checkpoint_every: 0 -> 1"), "{err}");
    assert!(text(&o.stdout).contains("done after 3 steps"));
}

#[test]
fn nonsense_flags_and_config_values_are_refused_with_name_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let run = dir.path().join("run");
    let cfg = tiny_config(dir.path(), "ok.toml", "lr = 5e-4", "");
    for minutes in ["nan", "-1", "0", "inf"] {
        let flag = format!("--minutes={minutes}");
        let mut a = train_args(&cfg, &w, &run, "2", false);
        a.push(&flag);
        let o = groco(&a);
        let err = text(&o.stderr);
        assert!(!o.status.success() && err.contains("--minutes") && err.contains(minutes), "{minutes}: {err}");
    }
    for (optim, train, key) in [
        ("lr = 5e-4\nbeta1 = 1.5", "", "optim.beta1 = 1.5"),
        ("lr = 5e-4\nbeta2 = 1.0\neps = 0.0", "", "optim.beta2 = 1"),
        ("lr = 5e-4", "val_max_depth_m = -1.0", "train.val_max_depth_m = -1"),
        ("lr = nan", "", "optim.lr = NaN"),
    ] {
        let c = tiny_config(dir.path(), "bad.toml", optim, train);
        let o = groco(&train_args(&c, &w, &run, "2", false));
        let err = text(&o.stderr);
        assert!(!o.status.success() && err.contains(key) && err.contains("bad.toml"), "{key}: {err}");
    }
    let o = groco(&train_args(&cfg, &w, &run, "0", false));
    assert!(!o.status.success() && text(&o.stderr).contains("train.max_steps = 0"), "{}", text(&o.stderr));
    assert!(!run.exists(), "a refused configuration must not create the run directory");
}

#[test]
fn a_camera_that_sees_no_ground_is_warned_of() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    // The world's cameras, mounted looking 60 degrees up: no ground below the horizon in view.
    let up = dir.path().join("up.toml");
    std::fs::write(
        &up,
        "[intrinsics]\nfx = 208.0\nfy = 207.0\ncx = 160.0\ncy = 48.0\nwidth = 320\nheight = 96\n\n\
         [mount]\nheight_m = 1.65\npitch_deg = 60.0\nroll_deg = 0.0\n",
    )
    .unwrap();
    let cfg = tiny_config(dir.path(), "up_cfg.toml", "lr = 5e-4", "");
    let mut t = std::fs::read_to_string(&cfg).unwrap();
    t.push_str(&format!("ground = {{ camera = {{ path = \"{}\" }} }}\n", s(&up)));
    std::fs::write(&cfg, t).unwrap();
    let run = dir.path().join("run");
    let o = groco(&train_args(&cfg, &w, &run, "1", false));
    let err = text(&o.stderr);
    assert!(err.contains("the camera sees no ground (looking up, or a wrong mount)"), "{err}");
    // The level cameras of the world itself give no such warning.
    let plain = tiny_config(dir.path(), "plain.toml", "lr = 5e-4", "");
    let o = groco(&train_args(&plain, &w, &dir.path().join("run2"), "1", false));
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(!text(&o.stderr).contains("sees no ground"), "{}", text(&o.stderr));
}

/// Nanoseconds of the clock: the seed of the random kill points (printed, to replay a failure).
fn clock_seed() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos() as u64
}

#[test]
fn random_kill_9s_leave_a_complete_checkpoint_and_the_resumed_run_ends_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    // A checkpoint every step, so kills land inside checkpoint writes as often as inside steps.
    let cfg = tiny_config(dir.path(), "tiny.toml", "lr = 5e-4", "checkpoint_every = 1");
    let straight = dir.path().join("straight");
    let o = groco(&train_args(&cfg, &w, &straight, "8", false));
    assert!(o.status.success(), "{}", text(&o.stderr));
    let reference = std::fs::read(straight.join("weights.safetensors")).unwrap();

    let mut seed = clock_seed();
    eprintln!("kill points seed {seed}");
    let run = dir.path().join("run");
    let mut resume = false;
    for kill in 0..4 {
        if run.join("latest.json").is_file() && latest_step(&run) >= 7 {
            break;
        }
        let mut t = Running::start(&train_args(&cfg, &w, &run, "8", resume));
        // After the first logged step (the step-0 checkpoint is complete by then), a random delay
        // of 0-400 ms: inside a step, a checkpoint write or a log line.
        let first = if resume { latest_step(&run) + 1 } else { 1 };
        t.wait_for(&format!("step {first}/8"));
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let delay_ms = (seed >> 33) % 400;
        std::thread::sleep(Duration::from_millis(delay_ms));
        t.signal(libc::SIGKILL);
        let (status, _, err) = t.finish();
        assert!(status.signal() == Some(libc::SIGKILL) || status.success(), "kill {kill}: {status:?}\n{err}");
        // latest.json names a complete checkpoint: all three files there, the weights readable.
        let k = latest_step(&run);
        eprintln!("kill {kill} after {delay_ms} ms: latest.json names step {k}");
        let ck = run.join(format!("checkpoints/step_{k:08}"));
        for f in ["weights.safetensors", "optimizer.safetensors", "state.json"] {
            assert!(ck.join(f).is_file(), "kill {kill} after {delay_ms} ms: {} missing", ck.join(f).display());
        }
        assert!(all_finite(&ck.join("weights.safetensors")) && all_finite(&ck.join("optimizer.safetensors")));
        resume = true;
    }
    // Resumed to the end: the same bytes as the straight run.
    let o = groco(&train_args(&cfg, &w, &run, "8", true));
    assert!(o.status.success(), "seed {seed}: {}", text(&o.stderr));
    let resumed = std::fs::read(run.join("weights.safetensors")).unwrap();
    assert!(resumed == reference, "seed {seed}: the resumed run's weights differ from the straight run's");
}

#[test]
fn a_full_disk_while_checkpointing_names_the_file_and_leaves_no_torn_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let w = world(dir.path());
    let cfg = tiny_config(dir.path(), "tiny.toml", "lr = 5e-4", "checkpoint_every = 1");
    // The sizes of a checkpoint's files, from a run with room.
    let roomy = dir.path().join("roomy");
    let o = groco(&train_args(&cfg, &w, &roomy, "1", false));
    assert!(o.status.success(), "{}", text(&o.stderr));
    let ck = roomy.join("checkpoints/step_00000001");
    let weights_len = std::fs::metadata(ck.join("weights.safetensors")).unwrap().len();
    let optim_len = std::fs::metadata(ck.join("optimizer.safetensors")).unwrap().len();
    assert!(optim_len > weights_len + 4096, "{optim_len} vs {weights_len}");
    // A file-size limit between the two: the weights fit, the optimiser state does not, as on a
    // disk that fills up in the middle of a checkpoint (writes fail with EFBIG, not a signal).
    let limit_kib = (weights_len + optim_len) / 2 / 1024;
    let mut args = vec!["-c".to_string(), format!("trap '' XFSZ; ulimit -f {limit_kib}; exec \"$0\" \"$@\"")];
    args.push(env!("CARGO_BIN_EXE_groco").to_string());
    let run = dir.path().join("run");
    args.extend(train_args(&cfg, &w, &run, "3", false).iter().map(|a| a.to_string()));
    let o = Command::new("bash").args(&args).output().unwrap();
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("optimizer.safetensors") && !err.contains("panicked"), "{err}");
    // Nothing torn: no latest.json naming an incomplete checkpoint, no temporary file left.
    if run.join("latest.json").is_file() {
        let k = latest_step(&run);
        assert!(run.join(format!("checkpoints/step_{k:08}/optimizer.safetensors")).is_file());
    }
    for (p, _) in snapshot(&run) {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(!name.contains(".tmp") && !name.contains("partial"), "left behind: {}", p.display());
    }
}
