//! Depth-evaluation metrics (Monodepth2's `compute_errors`) and the KITTI evaluation protocol, with
//! the semantics of Monodepth2's / GroCo's `evaluate_depth.py`.
//!
//! Per image ([`evaluate_image`]):
//! 1. the prediction is resized to the GT size, bilinearly with OpenCV pixel-centre semantics
//!    ([`DepthMap::resized_bilinear`]; GroCo resizes **depth**, not disparity);
//! 2. mask: [`GtMask::Range`] `min_depth < gt < max_depth` (the `eigen` protocol, the default) or
//!    [`GtMask::Positive`] `gt > 0` (`eigen_benchmark` / improved GT: no cap on the GT), optionally
//!    intersected with the Garg crop ([`garg_crop_mask`]);
//! 3. optional median scaling `pred *= median(gt_masked) / median(pred_masked)` (NumPy median);
//! 4. `pred` clamped to `[min_depth, max_depth]`;
//! 5. the seven metrics of [`compute_depth_metrics`].
//!
//! Over a split ([`summarize`], [`Evaluator`]): the **mean over images** of the per-image
//! metrics, and with median scaling Monodepth2's ratio report, `med = median(ratios)` and
//! `std = np.std(ratios / med)` (population std).
//!
//! Numerics: the maps are `f32` (as in the Python code) but everything after masking is done in
//! `f64` (Python does the medians, metrics and means in `float32`); results agree with NumPy to
//! ~1e-6 relative. The mask comparisons are done in `f32` against `min_depth as f32` /
//! `max_depth as f32`, which is what NumPy does for a `float32` array compared with a Python float,
//! so a GT value exactly equal to a bound is excluded exactly as in NumPy.
//!
//! Printing: [`DepthMetrics::monodepth2_table`] (also `Display`) reproduces Monodepth2's two
//! lines byte for byte (`"{:>8} | "` header, `"&{: 8.3f}  "` values, `\\` — pastes into LaTeX);
//! [`DepthMetrics::to_markdown`] / [`markdown_table`] give a Markdown table with 3 decimals.

use std::borrow::Cow;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::geometry::depth_map::DepthMap;

/// Column order of the printed metrics, as in Monodepth2.
pub const COLUMN_NAMES: [&str; 7] = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"];

/// Garg et al. crop as fractions of the GT size: `[row0, row1, col0, col1]` (Monodepth2 constants).
pub const GARG_CROP_FRACTIONS: [f64; 4] = [0.40810811, 0.99189189, 0.03594771, 0.96405229];

/// Errors of the evaluation. Nothing here panics on bad input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error("metrics: gt has {gt} values but pred has {pred}; the inputs must be paired")]
    LengthMismatch { gt: usize, pred: usize },
    #[error("metrics: no value to compute the metrics over")]
    Empty,
    #[error("metrics: {which}[{index}] = {value}; depths given to the metrics must be finite and > 0")]
    InvalidDepth { which: &'static str, index: usize, value: f64 },
    #[error("{which} map claims {width}x{height} but holds {len} values")]
    MalformedMap { which: &'static str, width: usize, height: usize, len: usize },
    #[error("prediction is {width}x{height}: an empty map cannot be resized to the GT size {gt_width}x{gt_height}")]
    EmptyPrediction { width: usize, height: usize, gt_width: usize, gt_height: usize },
    #[error("no valid pixel: the {width}x{height} GT has no value with {mask}")]
    NoValidPixel { width: usize, height: usize, mask: String },
    #[error("the prediction (resized to the GT size) is NaN at pixel u={u}, v={v}")]
    NanPrediction { u: usize, v: usize },
    #[error("median scaling: median(gt) = {gt_median}, median(pred) = {pred_median} give no finite positive ratio")]
    DegenerateRatio { gt_median: f64, pred_median: f64 },
    #[error("invalid evaluation options: {0}")]
    InvalidOptions(String),
    #[error("no image was evaluated")]
    NoImages,
    #[error("{with_ratio} of {images} images have a median-scaling ratio; all or none must have one")]
    MixedScaling { with_ratio: usize, images: usize },
    #[error("image {index} ({name}): {source}")]
    InImage {
        index: usize,
        name: String,
        #[source]
        source: Box<MetricsError>,
    },
}

impl MetricsError {
    /// Wraps the error with the image's 0-based index in the test list and its name.
    pub fn in_image(self, index: usize, name: impl Into<String>) -> Self {
        MetricsError::InImage { index, name: name.into(), source: Box::new(self) }
    }
}

/// The seven standard depth metrics (Monodepth2's `compute_errors`), in [`COLUMN_NAMES`] order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse: f64,
    pub rmse_log: f64,
    pub a1: f64,
    pub a2: f64,
    pub a3: f64,
}

