//! Pure-Rust raster plots for training reports: line charts (loss curves, ratio-to-target curves) and
//! labelled image grids (images, depth, attention, error maps), drawn with an embedded 5×7 bitmap font
//! so no font files or plotting libraries are needed.
//!
//! Pixel convention: `Rgb8` rows top to bottom, x to the right; a chart's data-to-pixel mapping is
//! exposed through [`Axes`] so callers and tests can locate data on the image.

use std::path::Path;

use groco_core::geometry::Rgb8;
use groco_core::io::png::PngError;

// ---------------------------------------------------------------------------------------------
// Bitmap font: ASCII 32..=126, 5 columns × 7 rows, column-major, bit 0 = top row.

#[rustfmt::skip]
const FONT_5X7: [[u8; 5]; 95] = [
    [0x00, 0x00, 0x00, 0x00, 0x00], [0x00, 0x00, 0x5F, 0x00, 0x00], [0x00, 0x07, 0x00, 0x07, 0x00], // ' ' ! "
    [0x14, 0x7F, 0x14, 0x7F, 0x14], [0x24, 0x2A, 0x7F, 0x2A, 0x12], [0x23, 0x13, 0x08, 0x64, 0x62], // # $ %
    [0x36, 0x49, 0x55, 0x22, 0x50], [0x00, 0x05, 0x03, 0x00, 0x00], [0x00, 0x1C, 0x22, 0x41, 0x00], // & ' (
    [0x00, 0x41, 0x22, 0x1C, 0x00], [0x08, 0x2A, 0x1C, 0x2A, 0x08], [0x08, 0x08, 0x3E, 0x08, 0x08], // ) * +
    [0x00, 0x50, 0x30, 0x00, 0x00], [0x08, 0x08, 0x08, 0x08, 0x08], [0x00, 0x60, 0x60, 0x00, 0x00], // , - .
    [0x20, 0x10, 0x08, 0x04, 0x02], [0x3E, 0x51, 0x49, 0x45, 0x3E], [0x00, 0x42, 0x7F, 0x40, 0x00], // / 0 1
    [0x42, 0x61, 0x51, 0x49, 0x46], [0x21, 0x41, 0x45, 0x4B, 0x31], [0x18, 0x14, 0x12, 0x7F, 0x10], // 2 3 4
    [0x27, 0x45, 0x45, 0x45, 0x39], [0x3C, 0x4A, 0x49, 0x49, 0x30], [0x01, 0x71, 0x09, 0x05, 0x03], // 5 6 7
    [0x36, 0x49, 0x49, 0x49, 0x36], [0x06, 0x49, 0x49, 0x29, 0x1E], [0x00, 0x36, 0x36, 0x00, 0x00], // 8 9 :
    [0x00, 0x56, 0x36, 0x00, 0x00], [0x08, 0x14, 0x22, 0x41, 0x00], [0x14, 0x14, 0x14, 0x14, 0x14], // ; < =
    [0x00, 0x41, 0x22, 0x14, 0x08], [0x02, 0x01, 0x51, 0x09, 0x06], [0x32, 0x49, 0x79, 0x41, 0x3E], // > ? @
    [0x7E, 0x11, 0x11, 0x11, 0x7E], [0x7F, 0x49, 0x49, 0x49, 0x36], [0x3E, 0x41, 0x41, 0x41, 0x22], // A B C
    [0x7F, 0x41, 0x41, 0x22, 0x1C], [0x7F, 0x49, 0x49, 0x49, 0x41], [0x7F, 0x09, 0x09, 0x09, 0x01], // D E F
    [0x3E, 0x41, 0x49, 0x49, 0x7A], [0x7F, 0x08, 0x08, 0x08, 0x7F], [0x00, 0x41, 0x7F, 0x41, 0x00], // G H I
    [0x20, 0x40, 0x41, 0x3F, 0x01], [0x7F, 0x08, 0x14, 0x22, 0x41], [0x7F, 0x40, 0x40, 0x40, 0x40], // J K L
    [0x7F, 0x02, 0x0C, 0x02, 0x7F], [0x7F, 0x04, 0x08, 0x10, 0x7F], [0x3E, 0x41, 0x41, 0x41, 0x3E], // M N O
    [0x7F, 0x09, 0x09, 0x09, 0x06], [0x3E, 0x41, 0x51, 0x21, 0x5E], [0x7F, 0x09, 0x19, 0x29, 0x46], // P Q R
    [0x46, 0x49, 0x49, 0x49, 0x31], [0x01, 0x01, 0x7F, 0x01, 0x01], [0x3F, 0x40, 0x40, 0x40, 0x3F], // S T U
    [0x1F, 0x20, 0x40, 0x20, 0x1F], [0x3F, 0x40, 0x38, 0x40, 0x3F], [0x63, 0x14, 0x08, 0x14, 0x63], // V W X
    [0x07, 0x08, 0x70, 0x08, 0x07], [0x61, 0x51, 0x49, 0x45, 0x43], [0x00, 0x7F, 0x41, 0x41, 0x00], // Y Z [
    [0x02, 0x04, 0x08, 0x10, 0x20], [0x00, 0x41, 0x41, 0x7F, 0x00], [0x04, 0x02, 0x01, 0x02, 0x04], // \ ] ^
    [0x40, 0x40, 0x40, 0x40, 0x40], [0x00, 0x01, 0x02, 0x04, 0x00], [0x20, 0x54, 0x54, 0x54, 0x78], // _ ` a
    [0x7F, 0x48, 0x44, 0x44, 0x38], [0x38, 0x44, 0x44, 0x44, 0x20], [0x38, 0x44, 0x44, 0x48, 0x7F], // b c d
    [0x38, 0x54, 0x54, 0x54, 0x18], [0x08, 0x7E, 0x09, 0x01, 0x02], [0x0C, 0x52, 0x52, 0x52, 0x3E], // e f g
    [0x7F, 0x08, 0x04, 0x04, 0x78], [0x00, 0x44, 0x7D, 0x40, 0x00], [0x20, 0x40, 0x44, 0x3D, 0x00], // h i j
    [0x7F, 0x10, 0x28, 0x44, 0x00], [0x00, 0x41, 0x7F, 0x40, 0x00], [0x7C, 0x04, 0x18, 0x04, 0x78], // k l m
    [0x7C, 0x08, 0x04, 0x04, 0x78], [0x38, 0x44, 0x44, 0x44, 0x38], [0x7C, 0x14, 0x14, 0x14, 0x08], // n o p
    [0x08, 0x14, 0x14, 0x18, 0x7C], [0x7C, 0x08, 0x04, 0x04, 0x08], [0x48, 0x54, 0x54, 0x54, 0x20], // q r s
    [0x04, 0x3F, 0x44, 0x40, 0x20], [0x3C, 0x40, 0x40, 0x20, 0x7C], [0x1C, 0x20, 0x40, 0x20, 0x1C], // t u v
    [0x3C, 0x40, 0x30, 0x40, 0x3C], [0x44, 0x28, 0x10, 0x28, 0x44], [0x0C, 0x50, 0x50, 0x50, 0x3C], // w x y
    [0x44, 0x64, 0x54, 0x4C, 0x44], [0x00, 0x08, 0x36, 0x41, 0x00], [0x00, 0x00, 0x7F, 0x00, 0x00], // z { |
    [0x00, 0x41, 0x36, 0x08, 0x00], [0x08, 0x04, 0x08, 0x10, 0x08],                                 // } ~
];

