//! `groco eval --dataset ddad`: a trained model on DDAD cameras in TRI's DGP layout (paper §4.5):
//! the per-camera table of the paper's Table 5 (metric, ≤ 80 m, height 192), the scale ratio and
//! attention per camera. Cameras the data lack images for are warned about and left out.

use anyhow::Context;
use groco_core::ddad::DDAD_EVAL_SIZE;
use groco_core::eval::metrics::EvalOptions;
use groco_train::checkpoint::load_model;
use groco_train::ddad_eval::{camera_details, model_predictor, parse_camera_list, plan_ddad, table5, DdadEvalOptions};
use indicatif::{ProgressBar, ProgressStyle};

use super::shared::Shared;

/// The DDAD part of `groco eval`'s arguments (see `EvalFlags`).
pub struct DdadEval {
    pub shared: Shared,
    /// Camera list (`01,05` or `CAMERA_01`); default the paper's four.
    pub cameras: Option<String>,
}

pub fn run(e: &DdadEval, device: tch::Device) -> anyhow::Result<()> {
    let a = &e.shared;
    let opts = DdadEvalOptions {
        cameras: parse_camera_list(e.cameras.as_deref().unwrap_or("01,05,06,09"))?,
        split: a.split.clone(),
        width: a.width.unwrap_or(DDAD_EVAL_SIZE.0),
        height: a.height.unwrap_or(DDAD_EVAL_SIZE.1),
        eval: EvalOptions {
            min_depth_m: a.min_depth_m,
            max_depth_m: a.max_depth_m,
            median_scaling: a.median_scaling,
            ..EvalOptions::default()
        },
        batch_size: a.batch.max(1),
        max_samples: a.max_images,
        skip_missing_images: true,
    };
    // Cheap checks (index, scenes, cameras, files) before the model is loaded.
    let plan = plan_ddad(&a.data, &opts)?;
    for w in &plan.warnings {
        eprintln!("{w}");
    }
    let (mut model, cfg) =
        load_model(&a.weights, device).with_context(|| format!("loading {}", a.weights.display()))?;
    model.prepare_for_inference();
    println!(
        "groco eval: {} model {} on DDAD {} ({} samples, cameras {}), {}x{}, {} < gt < {} m, {}",
        format!("{:?}", cfg.model.kind).to_lowercase(),
        a.weights.display(),
        a.data.display(),
        plan.samples.len(),
        opts.cameras.join(","),
        opts.width,
        opts.height,
        opts.eval.min_depth_m,
        opts.eval.max_depth_m,
        if opts.eval.median_scaling { "median scaling" } else { "no scaling (metric)" }
    );
    let pb = ProgressBar::new(plan.images() as u64).with_style(
        ProgressStyle::with_template("eval ddad [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let report = plan.run(model_predictor(&model), |done, _| pb.set_position(done as u64))?;
    pb.finish_and_clear();
    println!("{}", table5(&report.cameras));
    print!("{}", camera_details(&report.cameras));
    if let Some(p) = &a.json {
        groco_core::io::write_atomic(p, report.to_json().as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}
