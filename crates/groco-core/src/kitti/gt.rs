//! Velodyne → sparse depth map: a bit-exact Monodepth2 `generate_depth_map` (with its
//! MATLAB −1 offset and buggy duplicate index, for comparable Eigen numbers) and a corrected mode.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use crate::geometry::depth_map::DepthMap;
use crate::kitti::calib::{CalibError, KittiCalib};
use crate::kitti::{read_velodyne, KittiError};

/// Largest map we agree to allocate (w·h), so absurd sizes give an error instead of an abort:
/// [`crate::limits::MAX_IMAGE_PIXELS`] (and at most [`crate::limits::MAX_IMAGE_SIDE_PX`] a side).
pub const MAX_PIXELS: usize = crate::limits::MAX_IMAGE_PIXELS;

#[derive(Debug, thiserror::Error)]
pub enum GtError {
    #[error(transparent)]
    Calib(#[from] CalibError),
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error(
        "{source_path}: image size {width}x{height} is too large for a depth map (max {} pixels a side, \
         {MAX_PIXELS} in all)",
        crate::limits::MAX_IMAGE_SIDE_PX
    )]
    ImageSize { source_path: PathBuf, width: usize, height: usize },
}

/// How points become pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GtMode {
    /// Monodepth2's `generate_depth_map` bit for bit: keep LiDAR `x ≥ 0`, pixel `round(u) − 1`
    /// (round half to even), duplicates resolved through its buggy `v·(w−1)+u−1` index
    /// (monodepth2 #506), negative depths → 0. Use for published `eigen` numbers.
    Monodepth2,
    /// Corrected: keep camera `z > 0`, pixel `round(u)` (0-based pixel centres, round half to
    /// even), per-pixel z-buffer keeping the nearest point.
    Exact,
}

/// Which value is stored as the depth of a point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DepthSource {
    /// Rectified camera z (the third projected coordinate).
    CameraZ,
    /// LiDAR forward distance x: Monodepth2's `vel_depth=True`, used for the Eigen GT export.
    VelodyneX,
}

/// Projects velodyne points of camera `cam` (via `calib.image_from_velo(cam)`) into a
/// `image_size = (width, height)` depth map (metres, 0 = no point).
pub fn velodyne_depth_map(
    calib: &KittiCalib,
    points: &[[f32; 4]],
    cam: usize,
    image_size: (usize, usize),
    mode: GtMode,
    source: DepthSource,
) -> Result<DepthMap, GtError> {
    let m = calib.image_from_velo(cam)?;
    project_velodyne(&m, points, image_size, mode, source).map_err(|e| match e {
        GtError::ImageSize { width, height, .. } => {
            GtError::ImageSize { source_path: calib.source.clone(), width, height }
        }
        e => e,
    })
}

/// Monodepth2's `generate_depth_map(calib_dir, velo_filename, cam, vel_depth)` from files: the
/// image size is `S_rect_02` whatever `cam` is, as in Monodepth2.
pub fn generate_depth_map(
    calib_dir: &Path,
    velo_file: &Path,
    cam: usize,
    vel_depth: bool,
) -> Result<DepthMap, GtError> {
    let calib = KittiCalib::load(calib_dir)?;
    let size = calib.image_size(2, None)?;
    let points = read_velodyne(velo_file)?;
    let source = if vel_depth { DepthSource::VelodyneX } else { DepthSource::CameraZ };
    velodyne_depth_map(&calib, &points, cam, size, GtMode::Monodepth2, source)
}

