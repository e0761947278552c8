//! Light and weather of a drive, drawn from the style's [`LightStyle`]: the sun, the ambient (sky)
//! and direct light per channel, a slow per-frame brightness drift, the sky's gradient and clouds,
//! fog, and what sun shadows need (the casters).
//!
//! The original lighting's draws stay on stream 8, in their order and number (the sun's elevation
//! now from the style's range; the classic range is the original one); weather (overcast, fog,
//! dusk, light levels) is drawn from stream 26, so zero probabilities leave the classic look
//! bit-identical.
//!
//! Shadows: a point is lit when its ray towards the sun meets no object. The static objects that
//! can block that ray are found through a grid over the ground whose cells list the objects whose
//! shadow on the plane z = 0 touches them: the ray from a point `q` at height `z` is part of the
//! ray from the ground point `q − z·(sun_x, sun_y)/sun_z` under it, so only the objects listed at
//! that one cell can shadow `q` (one lookup, no traversal). Moving cars are culled per frame by a
//! bound of their ground shadow (a disc swept along the shadow). Every candidate is tested with
//! its own ray intersection ([`Object::intersect`], the movers' `intersect_local`), stopping at
//! the first hit, so every kind of object casts shadows.

use super::geom::{Frame2, Ray};
use super::objects::Object;
use super::rng::{Rng, Smooth};
use super::style::LightStyle;
use super::texture::{mix, pmax, pmin, scale, Rgb};
use super::{Drive, Mover};

/// The sky of a drive: horizon and zenith colours of the gradient and the cloud layer.
#[derive(Clone, Debug)]
pub struct Sky {
    pub horizon: Rgb,
    pub zenith: Rgb,
    /// Colour the clouds blend towards.
    pub cloud: Rgb,
    pub cloud_cover: f32,
    pub seed: u32,
}

/// Exponential fog: colour blends towards `colour` by `1 − e^(−sigma·t)` over a distance `t`.
#[derive(Clone, Debug)]
pub struct Fog {
    /// Extinction (1/m): 3 / visibility, so contrast falls to 5 % at the visibility distance.
    pub sigma_per_m: f32,
    pub colour: Rgb,
    /// Thickness of the fog layer (m): the sky at elevation e is seen through `thickness / sin e`.
    pub thickness_m: f32,
}

/// Lighting of a drive.
#[derive(Clone, Debug)]
pub struct Lighting {
    /// Unit vector towards the sun (world).
    pub sun: [f64; 3],
    /// Ambient (sky) light per channel; all that reaches a shadowed point.
    pub ambient: Rgb,
    /// Direct sunlight per channel (times the cosine of incidence).
    pub sun_rgb: Rgb,
    /// Per-frame brightness multiplier.
    pub illum: Vec<f32>,
    pub sky: Sky,
    pub fog: Option<Fog>,
    /// Sun shadows (none on overcast and foggy drives, or when the style has them off).
    pub shadows: Option<Shadows>,
}

/// Shadow rays start this far along the ray from the surface (m), so a surface does not shadow itself.
const SHADOW_T_MIN: f64 = 1e-4;
/// Shadows are cast at most this far (m, horizontally) from their object: a low sun's would
/// otherwise reach across the whole drive, for negligible darkening far away.
const MAX_SHADOW_M: f64 = 300.0;
/// Cell size of the caster grid (m).
const CASTER_CELL_M: f64 = 2.0;

/// What shadow rays need: the sun ray, the static casters per ground cell and the moving cars'
/// shadow bounds.
#[derive(Clone, Debug)]
pub struct Shadows {
    /// Unit direction towards the sun and its vertical reciprocal.
    dir: [f64; 3],
    inv_dz: f64,
    /// Horizontal offset per metre of height along the sun ray: `(sun_x, sun_y) / sun_z`.
    gx: f64,
    gy: f64,
    grid: CasterGrid,
    movers: Vec<MoverCaster>,
}

/// A static object that may shadow a cell: its index, its top (m), whether it is a building (a
/// convex box, which cannot shadow its own sunlit faces) and whether it certainly shadows every
/// ground point of the cell (a building whose ground shadow covers the cell).
#[derive(Clone, Copy, Debug)]
struct Caster {
    id: u32,
    ztop: f32,
    convex: bool,
    full: bool,
}

