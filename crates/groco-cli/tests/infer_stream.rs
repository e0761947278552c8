//! `groco infer --input -` (PPM / PNG frames on stdin) and `--input VIDEO` (through ffmpeg), issue
//! #18: the outputs of a stream equal those of the same frames in a folder, in order, in batches
//! that need not divide the frame count; frames are processed while the stream is still open; a
//! bad frame is an error naming its index; a missing ffmpeg is a clear error. The video test needs
//! the ffmpeg program and says so when it is skipped (CI has none: the stdin path is tested
//! without it).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use groco_core::geometry::Rgb8;
use groco_core::io::image::{read_image_rgb8, resize_rgb8_antialiased};
use groco_core::io::png::write_rgb8_png;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn text(o: &Output) -> String {
    format!("stdout:\n{}\nstderr:\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn groco(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groco")).args(args).output().expect("running groco")
}

fn ok(args: &[&str]) -> String {
    let o = groco(args);
    assert!(o.status.success(), "groco {args:?} failed:\n{}", text(&o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs groco with `stdin` written to its standard input (from a thread) and closed.
fn groco_stdin(args: &[&str], stdin: Vec<u8>) -> Output {
    groco_stdin_env(args, stdin, &[])
}

fn groco_stdin_env(args: &[&str], stdin: Vec<u8>, env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_groco"));
    c.args(args).stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped());
    for (k, v) in env {
        c.env(k, v);
    }
    let mut child = c.spawn().expect("running groco");
    let mut pipe = child.stdin.take().unwrap();
    // groco may stop reading (an error) before everything is written: a broken pipe is fine.
    let writer = std::thread::spawn(move || {
        let _ = pipe.write_all(&stdin);
    });
    let o = child.wait_with_output().unwrap();
    writer.join().unwrap();
    o
}

/// A world (2 drives x 6 frames, 192x64) and a model trained one step on it (configs/overfit.toml),
/// made once per test process.
struct Fixture {
    run: String,
    drive: PathBuf,
    camera: String,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        // Fixtures of earlier test processes (a static is never dropped) are removed once their
        // process is gone.
        for e in std::fs::read_dir(&tmp).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(pid) = name.strip_prefix("infer_stream_").and_then(|p| p.parse::<u32>().ok()) {
                if !Path::new("/proc").join(pid.to_string()).exists() {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let root = tmp.join(format!("infer_stream_{}", std::process::id()));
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
        let drive = world.join("2026_01_01/2026_01_01_drive_0001_sync");
        Fixture { run: s(&run).to_owned(), camera: s(&drive.join("camera.toml")).to_owned(), drive }
    })
}

/// Frame `i` of the test streams: the drive's images in turn, every third one resized to 96x32
/// (another size in the same stream), so that the frames differ.
fn frame(i: usize) -> Rgb8 {
    let img = read_image_rgb8(&fixture().drive.join(format!("image_02/data/{:010}.png", i % 6))).unwrap();
    if i % 3 == 2 {
        resize_rgb8_antialiased(&img, 96, 32)
    } else {
        img
    }
}

/// A binary PPM (P6) of `img`, with a comment; 16-bit samples (`v * 257`, the same 8-bit value)
/// when `wide`.
fn ppm(img: &Rgb8, wide: bool) -> Vec<u8> {
    let maxval = if wide { 65535 } else { 255 };
    let mut v = format!("P6\n# frame\n{} {}\n{maxval}\n", img.width, img.height).into_bytes();
    if wide {
        v.extend(img.data.iter().flat_map(|&b| (u16::from(b) * 257).to_be_bytes()));
    } else {
        v.extend_from_slice(&img.data);
    }
    v
}

fn png(img: &Rgb8, dir: &Path, name: &str) -> Vec<u8> {
    let p = dir.join(name);
    write_rgb8_png(&p, img.width, img.height, &img.data).unwrap();
    std::fs::read(&p).unwrap()
}

fn infer_args<'a>(input: &'a str, out: &'a Path, batch: &'a str) -> Vec<&'a str> {
    let f = fixture();
    vec!["infer", "--weights", &f.run, "--input", input, "--camera", &f.camera, "--out", s(out), "--batch", batch]
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

/// Every output of `stem` in `a` equals the one in `b` (the JSON but for the input's name and
/// the frame index).
fn same_outputs(a: &Path, b: &Path, stem: &str) {
    for ext in ["depth.npy", "depth.png", "viz.png", "attn.png", "ground.png", "ply"] {
        let (x, y) = (a.join(format!("{stem}.{ext}")), b.join(format!("{stem}.{ext}")));
        let (x, y) = (std::fs::read(&x).unwrap(), std::fs::read(&y).unwrap());
        assert!(x == y, "{stem}.{ext} differs between the stream and the folder");
    }
    let (mut x, mut y) = (json(&a.join(format!("{stem}.json"))), json(&b.join(format!("{stem}.json"))));
    for j in [&mut x, &mut y] {
        let o = j.as_object_mut().unwrap();
        o.remove("image");
        o.remove("frame");
    }
    assert_eq!(x, y, "{stem}.json differs between the stream and the folder");
}

#[test]
fn stdin_ppm_and_png_frames_give_the_outputs_of_a_folder_in_order() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = tmp.path().join("frames");
    std::fs::create_dir(&folder).unwrap();
    // 7 frames in batches of 3 (3 + 3 + 1): PPM (8- and 16-bit) and PNG mixed, two sizes, blank
    // bytes between some frames.
    let n = 7;
    let mut stream = Vec::new();
    for i in 0..n {
        let img = frame(i);
        let png_bytes = png(&img, &folder, &format!("frame_{i:06}.png"));
        match i % 3 {
            0 => stream.extend(ppm(&img, false)),
            1 => stream.extend(png_bytes),
            _ => stream.extend(ppm(&img, true)),
        }
        if i == 3 {
            stream.extend(b"\n\n");
        }
    }
    let out_stream = tmp.path().join("out_stream");
    let o = groco_stdin(&infer_args("-", &out_stream, "3"), stream);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    // One line per frame, in stream order, then the latency summary.
    let order: Vec<usize> = stdout
        .lines()
        .filter_map(|l| l.strip_prefix("stdin frame "))
        .map(|l| l.split(':').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(order, (0..n).collect::<Vec<_>>(), "{stdout}");
    let summary = stdout.lines().last().unwrap();
    assert!(
        summary.starts_with("7 frame(s) from stdin: latency mean ")
            && summary.contains(" p95 ")
            && summary.contains("frames/s (batch 3)"),
        "{stdout}"
    );
    let st = json(&out_stream.join("stream.json"));
    assert_eq!(st["frames"], 7);
    assert_eq!(st["batch"], 3);
    assert_eq!(st["interrupted"], false);
    let lat = st["frame_latency_ms"].as_array().unwrap();
    assert_eq!(lat.len(), 7);
    assert!(lat.iter().all(|v| v.as_f64().unwrap() > 0.0), "{st}");
    assert!(st["frames_per_s"].as_f64().unwrap() > 0.0, "{st}");
    let p95 = st["latency_ms"]["p95"].as_f64().unwrap();
    assert!(lat.iter().any(|v| v.as_f64().unwrap() == p95), "p95 {p95} is none of the frames' latencies");

    let out_folder = tmp.path().join("out_folder");
    ok(&infer_args(s(&folder), &out_folder, "3"));
    let mut expect: Vec<String> = (0..n)
        .flat_map(|i| {
            ["attn.png", "depth.npy", "depth.png", "ground.png", "json", "ply", "viz.png"]
                .map(|e| format!("frame_{i:06}.{e}"))
        })
        .collect();
    assert_eq!(names(&out_folder), expect);
    expect.push("stream.json".into());
    expect.sort();
    assert_eq!(names(&out_stream), expect);
    for i in 0..n {
        let stem = format!("frame_{i:06}");
        same_outputs(&out_stream, &out_folder, &stem);
        let j = json(&out_stream.join(format!("{stem}.json")));
        assert_eq!(
            (j["frame"].as_u64(), j["image"].as_str()),
            (Some(i as u64), Some(format!("stdin frame {i}").as_str()))
        );
        let size = if i % 3 == 2 { [96, 32] } else { [192, 64] };
        assert_eq!(j["size"], serde_json::json!(size));
    }
    // The frames differ, so the order check above is not vacuous.
    let d0 = std::fs::read(out_stream.join("frame_000000.depth.npy")).unwrap();
    let d1 = std::fs::read(out_stream.join("frame_000001.depth.npy")).unwrap();
    assert_ne!(d0, d1);

    // A second stream into the same --out is refused (its frames would mix with the first's).
    let o = groco_stdin(&infer_args("-", &out_stream, "3"), ppm(&frame(0), false));
    assert!(!o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("already holds the outputs of a stream") && err.contains("frame_000000"), "{err}");
}

#[test]
fn batch_sizes_that_do_not_divide_the_stream_lose_and_reorder_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let n = 5;
    let stream: Vec<u8> = (0..n).flat_map(|i| ppm(&frame(i), false)).collect();
    let mut depth_by_batch = Vec::new();
    for batch in ["1", "2", "4", "8"] {
        let out = tmp.path().join(format!("b{batch}"));
        let o = groco_stdin(&infer_args("-", &out, batch), stream.clone());
        assert!(o.status.success(), "--batch {batch}: {}", text(&o));
        let st = json(&out.join("stream.json"));
        assert_eq!(st["frames"], n, "--batch {batch}");
        let depths: Vec<groco_core::DepthMap> = (0..n)
            .map(|i| groco_core::io::npy::read_depth_npy(&out.join(format!("frame_{i:06}.depth.npy"))).unwrap())
            .collect();
        for (i, d) in depths.iter().enumerate() {
            let j = json(&out.join(format!("frame_{i:06}.json")));
            assert_eq!(j["frame"], i, "--batch {batch}");
            assert_eq!((d.width, d.height), if i % 3 == 2 { (96, 32) } else { (192, 64) }, "--batch {batch} frame {i}");
        }
        depth_by_batch.push((batch, depths));
    }
    // The same depth whatever the batching (float rounding of batched convolutions aside).
    let (_, one) = &depth_by_batch[0];
    for (batch, other) in &depth_by_batch[1..] {
        for (i, (a, b)) in one.iter().zip(other).enumerate() {
            let worst = a.data_m.iter().zip(&b.data_m).map(|(x, y)| ((x - y) / x).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "--batch {batch} frame {i}: relative difference {worst} from --batch 1");
        }
    }
}

