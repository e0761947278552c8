//! Pictures and tables of a trained run: learning curves from `log.jsonl`, a grid of
//! image / GT / depth / attention / error tiles, and the markdown metric table of the demo.

use std::path::Path;
use std::sync::Arc;

use groco_core::dataset::KittiDataset;
use groco_core::geometry::Rgb8;
use groco_core::io::colormap::depth_to_magma_rgb;
use groco_core::DepthMap;
use groco_nn::depth_net::{DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M};
use groco_report::plot::{heatmap_rgb8, ImageGrid, LineChart, Series};
use tch::{Kind, Tensor};

use crate::logs::{grey_of, rgb_of};
use crate::model::Model;
use crate::validate::ValReport;

const BLUE: [u8; 3] = [31, 119, 180];
const ORANGE: [u8; 3] = [255, 127, 14];
const GREEN: [u8; 3] = [44, 160, 44];
const RED: [u8; 3] = [214, 39, 40];
const GREY: [u8; 3] = [120, 120, 120];

/// Errors writing report pictures.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: {source}")]
    Io { path: std::path::PathBuf, source: std::io::Error },
    #[error("{0}")]
    Other(String),
}

/// The series read back from a run's `log.jsonl`.
#[derive(Default, Debug)]
pub struct RunCurves {
    pub loss: Vec<(f64, f64)>,
    pub photometric: Vec<(f64, f64)>,
    pub pose_t: Vec<(f64, f64)>,
    pub theta: Vec<(f64, f64)>,
    pub attention: Vec<(f64, f64)>,
    pub val_ratio: Vec<(f64, f64)>,
    pub val_ratio_off: Vec<(f64, f64)>,
    pub val_abs_rel: Vec<(f64, f64)>,
    pub val_abs_rel_scaled: Vec<(f64, f64)>,
    pub val_trivial: Vec<(f64, f64)>,
    /// The attention against the true ground (validation frames with class maps).
    pub val_attention_iou: Vec<(f64, f64)>,
    pub val_attention_precision: Vec<(f64, f64)>,
    pub val_attention_near_rejected: Vec<(f64, f64)>,
}

/// Reads `RUN/log.jsonl`.
pub fn read_curves(run: &Path) -> Result<RunCurves, ReportError> {
    let path = run.join("log.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|source| ReportError::Io { path: path.clone(), source })?;
    let mut c = RunCurves::default();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else { continue };
        let step = v["step"].as_f64().unwrap_or(f64::NAN);
        let f = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
        match v["type"].as_str() {
            Some("train") => {
                let t = &v["terms"];
                c.loss.push((step, f(&t["total"])));
                c.photometric.push((step, f(&t["photometric"])));
                c.pose_t.push((step, f(&t["pose_translation_m"])));
                c.theta.push((step, f(&t["theta"])));
                c.attention.push((step, f(&t["mean_attention"])));
            }
            Some("val") => {
                let r = &v["report"];
                c.val_ratio.push((step, f(&r["ratio_all"])));
                c.val_ratio_off.push((step, f(&r["ratio_off_ground"])));
                c.val_abs_rel.push((step, f(&r["metric"]["abs_rel"])));
                c.val_abs_rel_scaled.push((step, f(&r["median_scaled"]["abs_rel"])));
                c.val_trivial.push((step, f(&r["trivial_abs_rel"])));
                let a = &r["attention"];
                if a.is_object() {
                    c.val_attention_iou.push((step, f(&a["iou"])));
                    c.val_attention_precision.push((step, f(&a["precision"])));
                    c.val_attention_near_rejected.push((step, f(&a["near_rejected"])));
                }
            }
            _ => {}
        }
    }
    Ok(c)
}

fn chart(title: &str, y_label: &str, series: Vec<(&str, &[(f64, f64)], [u8; 3])>) -> LineChart {
    let mut ch = LineChart::new(title, 480, 300);
    ch.x_label = "step".into();
    ch.y_label = y_label.into();
    for (name, pts, color) in series {
        if !pts.is_empty() {
            ch.series.push(Series { name: name.into(), points: pts.to_vec(), color });
        }
    }
    ch
}

fn hstack(images: &[Rgb8]) -> Rgb8 {
    let h = images.iter().map(|i| i.height).max().unwrap_or(0);
    let w: usize = images.iter().map(|i| i.width).sum();
    let mut data = vec![255u8; w * h * 3];
    let mut x0 = 0;
    for img in images {
        for y in 0..img.height {
            let src = &img.data[y * img.width * 3..(y + 1) * img.width * 3];
            data[(y * w + x0) * 3..(y * w + x0 + img.width) * 3].copy_from_slice(src);
        }
        x0 += img.width;
    }
    Rgb8 { width: w, height: h, data }
}