/// Glyph cell: 5×7 ink plus one column of spacing (advance 6 px per character at scale 1).
pub const GLYPH_WIDTH: usize = 5;
pub const GLYPH_HEIGHT: usize = 7;
pub const GLYPH_ADVANCE: usize = 6;

/// The 5 column bitmaps of a character (bit 0 = top row); characters outside ASCII 32..=126 draw as '?'.
pub fn glyph(c: char) -> [u8; 5] {
    let code = c as u32;
    let idx = if (32..=126).contains(&code) { code - 32 } else { b'?' as u32 - 32 };
    FONT_5X7[idx as usize]
}

/// Width in pixels of `text` drawn at `scale` (no trailing spacing column).
pub fn text_width(text: &str, scale: usize) -> usize {
    let n = text.chars().count();
    if n == 0 {
        0
    } else {
        (n * GLYPH_ADVANCE - 1) * scale
    }
}

/// Sets one pixel, ignoring coordinates outside the image.
fn put(img: &mut Rgb8, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as usize) < img.width && (y as usize) < img.height {
        let i = 3 * (y as usize * img.width + x as usize);
        if let Some(px) = img.data.get_mut(i..i + 3) {
            px.copy_from_slice(&c);
        }
    }
}

fn fill_rect(img: &mut Rgb8, x0: i64, y0: i64, w: i64, h: i64, c: [u8; 3]) {
    let (xa, xb) = (x0.max(0), (x0 + w).min(img.width as i64));
    let (ya, yb) = (y0.max(0), (y0 + h).min(img.height as i64));
    for y in ya..yb {
        for x in xa..xb {
            put(img, x, y, c);
        }
    }
}

/// Draws `text` with its top-left corner at (`x`, `y`), each font pixel a `scale`×`scale` block;
/// clipped at the image border. Only glyph ink is written (the background is left untouched).
pub fn draw_text(img: &mut Rgb8, x: i64, y: i64, text: &str, color: [u8; 3], scale: usize) {
    let s = scale.max(1) as i64;
    for (i, ch) in text.chars().enumerate() {
        let gx0 = x + i as i64 * GLYPH_ADVANCE as i64 * s;
        for (col, bits) in glyph(ch).iter().enumerate() {
            for row in 0..GLYPH_HEIGHT {
                if bits >> row & 1 == 1 {
                    fill_rect(img, gx0 + col as i64 * s, y + row as i64 * s, s, s, color);
                }
            }
        }
    }
}

