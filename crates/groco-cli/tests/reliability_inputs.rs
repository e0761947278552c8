//! Reliability of groco's inputs (issue #19, item 4 and the "held up" classes): malformed files of
//! every format a user gives (image, `.bin`, `.npy`, safetensors, calibration, `camera.toml`,
//! split, config) give a clear error naming the file, never a panic; FIFOs and links to
//! `/dev/zero` are refused instead of hanging or reading without end; an `.npz` bomb and huge
//! `--width/--height` are refused under a memory limit instead of exhausting the machine.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use groco_core::io::npy::{encode_npy_f32, write_depth_npy};
use groco_core::testing::shared_data;
use groco_core::DepthMap;

/// What one run of groco gave.
struct Run {
    /// The exit code; `None` when killed by a signal (an abort, the OOM killer, the timeout).
    code: Option<i32>,
    stdout: String,
    stderr: String,
    timed_out: bool,
}

/// Runs groco with `args`, under `ulimit -v` (KiB) when given, killed after `timeout`.
fn run_groco(args: &[&str], vmem_kib: Option<u64>, timeout: Duration) -> Run {
    let mut c = match vmem_kib {
        Some(kib) => {
            let mut c = Command::new("sh");
            c.arg("-c").arg(format!("ulimit -v {kib}; exec \"$0\" \"$@\"")).arg(env!("CARGO_BIN_EXE_groco"));
            c
        }
        None => Command::new(env!("CARGO_BIN_EXE_groco")),
    };
    let mut child = c.args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("running groco");
    let pipe = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            s
        })
    };
    let out = pipe(Box::new(child.stdout.take().unwrap()));
    let err = pipe(Box::new(child.stderr.take().unwrap()));
    let start = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if start.elapsed() > timeout {
            timed_out = true;
            let _ = child.kill();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Run { code: status.code(), stdout: out.join().unwrap(), stderr: err.join().unwrap(), timed_out }
}

/// groco `args` must fail cleanly: exit status 1 within 60 s, no panic; returns stderr.
fn fails_cleanly_under(args: &[&str], vmem_kib: Option<u64>) -> String {
    let r = run_groco(args, vmem_kib, Duration::from_secs(60));
    assert!(!r.timed_out, "groco {args:?} hung (killed after 60 s)\nstderr: {}", r.stderr);
    assert_eq!(r.code, Some(1), "groco {args:?} did not fail cleanly\nstdout: {}\nstderr: {}", r.stdout, r.stderr);
    assert!(!r.stderr.contains("panicked"), "groco {args:?} panicked:\n{}", r.stderr);
    assert!(!r.stderr.contains("memory allocation"), "groco {args:?} ran out of memory:\n{}", r.stderr);
    r.stderr
}

fn fails_cleanly(args: &[&str]) -> String {
    fails_cleanly_under(args, None)
}

