//! GroCo's rotation augmentation (paper §3.3): a synthetic rotation of the camera about its
//! centre, applied to images as a pixel homography followed by a symmetric, aspect-preserving crop
//! and a resize, and to ground-truth depth by re-projecting its points.
//!
//! Reproduces the released `datasets/mono_dataset.py` (`warp_image`, the training-rotation draw)
//! and `evaluate_depth.py` (`warp_depth`). Conventions:
//! * `R = Rotation::matrix()` maps rotated-camera coordinates to the original camera
//!   (`X_orig = R·X_rot`), so the warped image is the view of the rotated camera with the same
//!   native intrinsics `K0`, and native pixels move by `Hm = K0·R⁻¹·K0⁻¹`.
//! * Pixel centres are at integer coordinates everywhere (as the intrinsics assume), including
//!   the crop → output resize (`u_out = u_crop·out_w/crop_w`, exactly what scaling row 0 of K
//!   means). GroCo's PIL warp/resize use half-pixel centres instead; the difference is a
//!   sub-pixel shift of the RGB input only.
//! * Rounding: GroCo rounds with `torch.round`, which is round-half-to-even, so every rounding
//!   here is [`f64::round_ties_even`]; the aspect-ratio step truncates (`.long()` of a
//!   non-negative value = floor), as GroCo's `warp_image` does. Everything is computed in `f64` (GroCo mixes
//!   in `float32`), which can only matter at exact ties.

use nalgebra::{Matrix3, Vector3};

use crate::geometry::depth_map::DepthMap;
use crate::geometry::{CameraError, Intrinsics, Rotation};

