//! `groco eval` on a KITTI-layout split: the protocol's metric table (Monodepth2's column order,
//! per-image values in the JSON), the scale ratios on and off the ground and the trivial "ground
//! prior + constant" reference; rotated evaluation (paper §3.3) and the paper's rotation sweep
//! (§4.4, Table 2). Protocols: docs/cli.md.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context};
use clap::ValueEnum;
use groco_core::dataset::{GroundSource, GtSource, KittiDataset};
use groco_core::eval::metrics::{markdown_table, EvalOptions, EvalSummary, Evaluator, GtMask, MetricsError};
use groco_core::geometry::Rotation;
use groco_core::io::npy::write_depth_npy;
use groco_core::kitti::{named_split, read_split, SplitLine, SPLIT_NAMES};
use groco_train::checkpoint::load_model;
use groco_train::config::Config;
use groco_train::model::Model;
use groco_train::report::{metrics_table, write_prediction_grid};
use groco_train::trainer::{detect_gt, val_options};
use groco_train::validate::{self, predict_split, ValAccumulator, ValOptions, ValReport, ValidateError};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use tch::{Kind, Tensor};

use super::shared::Shared;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GtChoice {
    /// Dense PNGs if the first line has one (as `dense`), else LiDAR (as `velodyne`).
    Auto,
    /// `groco synth`'s dense maps `<drive>/proj_depth/groundtruth/image_0X/%010d.png`;
    /// `min < gt < max`, no crop.
    Dense,
    /// KITTI's improved (depth-benchmark) maps, merged into the raw tree or under `--gt-dir`;
    /// the `eigen_benchmark` protocol: every `gt > 0`, no crop, no cap.
    Improved,
    /// Velodyne scans projected as Monodepth2's export does (`vel_depth`); the `eigen`
    /// protocol: `min < gt < max` inside the Garg crop.
    Velodyne,
}

/// The KITTI-layout part of `groco eval`'s arguments (see `EvalFlags`).
pub struct KittiEval {
    pub shared: Shared,
    pub gt: GtChoice,
    pub gt_dir: Option<PathBuf>,
    pub eigen_crop: bool,
    pub no_eigen_crop: bool,
    pub rotations: Option<Vec<f64>>,
    pub rotation_sweep: bool,
    pub camera: Option<PathBuf>,
    pub save_pred: Option<PathBuf>,
    /// Replace a non-empty `save_pred` holding only groco's predictions.
    pub force: bool,
    pub grid: Option<PathBuf>,
}

/// Whether an entry of a `--save-pred` directory is one groco writes: `NNNNNN.npy`, or a
/// rotation sweep's `rotN/` holding only those.
fn is_prediction_entry(entry: &Path) -> bool {
    let name = entry.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if entry.is_dir() {
        let rot = name.strip_prefix("rot").is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
        return rot
            && crate::common::dir_entries(entry)
                .is_ok_and(|v| v.iter().all(|(n, _)| is_prediction_entry(&entry.join(n)) && !entry.join(n).is_dir()));
    }
    entry.is_file() && name.strip_suffix(".npy").is_some_and(|n| n.len() >= 6 && n.bytes().all(|b| b.is_ascii_digit()))
}

/// The paper's Table 2 rotations: (label, rotation); `None` = no rotation at all.
pub fn rotation_sweep() -> Vec<(&'static str, Option<Rotation>)> {
    vec![
        ("none", None),
        ("roll 5°", Some(Rotation::new(0.0, 0.0, 5.0))),
        ("pitch −5°", Some(Rotation::new(-5.0, 0.0, 0.0))),
        ("yaw 5°", Some(Rotation::new(0.0, 5.0, 0.0))),
        ("yaw 15°", Some(Rotation::new(0.0, 15.0, 0.0))),
    ]
}

/// The resolved protocol of a KITTI-layout evaluation.
struct Protocol {
    gt: GtSource,
    gt_name: &'static str,
    eval: EvalOptions,
}

