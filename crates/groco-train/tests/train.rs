//! Training end to end on a tiny synthetic world: the loss falls, `--resume` is bit-exact, a
//! non-finite loss is diagnosed by term, Adam equals PyTorch's closed form, configs parse.

use std::path::{Path, PathBuf};

use groco_synth::writer::{write_world, SynthConfig};
use groco_train::adam::Adam;
use groco_train::checkpoint::load_model;
use groco_train::config::Config;
use groco_train::model::{Model, ModelBatch};
use groco_train::{train, TrainOptions};
use tch::{nn, Device, Kind, Tensor};

/// libtorch's generator and thread count are process-global: tests that train hold this lock so
/// that a parallel test cannot draw from the generator in the middle of a run.
static TORCH: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn torch_lock() -> std::sync::MutexGuard<'static, ()> {
    TORCH.lock().unwrap_or_else(|e| e.into_inner())
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A 2-drive x 8-frame world rendered at 320x96 (fast), in `dir`.
fn tiny_world(dir: &Path) {
    let mut rig = groco_synth::rig::Preset::Kitti.rig();
    rig.intrinsics = rig.intrinsics.scaled_to(320, 96);
    let cfg = SynthConfig {
        rig,
        drives: 2,
        frames: 8,
        seed: 5,
        height_range_m: None,
        pitch_range_deg: None,
        roll_range_deg: None,
        explicit: Default::default(),
        lidar: false,
        stereo: false,
        drive_params: Default::default(),
    };
    write_world(&cfg, dir, true, &|_| {}).expect("world");
}

fn overfit_config(max_steps: u64) -> Config {
    let path = repo().join("configs/overfit.toml");
    let mut cfg = Config::read(&path).expect("configs/overfit.toml");
    cfg.train.max_steps = Some(max_steps);
    cfg.train.threads = 2;
    cfg
}

fn options(cfg: Config, world: &Path, out: &Path, resume: bool) -> TrainOptions {
    TrainOptions {
        config: cfg,
        data_root: world.to_owned(),
        split_dir: world.join("splits"),
        out_dir: out.to_owned(),
        resume,
        device: Device::Cpu,
        observer: None,
        time_budget_s: None,
        stop: None,
        launch: None,
        emulate_world_size: 1,
    }
}

/// The run's `log.jsonl` records of type `kind` ("train", "val") as (step, value picked by `f`).
fn logged<T>(run: &Path, kind: &str, f: impl Fn(&serde_json::Value) -> T) -> Vec<(u64, T)> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["type"] == kind)
        .map(|v| (v["step"].as_u64().unwrap(), f(&v)))
        .collect()
}

/// The run's `log.jsonl` training records as (step, value picked by `f`).
fn logged_train(run: &Path, f: impl Fn(&serde_json::Value) -> f64) -> Vec<(u64, f64)> {
    logged(run, "train", f)
}

fn logged_totals(run: &Path) -> Vec<(u64, f64)> {
    logged_train(run, |v| v["terms"]["total"].as_f64().unwrap())
}

