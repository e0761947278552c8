//! Lens distortion (OpenCV's pinhole `plumb_bob` and `fisheye` / equidistant models) and the
//! undistortion of images to a pinhole camera. Coefficient order and the choice of new
//! intrinsics: `docs/conventions.md`, "Lens distortion".
//!
//! All models act on normalised coordinates `(x, y) = (X/Z, Y/Z)` of a camera-frame point
//! (x right, y down, z forward); pixels are `u = fx·x_d + cx`, `v = fy·y_d + cy` with pixel centres
//! at integers, as in OpenCV.

use rayon::prelude::*;

use super::image::Rgb8;
use super::intrinsics::{CameraError, Intrinsics};

/// A lens distortion model, in OpenCV's coefficient order.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Distortion {
    /// A pinhole lens.
    #[default]
    None,
    /// OpenCV / ROS `plumb_bob` (radial-tangential): k1 k2 p1 p2 k3.
    RadialTangential { k1: f64, k2: f64, p1: f64, p2: f64, k3: f64 },
    /// OpenCV `fisheye` / ROS `equidistant` (Kannala–Brandt): k1..k4.
    Equidistant { k1: f64, k2: f64, k3: f64, k4: f64 },
}

/// A camera as calibrated: pinhole intrinsics at the native size plus lens distortion.
#[derive(Clone, Debug, PartialEq)]
pub struct LensCamera {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
}