fn vstack(images: &[Rgb8]) -> Rgb8 {
    let w = images.iter().map(|i| i.width).max().unwrap_or(0);
    let h: usize = images.iter().map(|i| i.height).sum();
    let mut data = vec![255u8; w * h * 3];
    let mut y0 = 0;
    for img in images {
        for y in 0..img.height {
            let src = &img.data[y * img.width * 3..(y + 1) * img.width * 3];
            data[((y0 + y) * w) * 3..((y0 + y) * w + img.width) * 3].copy_from_slice(src);
        }
        y0 += img.height;
    }
    Rgb8 { width: w, height: h, data }
}

/// The learning curves of a run as one PNG (2×2 charts): scale ratios (whole image and off the
/// ground, target 1), AbsRel (metric, median-scaled, trivial), pose |t| (with `true_t_m` when
/// known) and θ, and the training loss; a third row with the attention against the true ground
/// (IoU, precision, near non-ground rejected) and the mean attention when validation measured it.
pub fn write_curves_png(run: &Path, out_png: &Path, true_t_m: Option<f64>) -> Result<RunCurves, ReportError> {
    let c = read_curves(run)?;
    let mut ratio = chart(
        "scale ratio median(gt)/median(pred)",
        "ratio",
        vec![("whole image", &c.val_ratio, BLUE), ("off the ground", &c.val_ratio_off, ORANGE)],
    );
    ratio.hlines.push((1.0, GREY, "metric (1.0)".into()));
    let absrel = chart(
        "validation AbsRel",
        "AbsRel",
        vec![
            ("metric", &c.val_abs_rel, BLUE),
            ("median-scaled", &c.val_abs_rel_scaled, GREEN),
            ("trivial (prior + const)", &c.val_trivial, RED),
        ],
    );
    let mut pose = chart(
        "pose |t| per frame and theta",
        "m / theta",
        vec![("|t| (m)", &c.pose_t, BLUE), ("theta", &c.theta, GREEN)],
    );
    if let Some(t) = true_t_m {
        pose.hlines.push((t, GREY, format!("true mean |t| {t:.2} m")));
    }
    let mut loss =
        chart("training loss", "loss", vec![("total", &c.loss, BLUE), ("photometric", &c.photometric, ORANGE)]);
    loss.log_y = true;
    let mut rows = vec![hstack(&[ratio.render(), absrel.render()]), hstack(&[pose.render(), loss.render()])];
    if !c.val_attention_iou.is_empty() {
        let attention = chart(
            "attention vs the true ground",
            "share",
            vec![
                ("IoU", &c.val_attention_iou, BLUE),
                ("precision", &c.val_attention_precision, GREEN),
                ("near non-ground rejected", &c.val_attention_near_rejected, ORANGE),
            ],
        );
        let mean = chart("mean attention (training)", "a'", vec![("mean a'", &c.attention, BLUE)]);
        rows.push(hstack(&[attention.render(), mean.render()]));
    }
    let img = vstack(&rows);
    groco_core::io::png::write_rgb8_png(out_png, img.width, img.height, &img.data)
        .map_err(|e| ReportError::Other(e.to_string()))?;
    Ok(c)
}

fn depth_tile(map: &DepthMap) -> Rgb8 {
    Rgb8 { width: map.width, height: map.height, data: depth_to_magma_rgb(map, 95.0) }
}

fn tensor_map(t: &Tensor) -> Result<DepthMap, ReportError> {
    groco_nn::tensor_to_depth_map(&t.to_device(tch::Device::Cpu)).map_err(|e| ReportError::Other(e.to_string()))
}

/// The model's clipped depth and attention of one frame (`rgb: 1×3×H×W`, `ground: 1×1×H×W`, CPU).
fn predict_frame(model: &Model, rgb: &Tensor, ground: &Tensor) -> Result<(Tensor, Option<Tensor>), ReportError> {
    model
        .predict(
            &rgb.to_device(model.device()),
            &ground.to_device(model.device()),
            DEFAULT_MIN_DEPTH_M,
            DEFAULT_MAX_DEPTH_M,
        )
        .map_err(|e| ReportError::Other(e.to_string()))
}