/// Draws `text` rotated 90° counter-clockwise (reading bottom to top), the glyph tops facing left;
/// (`x`, `y_bottom`) is the left end of the baseline-free box's bottom row.
pub fn draw_text_vertical(img: &mut Rgb8, x: i64, y_bottom: i64, text: &str, color: [u8; 3], scale: usize) {
    let s = scale.max(1) as i64;
    for (i, ch) in text.chars().enumerate() {
        let along0 = i as i64 * GLYPH_ADVANCE as i64 * s;
        for (col, bits) in glyph(ch).iter().enumerate() {
            for row in 0..GLYPH_HEIGHT {
                if bits >> row & 1 == 1 {
                    fill_rect(img, x + row as i64 * s, y_bottom - along0 - (col as i64 + 1) * s + 1, s, s, color);
                }
            }
        }
    }
}

/// Bresenham line between integer pixel centres.
fn draw_line_px(img: &mut Rgb8, (mut x0, mut y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let mut err = dx + dy;
    loop {
        put(img, x0, y0, c);
        if x0 == x1 && y0 == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x0 += sx;
        }
        if e2 <= dx {
            err += dx;
            y0 += sy;
        }
    }
}

/// Liang–Barsky clipping of the segment a→b to the rectangle [x0, x1]×[y0, y1].
fn clip_segment(a: (f64, f64), b: (f64, f64), r: (f64, f64, f64, f64)) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, a.0 - r.0), (dx, r.1 - a.0), (-dy, a.1 - r.2), (dy, r.3 - a.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some(((a.0 + t0 * dx, a.1 + t0 * dy), (a.0 + t1 * dx, a.1 + t1 * dy)))
}

// ---------------------------------------------------------------------------------------------
// Ticks.

/// `m · 10^k` computed so that decimal steps stay exact (0.1·3 = 0.3, not 0.30000000000000004).
fn tick_value(i: i64, m: f64, k: i32) -> f64 {
    if k >= 0 {
        i as f64 * m * 10f64.powi(k)
    } else {
        i as f64 * m / 10f64.powi(-k)
    }
}

/// Nice ticks (multiples of 1, 2 or 5 × 10^k), 4–6 of them when possible. `cover` = true: the first
/// tick ≤ `lo` and the last ≥ `hi` (auto-ranged axes); false: all ticks within [`lo`, `hi`].
fn nice_ticks_impl(lo: f64, hi: f64, cover: bool) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return if lo.is_finite() { vec![lo] } else { vec![] };
    }
    let e = ((hi - lo) / 5.0).log10().floor() as i32;
    let mut best: Option<(i64, f64, i32, i64, i64)> = None; // (score, m, k, i0, i1)
    for k in e - 1..=e + 1 {
        for m in [1.0, 2.0, 5.0] {
            let step = tick_value(1, m, k);
            let (a, b) = (lo / step, hi / step);
            let (i0, i1) =
                if cover { ((a + 1e-9).floor(), (b - 1e-9).ceil()) } else { ((a - 1e-9).ceil(), (b + 1e-9).floor()) };
            if !(i0.abs() < 1e15 && i1.abs() < 1e15) {
                continue;
            }
            let n = (i1 - i0) as i64 + 1;
            let score = if (4..=6).contains(&n) { (n - 5).abs() } else { 10 + (n - 5).abs() };
            if best.is_none_or(|b| score < b.0) {
                best = Some((score, m, k, i0 as i64, i1 as i64));
            }
        }
    }
    match best {
        Some((_, m, k, i0, i1)) => (i0..=i1).map(|i| tick_value(i, m, k)).collect(),
        None => vec![lo, hi],
    }
}

/// Nice ticks covering [`lo`, `hi`]: first ≤ `lo`, last ≥ `hi`, step 1, 2 or 5 × 10^k, 4–6 ticks.
pub fn nice_ticks(lo: f64, hi: f64) -> Vec<f64> {
    nice_ticks_impl(lo, hi, true)
}

/// Nice ticks inside [`lo`, `hi`] (for a fixed axis range), step 1, 2 or 5 × 10^k.
pub fn nice_ticks_within(lo: f64, hi: f64) -> Vec<f64> {
    nice_ticks_impl(lo, hi, false)
}