#[derive(Debug, thiserror::Error)]
pub enum DistortionError {
    #[error("distortion coefficient {name} of the {model} model must be finite, got {value}")]
    NonFinite { model: &'static str, name: &'static str, value: f64 },
    #[error("unknown distortion model {0:?}: expected plumb_bob, rational_polynomial, equidistant (fisheye) or none")]
    UnknownModel(String),
    #[error("the {model} model takes {expected} coefficients, got {got}: {coefficients:?}")]
    CoefficientCount { model: String, expected: &'static str, got: usize, coefficients: Vec<f64> },
    #[error(
        "{model} coefficients beyond k3 (k4 k5 k6 of the rational model, s1..s4 thin prism, τx τy tilt) must be 0, \
         got {extra:?}: only the plumb_bob part (k1 k2 p1 p2 k3) is supported"
    )]
    UnsupportedTerms { model: String, extra: Vec<f64> },
    #[error("invalid camera: {0}")]
    Intrinsics(#[from] CameraError),
    #[error(
        "the {model} lens model {coefficients:?} cannot be undistorted inside the {width}x{height} image: {reason}"
    )]
    NotInvertible { model: &'static str, coefficients: Vec<f64>, width: usize, height: usize, reason: String },
    #[error("image is {got_w}x{got_h} ({got_len} bytes), expected {want_w}x{want_h} RGB8 ({what})")]
    ImageSize { got_w: usize, got_h: usize, got_len: usize, want_w: usize, want_h: usize, what: &'static str },
}

/// Convergence of the iterative inverse: residual in normalised units, relative to `1 + r_d`.
const UNDISTORT_TOL: f64 = 1e-13;
const UNDISTORT_MAX_ITER: usize = 100;
/// Undistorted radius up to which a plumb_bob fold is searched (atan(1000) = 89.94°).
const FOLD_SEARCH_MAX_R: f64 = 1e3;

/// Where the inverse of a model stops: the undistorted radius `r_max` (normalised, ∞ if none)
/// and its distorted radius `rd_max`; `horizon` = the limit is the 90° ray, not a fold.
#[derive(Clone, Copy, Debug)]
struct InverseLimit {
    r_max: f64,
    rd_max: f64,
    horizon: bool,
}

impl Distortion {
    /// True for a lens without distortion (`None`, or plumb_bob with all coefficients 0).
    pub fn is_none(&self) -> bool {
        match *self {
            Distortion::None => true,
            Distortion::RadialTangential { k1, k2, p1, p2, k3 } => [k1, k2, p1, p2, k3].iter().all(|c| *c == 0.0),
            Distortion::Equidistant { .. } => false,
        }
    }

    /// The model's name as ROS writes it (`none`, `plumb_bob`, `equidistant`).
    pub fn model_name(&self) -> &'static str {
        match self {
            Distortion::None => "none",
            Distortion::RadialTangential { .. } => "plumb_bob",
            Distortion::Equidistant { .. } => "equidistant",
        }
    }

    /// The coefficients in OpenCV's order (empty for `None`).
    pub fn coefficients(&self) -> Vec<f64> {
        match *self {
            Distortion::None => vec![],
            Distortion::RadialTangential { k1, k2, p1, p2, k3 } => vec![k1, k2, p1, p2, k3],
            Distortion::Equidistant { k1, k2, k3, k4 } => vec![k1, k2, k3, k4],
        }
    }

    /// A model from its ROS / OpenCV name and coefficients: `plumb_bob` (4 or 5: k1 k2 p1 p2
    /// [k3]), `rational_polynomial` (8, k4..k6 must be 0), `equidistant` / `fisheye` (4), `none` (0).
    pub fn from_model(model: &str, coefficients: &[f64]) -> Result<Self, DistortionError> {
        let count_error = |expected: &'static str| DistortionError::CoefficientCount {
            model: model.to_string(),
            expected,
            got: coefficients.len(),
            coefficients: coefficients.to_vec(),
        };
        let d = match model {
            "none" => match coefficients {
                [] => Distortion::None,
                _ => return Err(count_error("no")),
            },
            "plumb_bob" | "radtan" => match *coefficients {
                [k1, k2, p1, p2] => Distortion::RadialTangential { k1, k2, p1, p2, k3: 0.0 },
                [k1, k2, p1, p2, k3] => Distortion::RadialTangential { k1, k2, p1, p2, k3 },
                _ => return Err(count_error("5 (k1 k2 p1 p2 k3) or 4 (k1 k2 p1 p2)")),
            },
            "rational_polynomial" => match coefficients.len() {
                8 => Self::radial_tangential_prefix(model, coefficients)?,
                _ => return Err(count_error("8 (k1 k2 p1 p2 k3 k4 k5 k6)")),
            },
            "equidistant" | "fisheye" => match *coefficients {
                [k1, k2, k3, k4] => Distortion::Equidistant { k1, k2, k3, k4 },
                _ => return Err(count_error("4 (k1 k2 k3 k4)")),
            },
            other => return Err(DistortionError::UnknownModel(other.to_string())),
        };
        d.validate()?;
        Ok(d)
    }

    /// The plumb_bob model of an OpenCV coefficient vector of 8, 12 or 14 whose terms beyond k3
    /// are all 0 (rational, thin-prism and tilt terms are not supported).
    pub fn radial_tangential_prefix(model: &str, coefficients: &[f64]) -> Result<Self, DistortionError> {
        if coefficients.len() < 5 {
            return Err(DistortionError::CoefficientCount {
                model: model.to_string(),
                expected: "at least 5",
                got: coefficients.len(),
                coefficients: coefficients.to_vec(),
            });
        }
        let extra = &coefficients[5..];
        if extra.iter().any(|c| *c != 0.0) {
            return Err(DistortionError::UnsupportedTerms { model: model.to_string(), extra: extra.to_vec() });
        }
        let c = coefficients;
        let d = Distortion::RadialTangential { k1: c[0], k2: c[1], p1: c[2], p2: c[3], k3: c[4] };
        d.validate()?;
        Ok(d)
    }

    /// Checks that every coefficient is finite.
    pub fn validate(&self) -> Result<(), DistortionError> {
        let names: &[&'static str] = match self {
            Distortion::None => &[],
            Distortion::RadialTangential { .. } => &["k1", "k2", "p1", "p2", "k3"],
            Distortion::Equidistant { .. } => &["k1", "k2", "k3", "k4"],
        };
        for (name, value) in names.iter().zip(self.coefficients()) {
            if !value.is_finite() {
                return Err(DistortionError::NonFinite { model: self.model_name(), name, value });
            }
        }
        Ok(())
    }

    /// Undistorted normalised coordinates (x, y) = (X/Z, Y/Z) → distorted normalised (OpenCV's model exactly).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        match *self {
            Distortion::None => (x, y),
            Distortion::RadialTangential { k1, k2, p1, p2, k3 } => {
                let r2 = x * x + y * y;
                let kr = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let xd = x * kr + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let yd = y * kr + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                (xd, yd)
            }
            Distortion::Equidistant { .. } => {
                let r = (x * x + y * y).sqrt();
                // OpenCV's fisheye: θ = atan(r), θ_d = θ·(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸), scale θ_d / r.
                let scale = if r > 1e-8 { self.theta_d(r.atan()) / r } else { 1.0 };
                (x * scale, y * scale)
            }
        }
    }

    /// The inverse (iterative, like cv::undistortPoints but converged tightly); None where it does not converge.
    ///
    /// None also where the point lies beyond the model's valid range: past the radius where the
    /// radial distortion folds back, or (fisheye) at or beyond 90° off-axis.
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        self.undistort_within(xd, yd, &self.inverse_limit())
    }

    /// [`Self::undistort`] with the model's limit computed once by the caller.
    fn undistort_within(&self, xd: f64, yd: f64, lim: &InverseLimit) -> Option<(f64, f64)> {
        if !(xd.is_finite() && yd.is_finite()) {
            return None;
        }
        match *self {
            Distortion::None => Some((xd, yd)),
            Distortion::RadialTangential { .. } => self.undistort_radtan(xd, yd, lim),
            Distortion::Equidistant { .. } => {
                let theta_d = (xd * xd + yd * yd).sqrt();
                if theta_d >= lim.rd_max {
                    return None;
                }
                if theta_d < 1e-12 {
                    return Some((xd, yd));
                }
                let theta =
                    solve_monotone(|t| self.theta_d(t), |t| self.theta_d_derivative(t), theta_d, lim_theta(lim))?;
                let scale = theta.tan() / theta_d;
                Some((xd * scale, yd * scale))
            }
        }
    }

    /// Damped Newton on the 2-D plumb_bob map, started at the radial-only solution.
    fn undistort_radtan(&self, xd: f64, yd: f64, lim: &InverseLimit) -> Option<(f64, f64)> {
        let rd = (xd * xd + yd * yd).sqrt();
        let tol = UNDISTORT_TOL * (1.0 + rd);
        let (mut x, mut y) = if rd > 0.0 && rd < lim.rd_max {
            let r0 =
                solve_monotone(|r| self.radial(r), |r| self.radial_derivative(r), rd, lim.r_max.min(FOLD_SEARCH_MAX_R))
                    .unwrap_or(rd);
            (xd * r0 / rd, yd * r0 / rd)
        } else {
            (xd, yd)
        };
        let residual = |x: f64, y: f64| {
            let (ex, ey) = self.distort(x, y);
            (ex - xd, ey - yd)
        };
        let (mut ex, mut ey) = residual(x, y);
        let mut converged = false;
        for _ in 0..UNDISTORT_MAX_ITER {
            let err = ex.hypot(ey);
            if !err.is_finite() {
                return None;
            }
            if err <= tol {
                converged = true;
                break;
            }
            let [[a, b], [c, d]] = self.jacobian(x, y);
            let det = a * d - b * c;
            if !(det.is_finite() && det > 0.0) {
                return None;
            }
            let (sx, sy) = ((d * ex - b * ey) / det, (a * ey - c * ex) / det);
            // Halve the step until the residual decreases.
            let mut t = 1.0;
            let mut accepted = false;
            for _ in 0..40 {
                let (nx, ny) = (x - t * sx, y - t * sy);
                let (nex, ney) = residual(nx, ny);
                if nex.hypot(ney) < err {
                    (x, y, ex, ey) = (nx, ny, nex, ney);
                    accepted = true;
                    break;
                }
                t *= 0.5;
            }
            if !accepted {
                converged = err <= 64.0 * tol;
                break;
            }
        }
        let r = x.hypot(y);
        let [[a, b], [c, d]] = self.jacobian(x, y);
        (converged && r <= lim.r_max && a * d - b * c > 0.0).then_some((x, y))
    }

    /// ∂(x_d, y_d)/∂(x, y) of the plumb_bob map, `[[∂xd/∂x, ∂xd/∂y], [∂yd/∂x, ∂yd/∂y]]`.
    fn jacobian(&self, x: f64, y: f64) -> [[f64; 2]; 2] {
        match *self {
            Distortion::RadialTangential { k1, k2, p1, p2, k3 } => {
                let r2 = x * x + y * y;
                let kr = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let dkr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
                let cross = 2.0 * x * y * dkr + 2.0 * p1 * x + 2.0 * p2 * y;
                [
                    [kr + 2.0 * x * x * dkr + 2.0 * p1 * y + 6.0 * p2 * x, cross],
                    [cross, kr + 2.0 * y * y * dkr + 6.0 * p1 * y + 2.0 * p2 * x],
                ]
            }
            _ => [[1.0, 0.0], [0.0, 1.0]],
        }
    }

    /// plumb_bob radial map `r ↦ r·(1 + k1r² + k2r⁴ + k3r⁶)` (identity for the other models).
    fn radial(&self, r: f64) -> f64 {
        match *self {
            Distortion::RadialTangential { k1, k2, k3, .. } => {
                let r2 = r * r;
                r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)))
            }
            _ => r,
        }
    }

    fn radial_derivative(&self, r: f64) -> f64 {
        match *self {
            Distortion::RadialTangential { k1, k2, k3, .. } => {
                let r2 = r * r;
                1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
            }
            _ => 1.0,
        }
    }

    /// Equidistant `θ ↦ θ_d = θ·(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸)` (θ for the other models).
    fn theta_d(&self, theta: f64) -> f64 {
        match *self {
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let t2 = theta * theta;
                theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
            }
            _ => theta,
        }
    }

    fn theta_d_derivative(&self, theta: f64) -> f64 {
        match *self {
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let t2 = theta * theta;
                1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
            }
            _ => 1.0,
        }
    }

    /// Where the inverse stops: plumb_bob at the first zero of the radial derivative (searched
    /// up to r = 1000); equidistant at the first zero of dθ_d/dθ or at 90°, whichever is first.
    fn inverse_limit(&self) -> InverseLimit {
        match self {
            Distortion::None => InverseLimit { r_max: f64::INFINITY, rd_max: f64::INFINITY, horizon: false },
            Distortion::RadialTangential { .. } => {
                match first_nonpositive(|r| self.radial_derivative(r), FOLD_SEARCH_MAX_R, true) {
                    Some(r) => InverseLimit { r_max: r, rd_max: self.radial(r), horizon: false },
                    None => InverseLimit { r_max: f64::INFINITY, rd_max: f64::INFINITY, horizon: false },
                }
            }
            Distortion::Equidistant { .. } => {
                let half_pi = std::f64::consts::FRAC_PI_2;
                match first_nonpositive(|t| self.theta_d_derivative(t), half_pi, false) {
                    Some(t) => InverseLimit { r_max: t.tan(), rd_max: self.theta_d(t), horizon: false },
                    None => InverseLimit { r_max: f64::INFINITY, rd_max: self.theta_d(half_pi), horizon: true },
                }
            }
        }
    }
}

