//! `groco import-weights`: GroCo / Monodepth2 `.pth` weights (made here from random groco weights
//! by `groco export --format pytorch` and `groco_nn::pth`) import bit-exactly, with the depth of
//! the original model, and PyTorch's depth (tools/ref/nets_ref.py's fixture) for filled ResNet-18
//! weights; bad inputs are refused naming file and key with nothing written; `groco train --init`
//! starts a run from imported weights; `groco infer --save mm-png` writes millimetres. The real
//! PyTorch files of the format are tests/fixtures/pth/ (tools/ref/make_pth_fixtures.py).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use groco_nn::pth::{self, PthValue};
use groco_train::checkpoint::{load_model, weights_metadata};
use groco_train::config::Config;
use groco_train::model::Model;
use tch::{Device, Kind, Tensor};

mod common;
use common::*;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pth").join(name)
}

fn overfit_config() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/overfit.toml")
}

/// A weights file of a freshly initialised `kind` network (ResNet-18 × `width`, `w`×`h`).
fn weights(dir: &Path, kind: &str, width: f64, size: (usize, usize)) -> (PathBuf, Model) {
    random_weights(dir, kind, width, size, 11, 7)
}

fn export(weights: &Path, out: &Path) {
    ok(groco(&["export", "--weights", s(weights), "--format", "pytorch", "--out", s(out)]));
}

fn bytes(t: &Tensor) -> Vec<u8> {
    let t = t.contiguous();
    let n = t.numel() * t.kind().elt_size_in_bytes();
    let mut v = vec![0u8; n];
    t.copy_data_u8(&mut v, t.numel());
    v
}

/// A fixed network input: RGB in [0, 1] and a ground prior with holes.
fn input(h: i64, w: i64) -> (Tensor, Tensor) {
    tch::manual_seed(99);
    let rgb = Tensor::rand([2, 3, h, w], (Kind::Float, Device::Cpu));
    let g = Tensor::rand([2, 1, h, w], (Kind::Float, Device::Cpu)) * 60.0 + 5.0;
    let ground = g.where_self(&Tensor::rand([2, 1, h, w], (Kind::Float, Device::Cpu)).gt(0.3), &g.zeros_like());
    (rgb, ground)
}

/// Every variable of `a` whose name passes `keep` equals `b`'s bit for bit.
fn assert_same_vars(a: &Model, b: &Model, keep: impl Fn(&str) -> bool) -> usize {
    let bv = b.vs.variables();
    let mut n = 0;
    for (k, t) in a.vs.variables() {
        if keep(&k) {
            assert_eq!(bytes(&t), bytes(&bv[&k]), "{k} differs");
            n += 1;
        }
    }
    n
}

fn predict(m: &Model, rgb: &Tensor, ground: &Tensor) -> Vec<u8> {
    let (d, _) = tch::no_grad(|| m.predict(rgb, ground, 0.1, 100.0)).unwrap();
    bytes(&d)
}