/// [`velodyne_depth_map`] with an explicit velodyne→image matrix `M` (`[u·z, v·z, z, 1]`, only
/// its top three rows are used).
pub fn project_velodyne(
    image_from_velo: &Matrix4<f64>,
    points: &[[f32; 4]],
    image_size: (usize, usize),
    mode: GtMode,
    source: DepthSource,
) -> Result<DepthMap, GtError> {
    let (w, h) = image_size;
    if w > 0 && h > 0 && crate::limits::check_image_size(w, h, "depth map").is_err() {
        return Err(GtError::ImageSize { source_path: PathBuf::from("<matrix>"), width: w, height: h });
    }
    let mut m = [0.0; 12];
    for r in 0..3 {
        for c in 0..4 {
            m[r * 4 + c] = image_from_velo[(r, c)];
        }
    }
    if w == 0 || h == 0 {
        return Ok(DepthMap::zeros(w, h));
    }
    Ok(match mode {
        GtMode::Exact => exact(&m, points, w, h, source),
        GtMode::Monodepth2 if w >= 2 => monodepth2_dense(&m, points, w, h, source),
        GtMode::Monodepth2 => monodepth2_reference(&m, points, w, h, source),
    })
}

/// Round half to even (NumPy's `np.round`, `f64::round_ties_even`) without a libm call: adding and
/// removing 2^52 rounds in the default to-nearest-even mode. (Fallback of [`round_to_i64`].)
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
#[inline(always)]
fn round_half_even(x: f64) -> f64 {
    const TWO52: f64 = 4_503_599_627_370_496.0;
    let a = x.abs();
    if a < TWO52 {
        ((a + TWO52) - TWO52).copysign(x)
    } else {
        x // already an integer (or NaN / infinite)
    }
}

/// `round_half_even(x)` as an integer, `i64::MIN` when NaN or out of the i64 range. On x86-64 a
/// single `cvtsd2si` (current rounding mode, which Rust guarantees is to-nearest-even): it keeps
/// the float pipeline short, the loop's bottleneck.
#[inline(always)]
fn round_to_i64(x: f64) -> i64 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_cvtsd_si64, _mm_set_sd};
        // SAFETY: SSE2 is part of the x86-64 baseline (the intrinsics are safe fns on newer Rust).
        #[allow(unused_unsafe)]
        unsafe {
            _mm_cvtsd_si64(_mm_set_sd(x))
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        round_to_i64_portable(x)
    }
}

/// Portable [`round_to_i64`] (values beyond ±9e18, far outside any image, also give `i64::MIN`).
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
#[inline(always)]
fn round_to_i64_portable(x: f64) -> i64 {
    let r = round_half_even(x);
    if r.abs() < 9.0e18 {
        r as i64
    } else {
        i64::MIN
    }
}

/// Pixel index `round(t) − offset` when it lies in `0..n`.
#[inline(always)]
fn pixel_index(t: f64, offset: i64, n: usize) -> Option<usize> {
    let i = round_to_i64(t).wrapping_sub(offset) as u64;
    (i < n as u64).then_some(i as usize)
}

/// A point's Monodepth2 pixel `(round(u) − 1, round(v) − 1)` and depth, or `None` when dropped.
/// Points in front of the camera at least a quarter pixel outside the kept range
/// `0.5 ≤ q0/q2 ≤ w + 0.5` are rejected before dividing (the division's error is ~1e-16 relative,
/// so exactly the dropped points are culled).
#[inline(always)]
fn md2_pixel<const VEL_X: bool>(m: &[f64; 12], p: &[f32; 4], w: usize, h: usize) -> Option<(usize, usize, f64)> {
    // `velo[velo[:, 0] >= 0]` (NaN is dropped too).
    if p[0].is_nan() || p[0] < 0.0 {
        return None;
    }
    let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
    let q2 = m[8] * x + m[9] * y + m[10] * z + m[11];
    let q0 = m[0] * x + m[1] * y + m[2] * z + m[3];
    if q2 > 0.0 && (q0 < 0.25 * q2 || q0 > (w as f64 + 0.75) * q2) {
        return None;
    }
    let u = pixel_index(q0 / q2, 1, w)?;
    let q1 = m[4] * x + m[5] * y + m[6] * z + m[7];
    let v = pixel_index(q1 / q2, 1, h)?;
    Some((u, v, if VEL_X { x } else { q2 }))
}

