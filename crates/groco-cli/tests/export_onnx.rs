//! `groco export --format onnx` (issue #18) checked by an independent runtime: the `tract-onnx`
//! crate loads the exported file, runs it at batch 2 and batch 1 from one loaded model (dynamic
//! batch), and its depth and attention equal groco's own forward (`Model::predict`, what
//! `groco infer` runs, through the groco-train library) within 1e-4 relative — on the shared
//! KITTI frame (data/kitti_object_000114, resized to the network input, with the ground prior of
//! its real calibration) and on random inputs, for ResNet-18 and ResNet-50 GroCo models, for the
//! plain and the `--camera-inputs` variant (whose in-graph prior must equal groco_core's prior of
//! that camera within 1e-4), and for a monodepth2 model (image only). Also the graph itself
//! (opset, no BatchNorm, op set, symbolic batch, metadata) and the refusals.
//!
//! The models are trained one step (`groco train --max-steps 1`) on a tiny synthetic world, once
//! per test process, so their BatchNorm statistics and θ are not the initial ones.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Arc, OnceLock};

use groco_core::geometry::ground::GROCO_GROUND_OFFSET_BELOW_LIDAR_M;
use groco_core::geometry::{Camera, CameraMount, ImageF32, Intrinsics, PixelAlignment};
use groco_core::io::image::{read_image_rgb8, resize_rgb8_antialiased};
use groco_core::kitti::calib::KittiCalib;
use groco_core::testing::shared_data;
use groco_nn::depth_net::{clip_ground_prior, DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
use groco_train::checkpoint::load_model;
use tract_onnx::pb::ModelProto;
use tract_onnx::prelude::{Framework, InferenceModelExt, IntoRunnable, TypedRunnableModel};

/// The agreement asked of the exported model: relative, per pixel.
const TOL: f64 = 1e-4;

/// The ops the export may use (the list, plus the element-wise helpers of the softplus,
/// the prior's zeroing and masking, and the camera variant's prior).
#[rustfmt::skip]
const ALLOWED_OPS: &[&str] = &[
    "Conv", "Relu", "MaxPool", "Add", "Resize", "Elu", "Sigmoid", "Concat", "Pad", "Mul", "Sub", "Div", "Clip",
    "Identity", "Abs", "Neg", "Exp", "Log", "Equal", "Where", "Greater", "LessOrEqual", "Cast", "Reciprocal",
    "Reshape", "Sin", "Cos", "And",
];

const CAMERA_INPUTS: [&str; 7] = ["fx", "fy", "cx", "cy", "height_m", "pitch_deg", "roll_deg"];

// ---------------------------------------------------------------------------------------------
// Running groco, the fixture runs

fn groco(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groco")).args(args).output().expect("running groco")
}

fn ok(args: &[&str]) -> Output {
    let o = groco(args);
    assert!(o.status.success(), "groco {args:?} failed:\n{}", String::from_utf8_lossy(&o.stderr));
    o
}

fn fails(args: &[&str]) -> String {
    let o = groco(args);
    assert!(!o.status.success(), "groco {args:?} should have failed:\n{}", String::from_utf8_lossy(&o.stdout));
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// This process's scratch directory under cargo's target tmp dir (those of finished processes
/// are removed).
fn root() -> &'static PathBuf {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        for e in std::fs::read_dir(&tmp).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(pid) = name.strip_prefix("export_onnx_").and_then(|p| p.parse::<u32>().ok()) {
                if !Path::new("/proc").join(pid.to_string()).exists() {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let root = tmp.join(format!("export_onnx_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        root
    })
}

fn world() -> &'static PathBuf {
    static WORLD: OnceLock<PathBuf> = OnceLock::new();
    WORLD.get_or_init(|| {
        let w = root().join("world");
        ok(&["synth", "--out", s(&w), "--drives", "2", "--frames", "6", "--width", "192", "--height", "64"]);
        w
    })
}

/// A run trained one step with configs/overfit.toml's settings but `kind`, `encoder` and the
/// network size `width`×`height`.
fn train(name: &str, kind: &str, encoder: &str, width: u32, height: u32) -> PathBuf {
    let config = root().join(format!("{name}.toml"));
    std::fs::write(
        &config,
        format!(
            "[model]\nkind = \"{kind}\"\nencoder = \"{encoder}\"\nwidth_mult = 0.25\npose_width_mult = 0.25\n\
             theta_init = \"median_ground\"\ntranslation_scale = 1.0\n\
             [train]\nmax_steps = 1\nbatch_size = 2\nworkers = 1\nlog_every = 1\nval_max_images = 2\n\
             [data]\nmax_train_lines = 4\n\
             [data.dataset]\nheight = {height}\nwidth = {width}\nflip_prob = 0.0\njitter = {{ prob = 0.0 }}\n"
        ),
    )
    .unwrap();
    let run = root().join(name);
    ok(&["train", "--config", s(&config), "--data", s(world()), "--out", s(&run), "--max-steps", "1", "--no-progress"]);
    run
}

fn r18() -> &'static PathBuf {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| train("groco_r18", "groco", "resnet18", 192, 64))
}