/// Monodepth2's `compute_errors` on paired, already masked and clamped depths (metres):
///
/// ```text
/// thresh = max(gt/pred, pred/gt);  a_k = mean(thresh < 1.25^k)
/// rmse = sqrt(mean((gt-pred)^2));  rmse_log = sqrt(mean((ln gt - ln pred)^2))
/// abs_rel = mean(|gt-pred|/gt);    sq_rel = mean((gt-pred)^2/gt)
/// ```
///
/// Sums are accumulated in `f64`. Errors (instead of NumPy's NaN/inf) on unequal lengths, empty
/// input, or any value that is not finite and > 0.
pub fn compute_depth_metrics(gt: &[f64], pred: &[f64]) -> Result<DepthMetrics, MetricsError> {
    if gt.len() != pred.len() {
        return Err(MetricsError::LengthMismatch { gt: gt.len(), pred: pred.len() });
    }
    if gt.is_empty() {
        return Err(MetricsError::Empty);
    }
    let (t1, t2, t3) = (1.25_f64, 1.25_f64 * 1.25, 1.25_f64 * 1.25 * 1.25);
    let (mut abs_rel, mut sq_rel, mut se, mut sle) = (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
    let (mut n1, mut n2, mut n3) = (0_usize, 0_usize, 0_usize);
    for (index, (&g, &p)) in gt.iter().zip(pred).enumerate() {
        if !(g.is_finite() && g > 0.0) {
            return Err(MetricsError::InvalidDepth { which: "gt", index, value: g });
        }
        if !(p.is_finite() && p > 0.0) {
            return Err(MetricsError::InvalidDepth { which: "pred", index, value: p });
        }
        let thresh = (g / p).max(p / g);
        n1 += (thresh < t1) as usize;
        n2 += (thresh < t2) as usize;
        n3 += (thresh < t3) as usize;
        let d = g - p;
        abs_rel += d.abs() / g;
        sq_rel += d * d / g;
        se += d * d;
        let dl = g.ln() - p.ln();
        sle += dl * dl;
    }
    let n = gt.len() as f64;
    Ok(DepthMetrics {
        abs_rel: abs_rel / n,
        sq_rel: sq_rel / n,
        rmse: (se / n).sqrt(),
        rmse_log: (sle / n).sqrt(),
        a1: n1 as f64 / n,
        a2: n2 as f64 / n,
        a3: n3 as f64 / n,
    })
}

impl DepthMetrics {
    /// The values in [`COLUMN_NAMES`] order.
    pub fn to_array(&self) -> [f64; 7] {
        [self.abs_rel, self.sq_rel, self.rmse, self.rmse_log, self.a1, self.a2, self.a3]
    }

    /// Inverse of [`DepthMetrics::to_array`].
    pub fn from_array(v: [f64; 7]) -> Self {
        Self { abs_rel: v[0], sq_rel: v[1], rmse: v[2], rmse_log: v[3], a1: v[4], a2: v[5], a3: v[6] }
    }

    /// Column-wise arithmetic mean (Monodepth2 `np.array(errors).mean(0)`); error when empty.
    pub fn mean(items: &[DepthMetrics]) -> Result<DepthMetrics, MetricsError> {
        if items.is_empty() {
            return Err(MetricsError::NoImages);
        }
        let mut acc = [0.0_f64; 7];
        for m in items {
            for (a, v) in acc.iter_mut().zip(m.to_array()) {
                *a += v;
            }
        }
        let n = items.len() as f64;
        Ok(Self::from_array(acc.map(|a| a / n)))
    }

    /// Monodepth2's printed table, byte for byte (without its leading blank line):
    ///
    /// ```text
    ///    abs_rel |   sq_rel |     rmse | rmse_log |       a1 |       a2 |       a3 |
    /// &   0.115  &   0.903  &   4.863  &   0.193  &   0.877  &   0.959  &   0.981  \\
    /// ```
    ///
    /// (header `"  " + "{:>8} | "×7`, values `"&{: 8.3f}  "×7 + "\\"`; both lines end without `\n`
    /// except the first.)
    pub fn monodepth2_table(&self) -> String {
        let mut s = String::from("  ");
        for name in COLUMN_NAMES {
            s.push_str(&format!("{name:>8} | "));
        }
        s.push('\n');
        for v in self.to_array() {
            s.push('&');
            s.push_str(&py_space_fixed(v, 8, 3));
            s.push_str("  ");
        }
        s.push_str("\\\\");
        s
    }

    /// A one-row Markdown table, values with 3 decimals:
    ///
    /// ```text
    /// | abs_rel | sq_rel | rmse | rmse_log | a1 | a2 | a3 |
    /// |---:|---:|---:|---:|---:|---:|---:|
    /// | 0.115 | 0.903 | 4.863 | 0.193 | 0.877 | 0.959 | 0.981 |
    /// ```
    pub fn to_markdown(&self) -> String {
        let mut s = format!("| {} |\n|", COLUMN_NAMES.join(" | "));
        s.push_str(&"---:|".repeat(7));
        s.push('\n');
        s.push_str(&markdown_row(None, self));
        s
    }
}

/// Monodepth2's table, see [`DepthMetrics::monodepth2_table`].
impl fmt::Display for DepthMetrics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.monodepth2_table())
    }
}

