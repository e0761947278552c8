//! A dense H×W float32 map in metres, row-major (row = v, column = u); 0 means "no value".

/// Dense depth (or ground-prior) map in metres; `0.0` marks an invalid / empty pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub width: usize,
    pub height: usize,
    /// Row-major values, `data_m[v * width + u]`, metres.
    pub data_m: Vec<f32>,
}

impl DepthMap {
    /// An all-zero (all-invalid) map.
    pub fn zeros(width: usize, height: usize) -> Self {
        Self { width, height, data_m: vec![0.0; width * height] }
    }

    /// Wraps row-major data; panics only on a programming error (length mismatch).
    pub fn from_vec(width: usize, height: usize, data_m: Vec<f32>) -> Self {
        assert_eq!(data_m.len(), width * height, "DepthMap::from_vec: length != width*height");
        Self { width, height, data_m }
    }

    #[inline]
    pub fn get(&self, u: usize, v: usize) -> f32 {
        self.data_m[v * self.width + u]
    }

    #[inline]
    pub fn set(&mut self, u: usize, v: usize, value_m: f32) {
        self.data_m[v * self.width + u] = value_m;
    }

    /// Number of pixels with a value > 0.
    pub fn count_valid(&self) -> usize {
        self.data_m.iter().filter(|&&d| d > 0.0).count()
    }

    /// Mirror left-right: `out(u, v) = self(W-1-u, v)`.
    pub fn flipped_horizontally(&self) -> Self {
        let mut out = Self::zeros(self.width, self.height);
        for v in 0..self.height {
            let row = &self.data_m[v * self.width..(v + 1) * self.width];
            let dst = &mut out.data_m[v * self.width..(v + 1) * self.width];
            for (d, s) in dst.iter_mut().zip(row.iter().rev()) {
                *d = *s;
            }
        }
        out
    }

    /// Nearest-neighbour resize to `width`×`height`: each output pixel takes the source pixel under
    /// its centre ([`nearest_source`]), which keeps the 0 = invalid boundary sharp.
    pub fn resized_nearest(&self, width: usize, height: usize) -> Self {
        let mut out = Self::zeros(width, height);
        for v in 0..height {
            let sv = nearest_source(v, height, self.height);
            for u in 0..width {
                out.data_m[v * width + u] = self.data_m[sv * self.width + nearest_source(u, width, self.width)];
            }
        }
        out
    }

    /// Bilinear resize to `width`×`height` with pixel-centre alignment (OpenCV `INTER_LINEAR`
    /// semantics: source coordinate `(x + 0.5)·sx − 0.5`, clamped to the border).
    pub fn resized_bilinear(&self, width: usize, height: usize) -> Self {
        if width == self.width && height == self.height {
            return self.clone();
        }
        let sx = self.width as f64 / width as f64;
        let sy = self.height as f64 / height as f64;
        let mut out = Self::zeros(width, height);
        let maxx = self.width as f64 - 1.0;
        let maxy = self.height as f64 - 1.0;
        for v in 0..height {
            let y = ((v as f64 + 0.5) * sy - 0.5).clamp(0.0, maxy);
            let y0 = y.floor() as usize;
            let y1 = (y0 + 1).min(self.height - 1);
            let fy = (y - y0 as f64) as f32;
            for u in 0..width {
                let x = ((u as f64 + 0.5) * sx - 0.5).clamp(0.0, maxx);
                let x0 = x.floor() as usize;
                let x1 = (x0 + 1).min(self.width - 1);
                let fx = (x - x0 as f64) as f32;
                let top = self.get(x0, y0) * (1.0 - fx) + self.get(x1, y0) * fx;
                let bot = self.get(x0, y1) * (1.0 - fx) + self.get(x1, y1) * fx;
                out.set(u, v, top * (1.0 - fy) + bot * fy);
            }
        }
        out
    }
}

/// The source index under the centre of output index `i` when `n_src` samples are resized to
/// `n_out`: `⌊(i + 0.5)·n_src / n_out⌋`, clamped to the last sample.
pub fn nearest_source(i: usize, n_out: usize, n_src: usize) -> usize {
    (((i as f64 + 0.5) * n_src as f64 / n_out as f64) as usize).min(n_src - 1)
}

#[cfg(test)]
mod tests {
    #[test]
    fn nearest_resize_takes_the_source_pixel_under_each_centre() {
        assert_eq!((0..4).map(|i| nearest_source(i, 4, 8)).collect::<Vec<_>>(), [1, 3, 5, 7]);
        assert_eq!((0..3).map(|i| nearest_source(i, 3, 2)).collect::<Vec<_>>(), [0, 1, 1]);
        let m = DepthMap::from_vec(4, 2, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        assert_eq!(m.resized_nearest(2, 1).data_m, [6.0, 8.0]);
        assert_eq!(m.resized_nearest(4, 2), m);
    }

    use super::*;

    #[test]
    fn flip_is_an_involution_and_mirrors() {
        let m = DepthMap::from_vec(3, 2, vec![1., 2., 3., 4., 5., 6.]);
        let f = m.flipped_horizontally();
        assert_eq!(f.data_m, vec![3., 2., 1., 6., 5., 4.]);
        assert_eq!(f.flipped_horizontally(), m);
    }

    #[test]
    fn bilinear_resize_known_values() {
        // 2x1 -> 4x1: OpenCV gives [a, .75a+.25b, .25a+.75b, b].
        let m = DepthMap::from_vec(2, 1, vec![0.0, 4.0]);
        let r = m.resized_bilinear(4, 1);
        assert_eq!(r.data_m, vec![0.0, 1.0, 3.0, 4.0]);
        // Identity size returns the same values.
        assert_eq!(m.resized_bilinear(2, 1), m);
        // Constant maps stay constant under any resize.
        let c = DepthMap::from_vec(3, 3, vec![7.5; 9]).resized_bilinear(5, 2);
        assert!(c.data_m.iter().all(|&x| (x - 7.5).abs() < 1e-6));
    }
}