#[test]
fn groco_export_imports_bit_exactly_with_the_same_depth() {
    let dir = tempfile::tempdir().unwrap();
    let (w, original) = weights(dir.path(), "groco", 0.25, (96, 64));
    let exp = dir.path().join("released");
    export(&w, &exp);
    let run = dir.path().join("run");
    let said = ok(groco(&["import-weights", "--dir", s(&exp), "--out", s(&run)]));
    assert!(said.contains("imported groco resnet18 x0.25: 96x64 (from encoder.pth's width / height)"), "{said}");
    assert!(said.contains("θ (scale_param) = 2.500000") && said.contains("τ: the rule per sample"), "{said}");
    assert!(
        said.contains("ignored: ") && said.contains("num_batches_tracked") && said.contains("encoder.fc (unused)"),
        "{said}"
    );
    assert!(said.contains("pose network: none in the files"), "{said}");
    assert_eq!(names(&run), ["config.toml", "import.json", "weights.safetensors"]);
    assert_eq!(names(dir.path()), ["groco.safetensors", "released", "run"], "temporary files left behind");

    let (imported, cfg) = load_model(&run, Device::Cpu).unwrap();
    assert_eq!((cfg.data.dataset.width, cfg.data.dataset.height), (96, 64));
    assert_eq!((cfg.model.encoder.as_str(), cfg.model.width_mult), ("resnet18", 0.25));
    let n = assert_same_vars(&original, &imported, |k| !k.starts_with("pose"));
    assert!(n > 100, "{n} depth tensors");
    let (rgb, ground) = input(64, 96);
    assert_eq!(predict(&original, &rgb, &ground), predict(&imported, &rgb, &ground), "the depth differs");

    // The metadata of a trained checkpoint, and the untrained pose network marked as such.
    let meta = groco_nn::weights::read_metadata(&run.join("weights.safetensors")).unwrap();
    for k in ["format", "architecture", "encoder", "width_mult", "height", "width", "tau", "theta", "config"] {
        assert!(meta.contains_key(k), "metadata has no {k}");
    }
    assert_eq!((meta["architecture"].as_str(), meta["step"].as_str()), ("groco", "0"));
    assert_eq!(meta["pose_weights"], "untrained");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("import.json")).unwrap()).unwrap();
    assert_eq!(json["files"][0]["format"], "zip format, PyTorch >= 1.6");
    assert_eq!(json["input_size"], serde_json::json!([96, 64]));

    // --force replaces an earlier import only; a fixed τ and a camera's τ are recorded.
    let e = fails(groco(&["import-weights", "--dir", s(&exp), "--out", s(&run)]));
    assert!(e.contains("not empty") && e.contains("--force"), "{e}");
    let said = ok(groco(&["import-weights", "--dir", s(&exp), "--out", s(&run), "--force", "--tau", "0.3"]));
    assert!(said.contains("τ: 0.3 (--tau)"), "{said}");
    let (_, cfg) = load_model(&run, Device::Cpu).unwrap();
    assert_eq!(cfg.data.dataset.tau, groco_core::dataset::TauSetting::Fixed(0.3));
    let cam = dir.path().join("camera.toml");
    std::fs::write(&cam, camera_toml(96, 64)).unwrap();
    let said = ok(groco(&["import-weights", "--dir", s(&exp), "--out", s(&run), "--force", "--camera", s(&cam)]));
    assert!(said.contains("the rule with --camera's height 1.650 m"), "{said}");
    assert_eq!(names(&run), ["camera.toml", "config.toml", "import.json", "weights.safetensors"]);
    std::fs::write(run.join("notes.txt"), "mine").unwrap();
    let e = fails(groco(&["import-weights", "--dir", s(&exp), "--out", s(&run), "--force"]));
    assert!(e.contains("notes.txt"), "{e}");

    // Sizes: the flags override the file's; without either the error says what to pass.
    let said = ok(groco(&["import-weights", "--dir", s(&exp), "--out", s(&dir.path().join("r2")), "--width", "128"]));
    assert!(said.contains(": 128x64 (from --width, encoder.pth's height)"), "{said}");
    let mut enc = pth::load(&exp.join("encoder.pth")).unwrap();
    enc.retain(|(k, _)| k != "height" && k != "width");
    let bare = dir.path().join("bare_encoder.pth");
    pth::save(&bare, &enc).unwrap();
    let depth = exp.join("depth.pth");
    let args = ["import-weights", "--encoder", s(&bare), "--depth", s(&depth), "--out"];
    let e = fails(groco(&[&args[..], &[s(&dir.path().join("r3"))]].concat()));
    assert!(e.contains("bare_encoder.pth") && e.contains("pass --width W --height H"), "{e}");
    let r4 = dir.path().join("r4");
    ok(groco(&[&args[..], &[s(&r4), "--width", "96", "--height", "64"]].concat()));
    let e = fails(groco(&[&args[..], &[s(&dir.path().join("r5")), "--width", "90", "--height", "64"]].concat()));
    assert!(e.contains("multiples of 32"), "{e}");
    assert!(!dir.path().join("r3").exists() && !dir.path().join("r5").exists());
}

fn camera_toml(w: usize, h: usize) -> String {
    format!(
        "[intrinsics]\nfx = {}\nfy = {}\ncx = {}\ncy = {}\nwidth = {w}\nheight = {h}\n\n[mount]\nheight_m = 1.65\n\
         pitch_deg = 0.0\nroll_deg = 0.0\n",
        0.58 * w as f64,
        1.92 * h as f64,
        0.5 * w as f64,
        0.5 * h as f64
    )
}

