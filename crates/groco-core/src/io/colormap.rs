//! Colour previews of depth maps: magma on disparity (Monodepth2's look).

use crate::geometry::depth_map::DepthMap;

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
