//! `groco curves`: the learning curves of a run directory as one PNG (scale ratios whole / off the
//! ground, validation AbsRel, pose |t| and θ, training loss), as the demo report draws them.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use groco_train::report::write_curves_png;

#[derive(Args)]
pub struct CurvesArgs {
    /// A run directory written by `groco train` (its log.jsonl).
    #[arg(long)]
    pub run: PathBuf,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// The true mean camera translation per frame (m), drawn as a reference line on the |t| chart.
    #[arg(long)]
    pub true_t: Option<f64>,
}

pub fn run(a: CurvesArgs) -> anyhow::Result<()> {
    let c = write_curves_png(&a.run, &a.out, a.true_t).with_context(|| format!("curves of {}", a.run.display()))?;
    println!("{}: {} training points, {} validation points", a.out.display(), c.loss.len(), c.val_ratio.len());
    Ok(())
}
