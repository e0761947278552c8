//! `groco import`: a recording (videos or frame folders) and its calibration become a KITTI-raw
//! layout training set (issue #17): undistorted, cropped, thinned and static-filtered frames, one
//! calibration, camera.toml and split lists, `import.json` and `mount_check.png`.

mod camera_input;
mod crop;
mod drive;
mod frames;
mod layout;
mod mount_check;
mod mount_flags;
mod natural_order;
mod static_filter;
mod summary;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use groco_core::geometry::distortion::Undistorter;
use groco_core::geometry::Camera;
use groco_core::io::png::encode_rgb8_png;
use indicatif::{ProgressBar, ProgressStyle};

use crate::common::{positive_f64, positive_usize, refuse_out_inside_input, resolve_path, StagedDir};
use camera_input::read_camera;
use crop::{parse_crop, Crop};
use drive::{import_drive, FrameProcessing, Selection};
use layout::{calibration_texts, drive_name, is_import_entry, parse_date, split_lines, today, write_file};
use mount_flags::MountFlags;
use static_filter::DEFAULT_STATIC_THRESHOLD;
use summary::{CameraSummary, DistortionSummary, DriveSummary, FrameOptions, ImportSummary, MountSummary};

/// The smallest side of the written frames, pixels.
const MIN_FRAME_SIDE: usize = 32;

/// A fraction in [0, 1).
fn val_fraction(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|_| format!("expected a number in [0, 1), got '{s}'"))?;
    if !(0.0..1.0).contains(&v) {
        return Err(format!("expected a number in [0, 1), got '{s}'"));
    }
    Ok(v)
}

/// A whole number of pixels (0 allowed).
fn pixels(s: &str) -> Result<usize, String> {
    s.trim().parse().map_err(|_| format!("expected a whole number of pixels, got '{s}'"))
}

#[derive(Args, Debug)]
pub struct ImportArgs {
    /// Videos (decoded by the ffmpeg program) or folders of PNG/JPEG frames; each becomes one drive.
    #[arg(required = true, value_name = "VIDEO|FOLDER")]
    pub inputs: Vec<PathBuf>,
    /// The camera: camera.toml (with its optional [distortion]), a ROS camera_info or OpenCV YAML,
    /// or a KITTI calib_cam_to_cam.txt (or its directory).
    #[arg(long, value_name = "FILE")]
    pub camera: PathBuf,
    #[command(flatten)]
    pub mount: MountFlags,
    /// Output directory (KITTI raw layout). Must be absent or empty unless --force.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an --out that holds an earlier groco import tree (and nothing else).
    #[arg(long)]
    pub force: bool,
    /// Videos: decode at this frame rate (ffmpeg's fps filter; monodepth2 trains at about 10 Hz).
    #[arg(long, value_parser = positive_f64)]
    pub fps: Option<f64>,
    /// Keep every N-th input frame (after --fps), from the first.
    #[arg(long, value_parser = positive_usize, default_value_t = 1)]
    pub stride: usize,
    /// Drop frames whose motion score against the last kept frame (median over textured blocks
    /// of the per-block median absolute grey difference, 0..255) is below this.
    #[arg(long, value_parser = positive_f64, default_value_t = DEFAULT_STATIC_THRESHOLD)]
    pub static_threshold: f64,
    /// Keep frames where the camera does not move (no static-frame filter).
    #[arg(long)]
    pub keep_static: bool,
    /// Cut this many rows off the bottom of the undistorted frames (a visible bonnet).
    #[arg(long, value_parser = pixels, value_name = "PX", conflicts_with = "crop")]
    pub crop_bottom: Option<usize>,
    /// Cut pixels off the undistorted frames: TOP,BOTTOM,LEFT,RIGHT.
    #[arg(long, value_parser = parse_crop, value_name = "TOP,BOTTOM,LEFT,RIGHT")]
    pub crop: Option<Crop>,
    /// Write at most this many frames per drive (at least 3).
    #[arg(long, value_parser = positive_usize)]
    pub max_frames: Option<usize>,
    /// Fraction of each drive's frames, at its end, held out for validation (val_files.txt).
    #[arg(long, value_parser = val_fraction, default_value_t = 0.1)]
    pub val_fraction: f64,
    /// The date directory of the drives, YYYY_MM_DD (default: today, UTC).
    #[arg(long, value_parser = parse_date)]
    pub date: Option<String>,
}

