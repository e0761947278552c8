//! A tiny seeded PRNG (SplitMix64) and smooth seeded 1-D functions. Everything in the world is
//! drawn from these, never from thread-dependent or global randomness, so a `Drive` is a pure
//! function of its `DriveParams`.

/// SplitMix64 (Steele, Lea & Flood 2014): 64-bit state, passes BigCrush, one multiply-xorshift
/// chain per draw.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    #[cfg_attr(not(test), allow(dead_code))]
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// An independent stream for one aspect of the world (road, buildings, cars, ...), so that
    /// changing e.g. the object density does not change the road's shape.
    pub fn stream(seed: u64, stream: u64) -> Self {
        let mut r = Self(seed ^ stream.wrapping_mul(0xA076_1D64_78BD_642F));
        r.next_u64();
        r
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    #[inline]
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// Uniform integer in 0..n (n > 0).
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }

    #[inline]
    pub fn chance(&mut self, p: f64) -> bool {
        self.f64() < p
    }

    /// One element of a non-empty slice.
    pub fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[self.below(xs.len())]
    }
}

/// A smooth seeded function `g(x) ∈ [−1, 1]`: a normalised sum of three sinusoids with random
/// phases and periods in `[period_lo, period_hi]`.
#[derive(Clone, Debug)]
pub struct Smooth {
    terms: [(f64, f64, f64); 3],
}

impl Smooth {
    pub fn new(rng: &mut Rng, period_lo: f64, period_hi: f64) -> Self {
        let mut terms = [(0.0, 0.0, 0.0); 3];
        let mut total = 0.0;
        for t in terms.iter_mut() {
            let amp = rng.range(0.5, 1.0);
            let omega = std::f64::consts::TAU / rng.range(period_lo, period_hi);
            let phase = rng.range(0.0, std::f64::consts::TAU);
            *t = (amp, omega, phase);
            total += amp;
        }
        for t in terms.iter_mut() {
            t.0 /= total;
        }
        Self { terms }
    }

    /// `g(x)`, in [−1, 1].
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        self.terms.iter().map(|&(a, w, p)| a * (w * x + p).sin()).sum()
    }

    /// `g'(x)`.
    #[cfg_attr(not(test), allow(dead_code))]
    #[inline]
    pub fn derivative(&self, x: f64) -> f64 {
        self.terms.iter().map(|&(a, w, p)| a * w * (w * x + p).cos()).sum()
    }

    /// An upper bound of `|g'(x)|`.
    pub fn max_derivative(&self) -> f64 {
        self.terms.iter().map(|&(a, w, _)| a * w).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_deterministic_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::stream(7, 1).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::stream(7, 1).next_u64(), Rng::stream(7, 2).next_u64());
        assert_ne!(Rng::stream(7, 1).next_u64(), Rng::stream(8, 1).next_u64());
        let mut r = Rng::new(3);
        for _ in 0..1000 {
            let x = r.f64();
            assert!((0.0..1.0).contains(&x));
            assert!(r.below(5) < 5);
        }
    }

    #[test]
    fn smooth_is_bounded_with_bounded_slope() {
        let mut r = Rng::new(11);
        let g = Smooth::new(&mut r, 50.0, 200.0);
        let m = g.max_derivative();
        for i in 0..2000 {
            let x = i as f64 * 0.37;
            assert!(g.eval(x).abs() <= 1.0 + 1e-12);
            assert!(g.derivative(x).abs() <= m + 1e-12);
            let num = (g.eval(x + 1e-5) - g.eval(x - 1e-5)) / 2e-5;
            assert!((num - g.derivative(x)).abs() < 1e-6);
        }
    }
}
