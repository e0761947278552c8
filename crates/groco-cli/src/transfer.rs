//! `groco transfer`: the transfer protocol. A model trained on world A is evaluated on its own
//! held-out drives, on worlds B and C generated with other seeds *and* other styles and cameras,
//! and on the real KITTI frame in `data/` — so transfer is seen the way users will meet it.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser};
use groco_core::dataset::{GtSource, KittiDataset};
use groco_core::eval::metrics::garg_crop_mask;
use groco_core::eval::scale::{image_scale, ScaleOptions};
use groco_core::geometry::ground::GROCO_GROUND_OFFSET_BELOW_LIDAR_M;
use groco_core::geometry::ImageF32;
use groco_core::io::image::{read_image_rgb8, resize_rgb8_antialiased};
use groco_core::kitti::calib::KittiCalib;
use groco_core::kitti::gt::{velodyne_depth_map, DepthSource, GtMode};
use groco_core::kitti::{read_split, read_velodyne, SplitLine};
use groco_nn::depth_net::{DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
use groco_train::checkpoint::load_model;
use groco_train::model::Model;
use groco_train::report::{hardest_attention_frames, write_attention_grid};
use groco_train::trainer::val_options;
use groco_train::validate::{validate, ValOptions, ValReport};
use groco_train::Config;
use serde::Serialize;
use tch::{Kind, Tensor};

use crate::device::DeviceArg;
use crate::synth::SynthArgs;

/// The unseen worlds of the protocol, as `groco synth` arguments (seeds far from any training
/// world's; B: the KITTI camera in the varied style, C: a high pitched camera in the harsh style).
pub const DEFAULT_WORLDS: [(&str, &str); 2] = [
    ("B_kitti_varied", "--preset kitti --style varied --seed 7001"),
    ("C_highcam_harsh", "--preset highcam --style harsh --seed 7002"),
];

#[derive(Args, Debug)]
pub struct TransferArgs {
    /// A run directory (its weights.safetensors) or a weights file.
    #[arg(long)]
    pub weights: PathBuf,
    /// Output directory: the generated worlds (reused when present), attention pictures,
    /// transfer.md and transfer.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Also evaluate on this KITTI-layout world or dataset (its test split, or all splits with
    /// --all-frames); repeatable.
    #[arg(long = "world")]
    pub worlds: Vec<PathBuf>,
    /// The training world A (default: the run's config `data.root`, when it exists): its held-out
    /// test drives make the in-distribution row.
    #[arg(long)]
    pub train_world: Option<PathBuf>,
    /// Drives and frames of each generated world (every frame of an unseen world is evaluated).
    #[arg(long, default_value_t = 3, value_parser = crate::common::positive_usize)]
    pub drives: usize,
    #[arg(long, default_value_t = 30, value_parser = crate::common::positive_usize)]
    pub frames: usize,
    /// Skip the generated worlds B and C.
    #[arg(long)]
    pub no_generated: bool,
    /// The real reference samples (default: $GROCO_SHARED_DATA, else the repository's data/).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Evaluate at most this many frames per world (0 = all).
    #[arg(long, default_value_t = 0)]
    pub max_images: usize,
    /// Rows of the attention picture per world (its hardest frames: most non-ground near the camera).
    #[arg(long, default_value_t = 4)]
    pub pictures: usize,
    #[command(flatten)]
    pub device: DeviceArg,
}

/// One row of the transfer table.
#[derive(Clone, Debug, Serialize)]
pub struct TransferRow {
    pub name: String,
    /// How the data was made (a `groco synth` command line, a path, or the real frame).
    pub source: String,
    pub images: usize,
    pub abs_rel: f64,
    pub abs_rel_median_scaled: f64,
    pub ratio: f64,
    pub ratio_std: f64,
    pub attention_precision: Option<f64>,
    pub attention_recall: Option<f64>,
    pub attention_iou: Option<f64>,
    pub attention_near_rejected: Option<f64>,
    pub attention_coverage: f64,
    /// Frames whose attention coverage is under the ground-failure threshold (τ/2).
    pub ground_failure_warnings: Option<usize>,
    pub attention_picture: Option<String>,
}

impl TransferRow {
    pub fn of_report(name: &str, source: String, r: &ValReport, picture: Option<String>) -> Self {
        let a = r.attention.as_ref();
        TransferRow {
            name: name.to_string(),
            source,
            images: r.images,
            abs_rel: r.metric.as_ref().map_or(f64::NAN, |m| m.abs_rel),
            abs_rel_median_scaled: r.median_scaled.as_ref().map_or(f64::NAN, |m| m.abs_rel),
            ratio: r.ratio_all,
            ratio_std: r.ratio_std,
            attention_precision: a.map(|a| a.precision),
            attention_recall: a.map(|a| a.recall),
            attention_iou: a.map(|a| a.iou),
            attention_near_rejected: a.map(|a| a.near_rejected),
            attention_coverage: r.mean_attention,
            ground_failure_warnings: None,
            attention_picture: picture,
        }
    }
}

/// Generates the world `args` (`groco synth` arguments) into `dir` unless it is there already;
/// returns the command line that makes it.
pub fn generated_world(name: &str, args: &str, dir: &Path, drives: usize, frames: usize) -> Result<String> {
    let synth = world_config(args, dir, drives, frames)?;
    let src = format!("groco synth {args} --drives {drives} --frames {frames}");
    if !dir.join("extrinsics.json").is_file() {
        println!("  generating {name}: {src}");
        groco_synth::writer::write_world(&synth, dir, true, &|_| {})?;
    }
    Ok(src)
}

/// A generated world's `groco synth` configuration from its argument string.
fn world_config(args: &str, out: &Path, drives: usize, frames: usize) -> Result<groco_synth::writer::SynthConfig> {
    #[derive(Parser)]
    struct W {
        #[command(flatten)]
        a: SynthArgs,
    }
    let mut argv: Vec<String> = vec!["synth".into(), "--out".into(), out.display().to_string()];
    argv.extend(args.split_whitespace().map(String::from));
    argv.extend(["--drives".into(), drives.to_string(), "--frames".into(), frames.to_string()]);
    let w = W::try_parse_from(&argv).with_context(|| format!("the world arguments `{args}`"))?;
    crate::synth::config(&w.a)
}

/// Every line of a world's split files (train, val, test): all its frames are unseen.
pub fn all_lines(world: &Path) -> Result<Vec<SplitLine>> {
    let mut lines = Vec::new();
    for name in ["train_files.txt", "val_files.txt", "test_files.txt"] {
        let p = world.join("splits").join(name);
        if p.is_file() {
            lines.extend(read_split(&p)?);
        }
    }
    lines.sort_by(|a, b| (&a.drive, a.frame).cmp(&(&b.drive, b.frame)));
    lines.dedup_by(|a, b| a.drive == b.drive && a.frame == b.frame);
    if lines.is_empty() {
        bail!("{}: no split file lists a frame (expected splits/{{train,val,test}}_files.txt)", world.display());
    }
    Ok(lines)
}

/// What [`evaluate_world`] evaluates and draws.
pub struct WorldEval<'a> {
    /// Where the attention picture goes.
    pub out: &'a Path,
    /// At most this many frames (0 = all).
    pub max_images: usize,
    /// Rows of the attention picture (0 = none).
    pub pictures: usize,
}