fn r50() -> &'static PathBuf {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| train("groco_r50", "groco", "resnet50", 128, 64))
}

fn md2() -> &'static PathBuf {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| train("md2_r18", "monodepth2", "resnet18", 192, 64))
}

/// `groco export --format onnx` of `run` to a fresh file.
fn export(run: &Path, camera_inputs: bool) -> PathBuf {
    let name = run.file_name().unwrap().to_string_lossy();
    let out = root().join(format!("{name}{}.onnx", if camera_inputs { "_camera" } else { "" }));
    let mut args = vec!["export", "--weights", s(run), "--format", "onnx", "--out", s(&out), "--force"];
    if camera_inputs {
        args.push("--camera-inputs");
    }
    ok(&args);
    out
}

// ---------------------------------------------------------------------------------------------
// The exported model in tract

struct Onnx {
    proto: ModelProto,
    plan: Arc<TypedRunnableModel>,
}

/// A float32 array with its shape.
#[derive(Clone, Debug)]
struct Array {
    shape: Vec<usize>,
    data: Vec<f32>,
}

impl Array {
    fn new(shape: &[usize], data: Vec<f32>) -> Self {
        assert_eq!(shape.iter().product::<usize>(), data.len());
        Array { shape: shape.to_vec(), data }
    }

    /// Batch elements `idx` (in that order) of an N×… array.
    fn pick(&self, idx: &[usize]) -> Array {
        let per = self.data.len() / self.shape[0];
        let data = idx.iter().flat_map(|&i| self.data[i * per..(i + 1) * per].iter().copied()).collect();
        let mut shape = self.shape.clone();
        shape[0] = idx.len();
        Array { shape, data }
    }

    fn tch(&self) -> tch::Tensor {
        let shape: Vec<i64> = self.shape.iter().map(|&d| d as i64).collect();
        tch::Tensor::from_slice(&self.data).view(shape.as_slice())
    }

    fn from_tch(t: &tch::Tensor) -> Array {
        let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        let t = t.to_kind(tch::Kind::Float).contiguous();
        Array { shape, data: Vec::<f32>::try_from(t.flatten(0, -1)).unwrap() }
    }
}

/// Loads `path` with tract (its own ONNX protobuf reader), optimised once with the batch symbolic.
fn load(path: &Path) -> Onnx {
    let onnx = tract_onnx::onnx();
    let proto = onnx.proto_model_for_path(path).unwrap_or_else(|e| panic!("tract reading {}: {e:?}", path.display()));
    let plan = onnx
        .model_for_path(path)
        .and_then(|m| m.into_optimized())
        .and_then(|m| m.into_runnable())
        .unwrap_or_else(|e| panic!("tract loading {}: {e:?}", path.display()));
    Onnx { proto, plan }
}

impl Onnx {
    fn graph(&self) -> &tract_onnx::pb::GraphProto {
        self.proto.graph.as_ref().expect("a graph")
    }

    fn input_names(&self) -> Vec<String> {
        self.graph().input.iter().map(|i| i.name.clone()).collect()
    }