/// `--out` must not be an input nor inside one, and an earlier tree is replaced only when it is
/// a groco import tree (it has `import.json`): a KITTI download has date directories too.
fn check_out(a: &ImportArgs) -> Result<()> {
    for input in &a.inputs {
        refuse_out_inside_input("--out", &a.out, "input", input)?;
    }
    let out = resolve_path(&a.out)?;
    let non_empty = out.is_dir() && std::fs::read_dir(&out).map(|mut d| d.next().is_some()).unwrap_or(false);
    if a.force && non_empty && !out.join("import.json").is_file() {
        bail!(
            "--out {}: --force replaces only an earlier groco import tree, and this one has no import.json; \
             move its contents or choose another --out",
            out.display()
        );
    }
    Ok(())
}

pub fn run(a: ImportArgs) -> Result<()> {
    let started = std::time::Instant::now();
    if a.max_frames.is_some_and(|n| n < 3) {
        bail!("--max-frames must be at least 3 (every split frame needs both neighbours)");
    }
    // Everything is checked before anything is written: the camera, the mount, the inputs.
    let cam = read_camera(&a.camera)?;
    let camera_flag = format!("--camera {} ({})", a.camera.display(), cam.format.name());
    let undistorter = Undistorter::new(&cam.lens).with_context(|| camera_flag.clone())?;
    let k_undistorted = *undistorter.intrinsics();
    let crop = a.crop.unwrap_or(Crop { bottom: a.crop_bottom.unwrap_or(0), ..Crop::default() });
    let k_out = crop.intrinsics(&k_undistorted, MIN_FRAME_SIDE).context("--crop")?;
    let mount = a.mount.resolve(cam.mount.as_ref(), &camera_flag)?;
    let camera = Camera::with_plane(k_out, mount.plane);
    let ground = mount_check::check_ground(&camera, &mount.source)?;
    check_out(&a)?;
    let lens_size = (cam.lens.intrinsics.width, cam.lens.intrinsics.height);
    let mut inputs = Vec::with_capacity(a.inputs.len());
    for path in &a.inputs {
        let input = frames::scan_input(path, a.fps)?;
        if let Some((w, h)) = input.size().filter(|&s| s != lens_size) {
            bail!(
                "input {}: the frames are {w}x{h}, but {} describes {}x{} images: give the calibration of this \
                 recording at its resolution",
                path.display(),
                a.camera.display(),
                lens_size.0,
                lens_size.1
            );
        }
        inputs.push(input);
    }
    let date = a.date.clone().unwrap_or_else(today);

    let staged = StagedDir::begin("--out", &a.out, a.force, "groco import outputs", &is_import_entry)?;
    let root = staged.path().to_path_buf();
    let processing = FrameProcessing {
        size: lens_size,
        undistorter: (!cam.lens.distortion.is_none()).then_some(&undistorter),
        crop,
        camera_file: &a.camera,
    };
    let select = Selection {
        stride: a.stride,
        fps: a.fps,
        max_frames: a.max_frames,
        static_threshold: a.static_threshold,
        keep_static: a.keep_static,
    };
    let (mut drives, mut train, mut val) = (Vec::new(), Vec::new(), Vec::new());
    let mut first_frame = None;
    for (i, input) in inputs.iter().enumerate() {
        let drive = drive_name(&date, i);
        // A folder's frame count is known; a video's is not (a spinner).
        let template = match input.size() {
            Some(_) => "import drive {drive} [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})",
            None => "import drive {drive} {spinner} {pos} frames ({per_sec})",
        }
        .replace("{drive}", &format!("{}/{}", i + 1, inputs.len()));
        let style = ProgressStyle::with_template(&template).expect("a valid template").progress_chars("=> ");
        let bar = ProgressBar::new(0).with_style(style);
        let outcome = import_drive(input, &processing, &select, &root.join(&drive), &bar)?;
        bar.finish_and_clear();
        if outcome.kept < 3 {
            bail!(
                "input {}: only {} frame(s) left of {} read ({} skipped by --stride, {} static): a drive needs at \
                 least 3 (every split frame needs both neighbours){}",
                input.path().display(),
                outcome.kept,
                outcome.frames_read,
                outcome.stride_skipped,
                outcome.static_dropped,
                if outcome.static_dropped > 0 {
                    "; the camera barely moves: try --keep-static or a lower --static-threshold"
                } else {
                    ""
                }
            );
        }
        let (t, v) = split_lines(&drive, outcome.kept, a.val_fraction);
        drives.push(DriveSummary {
            input: input.path().display().to_string(),
            kind: input.kind(),
            drive: drive.clone(),
            frames_read: outcome.frames_read,
            stride_skipped: outcome.stride_skipped,
            static_dropped: outcome.static_dropped,
            frames_kept: outcome.kept,
            train_targets: t.len(),
            val_targets: v.len(),
        });
        train.extend(t);
        val.extend(v);
        if first_frame.is_none() {
            first_frame = outcome.first;
        }
    }

    let (c2c, v2c, camera_toml) = calibration_texts(&k_out, &mount.plane)?;
    write_file(&root.join(&date).join("calib_cam_to_cam.txt"), c2c.as_bytes())?;
    write_file(&root.join(&date).join("calib_velo_to_cam.txt"), v2c.as_bytes())?;
    for d in &drives {
        write_file(&root.join(&d.drive).join("camera.toml"), camera_toml.as_bytes())?;
    }
    let lines = |v: &[String]| v.iter().map(|l| format!("{l}\n")).collect::<String>();
    write_file(&root.join("splits/train_files.txt"), lines(&train).as_bytes())?;
    write_file(&root.join("splits/val_files.txt"), lines(&val).as_bytes())?;
    let first = first_frame.context("no frame was written")?;
    let check = mount_check::draw(&first, &camera);
    let path = root.join("mount_check.png");
    write_file(&path, &encode_rgb8_png(&path, check.width, check.height, &check.data)?)?;
    let summary = ImportSummary {
        groco_version: env!("CARGO_PKG_VERSION"),
        date: date.clone(),
        drives: drives.clone(),
        camera: CameraSummary {
            file: a.camera.display().to_string(),
            format: cam.format.name(),
            calibrated: cam.lens.intrinsics,
            distortion: DistortionSummary::of(&cam.lens.distortion),
            undistorted: k_undistorted,
            written: k_out,
        },
        mount: MountSummary::new(&mount.source, &mount.plane, ground),
        crop,
        frames: FrameOptions {
            fps: a.fps,
            stride: a.stride,
            max_frames: a.max_frames,
            static_filter: !a.keep_static,
            static_threshold: a.static_threshold,
            val_fraction: a.val_fraction,
        },
        train_lines: train.len(),
        val_lines: val.len(),
        mount_check: mount_check::legend(),
    };
    let json = serde_json::to_string_pretty(&summary).expect("serialisable") + "\n";
    write_file(&root.join("import.json"), json.as_bytes())?;
    let out = staged.commit()?;
    print_report(&out, &summary, started.elapsed().as_secs_f64());
    Ok(())
}