/// Monodepth2's pose files of `model`'s pose network: `pose_encoder.pth` (torchvision keys under
/// `encoder.`, with `fc` and `num_batches_tracked`) and `pose.pth` (`net.0` ... `net.3`).
fn save_pose_files(model: &Model, dir: &Path) {
    let mut vars: Vec<(String, Tensor)> = model.vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let (mut pe, mut p) = (Vec::new(), Vec::new());
    for (k, t) in vars {
        let plain = PthValue::Tensor(t.detach().contiguous().copy());
        if let Some(rest) = k.strip_prefix("pose_encoder.") {
            if let Some(bn) = rest.strip_suffix(".running_var") {
                pe.push((format!("{bn}.num_batches_tracked"), PthValue::Tensor(Tensor::from(5i64))));
            }
            pe.push((rest.to_owned(), plain));
        } else if let Some(rest) = k.strip_prefix("pose.") {
            p.push((rest.to_owned(), plain));
        }
    }
    let c4 = model.pose.encoder().num_ch_enc()[4];
    pe.push(("encoder.fc.weight".into(), PthValue::Tensor(Tensor::zeros([1000, c4], (Kind::Float, Device::Cpu)))));
    pe.push(("encoder.fc.bias".into(), PthValue::Tensor(Tensor::zeros([1000], (Kind::Float, Device::Cpu)))));
    assert_eq!(p.len(), 8, "net.0 ... net.3, weight and bias");
    pth::save(&dir.join("pose_encoder.pth"), &pe).unwrap();
    pth::save(&dir.join("pose.pth"), &p).unwrap();
}

#[test]
fn monodepth2_four_files_import_with_the_pose_network() {
    let dir = tempfile::tempdir().unwrap();
    let (w, original) = weights(dir.path(), "monodepth2", 0.25, (96, 64));
    let exp = dir.path().join("mono_96x64");
    export(&w, &exp);
    save_pose_files(&original, &exp);
    let run = dir.path().join("run");
    let f = |n: &str| exp.join(n).to_str().unwrap().to_owned();
    let said = ok(groco(&[
        "import-weights",
        "--encoder",
        &f("encoder.pth"),
        "--depth",
        &f("depth.pth"),
        "--pose-encoder",
        &f("pose_encoder.pth"),
        "--pose",
        &f("pose.pth"),
        "--out",
        s(&run),
    ]));
    assert!(said.contains("imported monodepth2 resnet18 x0.25 + pose resnet18 x0.25: 96x64"), "{said}");
    assert!(said.contains("pose.pth (zip format, PyTorch >= 1.6): 8 entries, 8 tensors imported"), "{said}");
    assert!(!said.contains("pose network: none"), "{said}");
    let (imported, cfg) = load_model(&run, Device::Cpu).unwrap();
    assert_eq!(cfg.model.kind, groco_train::config::ModelKind::Monodepth2);
    assert_eq!((cfg.model.pose_width_mult, cfg.model.rotation_scale, cfg.model.translation_scale), (0.25, 0.01, 0.01));
    assert_eq!(assert_same_vars(&original, &imported, |_| true), original.vs.variables().len());
    let (rgb, ground) = input(64, 96);
    assert_eq!(predict(&original, &rgb, &ground), predict(&imported, &rgb, &ground));
    let pose = |m: &Model| {
        let (a, t) = tch::no_grad(|| m.pose.forward_t(&rgb, &rgb.flip([3]), false));
        (bytes(&a), bytes(&t))
    };
    assert_eq!(pose(&original), pose(&imported), "the pose differs");
    let meta = groco_nn::weights::read_metadata(&run.join("weights.safetensors")).unwrap();
    assert!(!meta.contains_key("pose_weights"), "a trained pose network is not marked untrained");
    // --dir takes the pose files when both are there, and refuses one without the other.
    let said = ok(groco(&["import-weights", "--dir", s(&exp), "--out", s(&dir.path().join("run2"))]));
    assert!(said.contains("+ pose resnet18 x0.25"), "{said}");
    std::fs::remove_file(exp.join("pose.pth")).unwrap();
    let e = fails(groco(&["import-weights", "--dir", s(&exp), "--out", s(&dir.path().join("run3"))]));
    assert!(e.contains("pose_encoder.pth without pose.pth"), "{e}");
}

