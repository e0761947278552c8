//! `groco ddad-export`: DDAD (DGP layout) cameras as a KITTI-raw-layout tree with camera.toml,
//! depth GT and split files, so that `groco train` / `groco eval` run on them unchanged (the
//! camera-transfer experiment: train on one camera, evaluate on the others).

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use groco_core::ddad::export::{export_kitti_layout, DdadExportOptions};
use groco_train::ddad_eval::parse_camera_list;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Args)]
pub struct DdadExportArgs {
    /// DGP dataset root (directory with ddad.json / scene_dataset_v1.0.json) or the index file.
    #[arg(long)]
    pub data: PathBuf,
    /// Output directory (KITTI raw layout). Must be absent or empty unless --force.
    #[arg(long)]
    pub out: PathBuf,
    /// Cameras listed in splits/train_files.txt (e.g. 01 = front).
    #[arg(long, default_value = "01")]
    pub train_cameras: String,
    /// Cameras listed in splits/val_files.txt and test_files.txt ("" = none).
    #[arg(long, default_value = "05,06,09")]
    pub test_cameras: String,
    /// DGP split id ("0" train, "1" val, "2" test); default every scene of the index.
    #[arg(long)]
    pub split: Option<String>,
    /// Copy the images instead of hard-linking them.
    #[arg(long)]
    pub copy: bool,
    /// Write into a non-empty output directory.
    #[arg(long)]
    pub force: bool,
}

pub fn run(a: DdadExportArgs) -> anyhow::Result<()> {
    let cams = |s: &str| -> anyhow::Result<Vec<String>> {
        if s.trim().is_empty() {
            Ok(vec![])
        } else {
            Ok(parse_camera_list(s)?)
        }
    };
    let opts = DdadExportOptions {
        train_cameras: cams(&a.train_cameras)?,
        test_cameras: cams(&a.test_cameras)?,
        split: a.split.clone(),
        link_images: !a.copy,
    };
    if a.out.exists() {
        let non_empty =
            std::fs::read_dir(&a.out).with_context(|| format!("reading {}", a.out.display()))?.next().is_some();
        if non_empty && !a.force {
            bail!("{} exists and is not empty (use --force to write into it)", a.out.display());
        }
    }
    let pb = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("ddad-export [{bar:30}] {pos}/{len} scenes {elapsed_precise} ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let summary = export_kitti_layout(&a.data, &a.out, &opts, |done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    })?;
    pb.finish_and_clear();
    for w in &summary.warnings {
        eprintln!("{w}");
    }
    println!(
        "{}: {} drives, {} frames; splits/train_files.txt {} lines ({}), val/test_files.txt {} lines ({})",
        a.out.display(),
        summary.drives,
        summary.frames,
        summary.train_lines,
        opts.train_cameras.join(","),
        summary.test_lines,
        opts.test_cameras.join(",")
    );
    Ok(())
}
