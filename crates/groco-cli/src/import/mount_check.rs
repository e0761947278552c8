//! Whether a mount makes sense for the imported camera (the horizon crosses the image, enough
//! ground is visible), and `mount_check.png`: a frame with the ground prior's iso-depth lines and
//! its horizon drawn over it, so that a wrong height or pitch shows before training.

use anyhow::{bail, Result};
use groco_core::geometry::ground::{GroundForm, GROCO_MAX_DEPTH_M};
use groco_core::geometry::{Camera, Rgb8};
use nalgebra::Matrix3;

/// The least fraction of the image the ground (within [`GROCO_MAX_DEPTH_M`]) must cover.
pub const MIN_GROUND_FRACTION: f64 = 0.05;

/// The iso-depth lines of `mount_check.png`: depth (m), colour, colour name.
pub const ISO_LINES: [(f64, [u8; 3], &str); 4] = [
    (5.0, [255, 0, 0], "red"),
    (10.0, [255, 140, 0], "orange"),
    (20.0, [255, 255, 0], "yellow"),
    (40.0, [0, 255, 0], "green"),
];
/// The horizon's colour and its name.
pub const HORIZON: ([u8; 3], &str) = ([0, 255, 255], "cyan");

/// What the mount gives on the imported camera's images.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct GroundStats {
    /// The horizon's row at the centre column (may lie outside `0..height`).
    pub horizon_row: f64,
    /// Fraction of the pixels whose ray meets the ground within 100 m.
    pub ground_fraction: f64,
}

/// The prior's form at the camera's own intrinsics: `G(u, v) = numerator / (a·u + b·v + c)`.
fn form(camera: &Camera) -> GroundForm {
    camera.ground_form(&camera.intrinsics, &Matrix3::identity())
}

/// Checks the mount on `camera` (intrinsics of the written frames): refuses a horizon that does
/// not cross the image and a ground covering less than [`MIN_GROUND_FRACTION`]; `what` names the mount.
pub fn check_ground(camera: &Camera, what: &str) -> Result<GroundStats> {
    let k = &camera.intrinsics;
    let f = form(camera);
    let (w, h) = (k.width as f64, k.height as f64);
    let den = |u: f64, v: f64| f.a * u + f.b * v + f.c;
    let centre = (w - 1.0) / 2.0;
    let horizon_row = if f.b != 0.0 { -(f.a * centre + f.c) / f.b } else { f64::NAN };
    let corners = [den(0.0, 0.0), den(w - 1.0, 0.0), den(0.0, h - 1.0), den(w - 1.0, h - 1.0)];
    let row = |r: f64| if r.is_finite() { format!("{r:.1}") } else { "undefined".into() };
    if corners.iter().all(|&d| d > 0.0) {
        bail!(
            "the mount from {what} puts the horizon above the image (row {} at the centre column of {}x{} frames): \
             every pixel would be ground; check the pitch (> 0 looks up) and the height",
            row(horizon_row),
            k.width,
            k.height
        );
    }
    if corners.iter().all(|&d| d <= 0.0) {
        bail!(
            "the mount from {what} puts the horizon below the image (row {} at the centre column of {}x{} frames): \
             no pixel sees the ground; check the pitch (> 0 looks up) and the roll",
            row(horizon_row),
            k.width,
            k.height
        );
    }
    let mut ground = 0usize;
    for v in 0..k.height {
        for u in 0..k.width {
            let g = f.at(u as f64, v as f64);
            if g > 0.0 && g <= GROCO_MAX_DEPTH_M {
                ground += 1;
            }
        }
    }
    let ground_fraction = ground as f64 / (k.width * k.height) as f64;
    if ground_fraction < MIN_GROUND_FRACTION {
        bail!(
            "the mount from {what} leaves almost no ground visible: {:.1} % of the {}x{} image sees the ground \
             within {GROCO_MAX_DEPTH_M} m (at least {} % needed; horizon at row {}): check the pitch (> 0 looks up), \
             the roll and the height",
            100.0 * ground_fraction,
            k.width,
            k.height,
            100.0 * MIN_GROUND_FRACTION,
            row(horizon_row)
        );
    }
    Ok(GroundStats { horizon_row, ground_fraction })
}

