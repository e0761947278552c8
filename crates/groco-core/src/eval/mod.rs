//! Depth evaluation: the seven metrics and the KITTI protocols ([`metrics`]), the scale ratios
//! on / off the ground with the trivial reference predictor ([`scale`]), and the ground attention
//! against the true ground ([`attention`]).

pub mod attention;
pub mod metrics;
pub mod scale;
