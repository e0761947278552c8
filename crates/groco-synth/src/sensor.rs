//! The camera's sensor and image pipeline ([`SensorStyle`]), applied to each rendered RGB8 frame
//! after ray casting (depth and class maps are untouched), in a camera's order: exposure, white
//! balance and vignetting on the renderer's linear values → optical blur → read noise → 8-bit →
//! JPEG round trip.
//!
//! A drive draws its [`SensorParams`] once from its seed, on a stream of its own (the world's draws
//! are unchanged); the per-frame exposure flicker and noise come from (seed, frame, camera). Same
//! inputs give identical bytes on any number of threads and with or without AVX2 (each frame is
//! processed sequentially; the AVX2 build of the row loops and the JPEG decoder's SIMD paths are
//! bit-identical to their baselines, tested; the encoder runs its scalar code, as its AVX2 code
//! gives other bytes). Parameters that are the identity (the classic style) return the frame
//! untouched.
//!
//! Cost on a 1242×375 frame, one thread: ~3–4 ms for exposure, white balance, vignetting and
//! noise; blur (σ 1.5 px) adds ~7 ms and the JPEG round trip ~10 ms, on the drives that draw them
//! (`cost_per_kitti_frame`, CPU time on the 2-core dev machine under load).

use std::sync::OnceLock;

use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

use crate::world::style::SensorStyle;

#[derive(Debug, thiserror::Error)]
pub enum SensorError {
    #[error("a {width}x{height} RGB frame needs {expected} bytes, got {got}")]
    Size { width: usize, height: usize, expected: usize, got: usize },
    #[error("JPEG round trip of a {width}x{height} frame at quality {quality}: {message}")]
    Jpeg { width: usize, height: usize, quality: u8, message: String },
}

/// The sensor of one drive, drawn from a [`SensorStyle`] (recorded per drive in `extrinsics.json`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SensorParams {
    /// Exposure offset (stops); each frame adds a uniform flicker within ±`exposure_jitter_ev`.
    pub exposure_ev: f64,
    pub exposure_jitter_ev: f64,
    /// White-balance gains (R, G, B).
    pub white_balance: [f64; 3],
    /// Share of brightness lost at the image corners (quadratic fall-off from the centre).
    pub vignetting: f64,
    /// Gaussian blur σ in pixels of the written frame; 0 = sharp.
    pub blur_sigma_px: f64,
    /// Gaussian read noise σ in grey levels (0..255).
    pub noise_sigma: f64,
    /// Quality of the JPEG round trip; `None` = not compressed.
    pub jpeg_quality: Option<u8>,
}

impl Default for SensorParams {
    /// The identity: a clean sensor.
    fn default() -> Self {
        Self {
            exposure_ev: 0.0,
            exposure_jitter_ev: 0.0,
            white_balance: [1.0; 3],
            vignetting: 0.0,
            blur_sigma_px: 0.0,
            noise_sigma: 0.0,
            jpeg_quality: None,
        }
    }
}

/// Blur below this σ (px) is not applied (its kernel is a delta to within 8-bit rounding).
const MIN_BLUR_SIGMA_PX: f64 = 0.05;
/// Stream constants: the drive's sensor draws and the per-frame draws.
const DRIVE_STREAM: u64 = 0x5E45_0C0A_3E9A_D7F1;
const FRAME_STREAM: u64 = 0x0F1C_CE12_7A3B_9D55;

/// SplitMix64 (as the world's generator), seeded apart from the world's streams.
struct SplitMix(u64);