    fn output_names(&self) -> Vec<String> {
        self.graph().output.iter().map(|i| i.name.clone()).collect()
    }

    fn metadata(&self) -> HashMap<String, String> {
        self.proto.metadata_props.iter().map(|p| (p.key.clone(), p.value.clone())).collect()
    }

    /// Runs the model on `feeds` (by input name, all inputs) and returns its outputs by name.
    fn run(&self, feeds: &[(&str, &Array)]) -> HashMap<String, Array> {
        let names = self.input_names();
        assert_eq!(names.len(), feeds.len(), "inputs {names:?}");
        let inputs = names
            .iter()
            .map(|n| {
                let a = feeds.iter().find(|(k, _)| k == n).unwrap_or_else(|| panic!("no feed for input {n}")).1;
                tract_onnx::prelude::Tensor::from_shape(&a.shape, &a.data).unwrap().into()
            })
            .collect();
        let out = self.plan.run(inputs).unwrap_or_else(|e| panic!("tract run: {e:?}"));
        assert_eq!(out.len(), self.output_names().len(), "outputs {:?}", self.output_names());
        self.output_names()
            .into_iter()
            .zip(out.iter())
            .map(|(n, v)| {
                let view = v.try_as_plain_ram().unwrap();
                (n, Array::new(view.shape(), view.as_slice::<f32>().unwrap().to_vec()))
            })
            .collect()
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs and groco's reference

/// A small deterministic generator (xorshift64*), independent of libtorch's global RNG.
struct Rng(u64);

impl Rng {
    fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f32) / (1u64 << 24) as f32
    }
}

/// The shared KITTI frame resized to the network size as `groco infer` does (pixel-area,
/// RGB/255) and its GroCo prior from its own calibration (camera 2, plane 1.65 m below the
/// LiDAR) at that size with the exact pixel-area intrinsics, zeroed beyond `max_m`.
fn kitti_frame(w: usize, h: usize, max_m: f64) -> (Vec<f32>, Vec<f32>, Camera) {
    let data = shared_data().join("kitti_object_000114");
    let img = read_image_rgb8(&data.join("000114_image.png")).unwrap();
    let rgb = ImageF32::from_rgb8(&resize_rgb8_antialiased(&img, w, h)).data;
    let calib = KittiCalib::load(&data.join("000114_calib.txt")).unwrap();
    let size = calib.image_size(2, Some((img.width, img.height))).unwrap();
    let cam = calib.camera(2, size, GROCO_GROUND_OFFSET_BELOW_LIDAR_M).unwrap().with_image_size(img.width, img.height);
    let prior = cam.ground_prior_at(w, h, PixelAlignment::Exact, Some(max_m)).data_m;
    (rgb, prior, cam)
}

/// `[KITTI frame, random image]` at the network size of `run`, with priors `[its real prior, a
/// random one]`: 30 % zeros, the rest uniform in [0, 150] m, so that values beyond the maximum
/// ground depth (100 m) are there for the graph to zero. The priors are given raw.
fn inputs(w: usize, h: usize, max_m: f64, seed: u64) -> (Array, Array) {
    let (rgb, prior, _) = kitti_frame(w, h, max_m);
    let mut rng = Rng(seed);
    let rand_rgb: Vec<f32> = (0..3 * w * h).map(|_| rng.next_f32()).collect();
    let rand_prior: Vec<f32> =
        (0..w * h).map(|_| if rng.next_f32() < 0.3 { 0.0 } else { 150.0 * rng.next_f32() }).collect();
    assert!(rand_prior.iter().any(|&g| g as f64 > max_m) && prior.contains(&0.0));
    let images = Array::new(&[2, 3, h, w], [rgb, rand_rgb].concat());
    let priors = Array::new(&[2, 1, h, w], [prior, rand_prior].concat());
    (images, priors)
}

/// A loaded model with what the export needs to know.
struct Groco {
    model: groco_train::model::Model,
    width: usize,
    height: usize,
    max_ground_m: f64,
}

fn groco_model(run: &Path) -> Groco {
    let (mut model, cfg) = load_model(run, tch::Device::Cpu).unwrap();
    model.prepare_for_inference();
    let (width, height) = (cfg.data.dataset.width, cfg.data.dataset.height);
    Groco { model, width, height, max_ground_m: cfg.data.dataset.max_ground_depth_m }
}

