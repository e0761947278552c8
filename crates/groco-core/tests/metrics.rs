//! Known-value tests of the evaluation metrics and protocol (Monodepth2's `compute_errors` and
//! `evaluate_depth.py`).
//! Expected numbers are hand arithmetic (shown in comments); `tools/ref/metrics_ref.py` recomputes
//! them with NumPy / Monodepth2's `compute_errors` (all agree to the digits written here).

use groco_core::eval::metrics::*;
use groco_core::DepthMap;
use proptest::prelude::*;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

#[track_caller]
fn assert_metrics(m: &DepthMetrics, expect: [f64; 7], tol: f64) {
    for ((name, got), want) in COLUMN_NAMES.iter().zip(m.to_array()).zip(expect) {
        assert!(close(got, want, tol), "{name}: got {got}, expected {want} (tol {tol})\n{m:?}");
    }
}

fn map(w: usize, h: usize, v: &[f32]) -> DepthMap {
    DepthMap::from_vec(w, h, v.to_vec())
}

fn opts() -> EvalOptions {
    EvalOptions::default()
}

// ---------------------------------------------------------------- compute_depth_metrics

#[test]
fn hand_example_every_metric() {
    // gt = [1, 2, 4], pred = [1.1, 1.8, 5]; gt − pred = [−0.1, 0.2, −1]
    // abs_rel  = (0.1/1 + 0.2/2 + 1/4) / 3           = 0.45 / 3            = 0.15
    // sq_rel   = (0.01/1 + 0.04/2 + 1/4) / 3         = 0.28 / 3            = 0.093333…
    // rmse     = sqrt((0.01 + 0.04 + 1) / 3)         = sqrt(0.35)          = 0.5916079783…
    // rmse_log = sqrt((ln²1.1 + ln²(10/9) + ln²1.25) / 3)
    //          = sqrt((0.0090840 + 0.0111008 + 0.0497930) / 3) = sqrt(0.0233259) = 0.1527284…
    // thresh   = [1.1, 1.111…, 1.25]; 1.25 < 1.25 is false ⇒ a1 = 2/3; a2 = a3 = 1
    let m = compute_depth_metrics(&[1.0, 2.0, 4.0], &[1.1, 1.8, 5.0]).unwrap();
    let rmse_log = ((1.1f64.ln().powi(2) + (10.0f64 / 9.0).ln().powi(2) + 1.25f64.ln().powi(2)) / 3.0).sqrt();
    assert!(close(rmse_log, 0.1527284225, 1e-9));
    assert_metrics(&m, [0.15, 0.28 / 3.0, 0.35f64.sqrt(), rmse_log, 2.0 / 3.0, 1.0, 1.0], 1e-12);
    // NumPy (tools/ref/metrics_ref.py): 0.15000000000000002 0.09333333333333334 0.5916079783099616
    // 0.15272842250994972 0.6666666666666666 1.0 1.0
    assert_metrics(
        &m,
        [0.15, 0.09333333333333334, 0.5916079783099616, 0.15272842250994972, 2.0 / 3.0, 1.0, 1.0],
        1e-14,
    );
}

#[test]
fn delta_thresholds_are_strict_and_symmetric() {
    // gt = [1, 4, 3, 10, 2], pred = [1.1, 5, 2, 19, 5]
    // thresh = max(gt/pred, pred/gt) = [1.1, 1.25, 1.5, 1.9, 2.5]
    //   a1: < 1.25     → {1.1}                 = 1/5 = 0.2   (1.25 itself excluded)
    //   a2: < 1.5625   → {1.1, 1.25, 1.5}      = 3/5 = 0.6   (1.5 comes from gt/pred, pred < gt)
    //   a3: < 1.953125 → {…, 1.9}              = 4/5 = 0.8
    // abs_rel = (0.1 + 1/4 + 1/3 + 9/10 + 3/2) / 5 = 3.083333… / 5 = 0.6166666…
    let m = compute_depth_metrics(&[1.0, 4.0, 3.0, 10.0, 2.0], &[1.1, 5.0, 2.0, 19.0, 5.0]).unwrap();
    assert_eq!((m.a1, m.a2, m.a3), (0.2, 0.6, 0.8));
    assert!(close(m.abs_rel, (0.1 + 0.25 + 1.0 / 3.0 + 0.9 + 1.5) / 5.0, 1e-12));
    // Swapping gt and pred leaves the δ's unchanged.
    let s = compute_depth_metrics(&[1.1, 5.0, 2.0, 19.0, 5.0], &[1.0, 4.0, 3.0, 10.0, 2.0]).unwrap();
    assert_eq!((s.a1, s.a2, s.a3), (0.2, 0.6, 0.8));
}

