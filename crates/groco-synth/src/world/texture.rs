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

/// `x.floor()` without a libm call (baseline x86-64 has no SSE4.1 `roundsd`): exact for
/// |x| < 2⁵², passes larger values (already integers) and NaN through.
#[inline(always)]
pub fn ffloor(x: f64) -> f64 {
    if x.abs() < 4.0e15 {
        let t = x as i64 as f64;
        if t > x {
            t - 1.0
        } else {
            t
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
    let mut h = (ix as u32).wrapping_mul(0x8DA6_B343) ^ (iy as u32).wrapping_mul(0xD816_3841) ^ seed.wrapping_mul(0xCB1A_B31F);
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

/// Integer cell and fractional part of a lattice coordinate (wraps far coordinates harmlessly).
#[inline]
fn cell(x: f64) -> (i32, f32) {
    let f = ffloor(x);
    (f as i64 as i32, (x - f) as f32)
}

/// 2-D value noise in [0, 1] on the unit lattice, smoothstep-interpolated (C¹).
#[inline]
pub fn value_noise(x: f64, y: f64, seed: u32) -> f32 {
    let (ix, tx) = cell(x);
    let (iy, ty) = cell(y);
    let sx = tx * tx * (3.0 - 2.0 * tx);
    let sy = ty * ty * (3.0 - 2.0 * ty);
    let a = hash2f(ix, iy, seed);
    let b = hash2f(ix.wrapping_add(1), iy, seed);
    let c = hash2f(ix, iy.wrapping_add(1), seed);
    let d = hash2f(ix.wrapping_add(1), iy.wrapping_add(1), seed);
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
/// `ext` (metres) so that nothing finer than ~2 footprints remains. The normalisation is by the
/// full amplitude sum, so a filtered-out octave contributes its mean (0).
#[inline]
pub fn fbm(x: f64, y: f64, base: f64, octaves: u32, gain: f32, ext: f64, seed: u32) -> f32 {
    let mut sum = 0.0f32;
    let mut norm = 0.0f32;
    let mut amp = 1.0f32;
    let mut inv = 1.0 / base;
    let mut lambda = base;
    for k in 0..octaves {
        norm += amp;
        let fade = octave_fade(lambda, ext);
        if fade > 0.0 {
            // Offset each octave so lattice points of different octaves do not coincide.
            let off = 17.31 * k as f64;
            let n = value_noise(x * inv + off, y * inv - off, seed.wrapping_add(k.wrapping_mul(0x9E37_79B9)));
            sum += amp * fade * (2.0 * n - 1.0);
        }
        amp *= gain;
        inv *= 2.0;
        lambda *= 0.5;
    }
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
            let vals: Vec<f32> = (0..4000).map(|i| fbm(i as f64 * 0.013, (i % 61) as f64 * 0.07, 2.0, 8, 0.6, ext, 3)).collect();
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