/// Evaluates `lines` of `world` and writes the attention picture of its hardest frames
/// (`attention_<name>.png` in `e.out`; its file name is returned).
pub fn evaluate_world(
    e: &WorldEval,
    model: &Model,
    cfg: &Config,
    name: &str,
    world: &Path,
    lines: Vec<SplitLine>,
) -> Result<(ValReport, Option<String>)> {
    let a = e;
    let ds = Arc::new(
        KittiDataset::open(world, lines, val_options(&cfg.data.dataset, GtSource::Dense))
            .with_context(|| format!("opening {}", world.display()))?,
    );
    println!(
        "  {name}: {} frames of {}",
        ds.len().min(if a.max_images > 0 { a.max_images } else { usize::MAX }),
        world.display()
    );
    let vo = ValOptions { batch_size: 8, max_images: a.max_images, ..ValOptions::default() };
    let r = validate(model, &ds, &vo, |_, _, _| {})?;
    let mut picture = None;
    if r.attention.is_some() && a.pictures > 0 {
        let picks = hardest_attention_frames(&ds, a.pictures, a.max_images)?;
        if !picks.is_empty() {
            let file = format!("attention_{name}.png");
            write_attention_grid(&e.out.join(&file), &ds, &picks, model)?;
            picture = Some(file);
        }
    }
    Ok((r, picture))
}

