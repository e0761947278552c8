//! `--crop-bottom PX` / `--crop TOP,BOTTOM,LEFT,RIGHT`: pixels cut off the undistorted frames
//! (a visible bonnet), with the intrinsics shifted to match (docs/conventions.md: a crop at
//! `(x0, y0)` subtracts them from `(cx, cy)`).

use anyhow::{bail, Result};
use groco_core::geometry::Rgb8;
use groco_core::Intrinsics;

/// Pixels removed from each side of the frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Crop {
    pub top: usize,
    pub bottom: usize,
    pub left: usize,
    pub right: usize,
}

/// Parses `--crop TOP,BOTTOM,LEFT,RIGHT` (four whole numbers of pixels).
pub fn parse_crop(s: &str) -> Result<Crop, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad = || format!("expected four whole numbers of pixels TOP,BOTTOM,LEFT,RIGHT, got '{s}'");
    if parts.len() != 4 {
        return Err(bad());
    }
    let mut v = [0usize; 4];
    for (slot, p) in v.iter_mut().zip(&parts) {
        *slot = p.parse().map_err(|_| bad())?;
    }
    Ok(Crop { top: v[0], bottom: v[1], left: v[2], right: v[3] })
}

impl Crop {
    pub fn is_none(&self) -> bool {
        *self == Crop::default()
    }

    /// The intrinsics of the cropped frames of a `k`-sized image; an error when less than
    /// `min_size` pixels would remain in either direction.
    pub fn intrinsics(&self, k: &Intrinsics, min_size: usize) -> Result<Intrinsics> {
        let (w, h) = (k.width, k.height);
        let keep_w = w.checked_sub(self.left + self.right).filter(|&n| n >= min_size);
        let keep_h = h.checked_sub(self.top + self.bottom).filter(|&n| n >= min_size);
        let (Some(cw), Some(ch)) = (keep_w, keep_h) else {
            bail!(
                "the crop (top {}, bottom {}, left {}, right {}) leaves less than {min_size}x{min_size} of the \
                 {w}x{h} frames",
                self.top,
                self.bottom,
                self.left,
                self.right
            );
        };
        Ok(k.cropped(self.left, self.top, cw, ch))
    }

    /// The cropped frame (the image must have the size the crop was checked for).
    pub fn apply(&self, img: Rgb8) -> Rgb8 {
        if self.is_none() {
            return img;
        }
        let (w, h) = (img.width - self.left - self.right, img.height - self.top - self.bottom);
        let mut data = Vec::with_capacity(w * h * 3);
        for v in self.top..self.top + h {
            let row = (v * img.width + self.left) * 3;
            data.extend_from_slice(&img.data[row..row + w * 3]);
        }
        Rgb8 { width: w, height: h, data }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_pixels_and_shifts_the_principal_point() {
        assert_eq!(parse_crop("1, 2,3,4"), Ok(Crop { top: 1, bottom: 2, left: 3, right: 4 }));
        assert!(parse_crop("1,2,3").unwrap_err().contains("'1,2,3'"));
        assert!(parse_crop("1,2,3,-4").is_err());
        let k = Intrinsics::new(100.0, 100.0, 4.5, 3.0, 10, 8).unwrap();
        let c = Crop { top: 1, bottom: 2, left: 3, right: 1 };
        let kc = c.intrinsics(&k, 1).unwrap();
        assert_eq!((kc.cx, kc.cy, kc.width, kc.height), (1.5, 2.0, 6, 5));
        let data: Vec<u8> = (0..10 * 8 * 3).map(|i| i as u8).collect();
        let out = c.apply(Rgb8 { width: 10, height: 8, data: data.clone() });
        assert_eq!((out.width, out.height), (6, 5));
        // Output (0, 0) is input (3, 1).
        assert_eq!(out.data[..3], data[(10 + 3) * 3..(10 + 3) * 3 + 3]);
        let e = Crop { bottom: 8, ..Crop::default() }.intrinsics(&k, 1).unwrap_err().to_string();
        assert!(e.contains("bottom 8") && e.contains("10x8"), "{e}");
    }
}
