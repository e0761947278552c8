//! `groco eval`: a trained model on a KITTI-layout split with GT (dense benchmark PNGs, as
//! `groco synth` writes them, or projected LiDAR): metric and median-scaled metrics, scale ratios
//! on and off the ground, and the trivial "ground prior + constant" reference.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use groco_core::dataset::{GtSource, KittiDataset};
use groco_core::kitti::read_split;
use groco_train::checkpoint::load_model;
use groco_train::report::{metrics_table, write_prediction_grid};
use groco_train::trainer::{detect_gt, val_options};
use groco_train::validate::{validate, ValOptions};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum GtChoice {
    /// Dense PNGs if the first line has one, else LiDAR.
    Auto,
    /// `<drive>/proj_depth/groundtruth/image_0X/%010d.png` (KITTI benchmark / groco synth).
    Dense,
    /// Velodyne scans projected Monodepth2-style.
    Velodyne,
}

#[derive(Args)]
pub struct EvalArgs {
    /// A run directory (its weights.safetensors) or a weights file.
    #[arg(long)]
    pub weights: PathBuf,
    /// KITTI-raw-layout root.
    #[arg(long)]
    pub data: PathBuf,
    /// Split file (Monodepth2 format); default <data>/splits/test_files.txt.
    #[arg(long)]
    pub split: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "auto")]
    pub gt: GtChoice,
    #[arg(long, default_value_t = 1e-3)]
    pub min_depth: f64,
    #[arg(long, default_value_t = 80.0)]
    pub max_depth: f64,
    /// Evaluate only the first N lines (0 = all).
    #[arg(long, default_value_t = 0)]
    pub max_images: usize,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write a PNG grid of 4 frames (image, GT, depth, attention, error).
    #[arg(long)]
    pub grid: Option<PathBuf>,
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    let device = crate::train::parse_device(&a.device)?;
    let (model, cfg) = load_model(&a.weights, device).with_context(|| format!("loading {}", a.weights.display()))?;
    let split = a.split.clone().unwrap_or_else(|| a.data.join("splits/test_files.txt"));
    let lines = read_split(&split)?;
    let gt = match a.gt {
        GtChoice::Auto => detect_gt(&a.data, &lines),
        GtChoice::Dense => GtSource::Dense,
        GtChoice::Velodyne => GtSource::Velodyne,
    };
    if matches!(gt, GtSource::None) {
        bail!("no ground truth found for {} (neither dense PNGs nor velodyne scans)", split.display());
    }
    let ds = Arc::new(KittiDataset::open(&a.data, lines, val_options(&cfg.data.dataset, gt))?);
    let vo = ValOptions {
        min_depth_m: a.min_depth,
        max_depth_m: a.max_depth,
        batch_size: a.batch.max(1),
        max_images: a.max_images,
        ..ValOptions::default()
    };
    let r = validate(&model, &ds, &vo, |_, _, _| {})?;
    let name = format!("{:?}", cfg.model.kind).to_lowercase();
    println!("{}", metrics_table(&[(name.clone(), &r, false), (name, &r, true)]));
    println!(
        "trivial (ground prior where valid, 20 m elsewhere): AbsRel {:.3}, off the ground {:.3}",
        r.trivial_abs_rel, r.trivial_abs_rel_off_ground
    );
    println!(
        "scale ratio median(gt)/median(pred): image {:.3} (std {:.3}), ground {:.3}, off the ground {:.3}; mean attention {:.3}; {} images",
        r.ratio_all, r.ratio_std, r.ratio_ground, r.ratio_off_ground, r.mean_attention, r.images
    );
    if let Some(p) = &a.json {
        let text = serde_json::to_string_pretty(&r)?;
        groco_core::io::write_atomic(p, text.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &a.grid {
        let n = ds.len().min(if a.max_images > 0 { a.max_images } else { usize::MAX });
        let picks: Vec<usize> = (0..4).map(|i| (i * n / 4 + n / 8).min(n - 1)).collect();
        write_prediction_grid(p, &ds, &picks, &[("model", &model, false)])?;
        println!("grid: {}", p.display());
    }
    Ok(())
}