impl Groco {
    /// groco's depth and masked attention for images and a prior already zeroed beyond the max.
    fn predict(&self, images: &Array, priors: &Array) -> (Array, Option<Array>) {
        let (d, a) =
            self.model.predict(&images.tch(), &priors.tch(), DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M).unwrap();
        (Array::from_tch(&d), a.as_ref().map(Array::from_tch))
    }
}

/// Asserts `got` equals `want` within `TOL` relative per element (`floor` the smallest |want|
/// a relative error is taken of, for values that may be 0); returns the worst relative error.
fn assert_close(what: &str, got: &Array, want: &Array, floor: f64) -> f64 {
    assert_eq!(got.shape, want.shape, "{what}: shape");
    let mut worst = (0.0f64, 0usize);
    for (i, (&g, &w)) in got.data.iter().zip(&want.data).enumerate() {
        let e = (g as f64 - w as f64).abs() / (w as f64).abs().max(floor);
        // The first NaN is kept as the worst: it fails the tolerance below.
        if !worst.0.is_nan() && (e.is_nan() || e > worst.0) {
            worst = (e, i);
        }
    }
    let (e, i) = worst;
    assert!(
        e <= TOL,
        "{what}: relative difference {e:.3e} > {TOL:e} at flat index {i} of {:?}: onnx {} vs groco {}",
        got.shape,
        got.data[i],
        want.data[i]
    );
    eprintln!("{what}: max relative difference {e:.2e} over {} values", got.data.len());
    e
}

/// Checks that a reference is not degenerate: most depths strictly inside the clip range, the two
/// images of the batch different, some attention on and some masked off.
fn assert_meaningful(what: &str, depth: &Array, attention: Option<&Array>) {
    let inside = depth.data.iter().filter(|&&d| d > 0.1001 && d < 99.99).count();
    assert!(
        inside * 2 > depth.data.len(),
        "{what}: groco's depth is mostly clipped ({inside} of {})",
        depth.data.len()
    );
    let per = depth.data.len() / depth.shape[0];
    assert!(depth.data[..per] != depth.data[per..2 * per], "{what}: both images give the same depth");
    if let Some(a) = attention {
        assert!(a.data.iter().any(|&x| x > 0.0) && a.data.contains(&0.0), "{what}: attention all on or all off");
    }
}

// ---------------------------------------------------------------------------------------------
// Numeric agreement

/// Plain variant: `image` + raw `ground_prior` in, `depth` + `attention` out; batch 2, then the
/// second image alone from the same loaded model.
fn plain_matches_groco(run: &Path, what: &str) {
    let g = groco_model(run);
    let onnx = load(&export(run, false));
    assert_eq!(onnx.input_names(), ["image", "ground_prior"]);
    let (images, priors) = inputs(g.width, g.height, g.max_ground_m, 0x5EED_0018);
    // groco's callers zero the prior beyond the maximum ground depth; the graph does it itself.
    let zeroed = Array::from_tch(&clip_ground_prior(&priors.tch(), g.max_ground_m));
    let (depth, att) = g.predict(&images, &zeroed);
    let att = att.expect("a GroCo model gives attention");
    assert_meaningful(what, &depth, Some(&att));
    let out = onnx.run(&[("image", &images), ("ground_prior", &priors)]);
    assert_close(&format!("{what} depth, batch 2"), &out["depth"], &depth, 1e-6);
    assert_close(&format!("{what} attention, batch 2"), &out["attention"], &att, 1e-6);
    // The KITTI frame alone must match too: a per-image check of the batch.
    assert_close(&format!("{what} depth, KITTI frame"), &out["depth"].pick(&[0]), &depth.pick(&[0]), 1e-6);
    let one = onnx.run(&[("image", &images.pick(&[1])), ("ground_prior", &priors.pick(&[1]))]);
    assert_close(&format!("{what} depth, batch 1 (random)"), &one["depth"], &depth.pick(&[1]), 1e-6);
    assert_close(&format!("{what} attention, batch 1 (random)"), &one["attention"], &att.pick(&[1]), 1e-6);
}

