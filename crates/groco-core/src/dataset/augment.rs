//! Planar float images and torchvision's `ColorJitter` on them (Monodepth2's `color_aug`).
//!
//! The operations follow torchvision's tensor implementation (`adjust_brightness`,
//! `adjust_contrast`, `adjust_saturation`, `adjust_hue` on float images in `[0, 1]`), so the
//! result does not depend on 8-bit rounding between the steps. (GroCo calls them on PIL images,
//! which rounds to 8 bits after each step; the difference is below one grey level.)

use rand::Rng;

use super::options::ColorJitter;
use crate::geometry::ImageF32;

/// One draw of [`ColorJitter`]: the order of the four operations and their factors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JitterParams {
    /// A permutation of `0..4`: 0 brightness, 1 contrast, 2 saturation, 3 hue.
    pub order: [usize; 4],
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    /// Hue shift in `[−0.5, 0.5]` of the hue circle.
    pub hue: f32,
}

impl JitterParams {
    /// The identity (factors 1, no hue shift).
    pub fn identity() -> Self {
        Self { order: [0, 1, 2, 3], brightness: 1.0, contrast: 1.0, saturation: 1.0, hue: 0.0 }
    }

    /// Applies the four operations in `order` (torchvision semantics, clamped to `[0, 1]`).
    pub fn apply(&self, img: &mut ImageF32) {
        for &op in &self.order {
            match op {
                0 => adjust_brightness(img, self.brightness),
                1 => adjust_contrast(img, self.contrast),
                2 => adjust_saturation(img, self.saturation),
                _ => adjust_hue(img, self.hue),
            }
        }
    }
}

impl ColorJitter {
    /// Draws whether to jitter (probability `prob`) and, always, the parameters, from `rng`:
    /// a fixed number of draws so that later draws of the sample do not depend on the outcome.
    /// `None` = not jittered.
    pub fn draw(&self, rng: &mut impl Rng) -> Option<JitterParams> {
        let apply = rng.gen::<f64>() < self.prob;
        let mut order = [0usize, 1, 2, 3];
        for i in (1..4).rev() {
            let j = rng.gen_range(0..=i);
            order.swap(i, j);
        }
        let factor = |rng: &mut dyn rand::RngCore, x: f64| {
            let (lo, hi) = ((1.0 - x).max(0.0), 1.0 + x);
            (lo + (hi - lo) * rng.gen::<f64>()) as f32
        };
        let brightness = factor(rng, self.brightness);
        let contrast = factor(rng, self.contrast);
        let saturation = factor(rng, self.saturation);
        let hue = (self.hue * (2.0 * rng.gen::<f64>() - 1.0)) as f32;
        apply.then_some(JitterParams { order, brightness, contrast, saturation, hue })
    }
}

fn plane_len(img: &ImageF32) -> usize {
    img.width * img.height
}

/// `clamp(x·f, 0, 1)` (torchvision `adjust_brightness`).
pub fn adjust_brightness(img: &mut ImageF32, factor: f32) {
    for x in &mut img.data {
        *x = (*x * factor).clamp(0.0, 1.0);
    }
}

/// ITU-R 601-2 luma, torchvision's `rgb_to_grayscale` weights.
#[inline]
fn luma(r: f32, g: f32, b: f32) -> f32 {
    0.2989 * r + 0.587 * g + 0.114 * b
}

/// `clamp(f·x + (1−f)·mean(grey), 0, 1)` with the mean over the whole image (torchvision `adjust_contrast`).
pub fn adjust_contrast(img: &mut ImageF32, factor: f32) {
    let n = plane_len(img);
    if n == 0 {
        return;
    }
    let (r, rest) = img.data.split_at(n);
    let (g, b) = rest.split_at(n);
    let sum: f64 = (0..n).map(|i| luma(r[i], g[i], b[i]) as f64).sum();
    let mean = (sum / n as f64) as f32;
    for x in &mut img.data {
        *x = (factor * *x + (1.0 - factor) * mean).clamp(0.0, 1.0);
    }
}

/// `clamp(f·x + (1−f)·grey(x), 0, 1)` per pixel (torchvision `adjust_saturation`); 0 gives grey.
pub fn adjust_saturation(img: &mut ImageF32, factor: f32) {
    let n = plane_len(img);
    for i in 0..n {
        let (r, g, b) = (img.data[i], img.data[n + i], img.data[2 * n + i]);
        let grey = luma(r, g, b);
        for c in 0..3 {
            let x = &mut img.data[c * n + i];
            *x = (factor * *x + (1.0 - factor) * grey).clamp(0.0, 1.0);
        }
    }
}

/// Rotates the hue by `shift` (fraction of the circle) in HSV space (torchvision `adjust_hue`).
pub fn adjust_hue(img: &mut ImageF32, shift: f32) {
    if shift == 0.0 {
        return;
    }
    let n = plane_len(img);
    for i in 0..n {
        let (h, s, v) = rgb_to_hsv(img.data[i], img.data[n + i], img.data[2 * n + i]);
        let h = (h + shift).rem_euclid(1.0);
        let (r, g, b) = hsv_to_rgb(h, s, v);
        img.data[i] = r;
        img.data[n + i] = g;
        img.data[2 * n + i] = b;
    }
}

/// torchvision `_rgb2hsv` for one pixel: hue in `[0, 1)`.
pub fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let maxc = r.max(g).max(b);
    let minc = r.min(g).min(b);
    let eqc = maxc == minc;
    let cr = maxc - minc;
    let s = cr / if eqc { 1.0 } else { maxc };
    let div = if eqc { 1.0 } else { cr };
    let (rc, gc, bc) = ((maxc - r) / div, (maxc - g) / div, (maxc - b) / div);
    let h = if maxc == r {
        bc - gc
    } else if maxc == g {
        2.0 + rc - bc
    } else {
        4.0 + gc - rc
    };
    let h = (h / 6.0 + 1.0).rem_euclid(1.0);
    (h, s, maxc)
}

/// torchvision `_hsv2rgb` for one pixel.
pub fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let i = (i as i64).rem_euclid(6);
    let p = (v * (1.0 - s)).clamp(0.0, 1.0);
    let q = (v * (1.0 - s * f)).clamp(0.0, 1.0);
    let t = (v * (1.0 - s * (1.0 - f))).clamp(0.0, 1.0);
    match i {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}
