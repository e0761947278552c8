//! `groco demo`, part 2: generate a synthetic world, train GroCo and the monodepth2 baseline on it
//! within the time budget, evaluate both on the held-out drives and write `report.md`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use groco_core::dataset::{GtSource, KittiDataset};
use groco_core::kitti::read_split;
use groco_synth::writer::{write_world, SynthConfig};
use groco_train::checkpoint::load_model;
use groco_train::model::Model;
use groco_train::report::{
    hardest_attention_frames, metrics_table, write_attention_grid, write_curves_png, write_prediction_grid,
};
use groco_train::trainer::val_options;
use groco_train::validate::{validate, ValOptions, ValReport};
use groco_train::{train, Config, TrainOptions};
use indicatif::{ProgressBar, ProgressStyle};

use super::args::{DemoArgs, DEFAULT_MINUTES};
use crate::train::{interrupt_flag, TrainProgress};
use crate::transfer::{all_lines, evaluate_world, generated_world, real_frame, TransferRow, WorldEval, DEFAULT_WORLDS};

/// The demo's GroCo and baseline configurations, compiled in so the binary runs from any directory.
pub const DEMO_TOML: &str = include_str!("../../../../configs/demo.toml");
pub const DEMO_BASELINE_TOML: &str = include_str!("../../../../configs/demo_baseline.toml");

/// Mean camera displacement per frame of the drives listed in a split (from each drive's poses.txt).
fn mean_translation_per_frame(world: &Path, split: &Path) -> Option<f64> {
    let lines = read_split(split).ok()?;
    let mut drives: Vec<String> = lines.iter().map(|l| l.drive.clone()).collect();
    drives.sort();
    drives.dedup();
    let (mut sum, mut n) = (0.0, 0usize);
    for d in drives {
        let text = std::fs::read_to_string(world.join(&d).join("poses.txt")).ok()?;
        let pos: Vec<[f64; 3]> = text
            .lines()
            .filter_map(|l| {
                let v: Vec<f64> = l.split_whitespace().filter_map(|x| x.parse().ok()).collect();
                (v.len() == 12).then(|| [v[3], v[7], v[11]])
            })
            .collect();
        for w in pos.windows(2) {
            let d: f64 = (0..3).map(|i| (w[1][i] - w[0][i]).powi(2)).sum::<f64>().sqrt();
            sum += d;
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64)
}

fn fmt_check(ok: bool) -> &'static str {
    if ok {
        "PASS"
    } else {
        "FAIL"
    }
}

fn train_one(name: &str, cfg: Config, world: &Path, run: &Path, budget_s: f64, threads: usize) -> Result<()> {
    let mut cfg = cfg;
    if threads > 0 {
        cfg.train.threads = threads;
    }
    cfg.data.root = Some(world.to_owned());
    cfg.data.split_dir = Some(world.join("splits"));
    println!("\n== Training {name} for at most {:.1} min -> {}", budget_s / 60.0, run.display());
    let opts = TrainOptions {
        config: cfg,
        data_root: world.to_owned(),
        split_dir: world.join("splits"),
        out_dir: run.to_owned(),
        resume: false,
        device: tch::Device::Cpu,
        observer: Some(Box::new(TrainProgress::new(true))),
        time_budget_s: Some(budget_s.max(30.0)),
        stop: Some(interrupt_flag()),
        launch: None,
        emulate_world_size: 1,
    };
    let s = train(&opts).with_context(|| format!("training {name}"))?;
    println!("{name}: {} steps in {:.1} min", s.steps, s.seconds / 60.0);
    if s.interrupted {
        let sig = crate::train::stop_signal().map(crate::train::signal_name).unwrap_or("stop signal");
        anyhow::bail!("interrupted ({sig}); the checkpoint in {} is intact", run.display());
    }
    Ok(())
}