/// SplitMix64's output function (a bijective 64-bit mix).
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SplitMix {
    #[inline]
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.0)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi]`; exactly `lo` when the range is a point.
    fn span(&mut self, (lo, hi): (f64, f64)) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

impl SensorParams {
    /// The drive's sensor. One draw per parameter in a fixed order, so each range only changes its
    /// own parameter.
    pub fn draw(style: &SensorStyle, drive_seed: u64) -> Self {
        let mut r = SplitMix(drive_seed ^ DRIVE_STREAM);
        let exposure_ev = r.span(style.exposure_ev);
        let mut white_balance = [1.0; 3];
        for g in &mut white_balance {
            *g = 1.0 + style.white_balance * (2.0 * r.unit() - 1.0);
        }
        let vignetting = r.span(style.vignetting);
        let noise_sigma = r.span(style.noise_sigma);
        let blurred = r.unit() < style.blur_prob;
        let blur = r.span(style.blur_px);
        let compressed = r.unit() < style.jpeg_prob;
        let (qlo, qhi) = (style.jpeg_quality.0.min(style.jpeg_quality.1), style.jpeg_quality.1);
        let quality = qlo as u64 + (((r.next() >> 32) * (qhi as u64 - qlo as u64 + 1)) >> 32);
        Self {
            exposure_ev,
            exposure_jitter_ev: style.exposure_jitter_ev,
            white_balance,
            vignetting,
            blur_sigma_px: if blurred && blur >= MIN_BLUR_SIGMA_PX { blur } else { 0.0 },
            noise_sigma,
            jpeg_quality: compressed.then_some(quality.clamp(1, 100) as u8),
        }
    }

    /// True when the pipeline leaves every frame unchanged (nothing is computed then).
    pub fn is_identity(&self) -> bool {
        *self == Self::default()
    }

    /// A short human description ("clean" for the identity).
    pub fn summary(&self) -> String {
        let mut parts = vec![];
        if self.exposure_ev != 0.0 || self.exposure_jitter_ev != 0.0 {
            parts.push(format!("exposure {:+.2} EV", self.exposure_ev));
        }
        if self.white_balance != [1.0; 3] {
            let [r, g, b] = self.white_balance;
            parts.push(format!("WB {r:.2}/{g:.2}/{b:.2}"));
        }
        if self.vignetting != 0.0 {
            parts.push(format!("vignetting {:.2}", self.vignetting));
        }
        if self.blur_sigma_px > 0.0 {
            parts.push(format!("blur σ {:.2} px", self.blur_sigma_px));
        }
        if self.noise_sigma != 0.0 {
            parts.push(format!("noise σ {:.2}", self.noise_sigma));
        }
        if let Some(q) = self.jpeg_quality {
            parts.push(format!("JPEG q{q}"));
        }
        if parts.is_empty() {
            "clean".into()
        } else {
            parts.join(", ")
        }
    }

    /// Applies the pipeline to one interleaved RGB8 frame (`camera` = KITTI camera index).
    pub fn apply(
        &self,
        rgb: &mut Vec<u8>,
        width: usize,
        height: usize,
        drive_seed: u64,
        frame: usize,
        camera: usize,
    ) -> Result<(), SensorError> {
        let expected = width * height * 3;
        if rgb.len() != expected {
            return Err(SensorError::Size { width, height, expected, got: rgb.len() });
        }
        if self.is_identity() {
            return Ok(());
        }
        let mut rng = SplitMix(mix(mix(drive_seed ^ FRAME_STREAM) ^ frame as u64) ^ camera as u64);
        let flicker = self.exposure_jitter_ev * (2.0 * rng.unit() - 1.0);
        let gain = (self.exposure_ev + flicker).exp2();
        let gains = self.white_balance.map(|g| (g * gain) as f32);
        let tone = Tone::new(gains, self.vignetting as f32, width, height);
        let mut noise = Noise { sigma: self.noise_sigma as f32, rng, row: vec![0.0; width * 3] };
        let kernel = (self.blur_sigma_px > 0.0).then(|| gaussian_kernel(self.blur_sigma_px));
        if kernel.is_some() || !tone.is_identity() || noise.sigma > 0.0 {
            process_rows(rgb, width, height, &tone, &mut noise, kernel.as_deref(), true);
        }
        if let Some(q) = self.jpeg_quality {
            *rgb = jpeg_round_trip(rgb, width, height, q)?;
        }
        Ok(())
    }
}

/// Exposure × white balance × vignetting: a per-channel gain times a radial fall-off
/// `1 − s·r²` (r = 1 at the corners).
struct Tone {
    gains: [f32; 3],
    vignetting: f32,
    /// Per interleaved column `3x + c`: the channel's gain and `s·r²` of column x.
    col_gain: Vec<f32>,
    col_fall: Vec<f32>,
    /// Per row: `s·r²` of row y.
    row_fall: Vec<f32>,
}

impl Tone {
    fn new(gains: [f32; 3], vignetting: f32, width: usize, height: usize) -> Self {
        let (cx, cy) = (width as f32 / 2.0, height as f32 / 2.0);
        let r2 = (cx * cx + cy * cy).max(f32::MIN_POSITIVE);
        let fall = |d: f32| vignetting * (d * d / r2);
        let col_gain = (0..width).flat_map(|_| gains).collect();
        let col_fall = (0..width).flat_map(|x| [fall(x as f32 + 0.5 - cx); 3]).collect();
        let row_fall = (0..height).map(|y| fall(y as f32 + 0.5 - cy)).collect();
        Self { gains, vignetting, col_gain, col_fall, row_fall }
    }

    fn is_identity(&self) -> bool {
        self.gains == [1.0; 3] && self.vignetting == 0.0
    }

    /// One row of 8-bit values to toned linear values.
    #[inline(always)]
    fn row(&self, y: usize, src: &[u8], out: &mut [f32]) {
        let a = 1.0 - self.row_fall[y];
        for (((o, &s), &g), &f) in out.iter_mut().zip(src).zip(&self.col_gain).zip(&self.col_fall) {
            *o = s as f32 * (g * (a - f));
        }
    }
}

/// Gaussian read noise from a table of normal quantiles (fast and exact in σ), then rounding to 8 bits.
struct Noise {
    sigma: f32,
    rng: SplitMix,
    /// Scratch: one row of noise.
    row: Vec<f32>,
}

const NOISE_TABLE_BITS: u32 = 12;

/// 4096 standard-normal quantiles Φ⁻¹((i + ½)/4096), rescaled to unit variance (mean 0 by symmetry).
fn normal_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let n = 1usize << NOISE_TABLE_BITS;
        let upper: Vec<f64> = (n / 2..n).map(|i| inverse_normal_cdf((i as f64 + 0.5) / n as f64)).collect();
        let var = 2.0 * upper.iter().map(|z| z * z).sum::<f64>() / n as f64;
        let s = var.sqrt();
        let mut t: Vec<f32> = upper.iter().rev().map(|z| (-z / s) as f32).collect();
        t.extend(upper.iter().map(|z| (z / s) as f32));
        t
    })
}

/// Φ⁻¹(p) for p in (0, 1): Acklam's rational approximation (relative error < 1.2e-9).
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] =
        [-5.447609879822406e1, 1.615858368580409e2, -1.556989798598866e2, 6.680131188771972e1, -1.328068155288572e1];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [7.784695709041462e-3, 3.224671290700398e-1, 2.445134137142996, 3.754408661907416];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

impl Noise {
    /// Adds noise to one row of linear values and rounds them into `out` (saturating at 0 and 255).
    #[inline(always)]
    fn quantise_row(&mut self, row: &[f32], out: &mut [u8]) {
        if self.sigma == 0.0 {
            for (o, &v) in out.iter_mut().zip(row) {
                *o = (v + 0.5) as u8;
            }
            return;
        }
        let table = normal_table();
        let mask = (1u64 << NOISE_TABLE_BITS) - 1;
        // One 64-bit draw per five values (12-bit table indices).
        for chunk in self.row.chunks_mut(5) {
            let bits = self.rng.next();
            for (c, z) in chunk.iter_mut().enumerate() {
                *z = self.sigma * table[((bits >> (c as u32 * NOISE_TABLE_BITS)) & mask) as usize];
            }
        }
        for ((o, &v), &z) in out.iter_mut().zip(row).zip(&self.row) {
            *o = (v + z + 0.5) as u8;
        }
    }
}

/// Normalised Gaussian taps of σ `sigma` px, radius ⌈3σ⌉.
fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as i64;
    let w: Vec<f64> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|x| (x / sum) as f32).collect()
}

/// Whether the CPU runs the AVX2 build of the row loops ([`process_rows_wide`]).
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Tone, blur (when `kernel`), noise and rounding of a frame in place; `allow_wide` = false forces
/// the baseline build. Both builds give identical bytes: the loops only multiply, add and convert
/// (IEEE, no fused multiply-add), in the same order.
fn process_rows(
    rgb: &mut [u8],
    width: usize,
    height: usize,
    tone: &Tone,
    noise: &mut Noise,
    kernel: Option<&[f32]>,
    allow_wide: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if allow_wide && has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { process_rows_wide(rgb, width, height, tone, noise, kernel) };
        return;
    }
    let _ = allow_wide;
    process_rows_inline(rgb, width, height, tone, noise, kernel)
}

/// [`process_rows_inline`] compiled for AVX2 (every hot function is `#[inline(always)]`).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn process_rows_wide(
    rgb: &mut [u8],
    width: usize,
    height: usize,
    tone: &Tone,
    noise: &mut Noise,
    kernel: Option<&[f32]>,
) {
    process_rows_inline(rgb, width, height, tone, noise, kernel)
}

