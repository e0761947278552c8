//! Reliability of the training library (issue 19): every numeric config key range-checked with
//! its name and value, checkpoints refused when a weight or Adam moment is not finite, the last
//! good checkpoint found and kept by pruning, the run-directory lock, resume config changes named.

use std::path::Path;

use groco_train::adam::Adam;
use groco_train::checkpoint::{
    last_checkpoint_before, latest_step, save_checkpoint, CheckpointError, RunLock, TrainState,
};
use groco_train::config::{Config, RESUME_MAY_CHANGE};
use groco_train::model::Model;
use tch::{Device, Kind, Tensor};

fn parse(text: &str) -> Result<Config, String> {
    Config::parse(text, Path::new("cfg.toml")).map_err(|e| e.to_string())
}

#[test]
fn every_numeric_key_is_range_checked_with_its_name_and_value() {
    // (TOML, text the error must contain): the cases first, then every other key.
    let cases = [
        ("[optim]\nbeta1 = 1.5", "optim.beta1 = 1.5"),
        ("[optim]\nbeta2 = 1.0\neps = 0.0", "optim.beta2 = 1"),
        ("[optim]\neps = 0.0", "optim.eps = 0"),
        ("[train]\nval_max_depth_m = -1.0", "train.val_max_depth_m = -1"),
        ("[loss]\nwarp_min_depth_m = 50.0\nwarp_max_depth_m = 10.0", "loss.warp_max_depth_m = 10"),
        ("[loss]\nwarp_min_depth_m = nan", "loss.warp_min_depth_m = NaN"),
        ("[loss]\nwarp_max_depth_m = inf", "loss.warp_max_depth_m = inf"),
        ("[optim]\nbeta1 = -0.1", "optim.beta1 = -0.1"),
        ("[optim]\nlr = nan", "optim.lr = NaN"),
        ("[optim]\nlr = 0.0", "optim.lr = 0"),
        ("[optim]\ntheta_lr = -1.0", "optim.theta_lr = -1"),
        ("[optim]\npose_lr = inf", "optim.pose_lr = inf"),
        ("[optim]\ngamma = 2.0", "optim.gamma = 2"),
        ("[optim]\ngamma = nan", "optim.gamma = NaN"),
        ("[optim]\nbudget_decay_fraction = 1.0", "optim.budget_decay_fraction = 1"),
        ("[model]\nwidth_mult = nan", "model.width_mult = NaN"),
        ("[model]\npose_width_mult = 0.0", "model.pose_width_mult = 0"),
        ("[model]\ntheta_init = nan", "model.theta_init = NaN"),
        ("[model]\ntheta_init = 1e6", "model.theta_init = 1000000"),
        ("[model]\nmin_depth_m = 0.0", "model.min_depth_m = 0"),
        ("[model]\nmin_depth_m = 10.0\nmax_depth_m = 5.0", "model.max_depth_m = 5"),
        ("[model]\nmax_depth_m = inf", "model.max_depth_m = inf"),
        ("[model]\nrotation_scale = 0.0", "model.rotation_scale = 0"),
        ("[model]\ntranslation_scale = nan", "model.translation_scale = NaN"),
        ("[loss]\nssim_weight = 1.5", "loss.ssim_weight = 1.5"),
        ("[loss]\nsmoothness = nan", "loss.smoothness = NaN"),
        ("[loss]\nlambda_const = -1.0", "loss.lambda_const = -1"),
        ("[loss]\nlambda_reg = inf", "loss.lambda_reg = inf"),
        ("[loss]\nground_warp = -0.5", "loss.ground_warp = -0.5"),
        ("[loss]\nground_warp_final = nan", "loss.ground_warp_final = NaN"),
        ("[loss]\nconst_tolerance = 1.0", "loss.const_tolerance = 1"),
        ("[loss]\nscales = 0", "loss.scales = 0"),
        ("[train]\nbatch_size = 0", "train.batch_size = 0"),
        ("[train]\nmax_steps = 0", "train.max_steps = 0"),
        ("[train]\nthreads = 100000", "train.threads = 100000"),
        ("[train]\nworkers = 5000", "train.workers = 5000"),
        ("[train]\ntrivial_constant_m = 0.0", "train.trivial_constant_m = 0"),
        ("[train]\nval_max_depth_m = nan", "train.val_max_depth_m = NaN"),
        ("[data]\ntrain_split = \"\"", "data.train_split"),
        ("[data.dataset]\nheight = 32\nwidth = 96", "32x96"),
        ("[data.dataset]\nheight = 65536", "65536x640"),
        ("[data.dataset]\nframe_offsets = [0]", "data.dataset.frame_offsets = [0]"),
        ("[data.dataset]\nframe_offsets = [-1, 1]", "data.dataset.frame_offsets = [-1, 1]"),
        ("[data.dataset]\nflip_prob = 2.0", "data.dataset: flip_prob must be in [0, 1], got 2"),
        ("[data.dataset]\nmax_ground_depth_m = -5.0", "max_ground_depth_m must be positive, got -5"),
        ("[data.dataset]\ntau = { fixed = 0.0 }", "tau.fixed must be in (0, 1], got 0"),
        ("[data.dataset]\njitter = { prob = 0.5, hue = 0.9 }", "jitter.hue must be in [0, 0.5], got 0.9"),
    ];
    for (toml, expected) in cases {
        let err = parse(toml).err().unwrap_or_else(|| panic!("accepted: {toml}"));
        assert!(err.contains(expected) && err.contains("cfg.toml"), "{toml}\n  -> {err}\n  expected {expected:?}");
    }
    // Legal edge values stay legal.
    for ok in [
        "[optim]\nbeta1 = 0.0\nbeta2 = 0.0",
        "[optim]\ngamma = 1.0",
        "[model]\ntheta_init = -3.0",
        "[loss]\nwarp_min_depth_m = 0.5\nwarp_max_depth_m = 0.6",
        "[train]\nmax_steps = 1",
        "[data.dataset]\nheight = 64\nwidth = 64",
    ] {
        parse(ok).unwrap_or_else(|e| panic!("{ok}: {e}"));
    }
}