#[test]
fn a_bad_frame_is_an_error_naming_its_index_after_the_good_ones_are_written() {
    let tmp = tempfile::tempdir().unwrap();
    let good: Vec<Vec<u8>> = (0..3).map(|i| ppm(&frame(i), false)).collect();
    let dir = tmp.path();
    let fails = |name: &str, stream: Vec<u8>, expect: &[&str]| -> PathBuf {
        let out = dir.join(name);
        let mut args = infer_args("-", &out, "2");
        args.extend(["--save", "npy"]);
        let o = groco_stdin(&args, stream);
        assert!(!o.status.success(), "{name}: should have failed:\n{}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        for e in expect {
            assert!(err.contains(e), "{name}: expected '{e}' in:\n{err}");
        }
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.join("stream.json").exists(), "{name}: a summary was written for a failed stream");
        out
    };
    let complete = |out: &Path, n: usize| {
        let mut expect: Vec<String> =
            (0..n).flat_map(|i| [format!("frame_{i:06}.depth.npy"), format!("frame_{i:06}.json")]).collect();
        expect.sort();
        assert_eq!(names(out), expect, "{}", out.display());
    };

    // A PPM cut inside its pixels: frames 0-2 are written (the last one in the batch the error
    // arrives in), frame 3 is named.
    let mut s1: Vec<u8> = good.concat();
    let last = ppm(&frame(3), false);
    s1.extend_from_slice(&last[..last.len() - 100]);
    let out = fails(
        "truncated_ppm",
        s1,
        &["stdin frame 3", "the stream ends inside the frame", "truncated", "stopped after 3 frame(s)"],
    );
    complete(&out, 3);

    // A PNG cut short.
    let png_bytes = png(&frame(1), dir, "f1.png");
    let mut s2 = good[0].clone();
    s2.extend_from_slice(&png_bytes[..png_bytes.len() / 2]);
    let out = fails("truncated_png", s2, &["stdin frame 1", "PNG chunk", "truncated"]);
    complete(&out, 1);

    // Garbage between frames.
    let mut s3 = good[0].clone();
    s3.extend(good[1].clone());
    s3.extend(b"GARBAGE!");
    s3.extend(good[2].clone());
    let out = fails("garbage", s3, &["stdin frame 2", "not a PPM (P6) or PNG frame", "47 41"]);
    complete(&out, 2);

    // A PNG whose compressed pixels are damaged (chunks intact, CRC wrong).
    let mut bad_png = png_bytes.clone();
    let idat = bad_png.windows(4).position(|w| w == b"IDAT").unwrap();
    for b in &mut bad_png[idat + 8..idat + 40] {
        *b ^= 0x5a;
    }
    let mut s4 = good[0].clone();
    s4.extend(bad_png);
    fails("corrupt_png", s4, &["stdin frame 1", "PNG"]);

    // A PPM header announcing a huge image is refused before allocating.
    fails("huge", b"P6\n100000 100000\n255\n".to_vec(), &["stdin frame 0", "over the limit"]);

    // An empty stream.
    fails("empty", Vec::new(), &["the stream ended before its first frame"]);
}