/// Sets a 2-px-wide dot at `(u, v)` (rounded) when inside the image.
fn dot(img: &mut Rgb8, u: f64, v: f64, colour: [u8; 3]) {
    let (w, h) = (img.width as i64, img.height as i64);
    let (u0, v0) = (u.round() as i64, v.round() as i64);
    for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
        let (x, y) = (u0 + du, v0 + dv);
        if (0..w).contains(&x) && (0..h).contains(&y) {
            let i = ((y * w + x) * 3) as usize;
            img.data[i..i + 3].copy_from_slice(&colour);
        }
    }
}

/// Draws the line `a·u + b·v + c = rhs` (sampled along both axes so that steep lines stay whole).
fn line(img: &mut Rgb8, f: &GroundForm, rhs: f64, colour: [u8; 3]) {
    let (w, h) = (img.width, img.height);
    if f.b.abs() > 1e-12 {
        for u in 0..w {
            let v = (rhs - f.c - f.a * u as f64) / f.b;
            dot(img, u as f64, v, colour);
        }
    }
    if f.a.abs() > 1e-12 {
        for v in 0..h {
            let u = (rhs - f.c - f.b * v as f64) / f.a;
            dot(img, u, v as f64, colour);
        }
    }
}

/// `frame` (of `camera`'s size) with the iso-depth lines of [`ISO_LINES`] and the horizon drawn.
pub fn draw(frame: &Rgb8, camera: &Camera) -> Rgb8 {
    let mut img = frame.clone();
    let f = form(camera);
    line(&mut img, &f, 0.0, HORIZON.0);
    for (depth, colour, _) in ISO_LINES {
        // G = numerator / den = depth  ⇔  den = numerator / depth.
        line(&mut img, &f, f.numerator / depth, colour);
    }
    img
}

/// The legend of `mount_check.png`, for messages and `import.json`.
pub fn legend() -> String {
    let mut parts: Vec<String> = ISO_LINES.iter().map(|(d, _, name)| format!("{d} m {name}")).collect();
    parts.push(format!("horizon {}", HORIZON.1));
    parts.join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use groco_core::geometry::CameraMount;
    use groco_core::Intrinsics;

    fn camera(pitch_deg: f64) -> Camera {
        let k = Intrinsics::new(200.0, 200.0, 159.5, 47.5, 320, 96).unwrap();
        let plane = CameraMount::Angles { height_m: 1.6, pitch_deg, roll_deg: 0.0 }.ground_plane().unwrap();
        Camera::with_plane(k, plane)
    }

    #[test]
    fn a_level_camera_passes_a_camera_looking_up_or_down_is_refused() {
        let s = check_ground(&camera(0.0), "flags").unwrap();
        assert!((s.horizon_row - 47.5).abs() < 1e-9 && s.ground_fraction > 0.4, "{s:?}");
        let e = check_ground(&camera(20.0), "flags").unwrap_err().to_string();
        assert!(e.contains("below the image") && e.contains("row"), "{e}");
        let e = check_ground(&camera(-20.0), "flags").unwrap_err().to_string();
        assert!(e.contains("above the image"), "{e}");
        // The horizon at row 93.7 of 96: almost no ground.
        let e = check_ground(&camera(13.0), "flags").unwrap_err().to_string();
        assert!(e.contains("almost no ground") && e.contains("%"), "{e}");
    }

    #[test]
    fn the_drawing_marks_the_horizon_and_the_iso_depth_rows() {
        let cam = camera(0.0);
        let img = draw(&Rgb8 { width: 320, height: 96, data: vec![0; 320 * 96 * 3] }, &cam);
        let at = |u: usize, v: usize| &img.data[(v * 320 + u) * 3..(v * 320 + u) * 3 + 3];
        // Horizon at 47.5 (drawn at rows 48, 49); 10 m at 47.5 + 200·1.6/10 = 79.5 (80, 81).
        assert_eq!(at(100, 48), HORIZON.0);
        assert_eq!(at(100, 80), ISO_LINES[1].1);
        assert_eq!(at(100, 20), [0, 0, 0]);
    }
}