/// The shared real KITTI frame (object 000114: stop-and-go traffic, LiDAR GT, Monodepth2's GT
/// convention, Garg crop, 1e-3..80 m): metric AbsRel, the scale ratio and the attention coverage.
pub fn real_frame(model: &Model, cfg: &Config, data: &Path) -> Result<TransferRow> {
    let calib = KittiCalib::load(&data.join("kitti_raw/2011_09_26"))?;
    let native = calib.image_size(2, None)?;
    let camera = calib.camera(2, native, GROCO_GROUND_OFFSET_BELOW_LIDAR_M)?;
    let sample = data.join("kitti_object_000114");
    let img = read_image_rgb8(&sample.join("000114_image.png"))?;
    if (img.width, img.height) != native {
        bail!("000114_image.png is {}x{}, the calibration says {}x{}", img.width, img.height, native.0, native.1);
    }
    let pts = read_velodyne(&sample.join("000114.bin"))?;
    let mut gt = velodyne_depth_map(&calib, &pts, 2, native, GtMode::Monodepth2, DepthSource::CameraZ)?;
    let (r0, r1, c0, c1) = garg_crop_mask(gt.height, gt.width);
    for v in 0..gt.height {
        for u in 0..gt.width {
            if !(r0..r1).contains(&v) || !(c0..c1).contains(&u) {
                gt.set(u, v, 0.0);
            }
        }
    }
    let ds = &cfg.data.dataset;
    let (w, h) = (ds.width, ds.height);
    let ground_net = camera.ground_prior_at(w, h, ds.pixel_alignment, Some(ds.max_ground_depth_m));
    let small = resize_rgb8_antialiased(&img, w, h);
    let rgb = Tensor::from_slice(&ImageF32::from_rgb8(&small).data).view([1, 3, h as i64, w as i64]);
    let ground = Tensor::from_slice(&ground_net.data_m).view([1, 1, h as i64, w as i64]);
    let (pred, att) = model.predict(
        &rgb.to_device(model.device()),
        &ground.to_device(model.device()),
        DEFAULT_MIN_DEPTH_M,
        DEFAULT_MAX_DEPTH_M,
    )?;
    let pred = groco_nn::tensor_to_depth_map(&pred.get(0).to_device(tch::Device::Cpu))?;
    let pred_native = pred.resized_bilinear(native.0, native.1);
    let ground_native = ground_net.resized_nearest(native.0, native.1);
    let opts = ScaleOptions { min_depth_m: 1e-3, max_depth_m: 80.0, ground_tolerance: 0.05, trivial_constant_m: 20.0 };
    let s = image_scale(&gt, &pred_native, &ground_native, &opts)
        .with_context(|| format!("{}: too few valid LiDAR pixels", sample.display()))?;
    let coverage = att.map(|t| t.to_kind(Kind::Float).mean(Kind::Float).double_value(&[])).unwrap_or(f64::NAN);
    let tau = camera.with_image_size(native.0, native.1).tau(groco_core::geometry::ground::PATHWAY_WIDTH_M, w, h);
    Ok(TransferRow {
        name: "real_kitti_000114".into(),
        source: format!("{} (real, LiDAR GT, Garg crop)", sample.display()),
        images: 1,
        abs_rel: s.metric.abs_rel,
        abs_rel_median_scaled: s.scaled.abs_rel,
        ratio: s.ratio_all,
        ratio_std: 0.0,
        attention_precision: None,
        attention_recall: None,
        attention_iou: None,
        attention_near_rejected: None,
        attention_coverage: coverage,
        ground_failure_warnings: coverage.is_finite().then_some(usize::from(coverage < tau / 2.0)),
        attention_picture: None,
    })
}

