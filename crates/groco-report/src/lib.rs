//! groco-report: what training reports are drawn and logged with — line charts and picture grids
//! rendered to RGB images ([`plot`]) and TensorBoard event files ([`tensorboard`]). Tensor-free.

pub mod plot;
pub mod tensorboard;
