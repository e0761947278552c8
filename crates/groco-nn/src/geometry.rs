//! Batched camera geometry for view synthesis (monodepth2's `layers.py`), kornia-style small pure functions.
//!
//! Conventions (docs/conventions.md): tensors are `B×C×H×W`; pixel centres at integer coordinates
//! `u = 0..W−1` (column), `v = 0..H−1` (row), pixel `(u, v)` sees the ray `K⁻¹·[u, v, 1]ᵀ`; camera
//! frame x right, y down, z forward; depth is z in metres. Every function works for any floating
//! kind (f32 in training, f64 in the gradient checks) on any device, and keeps the autograd graph.
//!
//! # Frames of a pose (`cam_from_cam`)
//! The pose network predicts, for a source frame `f`, `(axisangle, translation)`;
//! [`transformation_from_parameters`] turns them into the 4×4 matrix `cam_T_cam(0→f)` that **maps
//! frame-0 (target) camera points into frame-f (source) camera coordinates**:
//! `X_f = M · X_0` (homogeneous). View synthesis back-projects the target pixels with the target
//! depth ([`backproject`]), moves them with `M` and projects them with the source intrinsics
//! ([`project`]) to find where to sample the source image. See [`PoseParameters`].

use groco_core::Intrinsics;
use tch::{Device, Kind, Tensor};

/// Epsilon added to `p₂` in the perspective divide and to `θ` in Rodrigues' formula (monodepth2).
pub const GEOMETRY_EPS: f64 = 1e-7;

