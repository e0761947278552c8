//! `groco import` (issue #17) end to end on a recording groco makes itself: a `groco synth` drive
//! whose frames are distorted with known plumb_bob coefficients (`render_distorted`) and written
//! as a frame folder with a ROS camera_info YAML of the distorted camera, imported with the
//! mount flags. The imported camera's ground prior must match the synthetic world's dense ground
//! truth on its ground pixels; the tree must be one groco reads and trains on; repeated frames
//! are dropped; EXIF orientation is applied; bad inputs are clear errors that write nothing. The
//! video tests need the ffmpeg program and say so when they are skipped (CI has none).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

use groco_core::dataset::{DatasetOptions, KittiDataset};
use groco_core::geometry::distortion::{render_distorted, Distortion, LensCamera};
use groco_core::geometry::{CameraFile, Rgb8};
use groco_core::io::image::read_image_rgb8;
use groco_core::io::png::{read_depth_png, read_grey8_png, write_rgb8_png};
use groco_core::kitti::calib::KittiCalib;
use groco_core::kitti::parse_split;
use groco_core::{DepthMap, Intrinsics};
use groco_synth::world::SurfaceClass;
use matrix::{k_inv_ray, Ray};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn text(o: &Output) -> String {
    format!("stdout:\n{}\nstderr:\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn groco_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_groco"));
    c.args(args).stdin(Stdio::null());
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("running groco")
}