fn tiny_config() -> Config {
    parse(
        "[model]\nencoder = \"resnet18\"\nwidth_mult = 0.125\npose_width_mult = 0.125\n\
         [loss]\nscales = 1\n[data.dataset]\nheight = 64\nwidth = 64\n",
    )
    .unwrap()
}

fn tiny_model(cfg: &Config) -> (Model, Adam) {
    let model = Model::new(&cfg.model, &cfg.loss, cfg.data.dataset.max_ground_depth_m, Device::Cpu).unwrap();
    let adam = Adam::new(&[(&model.vs, "", 0)], cfg.optim.beta1, cfg.optim.beta2, cfg.optim.eps);
    (model, adam)
}

fn state(step: u64, loss: Option<f64>) -> TrainState {
    TrainState { step, batch_in_epoch: step, loss, ..TrainState::default() }
}

/// Sets the first element of `t` to `v` in place.
fn poison(t: &Tensor, v: f64) {
    tch::no_grad(|| {
        let _ = t.shallow_clone().view([-1]).get(0).fill_(v);
    });
}

#[test]
fn a_checkpoint_with_a_non_finite_weight_or_moment_is_not_written() {
    let cfg = tiny_config();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    let (model, adam) = tiny_model(&cfg);
    save_checkpoint(&run, &cfg, &model, &adam, &state(1, Some(0.5)), 2).unwrap();
    let before: Vec<_> = walk(&run);
    // A NaN weight: refused, naming the tensor and the step, and nothing on disk changes.
    let vars = model.vs.variables();
    let (name, weight) = vars.iter().find(|(_, t)| t.kind() == Kind::Float).unwrap();
    poison(weight, f64::NAN);
    match save_checkpoint(&run, &cfg, &model, &adam, &state(2, Some(0.4)), 2) {
        Err(CheckpointError::NonFinite { what: "weights", tensor, step: 2 }) => assert_eq!(&tensor, name),
        other => panic!("{other:?}"),
    }
    assert_eq!(walk(&run), before);
    assert_eq!(latest_step(&run), Some(1));
    poison(weight, 0.0);
    // An infinite Adam moment: refused too.
    let moments = adam.state_tensors();
    let (mname, m) = moments.iter().find(|(k, _)| k.ends_with("exp_avg_sq")).unwrap();
    poison(m, f64::INFINITY);
    let e = save_checkpoint(&run, &cfg, &model, &adam, &state(2, Some(0.4)), 2).unwrap_err();
    assert!(e.to_string().contains(mname.as_str()) && e.to_string().contains("not finite"), "{e}");
    assert_eq!(walk(&run), before);
    poison(m, 0.0);
    save_checkpoint(&run, &cfg, &model, &adam, &state(2, Some(0.4)), 2).unwrap();
    assert_eq!(latest_step(&run), Some(2));
}

