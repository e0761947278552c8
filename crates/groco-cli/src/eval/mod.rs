//! `groco eval`: its arguments, and the dispatch to the evaluation of a KITTI-layout split
//! ([`kitti`]) or of DDAD cameras in TRI's DGP layout ([`ddad`]). Protocols: docs/cli.md.
//!
//! The flags of one dataset are refused with the other while the arguments are parsed: each
//! belongs to the `kitti_only` or `ddad_only` argument group, and [`EvalArgs`] checks the groups
//! against `--dataset` (clap has `requires_if` but no value-conditional conflict).

mod ddad;
mod kitti;
mod shared;

use std::path::PathBuf;

use clap::builder::ArgGroup;
use clap::error::ErrorKind;
use clap::parser::ValueSource;
use clap::{ArgMatches, Args, FromArgMatches, ValueEnum};

use crate::device::DeviceArg;
use kitti::GtChoice;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DatasetKind {
    /// KITTI raw layout (real KITTI or `groco synth` output).
    Kitti,
    /// TRI's DGP layout (DDAD).
    Ddad,
}

/// The flags that apply to KITTI-layout data only (argument ids, in the order a conflict is
/// reported), with what the error adds to the flag's name.
const KITTI_ONLY: [(&str, &str); 8] = [
    ("gt_dir", ""),
    ("rotations", ""),
    ("rotation_sweep", ""),
    ("camera", ""),
    ("grid", ""),
    ("save_pred", ""),
    ("eigen_crop", ""),
    ("gt", " (DDAD's GT is its LiDAR)"),
];

/// The flags that apply to DDAD only, with the error's explanation.
const DDAD_ONLY: [(&str, &str); 1] =
    [("cameras", "chooses DDAD cameras: it needs --dataset ddad (KITTI-layout data have one camera per drive)")];

#[derive(Args)]
#[command(group(ArgGroup::new("kitti_only").multiple(true).args(KITTI_ONLY.map(|(id, _)| id))))]
#[command(group(ArgGroup::new("ddad_only").multiple(true).args(DDAD_ONLY.map(|(id, _)| id))))]
pub struct EvalFlags {
    /// A run directory (its weights.safetensors) or a weights file.
    #[arg(long)]
    pub weights: PathBuf,
    /// Data root: KITTI-raw layout, or a DGP dataset (directory or index JSON) with --dataset ddad.
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, value_enum, default_value = "kitti")]
    pub dataset: DatasetKind,
    /// Split file (Monodepth2 format) or a built-in Monodepth2 test split by name (eigen,
    /// eigen_benchmark); default <data>/splits/test_files.txt. DDAD: the DGP split id ("0" train,
    /// "1" val, "2" test; default all scenes).
    #[arg(long)]
    pub split: Option<String>,
    #[arg(long, value_enum, default_value = "auto")]
    pub gt: GtChoice,
    /// A separate KITTI depth-benchmark tree holding the improved GT (`--gt improved`).
    #[arg(long)]
    pub gt_dir: Option<PathBuf>,
    /// Restrict the GT to the Garg crop (default: only with `--gt velodyne`).
    #[arg(long, conflicts_with = "no_eigen_crop")]
    pub eigen_crop: bool,
    /// Never apply the Garg crop.
    #[arg(long)]
    pub no_eigen_crop: bool,
    /// GT pixels count above this depth (metres); predictions are clamped to it.
    #[arg(long = "min-depth", default_value_t = 1e-3, value_parser = crate::common::positive_f64, allow_negative_numbers = true)]
    pub min_depth_m: f64,
    /// GT pixels count below this depth (metres); predictions are clamped to it.
    #[arg(long = "max-depth", default_value_t = 80.0, value_parser = crate::common::positive_f64, allow_negative_numbers = true)]
    pub max_depth_m: f64,
    /// Scale each prediction by median(gt)/median(pred) (for scale-ambiguous models).
    #[arg(long)]
    pub median_scaling: bool,
    /// Rotate the camera (GroCo's `--rotations PITCH YAW ROLL`, degrees): images warped, the
    /// ground prior recomputed, the GT re-projected and cropped alike (paper §3.3, docs/cli.md).
    #[arg(long, num_args = 3, value_names = ["PITCH", "YAW", "ROLL"], allow_negative_numbers = true, value_parser = crate::common::finite_f64)]
    pub rotations: Option<Vec<f64>>,
    /// Evaluate none / roll 5° / pitch −5° / yaw 5° / yaw 15° and print the paper's Table 2 layout.
    #[arg(long, conflicts_with = "rotations")]
    pub rotation_sweep: bool,
    /// One camera.toml whose mount holds for every drive (default: each drive's camera.toml,
    /// else the KITTI calibration with GroCo's 1.65 m offset).
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// DDAD cameras, e.g. 01,05,06,09 (default) or CAMERA_01.
    #[arg(long)]
    pub cameras: Option<String>,
    /// Network input height (px, a multiple of 32). Default: the size the model was trained at;
    /// DDAD: 192, the paper's.
    #[arg(long)]
    pub height: Option<usize>,
    /// Network input width (px, a multiple of 32). Default: the training size; DDAD: 320.
    #[arg(long)]
    pub width: Option<usize>,
    /// Evaluate only the first N lines (0 = all).
    #[arg(long, default_value_t = 0)]
    pub max_images: usize,
    #[arg(long, default_value_t = 8, value_parser = crate::common::positive_usize)]
    pub batch: usize,
    /// Write the report, with per-image values, as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write one float32 .npy per split line, at the GT resolution (`%06d.npy`, list order;
    /// `rotN/` per rotation of a sweep). Must be absent or empty unless --force.
    #[arg(long)]
    pub save_pred: Option<PathBuf>,
    /// Replace a non-empty --save-pred directory that holds only predictions groco wrote.
    #[arg(long, requires = "save_pred")]
    pub force: bool,
    /// Write a PNG grid of 4 frames (image, GT, depth, attention, error).
    #[arg(long)]
    pub grid: Option<PathBuf>,
    #[command(flatten)]
    pub device: DeviceArg,
}