#[test]
fn identical_prediction_is_perfect() {
    let gt = [0.5, 1.0, 3.0, 79.0, 12.25];
    let m = compute_depth_metrics(&gt, &gt).unwrap();
    assert_eq!(m, DepthMetrics { abs_rel: 0.0, sq_rel: 0.0, rmse: 0.0, rmse_log: 0.0, a1: 1.0, a2: 1.0, a3: 1.0 });
}

#[test]
fn ten_percent_overestimate() {
    // pred = 1.1·gt: |gt−pred|/gt = 0.1 everywhere; (gt−pred)²/gt = 0.01·gt ⇒ sq_rel = 0.01·mean(gt)
    // = 0.01·3.75; rmse = 0.1·sqrt(mean(gt²)) = 0.1·sqrt(85/4); rmse_log = ln 1.1; thresh = 1.1 ⇒ a* = 1.
    let gt = [1.0, 2.0, 4.0, 8.0];
    let pred: Vec<f64> = gt.iter().map(|g| 1.1 * g).collect();
    let m = compute_depth_metrics(&gt, &pred).unwrap();
    assert_metrics(&m, [0.1, 0.0375, 0.1 * 21.25f64.sqrt(), 1.1f64.ln(), 1.0, 1.0, 1.0], 1e-12);
}

#[test]
fn slice_errors() {
    assert_eq!(compute_depth_metrics(&[1.0, 2.0], &[1.0]), Err(MetricsError::LengthMismatch { gt: 2, pred: 1 }));
    assert_eq!(compute_depth_metrics(&[], &[]), Err(MetricsError::Empty));
    assert!(matches!(
        compute_depth_metrics(&[1.0, 0.0], &[1.0, 1.0]),
        Err(MetricsError::InvalidDepth { which: "gt", index: 1, .. })
    ));
    assert!(matches!(
        compute_depth_metrics(&[1.0, 2.0], &[-1.0, 1.0]),
        Err(MetricsError::InvalidDepth { which: "pred", index: 0, .. })
    ));
    assert!(compute_depth_metrics(&[1.0], &[f64::NAN]).is_err());
    assert!(compute_depth_metrics(&[f64::INFINITY], &[1.0]).is_err());
}

#[test]
fn mean_is_column_wise() {
    let a = DepthMetrics::from_array([0.1, 0.2, 3.0, 0.4, 0.5, 0.6, 0.7]);
    let b = DepthMetrics::from_array([0.3, 0.4, 5.0, 0.2, 0.7, 0.8, 0.9]);
    let m = DepthMetrics::mean(&[a, b]).unwrap();
    assert_metrics(&m, [0.2, 0.3, 4.0, 0.3, 0.6, 0.7, 0.8], 1e-15);
    assert_eq!(DepthMetrics::mean(&[]), Err(MetricsError::NoImages));
    assert_eq!(COLUMN_NAMES, ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]);
}

// ---------------------------------------------------------------- Garg crop

#[test]
fn garg_crop_indices() {
    // 375×1242: 0.40810811·375 = 153.04 → 153; 0.99189189·375 = 371.96 → 371;
    //           0.03594771·1242 = 44.65 → 44;  0.96405229·1242 = 1197.35 → 1197.
    // Half-open: rows 153..371 (last row 370), cols 44..1197 (last col 1196), as Monodepth2's
    // `evaluate_depth.py` crops.
    assert_eq!(garg_crop_mask(375, 1242), (153, 371, 44, 1197));
    // 370×1224: products fall just below integers and truncate down:
    //   0.40810811·370 = 151.0000007 → 151; 0.99189189·370 = 366.9999993 → 366;
    //   0.03594771·1224 = 43.99999704 → 43;  0.96405229·1224 = 1180.00000296 → 1180.
    assert_eq!(garg_crop_mask(370, 1224), (151, 366, 43, 1180));
    // other KITTI sizes (NumPy astype(int32) gives the same)
    assert_eq!(garg_crop_mask(352, 1216), (143, 349, 43, 1172));
    assert_eq!(garg_crop_mask(376, 1241), (153, 372, 44, 1196));
    assert_eq!(garg_crop_mask(0, 0), (0, 0, 0, 0));
}

