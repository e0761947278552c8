//! Validation on frames with ground truth, during training and in the demo report.
//!
//! Besides the usual metrics it reports what a metric-depth claim needs
//! ([`groco_core::eval::scale`]): the scale ratios over the image and on / off the ground, the
//! median-scaled metrics and the trivial predictor "ground prior where valid, a constant elsewhere".

use std::sync::Arc;

use groco_core::dataset::{epoch_order, KittiDataset, Loader};
use groco_core::eval::attention::{AttentionCounts, AttentionScores};
use groco_core::eval::metrics::DepthMetrics;
use groco_core::eval::scale::{image_scale, mean_finite, median_finite, ImageScale, ScaleOptions};
use groco_core::kitti::SplitLine;
use groco_core::DepthMap;
use groco_nn::depth_net::{DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
use serde::Serialize;
use tch::Tensor;

use crate::model::{Model, ModelBatch, ModelError};

/// Errors of a validation pass.
#[derive(Debug, thiserror::Error)]
pub enum ValidateError {
    #[error(transparent)]
    Data(#[from] groco_core::dataset::DatasetError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("validation: {0}")]
    Other(String),
}

/// How the prediction is compared with the GT.
#[derive(Clone, Debug, Serialize)]
pub struct ValOptions {
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// A GT pixel is "on the ground" when the ground prior is valid there and within this relative
    /// difference of the GT.
    pub ground_tolerance: f64,
    pub trivial_constant_m: f64,
    pub batch_size: usize,
    /// Use at most this many lines (0 = all).
    pub max_images: usize,
}

impl Default for ValOptions {
    fn default() -> Self {
        ValOptions {
            min_depth_m: 1e-3,
            max_depth_m: 80.0,
            ground_tolerance: 0.05,
            trivial_constant_m: 20.0,
            batch_size: 4,
            max_images: 0,
        }
    }
}

/// Means over images of the metrics and medians over images of the scale ratios.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ValReport {
    pub images: usize,
    /// No scaling (metric).
    pub metric: Option<DepthMetrics>,
    /// Each image median-scaled.
    pub median_scaled: Option<DepthMetrics>,
    /// Median over images of median(gt)/median(pred): whole image, off the ground, on the ground.
    pub ratio_all: f64,
    pub ratio_off_ground: f64,
    pub ratio_ground: f64,
    /// Std of the whole-image ratio over images.
    pub ratio_std: f64,
    /// Metric AbsRel on the off-ground pixels only.
    pub abs_rel_off_ground: f64,
    /// The trivial predictor's metric AbsRel (whole image) and off the ground.
    pub trivial_abs_rel: f64,
    pub trivial_abs_rel_off_ground: f64,
    /// Mean attention α' over the image and its coverage of the valid ground prior.
    pub mean_attention: f64,
    /// Fraction of GT pixels that are off the ground.
    pub off_ground_fraction: f64,
    /// The attention against the true ground, pooled over the frames with a class map
    /// ([`groco_core::eval::attention`]); `None` without class maps or attention.
    pub attention: Option<AttentionScores>,
    /// Frames that had a class map.
    pub attention_images: usize,
}

/// The per-image comparison of [`ValOptions`]' depth range, ground tolerance and trivial constant.
fn image_vals(gt: &DepthMap, pred: &DepthMap, ground: &DepthMap, o: &ValOptions) -> Option<ImageScale> {
    let opts = ScaleOptions {
        min_depth_m: o.min_depth_m,
        max_depth_m: o.max_depth_m,
        ground_tolerance: o.ground_tolerance,
        trivial_constant_m: o.trivial_constant_m,
    };
    image_scale(gt, pred, ground, &opts)
}

/// One evaluated frame as [`predict_split`] hands it over.
pub struct Prediction<'a> {
    /// Position of the line in the dataset.
    pub index: usize,
    pub line: &'a SplitLine,
    /// The fused, clipped prediction at network size, `[1, H, W]` (CPU).
    pub depth_net: &'a Tensor,
    /// The masked attention α' at network size, `[1, H, W]` (GroCo models).
    pub attention_net: Option<&'a Tensor>,
    /// The prediction resized (bilinear, pixel-centre) to the GT size.
    pub depth_gt_res: DepthMap,
    /// The ground prior at network size.
    pub ground_net: DepthMap,
    /// The ground prior resized (nearest) to the GT size.
    pub ground_gt_res: DepthMap,
    /// The ground truth (native size, or rotated and cropped with an evaluation rotation).
    pub gt: &'a DepthMap,
    /// The true ground at network size (1 = ground), where the data has class maps.
    pub ground_mask_net: Option<&'a [u8]>,
}

