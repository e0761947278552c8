//! DDAD evaluation (Table 5 layout) on the shared DGP sample (`ddad_dgp_sample`: one scene, three
//! samples, only CAMERA_01 images present): an "oracle" predictor against an independent
//! computation, the unscaled ratio of a constant prediction in closed form, missing / unknown
//! cameras and a root without index, and a randomly initialised model end to end.

use std::path::PathBuf;

use groco_core::ddad::{ground_prior_for, project_lidar, DdadScene, DDAD_NATIVE_SIZE};
use groco_core::geometry::ground::{GroundOptions, GROCO_MAX_DEPTH_M};
use groco_core::geometry::Rgb8;
use groco_core::testing::shared_data;
use groco_core::DepthMap;
use groco_train::config::Config;
use groco_train::ddad_eval::*;
use groco_train::Model;

const SCENE: &str = "scene_01/scene_a8dc5ed1da0923563f85ea129f0e0a83e7fe1867.json";

fn root() -> PathBuf {
    shared_data().join("ddad_dgp_sample")
}

fn opts(cameras: &[&str]) -> DdadEvalOptions {
    DdadEvalOptions { cameras: cameras.iter().map(|c| c.to_string()).collect(), ..DdadEvalOptions::default() }
}

/// The trivial predictor: the ground prior where it is valid, 20 m elsewhere (network size).
fn oracle_depth(ground: &DepthMap) -> DepthMap {
    DepthMap::from_vec(
        ground.width,
        ground.height,
        ground.data_m.iter().map(|&g| if g > 0.0 { g } else { 20.0 }).collect(),
    )
}

fn oracle(_: &[Rgb8], grounds: &[DepthMap]) -> Result<Vec<DdadPrediction>, DdadEvalError> {
    Ok(grounds.iter().map(|g| DdadPrediction { depth_m: oracle_depth(g), mean_attention: 0.5 }).collect())
}

/// NumPy's median (mean of the two middle values for an even count), by full sort.
fn np_median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    assert!(n > 0);
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// The masked (`1e-3 < gt < 80`) GT values of every sample of the scene for `camera`, at native size.
fn masked_gt_per_sample(camera: &str) -> Vec<(DepthMap, Vec<usize>)> {
    let scene = DdadScene::load(&root().join(SCENE)).unwrap();
    let cam = &scene.cameras[camera];
    scene
        .samples
        .iter()
        .map(|s| {
            let pts = s.lidar_points_vehicle().unwrap();
            let gt = project_lidar(&pts, cam, DDAD_NATIVE_SIZE.0, DDAD_NATIVE_SIZE.1).unwrap();
            let idx: Vec<usize> = (0..gt.data_m.len())
                .filter(|&i| {
                    let g = gt.data_m[i] as f64;
                    g > 1e-3 && g < 80.0
                })
                .collect();
            (gt, idx)
        })
        .collect()
}

#[test]
fn oracle_abs_rel_equals_an_independent_computation_and_prints_table5() {
    let mut calls = Vec::new();
    let report = evaluate_ddad(&root(), &opts(&["CAMERA_01"]), oracle, |d, t| calls.push((d, t))).unwrap();
    assert_eq!(report.samples, 3);
    assert_eq!(report.cameras.len(), 1);
    assert!(report.left_out.is_empty());
    // The index lists a second scene that is not in the sample.
    assert!(report.warnings.iter().any(|w| w.contains("scene_02")), "{:?}", report.warnings);
    let r = &report.cameras[0];
    assert_eq!((r.camera.as_str(), r.images(), r.skipped), ("CAMERA_01", 3, 0));
    assert_eq!(calls.last(), Some(&(3, 3)));

    // Independent: ground prior at 320x192 → oracle → bilinear to native → mask → clamp → AbsRel.
    let scene = DdadScene::load(&root().join(SCENE)).unwrap();
    let cam = &scene.cameras["CAMERA_01"];
    let g =
        ground_prior_for(cam, 320, 192, &GroundOptions { max_depth_m: Some(GROCO_MAX_DEPTH_M), flip: false }).unwrap();
    let pred = oracle_depth(&g).resized_bilinear(DDAD_NATIVE_SIZE.0, DDAD_NATIVE_SIZE.1);
    let mut per_image = Vec::new();
    for (gt, idx) in masked_gt_per_sample("CAMERA_01") {
        assert!(idx.len() > 1000, "{} valid GT pixels", idx.len());
        let sum: f64 = idx
            .iter()
            .map(|&i| {
                let (gv, p) = (gt.data_m[i] as f64, (pred.data_m[i] as f64).clamp(1e-3, 80.0));
                (gv - p).abs() / gv
            })
            .sum();
        per_image.push(sum / idx.len() as f64);
    }
    let expect = per_image.iter().sum::<f64>() / 3.0;
    for ((name, e), want) in r.summary.per_image.iter().zip(&per_image) {
        assert!((e.metrics.abs_rel - want).abs() < 1e-9, "{name}: {} vs {want}", e.metrics.abs_rel);
    }
    assert!((r.summary.mean.abs_rel - expect).abs() < 1e-9, "{} vs {expect}", r.summary.mean.abs_rel);
    assert_eq!(r.summary.per_image[0].0, "scene_01/CAMERA_01/15569195938415230");
    assert_eq!(r.mean_attention, 0.5);
    assert_eq!(r.height_m, cam.height_m());

    let table = table5(&report.cameras);
    println!("{table}{}", camera_details(&report.cameras));
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines[0], "| Cam | AbsRel | SqRel | RMSE | RMSElog | δ1 | δ2 | δ3 |");
    assert_eq!(lines[1], "|---|---:|---:|---:|---:|---:|---:|---:|");
    let m = r.summary.mean;
    let row = format!(
        "| Front | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
        m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3
    );
    assert_eq!(lines[2], row);
    assert_eq!(lines[3], row.replace("Front", "Mean"));
    assert_eq!(lines.len(), 4);
}