/// Calls `f(point index, u, v, depth)` for each point Monodepth2 keeps, in point order.
#[inline(always)]
fn scan_md2<const VEL_X: bool>(
    m: &[f64; 12],
    points: &[[f32; 4]],
    w: usize,
    h: usize,
    mut f: impl FnMut(usize, usize, usize, f64),
) {
    #[cfg(target_arch = "x86_64")]
    let start = sse2::scan_md2_pairs::<VEL_X>(m, points, w, h, &mut f);
    #[cfg(not(target_arch = "x86_64"))]
    let start = 0;
    scan_md2_scalar::<VEL_X>(m, points, start, w, h, f);
}

/// The scalar scan of `points[start..]` (the whole scan off x86-64).
#[inline(always)]
fn scan_md2_scalar<const VEL_X: bool>(
    m: &[f64; 12],
    points: &[[f32; 4]],
    start: usize,
    w: usize,
    h: usize,
    mut f: impl FnMut(usize, usize, usize, f64),
) {
    for (i, p) in points.iter().enumerate().skip(start) {
        if let Some((u, v, d)) = md2_pixel::<VEL_X>(m, p, w, h) {
            f(i, u, v, d);
        }
    }
}

/// Two points at a time in SSE2 (part of the x86-64 baseline); the same operations in the same
/// order as [`md2_pixel`], so the results are bit-identical.
#[cfg(target_arch = "x86_64")]
mod sse2 {
    use std::arch::x86_64::*;

    /// `((m0·x + m1·y) + m2·z) + m3` for row `r` of `m`, as [`super::md2_pixel`] evaluates it.
    #[inline(always)]
    #[allow(unused_unsafe)]
    fn row(m: &[f64; 12], r: usize, x: __m128d, y: __m128d, z: __m128d) -> __m128d {
        // SAFETY: register-only SSE2 arithmetic, always available on x86-64.
        unsafe {
            let a = _mm_mul_pd(_mm_set1_pd(m[4 * r]), x);
            let b = _mm_add_pd(a, _mm_mul_pd(_mm_set1_pd(m[4 * r + 1]), y));
            let c = _mm_add_pd(b, _mm_mul_pd(_mm_set1_pd(m[4 * r + 2]), z));
            _mm_add_pd(c, _mm_set1_pd(m[4 * r + 3]))
        }
    }