/// Why a geometry function rejected its input.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    #[error("{name}: expected shape {expected}, got {got:?}")]
    BadShape { name: &'static str, expected: String, got: Vec<i64> },
    #[error("{name}: expected a floating-point tensor, got {kind:?}")]
    BadKind { name: &'static str, kind: Kind },
    #[error("{name}: the batch sizes differ ({a} vs {b})")]
    BatchMismatch { name: &'static str, a: i64, b: i64 },
    #[error("image size must be at least 2x2 (align_corners normalisation divides by W-1, H-1), got {height}x{width}")]
    BadImageSize { height: i64, width: i64 },
    #[error("intrinsics_tensor: no intrinsics given")]
    NoIntrinsics,
    #[error("intrinsics #{index} invalid: {message}")]
    BadIntrinsics { index: usize, message: String },
    #[error("libtorch error: {0}")]
    Torch(#[from] tch::TchError),
}

/// Checks that `t` is a defined floating tensor whose size matches `expected` (`None` = any value).
pub(crate) fn check_shape(
    name: &'static str,
    t: &Tensor,
    expected: &[Option<i64>],
    expected_text: &str,
) -> Result<Vec<i64>, GeometryError> {
    if !t.defined() {
        return Err(GeometryError::BadShape { name, expected: expected_text.to_owned(), got: vec![] });
    }
    let size = t.size();
    let ok = size.len() == expected.len() && size.iter().zip(expected).all(|(s, e)| e.is_none_or(|e| e == *s));
    if !ok {
        return Err(GeometryError::BadShape { name, expected: expected_text.to_owned(), got: size });
    }
    if !t.is_floating_point() {
        return Err(GeometryError::BadKind { name, kind: t.kind() });
    }
    Ok(size)
}

fn check_batch(name: &'static str, a: i64, b: i64) -> Result<(), GeometryError> {
    if a != b {
        return Err(GeometryError::BatchMismatch { name, a, b });
    }
    Ok(())
}

/// Homogeneous pixel coordinates `[u; v; 1]` of an `height×width` image, `3×(H·W)`, row-major
/// (index `v·W + u`), integer pixel centres — the `K⁻¹`-input of [`backproject`].
pub fn pixel_grid(height: i64, width: i64, options: (Kind, Device)) -> Tensor {
    let u = Tensor::arange(width, options).view([1, width]).expand([height, width], false).reshape([1, -1]);
    let v = Tensor::arange(height, options).view([height, 1]).expand([height, width], false).reshape([1, -1]);
    let ones = Tensor::ones([1, height * width], options);
    Tensor::cat(&[u, v, ones], 0)
}

/// Back-projection `X = D(u, v)·K⁻¹·[u, v, 1]ᵀ` (monodepth2's `BackprojectDepth`) of every pixel:
/// `depth_m: B×1×H×W`, `inv_k: B×3×3` → camera points `B×3×(H·W)` (index `v·W + u`).
pub fn backproject(depth_m: &Tensor, inv_k: &Tensor) -> Result<Tensor, GeometryError> {
    let size = check_shape("backproject depth_m", depth_m, &[None, Some(1), None, None], "B×1×H×W")?;
    let (b, h, w) = (size[0], size[2], size[3]);
    let ks = check_shape("backproject inv_k", inv_k, &[None, Some(3), Some(3)], "B×3×3")?;
    check_batch("backproject (depth_m, inv_k)", b, ks[0])?;
    let grid = pixel_grid(h, w, (depth_m.kind(), depth_m.device()));
    let rays = inv_k.to_kind(depth_m.kind()).matmul(&grid); // B×3×N
    Ok(depth_m.reshape([b, 1, h * w]) * rays)
}

/// Projection of camera points after the rigid motion `cam_from_cam`:
/// `p = K·(R·X + t)`, `u' = p₀/(p₂ + 1e-7)`, `v' = p₁/(p₂ + 1e-7)` (monodepth2's `Project3D`,
/// without its normalisation). `points_cam: B×3×(H·W)` (target pixel order), `k: B×3×3`,
/// `cam_from_cam: B×4×4` → pixel coordinates `B×H×W×2`, last axis `(u', v')`.
pub fn project(
    points_cam: &Tensor,
    k: &Tensor,
    cam_from_cam: &Tensor,
    height: i64,
    width: i64,
) -> Result<Tensor, GeometryError> {
    let n = height * width;
    let ps = check_shape("project points_cam", points_cam, &[None, Some(3), Some(n)], &format!("B×3×{n} (H·W)"))?;
    let ks = check_shape("project k", k, &[None, Some(3), Some(3)], "B×3×3")?;
    let ms = check_shape("project cam_from_cam", cam_from_cam, &[None, Some(4), Some(4)], "B×4×4")?;
    check_batch("project (points_cam, k)", ps[0], ks[0])?;
    check_batch("project (points_cam, cam_from_cam)", ps[0], ms[0])?;
    let kind = points_cam.kind();
    let p = k.to_kind(kind).matmul(&cam_from_cam.to_kind(kind).narrow(1, 0, 3)); // B×3×4
    let cam = p.narrow(2, 0, 3).matmul(points_cam) + p.narrow(2, 3, 1); // B×3×N
    let uv = cam.narrow(1, 0, 2) / (cam.narrow(1, 2, 1) + GEOMETRY_EPS); // B×2×N
    Ok(uv.view([ps[0], 2, height, width]).permute([0, 2, 3, 1]))
}

/// Pixel coordinates → `grid_sample` grid with `align_corners=True` (docs/conventions.md):
/// `gx = 2·u/(W−1) − 1`, `gy = 2·v/(H−1) − 1`; `uv: B×H'×W'×2` → `B×H'×W'×2`.
pub fn pixels_to_grid(uv: &Tensor, height: i64, width: i64) -> Result<Tensor, GeometryError> {
    check_shape("pixels_to_grid uv", uv, &[None, None, None, Some(2)], "B×H×W×2")?;
    if height < 2 || width < 2 {
        return Err(GeometryError::BadImageSize { height, width });
    }
    let scale = Tensor::from_slice(&[2.0 / (width - 1) as f64, 2.0 / (height - 1) as f64])
        .to_kind(uv.kind())
        .to_device(uv.device());
    Ok(uv * scale - 1.0)
}

/// Rodrigues' formula (monodepth2's `rot_from_axisangle`): `θ = ‖v‖`, `a = v/(θ + 1e-7)`,
/// `R = cos θ·I + (1 − cos θ)·a aᵀ + sin θ·[a]ₓ`; `v: B×3` → `B×3×3`.
pub fn axis_angle_to_matrix(axisangle: &Tensor) -> Result<Tensor, GeometryError> {
    let size = check_shape("axis_angle_to_matrix axisangle", axisangle, &[None, Some(3)], "B×3")?;
    let b = size[0];
    let angle = axisangle.norm_scalaropt_dim(2, [1], true); // B×1
    let axis = axisangle / (&angle + GEOMETRY_EPS);
    let (ca, sa) = (angle.cos(), angle.sin());
    let c = 1.0 - &ca;
    let x = axis.narrow(1, 0, 1);
    let y = axis.narrow(1, 1, 1);
    let z = axis.narrow(1, 2, 1);
    let (xs, ys, zs) = (&x * &sa, &y * &sa, &z * &sa);
    let (xc, yc, zc) = (&x * &c, &y * &c, &z * &c);
    let (xyc, yzc, zxc) = (&x * &yc, &y * &zc, &z * &xc);
    let entries = [
        &x * &xc + &ca,
        &xyc - &zs,
        &zxc + &ys,
        &xyc + &zs,
        &y * &yc + &ca,
        &yzc - &xs,
        &zxc - &ys,
        &yzc + &xs,
        &z * &zc + &ca,
    ];
    Ok(Tensor::cat(&entries, 1).view([b, 3, 3]))
}

/// Rotation matrix → axis-angle vector (inverse of [`axis_angle_to_matrix`], for logs and
/// diagnostics): `θ = atan2(‖w‖, tr R − 1)` with `w = (R₂₁−R₁₂, R₀₂−R₂₀, R₁₀−R₀₁)` = `2 sin θ·a`,
/// result `θ·w/‖w‖` (`w/2` when `‖w‖ < 1e-12`). `r: B×3×3` → `B×3`. Accurate for `θ < π − 1e-3`;
/// at `θ = π` the axis is not recoverable from `w` (not a case for frame-to-frame motion).
pub fn matrix_to_axis_angle(r: &Tensor) -> Result<Tensor, GeometryError> {
    check_shape("matrix_to_axis_angle r", r, &[None, Some(3), Some(3)], "B×3×3")?;
    let at = |i: i64, j: i64| r.select(1, i).select(1, j).unsqueeze(1); // B×1
    let w = Tensor::cat(&[at(2, 1) - at(1, 2), at(0, 2) - at(2, 0), at(1, 0) - at(0, 1)], 1);
    let trace = at(0, 0) + at(1, 1) + at(2, 2);
    let wn = w.norm_scalaropt_dim(2, [1], true);
    let theta = wn.atan2(&(trace - 1.0));
    let small = wn.lt(1e-12);
    let factor = Tensor::full_like(&wn, 0.5).where_self(&small, &(theta / wn.clamp_min(1e-12)));
    Ok(w * factor)
}

/// `B×4×4` translation matrices `[[I, t], [0, 1]]` of `t: B×3`.
pub fn translation_matrix(translation: &Tensor) -> Result<Tensor, GeometryError> {
    let size = check_shape("translation_matrix translation", translation, &[None, Some(3)], "B×3")?;
    let b = size[0];
    let opts = (translation.kind(), translation.device());
    let top = Tensor::cat(&[Tensor::eye(3, opts).expand([b, 3, 3], false), translation.view([b, 3, 1])], 2);
    let bottom = Tensor::from_slice(&[0.0f64, 0.0, 0.0, 1.0]).to_kind(opts.0).to_device(opts.1).view([1, 1, 4]);
    Ok(Tensor::cat(&[top, bottom.expand([b, 1, 4], false)], 1))
}

/// `B×4×4` homogeneous rotation matrices `[[R, 0], [0, 1]]` of `r: B×3×3`.
fn rotation_matrix_4x4(r: &Tensor) -> Tensor {
    let b = r.size()[0];
    let opts = (r.kind(), r.device());
    let right = Tensor::zeros([b, 3, 1], opts);
    let bottom = Tensor::from_slice(&[0.0f64, 0.0, 0.0, 1.0]).to_kind(opts.0).to_device(opts.1).view([1, 1, 4]);
    Tensor::cat(&[Tensor::cat(&[r.shallow_clone(), right], 2), bottom.expand([b, 1, 4], false)], 1)
}

/// Pose-network output → `cam_T_cam(0→f)` (monodepth2's
/// `transformation_from_parameters`): `M = Trans(t)·Rot(R)` (`invert = false`, sources `f > 0`)
/// or `M = Rot(Rᵀ)·Trans(−t)` (`invert = true`, sources `f < 0`, whose pose is predicted for the
/// pair in temporal order and so must be inverted). `axisangle, translation: B×3` → `B×4×4`;
/// `M` maps frame-0 camera points into frame-f camera coordinates.
pub fn transformation_from_parameters(
    axisangle: &Tensor,
    translation: &Tensor,
    invert: bool,
) -> Result<Tensor, GeometryError> {
    let r = axis_angle_to_matrix(axisangle)?;
    let ts = check_shape("transformation_from_parameters translation", translation, &[None, Some(3)], "B×3")?;
    check_batch("transformation_from_parameters (axisangle, translation)", axisangle.size()[0], ts[0])?;
    let translation = translation.to_kind(axisangle.kind());
    if invert {
        let rot = rotation_matrix_4x4(&r.transpose(1, 2));
        Ok(rot.matmul(&translation_matrix(&(-translation))?))
    } else {
        Ok(translation_matrix(&translation)?.matmul(&rotation_matrix_4x4(&r)))
    }
}

/// A source frame's pose as the pose network predicts it: `axisangle, translation: B×3`, already
/// multiplied by its output scales (monodepth2's `PoseDecoder`: 0.01), for the frame pair in
/// temporal order. [`Self::cam_from_cam`] gives the matrix mapping **frame-0 (target) camera points
/// into the source frame-f camera**.
#[derive(Debug)]
pub struct PoseParameters {
    /// Axis-angle rotation `B×3` (radians, direction = axis).
    pub axisangle: Tensor,
    /// Translation `B×3` in metres (once the depth is metric).
    pub translation: Tensor,
}

impl PoseParameters {
    /// `cam_T_cam(0→f)`, `B×4×4`: [`transformation_from_parameters`] with `invert = frame_offset < 0`
    /// (the pair `[I₋₁, I₀]` predicts the motion −1→0, which is inverted).
    pub fn cam_from_cam(&self, frame_offset: i32) -> Result<Tensor, GeometryError> {
        transformation_from_parameters(&self.axisangle, &self.translation, frame_offset < 0)
    }
}

/// Batched intrinsic matrices `K`, `B×3×3`, one per [`Intrinsics`] (as given, i.e. at the
/// resolution the intrinsics describe).
pub fn intrinsics_tensor(intrinsics: &[Intrinsics], options: (Kind, Device)) -> Result<Tensor, GeometryError> {
    intrinsics_stack(intrinsics, options, false)
}

/// Batched inverse intrinsic matrices `K⁻¹`, `B×3×3` (closed form, exact for a zero-skew K).
pub fn inv_intrinsics_tensor(intrinsics: &[Intrinsics], options: (Kind, Device)) -> Result<Tensor, GeometryError> {
    intrinsics_stack(intrinsics, options, true)
}

/// The intrinsics of pyramid level `scale` (image size `W/2^s × H/2^s`, row 0 of K scaled by
/// `W_s/W`, row 1 by `H_s/H`, docs/conventions.md), one per input.
pub fn intrinsics_at_scale(intrinsics: &[Intrinsics], scale: u32) -> Vec<Intrinsics> {
    intrinsics.iter().map(|k| k.scaled_to((k.width >> scale).max(1), (k.height >> scale).max(1))).collect()
}

fn intrinsics_stack(
    intrinsics: &[Intrinsics],
    options: (Kind, Device),
    inverse: bool,
) -> Result<Tensor, GeometryError> {
    if intrinsics.is_empty() {
        return Err(GeometryError::NoIntrinsics);
    }
    let mut data = Vec::with_capacity(9 * intrinsics.len());
    for (index, k) in intrinsics.iter().enumerate() {
        k.validate().map_err(|e| GeometryError::BadIntrinsics { index, message: e.to_string() })?;
        let m = if inverse { k.inverse_matrix() } else { k.matrix() };
        for i in 0..3 {
            for j in 0..3 {
                data.push(m[(i, j)]);
            }
        }
    }
    Ok(Tensor::from_slice(&data).view([intrinsics.len() as i64, 3, 3]).to_kind(options.0).to_device(options.1))
}