#[test]
fn constant_prediction_ratio_is_median_gt_over_the_constant() {
    let c = 12.5f32;
    // Returned at the native size, so nothing is resampled: the ratio is exact.
    let constant = |imgs: &[Rgb8], _: &[DepthMap]| -> Result<Vec<DdadPrediction>, DdadEvalError> {
        let (w, h) = DDAD_NATIVE_SIZE;
        Ok(imgs
            .iter()
            .map(|_| DdadPrediction { depth_m: DepthMap::from_vec(w, h, vec![c; w * h]), mean_attention: f64::NAN })
            .collect())
    };
    // Batches of 2 + 1 samples.
    let o = DdadEvalOptions { batch_size: 2, ..opts(&["CAMERA_01"]) };
    let mut calls = Vec::new();
    let report = evaluate_ddad(&root(), &o, constant, |d, t| calls.push((d, t))).unwrap();
    assert_eq!(calls, [(2, 3), (3, 3)]);
    let r = &report.cameras[0];
    let gts = masked_gt_per_sample("CAMERA_01");
    let ratios: Vec<f64> =
        gts.iter().map(|(gt, idx)| np_median(idx.iter().map(|&i| gt.data_m[i] as f64).collect()) / c as f64).collect();
    assert!(ratios.windows(2).all(|w| w[0] != w[1]), "{ratios:?}");
    let expect = np_median(ratios.clone());
    assert!((r.ratio_median - expect).abs() < 1e-12 * expect, "{} vs {expect} ({ratios:?})", r.ratio_median);
    // No median scaling was applied: AbsRel is that of the constant itself.
    for ((gt, idx), (_, e)) in gts.iter().zip(&r.summary.per_image) {
        let want = idx.iter().map(|&i| (gt.data_m[i] as f64 - c as f64).abs() / gt.data_m[i] as f64).sum::<f64>()
            / idx.len() as f64;
        assert!((e.metrics.abs_rel - want).abs() < 1e-9, "{} vs {want}", e.metrics.abs_rel);
        assert_eq!(e.ratio, None);
    }
    assert!(r.mean_attention.is_nan());
}

#[test]
fn a_non_finite_prediction_is_an_error_naming_the_image() {
    // One NaN and one infinity in an otherwise constant map: refused, not clamped into the metrics.
    let poisoned = |imgs: &[Rgb8], _: &[DepthMap]| -> Result<Vec<DdadPrediction>, DdadEvalError> {
        let (w, h) = DDAD_NATIVE_SIZE;
        let mut d = vec![10.0f32; w * h];
        d[7] = f32::NAN;
        d[w * h / 2] = f32::INFINITY;
        Ok(imgs
            .iter()
            .map(|_| DdadPrediction { depth_m: DepthMap::from_vec(w, h, d.clone()), mean_attention: 0.5 })
            .collect())
    };
    let e = evaluate_ddad(&root(), &opts(&["CAMERA_01"]), poisoned, |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("CAMERA_01") && e.contains("2 of") && e.contains("not finite"), "{e}");
}