/// Log-axis ticks within [`lo`, `hi`] (both > 0): the decades, thinned to at most 6; with fewer than
/// 3 decades in range, 2× and 5× ticks are added.
fn log_ticks_within(lo: f64, hi: f64) -> Vec<f64> {
    let (a, b) = (lo.log10(), hi.log10());
    let (k0, k1) = ((a - 1e-9).ceil() as i32, (b + 1e-9).floor() as i32);
    let n = (k1 - k0 + 1).max(0);
    let stride = ((n + 5) / 6).max(1);
    let mut t: Vec<f64> = (k0..=k1).filter(|k| (k - k0) % stride == 0).map(|k| 10f64.powi(k)).collect();
    if n < 3 {
        t.clear();
        for k in k0 - 1..=k1 {
            for m in [1.0, 2.0, 5.0] {
                let v = m * 10f64.powi(k);
                if v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9) {
                    t.push(v);
                }
            }
        }
    }
    t
}

/// A tick label: enough decimals for `step`, exponent form for very large/small magnitudes.
fn format_tick(v: f64, step: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let e = a.log10().floor() as i32;
        let m = v / 10f64.powi(e);
        let ms = format!("{m:.1}");
        let ms = ms.strip_suffix(".0").unwrap_or(&ms);
        return format!("{ms}e{e}");
    }
    let decimals = if step > 0.0 { (-(step.log10() + 1e-9).floor()).max(0.0) as usize } else { 3 };
    format!("{:.*}", decimals.min(6), v)
}

// ---------------------------------------------------------------------------------------------
// Line chart.

/// One curve of a [`LineChart`].
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    pub name: String,
    /// (x, y) points in drawing order; non-finite points (and y ≤ 0 on a log axis) are skipped.
    pub points: Vec<(f64, f64)>,
    pub color: [u8; 3],
}

/// A line chart rendered to RGB8: white background, framed axes with 4–6 nice ticks, legend, title,
/// optional log y axis, and dashed horizontal reference lines (e.g. the ratio 1.0 target).
#[derive(Clone, Debug, PartialEq)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub log_y: bool,
    /// Fixed y range (data units); `None` = fitted to the data and hlines, widened to nice ticks.
    pub y_range: Option<(f64, f64)>,
    /// (y, colour, label) dashed horizontal lines; labelled ones appear in the legend.
    pub hlines: Vec<(f64, [u8; 3], String)>,
    pub width: usize,
    pub height: usize,
}

/// The resolved axes of a chart: the plot rectangle in pixels (inclusive bounds), the data ranges
/// and ticks, and the data→pixel mapping used for drawing.
#[derive(Clone, Debug, PartialEq)]
pub struct Axes {
    pub left: usize,
    pub top: usize,
    pub right: usize,
    pub bottom: usize,
    pub x_range: (f64, f64),
    /// In data units (not log10) also when `log_y`.
    pub y_range: (f64, f64),
    pub log_y: bool,
    pub x_ticks: Vec<f64>,
    pub y_ticks: Vec<f64>,
}

impl Axes {
    /// Pixel column (fractional) of data `x`: `left + (x − x0)/(x1 − x0)·(right − left)`.
    pub fn x_to_px(&self, x: f64) -> f64 {
        let (x0, x1) = self.x_range;
        self.left as f64 + (x - x0) / (x1 - x0) * (self.right - self.left) as f64
    }

    /// Pixel row (fractional) of data `y`: `bottom − (t(y) − t0)/(t1 − t0)·(bottom − top)` with
    /// t = log10 on a log axis (NaN for y ≤ 0 there), identity otherwise.
    pub fn y_to_px(&self, y: f64) -> f64 {
        let t = |v: f64| {
            if self.log_y {
                if v > 0.0 {
                    v.log10()
                } else {
                    f64::NAN
                }
            } else {
                v
            }
        };
        let (t0, t1) = (t(self.y_range.0), t(self.y_range.1));
        self.bottom as f64 - (t(y) - t0) / (t1 - t0) * (self.bottom - self.top) as f64
    }
}

const BLACK: [u8; 3] = [0, 0, 0];
const WHITE: [u8; 3] = [255, 255, 255];
const FRAME: [u8; 3] = [64, 64, 64];
const GRID: [u8; 3] = [228, 228, 228];
const LEGEND_BORDER: [u8; 3] = [160, 160, 160];

fn widen_degenerate(lo: f64, hi: f64) -> (f64, f64) {
    if hi > lo {
        (lo, hi)
    } else {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - d, hi + d)
    }
}

impl LineChart {
    /// An empty chart of the given size (no labels, linear axes, auto range).
    pub fn new(title: &str, width: usize, height: usize) -> Self {
        LineChart {
            title: title.into(),
            x_label: String::new(),
            y_label: String::new(),
            series: Vec::new(),
            log_y: false,
            y_range: None,
            hlines: Vec::new(),
            width,
            height,
        }
    }