/// A Markdown table with one labelled row per entry (e.g. methods or cameras), 3 decimals; the
/// first column's header is `label_header`.
pub fn markdown_table(label_header: &str, rows: &[(&str, &DepthMetrics)]) -> String {
    let mut s = format!("| {} | {} |\n|---|", label_header, COLUMN_NAMES.join(" | "));
    s.push_str(&"---:|".repeat(7));
    s.push('\n');
    for (label, m) in rows {
        s.push_str(&markdown_row(Some(label), m));
    }
    s
}

fn markdown_row(label: Option<&str>, m: &DepthMetrics) -> String {
    let mut s = String::from("|");
    if let Some(label) = label {
        s.push_str(&format!(" {label} |"));
    }
    for v in m.to_array() {
        s.push_str(&format!(" {v:.3} |"));
    }
    s.push('\n');
    s
}

/// Python's `"{: W.Pf}"`: a space in place of the sign for non-negative numbers, right-aligned to
/// `width`.
fn py_space_fixed(v: f64, width: usize, prec: usize) -> String {
    let body = if v.is_nan() { "nan".to_string() } else { format!("{v:.prec$}") };
    let signed = if body.starts_with('-') { body } else { format!(" {body}") };
    format!("{signed:>width$}")
}

/// Which GT pixels are valid (before the optional Garg crop).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GtMask {
    /// `min_depth < gt < max_depth` (Monodepth2 `eigen`; the default).
    #[default]
    Range,
    /// `gt > 0` only (and finite): GroCo's `eigen_benchmark` / improved-GT protocol, no 80 m cap
    /// on the GT (the prediction is still clamped to `[min_depth, max_depth]`).
    Positive,
}

