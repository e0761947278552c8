//! Scene objects: building facades, cars (body, cabin with window band, wheels, lights), poles
//! (street lamps) and signs; their ray intersection and their filtered procedural textures.

use super::geom::{cylinder_hit, face_normal, Aabb, Frame2, Ray};
use super::grid::Footprint;
use super::people::Person;
use super::rng::Rng;
use super::scenery::{BoxSet, Tree};
use super::texture::{
    detail, ffloor, filtered_box, filtered_disc, filtered_pulse, filtered_rect, hash2f, mix, scale, Periodic, Rgb,
};
use super::texture::{pmax, pmin};
use super::vehicles::VehicleModel;
use super::SurfaceClass;

/// Where a ray met an object, as found by the intersection tests.
#[derive(Clone, Copy, Debug)]
pub struct RawHit {
    pub t: f64,
    /// Sub-part (car: 0 body, 1 cabin, 2.. wheels; pole: 0 shaft, 1 arm, 2 lamp; sign: 0 pole, 1 plate).
    pub part: u8,
    /// Box face `axis·2 + (normal > 0)`; cylinders: 6 = side, 7 = top cap.
    pub face: u8,
}

/// A hit resolved for shading: texture coordinates are derived from `local` and `face`.
#[derive(Clone, Copy, Debug)]
pub struct ObjHit {
    /// Sub-part (car: 0 body, 1 cabin, 2.. wheels; pole: 0 shaft, 1 arm, 2 lamp; sign: 0 pole, 1 plate).
    pub part: u8,
    /// Box face `axis·2 + (normal > 0)`; cylinders: 6 = side, 7 = top cap.
    pub face: u8,
    /// Hit point in the object's local frame.
    pub local: [f64; 3],
    /// Ray direction in the local frame.
    pub dir: [f64; 3],
}

impl ObjHit {
    #[inline]
    fn resolve(raw: &RawHit, local_ray: &Ray) -> Self {
        ObjHit { part: raw.part, face: raw.face, local: local_ray.at(raw.t), dir: local_ray.d }
    }
}

/// Footprints (m) along the two tangent axes of box face `face`, for a footprint `w` across the
/// ray: `w·√(1 + (dₐ/dₙ)²)` (the ray's ellipse on the face).
#[inline]
pub(super) fn face_ext(w: f64, dir: &[f64; 3], face: u8) -> [f64; 3] {
    let n = (face >> 1) as usize;
    let inv_dn = 1.0 / pmax(dir[n].abs(), 0.02);
    let mut e = [w; 3];
    for (a, ea) in e.iter_mut().enumerate() {
        if a != n {
            *ea = w * hyp1((dir[a] * inv_dn).abs());
        }
    }
    e
}

/// `√(1 + a²)` for `a ≥ 0` within ~7% (footprints need no more), without a square root.
#[inline(always)]
pub fn hyp1(a: f64) -> f64 {
    let m = pmin(a, 1.0);
    pmax(a, 1.0) + 0.4 * m * m
}

// ---------------------------------------------------------------------------------------------
// Buildings

#[derive(Clone, Copy, Debug, PartialEq)]
enum Material {
    Plaster,
    Brick,
    Panel,
}

#[derive(Clone, Debug)]
pub struct Facade {
    wall: Rgb,
    trim: Rgb,
    frame: Rgb,
    glass: Rgb,
    plinth: Rgb,
    material: Material,
    plinth_h: f64,
    ground_h: f64,
    floor_h: f64,
    parapet: f64,
    cornice: f64,
    pitch: f64,
    inv_pitch: f64,
    inv_floor: f64,
    win_w: f64,
    win_h: f64,
    inv_win_h: f64,
    sill: f64,
    frame_w: f64,
    side_windows: bool,
    door_u: f64,
    door_w: f64,
    door_h: f64,
    door: Rgb,
    shop: bool,
    seed: u32,
    /// Derived layout (per building, fixed at generation so shading does not recompute it).
    lay: FacadeLayout,
}

/// Layout values of a [`Facade`] derived from its parameters and the building's size: window
/// bounds within a bay/floor, the top bands, the column grids of the two face widths (index 0:
/// faces along x, width `2·hx`; 1: faces along y, width `2·hy`) and the shop bays of the front.
#[derive(Clone, Debug, Default)]
struct FacadeLayout {
    /// Window opening `[a, a + win_w)` in a bay and its frame `[a − fw, a + win_w + fw)`.
    a: f64,
    a1: f64,
    fa0: f64,
    fa1: f64,
    /// Pane `[sill, sill + win_h)` in a floor and its frame.
    b1: f64,
    fb0: f64,
    fb1: f64,
    /// Cornice band complement `[c/2, floor_h − c/2)`.
    cb0: f64,
    cb1: f64,
    /// Parapet bottom and the top of the window zone.
    top: f64,
    body_top: f64,
    /// Per face width: whether it has a window grid, the grid's width and its offset from u = 0.
    cols: [(bool, f64, f64); 2],
    /// Shop bays of the front (faces along x): bay width, reciprocal, span and offset.
    sp: f64,
    inv_sp: f64,
    shop_span: f64,
    shop_off: f64,
    /// Door-leaf half width and its reciprocal.
    half: f64,
    inv_half: f64,
}

impl FacadeLayout {
    fn new(f: &Facade, widths: [f64; 2], height: f64) -> Self {
        let a = 0.5 * (f.pitch - f.win_w);
        let fw = f.frame_w;
        let top = height - f.parapet;
        let cols = widths.map(|width| {
            let ncols = ffloor((width - 0.8) * f.inv_pitch);
            (width > f.pitch + 0.8, ncols * f.pitch, 0.5 * (width - ncols * f.pitch))
        });
        let sp = 2.0 * f.pitch;
        let n = pmax(ffloor((widths[0] - 1.0) * 0.5 * f.inv_pitch), 1.0);
        let half = f.door_w * 0.5;
        Self {
            a,
            a1: a + f.win_w,
            fa0: a - fw,
            fa1: a + f.win_w + fw,
            b1: f.sill + f.win_h,
            fb0: f.sill - fw,
            fb1: f.sill + f.win_h + fw,
            cb0: 0.5 * f.cornice,
            cb1: f.floor_h - 0.5 * f.cornice,
            top,
            body_top: top - 0.3,
            cols,
            sp,
            inv_sp: 0.5 * f.inv_pitch,
            shop_span: n * sp,
            shop_off: 0.5 * (widths[0] - n * sp),
            half,
            inv_half: 1.0 / half,
        }
    }
}

