//! `groco infer` and `groco eval --dataset ddad` on the shared samples (GroCo's RGBA example at 640x192, the KITTI frame 000114 at
//! 1242x375 with its raw calibration, a camera.toml): every output is written, the PLY opens in an
//! independent standard parser (`ply-rs`), the point cloud of ground pixels lies on the ground
//! plane of the camera description, and batched inference equals one-by-one inference.
//!
//! The model is the overfit configuration with its ground-attention bias set to +30 (α = 1), so the
//! fused depth is exactly the ground prior wherever it is valid: the geometry of the outputs is then
//! known in closed form whatever the (random) weights.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use groco_core::io::npy::read_depth_npy;
use groco_core::kitti::calib::KittiCalib;
use groco_core::testing::shared_data;
use groco_train::checkpoint::weights_metadata;
use groco_train::config::Config;
use groco_train::model::Model;
use nalgebra::{Matrix4, Vector3, Vector4};
use ply_rs::ply::{DefaultElement, Property};

fn groco(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groco")).args(args).output().expect("running groco")
}

fn ok(args: &[&str]) -> (String, String) {
    let o = groco(args);
    assert!(o.status.success(), "groco {args:?} failed:\n{}", String::from_utf8_lossy(&o.stderr));
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Weights of the overfit model (64x192) whose attention is 1 everywhere.
fn ground_copying_weights(dir: &Path) -> PathBuf {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/overfit.toml");
    let cfg = Config::parse(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
    tch::manual_seed(3);
    let model = Model::new(&cfg.model, &cfg.loss, cfg.data.dataset.max_ground_depth_m, tch::Device::Cpu).unwrap();
    let vars = model.vs.variables();
    let key = vars.keys().find(|k| k.ends_with("ground_attn.convfinal.bias")).expect("attention bias").clone();
    tch::no_grad(|| {
        let _ = vars[&key].shallow_clone().fill_(30.0);
    });
    let out = dir.join("ground_copy.safetensors");
    groco_nn::weights::save_var_store(&out, &model.vs, &weights_metadata(&cfg, &model, 0)).unwrap();
    out
}

/// The vertices of a PLY as read by ply-rs: (x, y, z, r, g, b).
fn ply_vertices(path: &Path) -> Vec<([f32; 3], [u8; 3])> {
    let mut f = std::fs::File::open(path).unwrap();
    let ply = ply_rs::parser::Parser::<DefaultElement>::new().read_ply(&mut f).expect("ply-rs parses the file");
    let v = &ply.payload["vertex"];
    let float = |e: &DefaultElement, k: &str| match e[k] {
        Property::Float(x) => x,
        ref p => panic!("{k}: {p:?}"),
    };
    let uchar = |e: &DefaultElement, k: &str| match e[k] {
        Property::UChar(x) => x,
        ref p => panic!("{k}: {p:?}"),
    };
    v.iter()
        .map(|e| {
            ([float(e, "x"), float(e, "y"), float(e, "z")], [uchar(e, "red"), uchar(e, "green"), uchar(e, "blue")])
        })
        .collect()
}

fn assert_all_outputs(out: &Path, stem: &str) {
    for ext in ["depth.npy", "depth.png", "viz.png", "attn.png", "ground.png", "ply", "json"] {
        assert!(out.join(format!("{stem}.{ext}")).is_file(), "{stem}.{ext} missing");
    }
}

#[test]
fn infer_on_the_shared_samples_puts_ground_pixels_on_the_ground_plane() {
    let dir = tempfile::tempdir().unwrap();
    let weights = ground_copying_weights(dir.path());
    let calib_dir = shared_data().join("kitti_raw/2011_09_26");
    let calib = KittiCalib::load(&calib_dir).unwrap();
    // velodyne → camera-2 pixels·z (4x4): P_rect_02 · R_rect_00 · Tr_velo_to_cam.
    let mut p = Matrix4::identity();
    p.fixed_view_mut::<3, 4>(0, 0).copy_from(&calib.p_rect[2].unwrap());
    let mut r0 = Matrix4::identity();
    r0.fixed_view_mut::<3, 3>(0, 0).copy_from(&calib.r_rect_00);
    let velo_from_pixel = (p * r0 * calib.cam_from_velo).try_inverse().unwrap();

    // 1. KITTI frame 000114 (1242x375) with the raw calibration (GroCo mode: z_velo = -1.65 m).
    let frame = shared_data().join("kitti_object_000114/000114_image.png");
    let out = dir.path().join("kitti");
    let (printed, _) =
        ok(&["infer", "--weights", s(&weights), "--input", s(&frame), "--calib", s(&calib_dir), "--out", s(&out)]);
    assert!(printed.contains("1242x375"), "{printed}");
    assert_all_outputs(&out, "000114_image");
    let depth = read_depth_npy(&out.join("000114_image.depth.npy")).unwrap();
    assert_eq!((depth.width, depth.height), (1242, 375));
    let verts = ply_vertices(&out.join("000114_image.ply"));
    assert_eq!(verts.len(), 1242 * 375);
    let k = calib.intrinsics(2, (1242, 375)).unwrap();
    let mut worst = 0f64;
    let mut n = 0usize;
    // (Rows within half a network pixel of the border are clamped by the resize: left out.)
    for v in 300..368usize {
        for u in 100..1142usize {
            let (x, _) = verts[v * 1242 + u];
            let x = Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64);
            // The PLY point is depth·K⁻¹[u, v, 1] in the camera frame.
            assert!((x.z - depth.get(u, v) as f64).abs() < 1e-4);
            assert!((x.x - (u as f64 - k.cx) * x.z / k.fx).abs() < 1e-3);
            let pix = velo_from_pixel * Vector4::new(k.fx * x.x + k.cx * x.z, k.fy * x.y + k.cy * x.z, x.z, 1.0);
            let z_velo = pix.z / pix.w;
            worst = worst.max((z_velo + 1.65).abs());
            n += 1;
        }
    }
    assert!(n > 50_000);
    // Bilinear up-sampling of the 64x192 plane depth is the only error (measured 1 mm; 35 mm with
    // GroCo's plain intrinsics scaling, which ignores the resize's half-pixel alignment).
    assert!(worst < 0.003, "ground points {worst} m off the plane z_velo = -1.65");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("000114_image.json")).unwrap()).unwrap();
    assert!((meta["camera_height_m"].as_f64().unwrap() - 1.65).abs() < 0.1, "{meta}");
    assert!(meta["attention_coverage"].as_f64().unwrap() > 0.3);
    assert_eq!(meta["warnings"].as_array().unwrap().len(), 0, "{meta}");

    // 2. GroCo's example (RGBA, 640x192) with a camera.toml: mounted 1.5 m high, pitched down 2°.
    let img = shared_data().join("groco_example/img.png");
    let cam = dir.path().join("camera.toml");
    std::fs::write(
        &cam,
        "[intrinsics]\nfx = 371.8\nfy = 368.8\ncx = 314.1\ncy = 88.3\nwidth = 640\nheight = 192\n\n\
         [mount]\nheight_m = 1.5\npitch_deg = -2.0\nroll_deg = 0.0\n",
    )
    .unwrap();
    let out2 = dir.path().join("example");
    ok(&["infer", "--weights", s(&weights), "--input", s(&img), "--camera", s(&cam), "--out", s(&out2)]);
    assert_all_outputs(&out2, "img");
    let verts = ply_vertices(&out2.join("img.ply"));
    assert_eq!(verts.len(), 640 * 192);
    let plane = groco_core::geometry::camera_file::CameraFile::read(&cam).unwrap().ground_plane();
    // docs/conventions.md: n = (sin r, cos r·cos p, −cos r·sin p); pitch −2° (looking down) tilts the
    // downward normal towards the camera's +z.
    let a = 2f64.to_radians();
    assert!((plane.normal_cam - Vector3::new(0.0, a.cos(), a.sin())).norm() < 1e-9, "{:?}", plane.normal_cam);
    assert!((plane.height_m - 1.5).abs() < 1e-12);
    let mut worst = 0f64;
    for v in 150..188usize {
        for u in 40..600usize {
            let (x, _) = verts[v * 640 + u];
            let x = Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64);
            worst = worst.max((plane.normal_cam.dot(&x) - 1.5).abs());
        }
    }
    assert!(worst < 0.003, "example ground points {worst} m off the camera.toml plane");
    // Colours come from the image (RGBA → RGB).
    let rgb = groco_core::io::image::read_image_rgb8(&img).unwrap();
    let (_, c) = verts[100 * 640 + 320];
    assert_eq!(c.to_vec(), rgb.data[(100 * 640 + 320) * 3..(100 * 640 + 320) * 3 + 3].to_vec());

    // 3. A directory in batches of 2 gives the same depth as one image at a time.
    let inputs = dir.path().join("inputs");
    std::fs::create_dir_all(&inputs).unwrap();
    for (i, f) in ["a.png", "b.png", "c.png"].iter().enumerate() {
        let src = if i == 1 { frame.clone() } else { img.clone() };
        std::fs::copy(src, inputs.join(f)).unwrap();
    }
    let (b1, b2) = (dir.path().join("b1"), dir.path().join("b2"));
    ok(&[
        "infer",
        "--weights",
        s(&weights),
        "--input",
        s(&inputs),
        "--calib",
        s(&calib_dir),
        "--out",
        s(&b1),
        "--batch",
        "1",
        "--save",
        "npy",
    ]);
    let (printed, warned) = ok(&[
        "infer",
        "--weights",
        s(&weights),
        "--input",
        s(&inputs),
        "--calib",
        s(&calib_dir),
        "--out",
        s(&b2),
        "--batch",
        "2",
        "--save",
        "npy",
    ]);
    assert_eq!(printed.lines().count(), 3, "{printed}");
    // 640x192 images against a 1242x375 calibration: the scaling is announced.
    assert!(warned.contains("intrinsics scaled"), "{warned}");
    for f in ["a", "b", "c"] {
        let x = read_depth_npy(&b1.join(format!("{f}.depth.npy"))).unwrap();
        let y = read_depth_npy(&b2.join(format!("{f}.depth.npy"))).unwrap();
        assert_eq!((x.width, x.height), (y.width, y.height));
        let d = x.data_m.iter().zip(&y.data_m).map(|(a, b)| (a - b).abs() / a.max(1.0)).fold(0f32, f32::max);
        assert!(d < 1e-4, "{f}: batched vs single {d}");
        assert!(!b2.join(format!("{f}.ply")).exists(), "--save npy writes only the npy (and json)");
    }
    let o = groco(&[
        "infer",
        "--weights",
        s(&weights),
        "--input",
        s(&inputs),
        "--calib",
        s(&calib_dir),
        "--out",
        s(&b2),
        "--batch",
        "0",
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--batch"));
}

#[test]
fn ddad_eval_runs_on_the_dgp_sample_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let weights = ground_copying_weights(dir.path());
    let data = shared_data().join("ddad_dgp_sample");
    let json = dir.path().join("ddad.json");
    let o = groco(&[
        "eval",
        "--dataset",
        "ddad",
        "--weights",
        s(&weights),
        "--data",
        s(&data),
        "--cameras",
        "01,05",
        "--width",
        "192",
        "--height",
        "64",
        "--json",
        s(&json),
    ]);
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{err}");
    assert!(out.contains("| Front |") && out.contains("| Mean |"), "{out}");
    // The sample has no CAMERA_05 images and its index lists a second, absent scene: both said.
    assert!(err.contains("CAMERA_05") && err.contains("not found"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let cams = v["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 1, "{v}");
    assert_eq!(cams[0]["summary"]["per_image"].as_array().unwrap().len(), 3);
    let abs_rel = cams[0]["summary"]["mean"]["abs_rel"].as_f64().unwrap();
    assert!(abs_rel.is_finite() && abs_rel > 0.0);
    // α = 1: the attention coverage is the ground prior's share of the image.
    let att = cams[0]["mean_attention"].as_f64().unwrap();
    assert!(att > 0.2 && att < 0.8, "{att}");
    // KITTI-only options and unknown cameras are refused by name.
    let e = groco(&["eval", "--dataset", "ddad", "--weights", s(&weights), "--data", s(&data), "--rotation-sweep"]);
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("--rotation-sweep"));
    let e = groco(&["eval", "--dataset", "ddad", "--weights", s(&weights), "--data", s(&data), "--cameras", "77"]);
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("CAMERA_77"));
}

#[test]
fn weights_of_another_architecture_are_refused_by_key_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let weights = ground_copying_weights(dir.path());
    // The same tensors under metadata that claims a ResNet-34 encoder (more blocks per layer).
    let mut meta = groco_nn::weights::read_metadata(&weights).unwrap();
    let config = meta["config"].replace("encoder = \"resnet18\"", "encoder = \"resnet34\"");
    assert_ne!(config, meta["config"], "the overfit config names its encoder");
    meta.insert("config".into(), config);
    let (model, _) = groco_train::checkpoint::load_model(&weights, tch::Device::Cpu).unwrap();
    let other = dir.path().join("claims_resnet34.safetensors");
    groco_nn::weights::save_var_store(&other, &model.vs, &meta).unwrap();
    let img = shared_data().join("groco_example/img.png");
    let calib_dir = shared_data().join("kitti_raw/2011_09_26");
    let out = dir.path().join("out");
    let o = groco(&["infer", "--weights", s(&other), "--input", s(&img), "--calib", s(&calib_dir), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("claims_resnet34.safetensors") && err.contains("missing") && err.contains("layer1.2"),
        "{err}"
    );
    assert!(!out.exists(), "nothing may be written for weights that do not load");
}

#[test]
fn ddad_export_trains_and_evaluates_like_the_dgp_reader() {
    let dir = tempfile::tempdir().unwrap();
    let weights = ground_copying_weights(dir.path());
    let data = shared_data().join("ddad_dgp_sample");
    let out = dir.path().join("ddad_kitti");
    let (printed, warned) =
        ok(&["ddad-export", "--data", s(&data), "--out", s(&out), "--train-cameras", "01", "--test-cameras", "05"]);
    assert!(printed.contains("1 drives, 3 frames"), "{printed}");
    assert!(warned.contains("CAMERA_05") && warned.contains("scene_02"), "{warned}");
    let drive = "ddad_s000_cam01/ddad_s000_cam01_drive_0000_sync";
    assert_eq!(std::fs::read_to_string(out.join("splits/train_files.txt")).unwrap(), format!("{drive} 1 l\n"));
    // The camera.toml plane is the vehicle ground of the calibration.
    let scene_file = std::fs::read_dir(data.join("scene_01"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "json"))
        .unwrap();
    let scene = groco_core::ddad::DdadScene::load(&scene_file).unwrap();
    let cam = scene.camera("CAMERA_01").unwrap();
    let plane = groco_core::ddad::ground_plane(cam).unwrap();
    let cf = groco_core::geometry::camera_file::CameraFile::read(&out.join(drive).join("camera.toml")).unwrap();
    assert!((cf.ground_plane().normal_cam - plane.normal_cam).norm() < 1e-12);
    assert!((cf.ground_plane().height_m - plane.height_m).abs() < 1e-12);
    // The GT PNG holds the projected LiDAR (to the PNG's 1/256 m).
    let gt =
        groco_core::io::png::read_depth_png(&out.join(drive).join("proj_depth/groundtruth/image_02/0000000001.png"))
            .unwrap();
    let direct =
        groco_core::ddad::project_lidar(&scene.samples[1].lidar_points_vehicle().unwrap(), cam, 1936, 1216).unwrap();
    assert_eq!(gt.count_valid(), direct.count_valid());
    for (a, b) in gt.data_m.iter().zip(&direct.data_m) {
        assert!((a - b).abs() <= 0.5 / 256.0 + 1e-4, "{a} vs {b}");
    }
    // The exported frame through the KITTI path gives the metrics of the DGP path on the same frame.
    let (kj, dj) = (dir.path().join("k.json"), dir.path().join("d.json"));
    let split = out.join("splits/train_files.txt");
    ok(&["eval", "--weights", s(&weights), "--data", s(&out), "--split", s(&split), "--json", s(&kj)]);
    ok(&[
        "eval",
        "--dataset",
        "ddad",
        "--weights",
        s(&weights),
        "--data",
        s(&data),
        "--cameras",
        "01",
        "--width",
        "192",
        "--height",
        "64",
        "--json",
        s(&dj),
    ]);
    let k: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&kj).unwrap()).unwrap();
    let d: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&dj).unwrap()).unwrap();
    let k_img = &k["runs"][0]["summary"]["per_image"][0];
    let d_img = &d["cameras"][0]["summary"]["per_image"][1];
    assert_eq!(k_img["valid_pixels"], d_img["valid_pixels"], "{k_img} vs {d_img}");
    for m in ["abs_rel", "rmse", "a1"] {
        let (a, b) = (k_img[m].as_f64().unwrap(), d_img[m].as_f64().unwrap());
        assert!((a - b).abs() <= 1e-3 * b.abs().max(1e-3), "{m}: KITTI path {a} vs DGP path {b}");
    }
    // Training runs on the export (2 steps of the overfit configuration at 64x192, batch 1: the
    // sample has one frame with both neighbours).
    let overfit = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/overfit.toml");
    let text = std::fs::read_to_string(&overfit).unwrap();
    assert!(text.contains("batch_size = 2"));
    let config = dir.path().join("overfit_b1.toml");
    std::fs::write(&config, text.replace("batch_size = 2", "batch_size = 1")).unwrap();
    let run = dir.path().join("run");
    ok(&["train", "--config", s(&config), "--data", s(&out), "--out", s(&run), "--max-steps", "2", "--no-progress"]);
    assert!(run.join("weights.safetensors").is_file());
    // A non-empty output is refused.
    let o = groco(&["ddad-export", "--data", s(&data), "--out", s(&out)]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("not empty"));
    // Bad input is named and nothing is written: an unparsable camera, a camera the sample does not
    // have (checked before the cameras that exist are written), no index, a corrupt index.
    let fresh = dir.path().join("fresh");
    let fails = |args: &[&str], expect: &[&str]| {
        let o = groco(args);
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success(), "{args:?} succeeded");
        for x in expect {
            assert!(e.contains(x), "{args:?}: {e}");
        }
        assert!(!fresh.exists(), "{args:?} wrote {}", fresh.display());
    };
    fails(&["ddad-export", "--data", s(&data), "--out", s(&fresh), "--train-cameras", "1x"], &["\"1x\""]);
    fails(
        &["ddad-export", "--data", s(&data), "--out", s(&fresh), "--test-cameras", "07"],
        &["CAMERA_07", "CAMERA_01"],
    );
    let empty = dir.path().join("empty_root");
    std::fs::create_dir_all(&empty).unwrap();
    fails(&["ddad-export", "--data", s(&empty), "--out", s(&fresh)], &["empty_root", "scene_dataset_v1.0.json"]);
    std::fs::write(empty.join("scene_dataset_v1.0.json"), "{not json").unwrap();
    fails(&["ddad-export", "--data", s(&empty), "--out", s(&fresh)], &["scene_dataset_v1.0.json", "JSON"]);
}