#[test]
fn missing_cameras_are_skipped_or_errors_and_bad_inputs_name_the_culprit() {
    // CAMERA_05 is listed in every sample, but no file is there: warned once, left out.
    let o = DdadEvalOptions { max_samples: 1, ..opts(&["CAMERA_01", "CAMERA_05"]) };
    let plan = plan_ddad(&root(), &o).unwrap();
    assert_eq!(plan.samples.len(), 1);
    assert_eq!((plan.cameras[0].images(), plan.cameras[1].images(), plan.cameras[1].skipped), (1, 0, 1));
    let w: Vec<&String> = plan.warnings.iter().filter(|w| w.contains("CAMERA_05")).collect();
    assert_eq!(w.len(), 1, "{:?}", plan.warnings);
    assert!(w[0].contains("left out") && w[0].contains("rgb/CAMERA_05/"), "{}", w[0]);
    let report = plan.run(oracle, |_, _| {}).unwrap();
    assert_eq!(report.cameras.iter().map(|c| c.camera.as_str()).collect::<Vec<_>>(), ["CAMERA_01"]);
    assert_eq!(report.left_out, ["CAMERA_05"]);
    assert_eq!(report.cameras[0].images(), 1);
    let table = table5(&report.cameras);
    assert!(!table.contains("Front-left") && table.lines().count() == 4, "{table}");

    // Without skipping, the missing file is an error naming it.
    let strict = DdadEvalOptions { skip_missing_images: false, ..o.clone() };
    let msg = plan_ddad(&root(), &strict).unwrap_err().to_string();
    assert!(msg.contains("rgb/CAMERA_05/") && msg.contains("not found"), "{msg}");

    // Only cameras without data: an error naming them.
    let e = plan_ddad(&root(), &opts(&["CAMERA_05", "CAMERA_06"])).unwrap_err();
    assert!(matches!(e, DdadEvalError::NoImages { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(msg.contains("CAMERA_05, CAMERA_06") && msg.contains("3 sample"), "{msg}");

    // A camera that is not calibrated: an error naming it and the scene.
    let e = plan_ddad(&root(), &opts(&["CAMERA_01", "CAMERA_77"])).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, DdadEvalError::UnknownCamera { .. }), "{e:?}");
    assert!(msg.contains("CAMERA_77") && msg.contains(SCENE) && msg.contains("CAMERA_01, CAMERA_05"), "{msg}");

    // A root without an index names the path.
    let no_index = root().join("scene_01");
    let msg = plan_ddad(&no_index, &opts(&["CAMERA_01"])).unwrap_err().to_string();
    assert!(msg.contains(&no_index.display().to_string()) && msg.contains("no dataset index"), "{msg}");

    // Unknown split; size not a multiple of 32.
    let msg = plan_ddad(&root(), &DdadEvalOptions { split: Some("2".into()), ..opts(&["CAMERA_01"]) })
        .unwrap_err()
        .to_string();
    assert!(msg.contains("\"2\"") && msg.contains("0, 1"), "{msg}");
    let msg = plan_ddad(&root(), &DdadEvalOptions { width: 300, ..opts(&["CAMERA_01"]) }).unwrap_err().to_string();
    assert!(msg.contains("300x192") && msg.contains("32"), "{msg}");

    // Camera names for the CLI.
    assert_eq!(parse_camera_list("01,05, 6,9").unwrap(), ["CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_09"]);
    assert_eq!(parse_camera_list("front,front-left,camera_06,back").unwrap(), parse_camera_list("1,5,6,9").unwrap());
    for bad in ["left", "CAMERA_", "123", "0", "CAMERA_x1"] {
        let e = parse_camera_list(bad).unwrap_err().to_string();
        assert!(e.contains(bad), "{e}");
    }
    assert_eq!(
        ["CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_09", "CAMERA_07"].map(camera_label),
        ["Front", "Front-left", "Front-right", "Back", "CAMERA_07"]
    );
}

#[test]
fn random_model_runs_end_to_end_and_batching_does_not_change_predictions() {
    tch::set_num_threads(2);
    tch::manual_seed(0);
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/overfit.toml");
    let cfg = Config::read(&path).unwrap();
    let model = Model::new(&cfg.model, &cfg.loss, GROCO_MAX_DEPTH_M, tch::Device::Cpu).unwrap();
    let mut inner = model_predictor(&model);
    let mut batches = Vec::new();
    // Each batch is also predicted image by image: batching must not change a value.
    let checked = |imgs: &[Rgb8], grounds: &[DepthMap]| -> Result<Vec<DdadPrediction>, DdadEvalError> {
        assert!(imgs.iter().all(|i| (i.width, i.height) == (128, 64)));
        batches.push(imgs.len());
        let out = inner(imgs, grounds)?;
        for k in 0..imgs.len() {
            let single = inner(&imgs[k..k + 1], &grounds[k..k + 1])?.remove(0);
            let diff = out[k].depth_m.data_m.iter().zip(&single.depth_m.data_m).map(|(a, b)| (a - b).abs());
            assert!(diff.fold(0f32, f32::max) < 1e-3);
            assert!((out[k].mean_attention - single.mean_attention).abs() < 1e-6);
        }
        Ok(out)
    };
    let o = DdadEvalOptions { width: 128, height: 64, batch_size: 2, ..opts(&["CAMERA_01"]) };
    let report = evaluate_ddad(&root(), &o, checked, |_, _| {}).unwrap();
    assert_eq!(batches, [2, 1]);
    let r = &report.cameras[0];
    assert_eq!(r.images(), 3);
    let m = r.summary.mean;
    assert!(m.to_array().iter().all(|v| v.is_finite()), "{m:?}");
    assert!(m.abs_rel > 0.0 && m.rmse > 0.0);
    assert!([m.a1, m.a2, m.a3].iter().all(|a| (0.0..=1.0).contains(a)) && m.a1 <= m.a2 && m.a2 <= m.a3);
    assert!(r.ratio_median.is_finite() && r.ratio_median > 0.0);
    assert!((0.0..=1.0).contains(&r.mean_attention), "{}", r.mean_attention);
}
