//! Back-projection of a depth map into a coloured point cloud in the camera frame (x right,
//! y down, z forward; `docs/conventions.md`): what `groco infer` writes as `<stem>.ply`.

use crate::geometry::depth_map::DepthMap;
use crate::geometry::Intrinsics;
use crate::geometry::Rgb8;

/// Points (metres, camera frame) and one RGB colour per point, as written to a PLY.
pub type ColoredPoints = (Vec<[f32; 3]>, Vec<[u8; 3]>);

/// The colour of every point when no image is given.
pub const DEFAULT_GREY: [u8; 3] = [128, 128, 128];

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PointCloudError {
    #[error(
        "intrinsics are for a {k_width}x{k_height} image but the depth map is {width}x{height} \
         (scale them with Intrinsics::scaled_to first)"
    )]
    IntrinsicsSize { k_width: usize, k_height: usize, width: usize, height: usize },
    #[error("the colour image is {rgb_width}x{rgb_height} but the depth map is {width}x{height}")]
    ImageSize { rgb_width: usize, rgb_height: usize, width: usize, height: usize },
    #[error("{what} is {width}x{height} but holds {got} values, expected {expected}")]
    BufferLength { what: &'static str, width: usize, height: usize, got: usize, expected: usize },
    #[error(transparent)]
    Camera(#[from] crate::geometry::CameraError),
}

/// Points `X = d·K⁻¹·[u, v, 1]ᵀ` (so `z = d`, pixel centres at integers) of every pixel with a
/// finite depth `d > 0`, in row-major pixel order, each with its colour from `rgb` (grey 128
/// when `rgb` is `None`). `k` and `rgb` must have the depth map's size: a depth map at another
/// resolution needs `k.scaled_to(depth.width, depth.height)`; a mismatch is an error, never a
/// silent rescale. Computed in f64, stored as f32.
pub fn depth_to_points(depth: &DepthMap, k: &Intrinsics, rgb: Option<&Rgb8>) -> Result<ColoredPoints, PointCloudError> {
    let (w, h) = (depth.width, depth.height);
    let n = w.saturating_mul(h);
    if depth.data_m.len() != n {
        return Err(PointCloudError::BufferLength {
            what: "depth map",
            width: w,
            height: h,
            got: depth.data_m.len(),
            expected: n,
        });
    }
    k.validate()?;
    if (k.width, k.height) != (w, h) {
        return Err(PointCloudError::IntrinsicsSize { k_width: k.width, k_height: k.height, width: w, height: h });
    }
    if let Some(img) = rgb {
        if (img.width, img.height) != (w, h) {
            return Err(PointCloudError::ImageSize {
                rgb_width: img.width,
                rgb_height: img.height,
                width: w,
                height: h,
            });
        }
        if img.data.len() != n * 3 {
            return Err(PointCloudError::BufferLength {
                what: "colour image (RGB8)",
                width: w,
                height: h,
                got: img.data.len(),
                expected: n * 3,
            });
        }
    }
    let valid = depth.data_m.iter().filter(|d| d.is_finite() && **d > 0.0).count();
    let mut points = Vec::with_capacity(valid);
    let mut colors = Vec::with_capacity(valid);
    for v in 0..h {
        let ry = (v as f64 - k.cy) / k.fy;
        for u in 0..w {
            let i = v * w + u;
            let d = depth.data_m[i];
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let dd = d as f64;
            points.push([(dd * (u as f64 - k.cx) / k.fx) as f32, (dd * ry) as f32, d]);
            colors.push(match rgb {
                Some(img) => [img.data[3 * i], img.data[3 * i + 1], img.data[3 * i + 2]],
                None => DEFAULT_GREY,
            });
        }
    }
    Ok((points, colors))
}