/// The θ limit of an equidistant model's [`InverseLimit`].
fn lim_theta(lim: &InverseLimit) -> f64 {
    if lim.horizon {
        std::f64::consts::FRAC_PI_2
    } else {
        lim.r_max.atan()
    }
}

/// Smallest `t` in `(0, t_max]` with `g(t) ≤ 0`, by a scan (geometric steps when `geometric`,
/// else 4096 even steps) refined by bisection; None if `g > 0` throughout.
fn first_nonpositive(g: impl Fn(f64) -> f64, t_max: f64, geometric: bool) -> Option<f64> {
    let mut lo = 0f64;
    let step = t_max / 4096.0;
    loop {
        let hi = if geometric { (lo * 1.01 + 1e-3).min(t_max) } else { (lo + step).min(t_max) };
        let g_hi = g(hi);
        if g_hi <= 0.0 || g_hi.is_nan() {
            let (mut a, mut b) = (lo, hi);
            for _ in 0..80 {
                let m = 0.5 * (a + b);
                if g(m) > 0.0 {
                    a = m
                } else {
                    b = m
                }
            }
            return Some(a);
        }
        if hi >= t_max {
            return None;
        }
        lo = hi;
    }
}

/// Solves `f(t) = target` for `t` in `[0, t_max)` where `f` is increasing (`df > 0`), by Newton
/// steps kept inside a bisection bracket; None if the target is out of range.
fn solve_monotone(f: impl Fn(f64) -> f64, df: impl Fn(f64) -> f64, target: f64, t_max: f64) -> Option<f64> {
    let (mut lo, mut hi) = (0.0, t_max);
    if !hi.is_finite() {
        // Grow a bracket.
        hi = target.max(1.0);
        while f(hi) < target {
            hi *= 2.0;
            if hi > 1e12 {
                return None;
            }
        }
    } else if f(hi) < target {
        return None;
    }
    let mut t = target.clamp(lo, hi);
    for _ in 0..200 {
        let e = f(t) - target;
        if e.abs() <= UNDISTORT_TOL * (1.0 + target.abs()) {
            return Some(t);
        }
        if e > 0.0 {
            hi = t
        } else {
            lo = t
        }
        let d = df(t);
        let newton = t - e / d;
        t = if d > 0.0 && newton > lo && newton < hi { newton } else { 0.5 * (lo + hi) };
        if hi - lo <= f64::EPSILON * hi {
            return Some(t);
        }
    }
    Some(t)
}