/// Uniform grid over the ground: `items[start[c]..start[c + 1]]` are the objects whose ground
/// shadow touches cell `c = iy·nx + ix` (lower corner `(x0 + ix·cell, y0 + iy·cell)`), those that
/// cover it first, then in object order.
#[derive(Clone, Debug)]
struct CasterGrid {
    x0: f64,
    y0: f64,
    inv_cell: f64,
    nx: usize,
    ny: usize,
    start: Vec<u32>,
    items: Vec<Caster>,
}

/// A moving car's ground shadow lies within `r` of the segment from its centre to centre + `v`
/// (and so in the box `[bx0, bx1] × [by0, by1]` around its centre).
#[derive(Clone, Copy, Debug)]
struct MoverCaster {
    bx0: f64,
    bx1: f64,
    by0: f64,
    by1: f64,
    r2: f64,
    /// Top of the car (m).
    h: f64,
    vx: f64,
    vy: f64,
    /// `1 / |v|²` (0 when the shadow has no length).
    inv_vv: f64,
}

impl Lighting {
    /// Whether shading needs more than the plain sun and ambient light (shadow rays or fog).
    #[inline(always)]
    pub fn effects(&self) -> bool {
        self.shadows.is_some() || self.fog.is_some()
    }

    /// The lighting of drive `seed` with `frames` frames for the given static objects and moving cars.
    pub fn generate(seed: u64, frames: usize, style: &LightStyle, objects: &[Object], movers: &[Mover]) -> Self {
        // The original draws (stream 8), in their order.
        let mut light = Rng::stream(seed, 8);
        let az = light.range(0.0, std::f64::consts::TAU);
        let (el_lo, el_hi) = style.sun_elevation_deg;
        let mut el = light.range(el_lo.to_radians(), el_hi.to_radians());
        let ill = Smooth::new(&mut light, 80.0, 300.0);
        let illum = (0..frames).map(|f| (1.0 + 0.035 * ill.eval(f as f64)) as f32).collect();
        let haze = light.range(0.0, 1.0) as f32;
        let mut cloud_cover = light.range(0.0, 0.8) as f32;
        let sky_seed = light.next_u64() as u32;

        // Weather (stream 26), always the same draws.
        let mut w = Rng::stream(seed, 26);
        let overcast = w.chance(style.overcast_prob);
        let foggy = w.chance(style.fog_prob);
        let dusk = w.chance(style.dusk_prob);
        let visibility = w.range(style.fog_visibility_m.0, style.fog_visibility_m.1);
        let dusk_el = w.range(3f64.to_radians(), 10f64.to_radians());
        let (j_amb, j_sun) = (w.range(-1.0, 1.0) as f32, w.range(-1.0, 1.0) as f32);
        // Fog comes with flat light (a stratus sky): no direct sun.
        let flat = overcast || foggy;
        let shadows = style.shadows && !flat;
        if dusk {
            el = dusk_el;
        }
        let sun = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];

        let mut sky = Sky {
            horizon: mix([0.80, 0.86, 0.93], [0.86, 0.87, 0.88], haze),
            zenith: mix([0.30, 0.50, 0.82], [0.52, 0.62, 0.76], haze),
            cloud: [0.93, 0.93, 0.95],
            cloud_cover,
            seed: sky_seed,
        };
        // The classic light; shadowed sunny drives trade ambient for sun (shadows get contrast at
        // about the same mean brightness).
        let (mut ambient, mut sun_rgb) = ([0.52f32; 3], [0.6f32; 3]);
        if shadows {
            ambient = scale([0.95, 1.0, 1.1], 0.41 + 0.03 * j_amb);
            sun_rgb = scale([1.0, 0.97, 0.91], 0.86 + 0.06 * j_sun);
        }
        if dusk && !flat {
            // Low warm sun, dim bluish ambient, orange horizon.
            ambient = scale([0.92, 0.9, 1.1], 0.34 + 0.03 * j_amb);
            sun_rgb = scale([1.0, 0.62, 0.34], 0.9 + 0.06 * j_sun);
            sky.horizon = mix([0.98, 0.62, 0.40], [0.86, 0.64, 0.54], haze);
            sky.zenith = mix([0.26, 0.32, 0.56], [0.38, 0.40, 0.54], haze);
            sky.cloud = [0.92, 0.70, 0.58];
        }
        if flat {
            // Full cloud, grey sky brighter at the zenith, flat light.
            cloud_cover = 1.0;
            let mut amb = 0.86 + 0.05 * j_amb;
            let mut tint = [1.0f32, 1.0, 1.0];
            if dusk {
                amb *= 0.5;
                tint = [1.05, 0.95, 0.9];
            }
            ambient = [amb * tint[0], amb * tint[1], amb * 1.02 * tint[2]];
            sun_rgb = [0.0; 3];
            let g = if dusk { 0.55 } else { 1.0 };
            let t3 = |c: Rgb| [c[0] * g * tint[0], c[1] * g * tint[1], c[2] * g * tint[2]];
            sky.horizon = t3(mix([0.74, 0.75, 0.77], [0.79, 0.79, 0.79], haze));
            sky.zenith = t3(mix([0.86, 0.87, 0.89], [0.89, 0.89, 0.89], haze));
            sky.cloud = t3([0.76, 0.77, 0.79]);
            sky.cloud_cover = cloud_cover;
        }
        let fog = foggy.then(|| Fog {
            sigma_per_m: (3.0 / pmax(visibility, 1.0)) as f32,
            colour: sky.horizon,
            thickness_m: 120.0,
        });
        let shadows = shadows.then(|| Shadows::build(sun, objects, movers));
        Lighting { sun, ambient, sun_rgb, illum, sky, fog, shadows }
    }
}

