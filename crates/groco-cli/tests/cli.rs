//! End-to-end tests of the `groco` binary on the shared real KITTI sample.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use groco_core::io::npy::{read_depth_npy, write_depth_npy};
use groco_core::io::png::read_grey8_png;
use groco_core::testing::shared_data;
use groco_core::DepthMap;

fn groco(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groco")).args(args).output().expect("running groco")
}

fn ok(args: &[&str]) -> String {
    let o = groco(args);
    assert!(o.status.success(), "groco {args:?} failed:\n{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn fails(args: &[&str]) -> String {
    let o = groco(args);
    assert!(!o.status.success(), "groco {args:?} should have failed");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn calib_dir() -> PathBuf {
    shared_data().join("kitti_raw/2011_09_26")
}

#[test]
fn ground_reproduces_groco_png_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let (npy, png) = (dir.path().join("g.npy"), dir.path().join("g.png"));
    let out = ok(&[
        "ground",
        "--calib",
        s(&calib_dir()),
        "--width",
        "640",
        "--height",
        "192",
        "--out",
        s(&npy),
        "--png",
        s(&png),
    ]);
    assert!(out.contains("first row with ground: 89"), "{out}");
    assert!(out.contains("1.5780 m"), "{out}");
    let g = read_depth_npy(&npy).unwrap();
    assert_eq!((g.width, g.height), (640, 192));
    assert!((g.get(320, 191) - 5.907).abs() < 5e-4);
    let (_, _, ours) = read_grey8_png(&png).unwrap();
    let (_, _, theirs) = read_grey8_png(&shared_data().join("groco_example/ground.png")).unwrap();
    assert_eq!(ours, theirs);
    // --max-depth zeroes (not clamps); --flip mirrors.
    let npy2 = dir.path().join("g2.npy");
    ok(&[
        "ground",
        "--calib",
        s(&calib_dir()),
        "--width",
        "640",
        "--height",
        "192",
        "--max-depth",
        "100",
        "--flip",
        "--out",
        s(&npy2),
    ]);
    let g2 = read_depth_npy(&npy2).unwrap();
    for v in 0..192 {
        for u in 0..640 {
            let x = g.get(639 - u, v);
            assert_eq!(g2.get(u, v), if x > 100.0 { 0.0 } else { x });
        }
    }
}

#[test]
fn ground_camera_mode_matches_kitti_mode_and_rotations_change_the_prior() {
    let dir = tempfile::tempdir().unwrap();
    let calib = groco_core::kitti::calib::KittiCalib::load(&calib_dir()).unwrap();
    let plane = calib.ground_plane(2, 1.65).unwrap();
    let n = plane.normal_cam;
    let toml = format!(
        "[intrinsics]\nfx = 721.5377\nfy = 721.5377\ncx = 609.5593\ncy = 172.854\nwidth = 1242\nheight = 375\n\n[mount]\nground_normal = [{:?}, {:?}, {:?}]\nheight_m = {:?}\n",
        n.x, n.y, n.z, plane.height_m
    );
    let cam = dir.path().join("camera.toml");
    std::fs::write(&cam, toml).unwrap();
    let kitti = calib_dir();
    for rot in [None, Some(["-5", "0", "0"]), Some(["0", "15", "0"])] {
        let (a, b) = (dir.path().join("a.npy"), dir.path().join("b.npy"));
        let mut common = vec!["--width", "640", "--height", "192"];
        if let Some(r) = &rot {
            common.extend(["--rotations", r[0], r[1], r[2]]);
        }
        let mut args = vec!["ground", "--calib", s(&kitti), "--out", s(&a)];
        args.extend(&common);
        ok(&args);
        let mut args = vec!["ground", "--camera", s(&cam), "--out", s(&b)];
        args.extend(&common);
        ok(&args);
        let (ga, gb) = (read_depth_npy(&a).unwrap(), read_depth_npy(&b).unwrap());
        for (x, y) in ga.data_m.iter().zip(&gb.data_m) {
            assert_eq!(*x > 0.0, *y > 0.0);
            if *x > 0.0 && *x < 200.0 {
                assert!(((x - y) / x).abs() < 1e-5, "{x} vs {y} under {rot:?}");
            }
        }
    }
    // Pitching the camera down (−5°) brings the horizon up: more ground.
    let (a, b) = (dir.path().join("a.npy"), dir.path().join("b.npy"));
    ok(&["ground", "--camera", s(&cam), "--width", "640", "--height", "192", "--out", s(&a)]);
    ok(&[
        "ground",
        "--camera",
        s(&cam),
        "--width",
        "640",
        "--height",
        "192",
        "--rotations",
        "-5",
        "0",
        "0",
        "--out",
        s(&b),
    ]);
    assert!(read_depth_npy(&b).unwrap().count_valid() > read_depth_npy(&a).unwrap().count_valid() + 640 * 10);
}

#[test]
fn gt_reproduces_monodepth2_references_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let obj = shared_data().join("kitti_object_000114");
    let bin = obj.join("000114.bin");
    for (flag, reference) in
        [(true, "000114_md2gt_cam2_veldepthTrue.npy"), (false, "000114_md2gt_cam2_veldepthFalse.npy")]
    {
        for calib in [calib_dir(), obj.join("000114_calib.txt")] {
            let out = dir.path().join("d.npy");
            let mut args = vec!["gt", "--calib", s(&calib), "--velo", s(&bin), "--out", s(&out)];
            if flag {
                args.push("--vel-depth");
            }
            ok(&args);
            let (ours, theirs) = (read_depth_npy(&out).unwrap(), read_depth_npy(&obj.join(reference)).unwrap());
            assert_eq!((ours.width, ours.height), (1242, 375));
            assert_eq!(ours.count_valid(), 19464);
            for (a, b) in ours.data_m.iter().zip(&theirs.data_m) {
                assert_eq!(*a > 0.0, *b > 0.0);
                assert!((a - b).abs() <= 1e-4);
            }
        }
    }
}

