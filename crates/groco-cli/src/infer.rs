//! `groco infer`: metric depth for your own images from your own camera (camera.toml) or a KITTI
//! calibration, with the ground-attention coverage check of paper §3.4.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use groco_core::geometry::camera_file::CameraFile;
use groco_core::geometry::ground::{ground_to_u8, GROCO_GROUND_OFFSET_BELOW_LIDAR_M, PATHWAY_WIDTH_M};
use groco_core::geometry::{Camera, ImageF32, PixelAlignment};
use groco_core::io::image::{read_image_rgb8, resize_rgb8_antialiased};
use groco_core::io::npy::write_depth_npy;
use groco_core::io::ply::write_ply;
use groco_core::io::png::{write_depth_png, write_grey8_png, write_rgb8_png};
use groco_core::kitti::calib::KittiCalib;
use groco_core::DepthMap;
use groco_nn::depth_net::{DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
use groco_train::checkpoint::load_model;
use tch::{Kind, Tensor};

use crate::device::DeviceArg;
use crate::infer_stream::InputKind;

/// One output file of an image (`--save`); the JSON summary is always written.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SaveKind {
    /// `<stem>.depth.npy`: float32 metres at the image size.
    Npy,
    /// `<stem>.depth.png`: KITTI's uint16 PNG (depth·256).
    Png,
    /// `<stem>.depth_mm.png`: uint16 millimetres (ROS `16UC1`, Open3D `depth_scale = 1000`): 0 = no
    /// depth, saturated at 65535 (65.535 m).
    MmPng,
    /// `<stem>.viz.png`: the depth in the magma colour map.
    Viz,
    /// `<stem>.attn.png`: the ground attention at the network size.
    Attn,
    /// `<stem>.ground.png`: the ground prior at the network size (GroCo's 8-bit encoding).
    Ground,
    /// `<stem>.ply`: the coloured point cloud.
    Ply,
}

/// The outputs `--save` asks for: a comma-separated list of [`SaveKind`] names (blanks around a
/// name and empty entries are ignored, so `--save ""` writes the JSON only).
#[derive(Clone, Debug)]
pub struct SaveSet(Vec<SaveKind>);

impl SaveSet {
    pub fn contains(&self, kind: SaveKind) -> bool {
        self.0.contains(&kind)
    }
}

/// `--save`'s value parser: each name must be a [`SaveKind`].
fn parse_save(s: &str) -> Result<SaveSet, String> {
    let known = || {
        let names: Vec<String> = SaveKind::value_variants()
            .iter()
            .filter_map(|k| k.to_possible_value())
            .map(|v| v.get_name().to_owned())
            .collect();
        names.join(",")
    };
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| SaveKind::from_str(t, false).map_err(|_| format!("unknown output '{t}' (known: {})", known())))
        .collect::<Result<Vec<_>, _>>()
        .map(SaveSet)
}

#[derive(Args)]
pub struct InferArgs {
    /// A run directory or a weights file.
    #[arg(long)]
    pub weights: PathBuf,
    /// An image (PNG/JPEG, RGB/RGBA/grey), a directory of them, `-` (PPM/PNG frames on stdin) or
    /// a video (mp4, mkv, ...; decoded by the ffmpeg program).
    #[arg(long)]
    pub input: PathBuf,
    /// Your camera: intrinsics and mount (height + pitch/roll, or ground plane).
    #[arg(long, conflicts_with = "calib")]
    pub camera: Option<PathBuf>,
    /// A KITTI calibration directory (GroCo mode: plane 1.65 m below the LiDAR).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Output directory (not --input itself nor inside it: the outputs would be read as inputs).
    #[arg(long)]
    pub out: PathBuf,
    /// Outputs to write: any of npy,png,mm-png,viz,attn,ground,ply (json is always written;
    /// mm-png, the millimetre PNG, only when named).
    #[arg(long, default_value = "npy,png,viz,attn,ground,ply", value_parser = parse_save)]
    pub save: SaveSet,
    /// Warn when the attention covers less of the image than this fraction in [0, 1] (default:
    /// τ/2 from the τ rule).
    #[arg(long, value_parser = crate::common::unit_interval_f64, allow_negative_numbers = true)]
    pub min_attention: Option<f64>,
    /// Images per network forward (at least 1).
    #[arg(long, default_value_t = 4, value_parser = crate::common::positive_usize)]
    pub batch: usize,
    #[command(flatten)]
    pub device: DeviceArg,
}

