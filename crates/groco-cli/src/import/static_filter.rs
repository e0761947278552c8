//! The static-frame filter: frames taken while the camera stands still give self-supervision no
//! parallax and are dropped.
//!
//! Measure: both frames are turned grey and box-downscaled to at most [`SIGNATURE_WIDTH`] columns;
//! the downscaled image is cut into [`BLOCK`]×[`BLOCK`] blocks, and each block that has texture
//! (mean absolute deviation ≥ [`MIN_TEXTURE`] grey levels in the last kept frame: flat sky or
//! road cannot show motion) gives the median absolute difference of its pixels. The frame's score
//! is the median over those blocks, so that moving objects covering less than half of the textured
//! blocks, and sensor or compression noise, do not make a still camera look moving. A frame whose
//! score against the last kept frame is below the threshold is static.

/// Columns of the downscaled grey image the measure works on (at most).
pub const SIGNATURE_WIDTH: usize = 160;
/// Side of a block of the downscaled image, pixels.
pub const BLOCK: usize = 8;
/// The texture (mean absolute deviation, grey levels 0..255) a block needs to count.
pub const MIN_TEXTURE: f32 = 2.0;
/// Default `--static-threshold`, grey levels (0..255): a still frame re-encoded as JPEG at
/// quality 60 scores 1.2, sensor noise of ±3 levels 0.5, consecutive `groco synth` frames at
/// 320×96 (0.5–1.5 m apart) 5–6.
pub const DEFAULT_STATIC_THRESHOLD: f64 = 2.0;

/// A frame reduced to what the measure compares: a small grey image.
#[derive(Clone, Debug)]
pub struct Signature {
    width: usize,
    height: usize,
    grey: Vec<f32>,
}

impl Signature {
    /// The grey (Rec. 601 luma), box-downscaled signature of an RGB8 frame.
    pub fn of(width: usize, height: usize, rgb: &[u8]) -> Self {
        let f = width.div_ceil(SIGNATURE_WIDTH).max(1);
        let (w, h) = ((width / f).max(1), (height / f).max(1));
        let mut grey = vec![0f32; w * h];
        let mut count = vec![0u32; w * h];
        for v in 0..height.min(h * f) {
            for u in 0..width.min(w * f) {
                let p = &rgb[(v * width + u) * 3..(v * width + u) * 3 + 3];
                let y = 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32;
                let i = (v / f) * w + u / f;
                grey[i] += y;
                count[i] += 1;
            }
        }
        for (g, c) in grey.iter_mut().zip(&count) {
            *g /= (*c).max(1) as f32;
        }
        Self { width: w, height: h, grey }
    }

    /// The motion score of `self` against `reference` (see the module doc), grey levels; `None`
    /// when the two differ in size or `reference` has no textured block (nothing to measure).
    pub fn motion_from(&self, reference: &Signature) -> Option<f64> {
        if (self.width, self.height) != (reference.width, reference.height) {
            return None;
        }
        let (w, h) = (self.width, self.height);
        let mut scores = Vec::new();
        let mut block = Vec::with_capacity(BLOCK * BLOCK);
        let mut diffs = Vec::with_capacity(BLOCK * BLOCK);
        for by in (0..h).step_by(BLOCK) {
            for bx in (0..w).step_by(BLOCK) {
                block.clear();
                diffs.clear();
                for v in by..(by + BLOCK).min(h) {
                    for u in bx..(bx + BLOCK).min(w) {
                        let i = v * w + u;
                        block.push(reference.grey[i]);
                        diffs.push((self.grey[i] - reference.grey[i]).abs());
                    }
                }
                let mean = block.iter().sum::<f32>() / block.len() as f32;
                let mad = block.iter().map(|g| (g - mean).abs()).sum::<f32>() / block.len() as f32;
                if mad >= MIN_TEXTURE {
                    scores.push(median(&mut diffs));
                }
            }
        }
        if scores.is_empty() {
            return None;
        }
        Some(median(&mut scores) as f64)
    }
}

fn median(v: &mut [f32]) -> f32 {
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    *m
}

/// Keeps a frame when its score against the last kept frame reaches the threshold (the first
/// frame is always kept; a frame that cannot be measured is kept).
#[derive(Debug)]
pub struct StaticFilter {
    threshold: f64,
    enabled: bool,
    last: Option<Signature>,
}

impl StaticFilter {
    pub fn new(threshold: f64, enabled: bool) -> Self {
        Self { threshold, enabled, last: None }
    }

    /// Whether to keep the frame of signature `sig`; a kept frame becomes the reference.
    pub fn keep(&mut self, sig: Signature) -> bool {
        let keep = match (&self.last, self.enabled) {
            (Some(last), true) => sig.motion_from(last).is_none_or(|s| s >= self.threshold),
            _ => true,
        };
        if keep {
            self.last = Some(sig);
        }
        keep
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured 320×96 frame shifted by `dx` pixels, with a moving square at `obj`.
    fn frame(dx: usize, obj: Option<(usize, usize)>) -> Vec<u8> {
        let (w, h) = (320, 96);
        let mut rgb = vec![0u8; w * h * 3];
        for v in 0..h {
            for u in 0..w {
                let x = u + dx;
                let t = ((x * 37 + v * 11) % 97) as u8 + ((x / 5 + v / 3) % 7 * 20) as u8;
                rgb[(v * w + u) * 3..(v * w + u) * 3 + 3].fill(t);
            }
        }
        if let Some((ou, ov)) = obj {
            for v in ov..ov + 24 {
                for u in ou..ou + 24 {
                    rgb[(v * w + u) * 3..(v * w + u) * 3 + 3].fill(255);
                }
            }
        }
        rgb
    }

    #[test]
    fn a_still_camera_with_a_moving_object_is_static_a_moving_one_is_not() {
        let sig = |rgb: &[u8]| Signature::of(320, 96, rgb);
        let base = sig(&frame(0, Some((10, 10))));
        assert_eq!(sig(&frame(0, Some((10, 10)))).motion_from(&base), Some(0.0));
        let object_moved = sig(&frame(0, Some((200, 50)))).motion_from(&base).unwrap();
        assert!(object_moved < DEFAULT_STATIC_THRESHOLD, "{object_moved}");
        let camera_moved = sig(&frame(3, Some((10, 10)))).motion_from(&base).unwrap();
        assert!(camera_moved > 2.0 * DEFAULT_STATIC_THRESHOLD, "{camera_moved}");
        // A flat frame has nothing to measure: kept.
        let flat = Signature::of(320, 96, &vec![128u8; 320 * 96 * 3]);
        assert_eq!(flat.motion_from(&flat), None);
        let mut f = StaticFilter::new(DEFAULT_STATIC_THRESHOLD, true);
        let kept: Vec<bool> = [0, 0, 3, 3, 3, 6].iter().map(|&dx| f.keep(sig(&frame(dx, None)))).collect();
        assert_eq!(kept, [true, false, true, false, false, true]);
        let mut off = StaticFilter::new(DEFAULT_STATIC_THRESHOLD, false);
        assert!((0..3).all(|_| off.keep(sig(&frame(0, None)))));
    }
}