impl Shadows {
    fn build(sun: [f64; 3], objects: &[Object], movers: &[Mover]) -> Self {
        let sz = pmax(sun[2], 1e-3);
        let (gx, gy) = (sun[0] / sz, sun[1] / sz);
        // Ground shadow offset of a point at height h: −h·(gx, gy), capped at MAX_SHADOW_M.
        let sweep = |h: f64| {
            let (vx, vy) = (-gx * h, -gy * h);
            let len = (vx * vx + vy * vy).sqrt();
            let k = if len > MAX_SHADOW_M { MAX_SHADOW_M / len } else { 1.0 };
            (vx * k, vy * k)
        };
        // Ground shadow of each object: the hull of its footprint and the footprint swept to its top
        // (exactly the shadow of a building: a box standing on the ground).
        let hulls: Vec<Hull> = objects
            .iter()
            .map(|o| {
                let fp = o.footprint();
                let base = fp.poly.unwrap_or([(fp.x0, fp.y0), (fp.x1, fp.y0), (fp.x1, fp.y1), (fp.x0, fp.y1)]);
                let (vx, vy) = sweep(fp.ztop);
                let mut pts: Vec<(f64, f64)> = base.to_vec();
                pts.extend(base.iter().map(|&(x, y)| (x + vx, y + vy)));
                Hull { pts: convex_hull(pts), ztop: fp.ztop as f32, solid: matches!(o, Object::Building(_)) }
            })
            .collect();
        let grid = CasterGrid::build(&hulls, CASTER_CELL_M);
        let movers = movers
            .iter()
            .map(|m| {
                let b = &m.model.bound;
                let mut r2: f64 = 0.0;
                for (x, y) in [(b.lo[0], b.lo[1]), (b.lo[0], b.hi[1]), (b.hi[0], b.lo[1]), (b.hi[0], b.hi[1])] {
                    r2 = pmax(r2, x * x + y * y);
                }
                let h = b.hi[2];
                let (vx, vy) = sweep(h);
                let vv = vx * vx + vy * vy;
                let r = r2.sqrt() + 1e-3;
                MoverCaster {
                    bx0: pmin(vx, 0.0) - r,
                    bx1: pmax(vx, 0.0) + r,
                    by0: pmin(vy, 0.0) - r,
                    by1: pmax(vy, 0.0) + r,
                    r2: r * r,
                    h,
                    vx,
                    vy,
                    inv_vv: if vv > 1e-12 { 1.0 / vv } else { 0.0 },
                }
            })
            .collect();
        Shadows { dir: sun, inv_dz: 1.0 / sz, gx, gy, grid, movers }
    }
}

