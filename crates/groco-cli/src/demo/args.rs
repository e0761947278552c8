//! `groco demo`'s arguments and default budget.

use std::path::PathBuf;

use clap::Args;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// The real reference samples (default: $GROCO_SHARED_DATA, else an install's share/groco/data,
    /// else the repository's data/ folder); part 1 is skipped when they are absent.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Wall-clock budget of the whole demo in minutes (world + both trainings + evaluation; a
    /// finite number above 0).
    #[arg(long, default_value_t = DEFAULT_MINUTES, value_parser = crate::common::positive_f64, allow_negative_numbers = true)]
    pub minutes: f64,
    /// Synthetic drives (the last 20% are the held-out test drives) and frames per drive.
    #[arg(long, default_value_t = 10, value_parser = crate::common::positive_usize)]
    pub drives: usize,
    #[arg(long, default_value_t = 50, value_parser = crate::common::positive_usize)]
    pub frames: usize,
    /// World seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// libtorch threads (0 = default).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write into a non-empty --out that holds something other than an earlier demo.
    #[arg(long)]
    pub force: bool,
}

/// The demo's default budget (minutes): what its report's checks are set for on 2 cores.
pub const DEFAULT_MINUTES: f64 = 25.0;
