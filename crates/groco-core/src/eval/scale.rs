//! What a metric-depth claim needs beyond the seven metrics: the scale ratio median(gt)/median(pred)
//! over the image and separately on and off the ground (off the ground the fusion cannot copy the
//! prior), the median-scaled metrics (structure whatever the scale) and the trivial predictor
//! "ground prior where valid, a constant elsewhere" that any trained model must beat.

use super::metrics::{compute_depth_metrics, median_in_place, DepthMetrics};
use crate::geometry::DepthMap;

/// Fewest valid pixels for an image (or its on / off-ground part) to give a ratio.
pub const MIN_PIXELS: usize = 10;

/// How a prediction is compared with its GT.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleOptions {
    /// GT pixels count when `min_depth_m < gt < max_depth_m`; predictions are clamped to it.
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// A GT pixel is "on the ground" when the prior is valid there and within this relative
    /// difference of the GT.
    pub ground_tolerance: f64,
    /// The trivial predictor's depth where the prior is not valid.
    pub trivial_constant_m: f64,
}

/// One image's comparison (prediction and prior already at the GT size).
#[derive(Clone, Debug, PartialEq)]
pub struct ImageScale {
    /// No scaling (metric).
    pub metric: DepthMetrics,
    /// Median-scaled by `ratio_all`.
    pub scaled: DepthMetrics,
    /// median(gt)/median(pred): whole image, off the ground, on the ground (NaN under
    /// [`MIN_PIXELS`]).
    pub ratio_all: f64,
    pub ratio_off: f64,
    pub ratio_ground: f64,
    /// Metric AbsRel off the ground.
    pub abs_rel_off: f64,
    /// The trivial predictor's AbsRel, whole image and off the ground.
    pub trivial: f64,
    pub trivial_off: f64,
    /// Fraction of the valid GT pixels that are off the ground.
    pub off_fraction: f64,
}

fn median(v: &mut [f64]) -> f64 {
    median_in_place(v).unwrap_or(f64::NAN)
}

/// The ratio median(gt)/median(pred) (NaN under [`MIN_PIXELS`] pixels).
pub fn scale_ratio(gt: &[f64], pred: &[f64]) -> f64 {
    if gt.len() < MIN_PIXELS {
        f64::NAN
    } else {
        median(&mut gt.to_vec()) / median(&mut pred.to_vec())
    }
}

/// Mean absolute relative error `mean(|gt − pred| / gt)` (NaN when empty).
pub fn abs_rel(gt: &[f64], pred: &[f64]) -> f64 {
    if gt.is_empty() {
        return f64::NAN;
    }
    gt.iter().zip(pred).map(|(g, p)| (g - p).abs() / g).sum::<f64>() / gt.len() as f64
}

/// The trivial predictor at one pixel: the prior where it is valid, else `constant_m`.
pub fn trivial_depth_m(ground_m: f64, constant_m: f64) -> f64 {
    if ground_m > 0.0 {
        ground_m
    } else {
        constant_m
    }
}