/// `groco eval`'s arguments: [`EvalFlags`], parsed only when none of them is a flag of the other
/// dataset than `--dataset`'s.
pub struct EvalArgs(pub EvalFlags);

/// Whether flag `id` was given. `--gt auto` is the default and so not a KITTI-only choice.
fn given(m: &ArgMatches, id: &str) -> bool {
    match id {
        "gt" => m.get_one::<GtChoice>(id).is_some_and(|g| *g != GtChoice::Auto),
        _ => m.value_source(id) == Some(ValueSource::CommandLine),
    }
}

/// The conflict error of the first flag of `--dataset`'s other dataset, if one was given.
fn dataset_conflict(m: &ArgMatches) -> Result<(), clap::Error> {
    let flag = |id: &str| format!("--{}", id.replace('_', "-"));
    let message = match m.get_one::<DatasetKind>("dataset") {
        Some(DatasetKind::Ddad) => KITTI_ONLY
            .iter()
            .find(|(id, _)| given(m, id))
            .map(|(id, note)| format!("{}{note} applies to KITTI-layout data, not to --dataset ddad", flag(id))),
        _ => DDAD_ONLY.iter().find(|(id, _)| given(m, id)).map(|(id, why)| format!("{} {why}", flag(id))),
    };
    match message {
        // Formatted with `groco eval`'s own usage line, as clap's errors of the subcommand are.
        Some(msg) => Err(EvalArgs::augment_args(clap::Command::new("eval").bin_name("groco eval"))
            .error(ErrorKind::ArgumentConflict, msg)),
        None => Ok(()),
    }
}

impl FromArgMatches for EvalArgs {
    fn from_arg_matches(m: &ArgMatches) -> Result<Self, clap::Error> {
        dataset_conflict(m)?;
        EvalFlags::from_arg_matches(m).map(Self)
    }

    fn update_from_arg_matches(&mut self, m: &ArgMatches) -> Result<(), clap::Error> {
        dataset_conflict(m)?;
        self.0.update_from_arg_matches(m)
    }
}

impl Args for EvalArgs {
    fn augment_args(cmd: clap::Command) -> clap::Command {
        EvalFlags::augment_args(cmd)
    }

    fn augment_args_for_update(cmd: clap::Command) -> clap::Command {
        EvalFlags::augment_args_for_update(cmd)
    }
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    let f = a.0;
    let device = f.device.resolve()?;
    let shared = shared::Shared {
        weights: f.weights,
        data: f.data,
        split: f.split,
        min_depth_m: f.min_depth_m,
        max_depth_m: f.max_depth_m,
        median_scaling: f.median_scaling,
        width: f.width,
        height: f.height,
        max_images: f.max_images,
        batch: f.batch,
        json: f.json,
    };
    match f.dataset {
        DatasetKind::Ddad => ddad::run(&ddad::DdadEval { shared, cameras: f.cameras }, device),
        DatasetKind::Kitti => kitti::run(
            &kitti::KittiEval {
                shared,
                gt: f.gt,
                gt_dir: f.gt_dir,
                eigen_crop: f.eigen_crop,
                no_eigen_crop: f.no_eigen_crop,
                rotations: f.rotations,
                rotation_sweep: f.rotation_sweep,
                camera: f.camera,
                save_pred: f.save_pred,
                force: f.force,
                grid: f.grid,
            },
            device,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<EvalArgs, clap::Error> {
        let cmd = EvalArgs::augment_args(clap::Command::new("eval").no_binary_name(true));
        let m = cmd.try_get_matches_from(args)?;
        EvalArgs::from_arg_matches(&m)
    }

    #[test]
    fn the_groups_name_existing_arguments() {
        EvalArgs::augment_args(clap::Command::new("eval")).debug_assert();
    }

    #[test]
    fn flags_of_the_other_dataset_are_named() {
        let base = ["--weights", "w", "--data", "d"];
        fn with<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
            [base, extra].concat()
        }
        let with = |extra: &[&'static str]| with(&base, extra);
        let e = parse(&with(&["--dataset", "ddad", "--rotation-sweep", "--grid", "g.png"])).err().unwrap();
        assert_eq!(e.kind(), ErrorKind::ArgumentConflict);
        assert!(e.to_string().contains("--rotation-sweep applies to KITTI-layout data, not to --dataset ddad"), "{e}");
        let e = parse(&with(&["--dataset", "ddad", "--gt", "dense"])).err().unwrap();
        assert!(e.to_string().contains("--gt (DDAD's GT is its LiDAR) applies to KITTI-layout data"), "{e}");
        let e = parse(&with(&["--cameras", "01"])).err().unwrap();
        assert!(e.to_string().contains("--cameras chooses DDAD cameras: it needs --dataset ddad"), "{e}");
        // Defaults, and `--gt auto`, are no choice of the user's.
        assert!(parse(&with(&["--dataset", "ddad", "--gt", "auto", "--cameras", "01"])).is_ok());
        assert!(parse(&with(&["--dataset", "kitti", "--rotation-sweep", "--gt-dir", "x"])).is_ok());
        assert!(parse(&with(&[])).is_ok());
    }
}