/// Every file under `dir` with its bytes, sorted.
fn walk(dir: &Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn the_last_good_checkpoint_is_the_newest_below_the_failing_step_and_pruning_keeps_it() {
    let cfg = tiny_config();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    let (model, adam) = tiny_model(&cfg);
    // keep = 1 is raised to 2: the checkpoint before the newest survives every save.
    for step in [0, 5, 10] {
        save_checkpoint(&run, &cfg, &model, &adam, &state(step, (step > 0).then_some(0.3)), 1).unwrap();
    }
    let mut names: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["step_00000005", "step_00000010"]);
    // A non-finite loss from the weights of step 10: step 5 is the good one.
    let good = last_checkpoint_before(&run, 10).unwrap();
    assert_eq!((good.name.as_str(), good.state.step, good.state.loss), ("step_00000005", 5, Some(0.3)));
    assert!(good.dir.join("weights.safetensors").is_file());
    assert_eq!(last_checkpoint_before(&run, 11).unwrap().state.step, 10);
    assert!(last_checkpoint_before(&run, 5).is_none());
    // An incomplete directory (no optimizer file) is never the good one.
    std::fs::remove_file(run.join("checkpoints/step_00000005/optimizer.safetensors")).unwrap();
    assert!(last_checkpoint_before(&run, 10).is_none());
}

#[test]
fn the_run_lock_is_exclusive_names_its_holder_and_is_released_on_drop() {
    let dir = tempfile::tempdir().unwrap();
    let first = RunLock::acquire(dir.path()).unwrap();
    let pid = std::process::id();
    assert_eq!(std::fs::read_to_string(dir.path().join(".lock")).unwrap().trim(), pid.to_string());
    let e = RunLock::acquire(dir.path()).unwrap_err().to_string();
    assert!(e.contains(&format!("pid {pid}")) && e.contains(dir.path().to_str().unwrap()), "{e}");
    drop(first);
    let _again = RunLock::acquire(dir.path()).unwrap();
}

#[test]
fn resume_changes_are_named_with_both_values_and_only_run_control_ones_allowed() {
    let old = tiny_config();
    let mut new = old.clone();
    new.optim.lr = 1e-3;
    new.train.batch_size = 4;
    new.train.max_steps = Some(100);
    new.train.log_every = 7;
    new.data.dataset.tau = groco_core::dataset::TauSetting::Fixed(0.3);
    let changes = new.changes_from(&old);
    let shown: Vec<String> = changes.iter().map(|c| c.to_string()).collect();
    assert!(shown.contains(&"optim.lr: 0.0001 -> 0.001".to_string()), "{shown:?}");
    assert!(shown.contains(&"train.batch_size: 12 -> 4".to_string()), "{shown:?}");
    assert!(shown.contains(&"train.max_steps: (unset) -> 100".to_string()), "{shown:?}");
    assert!(shown.iter().any(|c| c.starts_with("data.dataset.tau.")), "{shown:?}");
    let refused: Vec<&str> = changes.iter().filter(|c| !c.allowed_on_resume()).map(|c| c.key.as_str()).collect();
    assert!(refused.contains(&"optim.lr") && refused.contains(&"train.batch_size"), "{refused:?}");
    assert!(!refused.contains(&"train.max_steps") && !refused.contains(&"train.log_every"), "{refused:?}");
    assert!(old.changes_from(&old.clone()).is_empty());
    for k in RESUME_MAY_CHANGE {
        assert!(k.starts_with("train.") || k.starts_with("data.dataset.cache_"), "{k}");
    }
}