impl LensCamera {
    /// Validated constructor: intrinsics valid, coefficients finite.
    pub fn new(intrinsics: Intrinsics, distortion: Distortion) -> Result<Self, DistortionError> {
        let lens = Self { intrinsics, distortion };
        lens.validate()?;
        Ok(lens)
    }

    /// Checks the intrinsics and the coefficients.
    pub fn validate(&self) -> Result<(), DistortionError> {
        self.intrinsics.validate()?;
        self.distortion.validate()
    }

    /// Checks the coefficients and that the model does not fold back inside the image (the
    /// cheap part of what [`Undistorter::new`] checks; for validating files at parse time).
    pub fn check_invertible(&self) -> Result<(), DistortionError> {
        self.validate()?;
        self.check_no_fold_in_image(&self.distortion.inverse_limit())
    }

    /// Normalised distorted coordinates of pixel `(u, v)`.
    fn normalised(&self, u: f64, v: f64) -> (f64, f64) {
        let k = &self.intrinsics;
        ((u - k.cx) / k.fx, (v - k.cy) / k.fy)
    }

    fn not_invertible(&self, reason: String) -> DistortionError {
        DistortionError::NotInvertible {
            model: self.distortion.model_name(),
            coefficients: self.distortion.coefficients(),
            width: self.intrinsics.width,
            height: self.intrinsics.height,
            reason,
        }
    }

    /// Refuses a model that folds back inside the image: some pixel's distorted radius is past
    /// the radius where the radial distortion stops increasing.
    fn check_no_fold_in_image(&self, lim: &InverseLimit) -> Result<(), DistortionError> {
        if lim.horizon || !lim.rd_max.is_finite() {
            return Ok(());
        }
        let k = &self.intrinsics;
        let (w, h) = (k.width as f64 - 1.0, k.height as f64 - 1.0);
        for (u, v) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)] {
            let (x, y) = self.normalised(u, v);
            let rd = x.hypot(y);
            if rd >= lim.rd_max {
                let angle = lim.r_max.atan().to_degrees();
                return Err(self.not_invertible(format!(
                    "the radial distortion folds back at r = {:.4} ({angle:.1}° off-axis, distorted radius {:.4}), \
                     but pixel ({u}, {v}) is at distorted radius {rd:.4}: the calibration is not valid out to the \
                     image corners",
                    lim.r_max, lim.rd_max
                )));
            }
        }
        Ok(())
    }
}

/// Per-output-pixel source positions that undistort images of a LensCamera to a pinhole camera.
#[derive(Clone, Debug)]
pub struct Undistorter {
    target: Intrinsics,
    source_width: usize,
    source_height: usize,
    /// Source pixel `(x, y)` for each output pixel, row-major; NaN where no source exists.
    map: Vec<[f32; 2]>,
}

/// The inner rectangle `[x0, x1] × [y0, y1]` (normalised undistorted coordinates) that the
/// undistorted image border encloses, from every border pixel; a side whose border pixels are
/// all 90° or more off-axis (fisheye) is unbounded (±∞).
fn inner_rectangle(lens: &LensCamera, lim: &InverseLimit) -> Result<[f64; 4], DistortionError> {
    let k = &lens.intrinsics;
    let (w, h) = (k.width, k.height);
    let mut rect = [f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY];
    let undistorted = |u: usize, v: usize| -> Result<Option<(f64, f64)>, DistortionError> {
        let (xd, yd) = lens.normalised(u as f64, v as f64);
        if lim.horizon && xd.hypot(yd) >= lim.rd_max {
            return Ok(None); // beyond 90°: infinitely far out on the pinhole plane
        }
        match lens.distortion.undistort_within(xd, yd, lim) {
            Some(p) => Ok(Some(p)),
            None => Err(lens.not_invertible(format!("the inverse does not converge at border pixel ({u}, {v})"))),
        }
    };
    for v in 0..h {
        if let Some((x, _)) = undistorted(0, v)? {
            rect[0] = rect[0].max(x);
        }
        if let Some((x, _)) = undistorted(w - 1, v)? {
            rect[1] = rect[1].min(x);
        }
    }
    for u in 0..w {
        if let Some((_, y)) = undistorted(u, 0)? {
            rect[2] = rect[2].max(y);
        }
        if let Some((_, y)) = undistorted(u, h - 1)? {
            rect[3] = rect[3].min(y);
        }
    }
    let [x0, x1, y0, y1] = rect;
    if !(x1 > x0 && y1 > y0) {
        return Err(lens.not_invertible(format!(
            "the undistorted image border encloses no rectangle (x {x0}..{x1}, y {y0}..{y1})"
        )));
    }
    Ok(rect)
}

/// The mean of the undistorted mid-edge pixels `((W−1)/2, 0)`, `(W−1, (H−1)/2)`, `((W−1)/2, H−1)`,
/// `(0, (H−1)/2)`: where fisheye.estimateNewCameraMatrixForUndistortRectify centres its view.
/// None if one of them is 90° or more off-axis.
fn mid_edge_centre(lens: &LensCamera, lim: &InverseLimit) -> Option<(f64, f64)> {
    let k = &lens.intrinsics;
    let (w1, h1) = (k.width as f64 - 1.0, k.height as f64 - 1.0);
    let (mut sx, mut sy) = (0.0, 0.0);
    for (u, v) in [(0.5 * w1, 0.0), (w1, 0.5 * h1), (0.5 * w1, h1), (0.0, 0.5 * h1)] {
        let (xd, yd) = lens.normalised(u, v);
        let (x, y) = lens.distortion.undistort_within(xd, yd, lim)?;
        (sx, sy) = (sx + 0.25 * x, sy + 0.25 * y);
    }
    Some((sx, sy))
}