fn ok(args: &[&str]) -> String {
    let r = run_groco(args, None, Duration::from_secs(600));
    assert_eq!(r.code, Some(0), "groco {args:?} failed:\n{}", r.stderr);
    r.stdout
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn calib_dir() -> PathBuf {
    shared_data().join("kitti_raw/2011_09_26")
}

/// 4 GB of virtual memory: enough for libtorch's libraries, far less than a bomb would take.
const VMEM_KIB: u64 = 4_000_000;

fn mkfifo(p: &Path) {
    assert!(Command::new("mkfifo").arg(p).status().unwrap().success(), "mkfifo {}", p.display());
}

fn link_to_dev_zero(p: &Path) {
    std::os::unix::fs::symlink("/dev/zero", p).unwrap();
}

/// Asserts the message names `p` and says it is no regular file.
fn says_not_regular(e: &str, p: &Path) {
    assert!(e.contains(&p.display().to_string()) && e.contains("not a regular file"), "{e}");
}

/// A copy of the KITTI calibration directory with `calib_cam_to_cam.txt` edited by `edit`.
fn calib_copy(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let d = dir.join(name);
    std::fs::create_dir_all(&d).unwrap();
    let c2c = std::fs::read_to_string(calib_dir().join("calib_cam_to_cam.txt")).unwrap();
    std::fs::write(d.join("calib_cam_to_cam.txt"), edit(c2c)).unwrap();
    std::fs::copy(calib_dir().join("calib_velo_to_cam.txt"), d.join("calib_velo_to_cam.txt")).unwrap();
    d
}

fn ground_args<'a>(calib: &'a str, out: &'a str) -> Vec<&'a str> {
    vec!["ground", "--calib", calib, "--width", "64", "--height", "32", "--out", out]
}

#[test]
fn calibration_errors_name_file_key_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("g.npy");
    // A text value where numbers belong: a bad value, not a missing key.
    let p = calib_copy(dir.path(), "text", |t| {
        let line = t.lines().find(|l| l.starts_with("P_rect_02:")).unwrap().to_string();
        t.replace(&line, "P_rect_02: not a number")
    });
    let e = fails_cleanly(&ground_args(s(&p), s(&out)));
    assert!(e.contains("calib_cam_to_cam.txt:") && e.contains("P_rect_02") && e.contains("\"not a number\""), "{e}");
    assert!(!e.contains("missing"), "{e}");
    // A duplicated key: refused with both lines.
    let p = calib_copy(dir.path(), "dup", |t| {
        let line = t.lines().find(|l| l.starts_with("P_rect_02:")).unwrap().to_string();
        format!("{t}{line}\n")
    });
    let e = fails_cleanly(&ground_args(s(&p), s(&out)));
    assert!(e.contains("calib_cam_to_cam.txt:35: key P_rect_02 is given twice (first on line"), "{e}");
    // An image size beyond the limit.
    let p = calib_copy(dir.path(), "huge", |t| {
        t.replace("S_rect_02: 1.242000e+03 3.750000e+02", "S_rect_02: 1.000000e+05 1.000000e+05")
    });
    let e = fails_cleanly(&ground_args(s(&p), s(&out)));
    assert!(e.contains("S_rect_02") && e.contains("100000x100000") && e.contains("limit"), "{e}");
    // The calibration files as a FIFO and as a link to /dev/zero.
    let p = dir.path().join("fifo");
    std::fs::create_dir_all(&p).unwrap();
    mkfifo(&p.join("calib_cam_to_cam.txt"));
    std::fs::copy(calib_dir().join("calib_velo_to_cam.txt"), p.join("calib_velo_to_cam.txt")).unwrap();
    let e = fails_cleanly(&ground_args(s(&p), s(&out)));
    says_not_regular(&e, &p.join("calib_cam_to_cam.txt"));
    let z = dir.path().join("000114_calib.txt");
    link_to_dev_zero(&z);
    let e = fails_cleanly_under(&ground_args(s(&z), s(&out)), Some(VMEM_KIB));
    says_not_regular(&e, &z);
    assert!(!out.exists());
}

#[test]
fn camera_file_errors_are_clear_and_special_files_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("g.npy");
    let cam = dir.path().join("camera.toml");
    let ground = |cam: &Path| {
        fails_cleanly_under(
            &["ground", "--camera", s(cam), "--width", "64", "--height", "32", "--out", s(&out)],
            Some(VMEM_KIB),
        )
    };
    std::fs::write(&cam, "[intrinsics\nfx = 1").unwrap();
    let e = ground(&cam);
    assert!(e.contains("camera.toml"), "{e}");
    std::fs::write(
        &cam,
        "[intrinsics]\nfx = 700.0\nfy = 700.0\ncx = 10.0\ncy = 10.0\nwidth = 70000\nheight = 20\n\
         [mount]\nheight_m = 1.5\npitch_deg = 0.0\nroll_deg = 0.0\n",
    )
    .unwrap();
    let e = ground(&cam);
    assert!(e.contains("camera.toml") && e.contains("70000x20") && e.contains("limit"), "{e}");
    let fifo = dir.path().join("fifo.toml");
    mkfifo(&fifo);
    says_not_regular(&ground(&fifo), &fifo);
    let z = dir.path().join("zero.toml");
    link_to_dev_zero(&z);
    says_not_regular(&ground(&z), &z);
}

#[test]
fn velodyne_bin_errors_are_clear_and_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gt.npy");
    let gt = |bin: &Path| {
        fails_cleanly_under(&["gt", "--calib", s(&calib_dir()), "--velo", s(bin), "--out", s(&out)], Some(VMEM_KIB))
    };
    let short = dir.path().join("short.bin");
    std::fs::write(&short, [0u8; 17]).unwrap();
    let e = gt(&short);
    assert!(e.contains("short.bin") && e.contains("17 bytes"), "{e}");
    // 8 GiB on paper (a sparse file): refused on its size, not read.
    let big = dir.path().join("big.bin");
    std::fs::File::create(&big).unwrap().set_len(8 << 30).unwrap();
    let e = gt(&big);
    assert!(e.contains("big.bin") && e.contains("limit of a sweep"), "{e}");
    let fifo = dir.path().join("fifo.bin");
    mkfifo(&fifo);
    says_not_regular(&gt(&fifo), &fifo);
    let z = dir.path().join("zero.bin");
    link_to_dev_zero(&z);
    says_not_regular(&gt(&z), &z);
    assert!(!out.exists());
}