/// Why a rotation warp cannot be built or applied.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RotationError {
    #[error(transparent)]
    Intrinsics(#[from] CameraError),
    #[error(
        "output size must be positive and within {} pixels a side, {} in all; got {width}x{height}",
        crate::limits::MAX_IMAGE_SIDE_PX,
        crate::limits::MAX_IMAGE_PIXELS
    )]
    OutputSize { width: usize, height: usize },
    #[error("rotation angles must be finite, got {0:?}")]
    NonFiniteAngles(Rotation),
    #[error("not a proper rotation matrix (orthonormal, det +1): {0:?}")]
    NotARotation(Matrix3<f64>),
    #[error("rotation too large: image corner ({u}, {v}) maps behind the rotated camera")]
    CornerBehindCamera { u: f64, v: f64 },
    #[error(
        "rotation too large: the symmetric crop (x {crop_x}, y {crop_y}) leaves nothing of the {width}x{height} image"
    )]
    EmptyCrop { crop_x: usize, crop_y: usize, width: usize, height: usize },
    #[error("{what} is {got_width}x{got_height}, the warp expects {width}x{height}")]
    SizeMismatch { what: &'static str, got_width: usize, got_height: usize, width: usize, height: usize },
    #[error("{what} buffer has {got} elements, expected {expected}")]
    BufferLength { what: &'static str, got: usize, expected: usize },
}

/// One rotation augmentation of a native-resolution image: homography, crop and output intrinsics.
/// Built once per sample and applied identically to every frame and to the GT.
#[derive(Clone, Debug, PartialEq)]
pub struct RotationWarp {
    /// Native (full-resolution, unrotated) intrinsics `K0`; its size is the native image size.
    pub k_native: Intrinsics,
    /// `R`, rotated camera → original camera (`X_orig = R·X_rot`).
    pub rotation: Matrix3<f64>,
    /// `Hm = K0·R⁻¹·K0⁻¹`: native pixel → warped native pixel (GroCo's `KTK_inv`, 3×3 block).
    pub homography: Matrix3<f64>,
    /// `Hm⁻¹ = K0·R·K0⁻¹`: warped native pixel → native pixel.
    pub inverse_homography: Matrix3<f64>,
    /// Columns removed on each side of the warped native image.
    pub crop_x: usize,
    /// Rows removed at the top and at the bottom of the warped native image.
    pub crop_y: usize,
    /// `W − 2·crop_x`.
    pub crop_width: usize,
    /// `H − 2·crop_y`.
    pub crop_height: usize,
    pub out_width: usize,
    pub out_height: usize,
    /// Intrinsics of the output image (crop, then resize to `out_width`×`out_height`), unflipped.
    pub k_out: Intrinsics,
}

impl RotationWarp {
    /// The warp of GroCo's `--rotations PITCH YAW ROLL` for a native image with intrinsics
    /// `k_native`, producing `out_width`×`out_height` images.
    pub fn new(
        k_native: &Intrinsics,
        rotation: Rotation,
        out_width: usize,
        out_height: usize,
    ) -> Result<Self, RotationError> {
        if !(rotation.pitch_deg.is_finite() && rotation.yaw_deg.is_finite() && rotation.roll_deg.is_finite()) {
            return Err(RotationError::NonFiniteAngles(rotation));
        }
        Self::from_rotation_matrix(k_native, rotation.matrix(), out_width, out_height)
    }

    /// The same warp for an arbitrary rotation matrix `R` (`X_orig = R·X_rot`), e.g. the inverse
    /// of a composed rotation, which has no exact pitch/yaw/roll of its own in general.
    pub fn from_rotation_matrix(
        k_native: &Intrinsics,
        rotation: Matrix3<f64>,
        out_width: usize,
        out_height: usize,
    ) -> Result<Self, RotationError> {
        k_native.validate()?;
        if crate::limits::check_image_size(out_width, out_height, "rotation output").is_err() {
            return Err(RotationError::OutputSize { width: out_width, height: out_height });
        }
        let orthonormal = (rotation.transpose() * rotation - Matrix3::identity()).abs().max() < 1e-9;
        if !(rotation.iter().all(|x| x.is_finite()) && orthonormal && rotation.determinant() > 0.0) {
            return Err(RotationError::NotARotation(rotation));
        }
        let k = k_native.matrix();
        let k_inv = k_native.inverse_matrix();
        let homography = k * rotation.transpose() * k_inv;
        let inverse_homography = k * rotation * k_inv;

        let (w, h) = (k_native.width, k_native.height);
        let (crop_x, crop_y) = symmetric_crop(&homography, w, h, out_width, out_height)?;
        let (crop_width, crop_height) = (w - 2 * crop_x, h - 2 * crop_y);
        let k_out = k_native.cropped(crop_x, crop_y, crop_width, crop_height).scaled_to(out_width, out_height);
        Ok(Self {
            k_native: *k_native,
            rotation,
            homography,
            inverse_homography,
            crop_x,
            crop_y,
            crop_width,
            crop_height,
            out_width,
            out_height,
            k_out,
        })
    }

    /// Whether the crop is smaller than the output in either direction (the resize enlarges).
    pub fn upscales(&self) -> bool {
        self.crop_width < self.out_width || self.crop_height < self.out_height
    }

    /// Output intrinsics for a horizontally flipped sample (GroCo: `c_x ← out_w − c_x`, applied
    /// after the crop and resize).
    pub fn flipped_k_out(&self) -> Intrinsics {
        self.k_out.flipped_horizontally()
    }

    /// Native pixel → warped native pixel through `Hm`; `None` if it lands behind the rotated camera.
    pub fn warp_point(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        apply_homography(&self.homography, u, v)
    }

    /// Warped native pixel → native pixel through `Hm⁻¹`; `None` if it lands behind the camera.
    pub fn unwarp_point(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        apply_homography(&self.inverse_homography, u, v)
    }

    /// Warped native pixel → output pixel: remove the crop, then scale to the output size.
    pub fn to_output(&self, u: f64, v: f64) -> (f64, f64) {
        let (sx, sy) = self.output_scale();
        ((u - self.crop_x as f64) * sx, (v - self.crop_y as f64) * sy)
    }

    /// Output pixel → warped native pixel, inverse of [`Self::to_output`].
    pub fn from_output(&self, u: f64, v: f64) -> (f64, f64) {
        let (sx, sy) = self.output_scale();
        (u / sx + self.crop_x as f64, v / sy + self.crop_y as f64)
    }

    /// Native pixel → output pixel (the whole chain); equals `k_out.project(R⁻¹·X)` for any
    /// 3-D point `X` seen at that native pixel.
    pub fn output_from_native(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        self.warp_point(u, v).map(|(x, y)| self.to_output(x, y))
    }

    /// Output pixel → native pixel (the chain the image warp samples along).
    pub fn native_from_output(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let (x, y) = self.from_output(u, v);
        self.unwarp_point(x, y)
    }

    /// Output pixels per crop pixel, horizontally and vertically.
    fn output_scale(&self) -> (f64, f64) {
        (self.out_width as f64 / self.crop_width as f64, self.out_height as f64 / self.crop_height as f64)
    }

    /// GT depth seen by the rotated camera, cropped like the image (GroCo's `warp_depth`), at native
    /// resolution: `crop_width`×`crop_height`. See [`Self::warp_depth_uncropped`].
    pub fn warp_depth(&self, gt: &DepthMap) -> Result<DepthMap, RotationError> {
        let full = self.warp_depth_uncropped(gt)?;
        let mut out = DepthMap::zeros(self.crop_width, self.crop_height);
        for v in 0..self.crop_height {
            let src = (v + self.crop_y) * full.width + self.crop_x;
            out.data_m[v * self.crop_width..(v + 1) * self.crop_width]
                .copy_from_slice(&full.data_m[src..src + self.crop_width]);
        }
        Ok(out)
    }

    /// GT depth re-projected into the rotated camera on the native W×H grid, before the crop.
    /// Every pixel with `d > 0` becomes the point `d·K0⁻¹[u, v, 1]`, expressed in the rotated
    /// camera (`R⁻¹·X`), whose depth `d'` is written at its rounded projection when
    /// `0 ≤ u' < W−1`, `0 ≤ v' < H−1`, `d' > 0` (GroCo's bounds). Collisions keep the minimum
    /// depth, the visible surface (GroCo keeps an arbitrary writer).
    pub fn warp_depth_uncropped(&self, gt: &DepthMap) -> Result<DepthMap, RotationError> {
        let (w, h) = (self.k_native.width, self.k_native.height);
        check_size("GT depth map", gt.width, gt.height, w, h)?;
        if gt.data_m.len() != w * h {
            return Err(RotationError::BufferLength { what: "GT depth map", got: gt.data_m.len(), expected: w * h });
        }
        let k = &self.k_native;
        let r_inv = self.rotation.transpose();
        let mut out = DepthMap::zeros(w, h);
        for v in 0..h {
            for u in 0..w {
                let d = gt.get(u, v);
                if !(d > 0.0 && d.is_finite()) {
                    continue;
                }
                let p = r_inv * (k.ray(u as f64, v as f64) * d as f64);
                if p.z.is_nan() || p.z <= 0.0 {
                    continue;
                }
                let (x, y) = k.project(&p);
                if !(x >= 0.0 && y >= 0.0 && x < (w - 1) as f64 && y < (h - 1) as f64) {
                    continue;
                }
                let (ui, vi) = (x.round_ties_even() as usize, y.round_ties_even() as usize);
                let d_new = p.z as f32;
                let cell = &mut out.data_m[vi * w + ui];
                if *cell == 0.0 || d_new < *cell {
                    *cell = d_new;
                }
            }
        }
        Ok(out)
    }

    /// The rotated, cropped and resized `out_width`×`out_height` RGB8 image (interleaved) of a
    /// native `width`×`height` image: each output pixel follows `output → crop → warped native
    /// → native (Hm⁻¹)` and samples the native image bilinearly. The native image covers
    /// `[−0.5, W−0.5]×[−0.5, H−0.5]` (integer pixel centres, border pixels replicated over their
    /// outer half); samples beyond it are black.
    pub fn warp_image_rgb(&self, rgb: &[u8], width: usize, height: usize) -> Result<Vec<u8>, RotationError> {
        check_size("RGB image", width, height, self.k_native.width, self.k_native.height)?;
        let expected = width * height * 3;
        if rgb.len() != expected {
            return Err(RotationError::BufferLength {
                what: "RGB8 image (width·height·3)", got: rgb.len(), expected
            });
        }
        let mut out = vec![0u8; self.out_width * self.out_height * 3];
        for v in 0..self.out_height {
            for u in 0..self.out_width {
                if let Some((x, y)) = self.native_from_output(u as f64, v as f64) {
                    if let Some(px) = sample_bilinear_rgb(rgb, width, height, x, y) {
                        let o = (v * self.out_width + u) * 3;
                        out[o..o + 3].copy_from_slice(&px);
                    }
                }
            }
        }
        Ok(out)
    }
}

/// GroCo's symmetric crop (its `warp_image`): the margins that remove the black borders of
/// the warped image while keeping the principal point centred, then widened on the too-long side
/// to the output aspect ratio `out_h/out_w`.
fn symmetric_crop(
    hm: &Matrix3<f64>,
    w: usize,
    h: usize,
    out_w: usize,
    out_h: usize,
) -> Result<(usize, usize), RotationError> {
    let (wf, hf) = (w as f64, h as f64);
    // (0,0), (W,0), (0,H), (W,H): left corners are 0 and 2, right 1 and 3, top 0 and 1, bottom 2 and 3.
    let mut c = [(0.0, 0.0); 4];
    for (i, &(u, v)) in [(0.0, 0.0), (wf, 0.0), (0.0, hf), (wf, hf)].iter().enumerate() {
        c[i] = apply_homography(hm, u, v).ok_or(RotationError::CornerBehindCamera { u, v })?;
    }
    let cx = c[0].0.max(c[2].0).max(wf - c[1].0.min(c[3].0)).max(0.0).round_ties_even();
    let cy = c[0].1.max(c[1].1).max(hf - c[2].1.min(c[3].1)).max(0.0).round_ties_even();
    let empty = || RotationError::EmptyCrop {
        crop_x: cx.min(usize::MAX as f64) as usize,
        crop_y: cy.min(usize::MAX as f64) as usize,
        width: w,
        height: h,
    };
    if 2.0 * cx >= wf || 2.0 * cy >= hf {
        return Err(empty());
    }
    let (mut cx, mut cy) = (cx as usize, cy as usize);
    let (cw, ch) = ((w - 2 * cx) as f64, (h - 2 * cy) as f64);
    let out_ratio = out_h as f64 / out_w as f64;
    let in_ratio = ch / cw;
    if in_ratio > out_ratio {
        cy += ((ch - cw * out_ratio) / 2.0).floor() as usize;
    } else if in_ratio < out_ratio {
        cx += ((cw - ch / out_ratio) / 2.0).floor() as usize;
    }
    if 2 * cx >= w || 2 * cy >= h {
        return Err(RotationError::EmptyCrop { crop_x: cx, crop_y: cy, width: w, height: h });
    }
    Ok((cx, cy))
}

/// `H·[u, v, 1]` with the homogeneous divide; `None` when the point is at or behind the camera
/// (non-positive third coordinate) or not finite.
fn apply_homography(hm: &Matrix3<f64>, u: f64, v: f64) -> Option<(f64, f64)> {
    let p = hm * Vector3::new(u, v, 1.0);
    if p.z.is_nan() || p.z <= 0.0 {
        return None;
    }
    let (x, y) = (p.x / p.z, p.y / p.z);
    (x.is_finite() && y.is_finite()).then_some((x, y))
}

fn check_size(what: &'static str, got_w: usize, got_h: usize, w: usize, h: usize) -> Result<(), RotationError> {
    if (got_w, got_h) != (w, h) {
        return Err(RotationError::SizeMismatch { what, got_width: got_w, got_height: got_h, width: w, height: h });
    }
    Ok(())
}

/// Bilinear RGB sample at `(x, y)` (integer pixel centres); `None` outside the image's extent
/// `[−0.5, W−0.5]×[−0.5, H−0.5]`, border pixels replicated within it.
fn sample_bilinear_rgb(rgb: &[u8], w: usize, h: usize, x: f64, y: f64) -> Option<[u8; 3]> {
    if !(x >= -0.5 && y >= -0.5 && x <= w as f64 - 0.5 && y <= h as f64 - 0.5) {
        return None;
    }
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let at = |xx: usize, yy: usize, c: usize| rgb[(yy * w + xx) * 3 + c] as f64;
    let mut px = [0u8; 3];
    for (c, p) in px.iter_mut().enumerate() {
        let top = at(x0, y0, c) * (1.0 - fx) + at(x1, y0, c) * fx;
        let bot = at(x0, y1, c) * (1.0 - fx) + at(x1, y1, c) * fx;
        *p = (top * (1.0 - fy) + bot * fy).round().clamp(0.0, 255.0) as u8;
    }
    Some(px)
}

/// Random training rotations (paper §3.3; GroCo's `mono_dataset.py` draw): one axis drawn with
/// probability 1/3 each, its amplitude scaled by U(−1, 1). Amplitudes in degrees.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RotationSampler {
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    pub roll_deg: f64,
    /// Reproduce the released code, which zeroes the yaw amplitude before the draw: the yaw
    /// branch (1/3 of the samples) then yields no rotation. `false` = the paper's yaw ±15°.
    pub yaw_as_released: bool,
}