/// A centre for a view in `(lo, hi)` when [`mid_edge_centre`] has none: the middle of a bounded
/// range, else the optical axis (0) if inside, else 1 inside the bounded side.
fn fallback_centre(lo: f64, hi: f64) -> f64 {
    match (lo.is_finite(), hi.is_finite()) {
        (true, true) => 0.5 * (lo + hi),
        _ if lo < 0.0 && hi > 0.0 => 0.0,
        (true, false) => lo + 1.0,
        _ => hi - 1.0,
    }
}

/// The pinhole intrinsics of [`Undistorter::new`] for the inner rectangle `rect`.
fn all_valid_intrinsics(lens: &LensCamera, rect: [f64; 4], lim: &InverseLimit) -> Result<Intrinsics, DistortionError> {
    let k = &lens.intrinsics;
    let [x0, x1, y0, y1] = rect;
    let (w1, h1) = (k.width.max(2) as f64 - 1.0, k.height.max(2) as f64 - 1.0);
    let (fx, fy, cx, cy) = match lens.distortion {
        // getOptimalNewCameraMatrix(alpha = 0): the inner rectangle fills the image, each axis
        // scaled on its own.
        Distortion::None | Distortion::RadialTangential { .. } => {
            let (fx, fy) = (w1 / (x1 - x0), h1 / (y1 - y0));
            (fx, fy, -fx * x0, -fy * y0)
        }
        // fisheye.estimateNewCameraMatrixForUndistortRectify(balance = 0): one focal length at
        // K's aspect ratio, centred on the mean of the mid-edge points, the smallest whose view
        // stays inside the rectangle (OpenCV's f = max over the 4 sides).
        Distortion::Equidistant { .. } => {
            let aspect = k.fx / k.fy;
            let (ux, uy) = mid_edge_centre(lens, lim).unwrap_or((fallback_centre(x0, x1), fallback_centre(y0, y1)));
            let room_x = (ux - x0).min(x1 - ux);
            let room_y = (uy - y0).min(y1 - uy);
            let fx = (0.5 * w1 / room_x).max(aspect * 0.5 * h1 / room_y);
            let fy = fx / aspect;
            (fx, fy, 0.5 * w1 - fx * ux, 0.5 * h1 - fy * uy)
        }
    };
    Intrinsics::new(fx, fy, cx, cy, k.width, k.height).map_err(|e| {
        lens.not_invertible(format!("no pinhole view fits the undistorted border (x {x0}..{x1}, y {y0}..{y1}): {e}"))
    })
}

impl Undistorter {
    /// Output intrinsics chosen so that no invalid pixels remain, same image size: OpenCV's
    /// getOptimalNewCameraMatrix(alpha = 0) for RadialTangential; for Equidistant the analogous
    /// widest all-valid view, as fisheye.estimateNewCameraMatrixForUndistortRectify(balance = 0).
    ///
    /// Both bound the view by the rectangle that the undistorted image border encloses, found
    /// from every border pixel with the converged inverse. plumb_bob maps that rectangle onto the
    /// image, `fx` and `fy` on their own, exactly as getOptimalNewCameraMatrix(alpha = 0) does
    /// (which samples 9 points a side with a 5-iteration inverse: ≤ 0.3 px apart on the fixtures).
    /// Equidistant matches fisheye.estimateNewCameraMatrixForUndistortRectify(balance = 0): the
    /// view centred on the mean of the 4 undistorted mid-edge points, one focal length at K's
    /// aspect ratio `fx/fy`, the smallest whose view stays inside; OpenCV samples those points
    /// at `(W/2, 0)`, `(W, H/2)`, … and fits `W/2` pixels where groco uses pixel centres
    /// (`(W−1)/2`): within 0.25 % in f and 0.7 px in c on the fixtures (tests/undistort_opencv.rs).
    /// Border pixels 90° or more off-axis lie infinitely far out on the pinhole plane and bound
    /// nothing (a mid-edge one there: the view is centred on the rectangle, or the optical axis
    /// where it is unbounded). A lens without distortion keeps its K.
    pub fn new(lens: &LensCamera) -> Result<Self, DistortionError> {
        lens.validate()?;
        if lens.distortion.is_none() {
            return Self::with_intrinsics(lens, lens.intrinsics);
        }
        let lim = lens.distortion.inverse_limit();
        lens.check_no_fold_in_image(&lim)?;
        let rect = inner_rectangle(lens, &lim)?;
        let target = all_valid_intrinsics(lens, rect, &lim)?;
        Self::with_intrinsics(lens, target)
    }

    /// Undistort to given pinhole intrinsics (any size).
    ///
    /// Output pixels whose ray lies beyond the model's valid range get no source (black); a lens
    /// that folds inside its own image is refused.
    pub fn with_intrinsics(lens: &LensCamera, target: Intrinsics) -> Result<Self, DistortionError> {
        lens.validate()?;
        target.validate()?;
        let lim = lens.distortion.inverse_limit();
        lens.check_no_fold_in_image(&lim)?;
        let k = lens.intrinsics;
        let (sw, sh) = (k.width as f64, k.height as f64);
        let mut map = vec![[f32::NAN; 2]; target.width * target.height];
        let folds = map
            .par_chunks_mut(target.width)
            .enumerate()
            .map(|(v, row)| {
                let mut fold = None;
                for (u, out) in row.iter_mut().enumerate() {
                    let (x, y) = ((u as f64 - target.cx) / target.fx, (v as f64 - target.cy) / target.fy);
                    if x.hypot(y) > lim.r_max {
                        continue;
                    }
                    let (xd, yd) = lens.distortion.distort(x, y);
                    let (sx, sy) = (k.fx * xd + k.cx, k.fy * yd + k.cy);
                    let inside = sx > -1.0 && sx < sw && sy > -1.0 && sy < sh;
                    if inside && fold.is_none() {
                        let [[a, b], [c, d]] = lens.distortion.jacobian(x, y);
                        let det = a * d - b * c;
                        if det <= 0.0 || det.is_nan() {
                            fold = Some((u, v, sx, sy));
                        }
                    }
                    *out = [sx as f32, sy as f32];
                }
                fold
            })
            .find_first(|f| f.is_some())
            .flatten();
        if let Some((u, v, sx, sy)) = folds {
            return Err(lens.not_invertible(format!(
                "the distortion map folds (its Jacobian is not positive) at output pixel ({u}, {v}), source ({sx:.2}, {sy:.2})"
            )));
        }
        Ok(Self { target, source_width: k.width, source_height: k.height, map })
    }

