//! Ray primitives: yaw-oriented boxes (local frame x along the yaw direction, y to its left,
//! z up), local axis-aligned boxes (slab test) and vertical cylinders.

/// A ray in some frame: origin, unit direction, precomputed reciprocal direction.
use super::texture::{pmax, pmin};
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub o: [f64; 3],
    pub d: [f64; 3],
    pub inv: [f64; 3],
}

impl Ray {
    #[cfg_attr(not(test), allow(dead_code))]
    #[inline]
    pub fn new(o: [f64; 3], d: [f64; 3]) -> Self {
        Self { o, d, inv: [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]] }
    }

    /// A world-frame ray: only the vertical reciprocal is needed (object tests use local rays,
    /// which share it since yaw frames keep z).
    #[inline]
    pub fn world(o: [f64; 3], d: [f64; 3]) -> Self {
        Self { o, d, inv: [f64::NAN, f64::NAN, 1.0 / d[2]] }
    }

    #[inline]
    pub fn at(&self, t: f64) -> [f64; 3] {
        [self.o[0] + t * self.d[0], self.o[1] + t * self.d[1], self.o[2] + t * self.d[2]]
    }
}

/// A horizontal frame: origin `(cx, cy)` on the ground, yaw `(c, s)` = (cos, sin).
#[derive(Clone, Copy, Debug)]
pub struct Frame2 {
    pub cx: f64,
    pub cy: f64,
    pub c: f64,
    pub s: f64,
}

impl Frame2 {
    pub fn new(cx: f64, cy: f64, yaw: f64) -> Self {
        let (s, c) = yaw.sin_cos();
        Self { cx, cy, c, s }
    }

    /// A world point's horizontal coordinates in this frame (the arithmetic of [`Frame2::local_ray`]).
    #[inline]
    pub fn local_xy(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.cx, y - self.cy);
        (self.c * dx + self.s * dy, -self.s * dx + self.c * dy)
    }

    /// The world ray in this frame's local coordinates.
    #[inline]
    pub fn local_ray(&self, r: &Ray) -> Ray {
        let (dx, dy) = (r.o[0] - self.cx, r.o[1] - self.cy);
        let o = [self.c * dx + self.s * dy, -self.s * dx + self.c * dy, r.o[2]];
        let d = [self.c * r.d[0] + self.s * r.d[1], -self.s * r.d[0] + self.c * r.d[1], r.d[2]];
        Ray { o, d, inv: [1.0 / d[0], 1.0 / d[1], r.inv[2]] }
    }

    /// The world ray in local coordinates without the reciprocal direction (for shading).
    #[inline]
    pub fn local_od(&self, r: &Ray) -> Ray {
        let (dx, dy) = (r.o[0] - self.cx, r.o[1] - self.cy);
        let o = [self.c * dx + self.s * dy, -self.s * dx + self.c * dy, r.o[2]];
        let d = [self.c * r.d[0] + self.s * r.d[1], -self.s * r.d[0] + self.c * r.d[1], r.d[2]];
        Ray { o, d, inv: [f64::NAN, f64::NAN, r.inv[2]] }
    }

    /// A local direction in world coordinates.
    #[inline]
    pub fn world_dir(&self, v: [f64; 3]) -> [f64; 3] {
        [self.c * v[0] - self.s * v[1], self.s * v[0] + self.c * v[1], v[2]]
    }

    /// A local point in world coordinates.
    #[inline]
    pub fn world_point(&self, x: f64, y: f64) -> (f64, f64) {
        (self.cx + self.c * x - self.s * y, self.cy + self.s * x + self.c * y)
    }
}

/// Local axis-aligned box.
#[derive(Clone, Copy, Debug)]
pub struct Aabb {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
}