#[test]
fn overfit_run_lowers_the_loss_and_writes_a_loadable_checkpoint() {
    let _guard = torch_lock();
    let tmp = tempfile::tempdir().unwrap();
    let world = tmp.path().join("world");
    tiny_world(&world);
    let run = tmp.path().join("run");
    let s = train(&options(overfit_config(40), &world, &run, false)).expect("training");
    assert_eq!(s.steps, 40);
    let totals = logged_totals(&run);
    let first = totals.first().unwrap().1;
    let last: f64 = totals.iter().rev().take(3).map(|t| t.1).sum::<f64>() / 3.0;
    assert!(last < 0.8 * first, "loss did not fall by 20%: first {first:.4}, last three {last:.4} ({totals:?})");
    for f in ["weights.safetensors", "latest.json", "config.toml", "summary.json", "log.jsonl"] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let meta = groco_nn::weights::read_metadata(&run.join("weights.safetensors")).unwrap();
    assert_eq!(meta.get("architecture").map(String::as_str), Some("groco"));
    assert_eq!(meta.get("height").map(String::as_str), Some("64"));
    assert_eq!(meta.get("units").map(String::as_str), Some("metres"));
    let (model, cfg) = load_model(&run, Device::Cpu).expect("load the run");
    assert_eq!(cfg.data.dataset.width, 192);
    // The reloaded θ equals the logged final θ.
    let theta = model.depth.theta().unwrap().double_value(&[0, 0, 0, 0]);
    let logged_theta: f64 = meta["theta"].parse().unwrap();
    assert!((theta - logged_theta).abs() < 1e-6);
    // TensorBoard scalars were written.
    let tb = std::fs::read_dir(run.join("tensorboard")).unwrap().next().unwrap().unwrap().path();
    let events = groco_report::tensorboard::read_events(&tb).unwrap();
    assert!(!groco_report::tensorboard::scalar_series(&events, "loss/total").is_empty());
    // Validation measured the attention against the world's true ground (its class maps).
    let (_, report) = logged(&run, "val", |v| v["report"].clone()).pop().expect("a validation");
    assert_eq!(report["attention_images"], report["images"], "{report}");
    let share = |k: &str| report["attention"][k].as_f64();
    for k in ["recall", "iou", "near_rejected", "coverage"] {
        assert!(share(k).is_some_and(|x| (0.0..=1.0).contains(&x)), "{k}: {report}");
    }
    assert!(share("precision").is_none_or(|x| (0.0..=1.0).contains(&x)), "{report}");
    assert!(share("ground_fraction").is_some_and(|x| (0.1..0.9).contains(&x)), "{report}");
    assert!(!groco_report::tensorboard::scalar_series(&events, "val/attention_iou").is_empty());
    // An existing run directory is refused without --resume.
    let err = train(&options(overfit_config(2), &world, &run, false)).unwrap_err().to_string();
    assert!(err.contains("not empty"), "{err}");
}

#[test]
fn resume_continues_bit_for_bit() {
    let _guard = torch_lock();
    let tmp = tempfile::tempdir().unwrap();
    let world = tmp.path().join("world");
    tiny_world(&world);
    let straight = tmp.path().join("straight");
    let mut cfg = overfit_config(5);
    cfg.train.checkpoint_every = 0;
    cfg.train.val_every = 0;
    cfg.data.val_split = "none.txt".into();
    train(&options(cfg.clone(), &world, &straight, false)).unwrap();
    let split = tmp.path().join("split");
    let mut first = cfg.clone();
    first.train.max_steps = Some(3);
    train(&options(first, &world, &split, false)).unwrap();
    let s = train(&options(cfg, &world, &split, true)).unwrap();
    assert_eq!(s.steps, 5);
    let a = Tensor::read_safetensors(straight.join("weights.safetensors")).unwrap();
    let b = Tensor::read_safetensors(split.join("weights.safetensors")).unwrap();
    assert_eq!(a.len(), b.len());
    let bm: std::collections::HashMap<_, _> = b.into_iter().collect();
    let mut differing = vec![];
    for (k, t) in a {
        let u = &bm[&k];
        if t.kind() == Kind::Float && !t.equal(u) {
            differing.push(k);
        }
    }
    assert!(differing.is_empty(), "resumed run differs in {differing:?}");
}

#[test]
fn a_non_finite_loss_is_reported_by_term() {
    let _guard = torch_lock();
    let cfg = overfit_config(1);
    tch::manual_seed(0);
    let model = Model::new(&cfg.model, &cfg.loss, 100.0, Device::Cpu).unwrap();
    let (b, h, w) = (1, 64, 192);
    let k = groco_core::Intrinsics::new(100.0, 100.0, 96.0, 32.0, 192, 64).unwrap();
    let mut ground = vec![0f32; h * w];
    for v in 40..h {
        for u in 0..w {
            ground[v * w + u] = 1.65 * 100.0 / (v as f32 - 32.0);
        }
    }
    ground[50 * w + 10] = f32::NAN;
    let img = || Tensor::rand([b, 3, h as i64, w as i64], (Kind::Float, Device::Cpu));
    let images = vec![img(), img(), img()];
    let batch = ModelBatch {
        frame_offsets: vec![0, -1, 1],
        images_aug: images.iter().map(|t| t.shallow_clone()).collect(),
        images,
        ground_m: Tensor::from_slice(&ground).view([1, 1, h as i64, w as i64]),
        k: groco_nn::geometry::intrinsics_tensor(&[k], (Kind::Float, Device::Cpu)).unwrap(),
        inv_k: groco_nn::geometry::inv_intrinsics_tensor(&[k], (Kind::Float, Device::Cpu)).unwrap(),
        tau: Tensor::from_slice(&[0.25f32]),
    };
    let (_, terms, _) = model.step_loss(&batch, 0, true).unwrap();
    let (name, value) = terms.first_non_finite().expect("NaN ground must give a non-finite loss");
    assert_ne!(name, "total", "a term, not only the total, must be named");
    assert!(!value.is_finite() && !terms.total.is_finite(), "{terms:?}");
    // Without the NaN every term is finite.
    let ok = Tensor::from_slice(&ground.iter().map(|g| if g.is_nan() { 0.0 } else { *g }).collect::<Vec<_>>())
        .view([1, 1, h as i64, w as i64]);
    let batch = ModelBatch { ground_m: ok, ..batch };
    let (_, terms, _) = model.step_loss(&batch, 0, true).unwrap();
    assert!(terms.first_non_finite().is_none(), "{terms:?}");
}