/// Runs an import expected to fail: the error must name `file` and `key` (when given), nothing
/// may appear under --out nor beside it.
fn refused(dir: &Path, encoder: &Path, depth: &Path, wants: &[&str]) -> String {
    let out = dir.join("out");
    let before = names(dir);
    let e = fails(groco_in(dir, &["import-weights", "--encoder", s(encoder), "--depth", s(depth), "--out", s(&out)]));
    for w in wants {
        assert!(e.contains(w), "the error does not say {w:?}: {e}");
    }
    assert!(!out.exists(), "--out written: {e}");
    assert_eq!(names(dir), before, "files left behind");
    e
}

#[test]
fn bad_inputs_are_refused_naming_file_and_key_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let (w, _) = weights(dir.path(), "groco", 0.25, (96, 64));
    let exp = dir.path().join("released");
    export(&w, &exp);
    let (enc, dep) = (exp.join("encoder.pth"), exp.join("depth.pth"));
    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    type Edit<'a> = &'a dyn Fn(&mut Vec<(String, PthValue)>);
    let edited = |name: &str, f: Edit| {
        let mut e = pth::load(&dep).unwrap();
        f(&mut e);
        let p = dir.path().join(name);
        pth::save(&p, &e).unwrap();
        p
    };
    // A missing key, a mis-shaped one, an unexpected one, listed with their shapes.
    let p = edited("no_key.pth", &|e| e.retain(|(k, _)| k != "decoder.0.conv.conv.weight"));
    refused(&bad, &enc, &p, &["1 missing", "depth.pth: decoder.0.conv.conv.weight [", "no_key.pth", "nothing written"]);
    let p = edited("shape.pth", &|e| {
        e.iter_mut().find(|(k, _)| k == "decoder.0.conv.conv.bias").unwrap().1 =
            PthValue::Tensor(Tensor::zeros([3], (Kind::Float, Device::Cpu)));
        e.push(("decoder.extra".into(), PthValue::Int(3)));
    });
    let e = refused(&bad, &enc, &p, &["1 mis-shaped", "decoder.0.conv.conv.bias is a Float tensor [3]", "shape.pth"]);
    assert!(e.contains("1 unexpected") && e.contains("depth.pth: decoder.extra an int (3)"), "{e}");
    let p = edited("nan.pth", &|e| {
        let t = Tensor::from_slice(&[f32::NAN]).view([1, 1, 1, 1]);
        e.iter_mut().find(|(k, _)| k == "scale_param").unwrap().1 = PthValue::Tensor(t);
    });
    refused(&bad, &enc, &p, &["nan.pth: tensor scale_param holds a NaN"]);
    // The files of two models; swapped files.
    let (w2, _) = weights(dir.path(), "monodepth2", 0.25, (96, 64));
    let exp2 = dir.path().join("md2");
    export(&w2, &exp2);
    refused(&bad, &exp2.join("encoder.pth"), &dep, &["takes 3 input channels", "two different models"]);
    refused(&bad, &dep, &enc, &["no tensor encoder.conv1.weight", "are the files swapped?"]);
    // A non-tensor object, pickled code, the tiny fixtures (parsed, then not a ResNet).
    refused(&bad, &fixture("custom_object.pth"), &dep, &["custom_object.pth", "key \"net\"", "__main__.Custom"]);
    let e = refused(&bad, &enc, &fixture("malicious.pth"), &["malicious.pth", "refused", "encoder.conv1.weight"]);
    assert!(e.contains("io.open") && e.contains("pickled code, not run"), "{e}");
    assert!(!bad.join("groco_pickle_ran").exists(), "the pickle ran");
    refused(&bad, &fixture("groco_encoder_legacy.pth"), &dep, &["groco_encoder_legacy.pth", "[0, 0, 0, 0] basic"]);
    // A truncated file, not a .pth, a directory, a missing file.
    let bytes = std::fs::read(&enc).unwrap();
    let cut = dir.path().join("cut.pth");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    refused(&bad, &cut, &dep, &["--encoder", "cut.pth: "]);
    let text = dir.path().join("notes.pth");
    std::fs::write(&text, "just text\n").unwrap();
    refused(&bad, &enc, &text, &["notes.pth: not a PyTorch .pth file"]);
    refused(&bad, &enc, &bad, &["bad: is a directory"]);
    refused(&bad, &dir.path().join("none.pth"), &dep, &["none.pth"]);
    let e = fails(groco(&["import-weights", "--out", s(&bad.join("o"))]));
    assert!(e.contains("--dir DIR, or --encoder"), "{e}");
}