#[test]
fn npy_errors_are_clear_and_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let (pred, gt) = (dir.path().join("pred"), dir.path().join("gt"));
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::create_dir_all(&gt).unwrap();
    write_depth_npy(&gt.join("a.npy"), &DepthMap::from_vec(4, 2, vec![5.0; 8])).unwrap();
    let p = pred.join("a.npy");
    let eval = || fails_cleanly_under(&["eval-depth", "--pred", s(&pred), "--gt", s(&gt)], Some(VMEM_KIB));
    std::fs::write(&p, b"junk").unwrap();
    let e = eval();
    assert!(e.contains("a.npy") && e.contains("magic"), "{e}");
    // A 100000 x 100000 header on 64 bytes: refused on the header, not allocated.
    let header = "{'descr': '<f4', 'fortran_order': False, 'shape': (100000, 100000), }\n";
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(header.len() as u16).to_le_bytes());
    b.extend_from_slice(header.as_bytes());
    b.extend_from_slice(&[0u8; 64]);
    std::fs::write(&p, &b).unwrap();
    let e = eval();
    assert!(e.contains("a.npy") && e.contains("limit"), "{e}");
    let mut b = encode_npy_f32(&[2, 4], &[1.0; 8]);
    b.truncate(b.len() - 5);
    std::fs::write(&p, &b).unwrap();
    let e = eval();
    assert!(e.contains("a.npy") && e.contains("truncated"), "{e}");
    // A FIFO and a link to /dev/zero named a.npy: `eval-depth` lists regular files only, so they
    // are no predictions (the readers' own refusal is tested in groco-core's tests/limits.rs).
    std::fs::remove_file(&p).unwrap();
    mkfifo(&p);
    let e = eval();
    assert!(e.contains("pred") && e.contains("no .npy predictions"), "{e}");
    std::fs::remove_file(&p).unwrap();
    link_to_dev_zero(&p);
    let e = eval();
    assert!(e.contains("pred") && e.contains("no .npy predictions"), "{e}");
}

#[test]
fn split_errors_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let split = dir.path().join("test_files.txt");
    let out = dir.path().join("gts");
    let gt = |split: &Path| {
        fails_cleanly(&["gt", "--data", s(&shared_data().join("kitti_raw")), "--split", s(split), "--out", s(&out)])
    };
    std::fs::write(&split, "2011_09_26/2011_09_26_drive_0002_sync 69 l\nthis is not a split line\n").unwrap();
    let e = gt(&split);
    assert!(e.contains("test_files.txt:2"), "{e}");
    let fifo = dir.path().join("fifo.txt");
    mkfifo(&fifo);
    says_not_regular(&gt(&fifo), &fifo);
    assert!(!out.exists());
}

/// Rewrites every declared uncompressed size of a one-member zip to `size` (a zip that lies).
fn patch_declared_size(path: &Path, size: u32) {
    let mut b = std::fs::read(path).unwrap();
    let find = |b: &[u8], sig: &[u8; 4]| b.windows(4).position(|w| w == sig).unwrap();
    let local = find(&b, b"PK\x03\x04");
    b[local + 22..local + 26].copy_from_slice(&size.to_le_bytes());
    let central = find(&b, b"PK\x01\x02");
    b[central + 24..central + 28].copy_from_slice(&size.to_le_bytes());
    std::fs::write(path, b).unwrap();
}

/// Writes a deflated `.npz` whose `data.npy` is a header for `shape`, then `zeros` zero bytes.
fn write_npz_bomb(path: &Path, shape: &str, zeros: usize) {
    let header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}\n");
    let mut z = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    z.start_file("data.npy", zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Deflated))
        .unwrap();
    z.write_all(b"\x93NUMPY\x01\x00").unwrap();
    z.write_all(&(header.len() as u16).to_le_bytes()).unwrap();
    z.write_all(header.as_bytes()).unwrap();
    let block = vec![0u8; 1 << 20];
    for _ in 0..zeros >> 20 {
        z.write_all(&block).unwrap();
    }
    z.finish().unwrap();
}

