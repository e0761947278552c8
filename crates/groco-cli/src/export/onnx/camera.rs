//! The ground prior as ONNX nodes: groco-core's camera-mode prior
//! (`plane_ground_form` of `CameraMount::Angles`) per pixel from per-image camera scalars, and
//! groco's zeroing beyond the maximum ground depth.

use super::builder::Graph;

/// `G` with values above `max_m` set to 0 (groco zeroes, it does not clamp).
pub fn zero_beyond(g: &mut Graph, prior: &str, max_m: f32) -> String {
    let max = g.scalar(max_m);
    let ok = g.bin("LessOrEqual", prior, &max);
    let zero = g.scalar(0.0);
    g.node("Where", &[&ok, prior, &zero], vec![])
}

/// The prior N×1×H×W from `cam` = [fx, fy, cx, cy, height_m, pitch_deg, roll_deg] (each `[N]`):
/// `n = (sin r, cos r·cos p, −cos r·sin p)`, `G(u, v) = h / (n.x/fx·u + n.y/fy·v + n.z −
/// n.x·cx/fx − n.y·cy/fy)`, 0 where that is not positive or not finite or above `max_m`.
pub fn ground_prior(g: &mut Graph, cam: &[String], h: i64, w: i64, max_m: f32) -> String {
    let shape = g.init_i64("camera_shape", &[-1, 1, 1, 1]);
    let c: Vec<String> = cam.iter().map(|x| g.node("Reshape", &[x, &shape], vec![])).collect();
    let (fx, fy, cx, cy, height) = (&c[0], &c[1], &c[2], &c[3], &c[4]);
    let deg = std::f32::consts::PI / 180.0;
    let p = g.bin_c("Mul", &c[5], deg);
    let r = g.bin_c("Mul", &c[6], deg);
    let (sp, cp, sr, cr) = (g.un("Sin", &p), g.un("Cos", &p), g.un("Sin", &r), g.un("Cos", &r));
    let ny = g.bin("Mul", &cr, &cp);
    let crsp = g.bin("Mul", &cr, &sp);
    let nz = g.un("Neg", &crsp);
    let a = g.bin("Div", &sr, fx);
    let b = g.bin("Div", &ny, fy);
    let acx = g.bin("Mul", &a, cx);
    let bcy = g.bin("Mul", &b, cy);
    let c0 = g.bin("Sub", &nz, &acx);
    let c0 = g.bin("Sub", &c0, &bcy);
    let us: Vec<f32> = (0..w).map(|u| u as f32).collect();
    let vs: Vec<f32> = (0..h).map(|v| v as f32).collect();
    let u = g.init_f32("pixel_u", &[1, 1, 1, w], &us);
    let v = g.init_f32("pixel_v", &[1, 1, h, 1], &vs);
    let au = g.bin("Mul", &a, &u);
    let bv = g.bin("Mul", &b, &v);
    let row = g.bin("Add", &bv, &c0);
    let den = g.bin("Add", &au, &row);
    let gr = g.bin("Div", height, &den);
    // NaN fails both comparisons; ±inf fails one of them.
    let zero = g.scalar(0.0);
    let pos = g.bin("Greater", &gr, &zero);
    let max = g.scalar(max_m);
    let near = g.bin("LessOrEqual", &gr, &max);
    let ok = g.bin("And", &pos, &near);
    g.node("Where", &[&ok, &gr, &zero], vec![])
}