impl Drive {
    /// Whether the surface point `q` (world) sees the sun, with the moving cars at `movers`;
    /// `own` is the static object `q` lies on (`u32::MAX` for none).
    #[inline(always)]
    pub(super) fn sunlit(&self, sh: &Shadows, movers: &[Frame2], q: [f64; 3], own: u32) -> bool {
        let (px, py) = (q[0] - q[2] * sh.gx, q[1] - q[2] * sh.gy);
        let cell = sh.grid.cell(px, py);
        // A ground point in a cell a building's shadow covers: no ray needed.
        if q[2] < 1e-6 && cell.first().is_some_and(|c| c.full) {
            return false;
        }
        let ray = Ray { o: q, d: sh.dir, inv: [f64::NAN, f64::NAN, sh.inv_dz] };
        for c in cell {
            let top = c.ztop as f64;
            if q[2] >= top || (c.id == own && c.convex) {
                continue;
            }
            let t_max = (top - q[2]) * sh.inv_dz;
            if self.objects[c.id as usize].intersect(&ray, SHADOW_T_MIN, t_max).is_some() {
                return false;
            }
        }
        for (i, (m, fr)) in sh.movers.iter().zip(movers).enumerate() {
            if q[2] >= m.h {
                continue;
            }
            let (wx, wy) = (px - fr.cx, py - fr.cy);
            if wx < m.bx0 || wx > m.bx1 || wy < m.by0 || wy > m.by1 {
                continue;
            }
            let a = ((wx * m.vx + wy * m.vy) * m.inv_vv).clamp(0.0, 1.0);
            let (ex, ey) = (wx - a * m.vx, wy - a * m.vy);
            if ex * ex + ey * ey > m.r2 {
                continue;
            }
            let t_max = (m.h - q[2]) * sh.inv_dz;
            if self.movers[i].model.intersect_local(&fr.local_ray(&ray), SHADOW_T_MIN, t_max).is_some() {
                return false;
            }
        }
        true
    }
}

/// The convex ground shadow of an object (counter-clockwise), its top, and whether it is exact
/// (the object fills its footprint up to its top, so every ground point inside is shadowed).
struct Hull {
    pts: Vec<(f64, f64)>,
    ztop: f32,
    solid: bool,
}

impl Hull {
    /// Whether the square cell with lower corner `(x, y)` and side `c` lies inside the hull.
    fn covers(&self, x: f64, y: f64, c: f64) -> bool {
        let h = &self.pts;
        h.len() >= 3
            && [(x, y), (x + c, y), (x, y + c), (x + c, y + c)].iter().all(|&(px, py)| {
                (0..h.len()).all(|i| {
                    let (a, b) = (h[i], h[(i + 1) % h.len()]);
                    (b.0 - a.0) * (py - a.1) - (b.1 - a.1) * (px - a.0) > 1e-9
                })
            })
    }
}

