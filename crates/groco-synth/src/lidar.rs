//! A simulated spinning LiDAR (HDL-64-like: 64 beams, elevations +2°..−24.8°, 0.09° azimuth,
//! 120 m), ray-cast in the synthetic world; points in the Velodyne frame (x forward, y left, z up).

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

use crate::world::Drive;

/// Beam layout and range of the simulated LiDAR.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LidarSpec {
    pub beams: usize,
    pub elevation_top_deg: f64,
    pub elevation_bottom_deg: f64,
    pub azimuth_step_deg: f64,
    pub max_range_m: f64,
}

impl Default for LidarSpec {
    fn default() -> Self {
        Self {
            beams: 64,
            elevation_top_deg: 2.0,
            elevation_bottom_deg: -24.8,
            azimuth_step_deg: 0.09,
            max_range_m: 120.0,
        }
    }
}

impl LidarSpec {
    /// Elevation of beam `b` (0 = top), evenly spaced.
    pub fn elevation_deg(&self, b: usize) -> f64 {
        if self.beams <= 1 {
            return self.elevation_top_deg;
        }
        self.elevation_top_deg
            + (self.elevation_bottom_deg - self.elevation_top_deg) * b as f64 / (self.beams - 1) as f64
    }

    pub fn columns(&self) -> usize {
        (360.0 / self.azimuth_step_deg).round() as usize
    }
}

/// One full revolution at `frame` from the LiDAR pose `world_from_velodyne`: `[x, y, z, reflectance]`
/// per return (float32, KITTI `.bin` layout), ordered by azimuth column then beam. Reflectance is the
/// surface's grey level in [0, 1].
pub fn scan(drive: &Drive, frame: usize, world_from_velodyne: &Isometry3<f64>, spec: &LidarSpec) -> Vec<[f32; 4]> {
    let columns = spec.columns();
    let origin: Point3<f64> = world_from_velodyne.transform_point(&Point3::origin());
    let footprint = spec.azimuth_step_deg.to_radians();
    let elevations: Vec<(f64, f64)> = (0..spec.beams).map(|b| spec.elevation_deg(b).to_radians().sin_cos()).collect();
    let per_column: Vec<Vec<[f32; 4]>> = (0..columns)
        .into_par_iter()
        .map(|c| {
            // Spin from behind (azimuth −180°) counter-clockwise, as a Velodyne scan is stored.
            let (sa, ca) = (-std::f64::consts::PI + c as f64 * spec.azimuth_step_deg.to_radians()).sin_cos();
            let mut out = Vec::with_capacity(spec.beams);
            for &(se, ce) in &elevations {
                let dir_v = Vector3::new(ce * ca, ce * sa, se);
                let dir_w = world_from_velodyne.transform_vector(&dir_v);
                if let Some(hit) = drive.cast(frame, &origin, &dir_w, footprint, spec.max_range_m) {
                    let p = dir_v * hit.t;
                    let grey = (hit.rgb[0] + hit.rgb[1] + hit.rgb[2]) / 3.0;
                    out.push([p.x as f32, p.y as f32, p.z as f32, grey.clamp(0.0, 1.0)]);
                }
            }
            out
        })
        .collect();
    per_column.into_iter().flatten().collect()
}

/// KITTI `.bin` bytes of a scan (little-endian float32 x, y, z, r).
pub fn encode_bin(points: &[[f32; 4]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 16);
    for p in points {
        for x in p {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    out
}