/// [`octave_fade`] with the footprint's reciprocal supplied (no division).
#[inline(always)]
fn octave_fade_inv(lambda: f64, inv_ext: f64) -> f32 {
    ((lambda * inv_ext - 2.0) * 0.5).clamp(0.0, 1.0) as f32
}

#[derive(Clone, Debug)]
pub struct Building {
    pub frame: Frame2,
    pub hx: f64,
    pub hy: f64,
    pub h: f64,
    /// Face id of the street-facing facade.
    pub front: u8,
    facade: Facade,
}

const WALLS: [Rgb; 10] = [
    [0.78, 0.72, 0.60],
    [0.70, 0.68, 0.64],
    [0.86, 0.84, 0.78],
    [0.62, 0.40, 0.30],
    [0.80, 0.74, 0.52],
    [0.55, 0.57, 0.60],
    [0.74, 0.60, 0.50],
    [0.66, 0.72, 0.70],
    [0.88, 0.80, 0.68],
    [0.48, 0.44, 0.42],
];

impl Building {
    /// A building with its street face centred at `frame` (yaw along the road), extending `depth`
    /// away from the street on `side` (0 right: away = −y; 1 left: away = +y).
    pub fn generate(rng: &mut Rng, front_mid: Frame2, width: f64, depth: f64, height: f64, side: usize) -> Self {
        let away = if side == 0 { -1.0 } else { 1.0 };
        let (cx, cy) = front_mid.world_point(0.0, away * 0.5 * depth);
        let frame = Frame2 { cx, cy, ..front_mid };
        let front = if side == 0 { 3 } else { 2 };
        let material = match rng.below(10) {
            0..=4 => Material::Plaster,
            5..=7 => Material::Brick,
            _ => Material::Panel,
        };
        let mut wall = rng.pick(&WALLS);
        if material == Material::Brick {
            wall = rng.pick(&[[0.58, 0.30, 0.22], [0.66, 0.42, 0.30], [0.52, 0.36, 0.30], [0.74, 0.62, 0.46]]);
        }
        let j = rng.range(0.9, 1.08) as f32;
        wall = scale(wall, j);
        let trim = rng.pick(&[[0.92, 0.91, 0.88], [0.45, 0.43, 0.40], scale(wall, 0.8), scale(wall, 1.12)]);
        let frame_c = rng.pick(&[[0.93, 0.93, 0.92], [0.25, 0.24, 0.23], [0.45, 0.30, 0.20], [0.60, 0.62, 0.64]]);
        let glass = rng.pick(&[[0.10, 0.13, 0.17], [0.12, 0.15, 0.14], [0.16, 0.17, 0.20], [0.08, 0.09, 0.12]]);
        let floor_h = rng.range(2.8, 3.5);
        let ground_h = rng.range(3.4, 4.5);
        let pitch = rng.range(2.2, 3.8);
        let win_h = floor_h * rng.range(0.45, 0.62);
        let door_w = rng.range(1.0, 1.5);
        let mut facade = Facade {
            wall,
            trim,
            frame: frame_c,
            glass,
            plinth: rng.pick(&[[0.40, 0.40, 0.40], [0.50, 0.47, 0.43], [0.32, 0.30, 0.30]]),
            material,
            plinth_h: rng.range(0.3, 0.8),
            ground_h,
            floor_h,
            parapet: rng.range(0.3, 0.9),
            cornice: if rng.chance(0.6) { rng.range(0.12, 0.25) } else { 0.0 },
            pitch,
            inv_pitch: 1.0 / pitch,
            inv_floor: 1.0 / floor_h,
            win_w: pitch * rng.range(0.35, 0.6),
            win_h,
            inv_win_h: 1.0 / win_h,
            sill: (floor_h - win_h) * rng.range(0.45, 0.65),
            frame_w: rng.range(0.06, 0.12),
            side_windows: rng.chance(0.4),
            door_u: rng.range(1.5, pmax(width - 1.5 - door_w, 1.6)),
            door_w,
            door_h: pmin(rng.range(2.1, 2.5), ground_h - 0.4),
            door: rng.pick(&[[0.30, 0.20, 0.12], [0.20, 0.20, 0.22], [0.45, 0.30, 0.18], [0.15, 0.25, 0.20]]),
            shop: rng.chance(0.35),
            seed: rng.next_u64() as u32,
            lay: FacadeLayout::default(),
        };
        facade.lay = FacadeLayout::new(&facade, [width, depth], height);
        Self { frame, hx: 0.5 * width, hy: 0.5 * depth, h: height, front, facade }
    }

    #[inline]
    fn aabb(&self) -> Aabb {
        Aabb::new([-self.hx, -self.hy, 0.0], [self.hx, self.hy, self.h])
    }

    #[inline(always)]
    pub fn intersect(&self, r: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        let lr = self.frame.local_ray(r);
        let (t, face) = self.aabb().hit(&lr, tmin, tmax)?;
        Some(RawHit { t, part: 0, face })
    }

    #[inline(always)]
    pub fn shade(&self, r: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        let h = &ObjHit::resolve(raw, &self.frame.local_od(r));
        let n = self.frame.world_dir(face_normal(h.face));
        let e = face_ext(w, &h.dir, h.face);
        let p = h.local;
        let f = &self.facade;
        let c = match h.face >> 1 {
            2 => {
                // Roof: gravel with a parapet rim.
                let g = detail(p[0], p[1], 60.0, pmax(e[0], e[1]), f.seed ^ 0x600F);
                let rim = 1.0
                    - filtered_box(p[0], -self.hx + 0.3, self.hx - 0.3, e[0])
                        * filtered_box(p[1], -self.hy + 0.3, self.hy - 0.3, e[1]);
                mix(scale([0.36, 0.35, 0.34], 1.0 + 0.5 * g), f.trim, rim)
            }
            1 => {
                let u = p[0] + self.hx;
                let windows = h.face == self.front || f.side_windows;
                f.shade(u, p[2], 0, self.h, e[0], e[2], windows, h.face == self.front)
            }
            _ => {
                let u = p[1] + self.hy;
                f.shade(u, p[2], 1, self.h, e[1], e[2], f.side_windows, false)
            }
        };
        (n, c)
    }
}

