//! Colour previews of depth maps: magma on disparity (Monodepth2's look), RGB PNG output.

use std::path::Path;

use crate::depth_map::DepthMap;
use crate::io::depth_png::PngError;

/// Colours a depth map with magma applied to disparity `1/d`, normalised by the given percentile
/// of the valid disparities (Monodepth2 uses the 95th); invalid pixels (d ≤ 0) are black.
pub fn depth_to_magma_rgb(map: &DepthMap, percentile: f64) -> Vec<u8> {
    let mut disp: Vec<f32> = map.data_m.iter().filter(|&&d| d > 0.0 && d.is_finite()).map(|&d| 1.0 / d).collect();
    let vmax = if disp.is_empty() {
        1.0
    } else {
        let k = (((disp.len() - 1) as f64) * percentile.clamp(0.0, 1.0)).round() as usize;
        *disp.select_nth_unstable_by(k, |a, b| a.total_cmp(b)).1
    };
    let mut out = Vec::with_capacity(map.data_m.len() * 3);
    for &d in &map.data_m {
        if d > 0.0 && d.is_finite() {
            let t = ((1.0 / d) / vmax).clamp(0.0, 1.0) as f64;
            let c = colorous::MAGMA.eval_continuous(t);
            out.extend_from_slice(&[c.r, c.g, c.b]);
        } else {
            out.extend_from_slice(&[0, 0, 0]);
        }
    }
    out
}

/// RGB8 PNG bytes of interleaved pixels.
pub fn encode_rgb8_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>, PngError> {
    super::depth_png::encode(path, width, height, png::ColorType::Rgb, png::BitDepth::Eight, rgb)
}

/// Writes interleaved RGB8 pixels as a PNG, atomically.
pub fn write_rgb8_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<(), PngError> {
    let out = encode_rgb8_png(path, width, height, rgb)?;
    super::write_atomic(path, &out).map_err(|source| PngError::Io { path: path.into(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn near_is_bright_far_is_dark_invalid_is_black() {
        let m = DepthMap::from_vec(3, 1, vec![1.0, 50.0, 0.0]);
        let rgb = depth_to_magma_rgb(&m, 0.95);
        let lum = |i: usize| rgb[3 * i] as u32 + rgb[3 * i + 1] as u32 + rgb[3 * i + 2] as u32;
        assert!(lum(0) > lum(1));
        assert_eq!(&rgb[6..9], &[0, 0, 0]);
    }
}