#[inline(always)]
fn process_rows_inline(
    rgb: &mut [u8],
    width: usize,
    height: usize,
    tone: &Tone,
    noise: &mut Noise,
    kernel: Option<&[f32]>,
) {
    let n = width * 3;
    let mut toned = vec![0f32; n];
    let Some(k) = kernel else {
        for (y, row) in rgb.chunks_exact_mut(n).enumerate() {
            tone.row(y, row, &mut toned);
            noise.quantise_row(&toned, row);
        }
        return;
    };
    // Separable Gaussian blur streamed over rows: each source row is toned and blurred
    // horizontally once into a ring of the 2r + 1 rows the vertical taps need (the working set
    // stays in cache). In place: output row y is written after source rows up to y + r were read,
    // and no source row below y is read again.
    let r = k.len() / 2;
    let slots = k.len();
    let mut ring = vec![0f32; slots * n];
    let mut pad = vec![0f32; n + 6 * r];
    let mut vrow = vec![0f32; n];
    let slot = |yy: isize| yy.rem_euclid(slots as isize) as usize;
    let src_row = |yy: isize| yy.clamp(0, height as isize - 1) as usize;
    for yy in -(r as isize)..=r as isize {
        let src = src_row(yy);
        tone.row(src, &rgb[src * n..(src + 1) * n], &mut toned);
        let at = slot(yy);
        horizontal_taps(&toned, &mut pad, k, &mut ring[at * n..(at + 1) * n]);
    }
    let mut rows: Vec<usize> = vec![0; slots];
    for y in 0..height {
        let yi = y as isize;
        if y > 0 {
            let (yy, src) = (yi + r as isize, src_row(yi + r as isize));
            tone.row(src, &rgb[src * n..(src + 1) * n], &mut toned);
            let at = slot(yy);
            horizontal_taps(&toned, &mut pad, k, &mut ring[at * n..(at + 1) * n]);
        }
        for (d, row) in rows.iter_mut().enumerate() {
            *row = slot(yi + d as isize - r as isize) * n;
        }
        vertical_taps(&ring, &rows, k, &mut vrow);
        noise.quantise_row(&vrow, &mut rgb[y * n..(y + 1) * n]);
    }
}

