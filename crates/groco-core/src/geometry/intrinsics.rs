//! Pinhole intrinsics and how they follow a resize, crop and flip of the image (pixel centres at
//! integer coordinates). Conventions: `docs/conventions.md`.

use nalgebra::{Matrix3, Vector3};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    #[error("invalid intrinsics: {0}")]
    Intrinsics(String),
    #[error("invalid camera mount: {0}")]
    Mount(String),
}

/// Pinhole intrinsics of an image of `width`×`height` pixels (pixel centres at integers).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: usize,
    pub height: usize,
}

impl Intrinsics {
    /// Validated constructor: focal lengths finite and > 0, size > 0, centre finite.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: usize, height: usize) -> Result<Self, CameraError> {
        let k = Self { fx, fy, cx, cy, width, height };
        k.validate()?;
        Ok(k)
    }

    /// Checks the values: focal lengths finite and > 0, centre finite, size > 0 and within
    /// [`crate::limits`] ([`check_image_size`](crate::limits::check_image_size)).
    pub fn validate(&self) -> Result<(), CameraError> {
        if !(self.fx.is_finite() && self.fx > 0.0) {
            return Err(CameraError::Intrinsics(format!("fx must be a finite positive number, got {}", self.fx)));
        }
        if !(self.fy.is_finite() && self.fy > 0.0) {
            return Err(CameraError::Intrinsics(format!("fy must be a finite positive number, got {}", self.fy)));
        }
        if !self.cx.is_finite() || !self.cy.is_finite() {
            return Err(CameraError::Intrinsics(format!("cx, cy must be finite, got {}, {}", self.cx, self.cy)));
        }
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::Intrinsics(format!(
                "image size must be positive, got {}x{}",
                self.width, self.height
            )));
        }
        crate::limits::check_image_size(self.width, self.height, "intrinsics")
            .map_err(|e| CameraError::Intrinsics(e.reason()))?;
        Ok(())
    }

    /// The 3×3 matrix `K`.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// `K⁻¹` in closed form.
    pub fn inverse_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(1.0 / self.fx, 0.0, -self.cx / self.fx, 0.0, 1.0 / self.fy, -self.cy / self.fy, 0.0, 0.0, 1.0)
    }

    /// From the upper-left 3×3 of a projection matrix (skew must be 0).
    pub fn from_matrix(k: &Matrix3<f64>, width: usize, height: usize) -> Result<Self, CameraError> {
        if k[(0, 1)].abs() > 1e-9 * k[(0, 0)].abs() || k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 {
            return Err(CameraError::Intrinsics(format!("not an upper-triangular zero-skew K: {k:?}")));
        }
        let s = k[(2, 2)];
        Self::new(k[(0, 0)] / s, k[(1, 1)] / s, k[(0, 2)] / s, k[(1, 2)] / s, width, height)
    }

    /// Intrinsics for the same camera resized to `width`×`height`: row 0 of K is multiplied by
    /// `width / self.width` and row 1 by `height / self.height` (GroCo / Monodepth2 convention).
    pub fn scaled_to(&self, width: usize, height: usize) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Self { fx: self.fx * sx, fy: self.fy * sy, cx: self.cx * sx, cy: self.cy * sy, width, height }
    }

    /// Intrinsics for the same camera after a pixel-area-aligned resize to `width`×`height` (PIL,
    /// OpenCV `INTER_LINEAR`: `u' = (u + 0.5)·W'/W − 0.5`): the exact counterpart of such a resize,
    /// where [`Self::scaled_to`] (GroCo's convention) is off by `0.5·(1 − W'/W)` pixels.
    pub fn resized_pixel_area(&self, width: usize, height: usize) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Self {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        }
    }

    /// Intrinsics of the crop whose top-left pixel is `(x0, y0)` of this image.
    pub fn cropped(&self, x0: usize, y0: usize, width: usize, height: usize) -> Self {
        Self { cx: self.cx - x0 as f64, cy: self.cy - y0 as f64, width, height, ..*self }
    }

    /// Intrinsics after a horizontal image flip, GroCo's convention `c_x ← W − c_x`.
    pub fn flipped_horizontally(&self) -> Self {
        Self { cx: self.width as f64 - self.cx, ..*self }
    }

    /// Intrinsics after a horizontal image flip `out(u, v) = in(W − 1 − u, v)`, exactly:
    /// `c_x ← W − 1 − c_x` (pixel centres at integer coordinates).
    pub fn flipped_horizontally_exact(&self) -> Self {
        Self { cx: self.width as f64 - 1.0 - self.cx, ..*self }
    }

    /// Network-size intrinsics of an image resized to `width`×`height` (see [`PixelAlignment`]).
    pub fn resized(&self, width: usize, height: usize, alignment: PixelAlignment) -> Self {
        match alignment {
            PixelAlignment::Groco => self.scaled_to(width, height),
            PixelAlignment::Exact => self.resized_pixel_area(width, height),
        }
    }

    /// Intrinsics of the mirrored image (see [`PixelAlignment`]).
    pub fn flipped(&self, alignment: PixelAlignment) -> Self {
        match alignment {
            PixelAlignment::Groco => self.flipped_horizontally(),
            PixelAlignment::Exact => self.flipped_horizontally_exact(),
        }
    }

    /// Unit-depth viewing ray `K⁻¹·[u, v, 1]ᵀ` (z = 1) of pixel `(u, v)`.
    #[inline]
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Pixel of a camera-frame point (must have z > 0).
    #[inline]
    pub fn project(&self, p: &Vector3<f64>) -> (f64, f64) {
        (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }
}

