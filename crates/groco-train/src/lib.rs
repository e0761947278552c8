//! groco-train: GroCo training on top of groco-nn's networks and losses.
//!
//! `model` (networks + the loss of one step), `adam` (checkpointable Adam), `trainer` (the loop,
//! Ctrl-C, budget), `checkpoint` (atomic run directories), `validate` (metric / scale-ratio
//! validation incl. off-ground pixels and the trivial reference predictor), `logs` (JSONL and
//! TensorBoard), `config` (the TOML configuration).

pub mod adam;
pub mod checkpoint;
pub mod config;
pub mod ddad_eval;
pub mod logs;
pub mod model;
pub mod report;
pub mod trainer;
pub mod validate;

pub use config::Config;
pub use model::Model;
pub use trainer::{train, TrainOptions, TrainSummary};