/// groco-nn's libtorch loader (`pth::load`, the reader of `groco export`'s own files) reads
/// neither the legacy format nor a Python `state_dict()` (an OrderedDict): why import-weights has
/// its own reader.
#[test]
fn libtorch_reader_reads_neither_legacy_files_nor_state_dicts() {
    let e = pth::load(&fixture("groco_encoder_legacy.pth")).unwrap_err().to_string();
    assert!(e.contains("groco_encoder_legacy.pth") && e.contains("zip archive"), "{e}");
    let e = pth::load(&fixture("groco_encoder_zip.pth")).unwrap_err().to_string();
    assert!(e.contains("OrderedDict"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// PyTorch parity: tools/ref/nets_ref.py's fill of the ResNet-18 GroCo depth net, whose depth
// PyTorch computed into crates/groco-nn/tests/fixtures/nets_depth.safetensors (mirrors
// crates/groco-nn/tests/networks.rs).

fn fnv1a32(key: &str) -> u32 {
    key.bytes().fold(2166136261u32, |h, b| (h ^ b as u32).wrapping_mul(16777619))
}

fn hash_uniform(key: &str, n: usize) -> Vec<f64> {
    let seed = (fnv1a32(key) as u64) << 32;
    (0..n as u64)
        .map(|i| {
            let mut z = seed.wrapping_add(i).wrapping_add(0x9E3779B97F4A7C15);
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
            z ^= z >> 31;
            2.0 * ((z >> 40) as f64 / (1u64 << 24) as f64) - 1.0
        })
        .collect()
}

fn fill_values(key: &str, shape: &[i64]) -> Vec<f32> {
    let n: i64 = shape.iter().product();
    let u = hash_uniform(key, n as usize);
    let f = |a: f64, b: f64| u.iter().map(|&x| (a + b * x) as f32).collect::<Vec<f32>>();
    match key.rsplit('.').next().unwrap() {
        "scale_param" => f(3.0, 0.25),
        "running_var" => f(0.75, 0.25),
        "running_mean" | "bias" => f(0.0, 0.1),
        "weight" if shape.len() == 1 => f(1.0, 0.1),
        "weight" => f(0.0, (3.0 / (n / shape[0]) as f64).sqrt()),
        _ => panic!("no fill rule for {key}"),
    }
}

fn fixture_f32(st: &safetensors::SafeTensors, key: &str) -> Option<Vec<f32>> {
    let v = st.tensor(key).ok()?;
    Some(v.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
}

#[test]
fn imported_depth_matches_pytorch_on_the_reference_fixture() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Config::parse(
        "[model]\nkind = \"groco\"\nencoder = \"resnet18\"\npose_width_mult = 0.25\n\n[data.dataset]\nheight = 64\n\
         width = 96\n",
        Path::new("t.toml"),
    )
    .unwrap();
    let model = Model::new(&cfg.model, &cfg.loss, cfg.data.dataset.max_ground_depth_m, Device::Cpu).unwrap();
    tch::no_grad(|| {
        for (k, mut t) in model.vs.variables().into_iter().filter(|(k, _)| !k.starts_with("pose")) {
            t.copy_(&Tensor::from_slice(&fill_values(&k, &t.size())).reshape(t.size()));
        }
    });
    let w = dir.path().join("filled.safetensors");
    groco_nn::weights::save_var_store(&w, &model.vs, &weights_metadata(&cfg, &model, 0)).unwrap();
    let exp = dir.path().join("exp");
    export(&w, &exp);
    let run = dir.path().join("run");
    ok(groco(&["import-weights", "--dir", s(&exp), "--out", s(&run)]));
    let (imported, _) = load_model(&run, Device::Cpu).unwrap();

    let rgb: Vec<f32> = hash_uniform("input.rgb", 3 * 64 * 96).iter().map(|&x| (0.5 + 0.5 * x) as f32).collect();
    let mask = hash_uniform("input.ground.mask", 64 * 96);
    let ground: Vec<f32> = hash_uniform("input.ground", 64 * 96)
        .iter()
        .zip(&mask)
        .map(|(&x, &m)| if m < -0.3 { 0.0 } else { (60.0 + 40.0 * x) as f32 })
        .collect();
    let rgb = Tensor::from_slice(&rgb).reshape([1, 3, 64, 96]);
    let ground = Tensor::from_slice(&ground).reshape([1, 1, 64, 96]);
    let pred = groco_nn::depth_net::predict_metric_depth(&imported.depth, &rgb, Some(&ground), 0.1, 100.0).unwrap();
    let flat = Vec::<f32>::try_from(pred.flatten(0, -1)).unwrap();

    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../groco-nn/tests/fixtures/nets_depth.safetensors");
    let data = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&data).unwrap();
    let name = "groco_r18.predicted";
    let (got, want): (Vec<f32>, Vec<f32>) = match fixture_f32(&st, &format!("{name}.full")) {
        Some(full) => (flat.clone(), full),
        None => {
            let samples = fixture_f32(&st, &format!("{name}.samples")).expect("samples");
            let m = samples.len();
            ((0..m).map(|k| flat[k * flat.len() / m]).collect(), samples)
        }
    };
    let scale = want.iter().fold(0f64, |a, &x| a.max(x.abs() as f64));
    let err = got.iter().zip(&want).fold(0f64, |a, (&g, &w)| a.max((g as f64 - w as f64).abs()));
    assert!(scale > 0.0 && err <= 1e-4 * scale, "imported vs PyTorch: max |diff| {err} (scale {scale})");
}

// ---------------------------------------------------------------------------------------------
// train --init and infer --save mm-png.

fn synth_world(dir: &Path) -> PathBuf {
    let world = dir.join("world");
    let args = ["synth", "--out", s(&world), "--drives", "2", "--frames", "6", "--width", "320", "--height", "96"];
    ok(groco(&args));
    world
}

fn tensors(path: &Path) -> HashMap<String, Tensor> {
    let (m, _) = load_model(path, Device::Cpu).unwrap();
    m.vs.variables()
}

#[test]
fn train_init_starts_a_new_run_from_imported_weights_and_refuses_other_architectures() {
    let dir = tempfile::tempdir().unwrap();
    let world = synth_world(dir.path());
    // The overfit config's depth network (ResNet-18 x0.25 at 192x64), imported from its export.
    let (w, _) = weights(dir.path(), "groco", 0.25, (192, 64));
    let exp = dir.path().join("released");
    export(&w, &exp);
    let imported = dir.path().join("imported");
    ok(groco(&["import-weights", "--dir", s(&exp), "--out", s(&imported)]));
    let config = overfit_config();
    let train = |out: &Path, extra: &[&str]| {
        let mut a = vec!["train", "--config", s(&config), "--data", s(&world), "--out", s(out), "--no-progress"];
        a.extend_from_slice(extra);
        groco(&a)
    };
    let run = dir.path().join("run");
    let o = train(&run, &["--init", s(&imported), "--max-steps", "2"]);
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(ok(o).contains("done after 2 steps"));
    assert!(log.contains("--init") && log.contains("pose network starts from scratch"), "{log}");
    assert!(log.contains("θ = 2.5000 from the checkpoint"), "{log}");
    // The step-0 checkpoint holds the imported depth network exactly, its pose network the
    // config's fresh one; then training changes the weights.
    let init = tensors(&imported);
    let step0 = tensors(&run.join("checkpoints/step_00000000/weights.safetensors"));
    let last = tensors(&run);
    let mut depth = 0;
    for (k, t) in &step0 {
        if k.starts_with("pose") {
            continue;
        }
        assert_eq!(bytes(t), bytes(&init[k]), "{k}: not the imported weights");
        depth += 1;
    }
    assert!(depth > 100);
    // The import's untrained pose network is ResNet-18 x1 (the default), the config's x0.25.
    let conv1 = "pose_encoder.encoder.conv1.weight";
    assert_eq!((init[conv1].size()[0], step0[conv1].size()[0]), (64, 16));
    let changed = step0.iter().filter(|(k, t)| !k.starts_with("pose") && bytes(t) != bytes(&last[*k])).count();
    assert!(changed > 50, "only {changed} depth tensors changed in 2 steps");
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("checkpoints/step_00000002/state.json")).unwrap()).unwrap();
    assert_eq!(state["step"], 2);

    // From a trained run the pose network comes along.
    let run2 = dir.path().join("run2");
    let o = train(&run2, &["--init", s(&run), "--max-steps", "1"]);
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    ok(o);
    assert!(log.contains("the pose network too"), "{log}");
    let (a, b) = (tensors(&run), tensors(&run2.join("checkpoints/step_00000000/weights.safetensors")));
    assert!(a.iter().all(|(k, t)| bytes(t) == bytes(&b[k])), "run2 did not start from run's weights");

    // Another architecture is refused, listing the keys, before anything is written.
    let other = dir.path().join("resnet34.toml");
    let text = std::fs::read_to_string(&config).unwrap().replace("encoder = \"resnet18\"", "encoder = \"resnet34\"");
    std::fs::write(&other, text.replace("width_mult = 0.25\n", "width_mult = 0.5\n")).unwrap();
    let run3 = dir.path().join("run3");
    let e =
        fails(groco(&["train", "--config", s(&other), "--data", s(&world), "--out", s(&run3), "--init", s(&imported)]));
    assert!(e.contains("model.encoder: resnet18 (checkpoint) vs resnet34 (config)"), "{e}");
    assert!(e.contains("model.width_mult: 0.25 (checkpoint) vs 0.5 (config)"), "{e}");
    assert!(!run3.exists(), "the refused run wrote {}", run3.display());
    let e = fails(train(&run, &["--init", s(&imported), "--resume"]));
    assert!(e.contains("--resume") && e.contains("--init"), "{e}");
}