    /// Scans the points in pairs; returns how many it covered (the caller does the odd one).
    #[inline(always)]
    #[allow(unused_unsafe)]
    pub(super) fn scan_md2_pairs<const VEL_X: bool>(
        m: &[f64; 12],
        points: &[[f32; 4]],
        w: usize,
        h: usize,
        f: &mut impl FnMut(usize, usize, usize, f64),
    ) -> usize {
        // Image sizes are capped far below 2^31 (MAX_PIXELS), so i32 pixel arithmetic is exact;
        // `cvtpd2dq` gives i32::MIN for NaN and out-of-range values, which the range test drops.
        let (wu, hu) = (w as u32, h as u32);
        let pairs = points.chunks_exact(2);
        // SAFETY: SSE2 is baseline on x86-64; the only memory accesses are unaligned 16-byte
        // loads of `[f32; 4]` points from a slice, and stores into local arrays.
        unsafe {
            let zero = _mm_setzero_pd();
            let quarter = _mm_set1_pd(0.25);
            let right = _mm_set1_pd(w as f64 + 0.75);
            for (k, pair) in pairs.enumerate() {
                let pa = _mm_loadu_ps(pair[0].as_ptr());
                let pb = _mm_loadu_ps(pair[1].as_ptr());
                let xy = _mm_unpacklo_ps(pa, pb); // xa xb ya yb
                let x = _mm_cvtps_pd(xy);
                let forward = _mm_cmpge_pd(x, zero); // false for NaN, like `x >= 0`
                if _mm_movemask_pd(forward) == 0 {
                    continue;
                }
                let y = _mm_cvtps_pd(_mm_movehl_ps(xy, xy));
                let z = _mm_cvtps_pd(_mm_unpackhi_ps(pa, pb));
                let q2 = row(m, 2, x, y, z);
                let q0 = row(m, 0, x, y, z);
                let outside =
                    _mm_or_pd(_mm_cmplt_pd(q0, _mm_mul_pd(quarter, q2)), _mm_cmpgt_pd(q0, _mm_mul_pd(right, q2)));
                let culled = _mm_and_pd(_mm_cmpgt_pd(q2, zero), outside);
                let keep = _mm_movemask_pd(_mm_andnot_pd(culled, forward));
                if keep == 0 {
                    continue;
                }
                let q1 = row(m, 1, x, y, z);
                let mut u = [0i32; 4];
                let mut v = [0i32; 4];
                let mut d = [0.0f64; 2];
                _mm_storeu_si128(u.as_mut_ptr().cast(), _mm_cvtpd_epi32(_mm_div_pd(q0, q2)));
                _mm_storeu_si128(v.as_mut_ptr().cast(), _mm_cvtpd_epi32(_mm_div_pd(q1, q2)));
                _mm_storeu_pd(d.as_mut_ptr(), if VEL_X { x } else { q2 });
                for lane in 0..2 {
                    if keep & (1 << lane) == 0 {
                        continue;
                    }
                    let (ul, vl) = (u[lane].wrapping_sub(1) as u32, v[lane].wrapping_sub(1) as u32);
                    if ul < wu && vl < hu {
                        f(2 * k + lane, ul as usize, vl as usize, d[lane]);
                    }
                }
            }
        }
        points.len() / 2 * 2
    }
}

/// Monodepth2 semantics without a hash map (w ≥ 2). With the index `v·(w−1)+u−1`, pixels share an
/// index only in pairs A=(v, w−1), B=(v+1, 0); every other pixel has its own index, so its result
/// is the minimum over its points (scatter, then min when duplicated), or 0 once any of them is
/// ≤ 0. For a pair with two or more points in total, the pixel holding the pair's first point gets
/// the minimum over both, the other keeps its last-written value. Since f64→f32 rounding is
/// monotone, min and the final cast commute, so everything is kept in f32.
fn monodepth2_dense(m: &[f64; 12], points: &[[f32; 4]], w: usize, h: usize, source: DepthSource) -> DepthMap {
    match source {
        DepthSource::CameraZ => monodepth2_dense_src::<false>(m, points, w, h),
        DepthSource::VelodyneX => monodepth2_dense_src::<true>(m, points, w, h),
    }
}

