//! Depth evaluation: the seven metrics and the KITTI protocols ([`metrics`]), and the scale
//! ratios on / off the ground with the trivial reference predictor ([`scale`]).

pub mod metrics;
pub mod scale;
