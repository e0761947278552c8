//! The in-memory image types: interleaved 8-bit RGB as decoded, planar float RGB as the networks
//! take it (a CHW tensor's layout).

/// An interleaved RGB8 image.
#[derive(Clone, Debug, PartialEq)]
pub struct Rgb8 {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

/// A 3×H×W planar RGB image with values in `[0, 1]` (the layout of a CHW tensor).
#[derive(Clone, Debug, PartialEq)]
pub struct ImageF32 {
    pub width: usize,
    pub height: usize,
    /// `data[c·H·W + v·W + u]`.
    pub data: Vec<f32>,
}

impl ImageF32 {
    /// From interleaved RGB8: value / 255.
    pub fn from_rgb8(img: &Rgb8) -> Self {
        let n = img.width * img.height;
        let mut data = vec![0f32; 3 * n];
        for (i, px) in img.data.chunks_exact(3).enumerate() {
            for c in 0..3 {
                data[c * n + i] = px[c] as f32 / 255.0;
            }
        }
        Self { width: img.width, height: img.height, data }
    }

    /// The mirror image `out(u, v) = in(W−1−u, v)`.
    pub fn flipped_horizontally(&self) -> Self {
        let mut data = self.data.clone();
        for row in data.chunks_exact_mut(self.width.max(1)) {
            row.reverse();
        }
        Self { data, ..*self }
    }

    /// Value of channel `c` at `(u, v)`.
    pub fn get(&self, c: usize, u: usize, v: usize) -> f32 {
        self.data[(c * self.height + v) * self.width + u]
    }
}