#[test]
fn adam_matches_the_pytorch_update_closed_form() {
    let _guard = torch_lock();
    let vs = nn::VarStore::new(Device::Cpu);
    let p = vs.root().var("w", &[2], nn::Init::Const(1.0));
    let mut adam = Adam::new(&[(&vs, "", 0)], 0.9, 0.999, 1e-8);
    adam.set_lr(0, 0.1);
    // loss = 3·w0 + (-0.5)·w1 → constant gradients g = (3, -0.5).
    let g = [3.0f64, -0.5];
    let loss_of = |p: &Tensor| (p * Tensor::from_slice(&[3.0f32, -0.5])).sum(Kind::Float);
    let mut expected = [1.0f64, 1.0];
    let (mut m, mut v) = ([0.0f64; 2], [0.0f64; 2]);
    for t in 1..=3 {
        adam.zero_grad();
        loss_of(&p).backward();
        adam.step();
        for i in 0..2 {
            m[i] = 0.9 * m[i] + 0.1 * g[i];
            v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
            let bc1 = 1.0 - 0.9f64.powi(t);
            let bc2 = 1.0 - 0.999f64.powi(t);
            expected[i] -= 0.1 / bc1 * m[i] / ((v[i]).sqrt() / bc2.sqrt() + 1e-8);
        }
        for i in 0..2 {
            let got = p.double_value(&[i as i64]);
            assert!((got - expected[i]).abs() < 1e-6, "step {t} w{i}: {got} vs {}", expected[i]);
        }
    }
    // Constant gradients: every Adam step moves each weight by ≈ lr in the gradient's direction.
    assert!((p.double_value(&[0]) - 0.7).abs() < 1e-4 && (p.double_value(&[1]) - 1.3).abs() < 1e-4);
    assert_eq!(adam.steps_taken(), 3);
    // A zero learning rate (the update divides by −lr/bc1) leaves the weights exactly as they were.
    let before: Vec<f64> = (0..2).map(|i| p.double_value(&[i])).collect();
    adam.set_lr(0, 0.0);
    adam.zero_grad();
    loss_of(&p).backward();
    adam.step();
    for i in 0..2 {
        assert_eq!(p.double_value(&[i as i64]), before[i], "lr 0 moved w{i}");
    }
}