/// Floats per register block of the tap loops (whole vectors at SSE2 and AVX2 widths).
const BLOCK: usize = 16;

/// One row blurred horizontally with edges replicated:
/// `out[i] = k_r·p[i] + Σ_j k_{r+j}·(p[i − 3j] + p[i + 3j])`, computed in register blocks.
#[inline(always)]
fn horizontal_taps(row: &[f32], pad: &mut [f32], k: &[f32], out: &mut [f32]) {
    let r = k.len() / 2;
    let n = row.len();
    pad[3 * r..3 * r + n].copy_from_slice(row);
    for j in 0..r {
        pad.copy_within(3 * r..3 * r + 3, 3 * j);
        pad.copy_within(3 * r + n - 3..3 * r + n, 3 * r + n + 3 * j);
    }
    let tap = |i: usize, len: usize, acc: &mut [f32]| {
        for (a, &c) in acc.iter_mut().zip(&pad[3 * r + i..3 * r + i + len]) {
            *a = k[r] * c;
        }
        for j in 1..=r {
            let (lo, hi) = (&pad[3 * (r - j) + i..3 * (r - j) + i + len], &pad[3 * (r + j) + i..3 * (r + j) + i + len]);
            for ((a, &x), &y) in acc.iter_mut().zip(lo).zip(hi) {
                *a += k[r + j] * (x + y);
            }
        }
    };
    blocked(out, tap);
}