pub fn train_and_report(a: &DemoArgs) -> Result<()> {
    let t0 = Instant::now();
    let budget_s = a.minutes * 60.0;
    let out = &a.out;
    let world = out.join("world");

    // 1. The world: KITTI-like camera, held-out drives in the test split.
    let cfg = SynthConfig {
        rig: groco_synth::rig::Preset::Kitti.rig(),
        drives: a.drives,
        frames: a.frames,
        seed: a.seed,
        height_range_m: None,
        pitch_range_deg: None,
        roll_range_deg: None,
        explicit: Default::default(),
        lidar: false,
        stereo: false,
        // The original world for now (its results are the documented ones); a varied demo world
        // waits for measurements.
        drive_params: groco_synth::world::DriveParams {
            style: groco_synth::world::WorldStyle::classic(),
            ..Default::default()
        },
    };
    println!("\n== Synthetic world: {} drives x {} frames (KITTI camera) -> {}", a.drives, a.frames, world.display());
    let total = (a.drives * a.frames) as u64;
    let pb = ProgressBar::new(total);
    pb.set_style(ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} frames").expect("template"));
    let pb2 = pb.clone();
    write_world(&cfg, &world, true, &move |n| pb2.set_position(n))?;
    pb.finish_and_clear();
    println!("world written in {:.1} s", t0.elapsed().as_secs_f64());

    // 2. Training, GroCo then the baseline, sharing what is left of the budget (eval reserve 2 min).
    let groco_cfg = Config::parse(DEMO_TOML, Path::new("configs/demo.toml"))?;
    let base_cfg = Config::parse(DEMO_BASELINE_TOML, Path::new("configs/demo_baseline.toml"))?;
    let runs = [(out.join("groco"), 0.62), (out.join("monodepth2"), 1.0)];
    for (run, _) in &runs {
        if run.exists() {
            refuse_foreign_run(run)?;
            std::fs::remove_dir_all(run).with_context(|| format!("removing the old run {}", run.display()))?;
        }
    }
    let left = |t0: &Instant| budget_s - t0.elapsed().as_secs_f64() - 120.0;
    train_one("GroCo", groco_cfg.clone(), &world, &runs[0].0, left(&t0) * runs[0].1, a.threads)?;
    train_one("monodepth2 baseline", base_cfg.clone(), &world, &runs[1].0, left(&t0) * runs[1].1, a.threads)?;

    // 3. Evaluation on the held-out drives, from the saved checkpoints.
    println!("\n== Evaluation on the held-out test drives");
    let test_split = world.join("splits/test_files.txt");
    let lines = read_split(&test_split)?;
    let ds = Arc::new(KittiDataset::open(&world, lines, val_options(&groco_cfg.data.dataset, GtSource::Dense))?);
    let (groco, _) = load_model(&runs[0].0, tch::Device::Cpu)?;
    let (base, _) = load_model(&runs[1].0, tch::Device::Cpu)?;
    let vo = ValOptions { batch_size: 8, ..ValOptions::default() };
    let rg = validate(&groco, &ds, &vo, |_, _, _| {})?;
    let rb = validate(&base, &ds, &vo, |_, _, _| {})?;
    let true_t = mean_translation_per_frame(&world, &world.join("splits/train_files.txt"));
    write_curves_png(&runs[0].0, &out.join("groco_curves.png"), true_t)?;
    write_curves_png(&runs[1].0, &out.join("monodepth2_curves.png"), true_t)?;
    let n = ds.len();
    let picks: Vec<usize> = (0..4).map(|i| (i * n / 4 + n / 8).min(n - 1)).collect();
    write_prediction_grid(
        &out.join("predictions.png"),
        &ds,
        &picks,
        &[("GroCo", &groco, false), ("md2", &base, true)],
    )?;

    let hardest = hardest_attention_frames(&ds, 4, 0)?;
    if !hardest.is_empty() {
        write_attention_grid(&out.join("attention.png"), &ds, &hardest, &groco)?;
    }
    let transfer = transfer_rows(out, a, &groco, &groco_cfg)?;

    let report = write_report(out, a, &rg, &rb, &transfer, true_t, t0.elapsed().as_secs_f64())?;
    println!("{report}");
    println!("report: {}", out.join("report.md").display());
    Ok(())
}