fn ok(args: &[&str]) -> String {
    let o = groco_env(args, &[]);
    assert!(o.status.success(), "groco {args:?} failed:\n{}", text(&o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs a failing import and checks that its error names every one of `expected` and that
/// `out` was not created.
fn refused(args: &[&str], env: &[(&str, &str)], out: &Path, expected: &[&str]) -> String {
    let o = groco_env(args, env);
    assert!(!o.status.success(), "groco {args:?} should have failed:\n{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    for e in expected {
        assert!(err.contains(e), "expected '{e}' in the error of {args:?}:\n{err}");
    }
    assert!(!out.exists(), "{} was written by a refused import", out.display());
    err
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

mod matrix {
    use groco_core::Intrinsics;

    pub type Ray = [f64; 3];

    /// `K⁻¹·[u, v, 1]`.
    pub fn k_inv_ray(k: &Intrinsics, u: f64, v: f64) -> Ray {
        [(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0]
    }
}

/// The synthetic recording's camera: 320x96 KITTI intrinsics, 1.5 m, pitch −2°, roll 1°.
const SYNTH_MOUNT: [&str; 6] = ["--height-m", "1.5", "--pitch-deg", "-2", "--roll-deg", "1"];
/// The lens: plumb_bob k1 k2 p1 p2 k3, on the synthetic camera's K with focal lengths × 1.25
/// (a narrower view, so that every distorted pixel sees the synthetic image).
const PLUMB_BOB: [f64; 5] = [-0.25, 0.07, 0.001, -0.0008, 0.0];
const LENS_FOCAL_SCALE: f64 = 1.25;
const FRAMES: usize = 12;

/// One `groco synth` drive, its distorted frames and the lens, made once per test process.
struct Fixture {
    /// The synth world's drive directory (GT depth, classes, camera.toml).
    drive: PathBuf,
    synth_k: Intrinsics,
    lens: LensCamera,
    /// The distorted frames, in order.
    distorted: Vec<Rgb8>,
    /// The ROS camera_info YAML of the lens.
    yaml: PathBuf,
    root: PathBuf,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        for e in std::fs::read_dir(&tmp).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(pid) = name.strip_prefix("import_").and_then(|p| p.parse::<u32>().ok()) {
                if !Path::new("/proc").join(pid.to_string()).exists() {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let root = tmp.join(format!("import_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let world = root.join("world");
        ok(&[
            "synth",
            "--out",
            s(&world),
            "--drives",
            "1",
            "--frames",
            &FRAMES.to_string(),
            "--width",
            "320",
            "--height",
            "96",
            "--style",
            "classic",
            "--camera-height",
            "1.5",
            "--pitch",
            "-2",
            "--roll",
            "1",
            "--seed",
            "3",
        ]);
        let drive = world.join("2026_01_01/2026_01_01_drive_0001_sync");
        let synth = CameraFile::read(&drive.join("camera.toml")).unwrap();
        let k = synth.intrinsics;
        let lens_k = Intrinsics { fx: k.fx * LENS_FOCAL_SCALE, fy: k.fy * LENS_FOCAL_SCALE, ..k };
        let [k1, k2, p1, p2, k3] = PLUMB_BOB;
        let lens = LensCamera { intrinsics: lens_k, distortion: Distortion::RadialTangential { k1, k2, p1, p2, k3 } };
        let distorted: Vec<Rgb8> = (0..FRAMES)
            .map(|f| {
                let img = read_image_rgb8(&drive.join(format!("image_02/data/{f:010}.png"))).unwrap();
                render_distorted(&img, &k, &lens).unwrap()
            })
            .collect();
        let yaml = root.join("camera_info.yaml");
        std::fs::write(&yaml, ros_yaml(&lens_k, "plumb_bob", &PLUMB_BOB)).unwrap();
        Fixture { drive, synth_k: k, lens, distorted, yaml, root }
    })
}

/// A ROS camera_info YAML (what `camera_calibration` writes).
fn ros_yaml(k: &Intrinsics, model: &str, d: &[f64]) -> String {
    let list = |v: &[f64]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ");
    format!(
        "image_width: {}\nimage_height: {}\ncamera_name: synth\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\n\
         distortion_model: {model}\ndistortion_coefficients:\n  rows: 1\n  cols: {}\n  data: [{}]\n\
         rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n\
         projection_matrix:\n  rows: 3\n  cols: 4\n  data: [{}]\n",
        k.width,
        k.height,
        list(&[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]),
        d.len(),
        list(d),
        list(&[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
    )
}

/// A fresh directory under the fixture's root.
fn fresh(name: &str) -> PathBuf {
    let dir = fixture().root.join(format!("{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Writes `frames` as PNGs `frame{N}.png` (unpadded numbers: natural order matters) into `dir`.
fn write_folder(dir: &Path, frames: &[&Rgb8]) {
    std::fs::create_dir_all(dir).unwrap();
    for (i, img) in frames.iter().enumerate() {
        write_rgb8_png(&dir.join(format!("frame{i}.png")), img.width, img.height, &img.data).unwrap();
    }
}

/// The one drive of an import tree.
fn imported_drive(out: &Path) -> (String, PathBuf) {
    let v = json(&out.join("import.json"));
    let drive = v["drives"][0]["drive"].as_str().unwrap().to_string();
    let dir = out.join(&drive);
    (drive, dir)
}

/// Bilinear sample of a depth map where all four taps are ground (class) with a value.
fn ground_depth_at(gt: &DepthMap, class: &[u8], x: f64, y: f64) -> Option<f64> {
    let (x0, y0) = (x.floor(), y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= gt.width as f64 || y0 + 1.0 >= gt.height as f64 {
        return None;
    }
    let (ax, ay) = (x - x0, y - y0);
    let (x0, y0) = (x0 as usize, y0 as usize);
    let mut acc = 0.0;
    for (dy, wy) in [(0, 1.0 - ay), (1, ay)] {
        for (dx, wx) in [(0, 1.0 - ax), (1, ax)] {
            let i = (y0 + dy) * gt.width + x0 + dx;
            let d = gt.data_m[i] as f64;
            if !(SurfaceClass::from_u8(class[i]).is_some_and(|c| c.is_ground()) && d > 0.0) {
                return None;
            }
            acc += wx * wy * d;
        }
    }
    Some(acc)
}

/// The synthetic pixel that sees the ray `r` (same camera frame: undistortion does not rotate).
fn synth_pixel(k: &Intrinsics, r: Ray) -> (f64, f64) {
    (k.fx * r[0] / r[2] + k.cx, k.fy * r[1] / r[2] + k.cy)
}

/// Mean absolute difference between the written frame and the synthetic frame sampled where
/// `written_k` says each written pixel looks.
fn photometric_error(written: &Rgb8, written_k: &Intrinsics, synth: &Rgb8, synth_k: &Intrinsics) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in 0..written.height {
        for u in 0..written.width {
            let (x, y) = synth_pixel(synth_k, k_inv_ray(written_k, u as f64, v as f64));
            let (xr, yr) = (x.round(), y.round());
            if xr < 0.0 || yr < 0.0 || xr >= synth.width as f64 || yr >= synth.height as f64 {
                continue;
            }
            let (i, j) = ((v * written.width + u) * 3, (yr as usize * synth.width + xr as usize) * 3);
            for c in 0..3 {
                sum += (written.data[i + c] as f64 - synth.data[j + c] as f64).abs();
            }
            n += 3;
        }
    }
    sum / n.max(1) as f64
}

/// Every listed frame of a split file has both neighbours on disk.
fn check_split_neighbours(out: &Path, file: &str) -> usize {
    let path = out.join("splits").join(file);
    let lines = parse_split(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
    for l in &lines {
        for f in [l.frame - 1, l.frame, l.frame + 1] {
            let p = out.join(&l.drive).join(format!("image_02/data/{f:010}.png"));
            assert!(p.is_file(), "{file}: {l}: {} is missing", p.display());
        }
    }
    lines.len()
}

#[test]
fn a_distorted_synth_drive_imports_with_the_true_ground_prior_and_a_tree_groco_reads() {
    let fx = fixture();
    // Each frame twice (a still camera between them): the copies are static frames.
    let frames: Vec<&Rgb8> = fx.distorted.iter().flat_map(|f| [f, f]).collect();
    let folder = fresh("distorted");
    write_folder(&folder, &frames);
    let out = fresh("imported");
    let mut args = vec![
        "import",
        s(&folder),
        "--camera",
        s(&fx.yaml),
        "--out",
        s(&out),
        "--crop",
        "4,8,2,2",
        "--date",
        "2030_06_01",
    ];
    args.extend(SYNTH_MOUNT);
    let printed = ok(&args);
    for e in ["imported 1 drive(s)", "24 frames read", "12 static dropped", "12 kept", "mount_check.png", "groco train"]
    {
        assert!(printed.contains(e), "expected '{e}' in:\n{printed}");
    }
    let summary = json(&out.join("import.json"));
    let d = &summary["drives"][0];
    assert_eq!(
        (d["frames_read"].as_u64(), d["static_dropped"].as_u64(), d["frames_kept"].as_u64()),
        (Some(24), Some(12), Some(12))
    );
    assert_eq!(summary["camera"]["distortion"]["model"], "plumb_bob");
    assert_eq!(d["drive"], "2030_06_01/2030_06_01_drive_0001_sync");
    let (_, drive) = imported_drive(&out);

    // One source of truth: camera.toml's intrinsics are P_rect_02, the undistorted and cropped camera.
    let cam = CameraFile::read(&drive.join("camera.toml")).unwrap();
    let calib = KittiCalib::load(&out.join("2030_06_01")).unwrap();
    let k_calib = calib.intrinsics(2, calib.image_size(2, None).unwrap()).unwrap();
    let k = cam.intrinsics;
    for (a, b) in [(k.fx, k_calib.fx), (k.fy, k_calib.fy), (k.cx, k_calib.cx), (k.cy, k_calib.cy)] {
        assert!((a - b).abs() <= 1e-9 * a.abs(), "camera.toml {a} vs P_rect_02 {b}");
    }
    assert_eq!((k.width, k.height), (320 - 4, 96 - 12));
    let undistorted: Intrinsics = serde_json::from_value(summary["camera"]["undistorted"].clone()).unwrap();
    assert_eq!((k.cx, k.cy), (undistorted.cx - 2.0, undistorted.cy - 4.0));

    // The imported ground prior equals the synthetic world's GT depth on its ground pixels:
    // each written pixel's ray K⁻¹[u, v, 1] is looked up in the synthetic camera (bilinear GT,
    // all four taps ground). Tolerance: 1 % (bilinear interpolation of a 1/row depth profile
    // within 40 m, at most ~0.5 %) + 0.5/256 m (the PNG's quantisation).
    let form = cam.camera().ground_form(&k, &nalgebra::Matrix3::identity());
    let gt = read_depth_png(&fx.drive.join("proj_depth/groundtruth/image_02/0000000000.png")).unwrap();
    let (_, _, class) = read_grey8_png(&fx.drive.join("class/image_02/0000000000.png")).unwrap();
    let (mut n, mut worst) = (0usize, 0f64);
    for v in 0..k.height {
        for u in 0..k.width {
            let g = form.at(u as f64, v as f64);
            if !(g > 0.0 && g <= 40.0) {
                continue;
            }
            let (x, y) = synth_pixel(&fx.synth_k, k_inv_ray(&k, u as f64, v as f64));
            let Some(truth) = ground_depth_at(&gt, &class, x, y) else { continue };
            let err = (g - truth).abs();
            worst = worst.max(err / truth);
            assert!(err <= 0.01 * truth + 0.5 / 256.0, "pixel ({u}, {v}): prior {g:.3} m, GT {truth:.3} m");
            n += 1;
        }
    }
    assert!(n > 3000, "only {n} ground pixels compared");
    eprintln!("ground prior vs GT: {n} pixels, worst relative error {:.3} %", 100.0 * worst);

    // The frames are the synthetic frames seen through the written camera (and not through the lens's K).
    let synth0 = read_image_rgb8(&fx.drive.join("image_02/data/0000000000.png")).unwrap();
    let written0 = read_image_rgb8(&drive.join("image_02/data/0000000000.png")).unwrap();
    let right = photometric_error(&written0, &k, &synth0, &fx.synth_k);
    let wrong =
        photometric_error(&written0, &fx.lens.intrinsics.cropped(2, 4, k.width, k.height), &synth0, &fx.synth_k);
    assert!(right < 8.0 && right < 0.5 * wrong, "mean abs difference {right:.2} (through the lens K: {wrong:.2})");

    // Splits: every listed frame has both neighbours; the first and last frames are not targets.
    assert_eq!(check_split_neighbours(&out, "train_files.txt"), 10);
    assert_eq!(check_split_neighbours(&out, "val_files.txt"), 0);
    let check = read_image_rgb8(&out.join("mount_check.png")).unwrap();
    assert_eq!((check.width, check.height), (k.width, k.height));
    assert_ne!(check.data, written0.data, "mount_check.png has the lines drawn");

    // groco's reader opens the tree (camera.toml and calibration agree).
    let path = out.join("splits/train_files.txt");
    let lines = parse_split(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
    let opts = DatasetOptions { width: 320, height: 96, ..DatasetOptions::default() };
    let ds = KittiDataset::open(&out, lines, opts).unwrap();
    assert_eq!(ds.len(), 10);
    let sample = ds.get(0, 0).unwrap();
    assert!((sample.camera_height_m - 1.5).abs() < 1e-9);

    // --force replaces an earlier import; --keep-static keeps the copies; --stride 2 skips them.
    let mut again = args.clone();
    again.extend(["--force", "--keep-static"]);
    let printed = ok(&again);
    assert!(printed.contains("0 static dropped, 24 kept"), "{printed}");
    let mut strided = args.clone();
    strided.extend(["--force", "--stride", "2", "--max-frames", "8"]);
    let printed = ok(&strided);
    assert!(printed.contains("15 frames read, 7 skipped by --stride, 0 static dropped, 8 kept"), "{printed}");
}

#[test]
fn training_runs_on_an_imported_tree() {
    let fx = fixture();
    let folder = fresh("train_frames");
    write_folder(&folder, &fx.distorted.iter().collect::<Vec<_>>());
    let out = fresh("train_tree");
    let mut args = vec!["import", s(&folder), "--camera", s(&fx.yaml), "--out", s(&out), "--crop-bottom", "6"];
    args.extend(SYNTH_MOUNT);
    ok(&args);
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/overfit.toml");
    let run = fresh("train_run");
    let printed = ok(&[
        "train",
        "--config",
        s(&config),
        "--data",
        s(&out),
        "--out",
        s(&run),
        "--max-steps",
        "1",
        "--no-progress",
    ]);
    assert!(printed.contains("done after 1 steps"), "{printed}");
    // The README's path: fine-tune from a checkpoint (--init), then metric depth on the imported
    // frames with the imported camera.toml.
    let tuned = fresh("train_init");
    let printed = ok(&[
        "train",
        "--config",
        s(&config),
        "--data",
        s(&out),
        "--init",
        s(&run),
        "--out",
        s(&tuned),
        "--max-steps",
        "1",
        "--no-progress",
    ]);
    assert!(printed.contains("done after 1 steps"), "{printed}");
    let drive = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_dir() && e.file_name() != "splits")
        .flat_map(|d| std::fs::read_dir(d.path()).unwrap().flatten())
        .map(|e| e.path())
        .find(|p| p.is_dir())
        .expect("a drive directory");
    let depth = fresh("train_infer");
    let printed = ok(&[
        "infer",
        "--weights",
        s(&tuned),
        "--input",
        s(&drive.join("image_02/data")),
        "--camera",
        s(&drive.join("camera.toml")),
        "--out",
        s(&depth),
        "--save",
        "npy",
    ]);
    let written = std::fs::read_dir(&depth)
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "npy"))
        .count();
    assert!(written > 0, "no depth written: {printed}");
}

/// A 4-entry big-endian EXIF (TIFF) block with only an orientation tag.
fn exif_orientation(value: u16) -> Vec<u8> {
    let mut v = b"MM\0\x2a\0\0\0\x08".to_vec();
    v.extend([0, 1]); // one entry
    v.extend([0x01, 0x12, 0, 3, 0, 0, 0, 1]); // tag 0x0112, SHORT, count 1
    v.extend(value.to_be_bytes());
    v.extend([0, 0, 0, 0, 0, 0]); // padding, next IFD = 0
    v
}

/// The image rotated 90° counter-clockwise (what a camera held sideways stores, EXIF 6 then
/// rotates it back clockwise for display).
fn rotate_ccw(img: &Rgb8) -> Rgb8 {
    let (w, h) = (img.width, img.height);
    let mut data = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            // Output is h wide, w tall: out(x' = y, y' = w − 1 − x) = in(x, y).
            let (ox, oy) = (y, w - 1 - x);
            let (i, j) = ((oy * h + ox) * 3, (y * w + x) * 3);
            data[i..i + 3].copy_from_slice(&img.data[j..j + 3]);
        }
    }
    Rgb8 { width: h, height: w, data }
}

#[test]
fn exif_orientation_of_jpeg_frames_is_applied() {
    use image::ImageEncoder;
    let fx = fixture();
    let folder = fresh("exif");
    std::fs::create_dir_all(&folder).unwrap();
    let synth: Vec<Rgb8> =
        (0..6).map(|f| read_image_rgb8(&fx.drive.join(format!("image_02/data/{f:010}.png"))).unwrap()).collect();
    for (i, img) in synth.iter().enumerate() {
        let stored = rotate_ccw(img);
        let mut bytes = Vec::new();
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95);
        enc.set_exif_metadata(exif_orientation(6)).unwrap();
        enc.write_image(&stored.data, stored.width as u32, stored.height as u32, image::ExtendedColorType::Rgb8)
            .unwrap();
        std::fs::write(folder.join(format!("IMG_{i}.jpg")), bytes).unwrap();
    }
    // The synthetic camera itself (camera.toml: no distortion, its own mount).
    let out = fresh("exif_out");
    let printed = ok(&["import", s(&folder), "--camera", s(&fx.drive.join("camera.toml")), "--out", s(&out)]);
    assert!(printed.contains("6 kept"), "{printed}");
    let (_, drive) = imported_drive(&out);
    for (i, img) in synth.iter().enumerate() {
        let got = read_image_rgb8(&drive.join(format!("image_02/data/{i:010}.png"))).unwrap();
        assert_eq!((got.width, got.height), (320, 96));
        let mad = got.data.iter().zip(&img.data).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
            / img.data.len() as f64;
        assert!(mad < 4.0, "frame {i}: mean abs difference {mad:.2} from the upright frame");
    }
}

#[test]
fn bad_inputs_are_clear_errors_that_write_nothing() {
    let fx = fixture();
    let dir = fresh("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("out");
    let good = dir.join("good");
    write_folder(&good, &fx.distorted.iter().take(4).collect::<Vec<_>>());
    let yaml = s(&fx.yaml);
    let import = |input: &Path, camera: &str, extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> =
            ["import", s(input), "--camera", camera, "--out", s(&out)].iter().map(|x| x.to_string()).collect();
        v.extend(extra.iter().map(|x| x.to_string()));
        v
    };
    let run = |args: Vec<String>, env: &[(&str, &str)], expected: &[&str]| {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        refused(&a, env, &out, expected)
    };

    // A video without ffmpeg on PATH.
    let video = dir.join("drive.mp4");
    std::fs::write(&video, b"not really a video").unwrap();
    let empty_path = dir.join("bin");
    std::fs::create_dir_all(&empty_path).unwrap();
    run(
        import(&video, yaml, &SYNTH_MOUNT),
        &[("PATH", s(&empty_path))],
        &["drive.mp4", "needs the ffmpeg program, which is not on PATH", "apt-get install ffmpeg", "import the folder"],
    );
    // A calibration missing a key, an unknown distortion model.
    let k = fx.lens.intrinsics;
    let no_matrix = dir.join("no_matrix.yaml");
    let yaml_text = ros_yaml(&k, "plumb_bob", &PLUMB_BOB);
    let start = yaml_text.find("camera_matrix:").unwrap();
    let end = yaml_text.find("distortion_model").unwrap();
    std::fs::write(&no_matrix, format!("{}{}", &yaml_text[..start], &yaml_text[end..])).unwrap();
    run(import(&good, s(&no_matrix), &SYNTH_MOUNT), &[], &["no_matrix.yaml", "camera_matrix"]);
    let unknown = dir.join("unknown_model.yaml");
    std::fs::write(&unknown, ros_yaml(&k, "kannala_brandt9", &PLUMB_BOB)).unwrap();
    run(
        import(&good, s(&unknown), &SYNTH_MOUNT),
        &[],
        &["unknown_model.yaml", "distortion_model", "unknown model", "kannala_brandt9"],
    );
    let c2c = dir.join("calib_cam_to_cam.txt");
    std::fs::write(&c2c, "S_rect_02: 320 96\nR_rect_00: 1 0 0 0 1 0 0 0 1\n").unwrap();
    run(import(&good, s(&c2c), &SYNTH_MOUNT), &[], &["calib_cam_to_cam.txt", "missing calibration key P_rect_02"]);
    // No mount, or one that puts the horizon outside the image or shows almost no ground.
    run(import(&good, yaml, &[]), &[], &["has no mount", "--height-m", "--mount-pose"]);
    run(import(&good, yaml, &["--height-m", "1.5", "--pitch-deg", "40"]), &[], &["horizon below the image", "row"]);
    run(import(&good, yaml, &["--height-m", "1.5", "--pitch-deg", "-60"]), &[], &["horizon above the image", "row"]);
    // 60 m up, level: the ground below the horizon is all beyond 100 m.
    let e = run(import(&good, yaml, &["--height-m", "60"]), &[], &["almost no ground", "0.0 %"]);
    assert!(e.contains("horizon at row"), "{e}");
    run(import(&good, yaml, &["--fps", "10", "--height-m", "1.5"]), &[], &["--fps applies to videos only", "--stride"]);
    // Frames of mixed sizes, an empty folder, frames of another size than the calibration.
    let mixed = dir.join("mixed");
    write_folder(&mixed, &fx.distorted.iter().take(3).collect::<Vec<_>>());
    let small = Rgb8 { width: 160, height: 48, data: vec![9; 160 * 48 * 3] };
    write_rgb8_png(&mixed.join("frame10.png"), 160, 48, &small.data).unwrap();
    run(import(&mixed, yaml, &SYNTH_MOUNT), &[], &["frame10.png is 160x48", "frame0.png is 320x96"]);
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    run(import(&empty, yaml, &SYNTH_MOUNT), &[], &["empty", "holds no PNG or JPEG frames"]);
    let other = dir.join("other_size");
    write_folder(&other, &[&small, &small, &small]);
    run(import(&other, yaml, &SYNTH_MOUNT), &[], &["other_size", "160x48", "320x96"]);
    // --out inside an input.
    let inside = good.join("out");
    let mut args = import(&good, yaml, &SYNTH_MOUNT);
    let at = args.iter().position(|a| a == "--out").unwrap();
    args[at + 1] = s(&inside).to_string();
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    refused(&a, &[], &inside, &["is inside input", "good"]);
    // --force does not replace a directory that is not an earlier import.
    std::fs::create_dir_all(out.join("2011_09_26")).unwrap();
    let a = import(&good, yaml, &["--force", "--height-m", "1.5"]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = groco_env(&a, &[]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("no import.json"), "{}", text(&o));
    assert!(out.join("2011_09_26").is_dir());
}

fn ffmpeg_available() -> bool {
    Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn a_video_is_decoded_by_ffmpeg_at_the_asked_frame_rate() {
    if !ffmpeg_available() {
        let _ = writeln!(
            std::io::stderr().lock(),
            "SKIPPED a_video_is_decoded_by_ffmpeg_at_the_asked_frame_rate: the ffmpeg program is not on PATH \
             (apt-get install ffmpeg); frame folders are tested without it"
        );
        return;
    }
    let fx = fixture();
    let dir = fresh("video");
    let frames = dir.join("frames");
    write_folder(&frames, &fx.distorted.iter().collect::<Vec<_>>());
    // An mp4 (MPEG-4 part 2, ffmpeg's own encoder) at 10 frames/s.
    let video = dir.join("drive.mp4");
    let o = Command::new("ffmpeg")
        .args(["-nostdin", "-loglevel", "error", "-framerate", "10", "-i"])
        .arg(frames.join("frame%d.png"))
        .args(["-c:v", "mpeg4", "-q:v", "2", "-pix_fmt", "yuv420p"])
        .arg(&video)
        .output()
        .unwrap();
    assert!(o.status.success(), "making the test video: {}", text(&o));
    let out = dir.join("out");
    let mut args = vec!["import", s(&video), "--camera", s(&fx.yaml), "--out", s(&out), "--fps", "5"];
    args.extend(SYNTH_MOUNT);
    let printed = ok(&args);
    let d = &json(&out.join("import.json"))["drives"][0];
    let read = d["frames_read"].as_u64().unwrap();
    assert!((5..=7).contains(&read), "--fps 5 of a 10 frames/s video of {FRAMES} frames: {read} read\n{printed}");
    assert_eq!(d["kind"], "video");
    assert_eq!(d["frames_kept"].as_u64(), Some(read), "{printed}");
    // Without --fps every frame comes through; a file ffmpeg cannot decode is its error.
    let out_all = dir.join("out_all");
    let mut args = vec!["import", s(&video), "--camera", s(&fx.yaml), "--out", s(&out_all)];
    args.extend(SYNTH_MOUNT);
    ok(&args);
    assert_eq!(json(&out_all.join("import.json"))["drives"][0]["frames_read"].as_u64(), Some(FRAMES as u64));
    // A car standing still: each frame three times, through a lossy codec: the repeats are
    // static frames despite the compression noise.
    let still = dir.join("still");
    write_folder(&still, &fx.distorted.iter().flat_map(|f| [f, f, f]).collect::<Vec<_>>());
    let still_video = dir.join("still.mp4");
    let o = Command::new("ffmpeg")
        .args(["-nostdin", "-loglevel", "error", "-framerate", "30", "-i"])
        .arg(still.join("frame%d.png"))
        .args(["-c:v", "mpeg4", "-q:v", "4", "-pix_fmt", "yuv420p"])
        .arg(&still_video)
        .output()
        .unwrap();
    assert!(o.status.success(), "making the test video: {}", text(&o));
    let out_still = dir.join("out_still");
    let mut args = vec!["import", s(&still_video), "--camera", s(&fx.yaml), "--out", s(&out_still)];
    args.extend(SYNTH_MOUNT);
    let printed = ok(&args);
    let d = &json(&out_still.join("import.json"))["drives"][0];
    assert_eq!(d["frames_read"].as_u64(), Some(3 * FRAMES as u64), "{printed}");
    assert_eq!(
        (d["static_dropped"].as_u64(), d["frames_kept"].as_u64()),
        (Some(2 * FRAMES as u64), Some(FRAMES as u64)),
        "{printed}"
    );
    let junk = dir.join("junk.mp4");
    std::fs::write(&junk, vec![7u8; 4096]).unwrap();
    let out_junk = dir.join("out_junk");
    let mut args = vec!["import", s(&junk), "--camera", s(&fx.yaml), "--out", s(&out_junk)];
    args.extend(SYNTH_MOUNT);
    refused(&args, &[], &out_junk, &["junk.mp4", "ffmpeg failed"]);
}

/// OpenCV FileStorage YAML of a plumb_bob lens.
fn opencv_yaml(k: &Intrinsics, d: &[f64]) -> String {
    let list = |v: &[f64]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ");
    format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   \
         dt: d\n   data: [ {} ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: {}\n   dt: d\n   \
         data: [ {} ]\n",
        k.width,
        k.height,
        list(&[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]),
        d.len(),
        list(d)
    )
}

/// Quaternion `[x, y, z, w]` of a rotation by `deg` about a unit `axis`, and the Hamilton product.
fn quat(axis: [f64; 3], deg: f64) -> [f64; 4] {
    let (s, c) = (0.5 * deg.to_radians()).sin_cos();
    [axis[0] * s, axis[1] * s, axis[2] * s, c]
}

fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let ([ax, ay, az, aw], [bx, by, bz, bw]) = (a, b);
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

#[test]
fn every_camera_format_and_mount_form_gives_the_same_camera() {
    let fx = fixture();
    let dir = fresh("formats");
    let folder = dir.join("frames");
    write_folder(&folder, &fx.distorted.iter().take(4).collect::<Vec<_>>());
    let k = fx.lens.intrinsics;
    let cv = dir.join("opencv.yaml");
    std::fs::write(&cv, opencv_yaml(&k, &PLUMB_BOB)).unwrap();
    let toml = dir.join("camera.toml");
    std::fs::write(
        &toml,
        format!(
            "[intrinsics]\nfx = {:?}\nfy = {:?}\ncx = {:?}\ncy = {:?}\nwidth = {}\nheight = {}\n\n[mount]\n\
             height_m = 1.5\npitch_deg = -2.0\nroll_deg = 1.0\n\n[distortion]\nmodel = \"plumb_bob\"\n\
             coefficients = [{}]\n",
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            k.width,
            k.height,
            PLUMB_BOB.map(|c| format!("{c:?}")).join(", ")
        ),
    )
    .unwrap();
    // REP-103 body frame: pitch down 2° is +2° about y (left), roll 1° is +1° about x (forward).
    let q = qmul(quat([1.0, 0.0, 0.0], 1.0), quat([0.0, 1.0, 0.0], 2.0));
    let pose = format!("0.8 -0.1 1.5 {} {} {} {}", q[0], q[1], q[2], q[3]);
    let mut runs: Vec<(&str, Vec<String>)> = vec![];
    let with_mount = |camera: &Path| {
        let mut v: Vec<String> = vec![s(camera).into()];
        v.extend(SYNTH_MOUNT.iter().map(|x| x.to_string()));
        v
    };
    runs.push(("ros", with_mount(&fx.yaml)));
    runs.push(("opencv", with_mount(&cv)));
    runs.push(("toml", vec![s(&toml).into()]));
    runs.push(("pose", vec![s(&fx.yaml).into(), "--mount-pose".into(), pose, "--pose-frame".into(), "body".into()]));
    let mut cameras = vec![];
    for (name, extra) in &runs {
        let out = dir.join(format!("out_{name}"));
        let mut args: Vec<String> = vec!["import".into(), s(&folder).into(), "--out".into(), s(&out).into()];
        args.push("--camera".into());
        args.extend(extra.iter().cloned());
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        ok(&a);
        let (_, drive) = imported_drive(&out);
        cameras.push((name, CameraFile::read(&drive.join("camera.toml")).unwrap()));
    }
    let (_, first) = &cameras[0];
    for (name, c) in &cameras[1..] {
        let (a, b) = (c.intrinsics, first.intrinsics);
        for (x, y) in [(a.fx, b.fx), (a.fy, b.fy), (a.cx, b.cx), (a.cy, b.cy)] {
            assert!((x - y).abs() < 1e-9, "{name}: {a:?} vs ros {b:?}");
        }
        let (p, q) = (c.ground_plane(), first.ground_plane());
        assert!(
            (p.normal_cam - q.normal_cam).norm() < 1e-9 && (p.height_m - q.height_m).abs() < 1e-12,
            "{name}: {p:?} vs {q:?}"
        );
    }
    // A camera.toml's mount is overridden flag by flag.
    let out = dir.join("out_override");
    ok(&["import", s(&folder), "--camera", s(&toml), "--pitch-deg", "-4", "--out", s(&out)]);
    let m = &json(&out.join("import.json"))["mount"];
    assert!(
        (m["pitch_deg"].as_f64().unwrap() + 4.0).abs() < 1e-9 && (m["roll_deg"].as_f64().unwrap() - 1.0).abs() < 1e-9
    );
    assert!((m["height_m"].as_f64().unwrap() - 1.5).abs() < 1e-12, "{m}");
}