/// Runs the model over the first `max_images` lines of `dataset` (0 = all; the dataset must load
/// GT), in batches of `batch_size`, and calls `on_prediction` for every frame in order.
pub fn predict_split(
    model: &Model,
    dataset: &Arc<KittiDataset>,
    batch_size: usize,
    max_images: usize,
    mut on_prediction: impl FnMut(Prediction<'_>) -> Result<(), ValidateError>,
) -> Result<(), ValidateError> {
    let n = if max_images > 0 { dataset.len().min(max_images) } else { dataset.len() };
    let order: Vec<usize> = epoch_order(dataset.len(), 0, 0, false).into_iter().take(n).collect();
    let offsets = dataset.options().frame_offsets.clone();
    let loader = Loader::new(Arc::clone(dataset), order, batch_size.max(1), false, 1, 2, |_| 0)?;
    for batch in loader {
        let batch = batch?;
        let mb = ModelBatch::from_batch(&batch, &offsets, model.device())?;
        let t0 = offsets.iter().position(|&o| o == 0).unwrap_or(0);
        let (pred, att) = model.predict(&mb.images[t0], &mb.ground_m, DEFAULT_MIN_DEPTH_M, DEFAULT_MAX_DEPTH_M)?;
        let pred = pred.to_device(tch::Device::Cpu);
        let att = att.map(|a| a.to_device(tch::Device::Cpu));
        for b in 0..batch.batch_size {
            let p_b = pred.get(b as i64);
            let a_b = att.as_ref().map(|a| a.get(b as i64));
            let Some(gt) = &batch.gt[b] else {
                return Err(ValidateError::Other(format!("no GT for split line {}", batch.lines[b])));
            };
            let pred_map = groco_nn::tensor_to_depth_map(&p_b).map_err(|e| ValidateError::Other(e.to_string()))?;
            let (h, w) = (batch.height, batch.width);
            let ground_net = DepthMap::from_vec(w, h, batch.ground_m[b * h * w..(b + 1) * h * w].to_vec());
            let ground_gt_res = ground_net.resized_nearest(gt.width, gt.height);
            on_prediction(Prediction {
                index: batch.indices[b],
                line: &batch.lines[b],
                depth_net: &p_b,
                attention_net: a_b.as_ref(),
                depth_gt_res: pred_map.resized_bilinear(gt.width, gt.height),
                ground_net,
                ground_gt_res,
                gt,
                ground_mask_net: batch.ground_mask[b].as_deref(),
            })?;
        }
    }
    Ok(())
}

/// Accumulates the [`ValReport`] of a split frame by frame.
#[derive(Default)]
pub struct ValAccumulator {
    vals: Vec<ImageScale>,
    att_sum: f64,
    att_n: usize,
    att_counts: AttentionCounts,
    att_masked: usize,
}

impl ValAccumulator {
    /// Adds one frame (frames with fewer than 10 valid GT pixels are skipped).
    pub fn add(&mut self, p: &Prediction<'_>, opts: &ValOptions) {
        if let Some(a) = p.attention_net {
            self.att_sum += a.mean(tch::Kind::Float).double_value(&[]);
            self.att_n += 1;
            if let (Some(mask), Ok(map)) = (p.ground_mask_net, groco_nn::tensor_to_depth_map(a)) {
                if let Some(c) = AttentionCounts::of_image(&map.data_m, mask, map.width, map.height) {
                    self.att_counts.add(&c);
                    self.att_masked += 1;
                }
            }
        }
        if let Some(v) = image_vals(p.gt, &p.depth_gt_res, &p.ground_gt_res, opts) {
            self.vals.push(v);
        }
    }

    /// Means over images of the metrics and medians over images of the ratios.
    pub fn finish(self) -> ValReport {
        let vals = self.vals;
        if vals.is_empty() {
            return ValReport::default();
        }
        let metric = DepthMetrics::mean(&vals.iter().map(|v| v.metric.clone()).collect::<Vec<_>>()).ok();
        let median_scaled = DepthMetrics::mean(&vals.iter().map(|v| v.scaled.clone()).collect::<Vec<_>>()).ok();
        let ratios: Vec<f64> = vals.iter().map(|v| v.ratio_all).collect();
        let rm = mean_finite(ratios.iter().copied());
        let ratio_std = (mean_finite(ratios.iter().map(|r| (r - rm) * (r - rm)))).sqrt();
        ValReport {
            images: vals.len(),
            metric,
            median_scaled,
            ratio_all: median_finite(vals.iter().map(|v| v.ratio_all)),
            ratio_off_ground: median_finite(vals.iter().map(|v| v.ratio_off)),
            ratio_ground: median_finite(vals.iter().map(|v| v.ratio_ground)),
            ratio_std,
            abs_rel_off_ground: mean_finite(vals.iter().map(|v| v.abs_rel_off)),
            trivial_abs_rel: mean_finite(vals.iter().map(|v| v.trivial)),
            trivial_abs_rel_off_ground: mean_finite(vals.iter().map(|v| v.trivial_off)),
            mean_attention: if self.att_n > 0 { self.att_sum / self.att_n as f64 } else { f64::NAN },
            off_ground_fraction: mean_finite(vals.iter().map(|v| v.off_fraction)),
            attention: (self.att_masked > 0).then(|| self.att_counts.scores()),
            attention_images: self.att_masked,
        }
    }
}

/// Runs the model over `dataset` (which must load GT) and aggregates a [`ValReport`].
/// `on_image` sees every (line index, prediction at network size, attention) for saving pictures.
pub fn validate(
    model: &Model,
    dataset: &Arc<KittiDataset>,
    opts: &ValOptions,
    mut on_image: impl FnMut(usize, &Tensor, Option<&Tensor>),
) -> Result<ValReport, ValidateError> {
    let mut acc = ValAccumulator::default();
    predict_split(model, dataset, opts.batch_size, opts.max_images, |p| {
        on_image(p.index, p.depth_net, p.attention_net);
        acc.add(&p, opts);
        Ok(())
    })?;
    Ok(acc.finish())
}

impl ValReport {
    /// One line for the progress log.
    pub fn summary_line(&self) -> String {
        let m = self.metric.as_ref().map(|m| m.abs_rel).unwrap_or(f64::NAN);
        let s = self.median_scaled.as_ref().map(|m| m.abs_rel).unwrap_or(f64::NAN);
        let attention = match &self.attention {
            Some(a) => {
                format!(" attention IoU={:.3} precision={:.3} near rejected={:.3}", a.iou, a.precision, a.near_rejected)
            }
            None => String::new(),
        };
        format!(
            "val n={} abs_rel={m:.3} (trivial {:.3}) med-scaled abs_rel={s:.3} ratio={:.3} off-ground ratio={:.3} ground ratio={:.3}{attention}",
            self.images, self.trivial_abs_rel, self.ratio_all, self.ratio_off_ground, self.ratio_ground
        )
    }
}