#[test]
fn fused_adam_matches_libtorch_ops_and_skips_parameters_without_gradient() {
    let _guard = torch_lock();
    // A channels-last 4-D weight (dense, permuted strides), a vector, and one left out of the loss.
    let make = || {
        tch::manual_seed(5);
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[4, 3, 3, 3], nn::Init::Randn { mean: 0.0, stdev: 1.0 });
        tch::no_grad(|| {
            let cl = w.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2]);
            w.shallow_clone().set_data(&cl);
        });
        let b = vs.root().var("b", &[7], nn::Init::Randn { mean: 0.0, stdev: 1.0 });
        let unused = vs.root().var("unused", &[3], nn::Init::Const(2.0));
        (vs, w, b, unused)
    };
    let run = |fused: bool| {
        let (vs, w, b, unused) = make();
        assert_ne!(w.stride(), vec![27, 9, 3, 1], "w must be channels-last for this test");
        let mut adam = Adam::new(&[(&vs, "", 0)], 0.9, 0.999, 1e-8);
        adam.set_lr(0, 0.01);
        adam.set_fused(fused);
        for t in 0..4 {
            adam.zero_grad();
            let x = Tensor::from_slice(&[0.3f32, -1.2, 0.7]).view([1, 3, 1, 1]) * (t as f64 + 1.0);
            let loss = (&w * &x).pow_tensor_scalar(2).sum(Kind::Float) + (&b * &b * &b).sum(Kind::Float);
            loss.backward();
            adam.step();
        }
        assert!(!unused.grad().defined(), "zero_grad must drop gradients (set to none), not zero them");
        (w.detach().copy(), b.detach().copy(), unused.detach().copy())
    };
    let (w_f, b_f, u_f) = run(true);
    let (w_t, b_t, u_t) = run(false);
    let (_vs, w0, b0, _) = make();
    for (name, f, t, start) in [("w", &w_f, &w_t, &w0), ("b", &b_f, &b_t, &b0)] {
        let moved = (t - start).abs().max().double_value(&[]);
        assert!(moved > 0.01, "{name} hardly moved ({moved})");
        let diff = (f - t).abs().max().double_value(&[]);
        assert!(diff <= 1e-6, "{name}: fused vs libtorch ops differ by {diff}");
    }
    // A parameter outside the loss keeps its value (torch.optim skips tensors without gradient).
    assert!(u_f.equal(&Tensor::full([3], 2.0, (Kind::Float, Device::Cpu))) && u_f.equal(&u_t));
}

