//! `groco eval-depth`: metrics of predicted depth maps against ground truth, paired by sorted name.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use groco_core::eval::metrics::*;
use groco_core::io::npy::read_depth_npy;
use groco_core::io::png::read_depth_png;
use groco_core::DepthMap;

#[derive(Args, Debug)]
pub struct EvalDepthArgs {
    /// Directory of predicted depth maps (.npy float32, metres); another size is resized bilinearly to the GT size.
    #[arg(long)]
    pub pred: PathBuf,
    /// Directory of GT depth maps (.npy, or KITTI uint16 PNG depth*256, 0 = invalid).
    #[arg(long)]
    pub gt: PathBuf,
    /// Apply the Garg/Eigen crop.
    #[arg(long)]
    pub eigen_crop: bool,
    /// GT pixels count above this depth (metres); predictions are clamped to it.
    #[arg(long = "min-depth", default_value_t = 1e-3, value_parser = crate::common::positive_f64, allow_negative_numbers = true)]
    pub min_depth_m: f64,
    /// GT pixels count below this depth (metres); predictions are clamped to it.
    #[arg(long = "max-depth", default_value_t = 80.0, value_parser = crate::common::positive_f64, allow_negative_numbers = true)]
    pub max_depth_m: f64,
    /// Keep every GT pixel > 0 (improved / eigen_benchmark protocol) instead of min < gt < max.
    #[arg(long)]
    pub gt_positive: bool,
    /// Scale each prediction by median(gt)/median(pred) (for scale-ambiguous models).
    #[arg(long)]
    pub median_scaling: bool,
    /// Write the mean and per-image metrics as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Files of a directory with one of the extensions, sorted by name.
pub fn list_maps(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>> {
    let mut out = vec![];
    for e in std::fs::read_dir(dir).with_context(|| format!("reading directory {}", dir.display()))? {
        let p = e?.path();
        if p.is_file() && p.extension().and_then(|x| x.to_str()).is_some_and(|x| exts.contains(&x)) {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

/// Reads a depth map from .npy or KITTI PNG.
pub fn read_map(path: &Path) -> Result<DepthMap> {
    match path.extension().and_then(|x| x.to_str()) {
        Some("png") => Ok(read_depth_png(path)?),
        _ => Ok(read_depth_npy(path)?),
    }
}

pub fn run(a: EvalDepthArgs) -> Result<()> {
    let preds = list_maps(&a.pred, &["npy"])?;
    let mut gts = list_maps(&a.gt, &["npy"])?;
    if gts.is_empty() {
        gts = list_maps(&a.gt, &["png"])?;
    }
    if preds.is_empty() {
        bail!("{}: no .npy predictions", a.pred.display());
    }
    if preds.len() != gts.len() {
        bail!("{} predictions in {} but {} GT maps in {}", preds.len(), a.pred.display(), gts.len(), a.gt.display());
    }
    let stem = |p: &Path| p.file_stem().map(|s| s.to_string_lossy().split('.').next().unwrap_or("").to_string());
    if let Some((p, g)) = preds.iter().zip(&gts).find(|(p, g)| stem(p) != stem(g)) {
        eprintln!("warning: pairing by sorted order, names differ: {} vs {}", p.display(), g.display());
    }
    let opts = EvalOptions {
        min_depth_m: a.min_depth_m,
        max_depth_m: a.max_depth_m,
        eigen_crop: a.eigen_crop,
        median_scaling: a.median_scaling,
        gt_mask: if a.gt_positive { GtMask::Positive } else { GtMask::Range },
    };
    let mut per_image = Vec::with_capacity(preds.len());
    for (p, g) in preds.iter().zip(&gts) {
        let pred = read_map(p)?;
        let gt = read_map(g)?;
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        let e = evaluate_image(&gt, &pred, &opts)
            .with_context(|| format!("evaluating {} against {}", p.display(), g.display()))?;
        per_image.push((name, e));
    }
    let summary = summarize(per_image, &opts)?;
    print!("{summary}");
    if let Some(j) = &a.json {
        groco_core::io::write_atomic(j, summary.to_json().as_bytes())
            .with_context(|| format!("writing {}", j.display()))?;
        println!("wrote {}", j.display());
    }
    Ok(())
}