impl Default for RotationSampler {
    /// The paper's amplitudes: ±5° pitch, ±15° yaw, ±5° roll, yaw enabled.
    fn default() -> Self {
        Self::paper()
    }
}

impl RotationSampler {
    /// The paper's amplitudes: ±5° pitch, ±15° yaw, ±5° roll, yaw enabled.
    pub fn paper() -> Self {
        Self { pitch_deg: 5.0, yaw_deg: 15.0, roll_deg: 5.0, yaw_as_released: false }
    }

    /// The rotation for two uniforms in `[0, 1)`, drawn in GroCo's order: `u_axis` picks pitch
    /// (`< 1/3`), yaw (`< 2/3`) or roll, and `u_amp` scales that axis's amplitude by
    /// `2·u_amp − 1`. Values outside `[0, 1]` are clamped; NaN counts as 0.5.
    pub fn sample(&self, u_axis: f64, u_amp: f64) -> Rotation {
        let sanitize = |u: f64| if u.is_nan() { 0.5 } else { u.clamp(0.0, 1.0) };
        let (u_axis, u_amp) = (sanitize(u_axis), sanitize(u_amp));
        let factor = u_amp * 2.0 - 1.0;
        if u_axis < 1.0 / 3.0 {
            Rotation::new(self.pitch_deg * factor, 0.0, 0.0)
        } else if u_axis < 2.0 / 3.0 {
            let yaw = if self.yaw_as_released { 0.0 } else { self.yaw_deg * factor };
            Rotation::new(0.0, yaw, 0.0)
        } else {
            Rotation::new(0.0, 0.0, self.roll_deg * factor)
        }
    }
}
