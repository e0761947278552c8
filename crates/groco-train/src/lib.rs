//! groco-train: GroCo training on top of groco-nn's networks and losses.
//!
//! `model` (networks + the loss of one step), `adam` (checkpointable Adam), `trainer` (the loop,
//! stop request, time budget), `checkpoint` (atomic run directories), `validate` (metric /
//! scale-ratio validation incl. off-ground pixels and the trivial reference predictor), `logs`
//! (JSONL and TensorBoard), `config` (the TOML configuration).
//!
//! The crate prints nothing: messages go through the `log` crate (the binary installs a logger),
//! training progress through [`trainer::TrainObserver`].

pub mod adam;
pub mod checkpoint;
pub mod config;
pub mod ddad_eval;
pub mod distributed;
pub mod logs;
pub mod model;
pub mod report;
pub mod trainer;
pub mod validate;

pub use config::Config;
pub use model::Model;
pub use trainer::{train, train_from, StepReport, TrainObserver, TrainOptions, TrainSummary};
