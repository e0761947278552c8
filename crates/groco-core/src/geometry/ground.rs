//! The GroCo ground-depth prior G: for every pixel, the depth (metres, along the optical axis) at
//! which its viewing ray meets the flat ground, 0 where the ray does not hit the ground (paper §3.1, Eq. 2).

use nalgebra::{Matrix3, Matrix4};
use rayon::prelude::*;

use crate::geometry::depth_map::DepthMap;
use crate::geometry::{GroundPlane, Intrinsics};

/// GroCo's plane offset: the ground is `z_velo = −1.65 m`, i.e. 1.65 m below the LiDAR origin.
pub const GROCO_GROUND_OFFSET_BELOW_LIDAR_M: f64 = 1.65;
/// The depth beyond which GroCo zeroes the prior before using it (GroCo's `evaluate_depth.py`,
/// `--max_depth` default).
pub const GROCO_MAX_DEPTH_M: f64 = 100.0;
/// Expected pathway width of the τ rule: two 2.75 m lanes.
pub const PATHWAY_WIDTH_M: f64 = 5.5;

/// Post-processing of a computed prior.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GroundOptions {
    /// Values above this depth are set to 0 ("no ground"), as GroCo does with 100 m.
    pub max_depth_m: Option<f64>,
    /// Mirror the prior left-right after computing it in the unflipped geometry.
    pub flip: bool,
}

/// The per-pixel linear form whose evaluation gives the prior:
/// `G(u, v) = numerator / (a·u + b·v + c)`, valid where the result is finite and positive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundForm {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub numerator: f64,
}

impl GroundForm {
    /// Evaluates the form over a `width`×`height` pixel grid into a float32 map.
    pub fn render(&self, width: usize, height: usize) -> DepthMap {
        let mut data = vec![0f32; width * height];
        if width == 0 {
            return DepthMap::from_vec(width, height, data);
        }
        let f = *self;
        // The per-pixel arithmetic runs in f32 (4–8 lanes), from row and column terms computed in
        // f64; the relative error stays below 1e-6 wherever G ≤ 100 m (tested against f64).
        let au: Vec<f32> = (0..width).map(|u| (f.a * u as f64) as f32).collect();
        let num = f.numerator as f32;
        let render_rows = |v0: usize, rows: &mut [f32]| {
            for (dv, row) in rows.chunks_mut(width).enumerate() {
                let base = (f.b * (v0 + dv) as f64 + f.c) as f32;
                for (out, au) in row.iter_mut().zip(&au) {
                    // Branch-free so that it vectorises: a ray pointing away from the plane gives
                    // g ≤ 0, den = 0 gives ±inf or NaN; both selects below reject them (NaN fails
                    // `g > 0`).
                    let g = num / (au + base);
                    let g = if g > 0.0 { g } else { 0.0 };
                    *out = if g < f32::INFINITY { g } else { 0.0 };
                }
            }
        };
        // Parallel only where the work pays for the threads (≥ 128k pixels per task).
        let rows_per_task = (131_072 / width).max(1);
        if height > rows_per_task {
            data.par_chunks_mut(width * rows_per_task)
                .enumerate()
                .for_each(|(t, rows)| render_rows(t * rows_per_task, rows));
        } else {
            render_rows(0, &mut data);
        }
        DepthMap::from_vec(width, height, data)
    }

    /// The depth at one pixel (0 when the ray misses the ground).
    pub fn at(&self, u: f64, v: f64) -> f64 {
        let den = self.a * u + self.b * v + self.c;
        let g = if den != 0.0 { self.numerator / den } else { 0.0 };
        if g > 0.0 && g.is_finite() {
            g
        } else {
            0.0
        }
    }
}

/// GroCo/KITTI mode (docs/conventions.md), exactly as GroCo's `get_ground`: with `A0 = M⁻¹` the
/// image→velodyne map of the full-resolution camera (`KittiCalib::velo_from_image`), the native
/// intrinsics `k_native` (from `P_rect_02`), the network-pixel intrinsics `k_net` (unflipped) and
/// the rotation `r` of the network camera (`X_orig = r·X_rot`, identity without augmentation):
/// `S = K_native·r·K_net⁻¹`, `A = A0·S`, `h_c = A[2,3] + offset`, `G = −h_c / (A[2,0]u + A[2,1]v + A[2,2])`.
pub fn groco_ground_form(
    velo_from_image: &Matrix4<f64>,
    k_native: &Intrinsics,
    k_net: &Intrinsics,
    r: &Matrix3<f64>,
    offset_below_lidar_m: f64,
) -> GroundForm {
    let s3 = k_native.matrix() * r * k_net.inverse_matrix();
    let mut s = Matrix4::identity();
    s.fixed_view_mut::<3, 3>(0, 0).copy_from(&s3);
    let a = velo_from_image * s;
    let h_c = a[(2, 3)] + offset_below_lidar_m;
    GroundForm { a: a[(2, 0)], b: a[(2, 1)], c: a[(2, 2)], numerator: -h_c }
}