#[test]
fn eigen_crop_restricts_the_mask() {
    // 375×1242 GT of 10 m; pred 10 m inside the crop, 20 m outside ⇒ perfect with the crop.
    let (w, h) = (1242, 375);
    let (r0, r1, c0, c1) = garg_crop_mask(h, w);
    let gt = DepthMap::from_vec(w, h, vec![10.0; w * h]);
    let mut pred = DepthMap::from_vec(w, h, vec![20.0; w * h]);
    for v in r0..r1 {
        for u in c0..c1 {
            pred.set(u, v, 10.0);
        }
    }
    let cropped = evaluate_image(&gt, &pred, &EvalOptions::eigen()).unwrap();
    assert_eq!(cropped.valid_pixels, 218 * 1153); // (371−153)·(1197−44)
    assert_eq!(cropped.metrics.abs_rel, 0.0);
    let full = evaluate_image(&gt, &pred, &opts()).unwrap();
    assert_eq!(full.valid_pixels, w * h);
    assert!(close(full.metrics.abs_rel, (w * h - 218 * 1153) as f64 / (w * h) as f64, 1e-12));
}

// ---------------------------------------------------------------- evaluate_image

#[test]
fn masks_range_and_positive() {
    // gt values (f32): 0, 0.0005, 0.001, 0.5, 79.9, 80, 85, NaN; pred = gt where valid (else 1).
    // Range (1e-3 < gt < 80, compared in f32 like NumPy): keeps 0.5 and 79.9 only — both bounds
    // excluded (NumPy: float32(1e-3) > 1e-3 is False, float32(80) < 80 is False).
    // Positive (gt > 0): keeps 0.0005, 0.001, 0.5, 79.9, 80, 85 (6 pixels; > 80 m kept).
    let gt = map(8, 1, &[0.0, 0.0005, 0.001, 0.5, 79.9, 80.0, 85.0, f32::NAN]);
    let pred = map(8, 1, &[1.0, 0.0005, 0.001, 0.5, 79.9, 80.0, 85.0, 1.0]);
    let r = evaluate_image(&gt, &pred, &opts()).unwrap();
    assert_eq!(r.valid_pixels, 2);
    assert!(r.metrics.abs_rel < 1e-12);
    let p = evaluate_image(&gt, &pred, &EvalOptions { gt_mask: GtMask::Positive, ..opts() }).unwrap();
    assert_eq!(p.valid_pixels, 6);
    // pred clamped to [1e-3, 80]: 0.0005 → 0.001 (gt 0.0005: |Δ|/gt = 1), 85 → 80 (5/85); others 0
    // (0.001 f32 vs 1e-3 differ by 4.7e-11). abs_rel = (1 + 5/85) / 6.
    assert!(close(p.metrics.abs_rel, (1.0 + 5.0 / 85.0) / 6.0, 1e-6));
    // thresh: 0.001/0.0005 = 2 fails δ1; 85/80 = 1.0625 passes; the rest are 1 ⇒ a1 = 5/6, a2 = 5/6
    // (2 ≥ 1.5625), a3 = 1 (2 < 1.953125 is false ⇒ also 5/6).
    assert_eq!((p.metrics.a1, p.metrics.a2, p.metrics.a3), (5.0 / 6.0, 5.0 / 6.0, 5.0 / 6.0));
}