impl FromStr for GtMask {
    type Err = MetricsError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "range" => Ok(GtMask::Range),
            "positive" => Ok(GtMask::Positive),
            other => Err(MetricsError::InvalidOptions(format!(
                "unknown GT mask {other:?} (expected \"range\" or \"positive\")"
            ))),
        }
    }
}

impl fmt::Display for GtMask {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            GtMask::Range => "range",
            GtMask::Positive => "positive",
        })
    }
}

/// Evaluation protocol options; `Default` = `1e-3 < gt < 80`, no crop, no median scaling.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalOptions {
    /// Lower GT bound of [`GtMask::Range`] and lower clamp of the prediction (m). Default 1e-3.
    #[serde(rename = "min_depth")]
    pub min_depth_m: f64,
    /// Upper GT bound of [`GtMask::Range`] and upper clamp of the prediction (m). Default 80.
    #[serde(rename = "max_depth")]
    pub max_depth_m: f64,
    /// GT validity rule. Default [`GtMask::Range`].
    pub gt_mask: GtMask,
    /// Intersect the mask with the Garg crop ([`garg_crop_mask`]). Default false.
    pub eigen_crop: bool,
    /// Per-image median scaling (`--enable_median_scaling`). Default false (metric evaluation).
    pub median_scaling: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self { min_depth_m: 1e-3, max_depth_m: 80.0, gt_mask: GtMask::Range, eigen_crop: false, median_scaling: false }
    }
}

impl EvalOptions {
    /// Monodepth2 `eigen` (raw LiDAR GT, 697 images): `1e-3 < gt < 80` and the Garg crop.
    pub fn eigen() -> Self {
        Self { gt_mask: GtMask::Range, eigen_crop: true, ..Self::default() }
    }

    /// GroCo's default `eigen_benchmark` (improved GT, 652 images): `gt > 0`, no crop.
    pub fn eigen_benchmark() -> Self {
        Self { gt_mask: GtMask::Positive, eigen_crop: false, ..Self::default() }
    }

    /// `0 < min_depth < max_depth`, both finite.
    pub fn validate(&self) -> Result<(), MetricsError> {
        if !(self.min_depth_m.is_finite() && self.min_depth_m > 0.0) {
            return Err(MetricsError::InvalidOptions(format!(
                "min_depth = {} must be finite and > 0",
                self.min_depth_m
            )));
        }
        if !(self.max_depth_m.is_finite() && self.max_depth_m > self.min_depth_m) {
            return Err(MetricsError::InvalidOptions(format!(
                "max_depth = {} must be finite and > min_depth = {}",
                self.max_depth_m, self.min_depth_m
            )));
        }
        Ok(())
    }

    /// Human-readable mask for messages, e.g. `0.001 < gt < 80 inside the Garg crop rows 153..371, cols 44..1197`.
    fn describe_mask(&self, height: usize, width: usize) -> String {
        let base = match self.gt_mask {
            GtMask::Range => format!("{} < gt < {}", self.min_depth_m, self.max_depth_m),
            GtMask::Positive => "gt > 0".to_string(),
        };
        if self.eigen_crop {
            let (r0, r1, c0, c1) = garg_crop_mask(height, width);
            format!("{base} inside the Garg crop rows {r0}..{r1}, cols {c0}..{c1}")
        } else {
            base
        }
    }
}

/// Garg crop of an `height`×`width` GT map as half-open ranges `(row0, row1, col0, col1)`: rows
/// `[int(0.40810811·H), int(0.99189189·H))`, cols `[int(0.03594771·W), int(0.96405229·W))`,
/// truncating like NumPy's `astype(np.int32)`. 375×1242 → `(153, 371, 44, 1197)` (last row 370,
/// last column 1196).
pub fn garg_crop_mask(height: usize, width: usize) -> (usize, usize, usize, usize) {
    let (h, w) = (height as f64, width as f64);
    let [r0, r1, c0, c1] = GARG_CROP_FRACTIONS;
    ((r0 * h) as usize, (r1 * h) as usize, (c0 * w) as usize, (c1 * w) as usize)
}