/// What was written, and the command that trains on it.
fn print_report(out: &Path, s: &ImportSummary, seconds: f64) {
    println!("imported {} drive(s) into {} in {seconds:.1} s", s.drives.len(), out.display());
    for d in &s.drives {
        println!(
            "  {}: {} ({}): {} frames read, {} skipped by --stride, {} static dropped, {} kept; {} train, {} val targets",
            d.drive,
            d.input,
            d.kind,
            d.frames_read,
            d.stride_skipped,
            d.static_dropped,
            d.frames_kept,
            d.train_targets,
            d.val_targets
        );
    }
    let k = &s.camera.written;
    println!(
        "camera: {} ({}, distortion {}), written {}x{}: fx {:.3} fy {:.3} cx {:.3} cy {:.3}",
        s.camera.file, s.camera.format, s.camera.distortion.model, k.width, k.height, k.fx, k.fy, k.cx, k.cy
    );
    let m = &s.mount;
    println!(
        "mount: {}: height {:.3} m, pitch {:.2}°, roll {:.2}°; horizon at row {:.1}, ground within 100 m on {:.0} % of the image",
        m.source,
        m.height_m,
        m.pitch_deg,
        m.roll_deg,
        m.ground.horizon_row,
        100.0 * m.ground.ground_fraction
    );
    println!(
        "check the mount before training: {} ({}; the lines must lie on the road at those distances)",
        out.join("mount_check.png").display(),
        s.mount_check
    );
    // The network size: multiples of 32 near the frames' aspect ratio, 192 rows (GroCo's KITTI size).
    let height = 192usize.min(k.height / 32 * 32).max(32);
    let width = (((height as f64 * k.width as f64 / k.height as f64) / 32.0).round() as usize).max(1) * 32;
    println!(
        "splits: {} train, {} val lines in {}\nnext: groco train --config configs/synth.toml --data {} --out runs/import\n      \
         (with [data.dataset] width = {width}, height = {height} in the config: multiples of 32 at the frames' aspect ratio)",
        s.train_lines,
        s.val_lines,
        out.join("splits").display(),
        out.display()
    );
}