impl Facade {
    /// Albedo at `(u, v)` (m along the face, m up) of a face of width index `axis` (see
    /// [`FacadeLayout::cols`]) and `height`, footprints `eu`, `ev`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn shade(&self, u: f64, v: f64, axis: usize, height: f64, eu: f64, ev: f64, windows: bool, front: bool) -> Rgb {
        let lay = &self.lay;
        let emax = pmax(eu, ev);
        let (ieu, iev) = (1.0 / pmax(eu, 1e-12), 1.0 / pmax(ev, 1e-12));
        let iemax = pmin(ieu, iev);
        // Wall material: multi-octave grain (1.25 cm texels: 5 cm … 3 m) plus the pattern.
        let noise = detail(u, v, 80.0, emax, self.seed);
        let mut c = scale(self.wall, 1.0 + 0.28 * noise);
        match self.material {
            Material::Plaster => {
                // Grime darkening towards the ground.
                let g = pmax(1.0 - (v as f32) * 0.25, 0.0);
                c = scale(c, 1.0 - 0.12 * g * g);
            }
            Material::Brick => {
                const COURSE: f64 = 0.075;
                const BRICK: f64 = 0.24;
                let course_fade = octave_fade_inv(COURSE, iev);
                let mv = Periodic::with_inv(v, COURSE, 1.0 / COURSE, ev, iev).cover(0.0, 0.012);
                let mortar = if course_fade > 0.0 {
                    let row = ffloor(v * (1.0 / COURSE));
                    let shift = if (row as i64) & 1 == 1 { 0.12 } else { 0.0 };
                    let mu = Periodic::with_inv(u + shift, BRICK, 1.0 / BRICK, eu, ieu).cover(0.0, 0.012);
                    let mu = mu + (0.05 - mu) * (1.0 - course_fade);
                    let tint =
                        (hash2f(ffloor((u + shift) * (1.0 / BRICK)) as i64 as i32, row as i64 as i32, self.seed) - 0.5)
                            * course_fade
                            * octave_fade_inv(BRICK, ieu);
                    c = scale(c, 1.0 + 0.22 * tint);
                    1.0 - (1.0 - mv) * (1.0 - mu)
                } else {
                    1.0 - (1.0 - mv) * 0.95
                };
                c = mix(c, [0.72, 0.70, 0.66], 0.8 * mortar);
            }
            Material::Panel => {
                let su = Periodic::with_inv(u, self.pitch, self.inv_pitch, eu, ieu).cover(0.0, 0.025);
                let sv = Periodic::with_inv(v - self.ground_h, self.floor_h, self.inv_floor, ev, iev).cover(0.0, 0.025);
                let seam = 1.0 - (1.0 - su) * (1.0 - sv);
                let tint = (hash2f(
                    ffloor(u * self.inv_pitch) as i32,
                    ffloor((v - self.ground_h) * self.inv_floor) as i32,
                    self.seed,
                ) - 0.5)
                    * octave_fade_inv(self.pitch, iemax);
                c = scale(mix(c, scale(c, 0.55), seam), 1.0 + 0.1 * tint);
            }
        }
        // Horizontal bands: plinth, cornices at floor boundaries, parapet at the top.
        if v < self.plinth_h + ev {
            let plinth = filtered_box(v, -1.0, self.plinth_h, ev);
            c = mix(c, scale(self.plinth, 1.0 + 0.25 * noise), plinth);
        }
        let top = lay.top;
        if v > top - ev {
            let parapet = filtered_box(v, top, height + 1.0, ev);
            c = mix(c, scale(self.trim, 0.85 + 0.25 * noise), parapet);
        }
        let vv = v - self.ground_h;
        if vv > -0.5 && v < top + ev {
            let floors = Periodic::with_inv(vv, self.floor_h, self.inv_floor, ev, iev);
            if self.cornice > 0.0 {
                // The band [−c/2, c/2) around each floor line = the complement of [c/2, h − c/2).
                let band = 1.0 - floors.cover(lay.cb0, lay.cb1);
                c = mix(c, self.trim, band * filtered_box(v, 0.0, top, ev));
            }
            let body_top = lay.body_top;
            let (has_cols, cols_w, cols_off) = lay.cols[axis];
            if windows && vv > 0.0 && v < body_top + ev && has_cols {
                // Upper-floor windows: a grid of framed panes centred on the face.
                let uu = u - cols_off;
                let cols = Periodic::with_inv(uu, self.pitch, self.inv_pitch, eu, ieu);
                let ou = cols.cover(lay.fa0, lay.fa1);
                let ov = if ou > 0.0 { floors.cover(lay.fb0, lay.fb1) } else { 0.0 };
                if ov > 0.0 {
                    let mask = filtered_box(uu, 0.0, cols_w, eu) * filtered_box(v, self.ground_h, body_top, ev);
                    let inner = cols.cover(lay.a, lay.a1) * floors.cover(self.sill, lay.b1);
                    c = mix(c, self.frame, mask * (ou * ov - inner));
                    if inner > 0.0 {
                        let col = ffloor(uu * self.inv_pitch);
                        let row = ffloor(vv * self.inv_floor);
                        let glass =
                            self.glass_colour(vv - row * self.floor_h - self.sill, col as i32, row as i32, emax, iemax);
                        c = mix(c, glass, mask * inner);
                    }
                }
            }
        }
        if front && v < self.ground_h + ev {
            // Ground floor: shop windows and a door.
            let in_door = filtered_box(u, self.door_u - 0.4, self.door_u + self.door_w + 0.4, eu);
            if self.shop && in_door < 1.0 && v > 0.6 - ev && v < self.ground_h - 0.5 + ev {
                let sp = lay.sp;
                let uu = u - lay.shop_off;
                let span = filtered_box(uu, 0.0, lay.shop_span, eu) * (1.0 - in_door);
                if span > 0.0 {
                    let bays = Periodic::with_inv(uu, sp, lay.inv_sp, eu, ieu);
                    let frame = span * bays.cover(0.15, sp - 0.15) * filtered_box(v, 0.6, self.ground_h - 0.5, ev);
                    let cover = span * bays.cover(0.25, sp - 0.25) * filtered_box(v, 0.7, self.ground_h - 0.6, ev);
                    c = mix(c, scale(self.frame, 0.7), frame - cover);
                    if cover > 0.0 {
                        let g = self.glass_colour(v - 0.7, ffloor(uu * lay.inv_sp) as i32, -1, emax, iemax);
                        c = mix(c, scale(g, 1.3), cover);
                    }
                }
            }
            if v < self.door_h + 0.1 + ev && in_door > 0.0 {
                let frame = filtered_rect(
                    u,
                    v,
                    self.door_u - 0.1,
                    self.door_u + self.door_w + 0.1,
                    0.0,
                    self.door_h + 0.1,
                    eu,
                    ev,
                );
                let door = filtered_rect(u, v, self.door_u, self.door_u + self.door_w, 0.0, self.door_h, eu, ev);
                // Two panels on the door leaf.
                let half = lay.half;
                let panel = Periodic::with_inv(u - self.door_u, half, lay.inv_half, eu, ieu).cover(0.08, half - 0.08)
                    * filtered_box(v, 0.3, self.door_h - 0.3, ev);
                let leaf = scale(self.door, 1.0 + 0.25 * panel + 0.1 * noise);
                c = mix(c, self.frame, frame - door);
                c = mix(c, leaf, door);
            }
        }
        c
    }

    /// Glass of pane `(col, row)` at height `y` metres above its sill: dark with a sky-reflection
    /// gradient upwards and a per-pane tone (curtains, blinds over the top part), the per-pane
    /// variation faded when panes are sub-pixel.
    #[inline(always)]
    fn glass_colour(&self, y: f64, col: i32, row: i32, ext: f64, inv_ext: f64) -> Rgb {
        let refl = (y * self.inv_win_h).clamp(0.0, 1.0) as f32;
        let g = scale(self.glass, 0.75 + 0.9 * refl);
        let fade = octave_fade_inv(self.pitch, inv_ext);
        if fade <= 0.0 {
            return g;
        }
        let hv = hash2f(col, row, self.seed ^ 0xB11D);
        if hv > 0.7 {
            // Blinds drawn over the top part of the pane.
            let cover = ((hv - 0.7) * (1.0 / 0.3)) as f64;
            let drawn = filtered_box(y, self.win_h * (1.0 - cover), self.win_h + 1.0, ext);
            mix(g, [0.78, 0.74, 0.66], drawn * fade)
        } else {
            scale(g, 1.0 + (hv - 0.35) * 0.6 * fade)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Cars

/// A car's shape and paint in its local frame: x forward, y left, z up, origin at the centre of
/// its footprint on the ground.
#[derive(Clone, Debug)]
pub struct CarModel {
    pub len: f64,
    pub wid: f64,
    body: Aabb,
    cabin: Aabb,
    wheels: [Aabb; 4],
    pub bound: Aabb,
    paint: Rgb,
    wheel_r: f64,
    wheel_x: f64,
    seed: u32,
}

const PAINTS: [Rgb; 12] = [
    [0.80, 0.80, 0.82],
    [0.10, 0.10, 0.11],
    [0.55, 0.56, 0.58],
    [0.70, 0.10, 0.08],
    [0.10, 0.20, 0.50],
    [0.88, 0.88, 0.86],
    [0.30, 0.32, 0.34],
    [0.20, 0.35, 0.22],
    [0.60, 0.50, 0.35],
    [0.85, 0.65, 0.10],
    [0.40, 0.12, 0.12],
    [0.25, 0.45, 0.65],
];

impl CarModel {
    pub fn generate(rng: &mut Rng) -> Self {
        let van = rng.chance(0.15);
        let len = if van { rng.range(4.6, 5.2) } else { rng.range(3.8, 4.8) };
        let wid = if van { rng.range(1.85, 2.0) } else { rng.range(1.68, 1.86) };
        let (hl, hw) = (0.5 * len, 0.5 * wid);
        let z0 = 0.26;
        let body_top = z0 + if van { rng.range(0.7, 0.85) } else { rng.range(0.5, 0.65) };
        let cab_h = if van { rng.range(0.9, 1.1) } else { rng.range(0.42, 0.55) };
        let (front_off, rear_off) = if van {
            (len * rng.range(0.12, 0.18), len * 0.03)
        } else {
            (len * rng.range(0.28, 0.34), len * rng.range(0.08, 0.2))
        };
        let body = Aabb::new([-hl, -hw, z0], [hl, hw, body_top]);
        let cabin = Aabb::new([-hl + rear_off, -hw + 0.09, body_top], [hl - front_off, hw - 0.09, body_top + cab_h]);
        let wheel_r = rng.range(0.29, 0.34);
        let wheel_x = hl - rng.range(0.7, 0.9);
        let mut wheels = [Aabb::new([0.0; 3], [0.0; 3]); 4];
        for (i, w) in wheels.iter_mut().enumerate() {
            let sx = if i & 1 == 0 { 1.0 } else { -1.0 };
            let sy = if i & 2 == 0 { 1.0 } else { -1.0 };
            let xc = sx * wheel_x;
            let (y_in, y_out) = (hw - 0.24, hw - 0.02);
            let (ya, yb) = if sy > 0.0 { (y_in, y_out) } else { (-y_out, -y_in) };
            *w = Aabb::new([xc - wheel_r, ya, 0.0], [xc + wheel_r, yb, 2.0 * wheel_r]);
        }
        let bound = wheels.iter().fold(body.union(&cabin), |b, w| b.union(w));
        let paint = scale(rng.pick(&PAINTS), rng.range(0.9, 1.08) as f32);
        Self { len, wid, body, cabin, wheels, bound, paint, wheel_r, wheel_x, seed: rng.next_u64() as u32 }
    }

    pub fn height(&self) -> f64 {
        self.bound.hi[2]
    }

    /// Intersection with the ray already in the car's local frame.
    #[inline(always)]
    pub fn intersect_local(&self, lr: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        let (t0, t1) = self.bound.span(lr)?;
        if t1 <= tmin || t0 >= tmax {
            return None;
        }
        let mut best: Option<RawHit> = None;
        let mut tm = tmax;
        let mut test = |part: u8, b: &Aabb| {
            if let Some((t, face)) = b.hit(lr, tmin, tm) {
                best = Some(RawHit { t, part, face });
                tm = t;
            }
        };
        test(0, &self.body);
        test(1, &self.cabin);
        // The wheels sit under the body, inset from its sides: a ray staying above the body's
        // underside inside the bound meets the body before any wheel.
        if pmin(lr.o[2] + t0 * lr.d[2], lr.o[2] + t1 * lr.d[2]) < self.body.lo[2] {
            for (i, w) in self.wheels.iter().enumerate() {
                test(2 + i as u8, w);
            }
        }
        best
    }

    /// Local normal and albedo at a hit of the ray `lr` (in the car's frame).
    #[inline(always)]
    pub fn shade(&self, lr: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        let h = &ObjHit::resolve(raw, lr);
        let n = face_normal(h.face);
        let e = face_ext(w, &h.dir, h.face);
        let p = h.local;
        let (x, y, z) = (p[0], p[1], p[2]);
        let emax = pmax(pmax(e[0], e[1]), e[2]);
        let dirt = detail(x + 0.6 * y, z + 0.8 * y, 200.0, emax, self.seed);
        let paint = scale(self.paint, 1.0 + 0.12 * dirt);
        let glass = scale([0.07, 0.08, 0.10], 1.0 + 0.3 * dirt);
        let c = match h.part {
            0 => {
                let b = &self.body;
                let (z0, z1) = (b.lo[2], b.hi[2]);
                let mut c = paint;
                // Dark bumper / rocker strip at the bottom of the body.
                let skirt = filtered_box(z, z0 - 1.0, z0 + 0.12, e[2]);
                c = mix(c, [0.12, 0.12, 0.13], skirt);
                match h.face {
                    2 | 3 => {
                        // Sides: wheel arches, door seams, trim line, handles.
                        for sx in [-1.0, 1.0] {
                            let dx = x - sx * self.wheel_x;
                            let dz = z - self.wheel_r;
                            let arch = filtered_disc((dx * dx + dz * dz).sqrt(), self.wheel_r + 0.06, pmax(e[0], e[2]));
                            c = mix(c, [0.05, 0.05, 0.05], arch);
                        }
                        let cab = &self.cabin;
                        let mid = 0.5 * (cab.lo[0] + cab.hi[0]);
                        let seams = filtered_box(x, cab.hi[0] + 0.1 - 0.006, cab.hi[0] + 0.1 + 0.006, e[0])
                            + filtered_box(x, mid - 0.006, mid + 0.006, e[0])
                            + filtered_box(x, cab.lo[0] + 0.05 - 0.006, cab.lo[0] + 0.05 + 0.006, e[0]);
                        let seams = pmin(seams, 1.0) * filtered_box(z, z0 + 0.12, z1 - 0.03, e[2]);
                        c = mix(c, scale(paint, 0.45), seams);
                        let trim = filtered_box(z, z1 - 0.17, z1 - 0.14, e[2]);
                        c = mix(c, scale(paint, 0.7), trim);
                        let handles = (filtered_box(x, mid + 0.12, mid + 0.32, e[0])
                            + filtered_box(x, cab.lo[0] + 0.2, cab.lo[0] + 0.4, e[0]))
                            * filtered_box(z, z1 - 0.1, z1 - 0.06, e[2]);
                        c = mix(c, scale(paint, 0.5), pmin(handles, 1.0));
                    }
                    0 | 1 => {
                        // Front (face 1) / rear (face 0): lights, grille, plate.
                        let hw = 0.5 * self.wid;
                        let lights = filtered_rect(y.abs(), z, hw - 0.42, hw - 0.07, z1 - 0.24, z1 - 0.08, e[1], e[2]);
                        let light_c = if h.face == 1 { [0.92, 0.92, 0.85] } else { [0.75, 0.06, 0.05] };
                        c = mix(c, light_c, lights);
                        if h.face == 1 {
                            let grille = filtered_rect(y, z, -hw + 0.5, hw - 0.5, z1 - 0.22, z1 - 0.1, e[1], e[2]);
                            let slats = 0.6 + 0.4 * filtered_pulse(z, 0.03, 0.0, 0.015, e[2]);
                            c = mix(c, scale([0.15, 0.15, 0.16], slats), grille);
                        }
                        let plate = filtered_rect(y, z, -0.26, 0.26, z0 + 0.14, z0 + 0.25, e[1], e[2]);
                        let chars = 0.4
                            + 0.6
                                * filtered_pulse(y, 0.06, 0.0, 0.04, e[1])
                                * filtered_box(z, z0 + 0.16, z0 + 0.23, e[2]);
                        c = mix(c, mix([0.92, 0.92, 0.9], [0.1, 0.1, 0.1], 0.6 * chars), plate);
                    }
                    _ => {
                        // Hood / trunk: a soft highlight gradient.
                        let g = (0.5 + 0.5 * (x / self.len * std::f64::consts::PI).cos()) as f32;
                        c = scale(c, 0.95 + 0.1 * g);
                    }
                }
                c
            }
            1 => {
                let b = &self.cabin;
                match h.face {
                    2 | 3 => {
                        // Side window band with pillars.
                        let band = filtered_rect(
                            x,
                            z,
                            b.lo[0] + 0.12,
                            b.hi[0] - 0.14,
                            b.lo[2] + 0.06,
                            b.hi[2] - 0.07,
                            e[0],
                            e[2],
                        );
                        let mid = 0.5 * (b.lo[0] + b.hi[0]);
                        let pillar = filtered_box(x, mid - 0.05, mid + 0.05, e[0]);
                        let refl = ((z - b.lo[2]) / (b.hi[2] - b.lo[2])) as f32;
                        let g = scale(glass, 0.8 + 1.2 * refl);
                        mix(paint, g, band * (1.0 - pillar))
                    }
                    0 | 1 => {
                        let hw = 0.5 * (b.hi[1] - b.lo[1]);
                        let screen =
                            filtered_rect(y, z, -hw + 0.1, hw - 0.1, b.lo[2] + 0.04, b.hi[2] - 0.06, e[1], e[2]);
                        let refl = filtered_pulse(y + 0.8 * z, 0.9, 0.0, 0.2, pmax(e[1], e[2]));
                        mix(paint, mix(glass, [0.3, 0.32, 0.36], 0.5 * refl), screen)
                    }
                    _ => paint,
                }
            }
            _ => {
                // Wheels: tyre with a rim disc and hub on the outer side.
                let xc = if h.part & 1 == 0 { self.wheel_x } else { -self.wheel_x };
                let tyre = [0.05, 0.05, 0.05];
                if h.face == 2 || h.face == 3 {
                    let (dx, dz) = (x - xc, z - self.wheel_r);
                    let r = (dx * dx + dz * dz).sqrt();
                    let ext = pmax(e[0], e[2]);
                    let outside = 1.0 - filtered_disc(r, self.wheel_r, ext);
                    let rim = filtered_disc(r, 0.62 * self.wheel_r, ext);
                    let hub = filtered_disc(r, 0.15 * self.wheel_r, ext);
                    let ang = dz.atan2(dx);
                    let spokes = filtered_pulse(
                        ang * 0.62 * self.wheel_r,
                        0.62 * self.wheel_r * std::f64::consts::TAU / 5.0,
                        0.0,
                        0.1,
                        ext,
                    );
                    let mut c = mix(tyre, [0.55, 0.56, 0.58], rim * (0.35 + 0.65 * spokes));
                    c = mix(c, [0.25, 0.25, 0.26], hub);
                    mix(c, [0.03, 0.03, 0.03], outside)
                } else {
                    let tread = filtered_pulse(x + z, 0.04, 0.0, 0.015, pmax(e[0], e[2]));
                    scale(tyre, 1.0 + 0.6 * tread)
                }
            }
        };
        (n, c)
    }
}

/// A parked vehicle (static): a car or a heavy vehicle (vehicles.rs).
#[derive(Clone, Debug)]
pub struct Car {
    pub frame: Frame2,
    pub model: VehicleModel,
}

// ---------------------------------------------------------------------------------------------
// Poles and signs

#[derive(Clone, Debug)]
pub struct Pole {
    pub x: f64,
    pub y: f64,
    pub r: f64,
    pub h: f64,
    col: Rgb,
    /// A street lamp's arm towards the road (frame at the pole, x towards the road) and its head.
    arm: Option<(Frame2, Aabb, Aabb)>,
    seed: u32,
}

impl Pole {
    pub fn lamp(rng: &mut Rng, x: f64, y: f64, towards_road_yaw: f64) -> Self {
        let h = rng.range(5.5, 8.0);
        let r = rng.range(0.07, 0.11);
        let len = rng.range(1.0, 2.0);
        let arm = Aabb::new([0.0, -0.04, h - 0.12], [len, 0.04, h - 0.04]);
        let head = Aabb::new([len - 0.15, -0.13, h - 0.26], [len + 0.45, 0.13, h - 0.06]);
        Self {
            x,
            y,
            r,
            h,
            col: rng.pick(&[[0.45, 0.47, 0.48], [0.25, 0.30, 0.28], [0.62, 0.63, 0.62], [0.20, 0.20, 0.22]]),
            arm: Some((Frame2::new(x, y, towards_road_yaw), arm, head)),
            seed: rng.next_u64() as u32,
        }
    }

    pub fn post(rng: &mut Rng, x: f64, y: f64, h: f64) -> Self {
        Self { x, y, r: rng.range(0.035, 0.05), h, col: [0.62, 0.63, 0.64], arm: None, seed: rng.next_u64() as u32 }
    }

    pub fn aabb_xy(&self) -> (f64, f64, f64, f64) {
        let mut b = (self.x - self.r, self.x + self.r, self.y - self.r, self.y + self.r);
        if let Some((fr, _, head)) = &self.arm {
            for (lx, ly) in [(head.hi[0], head.lo[1]), (head.hi[0], head.hi[1])] {
                let (x, y) = fr.world_point(lx, ly);
                b = (pmin(b.0, x), pmax(b.1, x), pmin(b.2, y), pmax(b.3, y));
            }
        }
        b
    }

    #[inline(always)]
    pub fn intersect(&self, r: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        let mut best = cylinder_hit(r, self.x, self.y, self.r, 0.0, self.h, tmin, tmax).map(|(t, cap)| RawHit {
            t,
            part: 0,
            face: if cap { 7 } else { 6 },
        });
        if let Some((fr, arm, head)) = &self.arm {
            let lr = fr.local_ray(r);
            for (part, b) in [(1u8, arm), (2u8, head)] {
                let tm = best.map_or(tmax, |bb| bb.t);
                if let Some((t, face)) = b.hit(&lr, tmin, tm) {
                    best = Some(RawHit { t, part, face });
                }
            }
        }
        best
    }

    /// World normal and albedo.
    #[inline(always)]
    pub fn shade(&self, r: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        let h = &match (raw.part, &self.arm) {
            (1 | 2, Some((fr, ..))) => ObjHit::resolve(raw, &fr.local_od(r)),
            _ => ObjHit::resolve(raw, r),
        };
        match h.part {
            0 => {
                let p = h.local;
                let (nx, ny) = ((p[0] - self.x) / self.r, (p[1] - self.y) / self.r);
                if h.face == 7 {
                    return ([0.0, 0.0, 1.0], self.col);
                }
                let cosi = pmax((nx * h.dir[0] + ny * h.dir[1]).abs(), 0.05);
                let eu = w / cosi;
                let ang = ny.atan2(nx) * self.r;
                let ev = w;
                let g = detail(ang * 4.0, p[2], 150.0, pmax(ev, eu * 4.0), self.seed);
                let mut c = scale(self.col, 1.0 + 0.3 * g);
                // Base sleeve, a ring band, and rust streaks low on the shaft.
                let base = filtered_box(p[2], -1.0, 0.35, ev);
                c = mix(c, scale(self.col, 0.6), base);
                let ring = filtered_pulse(p[2], 2.6, 2.0, 2.1, ev);
                c = mix(c, scale(self.col, 1.35), ring);
                ([nx, ny, 0.0], c)
            }
            part => {
                let (fr, ..) = self.arm.as_ref().expect("arm hit without arm");
                let n = fr.world_dir(face_normal(h.face));
                let e = face_ext(w, &h.dir, h.face);
                let mut c = self.col;
                if part == 2 && h.face == 4 {
                    // The lamp's diffuser underneath.
                    let lens = filtered_rect(h.local[0], h.local[1], 0.0, 1e9, -0.09, 0.09, e[0], e[1]);
                    c = mix(c, [0.88, 0.88, 0.80], lens);
                }
                (n, c)
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum SignShape {
    Square,
    Circle,
    Triangle,
}

#[derive(Clone, Debug)]
pub struct Sign {
    pub pole: Pole,
    /// Plate frame: at the pole, x along the road tangent.
    frame: Frame2,
    plate: Aabb,
    /// Face id seen by the traffic the sign is for.
    front: u8,
    shape: SignShape,
    field: Rgb,
    border: Rgb,
    symbol: Rgb,
    size: f64,
    zc: f64,
}

impl Sign {
    /// A sign at `(x, y)` with the road heading `yaw` there; `faces_forward` = readable by traffic
    /// driving towards +s (its face normal points to −s).
    pub fn generate(rng: &mut Rng, x: f64, y: f64, yaw: f64, faces_forward: bool) -> Self {
        let size = rng.range(0.55, 0.8);
        let bottom = rng.range(2.0, 2.5);
        let pole = Pole::post(rng, x, y, bottom + size);
        let frame = Frame2::new(x, y, yaw);
        let xoff = if faces_forward { -0.06 } else { 0.06 };
        let plate = Aabb::new([xoff - 0.012, -0.5 * size, bottom], [xoff + 0.012, 0.5 * size, bottom + size]);
        let (shape, field, border, symbol) = match rng.below(5) {
            0 | 1 => (SignShape::Square, [0.08, 0.25, 0.62], [0.92, 0.92, 0.92], [0.92, 0.92, 0.92]),
            2 => (SignShape::Circle, [0.92, 0.92, 0.9], [0.75, 0.08, 0.07], [0.08, 0.08, 0.08]),
            3 => (SignShape::Circle, [0.75, 0.08, 0.07], [0.75, 0.08, 0.07], [0.95, 0.95, 0.95]),
            _ => (SignShape::Triangle, [0.93, 0.92, 0.88], [0.75, 0.08, 0.07], [0.08, 0.08, 0.08]),
        };
        Self {
            pole,
            frame,
            plate,
            front: if faces_forward { 0 } else { 1 },
            shape,
            field,
            border,
            symbol,
            size,
            zc: bottom + 0.5 * size,
        }
    }

    pub fn aabb_xy(&self) -> (f64, f64, f64, f64) {
        let mut b = self.pole.aabb_xy();
        for (lx, ly) in [
            (self.plate.lo[0], self.plate.lo[1]),
            (self.plate.lo[0], self.plate.hi[1]),
            (self.plate.hi[0], self.plate.lo[1]),
            (self.plate.hi[0], self.plate.hi[1]),
        ] {
            let (x, y) = self.frame.world_point(lx, ly);
            b = (pmin(b.0, x), pmax(b.1, x), pmin(b.2, y), pmax(b.3, y));
        }
        b
    }

    /// Plate coordinates `(y, z − zc)` inside the sign's outline (with a signed inset distance).
    #[inline]
    fn inside(&self, y: f64, z: f64) -> f64 {
        let a = 0.5 * self.size;
        match self.shape {
            SignShape::Square => a - pmax(y.abs(), z.abs()),
            SignShape::Circle => a - (y * y + z * z).sqrt(),
            SignShape::Triangle => {
                // Apex up: half width (a − z)/2 at height z ∈ [−a, a]; distance-ish to the edges.
                let hw = 0.5 * (a - z);
                pmin(hw - y.abs(), z + a) * 0.894
            }
        }
    }

    #[inline(always)]
    pub fn intersect(&self, r: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        let mut best = self.pole.intersect(r, tmin, tmax);
        let tm = best.map_or(tmax, |b| b.t);
        let lr = self.frame.local_ray(r);
        if let Some((t, face)) = self.plate.hit(&lr, tmin, tm) {
            let p = lr.at(t);
            // Round and triangular plates: the box's corners outside the outline are transparent.
            if self.inside(p[1], p[2] - self.zc) >= 0.0 {
                best = Some(RawHit { t, part: 1, face });
            }
        }
        best
    }

    #[inline(always)]
    pub fn shade(&self, r: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        if raw.part == 0 {
            return self.pole.shade(r, raw, w);
        }
        let h = &ObjHit::resolve(raw, &self.frame.local_od(r));
        let n = self.frame.world_dir(face_normal(h.face));
        let e = face_ext(w, &h.dir, h.face);
        let ext = pmax(e[1], e[2]);
        let (y, z) = (h.local[1], h.local[2] - self.zc);
        if h.face != self.front {
            // Back and edges: galvanised metal.
            let g = detail(y, z, 300.0, ext, self.pole.seed);
            return (n, scale([0.6, 0.61, 0.62], 1.0 + 0.25 * g));
        }
        let inset = self.inside(y, z);
        let a = 0.5 * self.size;
        let border = 1.0 - ((inset - 0.14 * a) / pmax(ext, 1e-6) + 0.5).clamp(0.0, 1.0) as f32;
        let rim = 1.0 - ((inset - 0.02) / pmax(ext, 1e-6) + 0.5).clamp(0.0, 1.0) as f32;
        let mut c = mix(self.field, self.border, border);
        c = mix(c, [0.9, 0.9, 0.9], 0.5 * rim);
        let sym = match self.shape {
            SignShape::Square => pmax(
                filtered_rect(y, z, -0.12 * a, 0.12 * a, -0.55 * a, 0.55 * a, e[1], e[2]),
                filtered_rect(y, z, -0.12 * a, 0.45 * a, 0.2 * a, 0.55 * a, e[1], e[2]),
            ),
            SignShape::Circle => filtered_rect(y, z, -0.6 * a, 0.6 * a, -0.13 * a, 0.13 * a, e[1], e[2]),
            SignShape::Triangle => filtered_rect(y, z, -0.07 * a, 0.07 * a, -0.35 * a, 0.2 * a, e[1], e[2]),
        };
        c = mix(c, self.symbol, sym);
        // Weathering: a little multi-scale grain on the printed face too.
        let g = detail(y, z, 400.0, ext, self.pole.seed ^ 0x51);
        (n, scale(c, 1.0 + 0.12 * g))
    }
}

/// What a static object is.
#[derive(Clone, Debug)]
pub enum Object {
    Building(Building),
    Car(Car),
    Pole(Pole),
    Sign(Sign),
    /// A pedestrian or cyclist (people.rs).
    Person(Person),
    /// Scenery (scenery.rs): trees and hedges (vegetation), fences and low walls, overpass parts.
    Tree(Tree),
    Hedge(BoxSet),
    Fence(BoxSet),
    Bridge(BoxSet),
}

impl Object {
    pub fn class(&self, part: u8) -> SurfaceClass {
        match self {
            Object::Building(_) => SurfaceClass::Building,
            Object::Car(_) => SurfaceClass::Car,
            Object::Person(_) => SurfaceClass::Person,
            Object::Pole(_) => SurfaceClass::Pole,
            Object::Sign(_) => {
                if part == 1 {
                    SurfaceClass::Sign
                } else {
                    SurfaceClass::Pole
                }
            }
            Object::Tree(_) | Object::Hedge(_) => SurfaceClass::Vegetation,
            Object::Fence(_) => SurfaceClass::Wall,
            Object::Bridge(_) => SurfaceClass::Bridge,
        }
    }

    /// World-xy bounding box `(x0, x1, y0, y1)`.
    pub fn aabb_xy(&self) -> (f64, f64, f64, f64) {
        let obb = |fr: &Frame2, b: &Aabb| {
            let mut r = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
            for (lx, ly) in [(b.lo[0], b.lo[1]), (b.lo[0], b.hi[1]), (b.hi[0], b.lo[1]), (b.hi[0], b.hi[1])] {
                let (x, y) = fr.world_point(lx, ly);
                r = (pmin(r.0, x), pmax(r.1, x), pmin(r.2, y), pmax(r.3, y));
            }
            r
        };
        match self {
            Object::Building(b) => obb(&b.frame, &b.aabb()),
            Object::Car(c) => obb(&c.frame, &c.model.bound),
            Object::Person(p) => obb(&p.frame, &p.bound),
            Object::Pole(p) => p.aabb_xy(),
            Object::Sign(s) => s.aabb_xy(),
            Object::Tree(t) => t.aabb_xy(),
            Object::Hedge(p) | Object::Fence(p) | Object::Bridge(p) => obb(&p.frame, &p.bound),
        }
    }

    /// A yaw frame and local box enclosing the object (for screen-space culling).
    pub fn bound(&self) -> (Frame2, Aabb) {
        match self {
            Object::Building(b) => (b.frame, b.aabb()),
            Object::Car(c) => (c.frame, c.model.bound),
            Object::Person(p) => (p.frame, p.bound),
            Object::Pole(_) | Object::Sign(_) => {
                let (x0, x1, y0, y1) = self.aabb_xy();
                (Frame2::new(0.0, 0.0, 0.0), Aabb::new([x0, y0, 0.0], [x1, y1, self.zmax()]))
            }
            Object::Tree(t) => t.bound(),
            Object::Hedge(p) | Object::Fence(p) | Object::Bridge(p) => (p.frame, p.bound),
        }
    }

    /// Ground footprint for the grid: bounding box, top, and the rotated rectangle where tighter.
    pub fn footprint(&self) -> Footprint {
        let quad = |fr: &Frame2, b: &Aabb| {
            [(b.lo[0], b.lo[1]), (b.hi[0], b.lo[1]), (b.hi[0], b.hi[1]), (b.lo[0], b.hi[1])]
                .map(|(x, y)| fr.world_point(x, y))
        };
        let poly = match self {
            Object::Building(b) => Some(quad(&b.frame, &b.aabb())),
            Object::Car(c) => Some(quad(&c.frame, &c.model.bound)),
            Object::Person(p) => Some(quad(&p.frame, &p.bound)),
            Object::Hedge(p) | Object::Fence(p) | Object::Bridge(p) => Some(quad(&p.frame, &p.bound)),
            _ => None,
        };
        let (x0, x1, y0, y1) = self.aabb_xy();
        Footprint { x0, x1, y0, y1, ztop: self.zmax(), poly }
    }

    pub fn zmax(&self) -> f64 {
        match self {
            Object::Building(b) => b.h,
            Object::Car(c) => c.model.height(),
            Object::Person(p) => p.height(),
            Object::Pole(p) => p.h,
            Object::Sign(s) => pmax(s.plate.hi[2], s.pole.h),
            Object::Tree(t) => t.zmax(),
            Object::Hedge(p) | Object::Fence(p) | Object::Bridge(p) => p.zmax(),
        }
    }

    #[inline(always)]
    pub fn intersect(&self, r: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        match self {
            Object::Building(b) => b.intersect(r, tmin, tmax),
            Object::Car(c) => c.model.intersect_local(&c.frame.local_ray(r), tmin, tmax),
            Object::Person(p) => p.intersect(r, tmin, tmax),
            Object::Pole(p) => p.intersect(r, tmin, tmax),
            Object::Sign(s) => s.intersect(r, tmin, tmax),
            Object::Tree(t) => t.intersect(r, tmin, tmax),
            Object::Hedge(p) | Object::Fence(p) | Object::Bridge(p) => p.intersect(r, tmin, tmax),
        }
    }

    /// World normal and albedo at a hit; `w` = footprint (m) across the ray at the hit.
    #[inline(always)]
    pub fn shade(&self, r: &Ray, h: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        match self {
            Object::Building(b) => b.shade(r, h, w),
            Object::Car(c) => {
                let (n, col) = c.model.shade(&c.frame.local_od(r), h, w);
                (c.frame.world_dir(n), col)
            }
            Object::Pole(p) => p.shade(r, h, w),
            Object::Sign(s) => s.shade(r, h, w),
            Object::Person(p) => p.shade(r, h, w),
            Object::Tree(t) => t.shade(r, h, w),
            Object::Hedge(p) | Object::Fence(p) | Object::Bridge(p) => p.shade(r, h, w),
        }
    }
}