/// NumPy's `np.median` in place (reorders `values`; `select_nth_unstable`, no full sort): the
/// middle value for an odd count, the mean of the two middle values for an even count. `None`
/// for an empty slice or one containing NaN (NumPy would return NaN).
pub fn median_in_place(values: &mut [f64]) -> Option<f64> {
    let n = values.len();
    if n == 0 || values.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mid = n / 2;
    let (lower, &mut hi, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    if n % 2 == 1 {
        return Some(hi);
    }
    let lo = lower.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((lo + hi) / 2.0)
}

/// Result for one image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImageEval {
    pub metrics: DepthMetrics,
    /// The median-scaling ratio applied (`None` without median scaling).
    pub ratio: Option<f64>,
    /// Number of GT pixels that passed the mask (and crop).
    pub valid_pixels: usize,
}

fn check_map(which: &'static str, m: &DepthMap) -> Result<(), MetricsError> {
    if m.width.checked_mul(m.height) != Some(m.data_m.len()) {
        return Err(MetricsError::MalformedMap { which, width: m.width, height: m.height, len: m.data_m.len() });
    }
    Ok(())
}

/// Evaluates one image (as GroCo's `evaluate_depth.py`): resize `pred` to the GT size (bilinear, pixel-centre), mask,
/// optional median scaling, clamp `pred` to `[min_depth, max_depth]`, metrics.
///
/// `pred` may have any non-empty size. Errors on invalid options, malformed maps, an empty
/// prediction, no valid pixel, a NaN prediction at a valid pixel, or a degenerate median ratio.
/// Wrap with [`MetricsError::in_image`] (as [`Evaluator`] does) to name the image.
pub fn evaluate_image(gt: &DepthMap, pred: &DepthMap, opts: &EvalOptions) -> Result<ImageEval, MetricsError> {
    opts.validate()?;
    check_map("gt", gt)?;
    check_map("pred", pred)?;
    let (w, h) = (gt.width, gt.height);
    let no_valid = || MetricsError::NoValidPixel { width: w, height: h, mask: opts.describe_mask(h, w) };
    if w == 0 || h == 0 {
        return Err(no_valid());
    }
    let pred: Cow<'_, DepthMap> = if pred.width == w && pred.height == h {
        Cow::Borrowed(pred)
    } else if pred.width == 0 || pred.height == 0 {
        return Err(MetricsError::EmptyPrediction {
            width: pred.width,
            height: pred.height,
            gt_width: w,
            gt_height: h,
        });
    } else {
        Cow::Owned(pred.resized_bilinear(w, h))
    };

    let (r0, r1, c0, c1) = if opts.eigen_crop { garg_crop_mask(h, w) } else { (0, h, 0, w) };
    let (min32, max32) = (opts.min_depth_m as f32, opts.max_depth_m as f32);
    let keep = |g: f32| match opts.gt_mask {
        GtMask::Range => g > min32 && g < max32,
        GtMask::Positive => g > 0.0 && g.is_finite(),
    };
    let mut gt_v: Vec<f64> = Vec::new();
    let mut pred_v: Vec<f64> = Vec::new();
    for v in r0..r1.min(h) {
        let row = v * w;
        for u in c0..c1.min(w) {
            let g = gt.data_m[row + u];
            if keep(g) {
                let p = pred.data_m[row + u];
                if p.is_nan() {
                    return Err(MetricsError::NanPrediction { u, v });
                }
                gt_v.push(g as f64);
                pred_v.push(p as f64);
            }
        }
    }
    if gt_v.is_empty() {
        return Err(no_valid());
    }

    let ratio = if opts.median_scaling {
        let gt_median = median_in_place(&mut gt_v.clone()).ok_or(MetricsError::Empty)?;
        let pred_median = median_in_place(&mut pred_v.clone()).ok_or(MetricsError::Empty)?;
        let r = gt_median / pred_median;
        if !(r.is_finite() && r > 0.0) {
            return Err(MetricsError::DegenerateRatio { gt_median, pred_median });
        }
        pred_v.iter_mut().for_each(|p| *p *= r);
        Some(r)
    } else {
        None
    };
    pred_v.iter_mut().for_each(|p| *p = p.clamp(opts.min_depth_m, opts.max_depth_m));
    let metrics = compute_depth_metrics(&gt_v, &pred_v)?;
    Ok(ImageEval { metrics, ratio, valid_pixels: gt_v.len() })
}