/// One grid row per listed dataset index: image, GT, then per model its depth, attention (GroCo)
/// and relative-error map (|pred−gt|/gt, 0..0.5, black = no GT). `models`: (label, model, median-scale?).
pub fn write_prediction_grid(
    out_png: &Path,
    ds: &Arc<KittiDataset>,
    indices: &[usize],
    models: &[(&str, &Model, bool)],
) -> Result<(), ReportError> {
    let (h, w) = (ds.options().height, ds.options().width);
    let cols = 2 + models.iter().map(|(_, m, _)| if m.depth.theta().is_some() { 3 } else { 2 }).sum::<usize>();
    let mut grid = ImageGrid::new(cols, w, h, 12);
    let t0 = ds.options().frame_offsets.iter().position(|&o| o == 0).unwrap_or(0);
    for &idx in indices {
        let s = ds.get(idx, 0).map_err(|e| ReportError::Other(e.to_string()))?;
        let img = &s.images[t0];
        let rgb = Tensor::from_slice(&img.data).view([1, 3, h as i64, w as i64]);
        let ground = Tensor::from_slice(&s.ground_m).view([1, 1, h as i64, w as i64]);
        grid.add(
            &rgb_of(&rgb.get(0)),
            &format!("{} {}", s.line.drive.split('/').next_back().unwrap_or(""), s.line.frame),
        );
        let gt_net = s.gt_depth_m.as_ref().map(|g| g.resized_nearest(w, h));
        match &gt_net {
            Some(g) => grid.add(&depth_tile(g), "ground truth"),
            None => grid.add(&Rgb8 { width: w, height: h, data: vec![0; w * h * 3] }, "no GT"),
        }
        for (label, model, median_scale) in models {
            let (pred, att) = predict_frame(model, &rgb, &ground)?;
            let mut p = tensor_map(&pred.get(0))?;
            if let (true, Some(g)) = (*median_scale, &gt_net) {
                let mut gv: Vec<f64> = Vec::new();
                let mut pv: Vec<f64> = Vec::new();
                for (a, b) in g.data_m.iter().zip(&p.data_m) {
                    if *a > 0.0 && *a < 80.0 {
                        gv.push(*a as f64);
                        pv.push(*b as f64);
                    }
                }
                let r = groco_core::eval::metrics::median_in_place(&mut gv).unwrap_or(1.0)
                    / groco_core::eval::metrics::median_in_place(&mut pv).unwrap_or(1.0);
                p.data_m.iter_mut().for_each(|v| *v *= r as f32);
            }
            grid.add(&depth_tile(&p), &format!("{label} depth{}", if *median_scale { " (med.)" } else { "" }));
            if let Some(a) = &att {
                grid.add(&grey_of(&a.get(0).to_kind(Kind::Float), 1.0), &format!("{label} attention"));
            }
            let err: Vec<f32> = match &gt_net {
                Some(g) => g
                    .data_m
                    .iter()
                    .zip(&p.data_m)
                    .map(|(&gv, &pv)| if gv > 0.0 { ((pv - gv).abs() / gv).min(0.5) } else { f32::NAN })
                    .collect(),
                None => vec![f32::NAN; w * h],
            };
            grid.add(&heatmap_rgb8(&err, w, h, Some((0.0, 0.5))), &format!("{label} |err|/gt 0-0.5"));
        }
    }
    let img = grid.render();
    groco_core::io::png::write_rgb8_png(out_png, img.width, img.height, &img.data)
        .map_err(|e| ReportError::Other(e.to_string()))
}

/// A markdown table of evaluation rows: (label, report, which metrics: median-scaled or metric).
pub fn metrics_table(rows: &[(String, &ValReport, bool)]) -> String {
    let mut s = String::from(
        "| model | scaling | AbsRel | SqRel | RMSE | RMSElog | δ<1.25 | δ<1.25² | δ<1.25³ | ratio (image) | ratio (off ground) | AbsRel off ground |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (label, r, scaled) in rows {
        let m = if *scaled { r.median_scaled.as_ref() } else { r.metric.as_ref() };
        let Some(m) = m else { continue };
        s += &format!(
            "| {label} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} | {} |\n",
            if *scaled { "median" } else { "none (metric)" },
            m.abs_rel,
            m.sq_rel,
            m.rmse,
            m.rmse_log,
            m.a1,
            m.a2,
            m.a3,
            if *scaled { "—".into() } else { format!("{:.3}", r.ratio_all) },
            if *scaled { "—".into() } else { format!("{:.3}", r.ratio_off_ground) },
            if *scaled { "—".into() } else { format!("{:.3}", r.abs_rel_off_ground) },
        );
    }
    s
}