impl Aabb {
    pub fn new(lo: [f64; 3], hi: [f64; 3]) -> Self {
        Self { lo, hi }
    }

    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            lo: [pmin(self.lo[0], o.lo[0]), pmin(self.lo[1], o.lo[1]), pmin(self.lo[2], o.lo[2])],
            hi: [pmax(self.hi[0], o.hi[0]), pmax(self.hi[1], o.hi[1]), pmax(self.hi[2], o.hi[2])],
        }
    }

    /// Entry distance in `(tmin, tmax)` and the entry face (`axis·2 + (normal > 0)`), by the
    /// branch-free slab method. Rays starting inside give no hit.
    #[inline]
    pub fn hit(&self, r: &Ray, tmin: f64, tmax: f64) -> Option<(f64, u8)> {
        let slab = |a: usize| {
            let lo = (self.lo[a] - r.o[a]) * r.inv[a];
            let hi = (self.hi[a] - r.o[a]) * r.inv[a];
            (pmin(lo, hi), pmax(lo, hi))
        };
        let (nx, fx) = slab(0);
        let (ny, fy) = slab(1);
        let (nz, fz) = slab(2);
        let t0 = pmax(pmax(nx, ny), nz);
        let t1 = pmin(pmin(fx, fy), fz);
        if t0 <= t1 && t0 > tmin && t0 < tmax {
            let a = if t0 == nx {
                0
            } else if t0 == ny {
                1
            } else {
                2
            };
            // Entering through the low face when moving up the axis (its normal points down it).
            Some((t0, 2 * a as u8 + (r.d[a] < 0.0) as u8))
        } else {
            None
        }
    }
}

/// [`Aabb::hit`] of the box whose bounds relative to the ray's origin are `lo`, `hi`
/// (`box.lo − r.o`, `box.hi − r.o`, precomputed when many rays share the origin), on a ray whose
/// direction `d` (with reciprocal `inv`) is `n` times the unit direction: the entry parameter is
/// scaled by `n` into a distance before the `(tmin, tmax)` test.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn slab_hit_scaled(
    lo: &[f64; 3],
    hi: &[f64; 3],
    d: &[f64; 3],
    inv: &[f64; 3],
    n: f64,
    tmin: f64,
    tmax: f64,
) -> Option<(f64, u8)> {
    let slab = |a: usize| {
        let l = lo[a] * inv[a];
        let h = hi[a] * inv[a];
        (pmin(l, h), pmax(l, h))
    };
    let (nx, fx) = slab(0);
    let (ny, fy) = slab(1);
    let (nz, fz) = slab(2);
    let s0 = pmax(pmax(nx, ny), nz);
    let s1 = pmin(pmin(fx, fy), fz);
    let t0 = s0 * n;
    if s0 <= s1 && t0 > tmin && t0 < tmax {
        let a = if s0 == nx {
            0
        } else if s0 == ny {
            1
        } else {
            2
        };
        // Entering through the low face when moving up the axis (its normal points down it).
        Some((t0, 2 * a as u8 + (d[a] < 0.0) as u8))
    } else {
        None
    }
}

impl Aabb {
    /// The parameter interval `[t0, t1]` in which the ray is inside the box, if it meets it.
    #[inline]
    pub fn span(&self, r: &Ray) -> Option<(f64, f64)> {
        let slab = |a: usize| {
            let lo = (self.lo[a] - r.o[a]) * r.inv[a];
            let hi = (self.hi[a] - r.o[a]) * r.inv[a];
            (pmin(lo, hi), pmax(lo, hi))
        };
        let (nx, fx) = slab(0);
        let (ny, fy) = slab(1);
        let (nz, fz) = slab(2);
        let t0 = pmax(pmax(nx, ny), nz);
        let t1 = pmin(pmin(fx, fy), fz);
        (t0 <= t1).then_some((t0, t1))
    }
}

/// Outward unit normal of a box face `axis·2 + (normal > 0)`, local coordinates.
#[inline]
pub fn face_normal(face: u8) -> [f64; 3] {
    let mut n = [0.0; 3];
    n[(face >> 1) as usize] = if face & 1 == 1 { 1.0 } else { -1.0 };
    n
}