/// A copy of the DDAD sample (JSON, sweeps; images linked) under `dir`.
fn ddad_copy(dir: &Path) -> PathBuf {
    let src = shared_data().join("ddad_dgp_sample");
    let dst = dir.join("ddad");
    let mut stack = vec![src.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let q = dst.join(p.strip_prefix(&src).unwrap());
            if p.is_dir() {
                std::fs::create_dir_all(&q).unwrap();
                stack.push(p);
            } else {
                std::fs::create_dir_all(q.parent().unwrap()).unwrap();
                std::fs::copy(&p, &q).unwrap();
            }
        }
    }
    dst
}

#[test]
fn npz_bombs_are_refused_under_a_memory_limit() {
    let dir = tempfile::tempdir().unwrap();
    let ddad = ddad_copy(dir.path());
    let sweeps: Vec<PathBuf> = {
        let mut v: Vec<PathBuf> =
            std::fs::read_dir(ddad.join("scene_01/point_cloud/LIDAR")).unwrap().map(|e| e.unwrap().path()).collect();
        v.sort();
        v
    };
    let export = |name: &str| {
        let out = dir.path().join(name);
        let args = ["ddad-export", "--data", s(&ddad), "--out", s(&out), "--train-cameras", "01", "--test-cameras", ""];
        (fails_cleanly_under(&args, Some(VMEM_KIB)), out)
    };
    // A member announcing 10^8 points (3.2 GB as float64) on a few bytes.
    write_npz_bomb(&sweeps[0], "(100000000, 4)", 0);
    let (e, _) = export("out1");
    assert!(
        e.contains(&sweeps[0].display().to_string()) && e.contains("100000000 points") && e.contains("limit"),
        "{e}"
    );
    // A member that inflates to 1 GiB of zeros from about 1 MB: refused on its declared size.
    write_npz_bomb(&sweeps[0], "(40000, 4)", 1 << 30);
    let size = std::fs::metadata(&sweeps[0]).unwrap().len();
    assert!(size < 4 << 20, "the bomb is {size} bytes");
    let (e, _) = export("out2");
    assert!(e.contains(&sweeps[0].display().to_string()) && e.contains("declared") && e.contains("limit"), "{e}");
    // The same, declaring a small size: only what the header announces is decompressed, and the
    // export goes on past it (the next sweep is refused as a FIFO, naming it).
    patch_declared_size(&sweeps[0], 1000);
    std::fs::remove_file(&sweeps[1]).unwrap();
    mkfifo(&sweeps[1]);
    let (e, _) = export("out3");
    says_not_regular(&e, &sweeps[1]);
    // A 300 MiB scene JSON (sparse): refused on its size.
    let scene = std::fs::read_dir(ddad.join("scene_01"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "json"))
        .unwrap();
    std::fs::File::options().write(true).open(&scene).unwrap().set_len(300 << 20).unwrap();
    let (e, _) = export("out4");
    assert!(e.contains(&scene.display().to_string()) && e.contains("limit for a DGP JSON file"), "{e}");
}

/// The sizes beyond the limit tried: too many pixels, one side too long, both at the side limit.
const HUGE: [(&str, &str); 3] = [("100000", "100000"), ("16385", "32"), ("16384", "16384")];

#[test]
fn ground_refuses_huge_width_and_height_with_the_limit() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("g.npy");
    for (w, h) in HUGE {
        let e = fails_cleanly_under(
            &["ground", "--calib", s(&calib_dir()), "--width", w, "--height", h, "--out", s(&out)],
            Some(VMEM_KIB),
        );
        assert!(e.contains(&format!("{w}x{h}")) && e.contains("limit"), "ground {w}x{h}: {e}");
    }
}

#[test]
fn synth_and_eval_refuse_huge_width_and_height_with_the_limit() {
    let dir = tempfile::tempdir().unwrap();
    for (w, h) in HUGE {
        let world = dir.path().join("world");
        let e = fails_cleanly_under(
            &["synth", "--out", s(&world), "--drives", "1", "--frames", "3", "--width", w, "--height", h],
            Some(VMEM_KIB),
        );
        assert!(e.contains(&format!("{w}x{h}")) && e.contains("limit"), "synth {w}x{h}: {e}");
        assert!(!world.exists());
    }
    let (world, run) = trained();
    let e = fails_cleanly_under(
        &["eval", "--weights", s(run), "--data", s(world), "--width", "65536", "--height", "65536"],
        Some(VMEM_KIB),
    );
    assert!(e.contains("65536x65536") && e.contains("limit"), "eval: {e}");
}