/// Result over a split: the mean over images, the per-image results, Monodepth2's ratio report
/// and the options used. Serialises (and [`EvalSummary::to_json`]) as
/// `{options, num_images, mean:{abs_rel..a3}, ratio_median, ratio_std,
///   per_image:[{name, valid_pixels, ratio, abs_rel..a3}]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(into = "SummaryJson", try_from = "SummaryJson")]
pub struct EvalSummary {
    /// Mean over images of the per-image metrics.
    pub mean: DepthMetrics,
    /// `(name, result)` in evaluation order.
    pub per_image: Vec<(String, ImageEval)>,
    /// `np.median(ratios)` (with median scaling).
    pub ratio_median: Option<f64>,
    /// `np.std(ratios / med)`, the population std of the ratios normalised by their median.
    pub ratio_std: Option<f64>,
    pub options: EvalOptions,
}

/// Builds the summary from per-image results (e.g. computed in parallel with [`evaluate_image`]).
/// Errors when empty, or when only some images carry a median-scaling ratio.
pub fn summarize(per_image: Vec<(String, ImageEval)>, opts: &EvalOptions) -> Result<EvalSummary, MetricsError> {
    if per_image.is_empty() {
        return Err(MetricsError::NoImages);
    }
    let all: Vec<DepthMetrics> = per_image.iter().map(|(_, e)| e.metrics).collect();
    let mean = DepthMetrics::mean(&all)?;
    let ratios: Vec<f64> = per_image.iter().filter_map(|(_, e)| e.ratio).collect();
    let (ratio_median, ratio_std) = if ratios.is_empty() {
        (None, None)
    } else if ratios.len() != per_image.len() {
        return Err(MetricsError::MixedScaling { with_ratio: ratios.len(), images: per_image.len() });
    } else {
        let med = median_in_place(&mut ratios.clone()).ok_or(MetricsError::Empty)?;
        let scaled: Vec<f64> = ratios.iter().map(|r| r / med).collect();
        let n = scaled.len() as f64;
        let m = scaled.iter().sum::<f64>() / n;
        let var = scaled.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
        (Some(med), Some(var.sqrt()))
    };
    Ok(EvalSummary { mean, per_image, ratio_median, ratio_std, options: *opts })
}

impl EvalSummary {
    /// Monodepth2's ratio line `" Scaling ratios | med: {:0.3f} | std: {:0.3f}"` (with median scaling).
    pub fn ratio_line(&self) -> Option<String> {
        match (self.ratio_median, self.ratio_std) {
            (Some(med), Some(std)) => Some(format!(" Scaling ratios | med: {med:.3} | std: {std:.3}")),
            _ => None,
        }
    }

    /// Markdown table of the mean, followed (with median scaling) by the ratio report.
    pub fn to_markdown(&self) -> String {
        let mut s = self.mean.to_markdown();
        if let (Some(med), Some(std)) = (self.ratio_median, self.ratio_std) {
            s.push_str(&format!(
                "\nmedian-scaling ratio over {} images: med {med:.3}, std {std:.3}\n",
                self.per_image.len()
            ));
        }
        s
    }

    /// Pretty JSON: options, number of images, mean, ratio report, per-image values.
    pub fn to_json(&self) -> String {
        // Serialising plain structs of numbers, strings and options cannot fail.
        serde_json::to_string_pretty(self).expect("EvalSummary serialises to JSON")
    }
}

/// Monodepth2's print: the ratio line (with median scaling), then the table.
impl fmt::Display for EvalSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(line) = self.ratio_line() {
            writeln!(f, "{line}")?;
        }
        f.write_str(&self.mean.monodepth2_table())
    }
}