#[test]
fn clamping_of_the_prediction() {
    // Positive mask; gt = [1, 1, 90], pred = [100, 0, 95] → clamped to [80, 0.001, 80].
    // abs_rel = (79/1 + 0.999/1 + 10/90) / 3
    let gt = map(3, 1, &[1.0, 1.0, 90.0]);
    let pred = map(3, 1, &[100.0, 0.0, 95.0]);
    let r = evaluate_image(&gt, &pred, &EvalOptions { gt_mask: GtMask::Positive, ..opts() }).unwrap();
    assert!(close(r.metrics.abs_rel, (79.0 + 0.999 + 10.0 / 90.0) / 3.0, 1e-12));
    // custom bounds: clamp to [0.5, 50] (Range mask keeps gt = 1, 1 only)
    let o = EvalOptions { min_depth_m: 0.5, max_depth_m: 50.0, ..opts() };
    let r = evaluate_image(&gt, &pred, &o).unwrap();
    assert_eq!(r.valid_pixels, 2);
    assert!(close(r.metrics.abs_rel, (49.0 + 0.5) / 2.0, 1e-12));
}

#[test]
fn pipeline_known_values() {
    // gt = [[0, 2, 4], [90, 8, 1]], pred = [[5, 1, 4], [70, 100, 0.0005]]
    let gt = map(3, 2, &[0.0, 2.0, 4.0, 90.0, 8.0, 1.0]);
    let pred = map(3, 2, &[5.0, 1.0, 4.0, 70.0, 100.0, 0.0005]);

    // Range: gt 0 and 90 dropped → gt [2, 4, 8, 1], pred [1, 4, 100, 0.0005] → clamp [1, 4, 80, 0.001]
    // abs_rel  = (1/2 + 0 + 72/8 + 0.999/1) / 4          = 10.499 / 4        = 2.62475
    // sq_rel   = (1/2 + 0 + 5184/8 + 0.998001/1) / 4     = 649.498001 / 4    = 162.37450025
    // rmse     = sqrt((1 + 0 + 5184 + 0.998001) / 4)     = sqrt(1296.49950025)
    // rmse_log = sqrt((ln²2 + 0 + ln²10 + (3 ln 10)²) / 4)
    // thresh   = [2, 1, 10, 1000] ⇒ a1 = a2 = a3 = 1/4
    let (l2, l10) = (2f64.ln(), 10f64.ln());
    let r = evaluate_image(&gt, &pred, &opts()).unwrap();
    assert_eq!((r.valid_pixels, r.ratio), (4, None));
    let rl = ((l2 * l2 + l10 * l10 + 9.0 * l10 * l10) / 4.0).sqrt();
    assert_metrics(&r.metrics, [2.62475, 162.37450025, 1296.49950025f64.sqrt(), rl, 0.25, 0.25, 0.25], 1e-9);
    // NumPy's float32 pipeline gives 2.6247499999881256 162.37450024997628 36.00693683514298
    // 3.6571653456776008 (its clamp bound is float32(1e-3) = 0.0010000000475 ⇒ ~1e-8 relative apart).
    let numpy = [2.6247499999881256, 162.37450024997628, 36.00693683514298, 3.6571653456776008, 0.25, 0.25, 0.25];
    assert_metrics(&r.metrics, numpy, 1e-7);

    // + median scaling: median(gt) = median[1,2,4,8] = (2+4)/2 = 3; median(pred before clamp)
    // = median[0.0005, 1, 4, 100] = (1+4)/2 = 2.5 ⇒ ratio 1.2; pred → [1.2, 4.8, 120, 0.0006]
    // → clamp [1.2, 4.8, 80, 0.001]. abs_rel = (0.8/2 + 0.8/4 + 72/8 + 0.999) / 4 = 10.599/4 = 2.64975
    // thresh = [1.667, 1.2, 10, 1000] ⇒ a1 = 1/4, a2 = 1/4 (1.667 ≥ 1.5625), a3 = 2/4.
    let r = evaluate_image(&gt, &pred, &EvalOptions { median_scaling: true, ..opts() }).unwrap();
    assert!(close(r.ratio.unwrap(), 1.2, 1e-7), "{:?}", r.ratio);
    assert!(close(r.metrics.abs_rel, 2.64975, 1e-7));
    assert_eq!((r.metrics.a1, r.metrics.a2, r.metrics.a3), (0.25, 0.25, 0.5));

    // Positive: gt [2, 4, 90, 8, 1], pred → [1, 4, 70, 80, 0.001]
    // abs_rel = (0.5 + 0 + 20/90 + 9 + 0.999) / 5 = 2.1442444…; thresh [2, 1, 1.286, 10, 1000]
    // ⇒ a1 = 1/5, a2 = 2/5, a3 = 2/5.
    let r = evaluate_image(&gt, &pred, &EvalOptions { gt_mask: GtMask::Positive, ..opts() }).unwrap();
    assert_eq!(r.valid_pixels, 5);
    assert!(close(r.metrics.abs_rel, (10.499 + 20.0 / 90.0) / 5.0, 1e-9));
    assert_eq!((r.metrics.a1, r.metrics.a2, r.metrics.a3), (0.2, 0.4, 0.4));
}