#[test]
fn resnet18_onnx_matches_groco_on_kitti_and_random_inputs() {
    plain_matches_groco(r18(), "resnet18");
}

#[test]
fn resnet50_onnx_matches_groco_on_kitti_and_random_inputs() {
    plain_matches_groco(r50(), "resnet50");
}

/// The camera (network-size intrinsics and mount) of the KITTI frame: its calibration's ground
/// plane as height, pitch and roll.
fn kitti_camera_values(cam: &Camera, w: usize, h: usize) -> [f64; 7] {
    let k = cam.intrinsics_at(w, h, PixelAlignment::Exact);
    let plane = cam.ground_plane().unwrap();
    let (pitch, roll) = plane.pitch_roll_deg();
    eprintln!("KITTI 2011_09_26 camera 2 mount: height {:.4} m, pitch {pitch:.4}°, roll {roll:.4}°", plane.height_m);
    [k.fx, k.fy, k.cx, k.cy, plane.height_m, pitch, roll]
}

/// `--camera-inputs`: the in-graph prior equals groco_core's prior of each camera (the KITTI
/// frame's real GroCo-mode prior; a made-up pitched and rolled camera in plane mode), and the
/// depth and attention equal groco's forward on groco_core's prior.
fn camera_inputs_match_groco(run: &Path, what: &str) {
    let g = groco_model(run);
    let onnx = load(&export(run, true));
    let mut want_inputs = vec!["image".to_owned()];
    want_inputs.extend(CAMERA_INPUTS.map(String::from));
    assert_eq!(onnx.input_names(), want_inputs);
    let (w, h, max_m) = (g.width, g.height, g.max_ground_m);
    let (images, _) = inputs(w, h, max_m, 0x5EED_0050);
    let (_, kitti_prior, kitti_cam) = kitti_frame(w, h, max_m);
    let kitti = kitti_camera_values(&kitti_cam, w, h);
    // A camera mounted higher, looking down and rolled, with its own intrinsics at w×h.
    let mount = CameraMount::Angles { height_m: 1.9, pitch_deg: -3.5, roll_deg: 2.5 };
    let k = Intrinsics::new(0.8 * w as f64, 0.75 * w as f64, 0.52 * w as f64, 0.47 * h as f64, w, h).unwrap();
    let other = Camera::with_plane(k, mount.ground_plane().unwrap());
    let other_prior = other.ground_prior_at(w, h, PixelAlignment::Exact, Some(max_m)).data_m;
    let other_vals = [k.fx, k.fy, k.cx, k.cy, 1.9, -3.5, 2.5];
    let priors = Array::new(&[2, 1, h, w], [kitti_prior, other_prior].concat());

    let cams: Vec<Array> = (0..7).map(|i| Array::new(&[2], vec![kitti[i] as f32, other_vals[i] as f32])).collect();
    let mut feeds: Vec<(&str, &Array)> = vec![("image", &images)];
    feeds.extend(CAMERA_INPUTS.iter().copied().zip(cams.iter()));
    let out = onnx.run(&feeds);

    // The prior: the same pixels have ground (a pixel straddling the 100 m cut would make the
    // depth comparison meaningless; none does for these cameras), and equal values on them.
    let got = &out["ground_prior"];
    let straddling: Vec<usize> =
        (0..got.data.len()).filter(|&i| (got.data[i] > 0.0) != (priors.data[i] > 0.0)).collect();
    assert!(
        straddling.is_empty(),
        "{what}: in-graph prior and groco_core's disagree on which pixels have ground at {} pixels, first {:?}: \
         onnx {} vs groco {}",
        straddling.len(),
        straddling.first(),
        got.data[straddling[0]],
        priors.data[straddling[0]]
    );
    assert!(priors.data.iter().filter(|&&g| g > 0.0).count() > w * h / 4, "{what}: too little ground");
    assert_close(&format!("{what} in-graph ground prior"), got, &priors, 1e-6);

    let (depth, att) = g.predict(&images, &priors);
    let att = att.expect("a GroCo model gives attention");
    assert_meaningful(what, &depth, Some(&att));
    assert_close(&format!("{what} camera-inputs depth"), &out["depth"], &depth, 1e-6);
    assert_close(&format!("{what} camera-inputs attention"), &out["attention"], &att, 1e-6);
    // Batch 1 from the same loaded model: the made-up camera alone.
    let one: Vec<Array> = cams.iter().map(|c| c.pick(&[1])).collect();
    let img1 = images.pick(&[1]);
    let mut feeds: Vec<(&str, &Array)> = vec![("image", &img1)];
    feeds.extend(CAMERA_INPUTS.iter().copied().zip(one.iter()));
    let out1 = onnx.run(&feeds);
    assert_close(&format!("{what} camera-inputs depth, batch 1"), &out1["depth"], &depth.pick(&[1]), 1e-6);
}