/// GroCo on a small world it never saw (the transfer protocol's world B, `groco transfer`) and on
/// the real KITTI frame when the samples are there.
fn transfer_rows(out: &Path, a: &DemoArgs, groco: &Model, cfg: &Config) -> Result<Vec<TransferRow>> {
    println!("\n== Transfer: an unseen world of another seed and style, and the real KITTI frame");
    let dir = out.join("transfer");
    let (name, args) = DEFAULT_WORLDS[0];
    let world = dir.join(name);
    let src = generated_world(name, args, &world, 2, a.frames.clamp(3, 20))?;
    let e = WorldEval { out: out.as_ref(), max_images: 0, pictures: 0 };
    let (r, _) = evaluate_world(&e, groco, cfg, name, &world, all_lines(&world)?)?;
    let mut rows = vec![TransferRow::of_report(name, src, &r, None)];
    let data = a.data.clone().unwrap_or_else(groco_core::testing::shared_data);
    if data.join("kitti_object_000114").is_dir() {
        rows.push(real_frame(groco, cfg, &data)?);
    }
    Ok(rows)
}

fn write_report(
    out: &Path,
    a: &DemoArgs,
    rg: &ValReport,
    rb: &ValReport,
    transfer: &[TransferRow],
    true_t: Option<f64>,
    secs: f64,
) -> Result<String> {
    let summary = |run: &str| -> String {
        std::fs::read_to_string(out.join(run).join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .map(|v| format!("{} steps in {:.1} min", v["steps"], v["seconds"].as_f64().unwrap_or(0.0) / 60.0))
            .unwrap_or_else(|| "?".into())
    };
    let g_abs = rg.metric.as_ref().map(|m| m.abs_rel).unwrap_or(f64::NAN);
    let checks = [
        (
            format!("GroCo whole-image scale ratio within 5% of 1: {:.3}", rg.ratio_all),
            (rg.ratio_all - 1.0).abs() <= 0.05,
        ),
        (
            format!("GroCo off-ground scale ratio within 10% of 1: {:.3}", rg.ratio_off_ground),
            (rg.ratio_off_ground - 1.0).abs() <= 0.10,
        ),
        (
            format!(
                "GroCo metric AbsRel at most half the trivial predictor's: {g_abs:.3} vs {:.3} (limit {:.3})",
                rg.trivial_abs_rel,
                rg.trivial_abs_rel / 2.0
            ),
            g_abs <= rg.trivial_abs_rel / 2.0,
        ),
        (
            format!("monodepth2's unscaled ratio far from 1 (outside 0.67..1.5): {:.3}", rb.ratio_all),
            !(0.67..=1.5).contains(&rb.ratio_all),
        ),
    ];
    let mut s = String::new();
    s += "# groco demo report\n\n";
    s += &format!(
        "Synthetic world: {} drives x {} frames (seed {}), KITTI camera (1242x375, 1.65 m); the last 20% of the \
         drives are held out. GroCo: {} ; monodepth2 baseline: {}. Total {:.1} min.\n\n",
        a.drives,
        a.frames,
        a.seed,
        summary("groco"),
        summary("monodepth2"),
        secs / 60.0
    );
    s += &format!(
        "Evaluated on {} held-out frames, dense GT, 1e-3..80 m, prediction resized to the GT size. The held-out \
         drives are few: drives differ a lot (close moving cars above all), so the ratios move by several % with \
         the drives held out and from run to run (docs/results.md, \"How much the demo numbers owe to its two \
         held-out drives\").\n\n",
        rg.images
    );
    let rows = vec![
        ("GroCo".to_string(), rg, false),
        ("GroCo".to_string(), rg, true),
        ("monodepth2".to_string(), rb, false),
        ("monodepth2".to_string(), rb, true),
    ];
    s += &metrics_table(&rows);
    s += &format!(
        "| trivial: ground prior where valid, {} m elsewhere | none | {:.3} | | | | | | | | | {:.3} |\n\n",
        20, rg.trivial_abs_rel, rg.trivial_abs_rel_off_ground
    );
    s += &format!(
        "Scale ratios median(gt)/median(pred), median over images: GroCo {:.3} (std {:.3}), on the ground {:.3}, off the \
         ground {:.3}; monodepth2 {:.3} (std {:.3}). Off-ground pixels: {:.0}% of the valid GT.\n\n",
        rg.ratio_all,
        rg.ratio_std,
        rg.ratio_ground,
        rg.ratio_off_ground,
        rb.ratio_all,
        rb.ratio_std,
        100.0 * rg.off_ground_fraction
    );
    if let Some(att) = &rg.attention {
        s += &format!(
            "GroCo's ground attention (a' > 0.5) against the true ground of the held-out frames: precision {:.3}, \
             recall {:.3}, IoU {:.3}; {:.0}% of the non-ground pixels in the bottom third (close vehicles, curbs, \
             poles) rejected; it covers {:.0}% of the image, the ground {:.0}%.\n\n",
            att.precision,
            att.recall,
            att.iou,
            100.0 * att.near_rejected,
            100.0 * att.coverage,
            100.0 * att.ground_fraction
        );
    }
    if let Some(t) = true_t {
        s += &format!("True mean camera motion per frame in the training drives: {t:.3} m.\n\n");
    }
    if !transfer.is_empty() {
        s += "Transfer (`groco transfer` runs the whole protocol): GroCo on data it never saw —\n\n";
        s += &crate::transfer::table(transfer);
        s += "\n";
        for r in transfer {
            s += &format!("- {}: {}\n", r.name, r.source);
        }
        s += "\n";
    }
    s += "## Checks\n\n";
    for (text, ok) in &checks {
        s += &format!("- {}: {text}\n", fmt_check(*ok));
    }
    if a.minutes < DEFAULT_MINUTES && checks.iter().any(|(_, ok)| !ok) {
        s += &format!(
            "\nThe checks are set for the default budget ({DEFAULT_MINUTES} min on 2 cores, GroCo ~850 steps); \
             with --minutes {} GroCo trained {}, too short for them to be expected to pass.\n",
            a.minutes,
            summary("groco")
        );
    }
    s += "\n## Pictures\n\n";
    s += "- Learning curves: ![GroCo](groco_curves.png) ![monodepth2](monodepth2_curves.png)\n";
    s += "- Held-out frames (image, GT, GroCo depth / attention / error, baseline depth median-scaled / error): ![predictions](predictions.png)\n";
    s += "- GroCo's attention on the held-out frames with the most non-ground near the camera (image, true ground, \
          attention, against the truth: green ground attended, red non-ground attended, blue ground missed): \
          ![attention](attention.png)\n\n";
    s += "Runs: `groco/` and `monodepth2/` (weights.safetensors, log.jsonl, tensorboard/); world: `world/`.\n";
    let path: PathBuf = out.join("report.md");
    groco_core::io::write_atomic(&path, s.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    Ok(s)
}

/// The entries a `groco train` run directory holds (and `*.tmp` of interrupted writes); an earlier
/// demo run is removed only when it holds nothing else, so a user's directory is never deleted.
const RUN_ENTRIES: [&str; 10] = [
    "config.toml",
    "latest.json",
    "log.jsonl",
    "summary.json",
    "weights.safetensors",
    "weights.safetensors.tmp",
    "checkpoints",
    "tensorboard",
    "images",
    ".lock",
];

fn refuse_foreign_run(run: &Path) -> Result<()> {
    let entries = crate::common::dir_entries(run)?;
    let foreign: Vec<&str> =
        entries.iter().map(|(n, _)| n.as_str()).filter(|n| !RUN_ENTRIES.contains(n) && !n.ends_with(".tmp")).collect();
    if !run.join("config.toml").is_file() || !foreign.is_empty() {
        anyhow::bail!(
            "{} is not an earlier demo's training run (no config.toml, or other files: {}); \
             not removing it: choose another --out",
            run.display(),
            foreign.iter().take(5).copied().collect::<Vec<_>>().join(", ")
        );
    }
    Ok(())
}