/// The frames of `ds` with the most non-ground pixels in the bottom third of the true ground mask
/// (close vehicles, people, walls): the hardest for a ground attention. At most `k`, hardest first;
/// frames without a class map are skipped.
pub fn hardest_attention_frames(
    ds: &Arc<KittiDataset>,
    k: usize,
    max_images: usize,
) -> Result<Vec<usize>, ReportError> {
    let (w, h) = (ds.options().width, ds.options().height);
    let n = if max_images > 0 { ds.len().min(max_images) } else { ds.len() };
    let mut scored = Vec::new();
    for idx in 0..n {
        let s = ds.get(idx, 0).map_err(|e| ReportError::Other(e.to_string()))?;
        if let Some(mask) = &s.ground_mask {
            let near = mask[(h - h / 3) * w..].iter().filter(|&&g| g == 0).count();
            scored.push((near, idx));
        }
    }
    scored.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    Ok(scored.into_iter().take(k).map(|(_, i)| i).collect())
}

/// One row per listed frame: image, true ground, the model's attention, and the attention against
/// the true ground over the image (green: ground attended, red: non-ground attended, blue: ground
/// missed), labelled with the frame's precision and IoU. Needs a model with an attention and a
/// dataset opened with `ground_mask`.
pub fn write_attention_grid(
    out_png: &Path,
    ds: &Arc<KittiDataset>,
    indices: &[usize],
    model: &Model,
) -> Result<(), ReportError> {
    use groco_core::eval::attention::{AttentionCounts, ATTENTION_THRESHOLD};
    let (h, w) = (ds.options().height, ds.options().width);
    let mut grid = ImageGrid::new(4, w, h, 12);
    let t0 = ds.options().frame_offsets.iter().position(|&o| o == 0).unwrap_or(0);
    for &idx in indices {
        let s = ds.get(idx, 0).map_err(|e| ReportError::Other(e.to_string()))?;
        let Some(mask) = &s.ground_mask else { continue };
        let rgb = Tensor::from_slice(&s.images[t0].data).view([1, 3, h as i64, w as i64]);
        let ground = Tensor::from_slice(&s.ground_m).view([1, 1, h as i64, w as i64]);
        let (_, att) = predict_frame(model, &rgb, &ground)?;
        let Some(att) = att else {
            return Err(ReportError::Other("the model has no ground attention (a monodepth2 model?)".into()));
        };
        let att_map = tensor_map(&att.get(0).to_kind(Kind::Float))?;
        let image = rgb_of(&rgb.get(0));
        let truth: Vec<u8> = mask.iter().flat_map(|&g| if g > 0 { [230, 230, 230] } else { [25, 25, 25] }).collect();
        let mut overlay = image.clone();
        for (i, (&a, &g)) in att_map.data_m.iter().zip(mask).enumerate() {
            let tint = match (g > 0, a > ATTENTION_THRESHOLD) {
                (true, true) => Some(GREEN),
                (false, true) => Some(RED),
                (true, false) => Some(BLUE),
                (false, false) => None,
            };
            if let Some(c) = tint {
                for ch in 0..3 {
                    let p = &mut overlay.data[3 * i + ch];
                    *p = ((*p as u16 + 2 * c[ch] as u16) / 3) as u8;
                }
            }
        }
        let sc = AttentionCounts::of_image(&att_map.data_m, mask, w, h).map(|c| c.scores());
        let drive = s.line.drive.split('/').next_back().unwrap_or("");
        grid.add(&image, &format!("{drive} {}", s.line.frame));
        grid.add(&Rgb8 { width: w, height: h, data: truth }, "true ground");
        grid.add(&grey_of(&att.get(0).to_kind(Kind::Float), 1.0), "attention");
        let label = match sc {
            Some(sc) => format!("vs truth: precision {:.2} IoU {:.2}", sc.precision, sc.iou),
            None => "vs truth".to_string(),
        };
        grid.add(&overlay, &label);
    }
    if grid.is_empty() {
        return Err(ReportError::Other("no listed frame has a class map (true ground)".into()));
    }
    let img = grid.render();
    groco_core::io::png::write_rgb8_png(out_png, img.width, img.height, &img.data)
        .map_err(|e| ReportError::Other(e.to_string()))
}