#[test]
fn resnet18_camera_inputs_prior_and_depth_match_groco() {
    camera_inputs_match_groco(r18(), "resnet18");
}

#[test]
fn resnet50_camera_inputs_prior_and_depth_match_groco() {
    camera_inputs_match_groco(r50(), "resnet50");
}

#[test]
fn monodepth2_onnx_takes_the_image_only_and_matches_groco() {
    let g = groco_model(md2());
    let onnx = load(&export(md2(), false));
    assert_eq!(onnx.input_names(), ["image"]);
    assert_eq!(onnx.output_names(), ["depth"]);
    let (images, priors) = inputs(g.width, g.height, g.max_ground_m, 0x5EED_0002);
    let (depth, att) = g.predict(&images, &priors);
    assert!(att.is_none());
    assert_meaningful("monodepth2", &depth, None);
    let out = onnx.run(&[("image", &images)]);
    assert_close("monodepth2 depth, batch 2", &out["depth"], &depth, 1e-6);
    let one = onnx.run(&[("image", &images.pick(&[0]))]);
    assert_close("monodepth2 depth, batch 1", &one["depth"], &depth.pick(&[0]), 1e-6);
}

// ---------------------------------------------------------------------------------------------
// The graph itself

/// Opset ≥ 17, no BatchNormalization (folded), only the expected ops, every input and output
/// N×… with N symbolic, and the metadata a deployment needs.
fn assert_standard_graph(path: &Path, arch: &str, width: usize, height: usize) -> Onnx {
    let onnx = load(path);
    let p = &onnx.proto;
    let opset = p.opset_import.iter().filter(|o| o.domain.is_empty() || o.domain == "ai.onnx").map(|o| o.version).max();
    assert!(opset.is_some_and(|v| v >= 17), "{}: opset {opset:?}", path.display());
    let g = onnx.graph();
    let ops: std::collections::BTreeSet<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
    assert!(!ops.contains("BatchNormalization"), "BatchNorm not folded: {ops:?}");
    let unexpected: Vec<&&str> = ops.iter().filter(|o| !ALLOWED_OPS.contains(o)).collect();
    assert!(unexpected.is_empty(), "unexpected ops {unexpected:?}");
    assert!(g.node.iter().filter(|n| n.op_type == "Conv").count() > 20);
    use tract_onnx::pb::tensor_shape_proto::dimension::Value;
    use tract_onnx::pb::type_proto::Value as Type;
    for v in g.input.iter().chain(&g.output) {
        let Some(Type::TensorType(t)) = v.r#type.as_ref().and_then(|t| t.value.as_ref()) else {
            panic!("{}: not a tensor", v.name)
        };
        let dims: Vec<&Option<Value>> = t.shape.as_ref().unwrap().dim.iter().map(|d| &d.value).collect();
        assert_eq!(dims[0], &Some(Value::DimParam("N".into())), "{}: batch dimension", v.name);
        if dims.len() == 4 {
            assert_eq!(dims[2..], [&Some(Value::DimValue(height as i64)), &Some(Value::DimValue(width as i64))]);
        }
    }
    let m = onnx.metadata();
    for key in [
        "format",
        "architecture",
        "encoder",
        "input_height",
        "input_width",
        "inputs",
        "units",
        "depth",
        "intrinsics_convention",
        "max_ground_depth_m",
        "tau",
        "groco_version",
    ] {
        assert!(m.get(key).is_some_and(|v| !v.is_empty()), "metadata {key} missing: {m:?}");
    }
    assert_eq!(m["architecture"], arch);
    assert_eq!(m["input_height"], height.to_string());
    assert_eq!(m["input_width"], width.to_string());
    assert_eq!(m["units"], "metres");
    assert_eq!(m["inputs"], onnx.input_names().join(","));
    assert_eq!(m["outputs"], onnx.output_names().join(","));
    onnx
}

