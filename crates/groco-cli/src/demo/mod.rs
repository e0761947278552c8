//! `groco demo`: (1) the GroCo prior and LiDAR ground truth on the real KITTI reference sample,
//! (2) a synthetic world, GroCo and the monodepth2 baseline trained on it within the budget, both
//! evaluated on the held-out drives, and `report.md`.

mod args;
mod kitti_sample;
mod world_training;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

pub use args::DemoArgs;
use kitti_sample::kitti_sample;
use world_training::train_and_report;

/// The reference data samples: `--data`, else `$GROCO_SHARED_DATA`, else [`repository_data`].
pub fn reference_data(explicit: Option<&PathBuf>) -> PathBuf {
    explicit
        .cloned()
        .or_else(|| std::env::var_os("GROCO_SHARED_DATA").map(PathBuf::from))
        .unwrap_or_else(repository_data)
}

/// Where the samples are found without a flag: `<exe>/../share/groco/data` (scripts/install.sh
/// puts them there), the checkout this binary was built from, else `./data`.
fn repository_data() -> PathBuf {
    let installed = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.canonicalize().ok())
        .and_then(|exe| Some(exe.parent()?.parent()?.join("share/groco/data")));
    let built = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data");
    installed.into_iter().chain([built]).find(|d| d.join("kitti_raw").is_dir()).unwrap_or_else(|| PathBuf::from("data"))
}

pub fn run(mut a: DemoArgs) -> Result<()> {
    let data = reference_data(a.data.as_ref());
    // Resolved once, so that the later parts (the transfer rows) use the same samples.
    a.data = Some(data.clone());
    let out: &Path = &a.out;
    // A previous demo's output is replaced (its parts only: `world`, `groco`, `monodepth2`, each
    // checked to be groco's before it is removed); anything else in a non-empty directory is kept.
    let previous_demo = out.join("report.md").is_file() || out.join("world/extrinsics.json").is_file();
    let non_empty = std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(false);
    if non_empty && !previous_demo && !a.force {
        anyhow::bail!("{} is not empty and holds no earlier demo; pass --force or another --out", out.display());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if data.join("kitti_raw").is_dir() {
        kitti_sample(&data, &out.join("kitti_sample"))?;
    } else {
        println!("(KITTI reference sample not found at {}: part 1 skipped)", data.display());
    }
    train_and_report(&a)
}