/// [`monodepth2_dense`] for one depth source (`VEL_X`: LiDAR x), so the source test leaves the loop.
fn monodepth2_dense_src<const VEL_X: bool>(m: &[f64; 12], points: &[[f32; 4]], w: usize, h: usize) -> DepthMap {
    // Interior pixels: 0 = no point yet, else the running minimum of positive depths; a pixel that
    // received a depth ≤ 0 ends as 0 whatever else lands there, so it is only listed (rare: points
    // with x ≥ 0 behind the camera plane).
    let mut data = vec![0.0f32; w * h];
    let mut nonpositive: Vec<usize> = Vec::new();
    // Edge pixels (column 0: slot 0, column w−1: slot 1) per row.
    let mut edge = vec![Edge::EMPTY; 2 * h];
    scan_md2::<VEL_X>(m, points, w, h, |i, u, v, d| {
        let d = d as f32;
        if u.wrapping_sub(1) >= w - 2 {
            // u == 0 or u == w − 1
            let e = &mut edge[2 * v + usize::from(u != 0)];
            if e.count == 0 {
                e.first = i;
                e.min = d;
            } else if d < e.min {
                e.min = d;
            }
            e.count += 1;
            e.last = d;
        } else if d > 0.0 {
            let c = &mut data[v * w + u];
            if *c == 0.0 || d < *c {
                *c = d;
            }
        } else {
            nonpositive.push(v * w + u);
        }
    });
    for i in nonpositive {
        data[i] = 0.0;
    }
    // Edge pixels: (0, 0) and (h−1, w−1) are alone; (v, w−1) pairs with (v+1, 0).
    let alone = |e: &Edge| if e.count == 0 { 0.0 } else { clamp_negative(e.min) };
    data[0] = alone(&edge[0]);
    data[(h - 1) * w + w - 1] = alone(&edge[2 * (h - 1) + 1]);
    for v in 0..h - 1 {
        let a = edge[2 * v + 1]; // (v, w−1)
        let b = edge[2 * (v + 1)]; // (v+1, 0)
        let last = |e: &Edge| if e.count == 0 { 0.0 } else { clamp_negative(e.last) };
        let (mut da, mut db) = (last(&a), last(&b));
        if a.count + b.count >= 2 {
            let min = match (a.count, b.count) {
                (0, _) => b.min,
                (_, 0) => a.min,
                _ => a.min.min(b.min),
            };
            let first_is_a = b.count == 0 || (a.count > 0 && a.first < b.first);
            if first_is_a {
                da = clamp_negative(min);
            } else {
                db = clamp_negative(min);
            }
        }
        data[v * w + w - 1] = da;
        data[(v + 1) * w] = db;
    }
    DepthMap::from_vec(w, h, data)
}

/// Negative (and −0) depths → +0, as Monodepth2's final `depth[depth < 0] = 0`.
#[inline(always)]
fn clamp_negative(d: f32) -> f32 {
    if d > 0.0 {
        d
    } else {
        0.0
    }
}

#[derive(Clone, Copy)]
struct Edge {
    count: u32,
    first: usize,
    min: f32,
    last: f32,
}

impl Edge {
    const EMPTY: Edge = Edge { count: 0, first: 0, min: 0.0, last: 0.0 };
}

/// A literal transcription of Monodepth2's steps with `f64::round_ties_even`, scatter and a
/// `Counter`-like duplicate pass (any w ≥ 1): used for w = 1 (where every pixel shares one index)
/// and as the independent oracle of the fast path's tests.
#[allow(clippy::neg_cmp_op_on_partial_ord)] // `x >= 0` exactly as NumPy's mask (NaN dropped)
fn monodepth2_reference(m: &[f64; 12], points: &[[f32; 4]], w: usize, h: usize, source: DepthSource) -> DepthMap {
    let mut kept: Vec<(usize, usize, f64)> = Vec::new();
    for p in points {
        if !(p[0] >= 0.0) {
            continue;
        }
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        let q0 = m[0] * x + m[1] * y + m[2] * z + m[3];
        let q1 = m[4] * x + m[5] * y + m[6] * z + m[7];
        let q2 = m[8] * x + m[9] * y + m[10] * z + m[11];
        let u = (q0 / q2).round_ties_even() - 1.0;
        let v = (q1 / q2).round_ties_even() - 1.0;
        if u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64 {
            let d = match source {
                DepthSource::CameraZ => q2,
                DepthSource::VelodyneX => x,
            };
            kept.push((u as usize, v as usize, d));
        }
    }
    let mut depth = vec![0.0f64; w * h];
    for &(u, v, d) in &kept {
        depth[v * w + u] = d;
    }
    // index → (count, first kept point, min depth)
    let mut groups: HashMap<i64, (usize, usize, f64)> = HashMap::new();
    for (k, &(u, v, d)) in kept.iter().enumerate() {
        let idx = v as i64 * (w as i64 - 1) + u as i64 - 1;
        let g = groups.entry(idx).or_insert((0, k, d));
        g.0 += 1;
        if d < g.2 {
            g.2 = d;
        }
    }
    for &(count, first, min) in groups.values() {
        if count > 1 {
            let (u, v, _) = kept[first];
            depth[v * w + u] = min;
        }
    }
    DepthMap::from_vec(w, h, depth.into_iter().map(|d| if d < 0.0 { 0.0 } else { d as f32 }).collect())
}