fn protocol(a: &KittiEval, root: &Path, lines: &[groco_core::kitti::SplitLine]) -> anyhow::Result<Protocol> {
    let choice = match a.gt {
        GtChoice::Auto if a.gt_dir.is_some() => GtChoice::Improved,
        GtChoice::Auto => match detect_gt(root, lines) {
            GtSource::Dense => GtChoice::Dense,
            GtSource::Velodyne => GtChoice::Velodyne,
            GtSource::None => bail!(
                "no ground truth found for the first split line ({}): neither a dense PNG under \
                 proj_depth/groundtruth nor a velodyne scan; pass --gt and --gt-dir",
                lines.first().map(|l| l.to_string()).unwrap_or_default()
            ),
        },
        c => c,
    };
    if a.gt_dir.is_some() && choice != GtChoice::Improved && choice != GtChoice::Dense {
        bail!("--gt-dir holds depth-benchmark PNGs: use it with --gt improved (or dense), not --gt {choice:?}");
    }
    let (gt, gt_name, gt_mask, crop) = match choice {
        GtChoice::Velodyne => (GtSource::Velodyne, "velodyne (raw LiDAR, eigen)", GtMask::Range, true),
        GtChoice::Improved => (GtSource::Dense, "improved (eigen_benchmark)", GtMask::Positive, false),
        _ => (GtSource::Dense, "dense", GtMask::Range, false),
    };
    let eigen_crop = if a.eigen_crop {
        true
    } else if a.no_eigen_crop {
        false
    } else {
        crop
    };
    let eval = EvalOptions {
        min_depth_m: a.shared.min_depth_m,
        max_depth_m: a.shared.max_depth_m,
        gt_mask,
        eigen_crop,
        median_scaling: a.shared.median_scaling,
    };
    eval.validate()?;
    Ok(Protocol { gt, gt_name, eval })
}

/// One evaluated configuration (a rotation) of a split.
#[derive(Serialize)]
pub struct EvalRun {
    pub label: String,
    pub rotation: Option<Rotation>,
    /// The protocol's metrics: mean and per image.
    pub summary: EvalSummary,
    /// groco's own report: metric and median-scaled metrics, ratios on / off the ground, trivial.
    pub groco: ValReport,
    /// Lines left out because their (rotated, cropped) GT has no valid pixel.
    pub skipped: Vec<String>,
    /// Lines whose ground prior is empty (a camera looking up, or a wrong mount): their scale
    /// cannot be trusted.
    pub empty_ground: Vec<String>,
    /// Prediction pixels that were not finite (at most 0.1 % of an image, else an error),
    /// evaluated as 0 (no depth, clamped to the minimum depth).
    pub non_finite_pixels: usize,
}