/// One output row from the ring's rows (`rows[d]` = offset of the row at vertical offset d − r):
/// `out[i] = k_r·R_0[i] + Σ_j k_{r+j}·(R_{−j}[i] + R_{+j}[i])`.
#[inline(always)]
fn vertical_taps(ring: &[f32], rows: &[usize], k: &[f32], out: &mut [f32]) {
    let r = k.len() / 2;
    let tap = |i: usize, len: usize, acc: &mut [f32]| {
        for (a, &c) in acc.iter_mut().zip(&ring[rows[r] + i..rows[r] + i + len]) {
            *a = k[r] * c;
        }
        for j in 1..=r {
            let (lo, hi) =
                (&ring[rows[r - j] + i..rows[r - j] + i + len], &ring[rows[r + j] + i..rows[r + j] + i + len]);
            for ((a, &x), &y) in acc.iter_mut().zip(lo).zip(hi) {
                *a += k[r + j] * (x + y);
            }
        }
    };
    blocked(out, tap);
}

/// Fills `out` block by block with `f(start, len, block)`: full blocks in registers, then the tail.
#[inline(always)]
fn blocked(out: &mut [f32], f: impl Fn(usize, usize, &mut [f32])) {
    let mut acc = [0f32; BLOCK];
    let full = out.len() / BLOCK * BLOCK;
    for i in (0..full).step_by(BLOCK) {
        f(i, BLOCK, &mut acc);
        out[i..i + BLOCK].copy_from_slice(&acc);
    }
    let tail = out.len() - full;
    f(full, tail, &mut acc[..tail]);
    out[full..].copy_from_slice(&acc[..tail]);
}

/// Encodes the frame as a baseline JPEG at `quality` with 4:2:0 chroma (as camera JPEGs) and decodes
/// it back (RGB8, same size). The encoder runs its scalar code (its AVX2 path gives other bytes);
/// the decoder's SIMD paths give the scalar path's bytes (tested).
fn jpeg_round_trip(rgb: &[u8], width: usize, height: usize, quality: u8) -> Result<Vec<u8>, SensorError> {
    jpeg_round_trip_with(rgb, width, height, quality, true)
}

