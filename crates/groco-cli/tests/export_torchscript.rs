//! `groco export --format torchscript`: the written module, loaded back through libtorch
//! (`tch::CModule::load`, what `torch::jit::load` is), gives what groco's own forward
//! (`Model::predict` of the library-loaded weights, as `groco infer` runs it) gives, on inputs other
//! than the trace's, at batch 1 and 2, for GroCo (with a prior image or the camera) and monodepth2.
//! Python's `torch.jit.load` is checked by hand: tools/ref/torchscript_check.py (docs/export.md).

use std::path::{Path, PathBuf};
use std::process::Output;

use groco_core::geometry::PixelAlignment;
use groco_core::{Camera, CameraMount, Intrinsics};
use groco_nn::depth_net::{clip_ground_prior, DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
use groco_train::checkpoint::load_model;
use groco_train::model::Model;
use tch::{CModule, Device, IValue, Kind, Tensor};

mod common;
use common::*;

const H: i64 = 64;
const W: i64 = 96;

/// A weights file of a freshly initialised `kind` network (ResNet-18 ×0.25, H×W).
fn weights(dir: &Path, kind: &str) -> PathBuf {
    random_weights(dir, kind, 0.25, (W as usize, H as usize), 11, 3).0
}

fn export(weights: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["export", "--weights", s(weights), "--format", "torchscript", "--out", s(out)];
    args.extend_from_slice(extra);
    groco(&args)
}

/// A level-ish camera's prior for image `i` of a batch, with a few pixels beyond 100 m (which
/// count as no ground) and some NaN (idem).
fn prior(n: i64) -> Tensor {
    let maps: Vec<Tensor> = (0..n)
        .map(|i| {
            let k = Intrinsics::new(
                0.6 * W as f64,
                1.9 * H as f64,
                0.5 * W as f64 + i as f64,
                0.45 * H as f64,
                W as usize,
                H as usize,
            )
            .unwrap();
            let mount =
                CameraMount::Angles { height_m: 1.5 + 0.2 * i as f64, pitch_deg: -1.0 - i as f64, roll_deg: 0.5 };
            let cam = Camera::with_plane(k, mount.ground_plane().unwrap());
            let mut g = cam.ground_prior_at(W as usize, H as usize, PixelAlignment::Exact, None).data_m;
            for (j, v) in g.iter_mut().enumerate() {
                if j % 97 == 5 {
                    *v = 150.0;
                } else if j % 211 == 7 {
                    *v = f32::NAN;
                }
            }
            Tensor::from_slice(&g).view([1, 1, H, W])
        })
        .collect();
    Tensor::cat(&maps, 0)
}

fn rgb(n: i64, seed: i64) -> Tensor {
    tch::manual_seed(seed);
    Tensor::rand([n, 3, H, W], (Kind::Float, Device::Cpu))
}

fn tensor(v: &IValue) -> Tensor {
    match v {
        IValue::Tensor(t) => t.shallow_clone(),
        v => panic!("not a tensor: {v:?}"),
    }
}

/// The outputs of `m.forward(inputs)`: a tuple's tensors, or the one tensor.
fn run(m: &CModule, inputs: &[Tensor]) -> Vec<Tensor> {
    let args: Vec<IValue> = inputs.iter().map(|t| IValue::Tensor(t.shallow_clone())).collect();
    match m.forward_is(&args).unwrap() {
        IValue::Tuple(v) => v.iter().map(tensor).collect(),
        v => vec![tensor(&v)],
    }
}

/// max |a − b| / max(|b|, floor) over all elements; asserts equal shapes and finite values.
fn max_rel(a: &Tensor, b: &Tensor, floor: f64) -> f64 {
    assert_eq!(a.size(), b.size());
    assert_eq!(a.kind(), Kind::Float);
    let d = (a - b).abs() / b.abs().clamp_min(floor);
    let m = d.max().double_value(&[]);
    assert!(m.is_finite(), "non-finite outputs");
    m
}

/// The TorchScript code of the module file (its `code/*.py` records).
fn module_code(path: &Path) -> String {
    let mut z = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut code = String::new();
    for i in 0..z.len() {
        let mut f = z.by_index(i).unwrap();
        if f.name().contains("/code/") && f.name().ends_with(".py") {
            std::io::Read::read_to_string(&mut f, &mut code).unwrap();
        }
    }
    assert!(!code.is_empty(), "{}: no code records", path.display());
    code
}

/// The module follows its inputs' device: no op pinned to the trace's CPU (which a traced graph
/// records for every tensor it creates or converts), and the inputs carry their names.
fn assert_device_free_and_named(path: &Path, signature: &str) {
    let code = module_code(path);
    assert!(!code.contains("\"cpu\""), "{}: ops pinned to the CPU:\n{code}", path.display());
    assert!(code.contains(signature), "{}: no `{signature}` in\n{code}", path.display());
}

/// groco's forward of the weights loaded by the library, as `groco infer` runs it.
fn reference(model: &Model, rgb: &Tensor, prior: &Tensor) -> (Tensor, Option<Tensor>) {
    let g = clip_ground_prior(prior, model.max_ground_depth_m);
    model.predict(rgb, &g, DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M).unwrap()
}

#[test]
fn groco_module_equals_groco_forward_at_batch_1_and_2() {
    let dir = tempfile::tempdir().unwrap();
    let w = weights(dir.path(), "groco");
    let out = dir.path().join("model.pt");
    let said = ok(export(&w, &out, &[]));
    assert!(said.contains("image, ground_prior -> depth, attention"), "{said}");
    assert_device_free_and_named(&out, "image: Tensor,\n    ground_prior: Tensor)");
    let m = CModule::load(&out).unwrap();
    let (model, _) = load_model(&w, Device::Cpu).unwrap();
    for n in [1, 2] {
        let (x, g) = (rgb(n, 100 + n), prior(n));
        let outs = run(&m, &[x.shallow_clone(), g.shallow_clone()]);
        assert_eq!(outs.len(), 2, "depth and attention");
        let (d, a) = reference(&model, &x, &g);
        let a = a.unwrap();
        assert_eq!(outs[0].size(), [n, 1, H, W]);
        let (rd, ra) = (max_rel(&outs[0], &d, 1e-6), max_rel(&outs[1], &a, 1e-3));
        eprintln!("groco, batch {n}: max relative difference depth {rd:e}, attention {ra:e}");
        assert!(rd <= 1e-5 && ra <= 1e-5, "batch {n}: depth differs by {rd:e}, attention by {ra:e} (relative)");
        // The prior is fused where valid: zeroed beyond 100 m and NaN, so no attention there.
        let invalid = g.gt(100.0).logical_or(&g.isnan()).logical_or(&g.le(0.0));
        assert_eq!(outs[1].masked_select(&invalid).abs().max().double_value(&[]), 0.0);
        assert!(outs[1].max().double_value(&[]) > 0.0, "no attention anywhere");
        // Not constant in its inputs (a trace that baked the example inputs in would be).
        let other = run(&m, &[&x * 0.5, g.shallow_clone()]);
        assert!(max_rel(&other[0], &outs[0], 1e-6) > 1e-3, "the depth does not depend on the image");
        let (d2, _) = reference(&model, &(&x * 0.5), &g);
        assert!(max_rel(&other[0], &d2, 1e-6) <= 1e-5);
    }
    // A wrong size is libtorch's error, not a crash (H x W are fixed).
    let args = [IValue::Tensor(Tensor::rand([1, 3, 32, 32], (Kind::Float, Device::Cpu))), IValue::Tensor(prior(1))];
    assert!(m.forward_is(&args).is_err());
}

#[test]
fn camera_inputs_compute_groco_cores_prior_in_the_graph() {
    let dir = tempfile::tempdir().unwrap();
    let w = weights(dir.path(), "groco");
    let out = dir.path().join("cam.pt");
    ok(export(&w, &out, &["--camera-inputs"]));
    assert_device_free_and_named(&out, "roll_deg: Tensor)");
    let m = CModule::load(&out).unwrap();
    let (model, _) = load_model(&w, Device::Cpu).unwrap();
    // Two different cameras: fx, fy, cx, cy, height_m, pitch_deg, roll_deg.
    let cams = [[55.0, 120.0, 47.0, 30.0, 1.65, -2.0, 1.5], [62.0, 118.0, 50.5, 27.0, 2.2, 3.0, -4.0]];
    for n in [1usize, 2] {
        let x = rgb(n as i64, 7 + n as i64);
        let mut inputs = vec![x.shallow_clone()];
        for j in 0..7 {
            let v: Vec<f32> = cams[..n].iter().map(|c| c[j] as f32).collect();
            inputs.push(Tensor::from_slice(&v));
        }
        let outs = run(&m, &inputs);
        assert_eq!(outs.len(), 3, "depth, attention, ground_prior");
        let g = &outs[2];
        for (i, c) in cams[..n].iter().enumerate() {
            let k = Intrinsics::new(c[0], c[1], c[2], c[3], W as usize, H as usize).unwrap();
            let mount = CameraMount::Angles { height_m: c[4], pitch_deg: c[5], roll_deg: c[6] };
            let cam = Camera::with_plane(k, mount.ground_plane().unwrap());
            let want = cam.ground_prior_at(W as usize, H as usize, PixelAlignment::Exact, Some(100.0)).data_m;
            let want = Tensor::from_slice(&want).view([1, 1, H, W]);
            let got = g.narrow(0, i as i64, 1);
            // Same ground pixels (a pixel within float rounding of 100 m or of the horizon may
            // differ), same depths.
            let disagree = got.gt(0.0).logical_xor(&want.gt(0.0)).sum(Kind::Int64).int64_value(&[]);
            assert!(disagree <= 2, "camera {i}: {disagree} pixels differ in having ground");
            let valid = got.gt(0.0).logical_and(&want.gt(0.0));
            assert!(valid.sum(Kind::Int64).int64_value(&[]) > H * W / 5, "camera {i}: little ground");
            let rel = max_rel(&got.masked_select(&valid), &want.masked_select(&valid), 1e-6);
            eprintln!("camera {i}: prior max relative difference {rel:e}, {disagree} pixels differ in having ground");
            assert!(rel <= 1e-4, "camera {i}: prior differs by {rel:e} (relative)");
        }
        let (d, a) = tch::no_grad(|| model.predict(&x, g, DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M)).unwrap();
        let (rd, ra) = (max_rel(&outs[0], &d, 1e-6), max_rel(&outs[1], &a.unwrap(), 1e-3));
        eprintln!("groco camera inputs, batch {n}: max relative difference depth {rd:e}, attention {ra:e}");
        assert!(rd <= 1e-5 && ra <= 1e-5, "batch {n}: depth differs by {rd:e}, attention by {ra:e} (relative)");
    }
}

#[test]
fn monodepth2_module_takes_the_image_alone() {
    let dir = tempfile::tempdir().unwrap();
    let w = weights(dir.path(), "monodepth2");
    let out = dir.path().join("md2.pt");
    let said = ok(export(&w, &out, &[]));
    assert!(said.contains("image -> depth"), "{said}");
    assert_device_free_and_named(&out, "image: Tensor)");
    let m = CModule::load(&out).unwrap();
    let (model, _) = load_model(&w, Device::Cpu).unwrap();
    for n in [1, 2] {
        let x = rgb(n, 40 + n);
        let outs = run(&m, &[x.shallow_clone()]);
        assert_eq!(outs.len(), 1, "depth only");
        let zeros = Tensor::zeros([n, 1, H, W], (Kind::Float, Device::Cpu));
        let (d, a) = model.predict(&x, &zeros, DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M).unwrap();
        assert!(a.is_none());
        let r = max_rel(&outs[0], &d, 1e-6);
        eprintln!("monodepth2, batch {n}: max relative difference depth {r:e}");
        assert!(r <= 1e-5, "batch {n}: depth differs by {r:e} (relative)");
    }
    let e = fails(export(&w, &dir.path().join("cam.pt"), &["--camera-inputs"]));
    assert!(e.contains("--camera-inputs needs a GroCo model"), "{e}");
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("md2.json")).unwrap()).unwrap();
    assert_eq!(meta["inputs"], "image");
    assert_eq!(meta["outputs"], "depth");
    assert_eq!(meta["architecture"], "monodepth2");
}