/// Corrected projection: camera z > 0, pixel `round(u), round(v)`, nearest point per pixel.
fn exact(m: &[f64; 12], points: &[[f32; 4]], w: usize, h: usize, source: DepthSource) -> DepthMap {
    match source {
        DepthSource::CameraZ => exact_src::<false>(m, points, w, h),
        DepthSource::VelodyneX => exact_src::<true>(m, points, w, h),
    }
}

fn exact_src<const VEL_X: bool>(m: &[f64; 12], points: &[[f32; 4]], w: usize, h: usize) -> DepthMap {
    // 0 = no point yet (stored depths are > 0).
    let mut data = vec![0.0f32; w * h];
    for p in points {
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        let q2 = m[8] * x + m[9] * y + m[10] * z + m[11];
        // In front of the camera (two float compares: `is_finite` goes through integer registers).
        if !(q2 > 0.0 && q2 < f64::INFINITY) {
            continue;
        }
        let q0 = m[0] * x + m[1] * y + m[2] * z + m[3];
        // Cull without dividing (kept range −0.5 ≤ q0/q2 ≤ w − 0.5, quarter-pixel margin).
        if q0 < -0.25 * q2 || q0 > (w as f64 - 0.25) * q2 {
            continue;
        }
        let Some(u) = pixel_index(q0 / q2, 0, w) else { continue };
        let q1 = m[4] * x + m[5] * y + m[6] * z + m[7];
        let Some(v) = pixel_index(q1 / q2, 0, h) else { continue };
        let d = (if VEL_X { x } else { q2 }) as f32;
        if !(d > 0.0 && d < f32::INFINITY) {
            continue;
        }
        let c = &mut data[v * w + u];
        if *c == 0.0 || d < *c {
            *c = d;
        }
    }
    DepthMap::from_vec(w, h, data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A pinhole M with fx = fy = 1 (so u = X/Z + cx), identity extrinsics from camera coordinates.
    fn pinhole(cx: f64, cy: f64) -> Matrix4<f64> {
        Matrix4::new(1.0, 0.0, cx, 0.0, 0.0, 1.0, cy, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    }

    fn rows(m: &Matrix4<f64>) -> [f64; 12] {
        let mut a = [0.0; 12];
        for r in 0..3 {
            for c in 0..4 {
                a[r * 4 + c] = m[(r, c)];
            }
        }
        a
    }

    fn md2(m: &Matrix4<f64>, pts: &[[f32; 4]], w: usize, h: usize) -> (DepthMap, DepthMap) {
        let a = rows(m);
        (
            monodepth2_dense(&a, pts, w, h, DepthSource::CameraZ),
            monodepth2_reference(&a, pts, w, h, DepthSource::CameraZ),
        )
    }

    #[test]
    fn buggy_index_couples_last_column_with_next_row_first_column() {
        // w = 4, h = 3, pixel = (u_img − 1, v_img − 1) so point at (X/Z + cx) = u + 1.
        let m = pinhole(0.0, 0.0);
        let at = |u: f32, v: f32, z: f32| [(u + 1.0) * z, (v + 1.0) * z, z, 0.0];
        // A = (v0, u3) first with 5 m, then B = (v1, u0) with 3 m, then A again with 9 m.
        let pts = [at(3.0, 0.0, 5.0), at(0.0, 1.0, 3.0), at(3.0, 0.0, 9.0)];
        let (d, r) = md2(&m, &pts, 4, 3);
        assert_eq!(d, r);
        assert_eq!(d.get(3, 0), 3.0); // the first point's pixel gets the group minimum
        assert_eq!(d.get(0, 1), 3.0); // B keeps its own (last) value
                                      // B first: A keeps its last write (9), B gets min(3, 5, 9).
        let pts = [at(0.0, 1.0, 4.0), at(3.0, 0.0, 5.0), at(3.0, 0.0, 9.0)];
        let (d, r) = md2(&m, &pts, 4, 3);
        assert_eq!(d, r);
        assert_eq!((d.get(3, 0), d.get(0, 1)), (9.0, 4.0));
        // Interior duplicates: nearest wins; a lone negative depth becomes 0.
        let pts = [at(1.0, 1.0, 7.0), at(1.0, 1.0, 2.0), at(1.0, 1.0, 6.0)];
        let (d, r) = md2(&m, &pts, 4, 3);
        assert_eq!(d, r);
        assert_eq!(d.get(1, 1), 2.0);
        assert_eq!(d.count_valid(), 1);
    }

    #[test]
    fn width_one_uses_the_reference_path() {
        let m = pinhole(0.0, 0.0);
        let pts = [[1.0, 2.0, 1.0, 0.0], [1.0, 3.0, 1.0, 0.0], [2.0, 2.0, 2.0, 0.0]];
        let d = project_velodyne(&m, &pts, (1, 4), GtMode::Monodepth2, DepthSource::CameraZ).unwrap();
        // All three share index −1: the first point's pixel (v=1) gets the minimum 1; v=2 and
        // v=0 keep their own writes.
        assert_eq!(d.data_m, vec![2.0, 1.0, 1.0, 0.0]);
        assert!(project_velodyne(&m, &pts, (usize::MAX, 2), GtMode::Exact, DepthSource::CameraZ).is_err());
        assert_eq!(project_velodyne(&m, &pts, (0, 5), GtMode::Exact, DepthSource::CameraZ).unwrap().data_m.len(), 0);
    }

    #[test]
    fn round_half_even_matches_std() {
        let special = [
            0.5,
            1.5,
            2.5,
            -0.5,
            -1.5,
            -2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4503599627370495.5,
            4503599627370497.0,
            9007199254740993.0,
            1e300,
            -1e300,
            0.0,
            -0.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1241.5,
            374.5,
        ];
        for x in special {
            assert_eq!(round_half_even(x).to_bits(), x.round_ties_even().to_bits(), "{x}");
        }
        assert!(round_half_even(f64::NAN).is_nan());
        for x in special.into_iter().chain([f64::NAN, 9.5e18, -9.5e18, 2.5e-300]) {
            if let Some(e) = expected_i64(x) {
                assert_eq!(round_to_i64(x), e, "{x}");
            }
        }
        assert_eq!(pixel_index(0.5, 1, 10), None); // round(0.5) = 0 → −1
        assert_eq!(pixel_index(1.5, 1, 10), Some(1));
        assert_eq!(pixel_index(10.5, 1, 10), Some(9)); // round(10.5) = 10 (even) → 9: kept
        assert_eq!(pixel_index(10.6, 1, 10), None);
        assert_eq!(pixel_index(11.5, 1, 10), None);
        assert_eq!(pixel_index(f64::NAN, 0, 10), None);
        assert_eq!(pixel_index(-0.4, 0, 10), Some(0));
        assert_eq!(pixel_index(9.5, 0, 10), None);
    }

    /// What `round_to_i64` must equal: `round_ties_even`, or `i64::MIN` outside ±9e18 and for NaN
    /// (between 9e18 and 2^63 both are far outside any image).
    fn expected_i64(x: f64) -> Option<i64> {
        let r = x.round_ties_even();
        if r.abs() < 9.0e18 {
            Some(r as i64)
        } else if r.is_nan() || r.abs() >= 9.3e18 {
            Some(i64::MIN)
        } else {
            None
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, .. ProptestConfig::default() })]
        #[test]
        fn rounding_matches_std_everywhere(x in proptest::num::f64::ANY, k in -3000i64..3000, f in -1.0f64..1.0) {
            let half = k as f64 + 0.5;
            prop_assert!(round_half_even(half) == half.round_ties_even());
            prop_assert_eq!(round_to_i64(half), half.round_ties_even() as i64);
            let y = k as f64 + f;
            prop_assert_eq!(round_to_i64(y), y.round_ties_even() as i64);
            if !x.is_nan() {
                prop_assert_eq!(round_half_even(x).to_bits(), x.round_ties_even().to_bits());
            }
            if let Some(e) = expected_i64(x) {
                prop_assert_eq!(round_to_i64(x), e);
                prop_assert_eq!(round_to_i64_portable(x), e);
            }
            prop_assert_eq!(round_to_i64_portable(y), y.round_ties_even() as i64);
        }
    }

    /// Pixel coordinates, often exactly on a rounding tie (k + 0.5) or an integer.
    fn coord(max: u32) -> impl Strategy<Value = f32> {
        prop_oneof![0.0f32..max as f32, (0..2 * max).prop_map(|k| k as f32 * 0.5)]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 400, .. ProptestConfig::default() })]
        /// The dense Monodepth2 pass equals the literal `Counter` transcription for both depth
        /// sources, including negative depths (a z shift puts points with x ≥ 0 behind the camera)
        /// and many edge-column collisions on tiny images.
        #[test]
        fn dense_equals_reference(
            w in 2usize..7, h in 1usize..6, shift in prop_oneof![Just(0.0f64), Just(-3.0)],
            pts in proptest::collection::vec((coord(8), coord(7), prop_oneof![Just(1.0f32), Just(2.0), 0.3f32..9.0]), 0..60)
        ) {
            let mut m = pinhole(0.0, 0.0);
            m[(2, 3)] = shift;
            let pts: Vec<[f32; 4]> = pts.into_iter().map(|(u, v, z)| [u * z, v * z, z, 0.0]).collect();
            let a = rows(&m);
            for src in [DepthSource::CameraZ, DepthSource::VelodyneX] {
                prop_assert_eq!(monodepth2_dense(&a, &pts, w, h, src), monodepth2_reference(&a, &pts, w, h, src));
            }
        }

        /// Same on arbitrary floats (NaN, ±inf, huge, subnormal, −0) through a rotated, shifted
        /// camera: the SSE2 pair path, the scalar tail and the oracle agree on what is dropped.
        #[test]
        fn dense_equals_reference_on_arbitrary_floats(
            pts in proptest::collection::vec(prop_oneof![
                proptest::array::uniform3(any::<f32>()),
                proptest::array::uniform3(-20.0f32..20.0),
            ], 0..41)
        ) {
            // Velodyne (x fwd, y left, z up) → camera, fx = fy = 10, cx = 12, cy = 5, 25×11 image,
            // camera 0.5 m ahead of the LiDAR.
            let m = Matrix4::new(12.0, -10.0, 0.0, 0.0, 5.0, 0.0, -10.0, 0.0, 1.0, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0, 1.0);
            let a = rows(&m);
            let pts: Vec<[f32; 4]> = pts.into_iter().map(|[x, y, z]| [x, y, z, 0.0]).collect();
            // The (SSE2 pairs + scalar tail) scan keeps the same points as the all-scalar one.
            let (mut fast, mut scalar) = (Vec::new(), Vec::new());
            scan_md2::<false>(&a, &pts, 25, 11, |i, u, v, d| fast.push((i, u, v, d.to_bits())));
            scan_md2_scalar::<false>(&a, &pts, 0, 25, 11, |i, u, v, d| scalar.push((i, u, v, d.to_bits())));
            prop_assert_eq!(fast, scalar);
            for src in [DepthSource::CameraZ, DepthSource::VelodyneX] {
                let d = monodepth2_dense(&a, &pts, 25, 11, src);
                prop_assert!(d.data_m.iter().all(|v| *v >= 0.0 && !v.is_nan()));
                prop_assert_eq!(d, monodepth2_reference(&a, &pts, 25, 11, src));
                let e = exact(&a, &pts, 25, 11, src);
                prop_assert!(e.data_m.iter().all(|v| *v >= 0.0 && v.is_finite()));
            }
        }
    }
}