#[test]
fn median_scaling_recovers_scale() {
    // pred = 2·gt (exact in f32): ratio = median(gt)/median(pred) = 1/2 exactly, errors exactly 0.
    let g: Vec<f32> = vec![1.0, 2.0, 4.0, 8.0, 3.0, 5.0];
    let gt = map(3, 2, &g);
    let pred = map(3, 2, &g.iter().map(|x| 2.0 * x).collect::<Vec<_>>());
    let r = evaluate_image(&gt, &pred, &EvalOptions { median_scaling: true, ..opts() }).unwrap();
    assert_eq!(r.ratio, Some(0.5));
    assert_eq!(r.metrics.abs_rel, 0.0);
    assert_eq!(r.metrics.a1, 1.0);
    // pred = 1.1·gt: ratio ≈ 1/1.1, abs_rel ≈ 0 (f32 storage of 1.1·gt limits it to ~1e-7);
    // without scaling abs_rel ≈ 0.1.
    let pred = map(3, 2, &g.iter().map(|x| 1.1 * x).collect::<Vec<_>>());
    let r = evaluate_image(&gt, &pred, &EvalOptions { median_scaling: true, ..opts() }).unwrap();
    assert!(close(r.ratio.unwrap(), 1.0 / 1.1, 1e-6));
    assert!(r.metrics.abs_rel < 1e-6 && r.metrics.rmse < 1e-5, "{:?}", r.metrics);
    let r = evaluate_image(&gt, &pred, &opts()).unwrap();
    assert!(close(r.metrics.abs_rel, 0.1, 1e-6) && r.ratio.is_none());
}

#[test]
fn prediction_is_resized_to_the_gt_size() {
    // 2×1 pred [1, 5] → 4×1 with OpenCV pixel-centre bilinear = 1 + 4·[0, .25, .75, 1] = [1, 2, 4, 5].
    let gt = map(4, 1, &[1.0, 2.0, 4.0, 5.0]);
    let r = evaluate_image(&gt, &map(2, 1, &[1.0, 5.0]), &opts()).unwrap();
    assert_eq!((r.valid_pixels, r.metrics.abs_rel, r.metrics.a1), (4, 0.0, 1.0));
    // A wrong-size pred is not an error: 640×192 constant 10 m onto a 1242×375 GT of 10 m.
    let gt = DepthMap::from_vec(1242, 375, vec![10.0; 1242 * 375]);
    let pred = DepthMap::from_vec(640, 192, vec![10.0; 640 * 192]);
    let r = evaluate_image(&gt, &pred, &EvalOptions::eigen()).unwrap();
    assert!(r.metrics.rmse < 1e-5 && r.metrics.a1 == 1.0, "{:?}", r.metrics); // f32 interpolation rounding
    assert_eq!(r.valid_pixels, 218 * 1153);
    // Upsampled 2×2 pred vs GT sampled from the same bilinear result: same as evaluating the resized map.
    let small = map(2, 2, &[2.0, 4.0, 6.0, 8.0]);
    let big = small.resized_bilinear(6, 4);
    let gt = map(6, 4, &[5.0; 24]);
    assert_eq!(evaluate_image(&gt, &small, &opts()).unwrap(), evaluate_image(&gt, &big, &opts()).unwrap());
}

// ---------------------------------------------------------------- errors