#[test]
fn onnx_graphs_are_standard_with_metadata() {
    let onnx = assert_standard_graph(&export(r18(), false), "groco", 192, 64);
    assert_eq!(onnx.output_names(), ["depth", "attention"]);
    let m = onnx.metadata();
    assert_eq!(m["encoder"], "resnet18");
    let theta: f64 = m["theta"].parse().expect("theta in the metadata");
    assert!(theta.is_finite());
    assert!(m.contains_key("attention") && m.contains_key("ground_prior"));
    let cam = assert_standard_graph(&export(r18(), true), "groco", 192, 64);
    assert!(cam.metadata().contains_key("camera"));
    assert_eq!(cam.output_names(), ["depth", "attention", "ground_prior"]);
    let md = assert_standard_graph(&export(md2(), false), "monodepth2", 192, 64);
    assert!(!md.metadata().contains_key("attention"));
}

// ---------------------------------------------------------------------------------------------
// Refusals

#[test]
fn existing_out_is_refused_without_force() {
    let out = root().join("existing.onnx");
    std::fs::write(&out, b"not groco's").unwrap();
    let err = fails(&["export", "--weights", s(r18()), "--format", "onnx", "--out", s(&out)]);
    assert!(err.contains("already exists") && err.contains("--force") && err.contains(s(&out)), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), b"not groco's", "the existing file was changed");
    ok(&["export", "--weights", s(r18()), "--format", "onnx", "--out", s(&out), "--force"]);
    assert!(load(&out).input_names().contains(&"ground_prior".to_owned()));
}

#[test]
fn out_onto_the_weights_is_refused_even_with_force() {
    let run = root().join("weights_copy");
    std::fs::create_dir_all(&run).unwrap();
    let weights = run.join("weights.safetensors");
    std::fs::copy(r18().join("weights.safetensors"), &weights).unwrap();
    let before = std::fs::read(&weights).unwrap();
    let err = fails(&["export", "--weights", s(&run), "--format", "onnx", "--out", s(&weights), "--force"]);
    assert!(err.contains("is the weights file being exported"), "{err}");
    assert_eq!(std::fs::read(&weights).unwrap(), before, "the weights were changed");
}

#[test]
fn out_directory_is_refused() {
    let dir = root().join("a_directory.onnx");
    std::fs::create_dir_all(&dir).unwrap();
    for force in [false, true] {
        let mut args = vec!["export", "--weights", s(r18()), "--format", "onnx", "--out", s(&dir)];
        if force {
            args.push("--force");
        }
        let err = fails(&args);
        assert!(err.contains("is a directory") && err.contains(s(&dir)), "{err}");
    }
    assert!(dir.is_dir() && std::fs::read_dir(&dir).unwrap().next().is_none());
}

#[test]
fn camera_inputs_on_monodepth2_is_refused() {
    let out = root().join("md2_camera.onnx");
    let err = fails(&["export", "--weights", s(md2()), "--format", "onnx", "--out", s(&out), "--camera-inputs"]);
    assert!(err.contains("--camera-inputs") && err.contains("monodepth2") && err.contains("GroCo"), "{err}");
    assert!(!out.exists(), "nothing may be written");
}

#[test]
fn missing_weights_are_named() {
    let missing = root().join("no_such_run");
    let out = root().join("missing.onnx");
    let err = fails(&["export", "--weights", s(&missing), "--format", "onnx", "--out", s(&out)]);
    assert!(err.contains(s(&missing)), "{err}");
    assert!(!out.exists());
}