    fn usable(&self, (x, y): (f64, f64)) -> bool {
        x.is_finite() && y.is_finite() && (!self.log_y || y > 0.0)
    }

    fn data_ranges(&self) -> ((f64, f64), Option<(f64, f64)>) {
        let (mut xr, mut yr) = (None::<(f64, f64)>, None::<(f64, f64)>);
        let grow = |r: &mut Option<(f64, f64)>, v: f64| {
            *r = Some(r.map_or((v, v), |(a, b)| (a.min(v), b.max(v))));
        };
        for p in self.series.iter().flat_map(|s| s.points.iter()).filter(|&&p| self.usable(p)) {
            grow(&mut xr, p.0);
            grow(&mut yr, p.1);
        }
        for &(y, _, _) in &self.hlines {
            if self.usable((0.0, y)) {
                grow(&mut yr, y);
            }
        }
        (xr.unwrap_or((0.0, 1.0)), yr)
    }

    /// Resolves ranges, ticks and the plot rectangle (the layout `render` draws into).
    pub fn axes(&self) -> Axes {
        let (xr, yr) = self.data_ranges();
        let (x0, x1) = widen_degenerate(xr.0, xr.1);
        let x_ticks = nice_ticks(x0, x1);
        let x_range = (x_ticks[0].min(x0), x_ticks[x_ticks.len() - 1].max(x1));

        let fixed = self.y_range.filter(|&(a, b)| a.is_finite() && b.is_finite() && b > a && (!self.log_y || a > 0.0));
        let (y_range, y_ticks) = if self.log_y {
            let r = fixed.unwrap_or_else(|| {
                let (a, b) = yr.unwrap_or((1.0, 10.0));
                let (k0, mut k1) = (a.log10().floor(), b.log10().ceil());
                if k1 <= k0 {
                    k1 = k0 + 1.0;
                }
                (10f64.powf(k0), 10f64.powf(k1))
            });
            (r, log_ticks_within(r.0, r.1))
        } else if let Some(r) = fixed {
            (r, nice_ticks_within(r.0, r.1))
        } else {
            let (a, b) = yr.unwrap_or((0.0, 1.0));
            let (a, b) = widen_degenerate(a, b);
            let t = nice_ticks(a, b);
            ((t[0].min(a), t[t.len() - 1].max(b)), t)
        };

        let y_step = if y_ticks.len() >= 2 { y_ticks[1] - y_ticks[0] } else { 1.0 };
        let x_step = if x_ticks.len() >= 2 { x_ticks[1] - x_ticks[0] } else { 1.0 };
        let y_label_w = y_ticks.iter().map(|&v| text_width(&self.y_tick_label(v, y_step), 1)).max().unwrap_or(0);
        let last_x_w = x_ticks.last().map_or(0, |&v| text_width(&format_tick(v, x_step), 1));

        let left = 6 + if self.y_label.is_empty() { 0 } else { GLYPH_HEIGHT + 6 } + y_label_w + 8;
        let top = if self.title.is_empty() { 10 } else { 8 + 2 * GLYPH_HEIGHT + 8 };
        let bottom_margin = 4 + 3 + GLYPH_HEIGHT + 6 + if self.x_label.is_empty() { 0 } else { GLYPH_HEIGHT + 6 };
        let right_margin = (last_x_w / 2 + 4).max(12);
        let right = self.width.saturating_sub(right_margin + 1).max(left + 1);
        let bottom = self.height.saturating_sub(bottom_margin + 1).max(top + 1);
        Axes { left, top, right, bottom, x_range, y_range, log_y: self.log_y, x_ticks, y_ticks }
    }

    fn y_tick_label(&self, v: f64, step: f64) -> String {
        if self.log_y {
            format_tick(v, v)
        } else {
            format_tick(v, step)
        }
    }