#[test]
fn image_errors() {
    let o = opts();
    // no valid pixel: all-zero GT; all GT ≥ 80 under Range; crop of a tiny image; empty GT.
    let zero = DepthMap::zeros(4, 3);
    let e = evaluate_image(&zero, &zero, &o).unwrap_err();
    assert!(matches!(e, MetricsError::NoValidPixel { width: 4, height: 3, .. }), "{e}");
    assert!(e.to_string().contains("0.001 < gt < 80"), "{e}");
    let far = map(2, 1, &[80.0, 120.0]);
    assert!(matches!(evaluate_image(&far, &far, &o), Err(MetricsError::NoValidPixel { .. })));
    let tiny = map(1, 1, &[5.0]);
    let e = evaluate_image(&tiny, &tiny, &EvalOptions::eigen()).unwrap_err();
    assert!(e.to_string().contains("Garg crop rows 0..0"), "{e}");
    assert!(matches!(evaluate_image(&DepthMap::zeros(0, 0), &tiny, &o), Err(MetricsError::NoValidPixel { .. })));
    // empty prediction cannot be resized
    assert!(matches!(evaluate_image(&tiny, &DepthMap::zeros(0, 3), &o), Err(MetricsError::EmptyPrediction { .. })));
    // malformed map (public fields)
    let bad = DepthMap { width: 3, height: 3, data_m: vec![1.0; 4] };
    assert!(matches!(evaluate_image(&bad, &tiny, &o), Err(MetricsError::MalformedMap { which: "gt", .. })));
    assert!(matches!(evaluate_image(&tiny, &bad, &o), Err(MetricsError::MalformedMap { which: "pred", .. })));
    // NaN prediction at a valid pixel (NaN at an invalid pixel is ignored)
    let gt = map(2, 1, &[0.0, 3.0]);
    assert!(evaluate_image(&gt, &map(2, 1, &[f32::NAN, 3.0]), &o).is_ok());
    assert_eq!(evaluate_image(&gt, &map(2, 1, &[1.0, f32::NAN]), &o), Err(MetricsError::NanPrediction { u: 1, v: 0 }));
    // degenerate median ratio: pred median 0
    let gt = map(3, 1, &[1.0, 2.0, 3.0]);
    let e = evaluate_image(&gt, &map(3, 1, &[0.0, 0.0, 1.0]), &EvalOptions { median_scaling: true, ..o }).unwrap_err();
    assert!(matches!(e, MetricsError::DegenerateRatio { .. }), "{e}");
    // invalid options
    let e = evaluate_image(&gt, &gt, &EvalOptions { min_depth_m: 0.0, ..o }).unwrap_err();
    assert!(matches!(e, MetricsError::InvalidOptions(_)));
}

#[test]
fn evaluator_names_the_failing_image() {
    let mut ev = Evaluator::new(EvalOptions::eigen_benchmark()).unwrap();
    let ok = map(2, 1, &[1.0, 2.0]);
    ev.add("2011_09_26_drive_0002_sync 0000000069", &ok, &ok).unwrap();
    let e = ev.add("2011_09_26_drive_0002_sync 0000000070", &DepthMap::zeros(2, 1), &ok).unwrap_err();
    match &e {
        MetricsError::InImage { index, name, source } => {
            assert_eq!(*index, 1);
            assert_eq!(name, "2011_09_26_drive_0002_sync 0000000070");
            assert!(matches!(**source, MetricsError::NoValidPixel { .. }));
        }
        other => panic!("unexpected {other:?}"),
    }
    let msg = e.to_string();
    assert!(msg.starts_with("image 1 (2011_09_26_drive_0002_sync 0000000070): no valid pixel"), "{msg}");
    assert!(std::error::Error::source(&e).is_some());
    // the failing image is not recorded; the index keeps counting calls
    assert_eq!(ev.len(), 1);
    let e = ev.add("c", &ok, &DepthMap::zeros(0, 0)).unwrap_err();
    assert!(matches!(e, MetricsError::InImage { index: 2, .. }));
    assert_eq!(ev.finish().unwrap().per_image.len(), 1);
    assert!(matches!(Evaluator::new(EvalOptions { max_depth_m: 0.0, ..opts() }), Err(MetricsError::InvalidOptions(_))));
    assert_eq!(Evaluator::new(opts()).unwrap().finish(), Err(MetricsError::NoImages));
}

// ---------------------------------------------------------------- summary

