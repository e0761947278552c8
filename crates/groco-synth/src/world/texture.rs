//! Cheap procedural textures with footprint filtering: hash-based value noise, fractal sums whose
//! octaves fade out once their wavelength falls below ~2 ray footprints, and box-filtered
//! (alias-free) stripes, pulse trains and rectangles for bricks, windows, lane markings.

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
    (((lambda / ext.max(1e-12)) - 2.0) * 0.5).clamp(0.0, 1.0) as f32
}

/// Fractal value noise, zero-mean, roughly in [−1, 1]: octaves of wavelength
/// `base, base/2, …` (at most `octaves`), amplitude `gain^k`, each faded out by the footprint
/// `ext` (metres) so that nothing finer than ~2 footprints remains. Each octave's lattice is
/// rotated and shifted against the previous one (no axis-aligned artefacts, no common period).
/// The normalisation is by the full amplitude sum, so a filtered-out octave contributes its mean (0).
#[inline]
pub fn fbm(x: f64, y: f64, base: f64, octaves: u32, gain: f32, ext: f64, seed: u32) -> f32 {
    // Rotation by ~36.87° (3-4-5 triangle) combined with the ×2 frequency step.
    const C: f64 = 0.8 * 2.0;
    const S: f64 = 0.6 * 2.0;
    let inv_ext = 1.0 / ext.max(1e-12);
    let mut sum = 0.0f32;
    let mut amp = 1.0f32;
    let mut lambda = base;
    let (mut u, mut v) = (x / base, y / base);
    let mut k = 0;
    while k < octaves {
        let fade = (((lambda * inv_ext) - 2.0) * 0.5).clamp(0.0, 1.0) as f32;
        if fade <= 0.0 {
            break;
        }
        let n = value_noise(u, v, seed.wrapping_add(k.wrapping_mul(0x3C6E_F372)));
        sum += amp * fade * (2.0 * n - 1.0);
        amp *= gain;
        lambda *= 0.5;
        let (nu, nv) = (C * u - S * v + 17.31, S * u + C * v - 5.77);
        u = nu;
        v = nv;
        k += 1;
    }
    let norm =
        if (gain - 1.0).abs() < 1e-6 { octaves as f32 } else { (1.0 - gain.powi(octaves as i32)) / (1.0 - gain) };
    sum / norm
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
#[inline]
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
    if w <= 1e-9 {
        return (x >= lo && x < hi) as u8 as f32;
    }
    let a = (x - 0.5 * w).clamp(lo, hi);
    let b = (x + 0.5 * w).clamp(lo, hi);
    ((b - a) / w) as f32
}

/// Coverage of a rectangle `[u0, u1) × [v0, v1)` over a `wu × wv` footprint (separable).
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
    let w = w.max(1e-9);
    ((r - dist) / w + 0.5).clamp(0.0, 1.0) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn fbm_loses_fine_octaves_with_the_footprint() {
        // Variance over a patch shrinks as the footprint grows.
        let var = |ext: f64| {
            let vals: Vec<f32> =
                (0..4000).map(|i| fbm(i as f64 * 0.013, (i % 61) as f64 * 0.07, 2.0, 8, 0.6, ext, 3)).collect();
            let m = vals.iter().sum::<f32>() / vals.len() as f32;
            vals.iter().map(|v| (v - m) * (v - m)).sum::<f32>() / vals.len() as f32
        };
        let (a, b, c) = (var(0.001), var(0.1), var(10.0));
        assert!(a > b && b > c, "{a} {b} {c}");
        assert_eq!(c, 0.0);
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
