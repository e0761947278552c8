//! `groco gt`: Velodyne → depth-map projection (Monodepth2-exact or corrected), for one scan or a
//! whole split.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use groco_core::io::npy::write_depth_npy;
use groco_core::kitti::calib::KittiCalib;
use groco_core::kitti::gt::{velodyne_depth_map, DepthSource, GtMode};
use groco_core::kitti::{read_split, read_velodyne, velodyne_path, CalibCache};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

#[derive(Copy, Clone, Debug, ValueEnum)]
pub enum ModeArg {
    /// Monodepth2's generate_depth_map bit for bit (round()-1 pixels, its duplicate handling).
    Monodepth2,
    /// Corrected: integer pixel centres, nearest point per pixel, camera z.
    Exact,
}

#[derive(Args, Debug)]
pub struct GtArgs {
    /// KITTI raw calibration directory or object-benchmark calib file (single-scan form).
    #[arg(long, requires = "velo", conflicts_with_all = ["data", "split"])]
    pub calib: Option<PathBuf>,
    /// Velodyne scan (.bin, float32 x y z r).
    #[arg(long)]
    pub velo: Option<PathBuf>,
    /// KITTI raw root (split form): <root>/<date>/<drive>/velodyne_points/data/%010d.bin.
    #[arg(long, requires = "split")]
    pub data: Option<PathBuf>,
    /// Split file in Monodepth2 format (one GT map per line, in list order).
    #[arg(long)]
    pub split: Option<PathBuf>,
    /// Camera (2 = left colour, 3 = right colour); the split form uses each line's side.
    #[arg(long, default_value_t = 2)]
    pub cam: usize,
    /// Use the LiDAR forward distance x as depth (Monodepth2's vel_depth=True, the Eigen export setting).
    #[arg(long)]
    pub vel_depth: bool,
    #[arg(long, value_enum, default_value_t = ModeArg::Monodepth2)]
    pub mode: ModeArg,
    /// Native image size W H when an object-format calibration does not give it.
    #[arg(long, num_args = 2, value_names = ["W", "H"])]
    pub native_size: Option<Vec<usize>>,
    /// Output: a .npy file (single scan) or a directory (split form: 0000000000.npy, ... in list
    /// order; must be absent or empty unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Split form: replace a non-empty --out that holds only GT maps groco wrote (NNNNNNNNNN.npy).
    #[arg(long)]
    pub force: bool,
}

/// Whether a directory entry is a map `gt --split` writes (`0000000000.npy`: ten or more digits).
fn is_gt_map(entry: &std::path::Path) -> bool {
    let name = entry.file_name().and_then(|n| n.to_str()).unwrap_or("");
    entry.is_file() && name.strip_suffix(".npy").is_some_and(|n| n.len() >= 10 && n.bytes().all(|b| b.is_ascii_digit()))
}

fn mode(a: &GtArgs) -> (GtMode, DepthSource) {
    let m = match a.mode {
        ModeArg::Monodepth2 => GtMode::Monodepth2,
        ModeArg::Exact => GtMode::Exact,
    };
    (m, if a.vel_depth { DepthSource::VelodyneX } else { DepthSource::CameraZ })
}

pub fn run(a: GtArgs) -> Result<()> {
    let (m, src) = mode(&a);
    if let Some(calib_path) = &a.calib {
        let velo = a.velo.as_ref().expect("clap requires --velo");
        let calib = KittiCalib::load(calib_path)?;
        let size = calib.native_size(a.cam, a.native_size.as_deref().map(|v| (v[0], v[1])))?;
        let points = read_velodyne(velo)?;
        let map = velodyne_depth_map(&calib, &points, a.cam, size, m, src)?;
        write_depth_npy(&a.out, &map)?;
        println!("{}", crate::common::describe("depth", &map));
        println!("wrote {}", a.out.display());
        return Ok(());
    }
    let (Some(root), Some(split)) = (&a.data, &a.split) else {
        bail!("give either --calib CALIB --velo SCAN.bin, or --data KITTI_ROOT --split FILE");
    };
    let lines = read_split(split)?;
    if lines.is_empty() {
        bail!("{}: the split is empty", split.display());
    }
    // Check every line's inputs first (a corrupt scan, found only when read, is covered by the
    // staged output below).
    let cache = CalibCache::default();
    let mut jobs = Vec::with_capacity(lines.len());
    for l in &lines {
        let calib = cache.get(root, l.date())?;
        let cam = l.side.cam_index();
        let size = calib.image_size(cam, None).with_context(|| format!("{}:{}", split.display(), l.line))?;
        let velo = velodyne_path(root, &l.drive, l.frame);
        if !velo.is_file() {
            bail!("{}:{}: missing Velodyne scan {}", split.display(), l.line, velo.display());
        }
        jobs.push((calib, cam, size, velo));
    }
    // Written into a temporary sibling and moved into place when every map is written, so that
    // a failure leaves no partial --out and an earlier export's extra maps never remain.
    let staged = crate::common::StagedDir::begin("--out", &a.out, a.force, "GT maps NNNNNNNNNN.npy", &is_gt_map)?;
    let bar = ProgressBar::new(jobs.len() as u64).with_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta})").unwrap().progress_chars("=> "),
    );
    bar.set_message("gt");
    let width = jobs.len().to_string().len().max(10);
    jobs.par_iter().enumerate().try_for_each(|(i, (calib, cam, size, velo))| -> Result<()> {
        let points = read_velodyne(velo)?;
        let map = velodyne_depth_map(calib, &points, *cam, *size, m, src)?;
        let name = format!("{i:0width$}.npy");
        write_depth_npy(&staged.path().join(&name), &map)
            .with_context(|| format!("writing {}", staged.target().join(&name).display()))?;
        bar.inc(1);
        Ok(())
    })?;
    bar.finish_and_clear();
    let out = staged.commit()?;
    println!("wrote {} depth maps to {}", jobs.len(), out.display());
    Ok(())
}