fn ie(abs_rel: f64, ratio: Option<f64>) -> ImageEval {
    ImageEval { metrics: DepthMetrics::from_array([abs_rel, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0]), ratio, valid_pixels: 1 }
}

#[test]
fn summary_ratio_median_and_std() {
    // ratios [1, 2, 3, 4]: med = 2.5 (NumPy even median); ratios/med = [.4, .8, 1.2, 1.6], mean 1,
    // population var = (.36 + .04 + .04 + .36)/4 = 0.2 ⇒ std = sqrt(0.2) = 0.4472135955
    let per: Vec<(String, ImageEval)> =
        [1.0, 2.0, 3.0, 4.0].iter().enumerate().map(|(i, &r)| (format!("img{i}"), ie(0.1, Some(r)))).collect();
    let s = summarize(per, &EvalOptions { median_scaling: true, ..opts() }).unwrap();
    assert_eq!(s.ratio_median, Some(2.5));
    assert!(close(s.ratio_std.unwrap(), 0.2f64.sqrt(), 1e-15));
    assert_eq!(s.ratio_line().unwrap(), " Scaling ratios | med: 2.500 | std: 0.447");
    // ratios [0.5, 1, 2]: med = 1; mean = 3.5/3; deviations −2/3, −1/6, 5/6 ⇒ var = (4/9 + 1/36 + 25/36)/3
    // = (42/36)/3 = 7/18 ⇒ std = sqrt(7/18) = 0.6236095645 (NumPy: 0.6236095644623235)
    let per: Vec<(String, ImageEval)> = [0.5, 1.0, 2.0].iter().map(|&r| ("x".to_string(), ie(0.1, Some(r)))).collect();
    let s = summarize(per, &opts()).unwrap();
    assert_eq!(s.ratio_median, Some(1.0));
    assert!(close(s.ratio_std.unwrap(), (7.0f64 / 18.0).sqrt(), 1e-15));
    assert!(close(s.ratio_std.unwrap(), 0.6236095644623235, 1e-15));
    // the same through real images: gt = r, pred = 1 ⇒ ratio r
    let mut ev = Evaluator::new(EvalOptions { median_scaling: true, ..opts() }).unwrap();
    for r in [1.0f32, 2.0, 3.0, 4.0] {
        ev.add(format!("r{r}"), &map(1, 1, &[r]), &map(1, 1, &[1.0])).unwrap();
    }
    let s = ev.finish().unwrap();
    assert_eq!(s.ratio_median, Some(2.5));
    assert_eq!(s.mean.abs_rel, 0.0);
    // no median scaling ⇒ no ratio report
    let s = summarize(vec![("a".into(), ie(0.1, None))], &opts()).unwrap();
    assert_eq!((s.ratio_median, s.ratio_std, s.ratio_line()), (None, None, None));
    // errors
    assert_eq!(summarize(vec![], &opts()), Err(MetricsError::NoImages));
    let mixed = vec![("a".into(), ie(0.1, None)), ("b".into(), ie(0.1, Some(1.0)))];
    assert_eq!(summarize(mixed, &opts()), Err(MetricsError::MixedScaling { with_ratio: 1, images: 2 }));
}

#[test]
fn summary_mean_is_over_images_not_pixels() {
    // image A: 1 valid pixel, gt 2, pred 1 → abs_rel 0.5; image B: 3 perfect pixels → 0.
    // mean over images = 0.25 (pooled over pixels would be 0.125).
    let mut ev = Evaluator::new(opts()).unwrap();
    ev.add("a", &map(1, 1, &[2.0]), &map(1, 1, &[1.0])).unwrap();
    ev.add("b", &map(3, 1, &[1.0, 2.0, 3.0]), &map(3, 1, &[1.0, 2.0, 3.0])).unwrap();
    let s = ev.finish().unwrap();
    assert_eq!(s.mean.abs_rel, 0.25);
    assert_eq!(s.per_image[0].1.valid_pixels, 1);
    assert_eq!(s.per_image[1].1.valid_pixels, 3);
    assert_eq!(s.mean.a1, 0.5); // thresh 2 in A ⇒ a1(A) = 0, a1(B) = 1
}