    /// Draws the chart; never fails (empty series and non-finite points are simply not drawn).
    pub fn render(&self) -> Rgb8 {
        let (w, h) = (self.width, self.height);
        let mut img = Rgb8 { width: w, height: h, data: vec![255; w * h * 3] };
        if w == 0 || h == 0 {
            return img;
        }
        let ax = self.axes();
        let (l, t, r, b) = (ax.left as i64, ax.top as i64, ax.right as i64, ax.bottom as i64);
        let rect = (l as f64, r as f64, t as f64, b as f64);

        // Grid.
        for &v in &ax.x_ticks {
            let x = ax.x_to_px(v).round() as i64;
            if (l..=r).contains(&x) {
                draw_line_px(&mut img, (x, t), (x, b), GRID);
            }
        }
        for &v in &ax.y_ticks {
            let y = ax.y_to_px(v).round() as i64;
            if (t..=b).contains(&y) {
                draw_line_px(&mut img, (l, y), (r, y), GRID);
            }
        }
        // Reference lines, dashed 5 on / 3 off.
        for &(v, c, _) in &self.hlines {
            let y = ax.y_to_px(v);
            if y.is_finite() && (t..=b).contains(&(y.round() as i64)) {
                for x in (l..=r).filter(|x| (x - l) % 8 < 5) {
                    put(&mut img, x, y.round() as i64, c);
                }
            }
        }
        // Series.
        for s in &self.series {
            let pts = self.pixel_points(s, &ax);
            if pts.len() == 1 {
                let (x, y) = (pts[0].0.round() as i64, pts[0].1.round() as i64);
                if (l..=r).contains(&x) && (t..=b).contains(&y) {
                    fill_rect(&mut img, x - 1, y - 1, 3, 3, s.color);
                }
            }
            for seg in pts.windows(2) {
                if let Some((p, q)) = clip_segment(seg[0], seg[1], rect) {
                    let pr = (p.0.round() as i64, p.1.round() as i64);
                    let qr = (q.0.round() as i64, q.1.round() as i64);
                    draw_line_px(&mut img, pr, qr, s.color);
                }
            }
        }
        // Frame and ticks.
        draw_line_px(&mut img, (l - 1, t - 1), (r + 1, t - 1), FRAME);
        draw_line_px(&mut img, (l - 1, b + 1), (r + 1, b + 1), FRAME);
        draw_line_px(&mut img, (l - 1, t - 1), (l - 1, b + 1), FRAME);
        draw_line_px(&mut img, (r + 1, t - 1), (r + 1, b + 1), FRAME);
        let x_step = if ax.x_ticks.len() >= 2 { ax.x_ticks[1] - ax.x_ticks[0] } else { 1.0 };
        let y_step = if ax.y_ticks.len() >= 2 { ax.y_ticks[1] - ax.y_ticks[0] } else { 1.0 };
        for &v in &ax.x_ticks {
            let x = ax.x_to_px(v).round() as i64;
            if (l..=r).contains(&x) {
                draw_line_px(&mut img, (x, b + 2), (x, b + 4), FRAME);
                let s = format_tick(v, x_step);
                draw_text(&mut img, x - text_width(&s, 1) as i64 / 2, b + 7, &s, BLACK, 1);
            }
        }
        for &v in &ax.y_ticks {
            let y = ax.y_to_px(v).round() as i64;
            if (t..=b).contains(&y) {
                draw_line_px(&mut img, (l - 4, y), (l - 2, y), FRAME);
                let s = self.y_tick_label(v, y_step);
                draw_text(&mut img, l - 7 - text_width(&s, 1) as i64, y - 3, &s, BLACK, 1);
            }
        }
        // Labels and title.
        if !self.x_label.is_empty() {
            let x = (l + r) / 2 - text_width(&self.x_label, 1) as i64 / 2;
            draw_text(&mut img, x, b + 7 + GLYPH_HEIGHT as i64 + 6, &self.x_label, BLACK, 1);
        }
        if !self.y_label.is_empty() {
            let y = (t + b) / 2 + text_width(&self.y_label, 1) as i64 / 2;
            draw_text_vertical(&mut img, 6, y, &self.y_label, BLACK, 1);
        }
        if !self.title.is_empty() {
            let x = w as i64 / 2 - text_width(&self.title, 2) as i64 / 2;
            draw_text(&mut img, x.max(2), 8, &self.title, BLACK, 2);
        }
        self.draw_legend(&mut img, &ax);
        img
    }

    fn draw_legend(&self, img: &mut Rgb8, ax: &Axes) {
        let mut items: Vec<(&str, [u8; 3], bool)> =
            self.series.iter().filter(|s| !s.name.is_empty()).map(|s| (s.name.as_str(), s.color, false)).collect();
        items.extend(self.hlines.iter().filter(|h| !h.2.is_empty()).map(|h| (h.2.as_str(), h.1, true)));
        if items.is_empty() {
            return;
        }
        let text_w = items.iter().map(|i| text_width(i.0, 1)).max().unwrap_or(0) as i64;
        let (bw, bh) = (6 + 14 + 5 + text_w + 6, items.len() as i64 * 11 + 5);
        let (bx, by) = self.legend_corner(ax, bw, bh);
        fill_rect(img, bx, by, bw, bh, WHITE);
        draw_line_px(img, (bx, by), (bx + bw - 1, by), LEGEND_BORDER);
        draw_line_px(img, (bx, by + bh - 1), (bx + bw - 1, by + bh - 1), LEGEND_BORDER);
        draw_line_px(img, (bx, by), (bx, by + bh - 1), LEGEND_BORDER);
        draw_line_px(img, (bx + bw - 1, by), (bx + bw - 1, by + bh - 1), LEGEND_BORDER);
        for (k, (name, c, dashed)) in items.into_iter().enumerate() {
            let y = by + 4 + k as i64 * 11;
            for dx in 0..14 {
                if !dashed || dx % 8 < 5 {
                    fill_rect(img, bx + 6 + dx, y + 2, 1, 2, c);
                }
            }
            draw_text(img, bx + 6 + 14 + 5, y, name, BLACK, 1);
        }
    }

