//! The ground attention against the true ground, where a class map says which pixels are ground
//! (paper §3.4: the scale is read off the road wherever the road is, so the attention must be a
//! ground segmentation, not a band of bottom rows).

use serde::Serialize;

/// Attention above this counts as "ground".
pub const ATTENTION_THRESHOLD: f32 = 0.5;

/// Pixel counts of one or more images, pooled: the attention `α' > 0.5` against the true ground.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct AttentionCounts {
    /// Ground with attention (true positives), non-ground with attention, ground without.
    pub ground_attended: u64,
    pub non_ground_attended: u64,
    pub ground_missed: u64,
    /// All pixels compared.
    pub pixels: u64,
    /// Non-ground pixels in the bottom third of the image (close vehicles, curbs, poles) and how
    /// many of them the attention rejects.
    pub near_non_ground: u64,
    pub near_non_ground_rejected: u64,
}

impl AttentionCounts {
    /// Counts one image: `attention` and `ground_mask` (1 = ground, 0 = not) both `width`×`height`,
    /// row-major. `None` when the sizes disagree.
    pub fn of_image(attention: &[f32], ground_mask: &[u8], width: usize, height: usize) -> Option<Self> {
        if attention.len() != width * height || ground_mask.len() != width * height {
            return None;
        }
        let mut c = Self { pixels: (width * height) as u64, ..Self::default() };
        let near_from = height - height / 3;
        for (i, (&a, &g)) in attention.iter().zip(ground_mask).enumerate() {
            let attended = a > ATTENTION_THRESHOLD;
            match (g > 0, attended) {
                (true, true) => c.ground_attended += 1,
                (true, false) => c.ground_missed += 1,
                (false, true) => c.non_ground_attended += 1,
                (false, false) => {}
            }
            if g == 0 && i / width >= near_from {
                c.near_non_ground += 1;
                c.near_non_ground_rejected += u64::from(!attended);
            }
        }
        Some(c)
    }

    /// Adds another image's counts.
    pub fn add(&mut self, o: &Self) {
        self.ground_attended += o.ground_attended;
        self.non_ground_attended += o.non_ground_attended;
        self.ground_missed += o.ground_missed;
        self.pixels += o.pixels;
        self.near_non_ground += o.near_non_ground;
        self.near_non_ground_rejected += o.near_non_ground_rejected;
    }

    /// The summary (NaN where a ratio has no pixels).
    pub fn scores(&self) -> AttentionScores {
        let ratio = |a: u64, b: u64| if b == 0 { f64::NAN } else { a as f64 / b as f64 };
        let tp = self.ground_attended;
        AttentionScores {
            precision: ratio(tp, tp + self.non_ground_attended),
            recall: ratio(tp, tp + self.ground_missed),
            iou: ratio(tp, tp + self.non_ground_attended + self.ground_missed),
            near_rejected: ratio(self.near_non_ground_rejected, self.near_non_ground),
            coverage: ratio(tp + self.non_ground_attended, self.pixels),
            ground_fraction: ratio(tp + self.ground_missed, self.pixels),
        }
    }
}

/// The attention as a ground segmentation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AttentionScores {
    /// Of the attended pixels, the share that is ground.
    pub precision: f64,
    /// Of the ground pixels, the share attended.
    pub recall: f64,
    /// Attended ∩ ground over attended ∪ ground.
    pub iou: f64,
    /// Of the non-ground pixels in the bottom third, the share the attention rejects.
    pub near_rejected: f64,
    /// The share of the image attended (`α' > 0.5`) and the share that is ground.
    pub coverage: f64,
    pub ground_fraction: f64,
}

impl Default for AttentionScores {
    fn default() -> Self {
        AttentionCounts::default().scores()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_scores_are_known_values() {
        // 3 rows x 4: the bottom row is the "near" third. Ground = the two right columns.
        let mask = [0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 1, 1];
        // Attention on the bottom row everywhere (a band) and on one ground pixel above.
        let att = [0.0, 0.0, 0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8, 0.7, 0.6, 0.99];
        let c = AttentionCounts::of_image(&att, &mask, 4, 3).unwrap();
        assert_eq!((c.ground_attended, c.non_ground_attended, c.ground_missed), (3, 2, 3));
        assert_eq!((c.near_non_ground, c.near_non_ground_rejected), (2, 0));
        let s = c.scores();
        assert_eq!((s.precision, s.recall, s.iou), (0.6, 0.5, 3.0 / 8.0));
        assert_eq!((s.near_rejected, s.coverage, s.ground_fraction), (0.0, 5.0 / 12.0, 0.5));
        // Pooled over two images; threshold is strict.
        let mut p = c;
        p.add(&AttentionCounts::of_image(&[0.5; 12], &mask, 4, 3).unwrap());
        assert_eq!((p.ground_missed, p.near_non_ground_rejected, p.pixels), (9, 2, 24));
        assert!(AttentionCounts::of_image(&att, &mask, 3, 3).is_none());
        assert!(AttentionCounts::default().scores().iou.is_nan());
    }
}