#[test]
fn metadata_beside_the_module_has_the_onnx_keys_and_the_models_values() {
    let dir = tempfile::tempdir().unwrap();
    let w = weights(dir.path(), "groco");
    let out = dir.path().join("model.pt");
    ok(export(&w, &out, &[]));
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("model.json")).unwrap()).unwrap();
    assert_eq!(meta["format"], "groco-torchscript-v1");
    assert_eq!(meta["input_height"], H);
    assert_eq!(meta["input_width"], W);
    assert_eq!(meta["inputs"], "image,ground_prior");
    assert_eq!(meta["outputs"], "depth,attention");
    assert_eq!(meta["units"], "metres");
    assert_eq!(meta["encoder"], "resnet18");
    assert_eq!(meta["max_ground_depth_m"], 100.0);
    assert_eq!(meta["training_step"], 3);
    let (model, _) = load_model(&w, Device::Cpu).unwrap();
    let theta = model.depth.theta().unwrap().double_value(&[]);
    assert!((meta["theta"].as_f64().unwrap() - theta).abs() < 1e-6, "{} vs θ {theta}", meta["theta"]);
    assert!(meta["tau"].is_object(), "tau: {}", meta["tau"]);

    // The keys of the ONNX export's metadata_props, all present.
    use prost::Message;
    let onnx = dir.path().join("model.onnx");
    ok(groco(&["export", "--weights", s(&w), "--format", "onnx", "--out", s(&onnx)]));
    let proto = tract_onnx::pb::ModelProto::decode(std::fs::read(&onnx).unwrap().as_slice()).unwrap();
    assert!(!proto.metadata_props.is_empty());
    for p in &proto.metadata_props {
        assert!(meta.get(&p.key).is_some(), "ONNX metadata key {} missing from model.json", p.key);
    }
}