#[derive(Serialize, Deserialize)]
struct ImageJson {
    name: String,
    valid_pixels: usize,
    ratio: Option<f64>,
    #[serde(flatten)]
    metrics: DepthMetrics,
}

#[derive(Serialize, Deserialize)]
struct SummaryJson {
    options: EvalOptions,
    num_images: usize,
    mean: DepthMetrics,
    ratio_median: Option<f64>,
    ratio_std: Option<f64>,
    per_image: Vec<ImageJson>,
}

impl From<EvalSummary> for SummaryJson {
    fn from(s: EvalSummary) -> Self {
        SummaryJson {
            options: s.options,
            num_images: s.per_image.len(),
            mean: s.mean,
            ratio_median: s.ratio_median,
            ratio_std: s.ratio_std,
            per_image: s
                .per_image
                .into_iter()
                .map(|(name, e)| ImageJson { name, valid_pixels: e.valid_pixels, ratio: e.ratio, metrics: e.metrics })
                .collect(),
        }
    }
}

impl TryFrom<SummaryJson> for EvalSummary {
    type Error = String;
    fn try_from(j: SummaryJson) -> Result<Self, Self::Error> {
        if j.num_images != j.per_image.len() {
            return Err(format!("num_images = {} but per_image has {} entries", j.num_images, j.per_image.len()));
        }
        Ok(EvalSummary {
            mean: j.mean,
            per_image: j
                .per_image
                .into_iter()
                .map(|i| (i.name, ImageEval { metrics: i.metrics, ratio: i.ratio, valid_pixels: i.valid_pixels }))
                .collect(),
            ratio_median: j.ratio_median,
            ratio_std: j.ratio_std,
            options: j.options,
        })
    }
}

/// Streaming evaluation over a split: feed images one at a time (no need to hold all GT maps).
#[derive(Debug, Clone)]
pub struct Evaluator {
    opts: EvalOptions,
    per_image: Vec<(String, ImageEval)>,
    seen: usize,
}

impl Evaluator {
    /// Validates the options.
    pub fn new(opts: EvalOptions) -> Result<Self, MetricsError> {
        opts.validate()?;
        Ok(Self { opts, per_image: Vec::new(), seen: 0 })
    }

    pub fn options(&self) -> &EvalOptions {
        &self.opts
    }

    /// Evaluates and records one image. A failure is returned as [`MetricsError::InImage`] with
    /// the 0-based index of this call and the name; the image is then not recorded (the caller
    /// decides whether to go on).
    pub fn add(&mut self, name: impl Into<String>, gt: &DepthMap, pred: &DepthMap) -> Result<&ImageEval, MetricsError> {
        let name = name.into();
        let index = self.seen;
        self.seen += 1;
        let eval = evaluate_image(gt, pred, &self.opts).map_err(|e| e.in_image(index, name.clone()))?;
        self.per_image.push((name, eval));
        Ok(&self.per_image.last().expect("just pushed").1)
    }

    /// Number of images recorded.
    pub fn len(&self) -> usize {
        self.per_image.len()
    }

    pub fn is_empty(&self) -> bool {
        self.per_image.is_empty()
    }