/// How the network-size intrinsics follow the antialiased (pixel-area) resize and the mirror
/// that make the network's images.
///
/// `Groco` is GroCo's / Monodepth2's convention: rows of K scaled by `W'/W`, `H'/H` and a flip
/// `c_x ← W − c_x`. Against the resize actually applied it is off by `0.5·(1 − H'/H)` rows
/// (0.24 px at KITTI's 375 → 192), which puts the ground prior's horizon that much too low and the
/// prior on the road ~1 % too far (measured by groco-synth's `pixel_alignment.rs`:
/// docs/verification.md). `Exact` uses the resize's own counterpart
/// ([`Intrinsics::resized_pixel_area`]) and `c_x ← W − 1 − c_x`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelAlignment {
    /// GroCo's released code (parity with its priors and numbers).
    #[default]
    Groco,
    /// The exact counterpart of the image resize and flip.
    Exact,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitti() -> Intrinsics {
        Intrinsics::new(721.5377, 721.5377, 609.5593, 172.854, 1242, 375).unwrap()
    }

    #[test]
    fn pixel_area_resize_maps_each_point_to_the_resized_pixel() {
        let k = kitti();
        let r = k.resized_pixel_area(192, 64);
        let (sx, sy) = (192.0 / 1242.0, 64.0 / 375.0);
        for p in [Vector3::new(1.0, 0.5, 8.0), Vector3::new(-3.0, 1.6, 4.0), Vector3::new(10.0, -2.0, 50.0)] {
            let (u, v) = k.project(&p);
            let (u2, v2) = r.project(&p);
            assert!((u2 - ((u + 0.5) * sx - 0.5)).abs() < 1e-9 && (v2 - ((v + 0.5) * sy - 0.5)).abs() < 1e-9);
        }
        // The same size is the identity; GroCo's scaling differs by 0.5·(1 − s) pixels.
        assert_eq!(k.resized_pixel_area(1242, 375), k);
        assert!((k.scaled_to(192, 64).cy - r.cy - 0.5 * (1.0 - sy)).abs() < 1e-9);
    }

    #[test]
    fn inverse_is_inverse() {
        let k = kitti();
        let i = k.matrix() * k.inverse_matrix();
        assert!((i - Matrix3::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn project_backproject_round_trip() {
        let k = kitti();
        for &(u, v, d) in &[(0.0, 0.0, 1.0), (1241.0, 374.0, 80.0), (600.3, 170.7, 5.5)] {
            let p = k.ray(u, v) * d;
            let (u2, v2) = k.project(&p);
            assert!((u2 - u).abs() < 1e-9 && (v2 - v).abs() < 1e-9 && (p.z - d).abs() < 1e-12);
        }
    }

    #[test]
    fn scale_crop_flip_round_trips_and_known_values() {
        let k = kitti();
        let s = k.scaled_to(640, 192);
        assert!((s.fx - 721.5377 * 640.0 / 1242.0).abs() < 1e-12);
        assert!((s.cy - 172.854 * 192.0 / 375.0).abs() < 1e-12);
        let back = s.scaled_to(1242, 375);
        assert!((back.fx - k.fx).abs() < 1e-9 && (back.cx - k.cx).abs() < 1e-9 && (back.cy - k.cy).abs() < 1e-9);
        assert_eq!(k.flipped_horizontally().cx, 1242.0 - 609.5593);
        assert_eq!(k.flipped_horizontally().flipped_horizontally(), k);
        let c = k.cropped(10, 20, 1000, 300);
        assert_eq!((c.cx, c.cy, c.width, c.height), (599.5593, 152.854, 1000, 300));
        // A pixel keeps its ray through a crop.
        let r0 = k.ray(500.0, 100.0);
        let r1 = c.ray(490.0, 80.0);
        assert!((r0 - r1).norm() < 1e-12);
    }

    #[test]
    fn invalid_intrinsics_are_rejected() {
        assert!(Intrinsics::new(0.0, 1.0, 0.0, 0.0, 10, 10).unwrap_err().to_string().contains("fx"));
        assert!(Intrinsics::new(1.0, -2.0, 0.0, 0.0, 10, 10).unwrap_err().to_string().contains("fy"));
        assert!(Intrinsics::new(1.0, 1.0, f64::NAN, 0.0, 10, 10).is_err());
        assert!(Intrinsics::new(1.0, 1.0, 0.0, 0.0, 0, 10).is_err());
    }
}