#[test]
fn summary_json_and_printing() {
    let mut ev = Evaluator::new(EvalOptions { median_scaling: true, ..EvalOptions::eigen_benchmark() }).unwrap();
    ev.add("a", &map(2, 1, &[2.0, 4.0]), &map(2, 1, &[1.0, 2.0])).unwrap();
    ev.add("b", &map(2, 1, &[3.0, 3.0]), &map(2, 1, &[1.0, 1.0])).unwrap();
    let s = ev.finish().unwrap();
    let v: serde_json::Value = serde_json::from_str(&s.to_json()).unwrap();
    assert_eq!(v["num_images"], 2);
    assert_eq!(v["options"]["gt_mask"], "positive");
    assert_eq!(v["options"]["median_scaling"], true);
    assert_eq!(v["options"]["max_depth"], 80.0);
    assert_eq!(v["per_image"][0]["name"], "a");
    assert_eq!(v["per_image"][0]["ratio"], 2.0);
    assert_eq!(v["per_image"][1]["ratio"], 3.0);
    assert_eq!(v["per_image"][1]["valid_pixels"], 2);
    assert_eq!(v["per_image"][1]["abs_rel"], 0.0);
    assert_eq!(v["mean"]["a1"], 1.0);
    assert_eq!(v["ratio_median"], 2.5);
    for k in COLUMN_NAMES {
        assert!(v["mean"][k].is_number() && v["per_image"][0][k].is_number(), "{k}");
    }
    // round trip
    let back: EvalSummary = serde_json::from_str(&s.to_json()).unwrap();
    assert_eq!(back, s);
    // inconsistent num_images is rejected
    let mut bad = v.clone();
    bad["num_images"] = 3.into();
    assert!(serde_json::from_value::<EvalSummary>(bad).is_err());
    // Monodepth2's print: ratio line, then the two table lines
    let text = s.to_string();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], " Scaling ratios | med: 2.500 | std: 0.200");
    assert_eq!(lines[1], "   abs_rel |   sq_rel |     rmse | rmse_log |       a1 |       a2 |       a3 | ");
    assert_eq!(lines[2], "&   0.000  &   0.000  &   0.000  &   0.000  &   1.000  &   1.000  &   1.000  \\\\");
    assert!(s.to_markdown().starts_with("| abs_rel | sq_rel |"));
    assert!(s.to_markdown().contains("med 2.500, std 0.200"));
}

// ---------------------------------------------------------------- properties

proptest! {
    #[test]
    fn invariances(pairs in proptest::collection::vec((0.01f64..100.0, 0.01f64..100.0), 1..50), s in 0.1f64..10.0) {
        let gt: Vec<f64> = pairs.iter().map(|p| p.0).collect();
        let pred: Vec<f64> = pairs.iter().map(|p| p.1).collect();
        let m = compute_depth_metrics(&gt, &pred).unwrap();
        prop_assert!(m.abs_rel >= 0.0 && m.sq_rel >= 0.0 && m.rmse >= 0.0 && m.rmse_log >= 0.0);
        prop_assert!(m.a1 <= m.a2 && m.a2 <= m.a3 && m.a3 <= 1.0 && m.a1 >= 0.0);
        // scaling both by s: abs_rel, rmse_log, δ invariant; rmse and sq_rel scale by s.
        let gs: Vec<f64> = gt.iter().map(|g| g * s).collect();
        let ps: Vec<f64> = pred.iter().map(|p| p * s).collect();
        let ms = compute_depth_metrics(&gs, &ps).unwrap();
        prop_assert!(close(ms.abs_rel, m.abs_rel, 1e-9));
        prop_assert!(close(ms.rmse_log, m.rmse_log, 1e-9) || (ms.rmse_log - m.rmse_log).abs() < 1e-9);
        prop_assert!(close(ms.rmse, s * m.rmse, 1e-9));
        prop_assert!(close(ms.sq_rel, s * m.sq_rel, 1e-9));
        // swapping gt and pred keeps rmse and the δ's (thresholds are symmetric)
        let sw = compute_depth_metrics(&pred, &gt).unwrap();
        prop_assert!(close(sw.rmse, m.rmse, 1e-12));
        prop_assert!(close(sw.rmse_log, m.rmse_log, 1e-12) || (sw.rmse_log - m.rmse_log).abs() < 1e-12);
    }
}
