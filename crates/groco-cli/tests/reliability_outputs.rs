//! Reliability of groco's outputs (issue #19): `--force` never removes what groco did not write nor
//! the working directory, stale outputs never mix with new ones, non-finite predictions are
//! errors, numeric flags refuse nonsense, and a write error (a file-size limit standing in for a
//! full disk) is named and leaves no torn output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use groco_core::testing::shared_data;

fn groco_in(dir: Option<&Path>, args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_groco"));
    c.args(args);
    if let Some(d) = dir {
        c.current_dir(d);
    }
    c.output().expect("running groco")
}

fn groco(args: &[&str]) -> Output {
    groco_in(None, args)
}

fn ok(args: &[&str]) -> Output {
    let o = groco(args);
    assert!(o.status.success(), "groco {args:?} failed:\n{}", String::from_utf8_lossy(&o.stderr));
    o
}

fn fails_in(dir: Option<&Path>, args: &[&str]) -> String {
    let o = groco_in(dir, args);
    assert!(!o.status.success(), "groco {args:?} should have failed:\n{}", String::from_utf8_lossy(&o.stdout));
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn fails(args: &[&str]) -> String {
    fails_in(None, args)
}

/// groco under a 64-block file-size limit with SIGXFSZ ignored: writes past it fail with EFBIG
/// ("File too large") instead of killing the process — a full disk where none can be mounted.
fn groco_limited(args: &[&str]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg("trap '' XFSZ; ulimit -f 64; exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_groco"))
        .args(args)
        .output()
        .expect("running groco under ulimit")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// A tiny world's `groco synth` arguments (2 drives x 4 frames, 64x32, the classic style).
fn tiny_world(out: &Path) -> Vec<String> {
    [
        "synth",
        "--out",
        s(out),
        "--drives",
        "2",
        "--frames",
        "4",
        "--width",
        "64",
        "--height",
        "32",
        "--style",
        "classic",
    ]
    .map(String::from)
    .to_vec()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// A world and a run trained one step on it (configs/overfit.toml, 192x64), made once per test
/// process under cargo's target tmp dir.
fn trained() -> &'static (PathBuf, PathBuf) {
    static RUN: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    RUN.get_or_init(|| {
        let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        // The fixtures of earlier test processes (a static is never dropped) are removed once
        // their process is gone.
        for e in std::fs::read_dir(&tmp).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(pid) = name.strip_prefix("reliability_outputs_").and_then(|p| p.parse::<u32>().ok()) {
                if !Path::new("/proc").join(pid.to_string()).exists() {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let root = tmp.join(format!("reliability_outputs_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let world = root.join("world");
        ok(&["synth", "--out", s(&world), "--drives", "2", "--frames", "6", "--width", "192", "--height", "64"]);
        let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/overfit.toml");
        let run = root.join("run");
        ok(&[
            "train",
            "--config",
            s(&config),
            "--data",
            s(&world),
            "--out",
            s(&run),
            "--max-steps",
            "1",
            "--no-progress",
        ]);
        (world, run)
    })
}

/// A copy of the run's weights file with every float32 tensor set to NaN (metadata kept).
fn nan_weights(run: &Path, dst: &Path) {
    use safetensors::tensor::{Dtype, SafeTensors, TensorView};
    let bytes = std::fs::read(run.join("weights.safetensors")).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let info = meta.metadata().clone();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> =
        st.tensors().into_iter().map(|(n, t)| (n, t.dtype(), t.shape().to_vec(), t.data().to_vec())).collect();
    let mut poisoned = 0;
    for (_, dtype, _, data) in &mut owned {
        if *dtype == Dtype::F32 {
            data.chunks_mut(4).for_each(|c| c.copy_from_slice(&f32::NAN.to_le_bytes()));
            poisoned += 1;
        }
    }
    assert!(poisoned > 0, "no float32 tensor in the weights");
    let views: Vec<(String, TensorView)> = owned
        .iter()
        .map(|(n, d, shape, data)| (n.clone(), TensorView::new(*d, shape.clone(), data).unwrap()))
        .collect();
    std::fs::write(dst, safetensors::serialize(views, &info).unwrap()).unwrap();
}

// ---------------------------------------------------------------------------------------------
// groco synth --force

#[test]
fn synth_force_never_removes_the_working_directory_or_foreign_files() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path().join("work");
    std::fs::create_dir_all(work.join("sub")).unwrap();
    std::fs::write(work.join("canary.txt"), "keep me").unwrap();
    // `--out .` and `--out sub/..` name the working directory: refused, the canary kept.
    for (cwd, out) in [(work.clone(), "."), (work.join("sub"), ".."), (work.clone(), "sub/..")] {
        let mut args = tiny_world(Path::new(out));
        args.push("--force".into());
        let e = fails_in(Some(&cwd), &strs(&args));
        assert!(e.contains("refusing to replace") && e.contains("holds the current directory"), "{out}: {e}");
        assert_eq!(std::fs::read_to_string(work.join("canary.txt")).unwrap(), "keep me");
        assert!(work.join("sub").is_dir());
    }
    // From elsewhere, `work/sub/..` is a directory that is no groco world: refused, naming what it holds.
    let mut args = tiny_world(&work.join("sub/.."));
    args.push("--force".into());
    let e = fails(&strs(&args));
    assert!(e.contains("replaces only an earlier groco synth world") && e.contains("'canary.txt'"), "{e}");
    assert_eq!(names(&work), ["canary.txt", "sub"]);
    assert_eq!(names(dir.path()), ["work"], "no temporary tree left beside it");
    // Without --force a non-empty directory is refused as before.
    let e = fails(&strs(&tiny_world(&work)));
    assert!(e.contains("not empty"), "{e}");
    // `--out .` in an empty working directory writes the world into it (the directory kept).
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let o = groco_in(Some(&empty), &strs(&tiny_world(Path::new("."))));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(empty.join("extrinsics.json").is_file() && empty.join("splits/test_files.txt").is_file());
    assert_eq!(names(dir.path()), ["empty", "work"], "no temporary tree left beside it");
}

#[test]
fn synth_force_replaces_an_earlier_world_says_so_and_cleans_stale_partial_trees() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w");
    ok(&strs(&tiny_world(&w)));
    let img = w.join("2026_01_01/2026_01_01_drive_0001_sync/image_02/data/0000000001.png");
    let first = std::fs::read(&img).unwrap();
    // Partial trees of a dead process (killed mid-run) and of a live one (this test).
    let mut child = Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let stale = dir.path().join(format!(".w.partial-{dead}"));
    let live = dir.path().join(format!(".w.partial-{}", std::process::id()));
    for p in [&stale, &live] {
        std::fs::create_dir_all(p.join("2026_01_01")).unwrap();
    }
    let mut args = tiny_world(&w);
    args.extend(["--force", "--seed", "9"].map(String::from));
    let o = ok(&strs(&args));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--force: replacing the earlier groco synth world") && err.contains("/w ("), "{err}");
    assert_ne!(std::fs::read(&img).unwrap(), first, "the world was replaced");
    assert!(!stale.exists(), "the dead run's partial tree is removed");
    assert!(live.exists(), "a live process's partial tree is kept");
    std::fs::remove_dir_all(&live).unwrap();
    assert_eq!(names(dir.path()), ["w"]);
    // A world with a file of the user's in it is not replaced, and the file kept.
    std::fs::write(w.join("notes.txt"), "mine").unwrap();
    let e = fails(&strs(&args));
    assert!(e.contains("'notes.txt'"), "{e}");
    assert_eq!(std::fs::read_to_string(w.join("notes.txt")).unwrap(), "mine");
    // A file as --out is refused.
    let e = fails(&strs(&tiny_world(&w.join("notes.txt"))));
    assert!(e.contains("not a directory"), "{e}");
}

#[test]
fn synth_write_error_is_named_and_leaves_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w");
    let mut args = tiny_world(&w);
    args.push("--lidar".into());
    let o = groco_limited(&strs(&args));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the LiDAR scans exceed the limit: {e}");
    let scan = dir.path().canonicalize().unwrap().join("w/2026_01_01/2026_01_01_drive_0001_sync/velodyne_points/data/");
    assert!(e.contains("File too large") && e.contains(s(&scan)) && e.contains("nothing was written"), "{e}");
    assert!(names(dir.path()).is_empty(), "no world and no temporary tree: {:?}", names(dir.path()));
}

// ---------------------------------------------------------------------------------------------
// groco gt --split

/// A KITTI raw tree of one drive (the real 2011_09_26 calibration, the 000114 scan as frames
/// 0..3) and a split file of `n` of its frames.
fn kitti_tree(root: &Path, n: usize) -> PathBuf {
    let date = root.join("2011_09_26");
    let drive = date.join("2011_09_26_drive_0001_sync");
    std::fs::create_dir_all(drive.join("velodyne_points/data")).unwrap();
    for f in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"] {
        std::fs::copy(shared_data().join("kitti_raw/2011_09_26").join(f), date.join(f)).unwrap();
    }
    for i in 0..4 {
        std::fs::copy(
            shared_data().join("kitti_object_000114/000114.bin"),
            drive.join(format!("velodyne_points/data/{i:010}.bin")),
        )
        .unwrap();
    }
    let split = root.join(format!("split{n}.txt"));
    let text: String = (0..n).map(|i| format!("2011_09_26/2011_09_26_drive_0001_sync {i} l\n")).collect();
    std::fs::write(&split, text).unwrap();
    split
}

#[test]
fn gt_split_refuses_stale_outputs_and_writes_whole_or_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("kitti");
    let (three, two) = (kitti_tree(&root, 3), kitti_tree(&root, 2));
    let out = dir.path().join("gt");
    let gt = |split: &Path, force: bool| {
        let mut a = vec!["gt", "--data", s(&root), "--split", s(split), "--out", s(&out)];
        if force {
            a.push("--force");
        }
        a.iter().map(|x| x.to_string()).collect::<Vec<_>>()
    };
    ok(&strs(&gt(&three, false)));
    assert_eq!(names(&out).len(), 3);
    // A non-empty --out is refused; --force replaces it whole: no third map of the earlier export.
    let e = fails(&strs(&gt(&two, false)));
    assert!(e.contains("not empty") && e.contains("--force"), "{e}");
    let o = ok(&strs(&gt(&two, true)));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force: replacing"));
    assert_eq!(names(&out), ["0000000000.npy", "0000000001.npy"]);
    // A file groco did not write is never replaced.
    std::fs::write(out.join("readme.txt"), "mine").unwrap();
    let e = fails(&strs(&gt(&two, true)));
    assert!(e.contains("'readme.txt'"), "{e}");
    std::fs::remove_file(out.join("readme.txt")).unwrap();
    // A corrupt scan (found only when read) leaves the earlier output as it was, and no temp tree.
    let before = std::fs::read(out.join("0000000001.npy")).unwrap();
    std::fs::write(root.join("2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000002.bin"), [1u8; 7])
        .unwrap();
    let e = fails(&strs(&gt(&three, true)));
    assert!(e.contains("0000000002.bin"), "{e}");
    assert_eq!(names(&out), ["0000000000.npy", "0000000001.npy"]);
    assert_eq!(std::fs::read(out.join("0000000001.npy")).unwrap(), before);
    assert_eq!(names(dir.path()), ["gt", "kitti"]);
    // Under a file-size limit: the map is named, nothing torn, no temp tree.
    let fresh = dir.path().join("fresh");
    let o = groco_limited(&["gt", "--data", s(&root), "--split", s(&two), "--out", s(&fresh)]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("File too large") && e.contains("0000000000.npy"), "{e}");
    assert!(!fresh.exists());
    assert_eq!(names(dir.path()), ["gt", "kitti"]);
}

// ---------------------------------------------------------------------------------------------
// groco infer / eval: --out inside --input, non-finite predictions, stale predictions, write errors

/// An input directory with one 256x128 PNG (the run's world frame, upscaled by repetition).
fn input_dir(dir: &Path, world: &Path) -> PathBuf {
    let input = dir.join("images");
    std::fs::create_dir_all(&input).unwrap();
    let src = world.join("2026_01_01/2026_01_01_drive_0001_sync/image_02/data/0000000001.png");
    std::fs::copy(src, input.join("frame.png")).unwrap();
    input
}

#[test]
fn infer_refuses_out_in_input_and_nan_weights_and_names_write_errors() {
    let (world, run) = trained();
    let dir = tempfile::tempdir().unwrap();
    let input = input_dir(dir.path(), world);
    let cam = world.join("2026_01_01/2026_01_01_drive_0001_sync/camera.toml");
    let infer = |out: &Path, weights: &Path| {
        ["infer", "--weights", s(weights), "--input", s(&input), "--camera", s(&cam), "--out", s(out)]
            .map(String::from)
            .to_vec()
    };
    // --out equal to or inside --input (also spelled with ..) is refused before anything is written.
    for out in [input.clone(), input.join("depth"), dir.path().join("images/../images/x")] {
        let e = fails(&strs(&infer(&out, run)));
        assert!(e.contains("--out") && e.contains("--input") && e.contains("read as inputs"), "{e}");
    }
    assert_eq!(names(&input), ["frame.png"]);
    // A working run writes every output and a JSON without non-finite pixels.
    let good = dir.path().join("good");
    ok(&strs(&infer(&good, run)));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(good.join("frame.json")).unwrap()).unwrap();
    assert_eq!(v["non_finite_pixels"]["depth"], 0, "{v}");
    // NaN weights: an error naming the image, no output.
    let nan = dir.path().join("nan.safetensors");
    nan_weights(run, &nan);
    let bad = dir.path().join("bad");
    let e = fails(&strs(&infer(&bad, &nan)));
    assert!(e.contains("frame.png") && e.contains("not finite"), "{e}");
    assert!(names(&bad).is_empty(), "{:?}", names(&bad));
    // Under a file-size limit: a clear error naming the file; the image has all outputs or none.
    let limited = dir.path().join("limited");
    let big = dir.path().join("big");
    std::fs::create_dir_all(&big).unwrap();
    // A 512x256 image (its depth.npy is 512 KiB, past the limit).
    let img = groco_core::io::image::read_image_rgb8(&input.join("frame.png")).unwrap();
    let up = groco_core::io::image::resize_rgb8_antialiased(&img, 512, 256);
    groco_core::io::png::write_rgb8_png(&big.join("frame.png"), 512, 256, &up.data).unwrap();
    let mut args = infer(&limited, run);
    args[4] = s(&big).to_string();
    let o = groco_limited(&strs(&args));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("File too large") && e.contains("frame.depth.npy"), "{e}");
    assert!(names(&limited).is_empty(), "no torn outputs: {:?}", names(&limited));
}

