//! Vehicles of parked and moving traffic: a [`VehicleModel`] is a car ([`CarModel`]) or a heavy
//! vehicle ([`HeavyKind`]: high-roof van, box truck, bus, tractor-trailer) built from a few boxes,
//! in the same local frame (x forward, y left, z up, origin at the footprint's centre on the ground).
//!
//! A heavy vehicle's bodies (cab, cargo box, trailer, bus body) are tested first and its low parts
//! (wheels, chassis rails, tank, landing legs, underride bar) only where the ray enters their joint
//! box before the best hit; the road stays visible under cargo boxes and trailers.

use super::geom::{face_normal, Aabb, Ray};
use super::objects::{face_ext, CarModel, RawHit};
use super::rng::Rng;
use super::texture::{
    detail, filtered_box, filtered_disc, filtered_pulse, filtered_rect, mix, pmax, pmin, scale, Periodic, Rgb,
};

/// A parked or moving vehicle's shape and paint.
#[derive(Clone, Debug)]
pub struct VehicleModel {
    pub len: f64,
    pub wid: f64,
    /// Local box enclosing every part.
    pub bound: Aabb,
    body: Body,
}

/// Cars inline (the common case, no indirection in the hot loop), heavy vehicles boxed.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum Body {
    Car(CarModel),
    Heavy(Box<HeavyModel>),
}

impl VehicleModel {
    /// A car (the classic draws: exactly [`CarModel::generate`]'s).
    pub fn car(rng: &mut Rng) -> Self {
        let c = CarModel::generate(rng);
        Self { len: c.len, wid: c.wid, bound: c.bound, body: Body::Car(c) }
    }

    pub fn heavy(rng: &mut Rng, kind: HeavyKind) -> Self {
        let h = HeavyModel::generate(rng, kind);
        Self { len: 2.0 * h.hl, wid: 2.0 * h.hw, bound: h.bound, body: Body::Heavy(Box::new(h)) }
    }

    /// `car` unless a draw of `share` (from `rng`) makes it a heavy vehicle of a random kind.
    pub fn heavy_or(rng: &mut Rng, share: f64, car: VehicleModel) -> Self {
        if share > 0.0 && rng.chance(share) {
            let kind = HeavyKind::draw(rng);
            Self::heavy(rng, kind)
        } else {
            car
        }
    }

    pub fn heavy_kind(&self) -> Option<HeavyKind> {
        match &self.body {
            Body::Car(_) => None,
            Body::Heavy(h) => Some(h.kind),
        }
    }

    pub fn height(&self) -> f64 {
        match &self.body {
            Body::Car(c) => c.height(),
            Body::Heavy(h) => h.bound.hi[2],
        }
    }

    /// Intersection with the ray already in the vehicle's local frame.
    #[inline(always)]
    pub fn intersect_local(&self, lr: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        match &self.body {
            Body::Car(c) => c.intersect_local(lr, tmin, tmax),
            Body::Heavy(h) => h.intersect_local(lr, tmin, tmax),
        }
    }

    /// Local normal and albedo at a hit of the ray `lr` (in the vehicle's frame).
    #[inline(always)]
    pub fn shade(&self, lr: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        match &self.body {
            Body::Car(c) => c.shade(lr, raw, w),
            Body::Heavy(h) => h.shade(lr, raw, w),
        }
    }
}

/// Heavy vehicle kinds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeavyKind {
    /// High-roof panel van: 5.4–6.9 m long, 1.95–2.08 m wide, 2.45–2.75 m tall.
    Van,
    /// Cab and tall cargo box: 6–9 m, 2.4–2.55 m, 3–3.8 m.
    BoxTruck,
    /// City bus with a window band: 10–12 m, ~2.5 m, 2.9–3.2 m.
    Bus,
    /// Tractor and trailer (rigid): 13–16 m, ~2.55 m, 3.8–4.1 m, the road visible under the trailer.
    Semi,
}