    /// The summary over the recorded images ([`summarize`]).
    pub fn finish(self) -> Result<EvalSummary, MetricsError> {
        summarize(self.per_image, &self.opts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_matches_numpy_odd_and_even() {
        assert_eq!(median_in_place(&mut [3.0, 1.0, 2.0]), Some(2.0));
        // even: mean of the two middle values
        assert_eq!(median_in_place(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median_in_place(&mut [5.0]), Some(5.0));
        assert_eq!(median_in_place(&mut [7.0, 1.0]), Some(4.0));
        // duplicates around the middle
        assert_eq!(median_in_place(&mut [2.0, 2.0, 1.0, 9.0, 2.0, 3.0]), Some(2.0));
        assert_eq!(median_in_place(&mut []), None);
        assert_eq!(median_in_place(&mut [1.0, f64::NAN]), None);
        // larger random-ish even count against a full sort
        let mut v: Vec<f64> = (0..1000).map(|i| ((i * 7919) % 1013) as f64 * 0.37).collect();
        let mut s = v.clone();
        s.sort_by(f64::total_cmp);
        let expect = (s[499] + s[500]) / 2.0;
        assert_eq!(median_in_place(&mut v), Some(expect));
    }

    #[test]
    fn monodepth2_print_layout_is_exact() {
        let m = DepthMetrics {
            abs_rel: 0.115,
            sq_rel: 0.903,
            rmse: 4.863,
            rmse_log: 0.193,
            a1: 0.877,
            a2: 0.959,
            a3: 0.981,
        };
        let expected = "   abs_rel |   sq_rel |     rmse | rmse_log |       a1 |       a2 |       a3 | \n\
                        &   0.115  &   0.903  &   4.863  &   0.193  &   0.877  &   0.959  &   0.981  \\\\";
        assert_eq!(m.monodepth2_table(), expected);
        assert_eq!(m.to_string(), expected);
        // Python "{: 8.3f}": a sign space even when the number fills the width.
        assert_eq!(py_space_fixed(1234.5678, 8, 3), " 1234.568");
        assert_eq!(py_space_fixed(-1.0, 8, 3), "  -1.000");
        assert_eq!(py_space_fixed(0.0, 8, 3), "   0.000");
    }

    #[test]
    fn markdown_tables() {
        let m =
            DepthMetrics { abs_rel: 0.1, sq_rel: 0.5, rmse: 3.8149, rmse_log: 0.134, a1: 0.91, a2: 0.984, a3: 0.995 };
        assert_eq!(
            m.to_markdown(),
            "| abs_rel | sq_rel | rmse | rmse_log | a1 | a2 | a3 |\n|---:|---:|---:|---:|---:|---:|---:|\n\
             | 0.100 | 0.500 | 3.815 | 0.134 | 0.910 | 0.984 | 0.995 |\n"
        );
        let t = markdown_table("method", &[("GroCo", &m), ("copy", &m)]);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4);
        assert_eq!(lines[0], "| method | abs_rel | sq_rel | rmse | rmse_log | a1 | a2 | a3 |");
        assert_eq!(lines[1], "|---|---:|---:|---:|---:|---:|---:|---:|");
        assert_eq!(lines[2], "| GroCo | 0.100 | 0.500 | 3.815 | 0.134 | 0.910 | 0.984 | 0.995 |");
    }

    #[test]
    fn options_validation_and_parsing() {
        assert!(EvalOptions::default().validate().is_ok());
        for (min, max) in [(0.0, 80.0), (-1.0, 80.0), (f64::NAN, 80.0), (1.0, 1.0), (1.0, 0.5), (1e-3, f64::INFINITY)] {
            let o = EvalOptions { min_depth_m: min, max_depth_m: max, ..EvalOptions::default() };
            assert!(matches!(o.validate(), Err(MetricsError::InvalidOptions(_))), "{min} {max}");
        }
        assert_eq!("range".parse::<GtMask>().unwrap(), GtMask::Range);
        assert_eq!("positive".parse::<GtMask>().unwrap(), GtMask::Positive);
        assert!("cap".parse::<GtMask>().is_err());
        let o: EvalOptions = serde_json::from_str(r#"{"gt_mask":"positive","median_scaling":true}"#).unwrap();
        assert_eq!(o, EvalOptions { gt_mask: GtMask::Positive, median_scaling: true, ..EvalOptions::default() });
        assert!(serde_json::from_str::<EvalOptions>(r#"{"cap_gt":true}"#).is_err());
        assert_eq!(
            EvalOptions::eigen().describe_mask(375, 1242),
            "0.001 < gt < 80 inside the Garg crop rows 153..371, cols 44..1197"
        );
    }
}