#[test]
fn every_shipped_config_parses_and_bad_keys_are_named() {
    for entry in std::fs::read_dir(repo().join("configs")).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "toml") {
            Config::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        }
    }
    let err = Config::parse("[model]\nencodr = \"resnet18\"\n", Path::new("x.toml")).unwrap_err().to_string();
    assert!(err.contains("encodr") && err.contains("x.toml"), "{err}");
    let err = Config::parse("[data.dataset]\nheight = 100\n", Path::new("y.toml")).unwrap_err().to_string();
    assert!(err.contains("multiples of 32"), "{err}");
    let err = Config::parse("[model]\ntheta_init = \"median\"\n", Path::new("z.toml")).unwrap_err().to_string();
    assert!(err.contains("median_ground"), "{err}");
    let cfg = Config::parse("[data.dataset]\npixel_alignment = \"exact\"\n", Path::new("a.toml")).unwrap();
    assert_eq!(cfg.data.dataset.pixel_alignment, groco_core::PixelAlignment::Exact);
    let err =
        Config::parse("[data.dataset]\npixel_alignment = \"pil\"\n", Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("b.toml") && err.contains("pil") && err.contains("exact"), "{err}");
    // The ground constraint's form and its dead zone: named errors.
    let cfg =
        Config::parse("[loss]\nconst_form = \"relative\"\nconst_tolerance = 0.05\n", Path::new("c.toml")).unwrap();
    assert_eq!(cfg.loss.const_tolerance, 0.05);
    let err = Config::parse("[loss]\nconst_tolerance = 0.05\n", Path::new("d.toml")).unwrap_err().to_string();
    assert!(err.contains("loss.const_tolerance") && err.contains("relative"), "{err}");
    let err = Config::parse("[loss]\nconst_form = \"relative\"\nconst_tolerance = 1.5\n", Path::new("e.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("loss.const_tolerance = 1.5"), "{err}");
    let err = Config::parse("[loss]\nconst_form = \"relativ\"\n", Path::new("f.toml")).unwrap_err().to_string();
    assert!(err.contains("f.toml") && err.contains("relativ"), "{err}");
}

/// Two 64×192 random triplets with a flat-ground prior (rows below 36) and their intrinsics.
fn small_batch() -> ModelBatch {
    let (b, h, w) = (2, 64, 192);
    let k = groco_core::Intrinsics::new(100.0, 100.0, 96.0, 32.0, 192, 64).unwrap();
    let mut ground = vec![0f32; b * h * w];
    for (i, g) in ground.iter_mut().enumerate() {
        let v = (i / w) % h;
        if v > 36 {
            *g = 1.65 * 100.0 / (v as f32 - 32.0);
        }
    }
    tch::manual_seed(3);
    let img = || Tensor::rand([b as i64, 3, h as i64, w as i64], (Kind::Float, Device::Cpu));
    let images = vec![img(), img(), img()];
    ModelBatch {
        frame_offsets: vec![0, -1, 1],
        images_aug: images.iter().map(|t| (t * 0.9 + 0.05).clamp(0.0, 1.0)).collect(),
        images,
        ground_m: Tensor::from_slice(&ground).view([b as i64, 1, h as i64, w as i64]),
        k: groco_nn::geometry::intrinsics_tensor(&[k; 2], (Kind::Float, Device::Cpu)).unwrap(),
        inv_k: groco_nn::geometry::inv_intrinsics_tensor(&[k; 2], (Kind::Float, Device::Cpu)).unwrap(),
        tau: Tensor::from_slice(&[0.25f32, 0.25]),
    }
}

/// Max |g_a − g_b| ≤ rel·max|g_b| for every parameter gradient of two models; returns how many.
fn assert_same_gradients(a: &Model, b: &Model, rel: f64) -> usize {
    let (va, vb) = (a.vs.variables(), b.vs.variables());
    let mut checked = 0;
    for (name, pb) in &vb {
        let (gb, ga) = (pb.grad(), va[name].grad());
        assert_eq!(gb.defined(), ga.defined(), "gradient of {name} defined in one model only");
        if !gb.defined() {
            continue;
        }
        let scale = gb.abs().max().double_value(&[]).max(1e-12);
        let diff = (&ga - &gb).abs().max().double_value(&[]);
        assert!(diff <= rel * scale, "gradient of {name}: max diff {diff} vs max |g| {scale}");
        checked += 1;
    }
    checked
}

#[test]
fn fused_photometric_loss_trains_the_same_network_as_libtorch_ops() {
    let _guard = torch_lock();
    let batch = small_batch();
    // Paper losses (poses trained by the photometric loss), and the demo's (poses detached from
    // it, trained by the weighted ground-warp loss instead).
    for (ground_warp, detach) in [(0.0, 0), (1.0, 1_000_000)] {
        let mut cfg = overfit_config(1);
        cfg.loss.ground_warp = ground_warp;
        cfg.loss.detach_pose_steps = detach;
        let run = |fused: bool| {
            tch::manual_seed(0);
            let mut m = Model::new(&cfg.model, &cfg.loss, 100.0, Device::Cpu).unwrap();
            m.use_channels_last();
            m.fused_photometric = fused;
            tch::manual_seed(7);
            let (loss, terms, _) = m.step_loss(&batch, 10, true).unwrap();
            loss.backward();
            (m, loss.double_value(&[]), terms)
        };
        let (ref_m, ref_loss, ref_t) = run(false);
        let (m, loss, t) = run(true);
        let what = format!("ground_warp {ground_warp}");
        assert!(ref_loss.is_finite() && ref_loss > 0.0, "{what}");
        assert!((loss - ref_loss).abs() <= 1e-5 * ref_loss, "{what}: loss {loss} vs {ref_loss}");
        assert!((t.photometric - ref_t.photometric).abs() <= 1e-5 * ref_t.photometric, "{what}: {t:?} vs {ref_t:?}");
        assert!((t.ground_warp - ref_t.ground_warp).abs() <= 1e-5 * ref_t.ground_warp.abs(), "{what}");
        // (libtorch averages the selection mask in float32.)
        assert!((t.automasked - ref_t.automasked).abs() < 1e-4, "{what}: {} vs {}", t.automasked, ref_t.automasked);
        assert!(ref_t.automasked > 0.0 && ref_t.automasked < 1.0, "{what}: {}", ref_t.automasked);
        let checked = assert_same_gradients(&m, &ref_m, 1e-3);
        assert!(checked > 100, "{what}: only {checked} gradients compared");
        // The pose network learns from one of the two losses in each setting.
        let pose_w = &m.vs.variables()["pose_encoder.encoder.conv1.weight"];
        assert!(pose_w.grad().defined() && pose_w.grad().abs().max().double_value(&[]) > 0.0, "{what}");
    }
}

#[test]
fn channels_last_training_is_the_same_network_and_saves_in_the_usual_order() {
    let _guard = torch_lock();
    let cfg = overfit_config(1);
    let batch = small_batch();
    // The same initial weights in both layouts; the same identity noise (seeded) in both steps.
    let build = |channels_last: bool| {
        tch::manual_seed(0);
        let mut m = Model::new(&cfg.model, &cfg.loss, 100.0, Device::Cpu).unwrap();
        if channels_last {
            m.use_channels_last();
        }
        m
    };
    let step = |m: &Model| {
        tch::manual_seed(7);
        let (loss, terms, _) = m.step_loss(&batch, 10, true).unwrap();
        loss.backward();
        (loss.double_value(&[]), terms)
    };
    let plain = build(false);
    let cl = build(true);
    assert!(cl.is_channels_last() && !plain.is_channels_last());
    let vars_cl = cl.vs.variables();
    let vars_plain = plain.vs.variables();
    let conv1 = &vars_cl["encoder.conv1.weight"];
    let s = conv1.size();
    assert_eq!(conv1.stride(), vec![s[1] * s[2] * s[3], 1, s[3] * s[1], s[1]], "conv1 is not channels-last");
    assert!(vars_plain["encoder.conv1.weight"].is_contiguous());

    let (loss_plain, terms_plain) = step(&plain);
    let (loss_cl, terms_cl) = step(&cl);
    assert!(loss_plain.is_finite() && loss_plain > 0.0);
    assert!((loss_cl - loss_plain).abs() <= 1e-5 * loss_plain, "loss {loss_cl} vs {loss_plain}");
    assert!(
        (terms_cl.photometric - terms_plain.photometric).abs() <= 1e-5 * terms_plain.photometric,
        "{terms_cl:?} vs {terms_plain:?}"
    );
    let checked = assert_same_gradients(&cl, &plain, 1e-3);
    assert!(checked > 100, "only {checked} gradients compared");

    // A checkpoint of the channels-last model loads into a plain one with the same values.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    groco_nn::weights::save_var_store(&path, &cl.vs, &Default::default()).unwrap();
    tch::manual_seed(1);
    let fresh = Model::new(&cfg.model, &cfg.loss, 100.0, Device::Cpu).unwrap();
    groco_nn::weights::load_var_store(&path, &fresh.vs).unwrap();
    for (name, v) in fresh.vs.variables() {
        assert!(v.is_contiguous(), "{name}");
        assert!(v.equal(&vars_cl[&name]), "{name} differs after save/load");
    }
}

fn logged_lrs(run: &Path) -> Vec<(u64, f64)> {
    logged_train(run, |v| v["lr"].as_f64().unwrap())
}

#[test]
fn budget_decay_lowers_the_rates_once_and_resume_keeps_them() {
    let _guard = torch_lock();
    let tmp = tempfile::tempdir().unwrap();
    let world = tmp.path().join("world");
    tiny_world(&world);
    let mut cfg = overfit_config(3);
    cfg.train.log_every = 1;
    cfg.train.checkpoint_every = 0;
    cfg.optim.step_epochs = 0;
    cfg.optim.gamma = 0.25;
    cfg.optim.budget_decay_fraction = 1e-9; // passed as soon as the first step is done
    let lr = cfg.optim.lr;
    let close = |got: &[(u64, f64)], want: &[(u64, f64)]| {
        assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
        for (g, w) in got.iter().zip(want) {
            assert!(g.0 == w.0 && (g.1 - w.1).abs() <= 1e-12 * w.1, "{got:?} vs {want:?}");
        }
    };

    // With a time budget: step 1 runs at lr, the later ones at lr * gamma.
    let run = tmp.path().join("run");
    let mut o = options(cfg.clone(), &world, &run, false);
    o.time_budget_s = Some(3600.0);
    train(&o).unwrap();
    close(&logged_lrs(&run), &[(1, lr), (2, lr * 0.25), (3, lr * 0.25)]);
    let latest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("latest.json")).unwrap()).unwrap();
    let state_path = run.join("checkpoints").join(latest["checkpoint"].as_str().unwrap()).join("state.json");
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&state_path).unwrap()).unwrap();
    assert_eq!(state["budget_decay_step"], 1, "{state}");

    // Resumed without a budget: the rates stay lowered (and are not lowered again).
    let mut cfg5 = cfg.clone();
    cfg5.train.max_steps = Some(5);
    train(&options(cfg5, &world, &run, true)).unwrap();
    let lrs = logged_lrs(&run);
    close(&lrs[lrs.len() - 2..], &[(4, lr * 0.25), (5, lr * 0.25)]);

    // Without a time budget the fraction does nothing.
    let run2 = tmp.path().join("run2");
    train(&options(cfg.clone(), &world, &run2, false)).unwrap();
    close(&logged_lrs(&run2), &[(1, lr), (2, lr), (3, lr)]);

    // Out-of-range fractions are refused by name.
    cfg.optim.budget_decay_fraction = 1.0;
    let err = cfg.validate(Path::new("x.toml")).unwrap_err().to_string();
    assert!(err.contains("optim.budget_decay_fraction"), "{err}");
    cfg.optim.budget_decay_fraction = 0.5;
    cfg.optim.gamma = 0.0;
    let err = cfg.validate(Path::new("x.toml")).unwrap_err().to_string();
    assert!(err.contains("optim.gamma = 0"), "{err}");
}