impl HeavyKind {
    /// A kind drawn with the traffic mix's weights (vans 25 %, box trucks 35 %, buses and
    /// tractor-trailers 20 % each).
    pub fn draw(rng: &mut Rng) -> Self {
        match rng.below(20) {
            0..=4 => HeavyKind::Van,
            5..=11 => HeavyKind::BoxTruck,
            12..=15 => HeavyKind::Bus,
            _ => HeavyKind::Semi,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    /// Truck / tractor cab.
    Cab,
    /// Box truck cargo box or trailer.
    Cargo,
    /// Bus or van body.
    Body,
    /// Van bonnet.
    Hood,
    Chassis,
    Tank,
    /// Rear underride guard.
    Bar,
    Wheel,
}

#[derive(Clone, Copy, Debug)]
struct Part {
    b: Aabb,
    role: Role,
    /// Wheels: the axle's x.
    wx: f64,
}

const DARK: Rgb = [0.09, 0.09, 0.10];

const CAB_PAINTS: [Rgb; 8] = [
    [0.88, 0.88, 0.86],
    [0.66, 0.10, 0.08],
    [0.12, 0.22, 0.50],
    [0.22, 0.23, 0.25],
    [0.86, 0.68, 0.12],
    [0.16, 0.36, 0.21],
    [0.62, 0.63, 0.65],
    [0.84, 0.42, 0.10],
];

const CARGO_PAINTS: [Rgb; 8] = [
    [0.88, 0.88, 0.86],
    [0.85, 0.86, 0.86],
    [0.72, 0.73, 0.74],
    [0.60, 0.62, 0.64],
    [0.15, 0.30, 0.60],
    [0.62, 0.13, 0.10],
    [0.20, 0.42, 0.26],
    [0.26, 0.26, 0.28],
];

const BUS_PAINTS: [Rgb; 6] = [
    [0.88, 0.70, 0.10],
    [0.72, 0.11, 0.08],
    [0.88, 0.88, 0.86],
    [0.15, 0.30, 0.62],
    [0.20, 0.50, 0.30],
    [0.70, 0.72, 0.74],
];

/// A heavy vehicle: bodies `parts[..n_upper]`, low parts after them inside `low`.
#[derive(Clone, Debug)]
pub struct HeavyModel {
    pub kind: HeavyKind,
    parts: Vec<Part>,
    n_upper: usize,
    bound: Aabb,
    low: Aabb,
    hl: f64,
    hw: f64,
    wheel_r: f64,
    /// x of every axle (wheel arches on the bodies' sides).
    axles: Vec<f64>,
    paint: Rgb,
    cargo: Rgb,
    accent: Rgb,
    /// Livery band on the cargo / bus sides (z range), if any.
    stripe: Option<(f64, f64)>,
    /// Pitch of the cargo sides' ribs and of the bus windows (m).
    rib: f64,
    seed: u32,
}

fn wheel_pair(low: &mut Vec<Part>, axles: &mut Vec<f64>, x: f64, r: f64, y_out: f64, tyre_w: f64) {
    axles.push(x);
    for (ya, yb) in [(y_out - tyre_w, y_out), (-y_out, -(y_out - tyre_w))] {
        low.push(Part { b: Aabb::new([x - r, ya, 0.0], [x + r, yb, 2.0 * r]), role: Role::Wheel, wx: x });
    }
}

fn part(role: Role, x0: f64, x1: f64, hy: f64, z0: f64, z1: f64) -> Part {
    Part { b: Aabb::new([x0, -hy, z0], [x1, hy, z1]), role, wx: 0.0 }
}

impl HeavyModel {
    pub fn generate(rng: &mut Rng, kind: HeavyKind) -> Self {
        let mut upper = Vec::new();
        let mut low = Vec::new();
        let mut axles = Vec::new();
        let (hl, hw, r);
        let mut stripe = None;
        let mut rib = rng.range(0.6, 1.2);
        let mut paint = scale(rng.pick(&CAB_PAINTS), rng.range(0.92, 1.06) as f32);
        let cargo = scale(rng.pick(&CARGO_PAINTS), rng.range(0.93, 1.05) as f32);
        let accent = rng.pick(&CAB_PAINTS);
        match kind {
            HeavyKind::Van => {
                hl = 0.5 * rng.range(5.4, 6.9);
                hw = 0.5 * rng.range(1.95, 2.08);
                let h = rng.range(2.45, 2.75);
                r = rng.range(0.33, 0.36);
                let z0 = 0.32;
                let bonnet = rng.range(0.75, 0.95);
                upper.push(part(Role::Body, -hl, hl - bonnet, hw, z0, h));
                upper.push(part(Role::Hood, hl - bonnet, hl, hw - 0.03, z0, rng.range(1.0, 1.15)));
                wheel_pair(&mut low, &mut axles, hl - 0.95, r, hw - 0.05, 0.22);
                wheel_pair(&mut low, &mut axles, -hl + rng.range(1.0, 1.35), r, hw - 0.05, 0.22);
            }
            HeavyKind::BoxTruck => {
                hl = 0.5 * rng.range(6.0, 9.0);
                hw = 0.5 * rng.range(2.4, 2.55);
                let h = rng.range(3.0, 3.8);
                r = rng.range(0.45, 0.5);
                let cab_len = rng.range(1.9, 2.3);
                let box_z0 = rng.range(1.0, 1.15);
                upper.push(part(Role::Cab, hl - cab_len, hl, hw - 0.06, 0.5, rng.range(2.5, 2.9)));
                upper.push(part(Role::Cargo, -hl, hl - cab_len - 0.12, hw, box_z0, h));
                if rng.chance(0.4) {
                    let a = box_z0 + rng.range(0.3, 1.2);
                    stripe = Some((a, a + rng.range(0.15, 0.5)));
                }
                low.push(part(Role::Chassis, -hl + 0.2, hl - cab_len + 0.05, 0.45, 0.62, box_z0));
                low.push(part(Role::Bar, -hl + 0.04, -hl + 0.18, hw - 0.12, 0.42, 0.58));
                for y in [-0.42, 0.3] {
                    let b = Aabb::new([-hl + 0.06, y, 0.58], [-hl + 0.16, y + 0.12, box_z0]);
                    low.push(Part { b, role: Role::Chassis, wx: 0.0 });
                }
                wheel_pair(&mut low, &mut axles, hl - 1.15, r, hw - 0.08, 0.3);
                wheel_pair(&mut low, &mut axles, -hl + pmax(1.5, 0.3 * 2.0 * hl), r, hw - 0.04, 0.58);
            }
            HeavyKind::Bus => {
                hl = 0.5 * rng.range(10.0, 12.0);
                hw = 0.5 * rng.range(2.48, 2.55);
                let h = rng.range(2.9, 3.2);
                r = 0.5;
                paint = scale(rng.pick(&BUS_PAINTS), rng.range(0.93, 1.05) as f32);
                rib = rng.range(1.1, 1.45);
                if rng.chance(0.5) {
                    stripe = Some((0.32 + 0.62, 0.32 + 0.74));
                }
                upper.push(part(Role::Body, -hl, hl, hw, 0.32, h));
                wheel_pair(&mut low, &mut axles, hl - 2.6, r, hw - 0.04, 0.3);
                wheel_pair(&mut low, &mut axles, -hl + 3.1, r, hw - 0.04, 0.58);
            }
            HeavyKind::Semi => {
                hl = 0.5 * rng.range(13.0, 16.0);
                hw = 0.5 * rng.range(2.5, 2.55);
                r = 0.5;
                let cab_len = rng.range(2.2, 2.5);
                let ltr = 2.0 * hl - cab_len - rng.range(0.7, 1.0);
                let tz0 = rng.range(1.15, 1.3);
                let front = -hl + ltr;
                upper.push(part(Role::Cab, hl - cab_len, hl, hw - 0.05, 0.6, rng.range(3.0, 3.6)));
                upper.push(part(Role::Cargo, -hl, front, hw, tz0, rng.range(3.8, 4.1)));
                if rng.chance(0.4) {
                    let a = tz0 + rng.range(0.3, 1.5);
                    stripe = Some((a, a + rng.range(0.2, 0.6)));
                }
                let x_drive = front - 1.5;
                let x_front = hl - 1.3;
                low.push(part(Role::Chassis, x_drive - 1.2, hl - cab_len + 0.05, 0.5, 0.65, 1.1));
                let (t0, t1) = (x_drive + r + 0.15, x_front - r - 0.15);
                if t1 - t0 > 0.5 {
                    low.push(Part {
                        b: Aabb::new([t0, -(hw - 0.25), 0.45], [t1, -0.5, 1.0]),
                        role: Role::Tank,
                        wx: 0.0,
                    });
                }
                let x_leg = x_drive - r - 0.7;
                for y in [-0.97, 0.85] {
                    low.push(Part {
                        b: Aabb::new([x_leg - 0.08, y, 0.22], [x_leg + 0.08, y + 0.12, tz0]),
                        role: Role::Chassis,
                        wx: 0.0,
                    });
                }
                low.push(part(Role::Bar, -hl + 0.05, -hl + 0.2, hw - 0.1, 0.45, 0.6));
                for y in [-0.5, 0.38] {
                    low.push(Part {
                        b: Aabb::new([-hl + 0.08, y, 0.6], [-hl + 0.18, y + 0.12, tz0]),
                        role: Role::Chassis,
                        wx: 0.0,
                    });
                }
                wheel_pair(&mut low, &mut axles, x_front, r, hw - 0.07, 0.3);
                wheel_pair(&mut low, &mut axles, x_drive, r, hw - 0.2, 0.58);
                for i in 0..3 {
                    wheel_pair(&mut low, &mut axles, -hl + 1.3 + 1.31 * i as f64, r, hw - 0.04, 0.58);
                }
            }
        }
        let n_upper = upper.len();
        let low_box = low.iter().skip(1).fold(low[0].b, |b, p| b.union(&p.b));
        let bound = upper.iter().fold(low_box, |b, p| b.union(&p.b));
        let mut parts = upper;
        parts.extend(low);
        Self {
            kind,
            parts,
            n_upper,
            bound,
            low: low_box,
            hl,
            hw,
            wheel_r: r,
            axles,
            paint,
            cargo,
            accent,
            stripe,
            rib,
            seed: rng.next_u64() as u32,
        }
    }

    #[inline(always)]
    pub fn intersect_local(&self, lr: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        let (t0, t1) = self.bound.span(lr)?;
        if t1 <= tmin || t0 >= tmax {
            return None;
        }
        let mut best: Option<RawHit> = None;
        let mut tm = tmax;
        for (i, p) in self.parts[..self.n_upper].iter().enumerate() {
            if let Some((t, face)) = p.b.hit(lr, tmin, tm) {
                best = Some(RawHit { t, part: i as u8, face });
                tm = t;
            }
        }
        if let Some((l0, l1)) = self.low.span(lr) {
            if l0 < tm && l1 > tmin {
                for (i, p) in self.parts.iter().enumerate().skip(self.n_upper) {
                    if let Some((t, face)) = p.b.hit(lr, tmin, tm) {
                        best = Some(RawHit { t, part: i as u8, face });
                        tm = t;
                    }
                }
            }
        }
        best
    }

    /// Dark wheel arches around the axles on a body side at `(x, z)`.
    #[inline(always)]
    fn arches(&self, mut c: Rgb, x: f64, z: f64, ext: f64) -> Rgb {
        let r = self.wheel_r;
        for &ax in &self.axles {
            let dx = x - ax;
            if dx.abs() < r + 0.1 + ext {
                let dz = z - r;
                c = mix(c, [0.04, 0.04, 0.04], filtered_disc((dx * dx + dz * dz).sqrt(), r + 0.07, ext));
            }
        }
        c
    }

    #[inline(always)]
    pub fn shade(&self, lr: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        let part = &self.parts[raw.part as usize];
        let f = raw.face;
        let p = lr.at(raw.t);
        let (x, y, z) = (p[0], p[1], p[2]);
        let e = face_ext(w, &lr.d, f);
        let emax = pmax(pmax(e[0], e[1]), e[2]);
        let dirt = detail(x + 0.6 * y, z + 0.8 * y, 200.0, emax, self.seed);
        let b = &part.b;
        let (z0, z1) = (b.lo[2], b.hi[2]);
        let hw = b.hi[1];
        let glass = |z: f64, g0: f64, g1: f64| {
            let refl = ((z - g0) / (g1 - g0)).clamp(0.0, 1.0) as f32;
            scale([0.07, 0.08, 0.10], (0.8 + 1.2 * refl) * (1.0 + 0.3 * dirt))
        };
        let plate = |c: Rgb, zp: f64| {
            let m = filtered_rect(y, z, -0.26, 0.26, zp, zp + 0.11, e[1], e[2]);
            mix(c, [0.9, 0.9, 0.86], m)
        };
        let c = match part.role {
            Role::Cab => {
                let mut c = scale(self.paint, 1.0 + 0.1 * dirt);
                let ws1 = pmin(z1 - 0.15, 2.85);
                let ws0 = ws1 - 0.95;
                c = mix(c, DARK, filtered_box(z, z0 - 1.0, z0 + 0.25, e[2]));
                match f {
                    1 => {
                        let screen = filtered_rect(y, z, -hw + 0.1, hw - 0.1, ws0, ws1, e[1], e[2]);
                        let grille = filtered_rect(y, z, -hw + 0.4, hw - 0.4, z0 + 0.45, ws0 - 0.2, e[1], e[2]);
                        let slats = 0.6 + 0.4 * filtered_pulse(z, 0.06, 0.0, 0.03, e[2]);
                        let lights = filtered_rect(y.abs(), z, hw - 0.45, hw - 0.1, z0 + 0.3, z0 + 0.5, e[1], e[2]);
                        c = mix(c, scale([0.14, 0.14, 0.15], slats), grille);
                        c = mix(c, [0.92, 0.92, 0.85], lights);
                        c = plate(c, z0 + 0.05);
                        mix(c, glass(z, ws0, ws1), screen)
                    }
                    2 | 3 => {
                        let x1 = b.hi[0];
                        let win = filtered_rect(x, z, x1 - 1.25, x1 - 0.15, ws0 + 0.05, ws1 - 0.05, e[0], e[2]);
                        let seams = (filtered_box(x, x1 - 1.36, x1 - 1.34, e[0])
                            + filtered_box(x, x1 - 0.09, x1 - 0.07, e[0]))
                            * filtered_box(z, z0 + 0.3, ws1, e[2]);
                        c = mix(c, scale(c, 0.45), pmin(seams, 1.0));
                        c = self.arches(c, x, z, pmax(e[0], e[2]));
                        mix(c, glass(z, ws0, ws1), win)
                    }
                    0 => scale(c, 0.8),
                    _ => c,
                }
            }
            Role::Cargo => {
                let mut c = scale(self.cargo, 1.0 + 0.08 * dirt);
                match f {
                    2 | 3 => {
                        let ribs = Periodic::new(x, self.rib, 1.0 / self.rib, e[0]).cover(0.0, 0.04);
                        c = mix(c, scale(c, 0.78), ribs);
                        if let Some((a, bb)) = self.stripe {
                            c = mix(c, self.accent, filtered_box(z, a, bb, e[2]));
                        }
                        c = mix(c, [0.35, 0.35, 0.36], filtered_box(z, z0 - 1.0, z0 + 0.14, e[2]));
                        c = mix(c, [0.62, 0.63, 0.64], filtered_box(z, z1 - 0.08, z1 + 1.0, e[2]));
                        let marker =
                            filtered_pulse(x, 3.0, 0.0, 0.1, e[0]) * filtered_box(z, z0 + 0.16, z0 + 0.24, e[2]);
                        c = mix(c, [0.95, 0.55, 0.05], marker);
                        self.arches(c, x, z, pmax(e[0], e[2]))
                    }
                    0 => {
                        let frame = 1.0 - filtered_rect(y, z, -hw + 0.07, hw - 0.07, z0 + 0.08, z1 - 0.08, e[1], e[2]);
                        c = mix(c, [0.55, 0.56, 0.57], frame);
                        let seam = filtered_box(y, -0.012, 0.012, e[1]);
                        let rods = (filtered_box(y.abs(), 0.2 * hw, 0.2 * hw + 0.03, e[1])
                            + filtered_box(y.abs(), 0.8 * hw, 0.8 * hw + 0.03, e[1]))
                            * filtered_box(z, z0 + 0.1, z1 - 0.1, e[2]);
                        c = mix(c, DARK, seam);
                        c = mix(c, [0.7, 0.71, 0.72], pmin(rods, 1.0));
                        let tail = filtered_rect(y.abs(), z, hw - 0.38, hw - 0.1, z0 + 0.01, z0 + 0.08, e[1], e[2]);
                        mix(c, [0.78, 0.07, 0.05], tail)
                    }
                    4 => DARK,
                    5 => scale(c, 0.85),
                    _ => c,
                }
            }
            Role::Body if self.kind == HeavyKind::Bus => self.shade_bus(b, f, x, y, z, e, dirt),
            Role::Body => {
                // Van body.
                let mut c = scale(self.paint, 1.0 + 0.1 * dirt);
                c = mix(c, DARK, filtered_box(z, z0 - 1.0, z0 + 0.18, e[2]));
                let x1 = b.hi[0];
                let (ws0, ws1) = (1.15, pmin(1.95, z1 - 0.25));
                match f {
                    2 | 3 => {
                        let win = filtered_rect(x, z, x1 - 1.25, x1 - 0.08, 1.2, ws1 - 0.07, e[0], e[2]);
                        let seams = (filtered_box(x, x1 - 1.33, x1 - 1.31, e[0])
                            + filtered_box(x, x1 - 2.72, x1 - 2.7, e[0]))
                            * filtered_box(z, z0 + 0.18, ws1, e[2]);
                        c = mix(c, scale(c, 0.45), pmin(seams, 1.0));
                        c = self.arches(c, x, z, pmax(e[0], e[2]));
                        mix(c, glass(z, 1.2, ws1), win)
                    }
                    1 => mix(c, glass(z, ws0, ws1), filtered_rect(y, z, -hw + 0.1, hw - 0.1, ws0, ws1, e[1], e[2])),
                    0 => {
                        let seam = filtered_box(y, -0.01, 0.01, e[1]) * filtered_box(z, z0 + 0.18, z1 - 0.1, e[2]);
                        c = mix(c, scale(c, 0.4), seam);
                        let win = filtered_rect(y.abs(), z, 0.1, hw - 0.22, 1.45, pmin(2.05, z1 - 0.3), e[1], e[2]);
                        let tail = filtered_rect(y.abs(), z, hw - 0.14, hw + 1.0, 0.65, 1.35, e[1], e[2]);
                        c = mix(c, [0.78, 0.07, 0.05], tail);
                        c = plate(c, 0.55);
                        mix(c, glass(z, 1.45, 2.05), win)
                    }
                    _ => scale(c, 0.95),
                }
            }
            Role::Hood => {
                let mut c = scale(self.paint, 1.0 + 0.1 * dirt);
                match f {
                    1 => {
                        c = mix(c, DARK, filtered_box(z, z0 - 1.0, z0 + 0.22, e[2]));
                        let grille = filtered_rect(y, z, -hw + 0.45, hw - 0.45, 0.62, 0.9, e[1], e[2]);
                        let slats = 0.6 + 0.4 * filtered_pulse(z, 0.04, 0.0, 0.02, e[2]);
                        c = mix(c, scale([0.14, 0.14, 0.15], slats), grille);
                        let lights = filtered_rect(y.abs(), z, hw - 0.42, hw - 0.08, 0.78, 0.97, e[1], e[2]);
                        c = mix(c, [0.92, 0.92, 0.85], lights);
                        plate(c, z0 + 0.04)
                    }
                    2 | 3 => {
                        c = mix(c, DARK, filtered_box(z, z0 - 1.0, z0 + 0.18, e[2]));
                        self.arches(c, x, z, pmax(e[0], e[2]))
                    }
                    _ => c,
                }
            }
            Role::Chassis => scale(DARK, 1.0 + 0.25 * dirt),
            Role::Tank => {
                let bands = filtered_pulse(x, 0.6, 0.0, 0.04, e[0]);
                scale(mix([0.70, 0.71, 0.72], [0.4, 0.4, 0.42], bands), 1.0 + 0.15 * dirt)
            }
            Role::Bar => {
                if f <= 1 {
                    let red = filtered_pulse(y, 0.5, 0.0, 0.25, e[1]);
                    mix([0.9, 0.9, 0.88], [0.75, 0.08, 0.06], red)
                } else {
                    DARK
                }
            }
            Role::Wheel => {
                let r = self.wheel_r;
                let tyre = [0.05, 0.05, 0.05];
                if f == 2 || f == 3 {
                    let (dx, dz) = (x - part.wx, z - r);
                    let rr = (dx * dx + dz * dz).sqrt();
                    let ext = pmax(e[0], e[2]);
                    let outside = 1.0 - filtered_disc(rr, r, ext);
                    let mut c = mix(tyre, [0.52, 0.53, 0.55], filtered_disc(rr, 0.58 * r, ext));
                    c = mix(c, [0.2, 0.2, 0.21], filtered_disc(rr, 0.2 * r, ext));
                    mix(c, [0.03, 0.03, 0.03], outside)
                } else {
                    let tread = filtered_pulse(x + z, 0.05, 0.0, 0.02, pmax(e[0], e[2]));
                    scale(tyre, 1.0 + 0.6 * tread)
                }
            }
        };
        (face_normal(f), c)
    }

    /// Albedo of a bus body at a hit on face `f`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn shade_bus(&self, b: &Aabb, f: u8, x: f64, y: f64, z: f64, e: [f64; 3], dirt: f32) -> Rgb {
        let (z0, z1, hl, hw) = (b.lo[2], b.hi[2], b.hi[0], b.hi[1]);
        let mut c = scale(self.paint, 1.0 + 0.08 * dirt);
        c = mix(c, DARK, filtered_box(z, z0 - 1.0, z0 + 0.15, e[2]));
        let glass = |z: f64, g0: f64, g1: f64| {
            let refl = ((z - g0) / (g1 - g0)).clamp(0.0, 1.0) as f32;
            scale([0.07, 0.08, 0.10], (0.8 + 1.2 * refl) * (1.0 + 0.3 * dirt))
        };
        let (win0, win1) = (z0 + 0.85, z1 - 0.3);
        match f {
            2 | 3 => {
                if let Some((a, bb)) = self.stripe {
                    c = mix(c, self.accent, filtered_box(z, a, bb, e[2]));
                }
                let band = filtered_rect(x, z, -hl + 0.5, hl - 0.35, win0, win1, e[0], e[2]);
                let pillars = Periodic::new(x, self.rib, 1.0 / self.rib, e[0]).cover(0.0, 0.12);
                let mut win = mix(glass(z, win0, win1), DARK, pillars);
                if f == 2 {
                    // Doors on the kerb side: the front and the middle one.
                    let doors =
                        pmin(filtered_box(x, hl - 1.55, hl - 0.35, e[0]) + filtered_box(x, -0.65, 0.65, e[0]), 1.0)
                            * filtered_box(z, z0 + 0.05, win1, e[2]);
                    let leaf = mix(DARK, glass(z, z0, win1), filtered_pulse(x, 0.6, 0.06, 0.54, e[0]));
                    c = mix(c, leaf, doors);
                    win = mix(win, leaf, doors);
                }
                c = mix(c, win, band);
                self.arches(c, x, z, pmax(e[0], e[2]))
            }
            1 => {
                let screen = filtered_rect(y, z, -hw + 0.08, hw - 0.08, z0 + 0.75, z1 - 0.42, e[1], e[2]);
                let sign = filtered_rect(y, z, -hw + 0.3, hw - 0.3, z1 - 0.38, z1 - 0.12, e[1], e[2]);
                let text = filtered_pulse(y, 0.09, 0.0, 0.05, e[1]) * filtered_box(z, z1 - 0.31, z1 - 0.19, e[2]);
                let lights = filtered_rect(y.abs(), z, hw - 0.42, hw - 0.1, z0 + 0.25, z0 + 0.42, e[1], e[2]);
                c = mix(c, [0.92, 0.92, 0.85], lights);
                c = mix(c, glass(z, z0 + 0.75, z1 - 0.42), screen);
                mix(c, mix([0.05, 0.05, 0.05], [0.95, 0.6, 0.1], text), sign)
            }
            0 => {
                let win = filtered_rect(y, z, -hw + 0.25, hw - 0.25, z1 - 1.1, z1 - 0.35, e[1], e[2]);
                let tail = filtered_rect(y.abs(), z, hw - 0.18, hw - 0.04, z0 + 0.35, z0 + 1.2, e[1], e[2]);
                let grille = filtered_rect(y, z, -hw + 0.45, hw - 0.45, z0 + 0.3, z0 + 0.7, e[1], e[2]);
                let slats = 0.6 + 0.4 * filtered_pulse(z, 0.05, 0.0, 0.025, e[2]);
                c = mix(c, scale(DARK, slats), grille);
                c = mix(c, [0.78, 0.07, 0.05], tail);
                c = mix(c, [0.9, 0.9, 0.86], filtered_rect(y, z, -0.26, 0.26, z0 + 0.75, z0 + 0.86, e[1], e[2]));
                mix(c, glass(z, z1 - 1.1, z1 - 0.35), win)
            }
            _ => mix(c, [0.55, 0.56, 0.57], 0.6),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KINDS: [HeavyKind; 4] = [HeavyKind::Van, HeavyKind::BoxTruck, HeavyKind::Bus, HeavyKind::Semi];

    #[test]
    fn heavy_vehicles_have_their_sizes_and_stand_on_the_ground() {
        let mut rng = Rng::new(5);
        for _ in 0..50 {
            for kind in KINDS {
                let v = VehicleModel::heavy(&mut rng, kind);
                let (l, w, h) = (v.len, v.wid, v.height());
                let ok = match kind {
                    HeavyKind::Van => {
                        (5.4..=6.9).contains(&l) && (1.95..=2.08).contains(&w) && (2.45..=2.75).contains(&h)
                    }
                    HeavyKind::BoxTruck => {
                        (6.0..=9.0).contains(&l) && (2.4..=2.55).contains(&w) && (3.0..=3.8).contains(&h)
                    }
                    HeavyKind::Bus => {
                        (10.0..=12.0).contains(&l) && (2.48..=2.55).contains(&w) && (2.9..=3.2).contains(&h)
                    }
                    HeavyKind::Semi => {
                        (13.0..=16.0).contains(&l) && (2.5..=2.55).contains(&w) && (3.8..=4.1).contains(&h)
                    }
                };
                assert!(ok, "{kind:?}: {l} × {w} × {h}");
                let b = &v.bound;
                assert!(b.lo[2] == 0.0 && (b.hi[0] - b.lo[0] - l).abs() < 1e-9 && (b.hi[1] - b.lo[1] - w).abs() < 1e-9);
                assert_eq!(v.heavy_kind(), Some(kind));
            }
        }
    }

    #[test]
    fn the_road_is_seen_under_a_trailer_and_the_rear_face_is_hit() {
        let mut rng = Rng::new(9);
        for _ in 0..20 {
            let v = VehicleModel::heavy(&mut rng, HeavyKind::Semi);
            let hl = 0.5 * v.len;
            // Sideways at 0.9 m height between the tractor's drive axle and the trailer's axles.
            let r = Ray::new([-hl + 6.5, -10.0, 0.9], [0.0, 1.0, 0.0]);
            assert!(v.intersect_local(&r, 1e-6, 100.0).is_none(), "something under the trailer");
            // From behind at 2 m: the trailer's rear doors, with a normal towards the ray.
            let r = Ray::new([-hl - 5.0, 0.3, 2.0], [1.0, 0.0, 0.0]);
            let h = v.intersect_local(&r, 1e-6, 100.0).expect("rear face");
            assert!((h.t - 5.0).abs() < 1e-9);
            let (n, c) = v.shade(&r, &h, 1e-3);
            assert_eq!(n, [-1.0, 0.0, 0.0]);
            assert!(c.iter().all(|&x| (0.0..=1.0).contains(&x)));
            // The underride bar at 0.5 m.
            let r = Ray::new([-hl - 5.0, 0.0, 0.52], [1.0, 0.0, 0.0]);
            assert!((v.intersect_local(&r, 1e-6, 100.0).expect("bar").t - 5.05).abs() < 1e-9);
        }
    }

    #[test]
    fn every_part_shades_to_valid_colours() {
        let mut rng = Rng::new(2);
        for kind in KINDS {
            let v = VehicleModel::heavy(&mut rng, kind);
            let b = v.bound;
            let mut hits = 0;
            // Rays from all around at several heights, aimed through the box's centre line.
            for i in 0..72 {
                let a = i as f64 * std::f64::consts::TAU / 72.0;
                for z in [0.2, 0.5, 0.9, 1.5, 2.2, 3.0] {
                    let (dx, dy) = (a.cos(), a.sin());
                    let o = [-dx * 30.0, -dy * 30.0, z + 1.0];
                    let d = [dx, dy, -1.0 / 30.0];
                    let nrm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    let r = Ray::new(o, [d[0] / nrm, d[1] / nrm, d[2] / nrm]);
                    if let Some(h) = v.intersect_local(&r, 1e-6, 100.0) {
                        let (n, c) = v.shade(&r, &h, 0.01);
                        assert!(n[0] * r.d[0] + n[1] * r.d[1] + n[2] * r.d[2] <= 0.0, "{kind:?}: normal away");
                        assert!(c.iter().all(|&x| x.is_finite() && (0.0..=1.2).contains(&x)), "{kind:?}: {c:?}");
                        let p = r.at(h.t);
                        assert!((0..3).all(|k| p[k] >= b.lo[k] - 1e-9 && p[k] <= b.hi[k] + 1e-9));
                        hits += 1;
                    }
                }
            }
            assert!(hits > 200, "{kind:?}: {hits} hits");
        }
    }
}