/// Compares one prediction with its GT; `ground` is the prior, all three at the GT size. `None`
/// when fewer than [`MIN_PIXELS`] GT pixels are valid.
pub fn image_scale(gt: &DepthMap, pred: &DepthMap, ground: &DepthMap, o: &ScaleOptions) -> Option<ImageScale> {
    let mut g_all = Vec::new();
    let mut p_all = Vec::new();
    let mut triv = Vec::new();
    let mut off = Vec::new();
    for i in 0..gt.data_m.len() {
        let g = gt.data_m[i] as f64;
        if !(g > o.min_depth_m && g < o.max_depth_m) {
            continue;
        }
        let p = (pred.data_m[i] as f64).clamp(o.min_depth_m, o.max_depth_m);
        let gr = ground.data_m[i] as f64;
        let on_ground = gr > 0.0 && ((gr - g).abs() / g) <= o.ground_tolerance;
        g_all.push(g);
        p_all.push(p);
        triv.push(trivial_depth_m(gr, o.trivial_constant_m).clamp(o.min_depth_m, o.max_depth_m));
        off.push(!on_ground);
    }
    if g_all.len() < MIN_PIXELS {
        return None;
    }
    let metric = compute_depth_metrics(&g_all, &p_all).ok()?;
    let ratio_all = median(&mut g_all.clone()) / median(&mut p_all.clone());
    let scaled_pred: Vec<f64> = p_all.iter().map(|p| (p * ratio_all).clamp(o.min_depth_m, o.max_depth_m)).collect();
    let scaled = compute_depth_metrics(&g_all, &scaled_pred).ok()?;
    let pick = |want_off: bool, v: &[f64]| -> Vec<f64> {
        v.iter().zip(&off).filter(|(_, &o)| o == want_off).map(|(x, _)| *x).collect()
    };
    let (g_off, p_off, t_off) = (pick(true, &g_all), pick(true, &p_all), pick(true, &triv));
    let (g_on, p_on) = (pick(false, &g_all), pick(false, &p_all));
    Some(ImageScale {
        metric,
        scaled,
        ratio_all,
        ratio_off: scale_ratio(&g_off, &p_off),
        ratio_ground: scale_ratio(&g_on, &p_on),
        abs_rel_off: abs_rel(&g_off, &p_off),
        trivial: abs_rel(&g_all, &triv),
        trivial_off: abs_rel(&g_off, &t_off),
        off_fraction: g_off.len() as f64 / g_all.len() as f64,
    })
}

/// Mean of the finite values (NaN when none).
pub fn mean_finite(v: impl IntoIterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v.into_iter().filter(|x| x.is_finite()) {
        s += x;
        n += 1;
    }
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// Median of the finite values (NaN when none).
pub fn median_finite(v: impl IntoIterator<Item = f64>) -> f64 {
    let mut x: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
    median(&mut x)
}

#[cfg(test)]
mod tests {
    use super::*;

    const O: ScaleOptions =
        ScaleOptions { min_depth_m: 1e-3, max_depth_m: 80.0, ground_tolerance: 0.05, trivial_constant_m: 20.0 };

    #[test]
    fn ratios_on_and_off_the_ground_are_known_values() {
        // 40 pixels: the top 20 off the ground (no prior) at 30 m, the bottom 20 on the ground
        // (prior = GT) at 8 m; the prediction is half the GT off the ground, exact on it.
        let gt = DepthMap::from_vec(8, 5, (0..40).map(|i| if i < 20 { 30.0 } else { 8.0 }).collect());
        let ground = DepthMap::from_vec(8, 5, (0..40).map(|i| if i < 20 { 0.0 } else { 8.0 }).collect());
        let pred = DepthMap::from_vec(8, 5, (0..40).map(|i| if i < 20 { 15.0 } else { 8.0 }).collect());
        let s = image_scale(&gt, &pred, &ground, &O).unwrap();
        assert_eq!((s.ratio_off, s.ratio_ground), (2.0, 1.0));
        assert_eq!(s.off_fraction, 0.5);
        assert!((s.abs_rel_off - 0.5).abs() < 1e-12);
        // Trivial: exact on the ground, 20 m for 30 m off it.
        assert!((s.trivial_off - 1.0 / 3.0).abs() < 1e-12 && (s.trivial - 1.0 / 6.0).abs() < 1e-12);
        // Too few pixels: no comparison; ratio of too few: NaN.
        let tiny = DepthMap::from_vec(3, 3, vec![5.0; 9]);
        assert!(image_scale(&tiny, &tiny, &tiny, &O).is_none());
        assert!(scale_ratio(&[1.0; 9], &[1.0; 9]).is_nan());
    }

    #[test]
    fn finite_aggregates_skip_nan() {
        assert_eq!(mean_finite([1.0, f64::NAN, 3.0]), 2.0);
        assert_eq!(median_finite([f64::NAN, 5.0, 1.0, 3.0]), 3.0);
        assert!(mean_finite([f64::NAN]).is_nan() && median_finite([]).is_nan());
        assert_eq!(trivial_depth_m(0.0, 20.0), 20.0);
        assert_eq!(trivial_depth_m(7.5, 20.0), 7.5);
    }
}