    /// The pinhole camera of the output images.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.target
    }

    /// The source position `(x, y)` (pixels of the distorted image) of output pixel `(u, v)`,
    /// None outside the output or where the ray has no source.
    pub fn source_position(&self, u: usize, v: usize) -> Option<(f64, f64)> {
        if u >= self.target.width || v >= self.target.height {
            return None;
        }
        let [x, y] = self.map[v * self.target.width + u];
        (x.is_finite() && y.is_finite()).then_some((x as f64, y as f64))
    }

    /// Bilinear resampling like cv2.remap(INTER_LINEAR, BORDER_CONSTANT 0); error if the image size is not the lens's native size.
    pub fn apply(&self, img: &Rgb8) -> Result<Rgb8, DistortionError> {
        check_image(img, self.source_width, self.source_height, "the lens camera's native size")?;
        let (w, h) = (self.target.width, self.target.height);
        let mut data = vec![0u8; w * h * 3];
        data.par_chunks_mut(w * 3).zip(self.map.par_chunks(w)).for_each(|(row, src)| {
            for (px, &[x, y]) in row.chunks_exact_mut(3).zip(src) {
                px.copy_from_slice(&sample_bilinear(img, x as f64, y as f64));
            }
        });
        Ok(Rgb8 { width: w, height: h, data })
    }
}

/// Refuses an image whose size or buffer does not match `width`×`height` RGB8.
fn check_image(img: &Rgb8, width: usize, height: usize, what: &'static str) -> Result<(), DistortionError> {
    if img.width != width || img.height != height || img.data.len() != width * height * 3 {
        return Err(DistortionError::ImageSize {
            got_w: img.width,
            got_h: img.height,
            got_len: img.data.len(),
            want_w: width,
            want_h: height,
            what,
        });
    }
    Ok(())
}

/// Bilinear sample at `(x, y)` (pixel centres at integers); taps outside the image count as 0
/// (OpenCV's BORDER_CONSTANT), NaN positions give 0. Rounded to nearest.
fn sample_bilinear(img: &Rgb8, x: f64, y: f64) -> [u8; 3] {
    if !(x.is_finite() && y.is_finite()) || x <= -1.0 || y <= -1.0 || x >= img.width as f64 || y >= img.height as f64 {
        return [0; 3];
    }
    let (x0, y0) = (x.floor(), y.floor());
    let (ax, ay) = (x - x0, y - y0);
    let (x0, y0) = (x0 as isize, y0 as isize);
    let mut acc = [0f64; 3];
    for (dy, wy) in [(0, 1.0 - ay), (1, ay)] {
        for (dx, wx) in [(0, 1.0 - ax), (1, ax)] {
            let (xi, yi) = (x0 + dx, y0 + dy);
            let wgt = wx * wy;
            if wgt == 0.0 || xi < 0 || yi < 0 || xi as usize >= img.width || yi as usize >= img.height {
                continue;
            }
            let i = (yi as usize * img.width + xi as usize) * 3;
            for (a, &px) in acc.iter_mut().zip(&img.data[i..i + 3]) {
                *a += wgt * px as f64;
            }
        }
    }
    acc.map(|a| (a + 0.5).floor().clamp(0.0, 255.0) as u8)
}