/// GroCo's camera-height term `h_c = A0[2,3] + offset`: the height of the camera centre above the
/// plane `z_velo = −offset` (≈ 1.578 m on KITTI 2011_09_26).
pub fn groco_camera_height(velo_from_image: &Matrix4<f64>, offset_below_lidar_m: f64) -> f64 {
    velo_from_image[(2, 3)] + offset_below_lidar_m
}

/// Camera mode: the prior of a camera with intrinsics `k_net` rotated by `r` (`X_orig = r·X_rot`)
/// relative to a camera that sees the ground `plane`: `G = h / (n'·K⁻¹[u, v, 1])`, `n' = rᵀn`.
pub fn plane_ground_form(plane: &GroundPlane, k_net: &Intrinsics, r: &Matrix3<f64>) -> GroundForm {
    let n = plane.in_rotated_camera(r).normal_cam;
    // n·K⁻¹[u,v,1] = n.x/fx·u + n.y/fy·v + (n.z − n.x·cx/fx − n.y·cy/fy)
    GroundForm {
        a: n.x / k_net.fx,
        b: n.y / k_net.fy,
        c: n.z - n.x * k_net.cx / k_net.fx - n.y * k_net.cy / k_net.fy,
        numerator: plane.height_m,
    }
}

/// Renders a prior at `k_net`'s size and applies the options (max-depth zeroing, then flip).
pub fn ground_prior(form: &GroundForm, k_net: &Intrinsics, opts: &GroundOptions) -> DepthMap {
    let mut g = form.render(k_net.width, k_net.height);
    if let Some(max) = opts.max_depth_m {
        zero_beyond(&mut g, max);
    }
    if opts.flip {
        g = g.flipped_horizontally();
    }
    g
}

/// Sets every value `> max_depth_m` to 0 (GroCo zeroes, it does not clamp).
pub fn zero_beyond(map: &mut DepthMap, max_depth_m: f64) {
    for d in &mut map.data_m {
        if *d as f64 > max_depth_m {
            *d = 0.0;
        }
    }
}

/// GroCo's 8-bit encoding of a prior, as in its released `example/ground.png`:
/// `floor(G'/max·255)` with `G' = G` zeroed above `max`.
pub fn ground_to_u8(map: &DepthMap, max_depth_m: f64) -> Vec<u8> {
    map.data_m
        .iter()
        .map(|&g| {
            let g = g as f64;
            if g > 0.0 && g <= max_depth_m {
                (g / max_depth_m * 255.0).floor() as u8
            } else {
                0
            }
        })
        .collect()
}

/// τ rule (paper §3.2): the expected proportion of ground pixels, `τ = P_w·H / (4·h·W)`.
pub fn tau_rule(pathway_width_m: f64, camera_height_m: f64, height_px: usize, width_px: usize) -> f64 {
    pathway_width_m * height_px as f64 / (4.0 * camera_height_m * width_px as f64)
}

