//! Run logs: `RUN/log.jsonl` (one JSON object per logged step or validation) and TensorBoard
//! event files under `RUN/tensorboard/` (scalars for every loss term, mean attention, θ, |t|, the
//! validation metrics; images of depth, attention and ground). Logging never stops training: a
//! write failure is reported once, as a `log` warning.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;

use groco_core::geometry::Rgb8;
use groco_core::io::colormap::depth_to_magma_rgb;
use groco_core::DepthMap;
use groco_report::tensorboard::TensorBoardWriter;
use serde_json::json;
use tch::{Kind, Tensor};

use crate::model::{LossTerms, ModelBatch, StepOutputs};
use crate::validate::ValReport;

/// JSONL + TensorBoard writer of one run.
pub struct RunLogger {
    jsonl: Option<File>,
    tb: Option<TensorBoardWriter>,
    warned: bool,
}

impl RunLogger {
    /// Opens (appends to, on resume) `RUN/log.jsonl` and starts a new TensorBoard event file.
    pub fn open(run: &Path, resume: bool) -> std::io::Result<Self> {
        let path = run.join("log.jsonl");
        let jsonl = OpenOptions::new().create(true).append(true).truncate(false).open(&path)?;
        if !resume {
            jsonl.set_len(0)?;
        }
        let tb = match TensorBoardWriter::create(&run.join("tensorboard")) {
            Ok(w) => Some(w),
            Err(e) => {
                log::warn!("no TensorBoard log: {e}");
                None
            }
        };
        Ok(RunLogger { jsonl: Some(jsonl), tb, warned: false })
    }

    fn warn(&mut self, what: &str, e: impl std::fmt::Display) {
        if !self.warned {
            log::warn!("could not write the {what} log: {e} (training goes on)");
            self.warned = true;
        }
    }

    fn line(&mut self, v: serde_json::Value) {
        if let Some(f) = &mut self.jsonl {
            if let Err(e) = writeln!(f, "{v}") {
                self.warn("JSONL", e);
            }
        }
    }

    fn scalars(&mut self, step: u64, values: &[(&str, f64)]) {
        let vals: Vec<(&str, f32)> =
            values.iter().filter(|(_, v)| v.is_finite()).map(|(k, v)| (*k, *v as f32)).collect();
        if let Some(tb) = &mut self.tb {
            if let Err(e) = tb.add_scalars(step as i64, &vals) {
                let msg = e.to_string();
                self.warn("TensorBoard", msg);
            }
        }
    }

    /// One training step's terms.
    pub fn step(&mut self, step: u64, epoch: u64, lr: f64, t: &LossTerms, elapsed_s: f64) {
        self.line(json!({"type": "train", "step": step, "epoch": epoch, "lr": lr, "time_s": elapsed_s, "terms": t}));
        self.scalars(
            step,
            &[
                ("loss/total", t.total),
                ("loss/photometric", t.photometric),
                ("loss/smoothness", t.smoothness),
                ("loss/const", t.loss_const),
                ("loss/reg", t.loss_reg),
                ("loss/ground_warp", t.ground_warp),
                ("attention/mean", t.mean_attention),
                ("model/theta", t.theta),
                ("pose/translation_m", t.pose_translation_m),
                ("loss/automasked_fraction", t.automasked),
                ("optim/lr", lr),
            ],
        );
    }

    /// A validation report.
    pub fn val(&mut self, step: u64, epoch: u64, r: &ValReport) {
        self.line(json!({"type": "val", "step": step, "epoch": epoch, "report": r}));
        let m = r.metric.as_ref().map(|m| m.abs_rel).unwrap_or(f64::NAN);
        let s = r.median_scaled.as_ref().map(|m| m.abs_rel).unwrap_or(f64::NAN);
        let d1 = r.metric.as_ref().map(|m| m.a1).unwrap_or(f64::NAN);
        self.scalars(
            step,
            &[
                ("val/abs_rel", m),
                ("val/abs_rel_median_scaled", s),
                ("val/a1", d1),
                ("val/ratio", r.ratio_all),
                ("val/ratio_off_ground", r.ratio_off_ground),
                ("val/ratio_ground", r.ratio_ground),
                ("val/abs_rel_off_ground", r.abs_rel_off_ground),
                ("val/trivial_abs_rel", r.trivial_abs_rel),
            ],
        );
        if let Some(a) = &r.attention {
            self.scalars(
                step,
                &[
                    ("val/attention_iou", a.iou),
                    ("val/attention_precision", a.precision),
                    ("val/attention_recall", a.recall),
                    ("val/attention_near_rejected", a.near_rejected),
                ],
            );
        }
        if let Some(tb) = &mut self.tb {
            let _ = tb.flush();
        }
    }

    /// Images of the first sample of a batch: target, depth (magma on disparity), attention, ground.
    pub fn images(&mut self, step: u64, batch: &ModelBatch, out: &StepOutputs) {
        let Some(tb) = &mut self.tb else { return };
        let t0 = batch.frame_offsets.iter().position(|&o| o == 0).unwrap_or(0);
        let mut items = vec![("image/target", rgb_of(&batch.images[t0].get(0)))];
        if let Some(d) = depth_rgb(&out.depth_fused_m.get(0)) {
            items.push(("image/depth", d));
        }
        if let Some(a) = &out.attention {
            items.push(("image/attention", grey_of(&a.get(0), 1.0)));
        }
        items.push(("image/ground", grey_of(&batch.ground_m.get(0), 100.0)));
        for (tag, img) in items {
            if let Err(e) = tb.add_image_rgb8(tag, step as i64, &img) {
                log::warn!("TensorBoard image {tag}: {e}");
                break;
            }
        }
    }

    pub fn finish(&mut self) {
        if let Some(tb) = &mut self.tb {
            let _ = tb.flush();
        }
        if let Some(f) = &mut self.jsonl {
            let _ = f.flush();
        }
    }
}

/// `3×H×W` [0,1] tensor → RGB8.
pub fn rgb_of(t: &Tensor) -> Rgb8 {
    let t = t.to_device(tch::Device::Cpu).to_kind(Kind::Float);
    let (h, w) = (t.size()[1] as usize, t.size()[2] as usize);
    let hwc = (t.permute([1, 2, 0]).clamp(0.0, 1.0) * 255.0).round().to_kind(Kind::Uint8).contiguous();
    let mut data = vec![0u8; h * w * 3];
    hwc.copy_data(&mut data, h * w * 3);
    Rgb8 { width: w, height: h, data }
}

/// `1×H×W` tensor → grey RGB8 with `value/max` mapped to 0..255.
pub fn grey_of(t: &Tensor, max: f64) -> Rgb8 {
    let t = t.to_device(tch::Device::Cpu).to_kind(Kind::Float);
    let (h, w) = (t.size()[1] as usize, t.size()[2] as usize);
    let g = (t.squeeze_dim(0) / max).clamp(0.0, 1.0) * 255.0;
    let g = g.round().to_kind(Kind::Uint8).contiguous();
    let mut grey = vec![0u8; h * w];
    g.copy_data(&mut grey, h * w);
    let data = grey.iter().flat_map(|&v| [v, v, v]).collect();
    Rgb8 { width: w, height: h, data }
}

/// Depth `1×H×W` → magma on disparity (95th percentile), as the inference preview.
pub fn depth_rgb(t: &Tensor) -> Option<Rgb8> {
    let map: DepthMap = groco_nn::tensor_to_depth_map(&t.to_device(tch::Device::Cpu)).ok()?;
    let data = depth_to_magma_rgb(&map, 95.0);
    Some(Rgb8 { width: map.width, height: map.height, data })
}