#[test]
fn eval_save_pred_is_replaced_whole_and_nan_and_sky_cameras_are_reported() {
    let (world, run) = trained();
    let dir = tempfile::tempdir().unwrap();
    let pred = dir.path().join("pred");
    let eval = |weights: &Path, data: &Path, extra: &[&str]| {
        let mut a = vec!["eval", "--weights", s(weights), "--data", s(data)];
        a.extend(extra);
        a.iter().map(|x| x.to_string()).collect::<Vec<_>>()
    };
    ok(&strs(&eval(run, world, &["--save-pred", s(&pred)])));
    let first = names(&pred);
    assert!(!first.is_empty() && first.iter().all(|n| n.len() == 10 && n.ends_with(".npy")), "{first:?}");
    // Non-empty: refused without --force; --force replaces it whole (an earlier extra map goes).
    let e = fails(&strs(&eval(run, world, &["--save-pred", s(&pred)])));
    assert!(e.contains("--save-pred") && e.contains("not empty"), "{e}");
    std::fs::copy(pred.join(&first[0]), pred.join("000099.npy")).unwrap();
    ok(&strs(&eval(run, world, &["--save-pred", s(&pred), "--force"])));
    assert_eq!(names(&pred), first);
    // Files groco did not write are never replaced.
    std::fs::write(pred.join("notes.txt"), "mine").unwrap();
    let e = fails(&strs(&eval(run, world, &["--save-pred", s(&pred), "--force"])));
    assert!(e.contains("'notes.txt'"), "{e}");
    assert!(pred.join("notes.txt").is_file());
    // NaN weights: an error naming the split line.
    let nan = dir.path().join("nan.safetensors");
    nan_weights(run, &nan);
    let e = fails(&strs(&eval(&nan, world, &[])));
    assert!(e.contains("2026_01_02/2026_01_02_drive_0002_sync") && e.contains("not finite"), "{e}");
    // A camera looking up (no ground in the image) is warned about per line and listed in the JSON.
    let sky = dir.path().join("sky");
    let mut args = tiny_world(&sky);
    args.extend(["--pitch", "25"].map(String::from));
    ok(&strs(&args));
    let json = dir.path().join("sky.json");
    let o = ok(&strs(&eval(run, &sky, &["--json", s(&json)])));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("the ground prior is empty (camera looking up"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(!v["runs"][0]["empty_ground"].as_array().unwrap().is_empty(), "{v}");
}

// ---------------------------------------------------------------------------------------------
// Numeric flags

#[test]
fn numeric_flags_refuse_nonsense_and_take_plain_negative_values() {
    let dir = tempfile::tempdir().unwrap();
    let calib = shared_data().join("kitti_raw/2011_09_26");
    let g = dir.path().join("g.npy");
    let ground = |offset: &str| {
        groco(&[
            "ground",
            "--calib",
            s(&calib),
            "--width",
            "64",
            "--height",
            "32",
            "--ground-offset",
            offset,
            "--out",
            s(&g),
        ])
    };
    for (args, flag, value) in [
        (vec!["demo", "--minutes", "nan"], "--minutes", "nan"),
        (vec!["demo", "--minutes=-1"], "--minutes", "-1"),
        (vec!["demo", "--minutes", "-1"], "--minutes", "-1"),
        (vec!["demo", "--minutes", "0"], "--minutes", "0"),
        (
            vec!["infer", "--weights", "w", "--input", "i", "--out", "o", "--min-attention", "nan"],
            "--min-attention",
            "nan",
        ),
        (
            vec!["infer", "--weights", "w", "--input", "i", "--out", "o", "--min-attention", "1.5"],
            "--min-attention",
            "1.5",
        ),
        (vec!["infer", "--weights", "w", "--input", "i", "--out", "o", "--batch", "0"], "--batch", "0"),
        (vec!["eval", "--weights", "w", "--data", "d", "--max-depth", "inf"], "--max-depth", "inf"),
        (vec!["eval-depth", "--pred", "p", "--gt", "g", "--min-depth", "-1"], "--min-depth", "-1"),
        (vec!["synth", "--out", "x", "--camera-height", "nan"], "--camera-height", "nan"),
        (vec!["synth", "--out", "x", "--pitch", "nan"], "--pitch", "nan"),
        (
            vec!["ground", "--calib", "c", "--width", "8", "--height", "8", "--out", "o", "--max-depth", "0"],
            "--max-depth",
            "0",
        ),
    ] {
        let e = fails(&args);
        assert!(e.contains(&format!("invalid value '{value}' for '{flag}")), "{args:?}: {e}");
    }
    let o = ground("nan");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("'nan'") && e.contains("--ground-offset"), "{e}");
    // A negative offset is legal (the plane above the LiDAR) and accepted in the plain form.
    let o = ground("-0.5");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

// ---------------------------------------------------------------------------------------------
// groco export

#[test]
fn export_refuses_non_finite_weights_for_every_format() {
    let (_, run) = trained();
    let dir = tempfile::tempdir().unwrap();
    let nan = dir.path().join("nan.safetensors");
    nan_weights(run, &nan);
    for format in ["onnx", "torchscript", "pytorch"] {
        let out = dir.path().join(format!("model.{format}"));
        let e = fails(&["export", "--weights", s(&nan), "--format", format, "--out", s(&out)]);
        assert!(e.contains("is not finite") && e.contains("nan.safetensors"), "{format}: {e}");
        assert!(!out.exists() && names(dir.path()) == ["nan.safetensors"], "{format}: {:?}", names(dir.path()));
    }
}