#[test]
fn eval_ddad_refuses_huge_width_and_height_with_the_limit() {
    let (_, run) = trained();
    let ddad = shared_data().join("ddad_dgp_sample");
    let e = fails_cleanly_under(
        &[
            "eval",
            "--dataset",
            "ddad",
            "--weights",
            s(run),
            "--data",
            s(&ddad),
            "--cameras",
            "01",
            "--width",
            "65536",
            "--height",
            "65536",
        ],
        Some(VMEM_KIB),
    );
    assert!(e.contains("65536x65536") && e.contains("limit"), "eval --dataset ddad: {e}");
}

/// A world and a run trained one step on it (configs/overfit.toml), made once per test process.
fn trained() -> &'static (PathBuf, PathBuf) {
    static RUN: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    RUN.get_or_init(|| {
        let root =
            PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("reliability_inputs_{}", std::process::id()));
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

#[test]
fn image_weights_and_config_errors_are_clear() {
    let (world, run) = trained();
    let dir = tempfile::tempdir().unwrap();
    let cam = world.join("2026_01_02/2026_01_02_drive_0002_sync/camera.toml");
    let out = dir.path().join("inf");
    let input = dir.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    let infer = |input: &Path| {
        fails_cleanly_under(
            &["infer", "--weights", s(run), "--input", s(input), "--camera", s(&cam), "--out", s(&out)],
            Some(VMEM_KIB),
        )
    };
    let img = input.join("x.png");
    // Not an image; a PNG cut short; a PNG whose header claims 100000 x 100000.
    std::fs::write(&img, b"junk").unwrap();
    let e = infer(&input);
    assert!(e.contains("x.png") && e.contains("not a PNG or JPEG"), "{e}");
    let png = std::fs::read(shared_data().join("groco_example/img.png")).unwrap();
    std::fs::write(&img, &png[..png.len() / 2]).unwrap();
    let e = infer(&input);
    assert!(e.contains("x.png") && e.contains("cannot decode PNG"), "{e}");
    let mut claim = png.clone();
    claim[16..20].copy_from_slice(&100_000u32.to_be_bytes());
    claim[20..24].copy_from_slice(&100_000u32.to_be_bytes());
    let crc = crc32(&claim[12..29]);
    claim[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(&img, &claim).unwrap();
    let e = infer(&input);
    assert!(e.contains("x.png") && e.contains("100000x100000") && e.contains("limit"), "{e}");
    // A FIFO named x.png and a link to /dev/zero named x.png in the input directory.
    std::fs::remove_file(&img).unwrap();
    mkfifo(&img);
    says_not_regular(&infer(&input), &img);
    std::fs::remove_file(&img).unwrap();
    link_to_dev_zero(&img);
    says_not_regular(&infer(&input), &img);
    std::fs::remove_file(&img).unwrap();
    std::fs::copy(shared_data().join("groco_example/img.png"), &img).unwrap();

    // Malformed weights: junk, a header length of 2^62, a real file cut short.
    let w = dir.path().join("w.safetensors");
    let infer_w = |w: &Path| {
        fails_cleanly_under(
            &["infer", "--weights", s(w), "--input", s(&input), "--camera", s(&cam), "--out", s(&out)],
            Some(VMEM_KIB),
        )
    };
    std::fs::write(&w, b"junk").unwrap();
    let e = infer_w(&w);
    assert!(e.contains("w.safetensors"), "{e}");
    let mut b = (1u64 << 62).to_le_bytes().to_vec();
    b.extend_from_slice(b"{}");
    std::fs::write(&w, &b).unwrap();
    let e = infer_w(&w);
    assert!(e.contains("w.safetensors"), "{e}");
    let real = std::fs::read(run.join("weights.safetensors")).unwrap();
    std::fs::write(&w, &real[..real.len() / 2]).unwrap();
    let e = infer_w(&w);
    assert!(e.contains("w.safetensors"), "{e}");
    assert!(!out.join("x.npy").exists());

    // A malformed config: an unknown key, named with the file.
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[optim]\nlearning_rate = 1e-4\n").unwrap();
    let e = fails_cleanly(&["train", "--config", s(&cfg), "--data", s(world), "--out", s(&dir.path().join("r"))]);
    assert!(e.contains("bad.toml") && e.contains("learning_rate"), "{e}");
    std::fs::write(&cfg, "[optim\n").unwrap();
    let e = fails_cleanly(&["train", "--config", s(&cfg), "--data", s(world), "--out", s(&dir.path().join("r"))]);
    assert!(e.contains("bad.toml"), "{e}");
}

/// The PNG CRC-32 (ISO 3309), to forge a consistent IHDR.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}