#[test]
fn infer_writes_the_millimetre_png_of_the_depth() {
    let dir = tempfile::tempdir().unwrap();
    let (w, _) = weights(dir.path(), "groco", 0.25, (96, 64));
    let imgs = dir.path().join("imgs");
    std::fs::create_dir(&imgs).unwrap();
    let (iw, ih) = (120usize, 80usize);
    let rgb: Vec<u8> = (0..iw * ih * 3).map(|i| ((i * 37) % 251) as u8).collect();
    groco_core::io::png::write_rgb8_png(&imgs.join("a.png"), iw, ih, &rgb).unwrap();
    let cam = dir.path().join("camera.toml");
    std::fs::write(&cam, camera_toml(iw, ih)).unwrap();
    let out = dir.path().join("out");
    let args = ["infer", "--weights", s(&w), "--input", s(&imgs), "--camera", s(&cam), "--out", s(&out)];
    ok(groco(&[&args[..], &["--save", "npy,png,mm-png"]].concat()));
    assert_eq!(names(&out), ["a.depth.npy", "a.depth.png", "a.depth_mm.png", "a.json"]);
    let npy = groco_core::io::npy::read_depth_npy(&out.join("a.depth.npy")).unwrap();
    // read_depth_png gives value / 256: ×256 is the raw uint16.
    let mm = groco_core::io::png::read_depth_png(&out.join("a.depth_mm.png")).unwrap();
    assert_eq!((mm.width, mm.height), (iw, ih));
    let raw = |i: usize| (mm.data_m[i] * 256.0) as u32;
    let (x, y) = (37, 51);
    let i = y * iw + x;
    assert!(npy.data_m[i] > 0.1 && npy.data_m[i] < 65.0, "{}", npy.data_m[i]);
    assert_eq!(raw(i), (npy.data_m[i] as f64 * 1000.0).round() as u32, "pixel ({x}, {y})");
    for (j, &d) in npy.data_m.iter().enumerate() {
        assert_eq!(raw(j), ((d as f64 * 1000.0).round().min(65535.0)) as u32, "pixel {j}");
    }
    // The default outputs are unchanged: no millimetre PNG unless asked for.
    let out2 = dir.path().join("out2");
    let args = ["infer", "--weights", s(&w), "--input", s(&imgs), "--camera", s(&cam), "--out", s(&out2)];
    ok(groco(&args));
    assert!(out2.join("a.depth.png").is_file() && !out2.join("a.depth_mm.png").exists());
}
