//! Differentiable view synthesis (monodepth2's `generate_images_pred`): back-project the target
//! pixels with the target depth, move them into the source camera, project, and bilinearly sample
//! the source image at exactly those pixel coordinates (align-corners semantics, border padding;
//! docs/conventions.md).

use crate::geometry::{backproject, check_shape, pixels_to_grid, project, GeometryError};
use tch::Tensor;

/// `grid_sampler_2d` interpolation mode 0 = bilinear.
const BILINEAR: i64 = 0;
/// `grid_sampler_2d` padding mode 1 = border (replicate the edge pixels).
const PADDING_BORDER: i64 = 1;

/// Why a warp function rejected its input.
#[derive(Debug, thiserror::Error)]
pub enum WarpError {
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error("{name}: {message}")]
    Mismatch { name: &'static str, message: String },
}

/// Bilinear sampling of `image: B×C×H×W` at pixel coordinates `uv: B×H'×W'×2` (last axis
/// `(u, v)`, integer = pixel centre) with border padding → `B×C×H'×W'`; `grid_sample(...,
/// padding_mode="border", align_corners=True)` after [`pixels_to_grid`], so `uv = (3, 2)` returns
/// pixel `[.., 2, 3]` exactly.
pub fn sample_border(image: &Tensor, uv: &Tensor) -> Result<Tensor, WarpError> {
    let is = check_shape("sample_border image", image, &[None, None, None, None], "B×C×H×W")?;
    let us = check_shape("sample_border uv", uv, &[None, None, None, Some(2)], "B×H×W×2")?;
    if is[0] != us[0] {
        return Err(WarpError::Mismatch {
            name: "sample_border",
            message: format!("image batch {} != uv batch {}", is[0], us[0]),
        });
    }
    let grid = pixels_to_grid(&uv.to_kind(image.kind()), is[2], is[3])?;
    Ok(image.grid_sampler_2d(&grid, BILINEAR, PADDING_BORDER, true))
}

/// A synthesised view and where it was sampled from.
#[derive(Debug)]
pub struct Warped {
    /// The source image resampled into the target view, `B×C×H×W`.
    pub image: Tensor,
    /// Source-pixel coordinates `(u', v')` of every target pixel, `B×H×W×2` (may lie outside
    /// the image; such pixels took the border value).
    pub source_uv: Tensor,
}

/// View synthesis with the sampling coordinates: `uv = project(backproject(depth_m, inv_k), k,
/// cam_from_cam)`, `image = sample_border(source, uv)`. `source: B×C×H×W` (any C), `depth_m:
/// B×1×H×W` target depth, `inv_k`/`k: B×3×3` (target resp. source intrinsics at this
/// resolution), `cam_from_cam: B×4×4` mapping target-camera points into the source camera.
pub fn warp_image_with_coords(
    source: &Tensor,
    depth_m: &Tensor,
    inv_k: &Tensor,
    k: &Tensor,
    cam_from_cam: &Tensor,
) -> Result<Warped, WarpError> {
    let ss = check_shape("warp_image source", source, &[None, None, None, None], "B×C×H×W")?;
    let ds = check_shape("warp_image depth_m", depth_m, &[None, Some(1), None, None], "B×1×H×W")?;
    if ss[0] != ds[0] || ss[2] != ds[2] || ss[3] != ds[3] {
        return Err(WarpError::Mismatch {
            name: "warp_image",
            message: format!("source {ss:?} and depth_m {ds:?} must share B, H, W"),
        });
    }
    let points = backproject(depth_m, inv_k)?;
    let source_uv = project(&points, k, cam_from_cam, ds[2], ds[3])?;
    let image = sample_border(source, &source_uv)?;
    Ok(Warped { image, source_uv })
}

/// View synthesis `I_{f→0} = source⟨proj(K · cam_T_cam · D · K⁻¹ p)⟩`; see
/// [`warp_image_with_coords`] for the arguments.
pub fn warp_image(
    source: &Tensor,
    depth_m: &Tensor,
    inv_k: &Tensor,
    k: &Tensor,
    cam_from_cam: &Tensor,
) -> Result<Tensor, WarpError> {
    Ok(warp_image_with_coords(source, depth_m, inv_k, k, cam_from_cam)?.image)
}