/// The split to evaluate: a split file, else one of Monodepth2's lists built into groco by name
/// (`eigen`, `eigen_benchmark`), else `<data>/splits/test_files.txt`.
fn split_lines(split: Option<&str>, data: &Path) -> anyhow::Result<(PathBuf, Vec<SplitLine>)> {
    let path = match split {
        None => data.join("splits/test_files.txt"),
        Some(s) if Path::new(s).is_file() => PathBuf::from(s),
        Some(name) => match named_split(name, "test_files.txt") {
            Some(lines) => return Ok((PathBuf::from(format!("{name} (Monodepth2's list, built in)")), lines?)),
            None => bail!(
                "--split {name}: no such file, and not a built-in test split (built in: {})",
                SPLIT_NAMES
                    .iter()
                    .filter(|n| named_split(n, "test_files.txt").is_some())
                    .copied()
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        },
    };
    let lines = read_split(&path)?;
    Ok((path, lines))
}

pub fn run(a: &KittiEval, device: tch::Device) -> anyhow::Result<()> {
    let s = &a.shared;
    let (mut model, cfg) =
        load_model(&s.weights, device).with_context(|| format!("loading {}", s.weights.display()))?;
    model.prepare_for_inference();
    let (split, lines) = split_lines(s.split.as_deref(), &s.data)?;
    if lines.is_empty() {
        bail!("{}: the split lists no frame", split.display());
    }
    let proto = protocol(a, &s.data, &lines)?;
    let (width, height) = network_size(s, &cfg);
    crate::common::check_network_size(width, height)?;
    let configs: Vec<(String, Option<Rotation>)> = if a.rotation_sweep {
        rotation_sweep().into_iter().map(|(l, r)| (l.to_string(), r)).collect()
    } else if let Some(r) = &a.rotations {
        let rot = Rotation::new(r[0], r[1], r[2]);
        vec![(format!("pitch {} yaw {} roll {}", r[0], r[1], r[2]), Some(rot))]
    } else {
        vec![("none".to_string(), None)]
    };
    let name = format!("{:?}", cfg.model.kind).to_lowercase();
    let n_eval = if s.max_images > 0 { lines.len().min(s.max_images) } else { lines.len() };
    println!(
        "groco eval: {name} model {} on {} ({n_eval} of {} lines) at {width}x{height}; GT {}; {}",
        s.weights.display(),
        split.display(),
        lines.len(),
        proto.gt_name,
        describe(&proto.eval)
    );
    // Predictions are written into a temporary sibling and moved into place at the end: an
    // earlier run's extra files never remain beside them, a failed run leaves none.
    let staged = match &a.save_pred {
        Some(d) => Some(crate::common::StagedDir::begin(
            "--save-pred",
            d,
            a.force,
            "predictions NNNNNN.npy and rotN/",
            &is_prediction_entry,
        )?),
        None => None,
    };
    let mut runs = Vec::new();
    for (i, (label, rotation)) in configs.iter().enumerate() {
        let ds = Arc::new(open_dataset(a, &cfg, &lines, &proto, *rotation)?);
        let save_dir = staged.as_ref().map(|d| {
            if configs.len() > 1 {
                d.path().join(format!("rot{i}"))
            } else {
                d.path().to_path_buf()
            }
        });
        let run = evaluate_split(&model, &ds, s, &proto, label, *rotation, save_dir.as_deref())?;
        if configs.len() == 1 {
            print_run(&name, &run);
        }
        if i == 0 {
            if let Some(p) = &a.grid {
                let n = ds.len().min(if s.max_images > 0 { s.max_images } else { usize::MAX });
                let picks: Vec<usize> = (0..4).map(|k| (k * n / 4 + n / 8).min(n - 1)).collect();
                write_prediction_grid(p, &ds, &picks, &[("model", &model, false)])?;
                println!("grid: {}", p.display());
            }
        }
        runs.push(run);
    }
    if configs.len() > 1 {
        println!("{}", sweep_table(&runs));
    }
    if let Some(st) = staged {
        let d = st.commit()?;
        println!("predictions: {}", d.display());
    }
    if let Some(p) = &s.json {
        #[derive(Serialize)]
        struct Out<'a> {
            weights: String,
            model: &'a str,
            split: String,
            gt: &'static str,
            runs: &'a [EvalRun],
        }
        let out = Out {
            weights: s.weights.display().to_string(),
            model: &name,
            split: split.display().to_string(),
            gt: proto.gt_name,
            runs: &runs,
        };
        let text = serde_json::to_string_pretty(&out)?;
        groco_core::io::write_atomic(p, text.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

fn describe(o: &EvalOptions) -> String {
    let mask = match o.gt_mask {
        GtMask::Range => format!("{} < gt < {} m", o.min_depth_m, o.max_depth_m),
        GtMask::Positive => "gt > 0".to_string(),
    };
    format!(
        "mask {mask}{}, prediction clamped to [{}, {}] m, {}",
        if o.eigen_crop { " in the Garg crop" } else { "" },
        o.min_depth_m,
        o.max_depth_m,
        if o.median_scaling { "median scaling" } else { "no scaling (metric)" }
    )
}

/// The network input size of a KITTI-layout evaluation: `--width`/`--height` where given, else the
/// size the model was trained at.
fn network_size(a: &Shared, cfg: &Config) -> (usize, usize) {
    (a.width.unwrap_or(cfg.data.dataset.width), a.height.unwrap_or(cfg.data.dataset.height))
}

fn open_dataset(
    a: &KittiEval,
    cfg: &Config,
    lines: &[groco_core::kitti::SplitLine],
    proto: &Protocol,
    rotation: Option<Rotation>,
) -> anyhow::Result<KittiDataset> {
    let mut o = val_options(&cfg.data.dataset, proto.gt);
    let (width, height) = network_size(&a.shared, cfg);
    (o.width, o.height) = (width, height);
    o.frame_offsets = vec![0];
    o.cache_images = false;
    o.gt_dir = a.gt_dir.clone();
    o.eval_rotation = rotation;
    if let Some(c) = &a.camera {
        o.ground = GroundSource::Camera { path: c.clone() };
    }
    Ok(KittiDataset::open(&a.shared.data, lines.to_vec(), o)?)
}

fn evaluate_split(
    model: &Model,
    ds: &Arc<KittiDataset>,
    a: &Shared,
    proto: &Protocol,
    label: &str,
    rotation: Option<Rotation>,
    save_dir: Option<&Path>,
) -> anyhow::Result<EvalRun> {
    let n = if a.max_images > 0 { ds.len().min(a.max_images) } else { ds.len() };
    if let Some(d) = save_dir {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let pb = ProgressBar::new(n as u64).with_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_prefix(format!("eval {label}"));
    let vo = ValOptions { min_depth_m: a.min_depth_m, max_depth_m: a.max_depth_m, ..ValOptions::default() };
    let mut evaluator = Evaluator::new(proto.eval)?;
    let mut acc = ValAccumulator::default();
    let mut skipped = Vec::new();
    let mut empty_ground = Vec::new();
    let mut non_finite_pixels = 0;
    let say = |msg: String| {
        if pb.is_hidden() {
            eprintln!("{msg}");
        } else {
            pb.println(msg);
        }
    };
    predict_split(model, ds, a.batch, a.max_images, |mut p| {
        // A non-finite prediction is an error; a few such pixels (≤ 0.1 %) count as no depth.
        let other = |e: anyhow::Error| ValidateError::Other(format!("{e:#}"));
        let line = p.line.to_string();
        let bad = crate::common::zero_non_finite(&line, &mut p.depth_gt_res.data_m).map_err(other)?;
        let fixed = |t: &Tensor, what: &str| -> Result<Option<Tensor>, ValidateError> {
            let mut v = Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1))
                .map_err(|e| ValidateError::Other(format!("{line}: {e}")))?;
            match crate::common::zero_non_finite(&format!("{line} ({what})"), &mut v).map_err(other)? {
                0 => Ok(None),
                _ => Ok(Some(t.nan_to_num(0.0, 0.0, 0.0))),
            }
        };
        let depth_net = fixed(p.depth_net, "network-size depth")?;
        let attention_net = match p.attention_net {
            Some(t) => fixed(t, "ground attention")?,
            None => None,
        };
        if bad > 0 {
            say(format!("warning: {line}: the prediction is not finite at {bad} pixels; evaluated as no depth"));
            non_finite_pixels += bad;
        }
        let p = validate::Prediction {
            depth_net: depth_net.as_ref().unwrap_or(p.depth_net),
            attention_net: attention_net.as_ref().or(p.attention_net),
            ..p
        };
        if p.ground_net.count_valid() == 0 {
            say(format!(
                "warning: {line}: the ground prior is empty (camera looking up, or a wrong mount): the scale of \
                 this frame cannot be trusted"
            ));
            empty_ground.push(line.clone());
        }
        if let Some(d) = save_dir {
            write_depth_npy(&d.join(format!("{:06}.npy", p.index)), &p.depth_gt_res)
                .map_err(|e| ValidateError::Other(e.to_string()))?;
        }
        let name = format!("{} {} {}", p.line.drive, p.line.frame, p.line.side.token());
        match evaluator.add(name.clone(), p.gt, &p.depth_gt_res) {
            Ok(_) => {}
            Err(MetricsError::InImage { source, .. }) if matches!(*source, MetricsError::NoValidPixel { .. }) => {
                say(format!("warning: {}: no valid GT pixel, left out ({source})", p.line));
                skipped.push(name);
            }
            Err(e) => return Err(ValidateError::Other(format!("{}: {e}", p.line))),
        }
        acc.add(&p, &vo);
        pb.inc(1);
        Ok(())
    })?;
    pb.finish_and_clear();
    if evaluator.is_empty() {
        bail!("no line of the split has a valid GT pixel under the protocol ({})", describe(&proto.eval));
    }
    Ok(EvalRun {
        label: label.to_string(),
        rotation,
        summary: evaluator.finish()?,
        groco: acc.finish(),
        skipped,
        empty_ground,
        non_finite_pixels,
    })
}

fn print_run(name: &str, run: &EvalRun) {
    println!("{}", run.summary);
    let r = &run.groco;
    println!("{}", metrics_table(&[(name.to_string(), r, false), (name.to_string(), r, true)]));
    println!(
        "trivial (ground prior where valid, 20 m elsewhere): AbsRel {:.3}, off the ground {:.3}",
        r.trivial_abs_rel, r.trivial_abs_rel_off_ground
    );
    println!(
        "scale ratio median(gt)/median(pred): image {:.3} (std {:.3}), ground {:.3}, off the ground {:.3}; mean attention {:.3}; {} images{}",
        r.ratio_all,
        r.ratio_std,
        r.ratio_ground,
        r.ratio_off_ground,
        r.mean_attention,
        run.summary.per_image.len(),
        if run.skipped.is_empty() { String::new() } else { format!(" ({} left out: no valid GT)", run.skipped.len()) }
    );
    if let Some(a) = &r.attention {
        println!("{}", attention_line(a, r.attention_images));
    }
}

/// The attention against the true ground, one line.
pub fn attention_line(a: &groco_core::eval::attention::AttentionScores, images: usize) -> String {
    format!(
        "ground attention (a' > 0.5) vs the true ground (class maps, {images} images): precision {:.3}, recall {:.3}, \
         IoU {:.3}; near non-ground (bottom third) rejected {:.3}; attended {:.3} of the image, ground {:.3}",
        a.precision, a.recall, a.iou, a.near_rejected, a.coverage, a.ground_fraction
    )
}

/// The paper's Table 2 layout: one row per rotation, the protocol's metrics, plus the ratio.
pub fn sweep_table(runs: &[EvalRun]) -> String {
    let rows: Vec<(&str, &groco_core::eval::metrics::DepthMetrics)> =
        runs.iter().map(|r| (r.label.as_str(), &r.summary.mean)).collect();
    let mut s = markdown_table("rotation", &rows);
    s.push_str("\nscale ratio median(gt)/median(pred) per rotation: ");
    s.push_str(&runs.iter().map(|r| format!("{} {:.3}", r.label, r.groco.ratio_all)).collect::<Vec<_>>().join(", "));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_is_a_file_a_built_in_name_or_the_data_roots_default() {
        let dir = tempfile::tempdir().unwrap();
        let (name, lines) = split_lines(Some("eigen"), dir.path()).unwrap();
        assert_eq!(lines.len(), 697);
        assert!(name.display().to_string().contains("built in"));
        assert_eq!(split_lines(Some("eigen_benchmark"), dir.path()).unwrap().1.len(), 652);
        let file = dir.path().join("mine.txt");
        std::fs::write(&file, "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n").unwrap();
        assert_eq!(split_lines(Some(file.to_str().unwrap()), dir.path()).unwrap(), (file, lines[..1].to_vec()));
        let e = split_lines(Some("eigen_zhou"), dir.path()).unwrap_err().to_string();
        assert!(e.contains("--split eigen_zhou") && e.contains("built in: eigen, eigen_benchmark"), "{e}");
        let e = format!("{:#}", split_lines(None, dir.path()).unwrap_err());
        assert!(e.contains("splits/test_files.txt"), "{e}");
    }
}