#[test]
fn existing_outputs_are_refused_without_force_and_replaced_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let w = weights(dir.path(), "monodepth2");
    let out = dir.path().join("m.pt");
    std::fs::write(&out, b"keep me").unwrap();
    let e = fails(export(&w, &out, &[]));
    assert!(e.contains("already exists") && e.contains("--force") && e.contains("m.pt"), "{e}");
    assert_eq!(std::fs::read(&out).unwrap(), b"keep me");
    // The metadata JSON is guarded too.
    std::fs::remove_file(&out).unwrap();
    std::fs::write(dir.path().join("m.json"), b"{}").unwrap();
    let e = fails(export(&w, &out, &[]));
    assert!(e.contains("m.json") && e.contains("already exists"), "{e}");
    assert!(!out.exists());
    ok(export(&w, &out, &["--force"]));
    assert!(CModule::load(&out).is_ok());
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("m.json")).unwrap()).unwrap();
    assert_eq!(meta["format"], "groco-torchscript-v1");
    let mut names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["m.json", "m.pt", "monodepth2.safetensors"], "temporary files left behind");
    let e = fails(export(&w, dir.path(), &["--force"]));
    assert!(e.contains("is a directory"), "{e}");
    let e = fails(export(&w, &dir.path().join("meta.json"), &[]));
    assert!(e.contains("give a file name such as model.pt"), "{e}");
}