/// Steps of the validation records in a run's `log.jsonl`.
fn logged_val_steps(run: &Path) -> Vec<u64> {
    logged(run, "val", |_| ()).into_iter().map(|(step, ())| step).collect()
}

#[test]
fn a_run_stopped_by_its_time_budget_is_validated_at_its_last_step_once() {
    let _guard = torch_lock();
    let tmp = tempfile::tempdir().unwrap();
    let world = tmp.path().join("world");
    tiny_world(&world);
    for (val_every, want) in [(1000, vec![1]), (1, vec![1])] {
        let mut cfg = overfit_config(50);
        cfg.train.val_every = val_every;
        cfg.train.checkpoint_every = 0;
        let run = tmp.path().join(format!("run{val_every}"));
        let mut o = options(cfg, &world, &run, false);
        o.time_budget_s = Some(1e-9); // reached as soon as the first step is done
        let s = train(&o).unwrap();
        assert_eq!(s.steps, 1);
        assert_eq!(logged_val_steps(&run), want, "val_every {val_every}");
        let val = s.val.expect("the summary carries the final validation");
        assert!(val.images > 0 && val.ratio_all.is_finite(), "{val:?}");
    }
}

/// `loss.const_detach_depth`: L_const then moves only the attention, never the depth. The depth
/// output convolutions (monodepth2's dispconvs, `decoder.10..13`, which the attention head does not
/// read) get the same gradient whatever λ_const is; without the option λ_const changes it.
#[test]
fn const_detach_depth_keeps_l_const_out_of_the_depth_gradient() {
    let _guard = torch_lock();
    let batch = small_batch();
    let disp_grads = |detach: bool, lambda_const: f64| {
        let mut cfg = overfit_config(1);
        cfg.loss.const_detach_depth = detach;
        cfg.loss.lambda_const = lambda_const;
        tch::manual_seed(0);
        let m = Model::new(&cfg.model, &cfg.loss, 100.0, Device::Cpu).unwrap();
        tch::manual_seed(7);
        let (loss, terms, _) = m.step_loss(&batch, 10, true).unwrap();
        assert!(terms.loss_const > 0.0, "L_const must be active: {terms:?}");
        loss.backward();
        let vars = m.vs.variables();
        (10..14)
            .map(|i| {
                let name = format!("decoder.{i}.conv.weight");
                let g = vars.get(&name).unwrap_or_else(|| panic!("no {name}")).grad();
                assert!(g.defined(), "{name} has no gradient");
                g.copy()
            })
            .collect::<Vec<Tensor>>()
    };
    let rel_diff = |a: &[Tensor], b: &[Tensor]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs().max().double_value(&[]) / y.abs().max().double_value(&[]).max(1e-20))
            .fold(0.0f64, f64::max)
    };
    let detached = rel_diff(&disp_grads(true, 0.1), &disp_grads(true, 10.0));
    assert!(detached <= 1e-6, "detached: λ_const changed the depth head's gradient by {detached}");
    let attached = rel_diff(&disp_grads(false, 0.1), &disp_grads(false, 10.0));
    assert!(attached > 1e-3, "not detached: λ_const should move the depth head's gradient ({attached})");
}