/// The name the outputs of an input image are written under (`<stem>.depth.npy`, ...).
fn output_stem(path: &Path) -> String {
    path.file_stem().and_then(|s| s.to_str()).unwrap_or("image").to_owned()
}

fn images_of(input: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if input.is_file() {
        return Ok(vec![input.to_owned()]);
    }
    if !input.is_dir() {
        bail!("--input {}: no such file or directory", input.display());
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(input)
        .with_context(|| format!("reading {}", input.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    v.sort();
    if v.is_empty() {
        bail!("--input {}: no PNG or JPEG images in it", input.display());
    }
    // Outputs are named after the file stem: two images with one stem would overwrite each other.
    let mut by_stem = std::collections::BTreeMap::new();
    for p in &v {
        let stem = output_stem(p);
        if let Some(first) = by_stem.insert(stem.clone(), p) {
            bail!(
                "--input {}: {} and {} would both write the outputs {stem}.*; rename one of them",
                input.display(),
                first.display(),
                p.display()
            );
        }
    }
    Ok(v)
}

/// The camera of the input images of one size, and their ground prior at the network size.
/// An image of another size than the camera's is taken as a pixel-area resize of its image
/// ([`Camera::with_image_size`]); the prior uses the intrinsics of the pixel-area resize that makes
/// the network input ([`PixelAlignment::Exact`]), so that the depth, resized back alike, puts ground
/// pixels exactly on the plane (GroCo's plain scaling, the training default, is 0.4 network pixels off).
struct InputCamera {
    /// The camera delivering images of this size.
    camera: Camera,
    ground_net: DepthMap,
    /// The size the camera describes, when the images are of another.
    scaled_from: Option<(usize, usize)>,
}

/// The described camera: `--camera` (its mount's plane) or `--calib` (GroCo mode, camera 2, the
/// plane 1.65 m below the LiDAR) at the size it describes; KITTI's object format, which gives
/// none, is taken at the image's.
fn described_camera(a: &InferArgs, width: usize, height: usize) -> anyhow::Result<Camera> {
    if let Some(p) = &a.camera {
        return Ok(CameraFile::read_pinhole(p)?.camera());
    }
    if let Some(dir) = &a.calib {
        let calib = KittiCalib::load(dir)?;
        let size = calib.image_size(2, Some((width, height)))?;
        return Ok(calib.camera(2, size, GROCO_GROUND_OFFSET_BELOW_LIDAR_M)?);
    }
    bail!("give the camera: --camera camera.toml (see README) or --calib KITTI_CALIB_DIR")
}

fn camera_for(
    a: &InferArgs,
    width: usize,
    height: usize,
    net: (usize, usize),
    max_m: f64,
) -> anyhow::Result<InputCamera> {
    let described = described_camera(a, width, height)?;
    let size = (described.intrinsics.width, described.intrinsics.height);
    let scaled_from = (size != (width, height)).then_some(size);
    let camera = described.with_image_size(width, height);
    let ground_net = camera.ground_prior_at(net.0, net.1, PixelAlignment::Exact, Some(max_m));
    Ok(InputCamera { camera, ground_net, scaled_from })
}

/// One decoded input image: `label` names it in messages and the JSON (`image`), `stem` names its
/// outputs; `frame` is its index in a stream.
struct Input {
    label: String,
    stem: String,
    frame: Option<usize>,
    img: groco_core::geometry::Rgb8,
}

/// The loaded model and what every batch needs.
struct Infer<'a> {
    a: &'a InferArgs,
    model: groco_train::model::Model,
    device: tch::Device,
    net: (usize, usize),
    max_m: f64,
    /// One camera (intrinsics at that size, ground prior) per image size, not per image.
    cameras: std::collections::HashMap<(usize, usize), InputCamera>,
}

impl Infer<'_> {
    /// Runs one batch through the network and writes each image's outputs, in order; returns
    /// their one-line summaries.
    fn batch(&mut self, inputs: &[Input]) -> anyhow::Result<Vec<String>> {
        let net = self.net;
        let (mut rgbs, mut grounds) = (Vec::new(), Vec::new());
        for input in inputs {
            let img = &input.img;
            let key = (img.width, img.height);
            if let std::collections::hash_map::Entry::Vacant(e) = self.cameras.entry(key) {
                e.insert(camera_for(self.a, img.width, img.height, net, self.max_m)?);
            }
            let small = resize_rgb8_antialiased(img, net.0, net.1);
            rgbs.push(Tensor::from_slice(&ImageF32::from_rgb8(&small).data).view([3, net.1 as i64, net.0 as i64]));
            grounds.push(Tensor::from_slice(&self.cameras[&key].ground_net.data_m).view([
                1,
                net.1 as i64,
                net.0 as i64,
            ]));
        }
        let rgb = Tensor::stack(&rgbs, 0).to_device(self.device);
        let ground = Tensor::stack(&grounds, 0).to_device(self.device);
        let (pred, att) = self.model.predict(&rgb, &ground, DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M)?;
        let pred = pred.to_device(tch::Device::Cpu);
        let att = att.map(|t| t.to_device(tch::Device::Cpu));
        let mut lines = Vec::with_capacity(inputs.len());
        for (b, input) in inputs.iter().enumerate() {
            let cam = &self.cameras[&(input.img.width, input.img.height)];
            let att_b = att.as_ref().map(|t| t.get(b as i64));
            lines.push(write_outputs(self.a, net, self.max_m, input, cam, &pred.get(b as i64), att_b.as_ref())?);
        }
        Ok(lines)
    }
}

pub fn run(a: InferArgs) -> anyhow::Result<()> {
    let device = a.device.resolve()?;
    let kind = crate::infer_stream::input_kind(&a.input);
    match kind {
        InputKind::Images => crate::common::refuse_out_inside_input("--out", &a.out, "--input", &a.input)?,
        InputKind::Stdin => {
            crate::infer_stream::check_stdin_input()?;
            crate::infer_stream::refuse_earlier_stream(&a.out)?;
        }
        InputKind::Video => {
            crate::infer_stream::check_video_input(&a.input)?;
            crate::infer_stream::refuse_earlier_stream(&a.out)?;
        }
    }
    let (mut model, cfg) =
        load_model(&a.weights, device).with_context(|| format!("loading {}", a.weights.display()))?;
    model.prepare_for_inference();
    let net = (cfg.data.dataset.width, cfg.data.dataset.height);
    let max_m = cfg.data.dataset.max_ground_depth_m;
    let mut inf = Infer { a: &a, model, device, net, max_m, cameras: Default::default() };
    if kind != InputKind::Images {
        return run_stream(&mut inf, kind);
    }
    let images = images_of(&a.input)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let pb = if images.len() > 1 {
        indicatif::ProgressBar::new(images.len() as u64).with_style(
            indicatif::ProgressStyle::with_template("infer [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta}")
                .expect("valid template")
                .progress_chars("=> "),
        )
    } else {
        indicatif::ProgressBar::hidden()
    };
    for chunk in images.chunks(a.batch) {
        let mut inputs = Vec::with_capacity(chunk.len());
        for path in chunk {
            let img = read_image_rgb8(path)?;
            inputs.push(Input { label: path.display().to_string(), stem: output_stem(path), frame: None, img });
        }
        for line in inf.batch(&inputs)? {
            if pb.is_hidden() {
                println!("{line}");
            } else {
                pb.println(line);
            }
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    Ok(())
}

/// `--input -` or a video: frames read on a thread into a bounded queue, run in batches of
/// `--batch` in stream order, written as `frame_NNNNNN.*`; latency and throughput at the end
/// (printed and in `stream.json`). A stop signal ends the run after the current batch.
fn run_stream(inf: &mut Infer, kind: InputKind) -> anyhow::Result<()> {
    use crate::infer_stream::{latency_stats, spawn_reader, stop_flag, stop_signal, Ffmpeg};
    use std::sync::atomic::Ordering;
    use std::sync::mpsc::RecvTimeoutError;
    let a = inf.a;
    let stop = stop_flag();
    let (source, mut ffmpeg, rx) = match kind {
        InputKind::Stdin => ("stdin".to_string(), None, spawn_reader(std::io::stdin(), "stdin", a.batch)),
        _ => {
            let (ff, stdout) = Ffmpeg::spawn(&a.input)?;
            let what = a.input.display().to_string();
            (what.clone(), Some(ff), spawn_reader(stdout, &what, a.batch))
        }
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let started = std::time::Instant::now();
    let mut latencies_ms: Vec<f64> = Vec::new();
    let mut compute_ms: Vec<f64> = Vec::new();
    let mut first_arrival = None;
    let mut failure = None;
    let mut ended = false;
    while !ended && !stop.load(Ordering::SeqCst) {
        // A batch: up to --batch frames, fewer at the end of the stream, on an error or a stop.
        let mut frames = Vec::with_capacity(a.batch);
        while frames.len() < a.batch {
            match rx.recv_timeout(std::time::Duration::from_millis(100)) {
                Ok(Ok(f)) => frames.push(f),
                Ok(Err(e)) => {
                    failure = Some(e);
                    ended = true;
                    break;
                }
                Err(RecvTimeoutError::Timeout) if stop.load(Ordering::SeqCst) => break,
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    ended = true;
                    break;
                }
            }
        }
        if frames.is_empty() {
            continue;
        }
        first_arrival.get_or_insert(frames[0].arrived);
        let arrived: Vec<std::time::Instant> = frames.iter().map(|f| f.arrived).collect();
        let inputs: Vec<Input> = frames
            .into_iter()
            .map(|f| Input {
                label: format!("{source} frame {}", f.index),
                stem: format!("frame_{:06}", f.index),
                frame: Some(f.index),
                img: f.img,
            })
            .collect();
        let t0 = std::time::Instant::now();
        let lines = match inf.batch(&inputs) {
            Ok(l) => l,
            Err(e) => {
                failure = Some(e);
                break;
            }
        };
        let done = std::time::Instant::now();
        compute_ms.push(done.duration_since(t0).as_secs_f64() * 1e3);
        latencies_ms.extend(arrived.iter().map(|t| done.duration_since(*t).as_secs_f64() * 1e3));
        for line in lines {
            println!("{line}");
        }
    }
    let interrupted = stop_signal();
    if let Some(ff) = ffmpeg.take() {
        if failure.is_some() || interrupted.is_some() || !ended {
            let said = ff.stop();
            if let Some(e) = failure.take() {
                failure = Some(if said.is_empty() { e } else { e.context(format!("ffmpeg said: {said}")) });
            }
        } else if let Err(e) = ff.finish() {
            failure = Some(e);
        }
    }
    if let Some(e) = failure {
        let n = latencies_ms.len();
        let done = if n == 0 {
            "no frame written".to_owned()
        } else {
            format!("stopped after {n} frame(s); their outputs in {} are complete", a.out.display())
        };
        return Err(e.context(format!("--input {}: {done}", a.input.display())));
    }
    let frames = latencies_ms.len();
    if frames == 0 && interrupted.is_none() {
        bail!(
            "--input {}: the stream ended before its first frame (nothing on {source}; expected PPM (P6) or PNG \
             images one after another)",
            a.input.display()
        );
    }
    let wall = started.elapsed().as_secs_f64();
    let span = first_arrival.map(|t| t.elapsed().as_secs_f64()).unwrap_or(0.0);
    let fps = if span > 0.0 { frames as f64 / span } else { 0.0 };
    let stats = latency_stats(&latencies_ms);
    let json = serde_json::json!({
        "input": source,
        "frames": frames,
        "batch": a.batch,
        "interrupted": interrupted.is_some(),
        "latency_ms": stats.map(|(mean, p50, p95)| serde_json::json!({"mean": mean, "p50": p50, "p95": p95})),
        "batch_compute_ms_mean": if compute_ms.is_empty() { None } else { Some(compute_ms.iter().sum::<f64>() / compute_ms.len() as f64) },
        "frames_per_s": fps,
        "wall_s": wall,
        "latency_definition": "from a frame read whole from the stream to its outputs written (includes waiting for its batch to fill)",
        "frame_latency_ms": latencies_ms,
    });
    let jp = a.out.join("stream.json");
    groco_core::io::write_atomic(&jp, serde_json::to_string_pretty(&json)?.as_bytes())
        .with_context(|| format!("writing {}", jp.display()))?;
    match stats {
        Some((mean, p50, p95)) => println!(
            "{frames} frame(s) from {source}: latency mean {mean:.1} ms, p50 {p50:.1} ms, p95 {p95:.1} ms; \
             {fps:.2} frames/s (batch {}); summary {}",
            a.batch,
            jp.display()
        ),
        None => println!("no frame in {source}; summary {}", jp.display()),
    }
    if let Some(sig) = interrupted {
        println!("stopped by a signal after {frames} frame(s); their outputs are complete");
        let _ = std::io::Write::flush(&mut std::io::stdout());
        std::process::exit(128 + sig);
    }
    Ok(())
}

/// Writes the outputs of one image from its network-size prediction `[1, H, W]` and attention;
/// returns the one-line summary.
fn write_outputs(
    a: &InferArgs,
    net: (usize, usize),
    max_m: f64,
    input: &Input,
    cam: &InputCamera,
    pred: &Tensor,
    att: Option<&Tensor>,
) -> anyhow::Result<String> {
    let (label, img) = (&input.label, &input.img);
    let mut pred_net = groco_nn::tensor_to_depth_map(pred)?;
    // A non-finite prediction is an error; a few such pixels (≤ 0.1 %) are written as 0 (no
    // depth) with a counted warning.
    let bad_depth = crate::common::zero_non_finite(label, &mut pred_net.data_m)?;
    let mut att_data: Option<Vec<f32>> = match att {
        Some(t) => Some(Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1))?),
        None => None,
    };
    let bad_att = match &mut att_data {
        Some(d) => crate::common::zero_non_finite(&format!("{label} (ground attention)"), d)?,
        None => 0,
    };
    let depth = pred_net.resized_bilinear(img.width, img.height);
    let stem = &input.stem;
    let out = |ext: &str| a.out.join(format!("{stem}.{ext}"));
    let mut warnings = Vec::new();
    if let Some((w, h)) = cam.scaled_from {
        let (sx, sy) = (img.width as f64 / w as f64, img.height as f64 / h as f64);
        warnings.push(if (sx / sy - 1.0).abs() > 0.01 {
            format!(
                "the camera describes a {w}x{h} image, this one is {}x{}: its aspect ratio differs (x{sx:.3} \
                 horizontally, x{sy:.3} vertically), so it is not a resized copy of the camera's image (a crop \
                 needs a camera.toml of its own); intrinsics stretched anyway, the depth scale cannot be trusted",
                img.width, img.height
            )
        } else {
            format!("the camera describes a {w}x{h} image, this one is {}x{}: intrinsics scaled", img.width, img.height)
        });
    }
    let valid_ground = cam.ground_net.count_valid() as f64 / (net.0 * net.1) as f64;
    let tau = cam.camera.tau(PATHWAY_WIDTH_M, net.0, net.1);
    let min_att = a.min_attention.unwrap_or(tau / 2.0);
    let coverage = att_data.as_ref().map(|d| d.iter().map(|&v| v as f64).sum::<f64>() / d.len().max(1) as f64);
    if bad_depth + bad_att > 0 {
        warnings.push(format!(
            "the prediction is not finite at {bad_depth} depth and {bad_att} attention pixels (at most {}% allowed): \
             written as 0 (no depth)",
            100.0 * crate::common::MAX_NON_FINITE_FRACTION
        ));
    }
    if valid_ground == 0.0 {
        warnings.push(
            "the ground prior is empty (camera looking up, or a wrong mount): the scale of this frame cannot be trusted"
                .into(),
        );
    } else if let Some(c) = coverage {
        if c < min_att {
            warnings.push(format!(
                "ground attention covers {:.1}% of the image, below {:.1}%: the network does not see the ground it expects; the scale of this frame cannot be trusted",
                100.0 * c,
                100.0 * min_att
            ));
        }
    }
    for w in &warnings {
        eprintln!("warning: {label}: {w}");
    }
    let k = &cam.camera.intrinsics;
    let mut json = serde_json::json!({
        "image": label,
        "size": [img.width, img.height],
        "network_size": [net.0, net.1],
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
        "camera_height_m": cam.camera.height_m(),
        "ground_prior_fraction": valid_ground,
        "attention_coverage": coverage,
        "attention_warning_threshold": min_att,
        "depth_m": {"min": depth.data_m.iter().copied().fold(f32::INFINITY, f32::min), "max": depth.data_m.iter().copied().fold(0.0f32, f32::max)},
        "non_finite_pixels": {"depth": bad_depth, "attention": bad_att},
        "warnings": warnings,
    });
    if let Some(i) = input.frame {
        json["frame"] = serde_json::json!(i);
    }
    // Each file is written atomically; when one fails, the image's files written before it are
    // removed, so that an image has all its outputs or none.
    let mut written: Vec<PathBuf> = Vec::new();
    let result = (|| -> anyhow::Result<()> {
        let mut next = |ext: &str| {
            let p = out(ext);
            written.push(p.clone());
            p
        };
        if a.save.contains(SaveKind::Npy) {
            write_depth_npy(&next("depth.npy"), &depth)?;
        }
        if a.save.contains(SaveKind::Png) {
            write_depth_png(&next("depth.png"), &depth)?;
        }
        if a.save.contains(SaveKind::MmPng) {
            write_depth_mm_png(&next("depth_mm.png"), &depth)?;
        }
        if a.save.contains(SaveKind::Viz) {
            let rgb = groco_core::io::colormap::depth_to_magma_rgb(&depth, 95.0);
            write_rgb8_png(&next("viz.png"), depth.width, depth.height, &rgb)?;
        }
        if a.save.contains(SaveKind::Attn) {
            if let Some(d) = &att_data {
                let data: Vec<u8> = d.iter().map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
                write_grey8_png(&next("attn.png"), net.0, net.1, &data)?;
            }
        }
        if a.save.contains(SaveKind::Ground) {
            write_grey8_png(&next("ground.png"), net.0, net.1, &ground_to_u8(&cam.ground_net, max_m))?;
        }
        if a.save.contains(SaveKind::Ply) {
            let (pts, cols) =
                groco_core::geometry::pointcloud::depth_to_points(&depth, &cam.camera.intrinsics, Some(img))?;
            write_ply(&next("ply"), &pts, &cols)?;
        }
        let jp = next("json");
        groco_core::io::write_atomic(&jp, serde_json::to_string_pretty(&json)?.as_bytes())
            .with_context(|| format!("writing {}", jp.display()))?;
        Ok(())
    })();
    if let Err(e) = result {
        for p in &written {
            let _ = std::fs::remove_file(p);
        }
        return Err(e.context(format!("writing the outputs of {label} (none of its outputs kept)")));
    }
    Ok(format!(
        "{label}: {}x{} -> {} (attention {:.1}%{})",
        img.width,
        img.height,
        a.out.join(stem).display(),
        100.0 * coverage.unwrap_or(f64::NAN),
        if warnings.is_empty() { String::new() } else { format!(", {} warning(s)", warnings.len()) }
    ))
}

/// The millimetre encoding of one depth: `round(d·1000)`, 0 for no depth (≤ 0, non-finite), at
/// most 65535 (65.535 m: farther depths saturate there rather than read as no depth).
pub fn depth_to_mm_u16(depth_m: f32) -> u16 {
    if depth_m.is_finite() && depth_m > 0.0 {
        (depth_m as f64 * 1000.0).round().min(65535.0) as u16
    } else {
        0
    }
}

/// Writes `<stem>.depth_mm.png`: 16-bit grey, millimetres ([`depth_to_mm_u16`]), atomically.
/// Through the KITTI writer (`round(v·256)`) with `v = mm/256`: exact, since `mm < 2^16` and a
/// division by 256 only shifts the float's exponent.
fn write_depth_mm_png(path: &Path, depth: &DepthMap) -> anyhow::Result<()> {
    let scaled: Vec<f32> = depth.data_m.iter().map(|&d| depth_to_mm_u16(d) as f32 / 256.0).collect();
    write_depth_png(path, &DepthMap::from_vec(depth.width, depth.height, scaled))?;
    Ok(())
}

#[cfg(test)]
mod mm_png_tests {
    use super::*;

    #[test]
    fn millimetre_png_values_are_exact_zero_invalid_and_saturated() {
        assert_eq!(depth_to_mm_u16(1.2345), 1235);
        assert_eq!(depth_to_mm_u16(0.0004), 0);
        assert_eq!((depth_to_mm_u16(-1.0), depth_to_mm_u16(f32::NAN), depth_to_mm_u16(f32::INFINITY)), (0, 0, 0));
        assert_eq!((depth_to_mm_u16(65.535), depth_to_mm_u16(80.0)), (65535, 65535));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.depth_mm.png");
        let values = [0.0, 0.001, 1.2345, 12.3456, 65.5344, 65.5355, 99.0, f32::NAN];
        write_depth_mm_png(&p, &DepthMap::from_vec(4, 2, values.to_vec())).unwrap();
        let raw: Vec<u32> =
            groco_core::io::png::read_depth_png(&p).unwrap().data_m.iter().map(|&v| (v * 256.0) as u32).collect();
        assert_eq!(raw, [0, 1, 1235, 12346, 65534, 65535, 65535, 0]);
    }
}