/// The first row (from the top) containing a positive prior value, if any.
pub fn horizon_row(map: &DepthMap) -> Option<usize> {
    (0..map.height).find(|&v| (0..map.width).any(|u| map.get(u, v) > 0.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{CameraMount, Rotation};
    use nalgebra::Vector3;

    fn k() -> Intrinsics {
        Intrinsics::new(400.0, 400.0, 320.0, 96.0, 640, 192).unwrap()
    }

    #[test]
    fn level_camera_closed_form() {
        // Level camera at h: the ray of row v hits the ground at depth h·fy/(v − cy).
        let plane = CameraMount::Angles { height_m: 1.5, pitch_deg: 0.0, roll_deg: 0.0 }.ground_plane().unwrap();
        let g = ground_prior(&plane_ground_form(&plane, &k(), &Matrix3::identity()), &k(), &GroundOptions::default());
        for v in [97usize, 120, 191] {
            let expect = 1.5 * 400.0 / (v as f64 - 96.0);
            for u in [0usize, 300, 639] {
                assert!((g.get(u, v) as f64 - expect).abs() < 1e-5 * expect, "v={v}");
            }
        }
        // At and above the principal row there is no ground.
        assert!((0..=96).all(|v| g.get(10, v) == 0.0));
        assert_eq!(horizon_row(&g), Some(97));
    }

    #[test]
    fn pitch_moves_horizon_and_rotation_equals_mount() {
        // A camera pitched up by 3 degrees: horizon at cy + fy·tan(3°).
        let up = CameraMount::Angles { height_m: 2.2, pitch_deg: 3.0, roll_deg: 0.0 }.ground_plane().unwrap();
        let f = plane_ground_form(&up, &k(), &Matrix3::identity());
        let horizon = 96.0 + 400.0 * 3f64.to_radians().tan();
        assert_eq!(f.at(100.0, horizon - 0.01), 0.0);
        assert!(f.at(100.0, horizon + 0.01) > 1000.0);
        // The same prior from a level mount and a +3° pitch rotation of the network camera.
        let level = CameraMount::Angles { height_m: 2.2, pitch_deg: 0.0, roll_deg: 0.0 }.ground_plane().unwrap();
        let rot = Rotation::new(3.0, 0.0, 0.0).matrix();
        let f2 = plane_ground_form(&level, &k(), &rot);
        for &(u, v) in &[(0.0, 191.0), (320.0, 150.0), (600.0, 120.0)] {
            assert!((f.at(u, v) - f2.at(u, v)).abs() < 1e-9 * f.at(u, v));
        }
    }

    #[test]
    fn depth_lies_on_plane() {
        let plane = CameraMount::Angles { height_m: 1.7, pitch_deg: -2.0, roll_deg: 4.0 }.ground_plane().unwrap();
        let f = plane_ground_form(&plane, &k(), &Matrix3::identity());
        for &(u, v) in &[(10.0, 180.0), (500.0, 140.0), (320.0, 110.0)] {
            let d = f.at(u, v);
            assert!(d > 0.0);
            let x = k().ray(u, v) * d;
            assert!((plane.normal_cam.dot(&x) - 1.7).abs() < 1e-9);
        }
    }

    #[test]
    fn options_and_encoding() {
        let plane = GroundPlane::new(Vector3::new(0.0, 1.0, 0.0), 1.65).unwrap();
        let kk = Intrinsics::new(400.0, 400.0, 300.0, 96.0, 640, 192).unwrap();
        let f = plane_ground_form(&plane, &kk, &Matrix3::identity());
        let g = ground_prior(&f, &kk, &GroundOptions { max_depth_m: Some(20.0), flip: false });
        assert!(g.data_m.iter().all(|&x| x <= 20.0));
        assert!(g.get(0, 191) > 0.0);
        assert_eq!(g.get(0, 100), 0.0); // 1.65·400/4 = 165 m > 20 m: zeroed
        let gf = ground_prior(&f, &kk, &GroundOptions { max_depth_m: Some(20.0), flip: true });
        assert_eq!(gf, g.flipped_horizontally());
        let enc = ground_to_u8(&DepthMap::from_vec(4, 1, vec![0.0, 50.0, 99.9, 100.5]), 100.0);
        assert_eq!(enc, vec![0, 127, 254, 0]);
    }

    #[test]
    fn render_matches_f64_evaluation() {
        let plane = CameraMount::Angles { height_m: 1.6, pitch_deg: 1.5, roll_deg: -2.0 }.ground_plane().unwrap();
        let kk = Intrinsics::new(721.5, 721.5, 609.6, 172.9, 1242, 375).unwrap();
        let f = plane_ground_form(&plane, &kk, &Matrix3::identity());
        let g = f.render(1242, 375);
        let mut worst = 0f64;
        for v in 0..375 {
            for u in 0..1242 {
                let exact = f.at(u as f64, v as f64);
                let ours = g.get(u, v) as f64;
                if exact > 0.0 && exact <= 100.0 {
                    worst = worst.max((ours - exact).abs() / exact);
                } else if exact > 100.0 {
                    assert!(ours > 50.0, "({u},{v}): {ours} vs {exact}");
                } else {
                    assert_eq!(ours, 0.0);
                }
            }
        }
        assert!(worst < 1e-6, "worst relative error {worst}");
    }

    #[test]
    fn tau_rule_kitti() {
        assert!((tau_rule(PATHWAY_WIDTH_M, 1.65, 192, 640) - 0.25).abs() < 1e-12);
        assert!((tau_rule(PATHWAY_WIDTH_M, 1.65, 192, 320) - 0.5).abs() < 1e-12);
    }
}