/// A minimal KITTI raw tree in a temp dir: the real 2011_09_26 calibration and the 000114 scan
/// as frames 0..3 of one drive.
fn fake_kitti_tree(root: &Path) -> &'static str {
    let date = root.join("2011_09_26");
    let drive = date.join("2011_09_26_drive_0001_sync");
    std::fs::create_dir_all(drive.join("velodyne_points/data")).unwrap();
    std::fs::create_dir_all(drive.join("image_02/data")).unwrap();
    for f in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"] {
        std::fs::copy(calib_dir().join(f), date.join(f)).unwrap();
    }
    for i in 0..4 {
        std::fs::copy(
            shared_data().join("kitti_object_000114/000114.bin"),
            drive.join(format!("velodyne_points/data/{i:010}.bin")),
        )
        .unwrap();
    }
    "2011_09_26/2011_09_26_drive_0001_sync"
}

#[test]
fn gt_split_form_and_eval_depth_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("kitti");
    let drive = fake_kitti_tree(&root);
    let split = dir.path().join("test_files.txt");
    std::fs::write(&split, format!("{drive} 0000000001 l\n{drive} 2 l\n")).unwrap();
    let gt_dir = dir.path().join("gt");
    ok(&["gt", "--data", s(&root), "--split", s(&split), "--out", s(&gt_dir)]);
    let reference =
        read_depth_npy(&shared_data().join("kitti_object_000114/000114_md2gt_cam2_veldepthFalse.npy")).unwrap();
    for name in ["0000000000.npy", "0000000001.npy"] {
        let m = read_depth_npy(&gt_dir.join(name)).unwrap();
        assert_eq!(m.count_valid(), reference.count_valid());
    }
    // Prediction = GT: every error 0, every δ 1.
    let pred = dir.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    for name in ["0000000000.npy", "0000000001.npy"] {
        std::fs::copy(gt_dir.join(name), pred.join(name)).unwrap();
    }
    let json = dir.path().join("m.json");
    let out = ok(&["eval-depth", "--pred", s(&pred), "--gt", s(&gt_dir), "--eigen-crop", "--json", s(&json)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for k in ["abs_rel", "sq_rel", "rmse", "rmse_log"] {
        assert!(v["mean"][k].as_f64().unwrap().abs() < 1e-9, "{k}: {out}");
    }
    for k in ["a1", "a2", "a3"] {
        assert_eq!(v["mean"][k].as_f64().unwrap(), 1.0);
    }
    // Prediction = 1.1·GT: AbsRel 0.1; median scaling restores it.
    for name in ["0000000000.npy", "0000000001.npy"] {
        let mut m = read_depth_npy(&gt_dir.join(name)).unwrap();
        m.data_m.iter_mut().for_each(|d| *d *= 1.1);
        write_depth_npy(&pred.join(name), &m).unwrap();
    }
    // (GT reaches 76.7 m: the prediction clamp at --max-depth must not cut 1.1·76.7 m.)
    ok(&["eval-depth", "--pred", s(&pred), "--gt", s(&gt_dir), "--max-depth", "90", "--json", s(&json)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!((v["mean"]["abs_rel"].as_f64().unwrap() - 0.1).abs() < 1e-6);
    ok(&["eval-depth", "--pred", s(&pred), "--gt", s(&gt_dir), "--json", s(&json)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let clamped = v["mean"]["abs_rel"].as_f64().unwrap();
    assert!(clamped < 0.1 && clamped > 0.099, "{clamped}");
    let out = ok(&["eval-depth", "--pred", s(&pred), "--gt", s(&gt_dir), "--median-scaling", "--json", s(&json)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["mean"]["abs_rel"].as_f64().unwrap() < 1e-6, "{out}");
    assert!((v["ratio_median"].as_f64().unwrap() - 1.0 / 1.1).abs() < 1e-5);
    // A smaller prediction is resized to the GT size.
    let small = DepthMap::from_vec(4, 2, vec![10.0; 8]);
    for name in ["0000000000.npy", "0000000001.npy"] {
        write_depth_npy(&pred.join(name), &small).unwrap();
    }
    ok(&["eval-depth", "--pred", s(&pred), "--gt", s(&gt_dir)]);
    // Bad split lines: a missing scan and an unknown side, each named.
    std::fs::write(&split, format!("{drive} 7 l\n")).unwrap();
    let e = fails(&["gt", "--data", s(&root), "--split", s(&split), "--out", s(&dir.path().join("x"))]);
    assert!(e.contains("test_files.txt:1") && e.contains("0000000007.bin"), "{e}");
    assert!(!dir.path().join("x").exists(), "nothing may be written for a bad split");
    std::fs::write(&split, format!("{drive} 1 l\n{drive} 1 x\n")).unwrap();
    let e = fails(&["gt", "--data", s(&root), "--split", s(&split), "--out", s(&dir.path().join("x"))]);
    assert!(e.contains("test_files.txt:2") && e.contains("unknown side \"x\""), "{e}");
}

#[test]
fn bad_inputs_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // Missing calibration key.
    let bad = dir.path().join("calib");
    std::fs::create_dir_all(&bad).unwrap();
    let c2c = std::fs::read_to_string(calib_dir().join("calib_cam_to_cam.txt")).unwrap();
    let c2c: String = c2c.lines().filter(|l| !l.starts_with("P_rect_02")).map(|l| format!("{l}\n")).collect();
    std::fs::write(bad.join("calib_cam_to_cam.txt"), &c2c).unwrap();
    std::fs::copy(calib_dir().join("calib_velo_to_cam.txt"), bad.join("calib_velo_to_cam.txt")).unwrap();
    let out = dir.path().join("g.npy");
    let e = fails(&["ground", "--calib", s(&bad), "--width", "640", "--height", "192", "--out", s(&out)]);
    assert!(e.contains("P_rect_02") && e.contains("calib_cam_to_cam.txt"), "{e}");
    // Malformed number, with its line.
    let c2c2 = std::fs::read_to_string(calib_dir().join("calib_cam_to_cam.txt"))
        .unwrap()
        .replace("7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01", "7.215377e+02 0.0.0 6.095593e+02 4.485728e+01");
    std::fs::write(bad.join("calib_cam_to_cam.txt"), &c2c2).unwrap();
    let e = fails(&["ground", "--calib", s(&bad), "--width", "640", "--height", "192", "--out", s(&out)]);
    assert!(e.contains("calib_cam_to_cam.txt:") && e.contains("0.0.0"), "{e}");
    assert!(!out.exists());
    // Short .bin.
    let short = dir.path().join("short.bin");
    std::fs::write(&short, [0u8; 17]).unwrap();
    let e = fails(&["gt", "--calib", s(&calib_dir()), "--velo", s(&short), "--out", s(&out)]);
    assert!(e.contains("short.bin") && e.contains("17"), "{e}");
    // Missing calibration directory; camera.toml with a non-positive focal length.
    let e = fails(&["ground", "--calib", "/nonexistent/calib", "--width", "64", "--height", "32", "--out", s(&out)]);
    assert!(e.contains("/nonexistent/calib"), "{e}");
    let cam = dir.path().join("camera.toml");
    std::fs::write(&cam, "[intrinsics]\nfx = 0.0\nfy = 1.0\ncx = 1.0\ncy = 1.0\nwidth = 4\nheight = 4\n[mount]\nheight_m = 1.0\npitch_deg = 0.0\nroll_deg = 0.0\n").unwrap();
    let e = fails(&["ground", "--camera", s(&cam), "--width", "64", "--height", "32", "--out", s(&out)]);
    assert!(e.contains("camera.toml") && e.contains("fx"), "{e}");
    // eval-depth with mismatched counts.
    let (p, g) = (dir.path().join("p"), dir.path().join("gg"));
    std::fs::create_dir_all(&p).unwrap();
    std::fs::create_dir_all(&g).unwrap();
    write_depth_npy(&p.join("a.npy"), &DepthMap::from_vec(1, 1, vec![1.0])).unwrap();
    let e = fails(&["eval-depth", "--pred", s(&p), "--gt", s(&g)]);
    assert!(e.contains("1 predictions") && e.contains("0 GT"), "{e}");
    // One fixed value and a range for the same mount parameter: refused, not one silently dropped.
    let w = dir.path().join("w");
    for (one, range) in
        [("--camera-height", "--camera-height-range"), ("--pitch", "--pitch-range"), ("--roll", "--roll-range")]
    {
        let e = fails(&["synth", "--out", s(&w), one, "1", range, "0", "2", "--drives", "1", "--frames", "3"]);
        assert!(e.contains(one) && e.contains(range) && e.contains("cannot be used with"), "{e}");
    }
    assert!(!w.exists());
}

#[test]
fn synth_world_runs_through_ground_gt_and_eval_depth() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("world");
    let args = [
        "synth",
        "--out",
        s(&out),
        "--drives",
        "2",
        "--frames",
        "3",
        "--width",
        "320",
        "--height",
        "96",
        "--lidar",
        "--preset",
        "highcam",
        "--style",
        "classic",
    ];
    let printed = ok(&args);
    assert!(printed.contains("wrote 2 drives x 3 frames (320x96, LiDAR), style classic"), "{printed}");
    // Existing output is protected.
    let e = fails(&args);
    assert!(e.contains("not empty"), "{e}");
    let drive = out.join("2026_01_02/2026_01_02_drive_0002_sync");
    // groco ground --camera on the drive's camera.toml: the highcam mount (2.2 m, pitch -3).
    let g = dir.path().join("g.npy");
    let printed =
        ok(&["ground", "--camera", s(&drive.join("camera.toml")), "--width", "320", "--height", "96", "--out", s(&g)]);
    assert!(printed.contains("camera height above the plane: 2.2000 m"), "{printed}");
    // The dense GT of ground pixels equals that prior (up to the PNG's 1/256 m quantisation).
    let prior = read_depth_npy(&g).unwrap();
    let gt =
        groco_core::io::png::read_depth_png(&drive.join("proj_depth/groundtruth/image_02/0000000001.png")).unwrap();
    let (_, _, class) = read_grey8_png(&drive.join("class/image_02/0000000001.png")).unwrap();
    let mut n = 0;
    for i in 0..class.len() {
        if groco_synth::world::SurfaceClass::from_u8(class[i]).is_some_and(|c| c.is_ground()) && gt.data_m[i] < 255.0 {
            assert!((gt.data_m[i] - prior.data_m[i]).abs() <= 0.5 / 256.0 + 1e-4 * prior.data_m[i], "pixel {i}");
            n += 1;
        }
    }
    assert!(n > 3000, "{n} ground pixels");
    // groco gt on the test split (the held-out drive), then eval-depth of the dense GT against it.
    let lidar_gt = dir.path().join("lidar");
    ok(&[
        "gt",
        "--data",
        s(&out),
        "--split",
        s(&out.join("splits/test_files.txt")),
        "--mode",
        "exact",
        "--out",
        s(&lidar_gt),
    ]);
    let dense = dir.path().join("dense");
    std::fs::create_dir_all(&dense).unwrap();
    let m = groco_core::io::png::read_depth_png(&drive.join("proj_depth/groundtruth/image_02/0000000001.png")).unwrap();
    write_depth_npy(&dense.join("0000000000.npy"), &m).unwrap();
    let json = dir.path().join("m.json");
    ok(&["eval-depth", "--pred", s(&dense), "--gt", s(&lidar_gt), "--json", s(&json)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["mean"]["a1"].as_f64().unwrap() > 0.97, "{v}");
}

#[test]
fn synth_style_presets_files_and_their_errors() {
    use groco_synth::style_file::parse_style;
    use groco_synth::world::WorldStyle;
    let dir = tempfile::tempdir().unwrap();
    // --print-style prints a complete style that reads back as the preset.
    for (name, style) in [("classic", WorldStyle::classic()), ("harsh", WorldStyle::harsh())] {
        let text = ok(&["synth", "--print-style", name]);
        assert_eq!(parse_style(&text, Path::new("printed")).unwrap(), style, "{text}");
    }
    // A partial file: the rest are the varied defaults; the world records its style.
    let file = dir.path().join("my_style.toml");
    std::fs::write(&file, "[sensor]\njpeg_prob = 1.0\njpeg_quality = [70, 70]\n").unwrap();
    let world = dir.path().join("w");
    let small = ["--drives", "2", "--frames", "3", "--width", "160", "--height", "48"];
    let mut args = vec!["synth", "--out", s(&world), "--style", s(&file), "--camera-height", "1.8", "--fx", "200"];
    args.extend(small);
    let printed = ok(&args);
    assert!(
        printed.contains("style ") && printed.contains("my_style.toml") && printed.contains("JPEG q70"),
        "{printed}"
    );
    let mut want = WorldStyle::varied();
    (want.sensor.jpeg_prob, want.sensor.jpeg_quality) = (1.0, (70, 70));
    let written = std::fs::read_to_string(world.join("style.toml")).unwrap();
    assert_eq!(parse_style(&written, Path::new("style.toml")).unwrap(), want);
    // Explicit --camera-height and --fx are kept as given under the varied camera jitter.
    let ext: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(world.join("extrinsics.json")).unwrap()).unwrap();
    for d in ext["drives"].as_object().unwrap().values() {
        assert_eq!((d["camera_height_m"].as_f64(), d["intrinsics"]["fx"].as_f64()), (Some(1.8), Some(200.0)), "{d}");
        assert_eq!(d["sensor"]["jpeg_quality"], 70, "{d}");
    }
    // Errors name the file and the field; an unknown preset lists the presets.
    let out = dir.path().join("never");
    for (text, field) in
        [("[sensor]\nnoise_sigma = [5, 1]\n", "sensor.noise_sigma"), ("[traffic]\nheavy = 1\n", "heavy")]
    {
        std::fs::write(&file, text).unwrap();
        let mut args = vec!["synth", "--out", s(&out), "--style", s(&file)];
        args.extend(small);
        let e = fails(&args);
        assert!(e.contains("my_style.toml") && e.contains(field), "{e}");
    }
    let e = fails(&["synth", "--out", s(&out), "--style", "sunny"]);
    assert!(e.contains("classic, varied, harsh"), "{e}");
    assert!(!out.exists());
}

/// The mean metrics of a plain `groco eval` of `run` on `world` (written to `json`).
fn w_plain_mean(json: &Path, run: &Path, world: &Path) -> serde_json::Value {
    ok(&["eval", "--weights", s(run), "--data", s(world), "--json", s(json)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    v["runs"][0]["summary"]["mean"].clone()
}

#[test]
fn train_resume_and_eval_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let world = dir.path().join("world");
    let args = ["synth", "--out", s(&world), "--drives", "2", "--frames", "6", "--width", "320", "--height", "96"];
    ok(&args);
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/overfit.toml");
    let run = dir.path().join("run");
    let train = |steps: &str, resume: bool| {
        let mut a = vec![
            "train",
            "--config",
            s(&config),
            "--data",
            s(&world),
            "--out",
            s(&run),
            "--max-steps",
            steps,
            "--no-progress",
        ];
        if resume {
            a.push("--resume");
        }
        groco(&a)
    };
    let o = train("3", false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("done after 3 steps"));
    // Without --resume an existing run is refused; with it, training continues to step 5.
    let o = train("5", false);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("not empty"));
    let o = train("5", true);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("done after 5 steps"));
    // Its learning curves as a PNG (5 logged steps: 1, then every log_every).
    let curves = dir.path().join("curves.png");
    let printed = ok(&["curves", "--run", s(&run), "--out", s(&curves), "--true-t", "1.0"]);
    assert!(printed.contains("training points"), "{printed}");
    let png = std::fs::read(&curves).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let e = fails(&["curves", "--run", s(&dir.path().join("no_run")), "--out", s(&curves)]);
    assert!(e.contains("no_run"), "{e}");
    // Evaluation of the run on the held-out drive: both metric rows and the ratios.
    let json = dir.path().join("eval.json");
    let printed = ok(&["eval", "--weights", s(&run), "--data", s(&world), "--json", s(&json)]);
    assert!(printed.contains("| groco | none (metric) |") && printed.contains("| groco | median |"), "{printed}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let run0 = &v["runs"][0];
    assert!(run0["groco"]["images"].as_u64().unwrap() >= 1 && run0["groco"]["ratio_ground"].as_f64().unwrap() > 0.5);
    assert!(printed.contains("abs_rel |   sq_rel |"), "the Monodepth2 table: {printed}");
    // The synthetic world has class maps: the attention is measured against its true ground.
    assert!(printed.contains("ground attention (a' > 0.5) vs the true ground (class maps,"), "{printed}");
    assert_eq!(run0["groco"]["attention_images"], run0["groco"]["images"], "{v}");
    assert!(run0["groco"]["attention"]["iou"].as_f64().is_some_and(|x| (0.0..=1.0).contains(&x)), "{v}");
    // The transfer protocol: the training world's held-out drives, two generated unseen worlds of
    // other styles and cameras, and the real KITTI frame; a table, JSON and attention pictures.
    let tdir = dir.path().join("transfer");
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data");
    let printed = ok(&[
        "transfer",
        "--weights",
        s(&run),
        "--train-world",
        s(&world),
        "--out",
        s(&tdir),
        "--drives",
        "1",
        "--frames",
        "4",
        "--data",
        s(&data),
        "--pictures",
        "2",
    ]);
    assert!(printed.contains("| evaluated on | frames | metric AbsRel"), "{printed}");
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tdir.join("transfer.json")).unwrap()).unwrap();
    let rows = t["rows"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["A_training_world_test", "B_kitti_varied", "C_highcam_harsh", "real_kitti_000114"], "{t}");
    for r in rows {
        assert!(r["ratio"].as_f64().is_some_and(|x| x > 0.0) && r["abs_rel"].as_f64().is_some_and(|x| x > 0.0), "{r}");
    }
    for r in &rows[..3] {
        assert!(r["attention_iou"].as_f64().is_some_and(|x| (0.0..=1.0).contains(&x)), "{r}");
        let png = std::fs::read(tdir.join(r["attention_picture"].as_str().unwrap())).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
    assert!(rows[3]["ground_failure_warnings"].as_u64().is_some(), "{}", rows[3]);
    assert!(tdir.join("worlds/C_highcam_harsh/extrinsics.json").is_file());
    assert!(std::fs::read_to_string(tdir.join("transfer.md")).unwrap().contains("--preset highcam --style harsh"));
    let e = fails(&[
        "transfer",
        "--weights",
        s(&run),
        "--out",
        s(&tdir),
        "--no-generated",
        "--world",
        s(&dir.path().join("no_world")),
    ]);
    assert!(e.contains("no_world") && e.contains("split"), "{e}");
    let test_lines: Vec<String> = std::fs::read_to_string(world.join("splits/test_files.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(String::from)
        .collect();
    let per_image = run0["summary"]["per_image"].as_array().unwrap();
    assert_eq!(per_image.len(), test_lines.len(), "{v}");
    assert_eq!(run0["summary"]["options"]["gt_mask"], "range");
    // --save-pred writes one map per line at the GT size, in list order: `groco eval-depth` of those
    // files against the same lines' GT PNGs reproduces eval's own per-image and mean metrics.
    let preds = dir.path().join("preds");
    let gts = dir.path().join("gts");
    std::fs::create_dir_all(&gts).unwrap();
    ok(&["eval", "--weights", s(&run), "--data", s(&world), "--save-pred", s(&preds), "--json", s(&json)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for (i, l) in test_lines.iter().enumerate() {
        let f: Vec<&str> = l.split_whitespace().collect();
        let frame: u32 = f[1].parse().unwrap();
        let src = world.join(f[0]).join(format!("proj_depth/groundtruth/image_02/{frame:010}.png"));
        std::fs::copy(&src, gts.join(format!("{i:06}.png"))).unwrap();
        let p = read_depth_npy(&preds.join(format!("{i:06}.npy"))).unwrap();
        assert_eq!((p.width, p.height), (320, 96), "GT resolution");
    }
    let j2 = dir.path().join("eval_depth.json");
    ok(&["eval-depth", "--pred", s(&preds), "--gt", s(&gts), "--json", s(&j2)]);
    let w: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&j2).unwrap()).unwrap();
    for k in ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"] {
        let (a, b) = (v["runs"][0]["summary"]["mean"][k].as_f64().unwrap(), w["mean"][k].as_f64().unwrap());
        assert!((a - b).abs() <= 1e-9 * a.abs().max(1.0), "{k}: eval {a} vs eval-depth {b}");
    }
    // Median scaling: the per-image ratios are reported, and the scaled AbsRel matches eval-depth's.
    ok(&["eval", "--weights", s(&run), "--data", s(&world), "--median-scaling", "--json", s(&json)]);
    ok(&["eval-depth", "--pred", s(&preds), "--gt", s(&gts), "--median-scaling", "--json", s(&j2)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let w: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&j2).unwrap()).unwrap();
    let (a, b) = (v["runs"][0]["summary"]["mean"]["abs_rel"].as_f64().unwrap(), w["mean"]["abs_rel"].as_f64().unwrap());
    assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    assert!(v["runs"][0]["summary"]["ratio_median"].as_f64().unwrap() > 0.0);
    // The rotation sweep: five rows in the paper's order; "none" is the plain evaluation, the
    // rotated GT is cropped (fewer valid pixels).
    let printed = ok(&["eval", "--weights", s(&run), "--data", s(&world), "--rotation-sweep", "--json", s(&json)]);
    for label in ["| none |", "| roll 5° |", "| pitch −5° |", "| yaw 5° |", "| yaw 15° |"] {
        assert!(printed.contains(label), "{label}: {printed}");
    }
    let sweep: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let runs = sweep["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 5);
    assert_eq!(runs[0]["summary"]["mean"], w_plain_mean(&dir.path().join("eval.json"), &run, &world));
    let px = |r: &serde_json::Value| r["summary"]["per_image"][0]["valid_pixels"].as_u64().unwrap();
    for r in &runs[1..] {
        assert!(px(r) < px(&runs[0]), "{}", r["label"]);
    }
    assert_eq!(runs[4]["rotation"]["yaw_deg"].as_f64().unwrap(), 15.0);
    let printed =
        ok(&["eval", "--weights", s(&run), "--data", s(&world), "--rotations", "-5", "0", "0", "--json", s(&json)]);
    let one: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(one["runs"][0]["summary"]["mean"], runs[2]["summary"]["mean"], "{printed}");
    // Another network size than the training one (192x64 here): --width/--height feed the network
    // at that size (other numbers, same GT); sizes that are not multiples of 32 are refused by name.
    let printed = ok(&["eval", "--weights", s(&run), "--data", s(&world), "--width", "128", "--height", "64"]);
    assert!(printed.contains("at 128x64"), "{printed}");
    let printed = ok(&["eval", "--weights", s(&run), "--data", s(&world), "--json", s(&json)]);
    assert!(printed.contains("at 192x64"), "the training size by default: {printed}");
    let ok_small = ok(&[
        "eval",
        "--weights",
        s(&run),
        "--data",
        s(&world),
        "--width",
        "128",
        "--height",
        "64",
        "--save-pred",
        s(&preds),
        "--force",
        "--json",
        s(&j2),
    ]);
    let small: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&j2).unwrap()).unwrap();
    let trained: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let mean = |v: &serde_json::Value| v["runs"][0]["summary"]["mean"]["abs_rel"].as_f64().unwrap();
    assert!((mean(&small) - mean(&trained)).abs() > 1e-6, "{ok_small}");
    let p = read_depth_npy(&preds.join("000000.npy")).unwrap();
    assert_eq!((p.width, p.height), (320, 96), "predictions still at the GT resolution");
    let e = fails(&["eval", "--weights", s(&run), "--data", s(&world), "--cameras", "01"]);
    assert!(e.contains("--cameras") && e.contains("--dataset ddad"), "{e}");
    let e = fails(&["eval", "--weights", s(&run), "--data", s(&world), "--width", "100"]);
    assert!(e.contains("--width 100") && e.contains("multiples of 32"), "{e}");
    // Protocol errors: no LiDAR in this world, --gt-dir without improved GT, a bad depth range.
    let e = fails(&["eval", "--weights", s(&run), "--data", s(&world), "--gt", "velodyne"]);
    assert!(e.contains("velodyne_points/data") && e.contains(".bin"), "{e}");
    let e = fails(&["eval", "--weights", s(&run), "--data", s(&world), "--gt", "velodyne", "--gt-dir", s(&gts)]);
    assert!(e.contains("--gt-dir"), "{e}");
    let e = fails(&["eval", "--weights", s(&run), "--data", s(&world), "--max-depth", "0.0001"]);
    assert!(e.contains("max_depth"), "{e}");
    // Inference on a frame of the world with its drive's camera.toml writes every output.
    let drive = world.join("2026_01_01/2026_01_01_drive_0001_sync");
    let image = drive.join("image_02/data/0000000002.png");
    let inf = dir.path().join("infer");
    let printed = ok(&[
        "infer",
        "--weights",
        s(&run),
        "--input",
        s(&image),
        "--camera",
        s(&drive.join("camera.toml")),
        "--out",
        s(&inf),
    ]);
    assert!(printed.contains("320x96"), "{printed}");
    let depth = read_depth_npy(&inf.join("0000000002.depth.npy")).unwrap();
    assert_eq!((depth.width, depth.height), (320, 96));
    assert!(depth.data_m.iter().all(|d| (0.1..=100.0).contains(d)));
    let png = groco_core::io::png::read_depth_png(&inf.join("0000000002.depth.png")).unwrap();
    for (a, b) in png.data_m.iter().zip(&depth.data_m) {
        assert!((a - b).abs() <= 0.5 / 256.0 + 1e-6, "{a} vs {b}");
    }
    let mut ply_file = std::io::BufReader::new(std::fs::File::open(inf.join("0000000002.ply")).unwrap());
    let ply = ply_rs::parser::Parser::<ply_rs::ply::DefaultElement>::new().read_ply(&mut ply_file).unwrap();
    assert_eq!(ply.payload["vertex"].len(), 320 * 96);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(inf.join("0000000002.json")).unwrap()).unwrap();
    // The drive's own (style-jittered) camera height, from its camera.toml.
    let ext: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(world.join("extrinsics.json")).unwrap()).unwrap();
    let height = ext["drives"]["2026_01_01/2026_01_01_drive_0001_sync"]["camera_height_m"].as_f64().unwrap();
    assert!((meta["camera_height_m"].as_f64().unwrap() - height).abs() < 1e-6, "{meta} vs {height}");
    for f in ["viz.png", "attn.png", "ground.png"] {
        assert!(inf.join(format!("0000000002.{f}")).is_file(), "{f}");
    }
    // The ground output is the prior of the drive's camera.toml at the network size (64x192 here),
    // with the intrinsics of the pixel-area resize; `groco ground` (GroCo's plain scaling) differs
    // from it by that half-pixel convention only.
    let cam_file = groco_core::geometry::camera_file::CameraFile::read(&drive.join("camera.toml")).unwrap();
    let k_net = cam_file.intrinsics.resized_pixel_area(192, 64);
    let form = groco_core::geometry::ground::plane_ground_form(
        &cam_file.ground_plane(),
        &k_net,
        &nalgebra::Matrix3::identity(),
    );
    let opts = groco_core::geometry::ground::GroundOptions { max_depth_m: Some(100.0), flip: false };
    let expect = groco_core::geometry::ground::ground_prior(&form, &k_net, &opts);
    let (_, _, g8) = read_grey8_png(&inf.join("0000000002.ground.png")).unwrap();
    assert_eq!(g8, groco_core::geometry::ground::ground_to_u8(&expect, 100.0));
    let g = dir.path().join("g.npy");
    ok(&["ground", "--camera", s(&drive.join("camera.toml")), "--width", "192", "--height", "64", "--out", s(&g)]);
    let plain = read_depth_npy(&g).unwrap();
    let differ =
        groco_core::geometry::ground::ground_to_u8(&plain, 100.0).iter().zip(&g8).filter(|(a, b)| a != b).count();
    assert!(differ > 0, "the two conventions give different 8-bit priors");
    let e = fails(&["infer", "--weights", s(&run), "--input", s(&image), "--out", s(&inf)]);
    assert!(e.contains("--camera"), "{e}");
    let cam = drive.join("camera.toml");
    let e = fails(&[
        "infer",
        "--weights",
        s(&run),
        "--input",
        s(&image),
        "--camera",
        s(&cam),
        "--out",
        s(&inf),
        "--save",
        "npy,foo",
    ]);
    assert!(e.contains("unknown output 'foo'"), "{e}");
    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, b"junk").unwrap();
    let e = fails(&["infer", "--weights", s(&run), "--input", s(&junk), "--camera", s(&cam), "--out", s(&inf)]);
    assert!(e.contains("junk.png") && e.contains("not a PNG or JPEG"), "{e}");
    // Two images with one stem would overwrite each other's outputs: refused before anything is written.
    let dup = dir.path().join("dup");
    std::fs::create_dir_all(&dup).unwrap();
    std::fs::copy(&image, dup.join("x.png")).unwrap();
    std::fs::copy(&image, dup.join("x.jpg")).unwrap();
    let dup_out = dir.path().join("dup_out");
    let e = fails(&["infer", "--weights", s(&run), "--input", s(&dup), "--camera", s(&cam), "--out", s(&dup_out)]);
    assert!(e.contains("x.jpg") && e.contains("x.png") && e.contains("rename"), "{e}");
    assert!(!dup_out.join("x.depth.npy").exists());
    // An image of another aspect ratio than the camera's is stretched with a stronger warning.
    let rgb = groco_core::io::image::read_image_rgb8(&image).unwrap();
    let tall = groco_core::io::image::resize_rgb8_bilinear(&rgb, rgb.width, rgb.height * 2);
    let tall_png = dir.path().join("tall.png");
    groco_core::io::png::write_rgb8_png(&tall_png, tall.width, tall.height, &tall.data).unwrap();
    let o = groco(&["infer", "--weights", s(&run), "--input", s(&tall_png), "--camera", s(&cam), "--out", s(&dup_out)]);
    assert!(o.status.success());
    let warned = String::from_utf8_lossy(&o.stderr);
    assert!(warned.contains("aspect ratio differs") && warned.contains("x2.000 vertically"), "{warned}");
    let bad_cam = dir.path().join("bad_camera.toml");
    std::fs::write(&bad_cam, "[intrinsics]\nfx = -1.0\n").unwrap();
    let e = fails(&["infer", "--weights", s(&run), "--input", s(&image), "--camera", s(&bad_cam), "--out", s(&inf)]);
    assert!(e.contains("bad_camera.toml"), "{e}");
    // Training: a bad device and a missing config are named.
    let e = fails(&[
        "train",
        "--config",
        s(&config),
        "--data",
        s(&world),
        "--out",
        s(&dir.path().join("r2")),
        "--device",
        "gpu",
    ]);
    assert!(e.contains("unknown device 'gpu'"), "{e}");
    // `--device cuda` on a machine without a usable GPU says why (backend not loadable, or no device).
    if !ok(&["info"]).contains("cuda available: true") {
        let e = fails(&[
            "bench",
            "infer",
            "--encoder",
            "resnet18",
            "--batch",
            "1",
            "--height",
            "64",
            "--width",
            "128",
            "--iters",
            "1",
            "--device",
            "cuda",
        ]);
        assert!(
            e.contains("--device cuda: libtorch's CUDA backend")
                && (e.contains("sees no CUDA device") || e.contains("could not be loaded")),
            "{e}"
        );
    }
    let e = fails(&[
        "train",
        "--config",
        s(&dir.path().join("none.toml")),
        "--data",
        s(&world),
        "--out",
        s(&dir.path().join("r3")),
    ]);
    assert!(e.contains("none.toml") && e.matches("No such file").count() == 1, "{e}");
    // Weights of another kind of file, and a missing run, give clear errors.
    let e = fails(&["eval", "--weights", s(&config), "--data", s(&world)]);
    assert!(e.contains("overfit.toml"), "{e}");
    let e = fails(&["eval", "--weights", s(&dir.path().join("nope")), "--data", s(&world)]);
    assert!(e.contains("nope"), "{e}");
}

