//! Cheap procedural textures with footprint filtering: hash-based value noise, fractal sums whose
//! octaves fade out once their wavelength falls below ~2 ray footprints, and box-filtered
//! (alias-free) stripes, pulse trains and rectangles for bricks, windows, lane markings.

/// `min` without NaN handling (a single `minsd`, unlike `f64::min`): `a` if `a < b`, else `b`.
#[inline(always)]
pub fn pmin<T: PartialOrd>(a: T, b: T) -> T {
    if a < b {
        a
    } else {
        b
    }
}

/// `max` without NaN handling (a single `maxsd`): `a` if `a > b`, else `b`.
#[inline(always)]
pub fn pmax<T: PartialOrd>(a: T, b: T) -> T {
    if a > b {
        a
    } else {
        b
    }
}

/// Linear RGB-ish colour in [0, 1] (values are used directly as display values).
pub type Rgb = [f32; 3];

#[inline]
pub fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

#[inline]
pub fn scale(a: Rgb, s: f32) -> Rgb {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[inline]
pub fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// `e^(−x)` for `x ≥ 0` (relative error < 1e-5; 0 for x ≥ 87 or NaN) from plain arithmetic, so
/// it is bit-identical on every machine and build (libm's `exp` need not be).
#[inline(always)]
#[allow(clippy::neg_cmp_op_on_partial_ord)] // NaN → 0
pub fn exp_neg(x: f32) -> f32 {
    if !(x < 87.0) {
        return 0.0;
    }
    // e^(−x) = 2^(−n) · e^(−f·ln 2) with x·log2(e) = n + f, f ∈ [0, 1).
    let y = pmax(x, 0.0) * std::f32::consts::LOG2_E;
    let n = y as i32;
    let z = (y - n as f32) * std::f32::consts::LN_2;
    // Taylor series of e^(−z) on [0, ln 2] to z⁷.
    let p = 1.0
        - z * (1.0
            - z * (0.5
                - z * (1.0 / 6.0 - z * (1.0 / 24.0 - z * (1.0 / 120.0 - z * (1.0 / 720.0 - z * (1.0 / 5040.0)))))));
    f32::from_bits(((127 - n) as u32) << 23) * p
}

/// 1.5·2⁵²: adding it to a double rounds it to an integer held in the low mantissa bits.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

/// `x.floor()` without a libm call (baseline x86-64 has no SSE4.1 `roundsd`) and without the
/// slow float↔int conversions: exact for |x| < 2⁵¹, passes larger values and NaN through.
#[inline(always)]
pub fn ffloor(x: f64) -> f64 {
    if x.abs() < 2.0e15 {
        let r = (x + ROUND_MAGIC) - ROUND_MAGIC;
        if r > x {
            r - 1.0
        } else {
            r
        }
    } else {
        x
    }
}

/// `x mod p` in `[0, p)` (p > 0) without `fmod`.
#[inline(always)]
pub fn fmod_pos(x: f64, p: f64) -> f64 {
    let r = x - ffloor(x / p) * p;
    if r >= p {
        r - p
    } else if r < 0.0 {
        0.0
    } else {
        r
    }
}

/// 32-bit integer hash of a lattice point (murmur3 finaliser over a linear combination).
#[inline]
pub fn hash2(ix: i32, iy: i32, seed: u32) -> u32 {
    let mut h =
        (ix as u32).wrapping_mul(0x8DA6_B343) ^ (iy as u32).wrapping_mul(0xD816_3841) ^ seed.wrapping_mul(0xCB1A_B31F);
    h ^= h >> 16;
    h = h.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 13;
    h = h.wrapping_mul(0xC2B2_AE35);
    h ^ (h >> 16)
}

/// Hash to [0, 1).
#[inline]
pub fn hash2f(ix: i32, iy: i32, seed: u32) -> f32 {
    (hash2(ix, iy, seed) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Side of the lattice value table (a power of two).
const TABLE: usize = 128;

/// Random lattice values in [0, 1] (128×128 f32 = 64 KiB), built at compile time.
static LATTICE: [f32; TABLE * TABLE] = {
    let mut t = [0f32; TABLE * TABLE];
    let mut i = 0;
    while i < TABLE * TABLE {
        let mut h = (i as u32).wrapping_mul(0x9E37_79B9) ^ 0x5BD1_E995;
        h ^= h >> 16;
        h = h.wrapping_mul(0x7FEB_352D);
        h ^= h >> 15;
        h = h.wrapping_mul(0x846C_A68B);
        h ^= h >> 16;
        t[i] = (h >> 24) as f32 * (1.0 / 255.0);
        i += 1;
    }
    t
};

/// Integer cell and fractional part of a lattice coordinate (|x| clamped to 1e9), by the
/// round-to-integer magic constant (no float↔int conversion instructions).
#[inline(always)]
fn cell(x: f64) -> (i64, f32) {
    let x = x.clamp(-1e9, 1e9);
    let t = x + ROUND_MAGIC;
    let mut r = t - ROUND_MAGIC;
    let mut i = t.to_bits() as i32 as i64;
    if r > x {
        r -= 1.0;
        i -= 1;
    }
    (i, (x - r) as f32)
}

/// 2-D value noise in [0, 1] on the unit lattice, smoothstep-interpolated (C¹). The lattice
/// values come from a 128×128 table; `seed` shifts the lattice so different seeds decorrelate.
#[inline(always)]
pub fn value_noise(x: f64, y: f64, seed: u32) -> f32 {
    let (ix, tx) = cell(x);
    let (iy, ty) = cell(y);
    let sx = tx * tx * (3.0 - 2.0 * tx);
    let sy = ty * ty * (3.0 - 2.0 * ty);
    let m = TABLE - 1;
    let ox = (seed & 0xFFFF) as i64;
    let oy = (seed >> 16) as i64;
    let x0 = ((ix + ox) as usize) & m;
    let x1 = (x0 + 1) & m;
    let y0 = (((iy + oy) as usize) & m) * TABLE;
    let y1 = (y0 + TABLE) & (TABLE * TABLE - 1);
    let a = LATTICE[y0 + x0];
    let b = LATTICE[y0 + x1];
    let c = LATTICE[y1 + x0];
    let d = LATTICE[y1 + x1];
    let ab = a + (b - a) * sx;
    let cd = c + (d - c) * sx;
    ab + (cd - ab) * sy
}

/// Weight of a feature of wavelength `lambda` seen with footprint `ext` (both metres): 1 when the
/// wavelength spans ≥ 4 footprints, 0 at ≤ 2 footprints (it would alias), linear between.
#[inline]
pub fn octave_fade(lambda: f64, ext: f64) -> f32 {
    (((lambda / pmax(ext, 1e-12)) - 2.0) * 0.5).clamp(0.0, 1.0) as f32
}

// ---------------------------------------------------------------------------------------------
// Detail texture: a tileable multi-octave noise, precomputed once per process as a pyramid whose
// level L holds the noise with every octave finer than ~2 texels of that level faded out (the
// `octave_fade` rule). Sampling trilinearly at the level matching the footprint is therefore the
// footprint-filtered fractal noise, at the cost of 8 table reads instead of one value-noise
// evaluation per octave.

/// Level-0 size (texels); the pattern repeats every `DN` texels.
const DN: usize = 1024;
/// Levels 0..DL (sizes 1024 … 4).
const DL: usize = 9;
/// Octave wavelengths of the tile noise: 256, 128, …, 2 texels.
const D_OCTAVES: u32 = 8;
const D_GAIN: f32 = 0.65;

/// The pyramid: level `l` (`n = DN >> l` texels square) stored as `(n + 1) × (n + 1)` bytes from
/// `off[l]`, row-major with stride `n + 1`, whose last column and row repeat the first (the
/// pattern is periodic), so a bilinear footprint never wraps inside a row or between rows.
struct Detail {
    data: Vec<u8>,
    off: [usize; DL],
}

static DETAIL: std::sync::OnceLock<Detail> = std::sync::OnceLock::new();

/// Smoothstep weight and lattice cell of texel centres: `(cell, weight)` for `i in 0..n` at
/// coordinate `(i + 0.5)·texel / lambda`.
fn lattice_weights(n: usize, texel: f64, lambda: f64, period: usize) -> Vec<(usize, f32)> {
    (0..n)
        .map(|i| {
            let x = (i as f64 + 0.5) * texel / lambda;
            let f = ffloor(x);
            let t = (x - f) as f32;
            ((f as usize) % period, t * t * (3.0 - 2.0 * t))
        })
        .collect()
}

/// One octave of the detail pyramid at one level: amplitude, lattice period, lattice values and
/// the per-texel lattice cell and weight.
type OctaveTable = (f32, usize, Vec<f32>, Vec<(usize, f32)>);

fn build_detail() -> Detail {
    use rayon::prelude::*;
    let mut off = [0usize; DL];
    let mut total = 0;
    for (l, o) in off.iter_mut().enumerate() {
        *o = total;
        total += ((DN >> l) + 1) * ((DN >> l) + 1);
    }
    let norm: f32 = (0..D_OCTAVES).map(|k| D_GAIN.powi(k as i32)).sum();
    let mut data = vec![0u8; total];
    for l in 0..DL {
        let n = DN >> l;
        let texel = (1usize << l) as f64;
        // Octaves that survive at this level's texel size, with their fade and lattice.
        let octaves: Vec<OctaveTable> = (0..D_OCTAVES)
            .filter_map(|k| {
                let lambda = (256u32 >> k) as f64;
                let fade = octave_fade(lambda, texel);
                if fade <= 0.0 {
                    return None;
                }
                let period = (DN as f64 / lambda) as usize;
                let seed = 0x00D3_7A11_u32.wrapping_add(k * 7919);
                let lattice: Vec<f32> = (0..period * period)
                    .map(|c| 2.0 * hash2f((c % period) as i32, (c / period) as i32, seed) - 1.0)
                    .collect();
                let amp = D_GAIN.powi(k as i32) * fade / norm;
                Some((amp, period, lattice, lattice_weights(n, texel, lambda, period)))
            })
            .collect();
        let level = &mut data[off[l]..off[l] + (n + 1) * (n + 1)];
        level[..n * (n + 1)].par_chunks_mut(n + 1).enumerate().for_each(|(j, row)| {
            let mut acc = vec![0f32; n];
            for (amp, period, lattice, w) in &octaves {
                let (b0, wy) = w[j];
                let b1 = (b0 + 1) % period;
                let (r0, r1) = (&lattice[b0 * period..(b0 + 1) * period], &lattice[b1 * period..(b1 + 1) * period]);
                for (i, a) in acc.iter_mut().enumerate() {
                    let (c0, wx) = w[i];
                    let c1 = (c0 + 1) % period;
                    let top = r0[c0] + (r0[c1] - r0[c0]) * wx;
                    let bot = r1[c0] + (r1[c1] - r1[c0]) * wx;
                    *a += amp * (top + (bot - top) * wy);
                }
            }
            for (px, v) in row.iter_mut().zip(&acc) {
                // Scale so the level-0 values span about ±1 (std ≈ 0.3), then quantise.
                *px = ((v * 1.5).clamp(-1.0, 1.0) * 127.5 + 127.5).round() as u8;
            }
            row[n] = row[0];
        });
        let (body, border) = level.split_at_mut(n * (n + 1));
        border.copy_from_slice(&body[..n + 1]);
    }
    Detail { data, off }
}

/// Builds the detail pyramid now (it is otherwise built by the first lookup).
pub fn init_detail() {
    DETAIL.get_or_init(build_detail);
}

/// Fixed-point bits of the texel coordinates used for sampling.
const FIX: u32 = 16;

/// `round(x)` as an integer for |x| < 2⁵¹ without a float→int conversion (the low mantissa bits
/// of `x + 1.5·2⁵²`); larger values and NaN give some integer (callers mask the result).
#[inline(always)]
fn round_to_i64(x: f64) -> i64 {
    ((x + ROUND_MAGIC).to_bits() as i64).wrapping_sub(ROUND_MAGIC.to_bits() as i64)
}

impl Detail {
    /// Bilinear sample of level `l` at level-0 texel coordinates given in fixed point
    /// (`FIX` fractional bits), in [−1, 1]. Integer shifts replace floors: level `l`'s texel
    /// index is the coordinate shifted by `FIX + l` after the half-texel offset; the
    /// interpolation is exact integer arithmetic with one conversion at the end.
    #[inline(always)]
    fn bilinear(&self, l: u32, u: i64, v: i64) -> f32 {
        let sh = FIX + l;
        let half = 1i64 << (sh - 1);
        let (ul, vl) = (u.wrapping_sub(half), v.wrapping_sub(half));
        let fmask = (1i64 << FIX) - 1;
        let fx = ((ul >> l) & fmask) as i32;
        let fy = (vl >> l) & fmask;
        let m = (DN >> l) - 1;
        let stride = m + 2;
        let i = (ul >> sh) as usize & m;
        let j = (vl >> sh) as usize & m;
        let p = self.off[l as usize] + j * stride + i;
        debug_assert!(p + stride + 1 < self.data.len());
        // SAFETY: i, j ≤ m = n − 1, so p + stride + 1 ≤ off[l] + (n + 1)² − 1, inside level l.
        let (a, b, c, e) = unsafe {
            let d = self.data.as_ptr().add(p);
            (*d as i32, *d.add(1) as i32, *d.add(stride) as i32, *d.add(stride + 1) as i32)
        };
        let ab = (a << FIX) + (b - a) * fx;
        let ce = (c << FIX) + (e - c) * fx;
        let r = ((ab as i64) << FIX) + (ce - ab) as i64 * fy;
        r as f32 * (1.0 / (65536.0 * 65536.0 * 127.5)) - 1.0
    }
}

/// Rotations (cos, sin) applied per key so materials do not share one layout.
const ROT: [(f64, f64); 8] =
    [(1.0, 0.0), (0.8, 0.6), (0.28, 0.96), (-0.6, 0.8), (-0.96, 0.28), (-0.8, -0.6), (0.6, -0.8), (0.96, -0.28)];

/// Zero-mean multi-octave detail noise (≈ ±1, std ≈ 0.33) at `(x, y)` metres, for a texture whose
/// texels are `1/scale` metres (features from 4 texels to 256 texels; period 1024 texels), seen
/// with footprint `ext` metres: octaves finer than ~2 footprints are faded out (trilinear
/// sampling of the pre-filtered pyramid, blending levels over the middle of each octave of
/// footprint). `key` rotates and shifts the pattern.
#[inline(always)]
pub fn detail(x: f64, y: f64, scale: f64, ext: f64, key: u32) -> f32 {
    let t = DETAIL.get_or_init(build_detail);
    let (c, s) = ROT[(key & 7) as usize];
    let fs = scale * (1u64 << FIX) as f64;
    // Fixed-point texel coordinates (absurd distances give some in-range texel), shifted by
    // whole texels per key.
    let u = round_to_i64((c * x - s * y) * fs).wrapping_add((((key >> 3) & 1023) as i64) << FIX);
    let v = round_to_i64((s * x + c * y) * fs).wrapping_add((((key >> 13) & 1023) as i64) << FIX);
    let e = ext * scale;
    if e <= 1.0 {
        return t.bilinear(0, u, v);
    }
    // log2 of the footprint in texels (piecewise-linear in the mantissa).
    let b = e.to_bits();
    let ex = ((b >> 52) & 0x7FF) as i64 - 1023;
    if ex >= (DL - 1) as i64 {
        return t.bilinear(DL as u32 - 1, u, v);
    }
    let f = (f64::from_bits((b & 0x000F_FFFF_FFFF_FFFF) | 0x3FF0_0000_0000_0000) - 1.0) as f32;
    let l0 = ex as u32;
    // Levels blend over the middle quarter of each octave of footprint only (continuous, and a
    // single bilinear lookup for most samples).
    let f = ((f - 0.375) * 4.0).clamp(0.0, 1.0);
    if f <= 0.0 {
        return t.bilinear(l0, u, v);
    }
    if f >= 1.0 {
        return t.bilinear(l0 + 1, u, v);
    }
    let a = t.bilinear(l0, u, v);
    let b = t.bilinear(l0 + 1, u, v);
    a + (b - a) * f
}

/// Box-filtered periodic pattern: the footprint `[x − w/2, x + w/2]` against intervals
/// `[lo, hi)` (mod `period`, 0 ≤ lo < hi ≤ period), sharing the floor/division work of one
/// coordinate between several intervals. Fades to the duty cycle once `w` exceeds the period.
#[derive(Clone, Copy, Debug)]
pub struct Periodic {
    dn: f64,
    r0: f64,
    r1: f64,
    inv_w: f64,
    inv_p: f64,
    fade: f32,
    point: bool,
}

impl Periodic {
    #[inline]
    pub fn new(x: f64, period: f64, inv_period: f64, w: f64) -> Self {
        Self::with_inv(x, period, inv_period, w, 1.0 / w)
    }

    /// As [`Periodic::new`] with the footprint's reciprocal `inv_w = 1/w` supplied.
    #[inline]
    pub fn with_inv(x: f64, period: f64, inv_period: f64, w: f64, inv_w: f64) -> Self {
        if w <= 1e-9 {
            let n = ffloor(x * inv_period);
            return Self {
                dn: 0.0,
                r0: x - n * period,
                r1: 0.0,
                inv_w: 0.0,
                inv_p: inv_period,
                fade: 0.0,
                point: true,
            };
        }
        let (xa, xb) = (x - 0.5 * w, x + 0.5 * w);
        let (na, nb) = (ffloor(xa * inv_period), ffloor(xb * inv_period));
        let fade = ((w * inv_period) as f32 - 1.0).clamp(0.0, 1.0);
        Self { dn: nb - na, r0: xa - na * period, r1: xb - nb * period, inv_w, inv_p: inv_period, fade, point: false }
    }

    /// Coverage of `[lo, hi)` in [0, 1].
    #[inline]
    pub fn cover(&self, lo: f64, hi: f64) -> f32 {
        let a = hi - lo;
        let duty = (a * self.inv_p) as f32;
        if self.point {
            return (self.r0 >= lo && self.r0 < hi) as u8 as f32;
        }
        if self.fade >= 1.0 {
            return duty;
        }
        let c = ((self.dn * a + (self.r1 - lo).clamp(0.0, a) - (self.r0 - lo).clamp(0.0, a)) * self.inv_w) as f32;
        c + (duty - c) * self.fade
    }
}

/// ∫₀ˣ of the periodic pulse train that is 1 on `[lo, hi)` (mod `period`).
#[inline]
fn pulse_integral(x: f64, period: f64, lo: f64, hi: f64) -> f64 {
    let n = ffloor(x / period);
    let r = x - n * period;
    n * (hi - lo) + (r - lo).clamp(0.0, hi - lo)
}

/// Coverage in [0, 1] of the pulse train `[lo, hi)` mod `period` (0 ≤ lo < hi ≤ period) over a
/// box footprint of width `w` centred at `x`; fades to the duty cycle once `w` exceeds the period.
#[inline(always)]
pub fn filtered_pulse(x: f64, period: f64, lo: f64, hi: f64, w: f64) -> f32 {
    let duty = ((hi - lo) / period) as f32;
    if w >= 2.0 * period {
        return duty;
    }
    let c = if w <= 1e-9 {
        let r = fmod_pos(x, period);
        (r >= lo && r < hi) as u8 as f32
    } else {
        ((pulse_integral(x + 0.5 * w, period, lo, hi) - pulse_integral(x - 0.5 * w, period, lo, hi)) / w) as f32
    };
    let fade = ((w / period) as f32 - 1.0).clamp(0.0, 1.0);
    c + (duty - c) * fade
}

/// Coverage in [0, 1] of the single interval `[lo, hi)` over a box footprint of width `w` at `x`.
#[inline]
pub fn filtered_box(x: f64, lo: f64, hi: f64, w: f64) -> f32 {
    let h = 0.5 * w;
    let (a, b) = (x - h, x + h);
    // Entirely outside or inside (the common cases) need no division.
    if b <= lo || a >= hi {
        return 0.0;
    }
    if a >= lo && b <= hi {
        return 1.0;
    }
    ((pmin(b, hi) - pmax(a, lo)) / w) as f32
}

/// Coverage of a rectangle `[u0, u1) × [v0, v1)` over a `wu × wv` footprint (separable).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn filtered_rect(u: f64, v: f64, u0: f64, u1: f64, v0: f64, v1: f64, wu: f64, wv: f64) -> f32 {
    let cu = filtered_box(u, u0, u1, wu);
    if cu == 0.0 {
        return 0.0;
    }
    cu * filtered_box(v, v0, v1, wv)
}

/// Coverage of a disc of radius `r` centred at the origin at the point at radius `dist` with a
/// footprint `w` (smooth edge of width ≈ w).
#[inline]
pub fn filtered_disc(dist: f64, r: f64, w: f64) -> f32 {
    let w = pmax(w, 1e-9);
    ((r - dist) / w + 0.5).clamp(0.0, 1.0) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_neg_matches_exp() {
        for i in 0..17000 {
            let x = i as f32 * 0.005;
            let (a, b) = (exp_neg(x), (-x as f64).exp());
            assert!(((a as f64 - b) / b).abs() < 1e-5, "{x}: {a} vs {b}");
        }
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(100.0), 0.0);
        assert_eq!(exp_neg(f32::NAN), 0.0);
    }

    #[test]
    fn value_noise_is_continuous_and_in_range() {
        let mut prev = value_noise(-3.0, 2.5, 9);
        for i in 1..5000 {
            let x = -3.0 + i as f64 * 0.001;
            let n = value_noise(x, 2.5, 9);
            assert!((0.0..=1.0).contains(&n));
            assert!((n - prev).abs() < 0.01, "jump at {x}");
            prev = n;
        }
    }

    #[test]
    fn filtered_pulse_matches_coverage() {
        // A point sample, a footprint fully inside, straddling, and a wide footprint → duty.
        assert_eq!(filtered_pulse(0.5, 2.0, 0.0, 1.0, 0.0), 1.0);
        assert_eq!(filtered_pulse(1.5, 2.0, 0.0, 1.0, 0.0), 0.0);
        assert!((filtered_pulse(0.5, 2.0, 0.0, 1.0, 0.5) - 1.0).abs() < 1e-6);
        assert!((filtered_pulse(1.0, 2.0, 0.0, 1.0, 0.5) - 0.5).abs() < 1e-6);
        assert!((filtered_pulse(1.0, 2.0, 0.0, 1.0, 10.0) - 0.5).abs() < 1e-6);
        assert!((filtered_pulse(-1.0, 2.0, 0.0, 1.0, 0.5) - 0.5).abs() < 1e-6);
        assert!((filtered_box(1.0, 0.0, 1.0, 0.5) - 0.5).abs() < 1e-6);
        assert!((filtered_rect(0.5, 0.5, 0.0, 1.0, 0.0, 1.0, 0.1, 0.1) - 1.0).abs() < 1e-6);
    }
}

#[cfg(test)]
mod detail_tests {
    use super::*;

    #[test]
    fn detail_texture_statistics_and_filtering() {
        let t = std::time::Instant::now();
        init_detail();
        eprintln!("detail pyramid built in {:.0} ms", t.elapsed().as_secs_f64() * 1e3);
        let stats = |ext: f64| {
            let vals: Vec<f32> =
                (0..20000).map(|i| detail(i as f64 * 0.0371, (i % 97) as f64 * 0.113, 100.0, ext, 5)).collect();
            let m = vals.iter().sum::<f32>() / vals.len() as f32;
            let v = vals.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / vals.len() as f32;
            (m, v.sqrt())
        };
        let (m0, s0) = stats(0.001);
        let (_, s1) = stats(0.1);
        let (_, s2) = stats(10.0);
        eprintln!("mean {m0} std {s0} / {s1} / {s2}");
        assert!(m0.abs() < 0.1 && s0 > 0.15 && s0 < 0.6, "{m0} {s0}");
        assert!(s1 < s0 && s2 < 0.05, "{s0} {s1} {s2}");
        // Continuity: neighbouring samples differ little.
        let mut prev = detail(0.0, 0.3, 100.0, 0.001, 1);
        for i in 1..5000 {
            let x = i as f64 * 1e-4;
            let d = detail(x, 0.3, 100.0, 0.001, 1);
            assert!((d - prev).abs() < 0.05, "jump at {x}");
            prev = d;
        }
    }
}