/// The image a lens camera would have seen, made from a pinhole image (tests and tools: the
/// inverse of undistortion; samples `img` bilinearly at the pinhole projection of each distorted pixel's ray).
///
/// Pixels whose ray has no pinhole projection (beyond the model's range) are black.
pub fn render_distorted(img: &Rgb8, pinhole: &Intrinsics, lens: &LensCamera) -> Result<Rgb8, DistortionError> {
    pinhole.validate()?;
    lens.validate()?;
    check_image(img, pinhole.width, pinhole.height, "the pinhole intrinsics' size")?;
    let lim = lens.distortion.inverse_limit();
    lens.check_no_fold_in_image(&lim)?;
    let (w, h) = (lens.intrinsics.width, lens.intrinsics.height);
    let mut data = vec![0u8; w * h * 3];
    data.par_chunks_mut(w * 3).enumerate().for_each(|(v, row)| {
        for (u, px) in row.chunks_exact_mut(3).enumerate() {
            let (xd, yd) = lens.normalised(u as f64, v as f64);
            if let Some((x, y)) = lens.distortion.undistort_within(xd, yd, &lim) {
                px.copy_from_slice(&sample_bilinear(img, pinhole.fx * x + pinhole.cx, pinhole.fy * y + pinhole.cy));
            }
        }
    });
    Ok(Rgb8 { width: w, height: h, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plumb_bob() -> Distortion {
        Distortion::RadialTangential { k1: -0.28, k2: 0.09, p1: 0.001, p2: -0.0015, k3: -0.01 }
    }

    fn fisheye() -> Distortion {
        Distortion::Equidistant { k1: -0.0078, k2: 0.043, k3: -0.040, k4: 0.0073 }
    }

    fn lens(d: Distortion) -> LensCamera {
        LensCamera::new(Intrinsics::new(80.0, 78.0, 47.3, 31.6, 96, 64).unwrap(), d).unwrap()
    }

    #[test]
    fn distort_matches_hand_computed_values() {
        // plumb_bob at (0.3, -0.2): r² = 0.13, k_r = 1 − 0.28·0.13 + 0.09·0.0169 − 0.01·0.002197.
        let (x, y) = (0.3, -0.2);
        let kr = 1.0 - 0.28 * 0.13 + 0.09 * 0.0169 - 0.01 * 0.002197;
        let xd = x * kr + 2.0 * 0.001 * x * y - 0.0015 * (0.13 + 2.0 * 0.09);
        let yd = y * kr + 0.001 * (0.13 + 2.0 * 0.04) + 2.0 * -0.0015 * x * y;
        let (a, b) = plumb_bob().distort(x, y);
        assert!((a - xd).abs() < 1e-15 && (b - yd).abs() < 1e-15, "{a} {b} vs {xd} {yd}");
        assert!((kr - 0.96509903).abs() < 1e-12, "{kr}");
        // Equidistant on the axis x = 1 (45°): θ = π/4, θ_d = θ(1 + k1θ² + …) with k1 = 0.1, rest 0.
        let e = Distortion::Equidistant { k1: 0.1, k2: 0.0, k3: 0.0, k4: 0.0 };
        let t = std::f64::consts::FRAC_PI_4;
        let (a, b) = e.distort(1.0, 0.0);
        assert!((a - t * (1.0 + 0.1 * t * t)).abs() < 1e-15 && b == 0.0, "{a}");
        // No distortion: θ_d = θ = atan(r).
        let e0 = Distortion::Equidistant { k1: 0.0, k2: 0.0, k3: 0.0, k4: 0.0 };
        assert!((e0.distort(0.0, 1.0).1 - t).abs() < 1e-15);
    }

    #[test]
    fn none_is_the_identity() {
        let d = Distortion::None;
        assert!(d.is_none() && Distortion::default().is_none());
        assert_eq!(d.distort(0.4, -1.3), (0.4, -1.3));
        assert_eq!(d.undistort(0.4, -1.3), Some((0.4, -1.3)));
        let zero = Distortion::RadialTangential { k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0 };
        assert!(zero.is_none() && !fisheye().is_none() && !plumb_bob().is_none());
        assert_eq!(zero.distort(0.4, -1.3), (0.4, -1.3));
    }

    #[test]
    fn undistort_inverts_distort() {
        for d in [
            plumb_bob(),
            fisheye(),
            Distortion::RadialTangential { k1: 0.12, k2: -0.05, p1: 0.002, p2: -0.001, k3: 0.01 },
        ] {
            for &(x, y) in &[(0.0, 0.0), (0.01, -0.02), (0.3, 0.2), (-0.55, 0.4), (0.7, -0.45), (-0.2, -0.66)] {
                let (xd, yd) = d.distort(x, y);
                let (u, v) = d.undistort(xd, yd).unwrap_or_else(|| panic!("{d:?} at {x}, {y}"));
                assert!((u - x).abs() < 1e-12 && (v - y).abs() < 1e-12, "{d:?}: {x},{y} → {u},{v}");
            }
        }
        // distort ∘ undistort on distorted points out to the corners of a 96×64 image at f = 80 / 45.
        for (d, f) in [(plumb_bob(), 80.0), (fisheye(), 45.0)] {
            for &(u, v) in &[(0.0, 0.0), (95.0, 63.0), (47.3, 0.0), (3.5, 40.25), (60.0, 31.6)] {
                let (xd, yd) = ((u - 47.3) / f, (v - 31.6) / f);
                let (x, y) = d.undistort(xd, yd).unwrap_or_else(|| panic!("{d:?} at {u}, {v}"));
                let (a, b) = d.distort(x, y);
                assert!((a - xd).abs() < 1e-12 && (b - yd).abs() < 1e-12, "{d:?}: {xd},{yd} → {a},{b}");
            }
        }
        // Fisheye up to 85° off-axis.
        let d = fisheye();
        let r = 85f64.to_radians().tan();
        let (xd, yd) = d.distort(r * 0.6, r * 0.8);
        let (u, v) = d.undistort(xd, yd).unwrap();
        assert!((u / (r * 0.6) - 1.0).abs() < 1e-9 && (v / (r * 0.8) - 1.0).abs() < 1e-9, "{u} {v}");
    }

    #[test]
    fn undistort_refuses_past_the_fold_and_the_horizon() {
        // r(1 − 0.5r²) folds at r = 1/√1.5, distorted radius 0.5443.
        let d = Distortion::RadialTangential { k1: -0.5, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0 };
        assert!(d.undistort(0.5, 0.0).is_some());
        assert!(d.undistort(0.6, 0.0).is_none());
        // A fisheye with θ_d(90°) = π/2 has nothing beyond.
        let e = Distortion::Equidistant { k1: 0.0, k2: 0.0, k3: 0.0, k4: 0.0 };
        assert!(e.undistort(1.5, 0.0).is_some() && e.undistort(1.6, 0.0).is_none());
        assert!(d.undistort(f64::NAN, 0.0).is_none());
    }

    #[test]
    fn from_model_validates_names_counts_and_values() {
        assert_eq!(Distortion::from_model("none", &[]).unwrap(), Distortion::None);
        assert_eq!(
            Distortion::from_model("plumb_bob", &[0.1, 0.2, 0.3, 0.4]).unwrap(),
            Distortion::RadialTangential { k1: 0.1, k2: 0.2, p1: 0.3, p2: 0.4, k3: 0.0 }
        );
        let r = Distortion::from_model("rational_polynomial", &[0.1, 0.2, 0.3, 0.4, 0.5, 0.0, 0.0, 0.0]).unwrap();
        assert_eq!(r, Distortion::RadialTangential { k1: 0.1, k2: 0.2, p1: 0.3, p2: 0.4, k3: 0.5 });
        let e = Distortion::from_model("rational_polynomial", &[0.1, 0.2, 0.3, 0.4, 0.5, 0.01, 0.0, 0.0]);
        assert!(e.unwrap_err().to_string().contains("[0.01, 0.0, 0.0]"));
        let e = Distortion::from_model("equidistant", &[0.1; 5]).unwrap_err().to_string();
        assert!(e.contains("equidistant") && e.contains("4 (k1 k2 k3 k4)") && e.contains("got 5"), "{e}");
        let e = Distortion::from_model("kannala", &[]).unwrap_err().to_string();
        assert!(e.contains("\"kannala\""), "{e}");
        let e = Distortion::from_model("plumb_bob", &[0.1, f64::NAN, 0.0, 0.0, 0.0]).unwrap_err().to_string();
        assert!(e.contains("k2") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn new_intrinsics_of_a_pinhole_lens_are_the_input() {
        for d in [Distortion::None, Distortion::RadialTangential { k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0 }] {
            let l = lens(d);
            let u = Undistorter::new(&l).unwrap();
            assert_eq!(*u.intrinsics(), l.intrinsics);
            let img = Rgb8 { width: 96, height: 64, data: (0..96 * 64 * 3).map(|i| (i * 7 % 251) as u8).collect() };
            assert_eq!(u.apply(&img).unwrap(), img);
        }
    }

    #[test]
    fn new_intrinsics_leave_no_invalid_pixel() {
        for d in [
            plumb_bob(),
            fisheye(),
            Distortion::RadialTangential { k1: 0.12, k2: -0.05, p1: 0.002, p2: -0.001, k3: 0.01 },
        ] {
            let l = lens(d);
            let u = Undistorter::new(&l).unwrap();
            let k = u.intrinsics();
            let mut worst = 0f64;
            for v in 0..k.height {
                for x in 0..k.width {
                    let (sx, sy) = u.source_position(x, v).unwrap();
                    worst = worst.max((-sx).max(sx - 95.0)).max((-sy).max(sy - 63.0));
                }
            }
            assert!(worst < 1e-3, "{d:?}: a source position is {worst} px outside the image");
            // …and the rectangle touches the border: the view is the widest such.
            assert!(worst > -0.05, "{d:?}: {worst}");
        }
    }

    #[test]
    fn undistortion_inverts_render_distorted() {
        let (w, h) = (96, 64);
        let data = (0..w * h)
            .flat_map(|i| {
                let (u, v) = ((i % w) as f64, (i / w) as f64);
                let g = 128.0 + 60.0 * (u * 0.2).sin() * (v * 0.17).cos() + 40.0 * ((u + v) * 0.11).sin();
                [g as u8, (255.0 - g) as u8, (0.5 * g + 40.0) as u8]
            })
            .collect();
        let pinhole_img = Rgb8 { width: w, height: h, data };
        for d in [plumb_bob(), fisheye()] {
            let l = lens(d);
            let und = Undistorter::new(&l).unwrap();
            let distorted = render_distorted(&pinhole_img, und.intrinsics(), &l).unwrap();
            let back = und.apply(&distorted).unwrap();
            // Away from the 2-pixel border (whose bilinear taps reach outside the rendered view).
            let (mut close, mut all) = (0, 0);
            for v in 2..h - 2 {
                for i in (v * w + 2) * 3..(v * w + w - 2) * 3 {
                    all += 1;
                    close += usize::from(back.data[i].abs_diff(pinhole_img.data[i]) <= 6);
                }
            }
            assert!(close as f64 > 0.99 * all as f64, "{d:?}: {close} of {all}");
        }
        let wrong = Rgb8 { width: 10, height: 10, data: vec![0; 300] };
        let e = Undistorter::new(&lens(plumb_bob())).unwrap().apply(&wrong).unwrap_err().to_string();
        assert!(e.contains("10x10") && e.contains("96x64"), "{e}");
    }

    #[test]
    fn wild_coefficients_give_errors_not_panics() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            // A coefficient spanning 1e-6 .. 1e6 in size, either sign.
            let m = (state >> 11) as f64 / (1u64 << 53) as f64;
            let e = ((state % 13) as f64) - 6.0;
            (if state & 1 == 0 { 1.0 } else { -1.0 }) * m * 10f64.powf(e)
        };
        let k = Intrinsics::new(30.0, 30.0, 20.0, 15.0, 40, 30).unwrap();
        for i in 0..300 {
            let d = if i % 2 == 0 {
                Distortion::RadialTangential { k1: next(), k2: next(), p1: next(), p2: next(), k3: next() }
            } else {
                Distortion::Equidistant { k1: next(), k2: next(), k3: next(), k4: next() }
            };
            let l = LensCamera::new(k, d).unwrap();
            if let Ok(u) = Undistorter::new(&l) {
                assert!(u.intrinsics().validate().is_ok());
            }
            let _ = d.undistort(0.7, -0.4);
            let _ = render_distorted(&Rgb8 { width: 40, height: 30, data: vec![9; 3600] }, &k, &l);
        }
    }

    #[test]
    fn a_lens_that_folds_inside_the_image_is_refused() {
        // k1 = −0.5 folds at distorted radius 0.544; the corner of the 96×64 image at f = 40 is at 1.44.
        let l = LensCamera::new(
            Intrinsics::new(40.0, 40.0, 47.5, 31.5, 96, 64).unwrap(),
            Distortion::RadialTangential { k1: -0.5, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0 },
        )
        .unwrap();
        let e = Undistorter::new(&l).unwrap_err().to_string();
        assert!(e.contains("folds back") && e.contains("plumb_bob") && e.contains("96x64"), "{e}");
        let e = Undistorter::with_intrinsics(&l, l.intrinsics).unwrap_err().to_string();
        assert!(e.contains("folds back"), "{e}");
        let bad =
            LensCamera::new(l.intrinsics, Distortion::Equidistant { k1: f64::INFINITY, k2: 0.0, k3: 0.0, k4: 0.0 });
        assert!(bad.unwrap_err().to_string().contains("k1"));
    }
}