#[test]
fn demo_runs_end_to_end_within_a_small_budget() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let printed = ok(&["demo", "--out", s(&out), "--minutes", "1", "--drives", "3", "--frames", "5", "--threads", "2"]);
    assert!(printed.contains("## Checks"), "{printed}");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for row in ["| GroCo | none (metric) |", "| GroCo | median |", "| monodepth2 | none (metric) |", "| trivial:"] {
        assert!(report.contains(row), "missing {row} in\n{report}");
    }
    assert_eq!(report.matches("PASS:").count() + report.matches("FAIL:").count(), 4, "{report}");
    // The attention on the hardest held-out frames and the transfer rows (unseen world, real frame).
    assert!(report.contains("![attention](attention.png)"), "{report}");
    assert!(report.contains("| B_kitti_varied |") && report.contains("| real_kitti_000114 |"), "{report}");
    // A failed check under a small budget comes with the note that the checks need the default one.
    let note = "The checks are set for the default budget (25 min";
    assert_eq!(report.contains("FAIL:"), report.contains(note), "{report}");
    for f in [
        "groco_curves.png",
        "monodepth2_curves.png",
        "predictions.png",
        "attention.png",
        "transfer/B_kitti_varied/extrinsics.json",
        "groco/weights.safetensors",
        "monodepth2/weights.safetensors",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // A second run replaces the earlier demo; a foreign non-empty directory is refused.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    let e = fails(&["demo", "--out", s(&other), "--minutes", "1"]);
    assert!(e.contains("not empty"), "{e}");
}