    /// The drawable points of a series in (fractional) pixel coordinates.
    fn pixel_points(&self, s: &Series, ax: &Axes) -> Vec<(f64, f64)> {
        s.points.iter().filter(|&&p| self.usable(p)).map(|&(x, y)| (ax.x_to_px(x), ax.y_to_px(y))).collect()
    }

    /// Top-left pixel of a `bw`×`bh` legend box: the plot corner (top right, top left, bottom right,
    /// bottom left, in that order of preference) whose box hides the fewest points of the curves,
    /// sampled every pixel along each segment, so the legend never sits on the latest values.
    fn legend_corner(&self, ax: &Axes, bw: i64, bh: i64) -> (i64, i64) {
        let (l, t, r, b) = (ax.left as i64 + 4, ax.top as i64 + 4, ax.right as i64 - 4 - bw, ax.bottom as i64 - 4 - bh);
        let corners = [(r, t), (l, t), (r, b), (l, b)];
        let mut hidden = [0usize; 4];
        for s in &self.series {
            let pts = self.pixel_points(s, ax);
            let mut count = |x: f64, y: f64| {
                for (k, &(cx, cy)) in corners.iter().enumerate() {
                    if x >= cx as f64 && x < (cx + bw) as f64 && y >= cy as f64 && y < (cy + bh) as f64 {
                        hidden[k] += 1;
                    }
                }
            };
            if pts.len() == 1 {
                count(pts[0].0, pts[0].1);
            }
            for seg in pts.windows(2) {
                let ((x0, y0), (x1, y1)) = (seg[0], seg[1]);
                let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).clamp(1, 10_000);
                for i in 0..=n {
                    let f = i as f64 / n as f64;
                    count(x0 + f * (x1 - x0), y0 + f * (y1 - y0));
                }
            }
        }
        let best = (0..4).min_by_key(|&k| (hidden[k], k)).unwrap_or(0);
        corners[best]
    }

    /// The rendered chart as PNG bytes.
    pub fn to_png_bytes(&self) -> Result<Vec<u8>, PngError> {
        let img = self.render();
        groco_core::io::png::encode_rgb8_png(
            Path::new(&format!("<chart '{}'>", self.title)),
            img.width,
            img.height,
            &img.data,
        )
    }

    /// Renders and writes the chart as a PNG, atomically.
    pub fn write_png(&self, path: &Path) -> Result<(), PngError> {
        let img = self.render();
        groco_core::io::png::write_rgb8_png(path, img.width, img.height, &img.data)
    }
}

// ---------------------------------------------------------------------------------------------
// Image grid.

/// Nearest-neighbour resize (source pixel `floor((x + ½)·src_w/dst_w)`); a malformed source
/// (data length ≠ w·h·3 or empty) gives a mid-grey image.
pub fn resize_nearest(src: &Rgb8, width: usize, height: usize) -> Rgb8 {
    let mut out = Rgb8 { width, height, data: vec![128; width * height * 3] };
    if src.width == 0 || src.height == 0 || src.data.len() != src.width * src.height * 3 {
        return out;
    }
    for y in 0..height {
        let sy = (2 * y + 1) * src.height / (2 * height);
        for x in 0..width {
            let sx = (2 * x + 1) * src.width / (2 * width);
            let s = 3 * (sy * src.width + sx);
            let d = 3 * (y * width + x);
            out.data[d..d + 3].copy_from_slice(&src.data[s..s + 3]);
        }
    }
    out
}

/// Colours a scalar map (attention, error, …) with viridis over `range` (default: finite min..max);
/// non-finite values are black.
pub fn heatmap_rgb8(values: &[f32], width: usize, height: usize, range: Option<(f32, f32)>) -> Rgb8 {
    let finite = || values.iter().copied().filter(|v| v.is_finite());
    let (lo, hi) =
        range.unwrap_or_else(|| (finite().fold(f32::INFINITY, f32::min), finite().fold(f32::NEG_INFINITY, f32::max)));
    let span = if hi > lo { hi - lo } else { 1.0 };
    let mut data = Vec::with_capacity(width * height * 3);
    for i in 0..width * height {
        match values.get(i) {
            Some(v) if v.is_finite() => {
                let c = colorous::VIRIDIS.eval_continuous((((v - lo) / span).clamp(0.0, 1.0)) as f64);
                data.extend_from_slice(&[c.r, c.g, c.b]);
            }
            _ => data.extend_from_slice(&[0, 0, 0]),
        }
    }
    Rgb8 { width, height, data }
}