#[allow(clippy::too_many_arguments)]
/// Vertical cylinder `(x − cx)² + (y − cy)² ≤ r²`, `z ∈ [z0, z1]`: entry distance and whether the
/// top cap was hit.
#[inline]
pub fn cylinder_hit(
    r: &Ray,
    cx: f64,
    cy: f64,
    rad: f64,
    z0: f64,
    z1: f64,
    tmin: f64,
    tmax: f64,
) -> Option<(f64, bool)> {
    let (ox, oy) = (r.o[0] - cx, r.o[1] - cy);
    let a = r.d[0] * r.d[0] + r.d[1] * r.d[1];
    let mut best: Option<(f64, bool)> = None;
    if a > 1e-18 {
        let b = ox * r.d[0] + oy * r.d[1];
        let c = ox * ox + oy * oy - rad * rad;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / a;
        if t > tmin && t < tmax {
            let z = r.o[2] + t * r.d[2];
            if z >= z0 && z <= z1 {
                best = Some((t, false));
            }
        }
    }
    // Top cap (seen from above).
    if r.d[2] < 0.0 && r.o[2] > z1 {
        let t = (z1 - r.o[2]) * r.inv[2];
        if t > tmin && t < tmax && !best.is_some_and(|(bt, _)| t >= bt) {
            let (x, y) = (ox + t * r.d[0], oy + t * r.d[1]);
            if x * x + y * y <= rad * rad {
                best = Some((t, true));
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_entry_and_faces() {
        let b = Aabb::new([-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]);
        let r = Ray::new([-5.0, 0.0, 1.0], [1.0, 0.0, 0.0]);
        let (t, f) = b.hit(&r, 0.0, 100.0).unwrap();
        assert!((t - 4.0).abs() < 1e-12 && f == 0 && face_normal(f) == [-1.0, 0.0, 0.0]);
        let r = Ray::new([0.0, 0.0, 5.0], [0.0, 0.0, -1.0]);
        let (t, f) = b.hit(&r, 0.0, 100.0).unwrap();
        assert!((t - 3.0).abs() < 1e-12 && f == 5);
        assert!(b.hit(&Ray::new([-5.0, 3.0, 1.0], [1.0, 0.0, 0.0]), 0.0, 100.0).is_none());
        assert!(b.hit(&r, 0.0, 2.0).is_none());
        // Oriented frame round trip.
        let fr = Frame2::new(10.0, 5.0, 0.7);
        let (x, y) = fr.world_point(1.0, 2.0);
        let lr = fr.local_ray(&Ray::new([x, y, 0.0], [1.0, 0.0, 0.0]));
        assert!((lr.o[0] - 1.0).abs() < 1e-12 && (lr.o[1] - 2.0).abs() < 1e-12);
        let w = fr.world_dir(lr.d);
        assert!((w[0] - 1.0).abs() < 1e-12 && w[1].abs() < 1e-12);
    }

    #[test]
    fn cylinder_side_and_cap() {
        let r = Ray::new([-5.0, 0.0, 1.0], [1.0, 0.0, 0.0]);
        let (t, cap) = cylinder_hit(&r, 0.0, 0.0, 0.5, 0.0, 3.0, 0.0, 100.0).unwrap();
        assert!((t - 4.5).abs() < 1e-12 && !cap);
        let r = Ray::new([0.1, 0.0, 5.0], [0.0, 0.0, -1.0]);
        let (t, cap) = cylinder_hit(&r, 0.0, 0.0, 0.5, 0.0, 3.0, 0.0, 100.0).unwrap();
        assert!((t - 2.0).abs() < 1e-12 && cap);
        assert!(
            cylinder_hit(&Ray::new([-5.0, 0.0, 4.0], [1.0, 0.0, 0.0]), 0.0, 0.0, 0.5, 0.0, 3.0, 0.0, 100.0).is_none()
        );
    }
}