#[test]
fn frames_are_processed_while_the_stream_is_open_and_a_signal_ends_it_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("live");
    let mut child = Command::new(env!("CARGO_BIN_EXE_groco"))
        .args(infer_args("-", &out, "1"))
        .args(["--save", "npy"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let wait_for = |p: &Path| {
        let t0 = Instant::now();
        while !p.exists() {
            assert!(t0.elapsed() < Duration::from_secs(120), "{} not written with the stream open", p.display());
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    for i in 0..2 {
        stdin.write_all(&ppm(&frame(i), false)).unwrap();
        stdin.flush().unwrap();
        // Written before the stream ends: the stream is not read whole first.
        wait_for(&out.join(format!("frame_{i:06}.json")));
    }
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let o = child.wait_with_output().unwrap();
    drop(stdin);
    assert_eq!(o.status.code(), Some(130), "{}", text(&o));
    let st = json(&out.join("stream.json"));
    assert_eq!((st["frames"].as_u64(), st["interrupted"].as_bool()), (Some(2), Some(true)), "{st}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("2 frame(s) from stdin: latency mean") && stdout.contains("stopped by a signal"),
        "{stdout}"
    );
}

#[test]
fn a_video_without_ffmpeg_on_path_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let video = tmp.path().join("drive.mp4");
    std::fs::write(&video, b"not really a video").unwrap();
    let empty_path = tmp.path().join("bin");
    std::fs::create_dir(&empty_path).unwrap();
    let out = tmp.path().join("out");
    let o = groco_stdin_env(&infer_args(s(&video), &out, "2"), Vec::new(), &[("PATH", s(&empty_path))]);
    assert!(!o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    for e in ["--input", "drive.mp4", "needs the ffmpeg program, which is not on PATH", "apt-get install ffmpeg"] {
        assert!(err.contains(e), "expected '{e}' in:\n{err}");
    }
    assert!(!out.exists(), "--out created for a run that could not start");
    // A video file that does not exist is named, whether ffmpeg is there or not.
    let missing = tmp.path().join("none.mkv");
    let o = groco(&infer_args(s(&missing), &out, "2"));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("none.mkv: no such video file"), "{err}");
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
fn a_video_decoded_by_ffmpeg_gives_the_outputs_of_its_frames() {
    if !ffmpeg_available() {
        // Written to the terminal directly (not through the test harness's captured output), so
        // that the skip shows in a plain `cargo test`.
        let _ = writeln!(
            std::io::stderr().lock(),
            "SKIPPED a_video_decoded_by_ffmpeg_gives_the_outputs_of_its_frames: the ffmpeg program is not on PATH \
             (apt-get install ffmpeg); the stdin stream is tested without it"
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let folder = tmp.path().join("frames");
    std::fs::create_dir(&folder).unwrap();
    let n = 5;
    for i in 0..n {
        // One size for a video: the 192x64 frames only.
        let img = read_image_rgb8(&fixture().drive.join(format!("image_02/data/{i:010}.png"))).unwrap();
        png(&img, &folder, &format!("frame_{i:06}.png"));
    }
    // Lossless (FFV1, RGB) so that the decoded frames are the PNGs' pixels.
    let video = tmp.path().join("drive.mkv");
    let o = Command::new("ffmpeg")
        .args(["-nostdin", "-loglevel", "error", "-framerate", "10", "-i"])
        .arg(folder.join("frame_%06d.png"))
        .args(["-c:v", "ffv1", "-pix_fmt", "bgr0"])
        .arg(&video)
        .output()
        .unwrap();
    assert!(o.status.success(), "making the test video: {}", text(&o));
    let out_video = tmp.path().join("out_video");
    let stdout = ok(&infer_args(s(&video), &out_video, "2"));
    let video_name = video.display().to_string();
    let order: Vec<usize> = stdout
        .lines()
        .filter_map(|l| l.strip_prefix(&format!("{video_name} frame ")))
        .map(|l| l.split(':').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(order, (0..n).collect::<Vec<_>>(), "{stdout}");
    assert!(stdout.contains(&format!("5 frame(s) from {video_name}: latency mean")), "{stdout}");
    let out_folder = tmp.path().join("out_folder");
    ok(&infer_args(s(&folder), &out_folder, "2"));
    for i in 0..n {
        same_outputs(&out_video, &out_folder, &format!("frame_{i:06}"));
    }
    assert_eq!(json(&out_video.join("stream.json"))["frames"], n);

    // A file ffmpeg cannot decode: its error is passed on.
    let junk = tmp.path().join("junk.mp4");
    std::fs::write(&junk, vec![7u8; 4096]).unwrap();
    let o = groco(&infer_args(s(&junk), &tmp.path().join("out_junk"), "2"));
    assert!(!o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("junk.mp4") && err.contains("ffmpeg failed"), "{err}");
}