fn opt(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.3}"))
}

/// The markdown table of the rows.
pub fn table(rows: &[TransferRow]) -> String {
    let mut s = String::from(
        "| evaluated on | frames | metric AbsRel | med.-scaled AbsRel | ratio gt/pred | attn precision | attn recall | attn IoU | near non-ground rejected | attn coverage |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {} | {} | {} | {} | {:.3} |\n",
            r.name,
            r.images,
            r.abs_rel,
            r.abs_rel_median_scaled,
            r.ratio,
            opt(r.attention_precision),
            opt(r.attention_recall),
            opt(r.attention_iou),
            opt(r.attention_near_rejected),
            r.attention_coverage
        );
    }
    s
}

pub fn run(a: TransferArgs) -> Result<()> {
    let device = a.device.resolve()?;
    let (mut model, cfg) =
        load_model(&a.weights, device).with_context(|| format!("loading {}", a.weights.display()))?;
    model.prepare_for_inference();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut rows = Vec::new();
    let e = WorldEval { out: &a.out, max_images: a.max_images, pictures: a.pictures };

    println!("groco transfer: {} on its training world, unseen worlds and the real frame", a.weights.display());
    let train_world = a.train_world.clone().or_else(|| cfg.data.root.clone()).filter(|p| p.join("splits").is_dir());
    if let Some(w) = &train_world {
        let test = w.join("splits/test_files.txt");
        if test.is_file() {
            let (r, pic) = evaluate_world(&e, &model, &cfg, "A_training_world_test", w, read_split(&test)?)?;
            rows.push(TransferRow::of_report(
                "A_training_world_test",
                format!("{} (held-out drives)", w.display()),
                &r,
                pic,
            ));
        }
    }
    if !a.no_generated {
        for (name, args) in DEFAULT_WORLDS {
            let dir = a.out.join("worlds").join(name);
            let src = generated_world(name, args, &dir, a.drives, a.frames)?;
            let (r, pic) = evaluate_world(&e, &model, &cfg, name, &dir, all_lines(&dir)?)?;
            rows.push(TransferRow::of_report(name, src, &r, pic));
        }
    }
    for (i, w) in a.worlds.iter().enumerate() {
        let name =
            format!("world{}_{}", i + 1, w.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default());
        let (r, pic) = evaluate_world(&e, &model, &cfg, &name, w, all_lines(w)?)?;
        rows.push(TransferRow::of_report(&name, w.display().to_string(), &r, pic));
    }
    let data = crate::demo::reference_data(a.data.as_ref());
    if data.join("kitti_object_000114").is_dir() {
        rows.push(real_frame(&model, &cfg, &data)?);
    } else {
        println!("  (no real frame: {} has no kitti_object_000114)", data.display());
    }

    let t = table(&rows);
    println!("\n{t}");
    let mut md = format!("# Transfer of {}\n\n{t}\n", a.weights.display());
    for r in &rows {
        md += &format!("- **{}**: {}", r.name, r.source);
        if let Some(p) = &r.attention_picture {
            md += &format!(" — hardest frames: ![{}]({p})", r.name);
        }
        if let Some(n) = r.ground_failure_warnings {
            md += &format!(" — ground-failure warning: {}", if n > 0 { "raised" } else { "not raised" });
        }
        md += "\n";
    }
    md += "\nAttention pictures: image, true ground, attention, and the attention against the truth \
           (green: ground attended, red: non-ground attended, blue: ground missed).\n";
    groco_core::io::write_atomic(&a.out.join("transfer.md"), md.as_bytes())?;
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "weights": a.weights.display().to_string(),
        "rows": rows,
    }))?;
    groco_core::io::write_atomic(&a.out.join("transfer.json"), json.as_bytes())?;
    println!("wrote {} and transfer.json", a.out.join("transfer.md").display());
    Ok(())
}