/// A grid of equally sized tiles with a text label above each, filled row by row (`cols` per row)
/// on a white background with `pad` pixels between and around tiles.
#[derive(Clone, Debug)]
pub struct ImageGrid {
    pub cols: usize,
    pub tile_width: usize,
    pub tile_height: usize,
    /// Height of the label strip above each tile (0 = no labels).
    pub label_height: usize,
    pub pad: usize,
    tiles: Vec<(Rgb8, String)>,
}

impl ImageGrid {
    /// An empty grid with 2 px padding.
    pub fn new(cols: usize, tile_width: usize, tile_height: usize, label_height: usize) -> Self {
        ImageGrid { cols: cols.max(1), tile_width, tile_height, label_height, pad: 2, tiles: Vec::new() }
    }

    /// Appends a tile (resized nearest-neighbour to the tile size if it differs) with its label.
    pub fn add(&mut self, tile: &Rgb8, label: &str) {
        let t = if tile.width == self.tile_width
            && tile.height == self.tile_height
            && tile.data.len() == tile.width * tile.height * 3
        {
            tile.clone()
        } else {
            resize_nearest(tile, self.tile_width, self.tile_height)
        };
        self.tiles.push((t, label.into()));
    }

    /// Number of tiles added.
    pub fn len(&self) -> usize {
        self.tiles.len()
    }

    /// True when no tile was added.
    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }

    /// Top-left pixel of tile `i`'s image (below its label strip).
    pub fn tile_origin(&self, i: usize) -> (usize, usize) {
        let cols = self.cols.max(1);
        let (c, r) = (i % cols, i / cols);
        let x = self.pad + c * (self.tile_width + self.pad);
        let y = self.pad + r * (self.label_height + self.tile_height + self.pad) + self.label_height;
        (x, y)
    }

    /// Size of the rendered grid.
    pub fn size(&self) -> (usize, usize) {
        let cols = self.cols.max(1);
        let rows = self.tiles.len().div_ceil(cols);
        (
            self.pad + cols * (self.tile_width + self.pad),
            self.pad + rows * (self.label_height + self.tile_height + self.pad),
        )
    }

    /// Draws all tiles and labels (labels truncated to the tile width).
    pub fn render(&self) -> Rgb8 {
        let (w, h) = self.size();
        let mut img = Rgb8 { width: w, height: h, data: vec![255; w * h * 3] };
        let max_chars = (self.tile_width + 1) / GLYPH_ADVANCE;
        for (i, (tile, label)) in self.tiles.iter().enumerate() {
            let (x0, y0) = self.tile_origin(i);
            for y in 0..self.tile_height {
                let s = 3 * y * self.tile_width;
                let d = 3 * ((y0 + y) * w + x0);
                img.data[d..d + 3 * self.tile_width].copy_from_slice(&tile.data[s..s + 3 * self.tile_width]);
            }
            if self.label_height > 0 && !label.is_empty() {
                let text: String = label.chars().take(max_chars).collect();
                let ty = (y0 - self.label_height) as i64 + (self.label_height as i64 - GLYPH_HEIGHT as i64) / 2;
                // Clip to the label strip so a short strip never paints over the tile.
                let mut strip = Rgb8 {
                    width: self.tile_width,
                    height: self.label_height,
                    data: vec![255; self.tile_width * self.label_height * 3],
                };
                draw_text(&mut strip, 0, ty - (y0 - self.label_height) as i64, &text, BLACK, 1);
                for y in 0..self.label_height {
                    let s = 3 * y * self.tile_width;
                    let d = 3 * ((y0 - self.label_height + y) * w + x0);
                    img.data[d..d + 3 * self.tile_width].copy_from_slice(&strip.data[s..s + 3 * self.tile_width]);
                }
            }
        }
        img
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_segment_keeps_inside_part() {
        let (a, b) = clip_segment((-10.0, 5.0), (20.0, 5.0), (0.0, 10.0, 0.0, 10.0)).unwrap();
        assert_eq!((a, b), ((0.0, 5.0), (10.0, 5.0)));
        assert!(clip_segment((-10.0, 20.0), (20.0, 20.0), (0.0, 10.0, 0.0, 10.0)).is_none());
    }

    #[test]
    fn tick_labels() {
        assert_eq!(format_tick(0.30000000000000004, 0.1), "0.3");
        assert_eq!(format_tick(2000.0, 500.0), "2000");
        assert_eq!(format_tick(1e-4, 1e-4), "1e-4");
        assert_eq!(format_tick(2.5e6, 5e5), "2.5e6");
        assert_eq!(format_tick(1.3, 0.1), "1.3");
        assert_eq!(format_tick(0.1, 0.1), "0.1");
        assert_eq!(format_tick(0.25, 0.05), "0.25");
        assert_eq!(format_tick(10.0, 10.0), "10");
    }
}