impl CasterGrid {
    /// The grid of the objects' ground shadows `hulls` (object i = `hulls[i]`).
    fn build(hulls: &[Hull], cell: f64) -> Self {
        let (mut bx0, mut bx1, mut by0, mut by1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for h in hulls {
            for &(x, y) in &h.pts {
                bx0 = pmin(bx0, x);
                bx1 = pmax(bx1, x);
                by0 = pmin(by0, y);
                by1 = pmax(by1, y);
            }
        }
        if !(bx0 <= bx1 && by0 <= by1) {
            return Self { x0: 0.0, y0: 0.0, inv_cell: 1.0 / cell, nx: 0, ny: 0, start: vec![0], items: Vec::new() };
        }
        let x0 = (bx0 / cell).floor() * cell - cell;
        let y0 = (by0 / cell).floor() * cell - cell;
        let nx = ((bx1 - x0) / cell).ceil() as usize + 2;
        let ny = ((by1 - y0) / cell).ceil() as usize + 2;
        let inv = 1.0 / cell;
        // Cells each hull touches, row by row (the hull's exact x-extent within the row's band).
        let cells = |h: &[(f64, f64)], visit: &mut dyn FnMut(usize)| {
            let (mut ya, mut yb) = (f64::INFINITY, f64::NEG_INFINITY);
            for &(_, y) in h {
                ya = pmin(ya, y);
                yb = pmax(yb, y);
            }
            let iy0 = (((ya - y0) * inv).floor() as usize).min(ny - 1);
            let iy1 = (((yb - y0) * inv).floor() as usize).min(ny - 1);
            for iy in iy0..=iy1 {
                let (b0, b1) = (y0 + iy as f64 * cell, y0 + (iy + 1) as f64 * cell);
                let (mut xa, mut xb) = (f64::INFINITY, f64::NEG_INFINITY);
                for k in 0..h.len() {
                    let (p, q) = (h[k], h[(k + 1) % h.len()]);
                    if pmax(p.1, q.1) < b0 || pmin(p.1, q.1) > b1 {
                        continue;
                    }
                    let (t0, t1) = if p.1 == q.1 {
                        (0.0, 1.0)
                    } else {
                        let (ta, tb) = ((b0 - p.1) / (q.1 - p.1), (b1 - p.1) / (q.1 - p.1));
                        (pmin(ta, tb).clamp(0.0, 1.0), pmax(ta, tb).clamp(0.0, 1.0))
                    };
                    for t in [t0, t1] {
                        let x = p.0 + t * (q.0 - p.0);
                        xa = pmin(xa, x);
                        xb = pmax(xb, x);
                    }
                }
                if xa > xb {
                    continue;
                }
                let ix0 = (((xa - 1e-6 - x0) * inv).floor() as usize).min(nx - 1);
                let ix1 = (((xb + 1e-6 - x0) * inv).floor() as usize).min(nx - 1);
                for ix in ix0..=ix1 {
                    visit(iy * nx + ix);
                }
            }
        };
        let mut count = vec![0u32; nx * ny + 1];
        for h in hulls {
            cells(&h.pts, &mut |c| count[c + 1] += 1);
        }
        for i in 1..count.len() {
            count[i] += count[i - 1];
        }
        let start = count;
        let mut fill = start.clone();
        let mut items = vec![Caster { id: 0, ztop: 0.0, convex: false, full: false }; start[nx * ny] as usize];
        for (i, h) in hulls.iter().enumerate() {
            cells(&h.pts, &mut |c| {
                let (cx, cy) = (x0 + (c % nx) as f64 * cell, y0 + (c / nx) as f64 * cell);
                let full = h.solid && h.covers(cx, cy, cell);
                items[fill[c] as usize] = Caster { id: i as u32, ztop: h.ztop + 1e-3, convex: h.solid, full };
                fill[c] += 1;
            });
        }
        for c in 0..nx * ny {
            items[start[c] as usize..start[c + 1] as usize].sort_by_key(|k| (!k.full, k.id));
        }
        Self { x0, y0, inv_cell: inv, nx, ny, start, items }
    }

    /// The casters listed at the ground point `(x, y)` (none outside the grid).
    #[inline(always)]
    fn cell(&self, x: f64, y: f64) -> &[Caster] {
        let fx = (x - self.x0) * self.inv_cell;
        let fy = (y - self.y0) * self.inv_cell;
        if !(fx >= 0.0 && fy >= 0.0 && fx < self.nx as f64 && fy < self.ny as f64) {
            return &[];
        }
        // SAFETY: 0 ≤ fx < nx and 0 ≤ fy < ny (checked above), so both truncations fit.
        let (ix, iy) = unsafe { (fx.to_int_unchecked::<u32>() as usize, fy.to_int_unchecked::<u32>() as usize) };
        let c = iy * self.nx + ix;
        &self.items[self.start[c] as usize..self.start[c + 1] as usize]
    }
}

/// Convex hull (counter-clockwise, Andrew's monotone chain) of a few points.
fn convex_hull(mut pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0);
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let it: Box<dyn Iterator<Item = &(f64, f64)>> =
            if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in it {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_a_swept_square() {
        let sq = vec![(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (3.0, 2.0), (4.0, 2.0), (4.0, 3.0), (3.0, 3.0)];
        let h = convex_hull(sq);
        assert_eq!(h.len(), 6, "{h:?}");
        // Counter-clockwise: positive area.
        let area: f64 = (0..h.len()).map(|i| h[i].0 * h[(i + 1) % h.len()].1 - h[(i + 1) % h.len()].0 * h[i].1).sum();
        assert!((0.5 * area - 6.0).abs() < 1e-9, "{area}");
    }

    #[test]
    fn caster_grid_lists_every_cell_a_hull_touches() {
        let hull = convex_hull(vec![
            (0.3, 0.3),
            (1.2, 0.3),
            (1.2, 1.1),
            (0.3, 1.1),
            (-9.0, 6.0),
            (-8.1, 6.0),
            (-8.1, 6.8),
            (-9.0, 6.8),
        ]);
        let g = CasterGrid::build(&[Hull { pts: hull.clone(), ztop: 5.0, solid: true }], 2.0);
        // Points inside the hull (a fine sample) all find the caster.
        let inside = |x: f64, y: f64| {
            (0..hull.len()).all(|i| {
                let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
                (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0) >= 0.0
            })
        };
        let mut n = 0;
        for i in 0..400 {
            for j in 0..200 {
                let (x, y) = (-10.0 + i as f64 * 0.03, j as f64 * 0.04);
                let listed = g.cell(x, y).first().map(|c| c.full);
                if inside(x, y) {
                    assert!(listed.is_some(), "({x}, {y})");
                    n += 1;
                } else {
                    // A cell said to be covered holds only points inside.
                    assert!(listed != Some(true), "({x}, {y})");
                }
            }
        }
        assert!(n > 1000);
        assert!(g.cell(30.0, -20.0).is_empty());
    }
}