fn jpeg_round_trip_with(
    rgb: &[u8],
    width: usize,
    height: usize,
    quality: u8,
    decoder_simd: bool,
) -> Result<Vec<u8>, SensorError> {
    let err = |message: String| SensorError::Jpeg { width, height, quality, message };
    let (w, h) = match (u16::try_from(width), u16::try_from(height)) {
        (Ok(w), Ok(h)) => (w, h),
        _ => return Err(err("JPEG frames are at most 65535 px on a side".into())),
    };
    let mut bytes = Vec::with_capacity(rgb.len() / 8);
    let mut encoder = jpeg_encoder::Encoder::new(&mut bytes, quality);
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_2);
    encoder.encode(rgb, w, h, jpeg_encoder::ColorType::Rgb).map_err(|e| err(format!("encoding: {e}")))?;
    let options = DecoderOptions::default().set_use_unsafe(decoder_simd).jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(&bytes), options);
    let out = decoder.decode().map_err(|e| err(format!("decoding: {e:?}")))?;
    let size = decoder.info().map(|i| (i.width as usize, i.height as usize));
    if size != Some((width, height)) || out.len() != rgb.len() {
        return Err(err(format!("decoded {size:?} with {} bytes", out.len())));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::WorldStyle;

    fn grey(width: usize, height: usize, v: u8) -> Vec<u8> {
        vec![v; width * height * 3]
    }

    /// A textured test frame (gradients and a checkerboard).
    fn pattern(width: usize, height: usize) -> Vec<u8> {
        let mut out = Vec::with_capacity(width * height * 3);
        for y in 0..height {
            for x in 0..width {
                let check: u8 = if (x / 8 + y / 8) % 2 == 0 { 60 } else { 0 };
                out.extend([(x * 150 / width) as u8 + check, (y * 200 / height) as u8, 100 + check]);
            }
        }
        out
    }

    fn only(f: impl FnOnce(&mut SensorParams)) -> SensorParams {
        let mut p = SensorParams::default();
        f(&mut p);
        p
    }

    #[test]
    fn the_classic_style_draws_the_identity_and_leaves_frames_untouched() {
        for seed in 0..20 {
            let p = SensorParams::draw(&WorldStyle::classic().sensor, seed);
            assert!(p.is_identity(), "{p:?}");
            let before = pattern(97, 41);
            let mut rgb = before.clone();
            p.apply(&mut rgb, 97, 41, seed, 3, 2).unwrap();
            assert_eq!(rgb, before);
        }
        assert_eq!(SensorParams::default().summary(), "clean");
    }

    #[test]
    fn one_stop_more_exposure_doubles_mid_greys() {
        let p = only(|p| p.exposure_ev = 1.0);
        for v in [20u8, 60, 100, 127] {
            let mut rgb = grey(64, 32, v);
            p.apply(&mut rgb, 64, 32, 1, 0, 2).unwrap();
            assert!(rgb.iter().all(|&x| (x as i32 - 2 * v as i32).abs() <= 1), "{v} -> {}", rgb[0]);
        }
        // Saturates at 255; −1 EV halves.
        let mut rgb = grey(8, 8, 200);
        p.apply(&mut rgb, 8, 8, 1, 0, 2).unwrap();
        assert!(rgb.iter().all(|&x| x == 255));
        let mut rgb = grey(8, 8, 100);
        only(|p| p.exposure_ev = -1.0).apply(&mut rgb, 8, 8, 1, 0, 2).unwrap();
        assert!(rgb.iter().all(|&x| x == 50));
    }

    #[test]
    fn white_balance_and_vignetting_act_as_described() {
        let mut rgb = grey(16, 16, 100);
        only(|p| p.white_balance = [1.1, 1.0, 0.9]).apply(&mut rgb, 16, 16, 1, 0, 2).unwrap();
        assert_eq!(&rgb[..3], &[110, 100, 90]);
        let (w, h) = (201, 101);
        let mut rgb = grey(w, h, 200);
        only(|p| p.vignetting = 0.3).apply(&mut rgb, w, h, 1, 0, 2).unwrap();
        let at = |x: usize, y: usize| rgb[(y * w + x) * 3] as f64;
        assert!(at(100, 50) >= 199.0, "centre {}", at(100, 50));
        assert!((at(0, 0) - 200.0 * 0.7).abs() < 3.0, "corner {}", at(0, 0));
        assert!(at(0, 50) < at(50, 50) && at(50, 50) < at(100, 50));
    }

    #[test]
    fn noise_has_the_drawn_sigma() {
        let (w, h) = (400, 300);
        for sigma in [1.0, 4.0] {
            let mut rgb = grey(w, h, 128);
            only(|p| p.noise_sigma = sigma).apply(&mut rgb, w, h, 7, 5, 2).unwrap();
            let n = rgb.len() as f64;
            let mean = rgb.iter().map(|&x| x as f64).sum::<f64>() / n;
            let var = rgb.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
            // Rounding adds 1/12 to the variance.
            let sd = (var - 1.0 / 12.0).sqrt();
            assert!((mean - 128.0).abs() < 0.05, "mean {mean}");
            assert!((sd / sigma - 1.0).abs() < 0.02, "σ {sd} for {sigma}");
        }
        let t = normal_table();
        let var = t.iter().map(|&z| z as f64 * z as f64).sum::<f64>() / t.len() as f64;
        assert!((var - 1.0).abs() < 1e-5 && t.iter().map(|&z| z as f64).sum::<f64>().abs() < 1e-3);
    }

    #[test]
    fn blur_keeps_flat_areas_and_softens_edges() {
        let (w, h) = (64, 32);
        let mut rgb: Vec<u8> = (0..w * h).flat_map(|i| if i % w < w / 2 { [40u8; 3] } else { [200; 3] }).collect();
        only(|p| p.blur_sigma_px = 1.5).apply(&mut rgb, w, h, 1, 0, 2).unwrap();
        let at = |x: usize| rgb[(10 * w + x) * 3];
        assert_eq!((at(0), at(w - 1)), (40, 200));
        assert!(at(w / 2 - 1) > 60 && at(w / 2) < 180, "{} {}", at(w / 2 - 1), at(w / 2));
        let k = gaussian_kernel(1.5);
        assert_eq!(k.len(), 11);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn jpeg_decodes_to_the_right_size_and_differs_slightly() {
        let (w, h) = (123, 45);
        // Smooth content (gradients and a soft blob), as most of a rendered street is.
        let before: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let blob = 80.0 * (-((x - 60.0).powi(2) + (y - 20.0).powi(2)) / 200.0).exp();
                [(40.0 + x + blob) as u8, (30.0 + 3.0 * y) as u8, (150.0 - blob) as u8]
            })
            .collect();
        let mut errors = vec![];
        for q in [60u8, 95] {
            let mut rgb = before.clone();
            only(|p| p.jpeg_quality = Some(q)).apply(&mut rgb, w, h, 1, 0, 2).unwrap();
            assert_eq!(rgb.len(), before.len());
            let mad =
                rgb.iter().zip(&before).map(|(&a, &b)| (a as f64 - b as f64).abs()).sum::<f64>() / rgb.len() as f64;
            assert!(rgb != before && mad < 2.0, "q{q}: mean abs difference {mad}");
            errors.push(mad);
        }
        assert!(errors[1] < errors[0], "{errors:?}");
        // Sharp colour edges survive too, with the size intact.
        let mut rgb = pattern(w, h);
        only(|p| p.jpeg_quality = Some(60)).apply(&mut rgb, w, h, 1, 0, 2).unwrap();
        assert_eq!(rgb.len(), w * h * 3);
    }

    #[test]
    fn the_wide_and_baseline_builds_give_identical_bytes() {
        let (w, h) = (203, 61);
        let tone = Tone::new([1.3, 0.9, 1.05], 0.25, w, h);
        for kernel in [None, Some(gaussian_kernel(0.7)), Some(gaussian_kernel(2.3))] {
            let run = |wide: bool| {
                let mut rgb = pattern(w, h);
                let mut noise = Noise { sigma: 2.5, rng: SplitMix(5), row: vec![0.0; w * 3] };
                process_rows(&mut rgb, w, h, &tone, &mut noise, kernel.as_deref(), wide);
                rgb
            };
            assert!(run(true) == run(false), "kernel {kernel:?}");
        }
    }

    #[test]
    fn the_jpeg_decoders_simd_and_scalar_paths_agree() {
        for (w, h) in [(123, 45), (414, 125)] {
            let rgb = pattern(w, h);
            for q in [40, 60, 75, 90, 95] {
                let a = jpeg_round_trip_with(&rgb, w, h, q, true).unwrap();
                assert!(a == jpeg_round_trip_with(&rgb, w, h, q, false).unwrap(), "{w}x{h} q{q}");
            }
        }
    }

    #[test]
    fn frames_are_deterministic_and_vary_by_frame_and_camera() {
        let (w, h) = (160, 48);
        let style = WorldStyle::harsh().sensor;
        let all = SensorParams {
            exposure_ev: 0.3,
            exposure_jitter_ev: 0.05,
            white_balance: [1.05, 1.0, 0.95],
            vignetting: 0.2,
            blur_sigma_px: 0.8,
            noise_sigma: 3.0,
            jpeg_quality: Some(80),
        };
        let run = |p: &SensorParams, f, cam| {
            let mut rgb = pattern(w, h);
            p.apply(&mut rgb, w, h, 42, f, cam).unwrap();
            rgb
        };
        assert_eq!(run(&all, 3, 2), run(&all, 3, 2));
        assert_ne!(run(&all, 3, 2), run(&all, 4, 2));
        assert_ne!(run(&all, 3, 2), run(&all, 3, 3));
        // The same frame on several threads at once: identical bytes.
        let outs: Vec<Vec<u8>> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..4).map(|_| s.spawn(|| run(&all, 3, 2))).collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(outs.iter().all(|o| *o == run(&all, 3, 2)));
        // Drawn parameters: deterministic, within the style's ranges, different between drives.
        assert_eq!(SensorParams::draw(&style, 9), SensorParams::draw(&style, 9));
        let draws: Vec<SensorParams> = (0..200).map(|s| SensorParams::draw(&style, s)).collect();
        assert!(draws.windows(2).all(|d| d[0] != d[1]));
        for d in &draws {
            assert!((style.exposure_ev.0..=style.exposure_ev.1).contains(&d.exposure_ev));
            assert!(d.white_balance.iter().all(|g| (g - 1.0).abs() <= style.white_balance));
            assert!(d.jpeg_quality.is_none_or(|q| (style.jpeg_quality.0..=style.jpeg_quality.1).contains(&q)));
            assert!(d.blur_sigma_px == 0.0 || (style.blur_px.0..=style.blur_px.1).contains(&d.blur_sigma_px));
        }
        let share = |f: &dyn Fn(&SensorParams) -> bool| draws.iter().filter(|d| f(d)).count() as f64 / 200.0;
        assert!((share(&|d| d.jpeg_quality.is_some()) - style.jpeg_prob).abs() < 0.12);
        assert!((share(&|d| d.blur_sigma_px > 0.0) - style.blur_prob).abs() < 0.12);
    }

    #[test]
    fn a_wrong_buffer_size_is_an_error() {
        let mut rgb = vec![0u8; 10];
        let e = only(|p| p.noise_sigma = 1.0).apply(&mut rgb, 4, 4, 0, 0, 2).unwrap_err().to_string();
        assert!(e.contains("4x4") && e.contains("48"), "{e}");
    }

    /// Cost of the pipeline on a KITTI-size frame, one core (run with `--release -- --ignored
    /// --nocapture`). CPU time of the thread (Linux) where available, so other work on the
    /// machine does not count; else wall time.
    #[test]
    #[ignore]
    fn cost_per_kitti_frame() {
        #[cfg(target_os = "linux")]
        let cpu_ns = || -> Option<u64> {
            #[repr(C)]
            struct Timespec {
                sec: i64,
                nsec: i64,
            }
            extern "C" {
                fn clock_gettime(clock: i32, t: *mut Timespec) -> i32;
            }
            const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
            let mut t = Timespec { sec: 0, nsec: 0 };
            // SAFETY: a valid out pointer; the C library is linked on Linux.
            let ok = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut t) } == 0;
            ok.then(|| t.sec as u64 * 1_000_000_000 + t.nsec as u64)
        };
        #[cfg(not(target_os = "linux"))]
        let cpu_ns = || -> Option<u64> { None };
        let (w, h) = (1242, 375);
        let base = pattern(w, h);
        let time = |name: &str, p: &SensorParams| {
            let mut t = vec![];
            for f in 0..30 {
                let mut rgb = base.clone();
                let (s, c) = (std::time::Instant::now(), cpu_ns());
                p.apply(&mut rgb, w, h, 1, f, 2).unwrap();
                let wall = s.elapsed().as_secs_f64() * 1e3;
                t.push(match (c, cpu_ns()) {
                    (Some(a), Some(b)) => (b - a) as f64 * 1e-6,
                    _ => wall,
                });
            }
            t.sort_by(f64::total_cmp);
            println!("{name}: median {:.2} ms, min {:.2} ms", t[t.len() / 2], t[0]);
        };
        let tone_noise = SensorParams {
            exposure_ev: 0.3,
            exposure_jitter_ev: 0.05,
            white_balance: [1.05, 1.0, 0.95],
            vignetting: 0.2,
            noise_sigma: 3.0,
            ..Default::default()
        };
        time("exposure + WB + vignetting + noise", &tone_noise);
        time("... + blur σ 1.5", &SensorParams { blur_sigma_px: 1.5, ..tone_noise.clone() });
        time("... + JPEG q80", &SensorParams { jpeg_quality: Some(80), ..tone_noise.clone() });
        time("JPEG q95 alone", &only(|p| p.jpeg_quality = Some(95)));
    }
}
