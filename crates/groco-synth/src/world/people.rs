//! People: pedestrians (legs, shoes, torso, arms, neck, head; standing or static mid-stride, some
//! with a backpack) and cyclists (a rider on a bicycle with two thin wheels and a tube frame),
//! built from boxes pitched about the local y axis, spheres and wheel rings in the person's frame
//! (x the facing direction, y left, z up, origin on the ground). All of class `Person`.

use super::geom::{face_normal, Aabb, Frame2, Ray};
use super::objects::RawHit;
use super::rng::Rng;
use super::texture::{detail, filtered_box, mix, pmax, pmin, scale, Rgb};

/// What a part is made of (and how it is coloured).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mat {
    Head,
    Skin,
    Torso,
    /// Shoulder to hand (sleeve, then skin).
    Arm,
    /// Hip to foot (trousers or shorts).
    Leg,
    Shoe,
    Bag,
    Frame,
    Tyre,
    Metal,
    Saddle,
}

#[derive(Clone, Copy, Debug)]
enum Shape {
    /// A box of half extents `h` centred at `c`, its z axis along `(sn, 0, cs)`.
    Box {
        c: [f64; 3],
        h: [f64; 3],
        cs: f64,
        sn: f64,
    },
    Sphere {
        c: [f64; 3],
        r: f64,
    },
    /// A wheel's ring: radii `ri..r` about the axle through `c` (along y), half thickness `hw`.
    Ring {
        c: [f64; 3],
        r: f64,
        ri: f64,
        hw: f64,
    },
}

/// Face id of a sphere hit and of a ring's tread (box and ring side faces use `axis·2 + (n > 0)`).
const FACE_SPHERE: u8 = 8;
const FACE_TREAD: u8 = 9;

#[inline(always)]
fn to_box(cs: f64, sn: f64, v: [f64; 3]) -> [f64; 3] {
    [cs * v[0] - sn * v[2], v[1], sn * v[0] + cs * v[2]]
}

#[inline(always)]
fn from_box(cs: f64, sn: f64, v: [f64; 3]) -> [f64; 3] {
    [cs * v[0] + sn * v[2], v[1], -sn * v[0] + cs * v[2]]
}

#[inline(always)]
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

impl Shape {
    /// Nearest entry in `(tmin, tmax)` of the local ray and its face.
    #[inline(always)]
    fn hit(&self, lr: &Ray, tmin: f64, tmax: f64) -> Option<(f64, u8)> {
        match *self {
            Shape::Box { c, h, cs, sn } if cs == 1.0 && sn == 0.0 => {
                Aabb::new([c[0] - h[0], c[1] - h[1], c[2] - h[2]], [c[0] + h[0], c[1] + h[1], c[2] + h[2]])
                    .hit(lr, tmin, tmax)
            }
            Shape::Box { c, h, cs, sn } => {
                let o = to_box(cs, sn, sub(lr.o, c));
                let d = to_box(cs, sn, lr.d);
                let r = Ray { o, d, inv: [1.0 / d[0], lr.inv[1], 1.0 / d[2]] };
                Aabb::new([-h[0], -h[1], -h[2]], h).hit(&r, tmin, tmax)
            }
            Shape::Sphere { c, r } => {
                let (oc, d) = (sub(lr.o, c), lr.d);
                let a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                let b = oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2];
                let cc = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - r * r;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                (t > tmin && t < tmax).then_some((t, FACE_SPHERE))
            }
            Shape::Ring { c, r, ri, hw } => {
                let (o, d) = (sub(lr.o, c), lr.d);
                let mut best = None;
                let mut tm = tmax;
                for (y, face) in [(-hw, 2u8), (hw, 3u8)] {
                    let t = (y - o[1]) * lr.inv[1];
                    if t > tmin && t < tm {
                        let (x, z) = (o[0] + t * d[0], o[2] + t * d[2]);
                        let q = x * x + z * z;
                        if q <= r * r && q >= ri * ri {
                            best = Some((t, face));
                            tm = t;
                        }
                    }
                }
                let a = d[0] * d[0] + d[2] * d[2];
                if a > 1e-18 {
                    let b = o[0] * d[0] + o[2] * d[2];
                    let cc = o[0] * o[0] + o[2] * o[2] - r * r;
                    let disc = b * b - a * cc;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        if t > tmin && t < tm && (o[1] + t * d[1]).abs() <= hw {
                            best = Some((t, FACE_TREAD));
                        }
                    }
                }
                best
            }
        }
    }

    fn aabb(&self) -> Aabb {
        match *self {
            Shape::Box { c, h, cs, sn } => {
                let ex = cs.abs() * h[0] + sn.abs() * h[2];
                let ez = sn.abs() * h[0] + cs.abs() * h[2];
                Aabb::new([c[0] - ex, c[1] - h[1], c[2] - ez], [c[0] + ex, c[1] + h[1], c[2] + ez])
            }
            Shape::Sphere { c, r } => Aabb::new([c[0] - r, c[1] - r, c[2] - r], [c[0] + r, c[1] + r, c[2] + r]),
            Shape::Ring { c, r, hw, .. } => Aabb::new([c[0] - r, c[1] - hw, c[2] - r], [c[0] + r, c[1] + hw, c[2] + r]),
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Part {
    shape: Shape,
    /// Local box enclosing the shape (tested first: no division).
    aabb: Aabb,
    mat: Mat,
}

impl Part {
    fn new(shape: Shape, mat: Mat) -> Self {
        Part { shape, aabb: shape.aabb(), mat }
    }

    #[inline(always)]
    fn hit(&self, lr: &Ray, tmin: f64, tmax: f64) -> Option<(f64, u8)> {
        match self.aabb.span(lr) {
            Some((t0, t1)) if t0 < tmax && t1 > tmin => self.shape.hit(lr, tmin, tmax),
            _ => None,
        }
    }
}

/// An upright box centred at `c`.
fn cuboid(c: [f64; 3], h: [f64; 3], mat: Mat) -> Part {
    Part::new(Shape::Box { c, h, cs: 1.0, sn: 0.0 }, mat)
}

/// A bar from `p` to `q` (x–z points) at lateral `y`, half widths `hy` (along y) and `hx` (across).
fn bar(p: (f64, f64), q: (f64, f64), y: f64, hy: f64, hx: f64, mat: Mat) -> Part {
    let (dx, dz) = (q.0 - p.0, q.1 - p.1);
    let len = pmax((dx * dx + dz * dz).sqrt(), 1e-6);
    let c = [0.5 * (p.0 + q.0), y, 0.5 * (p.1 + q.1)];
    Part::new(Shape::Box { c, h: [hx, hy, 0.5 * len], cs: dz / len, sn: dx / len }, mat)
}

/// Appends the boxes enclosing each part range `(a, b)` (non-empty) to `groups`.
fn group(parts: &[Part], groups: &mut Vec<(Aabb, usize, usize)>, ranges: &[(usize, usize)]) {
    for &(a, b) in ranges {
        groups.push((parts[a + 1..b].iter().fold(parts[a].aabb, |u, p| u.union(&p.aabb)), a, b));
    }
}

/// The knee of a leg from `hip` to `foot` with thigh `lt` and shin `ls`, bent forwards (+x).
fn knee(hip: (f64, f64), foot: (f64, f64), lt: f64, ls: f64) -> (f64, f64) {
    let (dx, dz) = (foot.0 - hip.0, foot.1 - hip.1);
    let d = pmin(pmax((dx * dx + dz * dz).sqrt(), 1e-6), lt + ls);
    let (ux, uz) = (dx / d, dz / d);
    let a = (d * d + lt * lt - ls * ls) / (2.0 * d);
    let h = pmax(lt * lt - a * a, 0.0).sqrt();
    let (px, pz) = if -uz >= 0.0 { (-uz, ux) } else { (uz, -ux) };
    (hip.0 + a * ux + h * px, hip.1 + a * uz + h * pz)
}

const SKINS: [Rgb; 6] = [
    [0.93, 0.76, 0.64],
    [0.86, 0.66, 0.52],
    [0.76, 0.56, 0.42],
    [0.62, 0.43, 0.30],
    [0.45, 0.31, 0.21],
    [0.32, 0.22, 0.15],
];
const HAIRS: [Rgb; 6] = [
    [0.08, 0.07, 0.06],
    [0.20, 0.13, 0.08],
    [0.38, 0.26, 0.15],
    [0.62, 0.48, 0.28],
    [0.72, 0.70, 0.66],
    [0.50, 0.22, 0.10],
];
const TOPS: [Rgb; 14] = [
    [0.80, 0.12, 0.10],
    [0.12, 0.22, 0.55],
    [0.90, 0.90, 0.88],
    [0.08, 0.08, 0.09],
    [0.20, 0.45, 0.25],
    [0.92, 0.75, 0.15],
    [0.55, 0.55, 0.57],
    [0.85, 0.45, 0.12],
    [0.85, 0.55, 0.65],
    [0.35, 0.22, 0.45],
    [0.55, 0.40, 0.28],
    [0.25, 0.55, 0.75],
    [0.30, 0.32, 0.25],
    [0.70, 0.68, 0.60],
];
const BOTTOMS: [Rgb; 7] = [
    [0.18, 0.24, 0.40],
    [0.10, 0.10, 0.11],
    [0.35, 0.35, 0.37],
    [0.60, 0.54, 0.40],
    [0.12, 0.15, 0.25],
    [0.40, 0.30, 0.22],
    [0.75, 0.74, 0.70],
];
const SHOES: [Rgb; 4] = [[0.08, 0.08, 0.08], [0.88, 0.88, 0.86], [0.35, 0.22, 0.12], [0.30, 0.30, 0.32]];
const BIKES: [Rgb; 7] = [
    [0.70, 0.10, 0.08],
    [0.12, 0.25, 0.60],
    [0.08, 0.08, 0.09],
    [0.88, 0.88, 0.86],
    [0.62, 0.63, 0.65],
    [0.20, 0.45, 0.25],
    [0.90, 0.60, 0.10],
];

/// A pedestrian or a cyclist (static).
#[derive(Clone, Debug)]
pub struct Person {
    pub frame: Frame2,
    /// Local box enclosing every part.
    pub bound: Aabb,
    parts: Vec<Part>,
    /// Sub-boxes and their part ranges, tested before their parts.
    groups: Vec<(Aabb, usize, usize)>,
    skin: Rgb,
    hair: Rgb,
    top: Rgb,
    bottom: Rgb,
    shoe: Rgb,
    bag: Rgb,
    bike: Rgb,
    short_sleeves: bool,
    shorts: bool,
    pub cyclist: bool,
    seed: u32,
}

struct Clothes {
    skin: Rgb,
    hair: Rgb,
    top: Rgb,
    bottom: Rgb,
    shoe: Rgb,
    bag: Rgb,
    short_sleeves: bool,
    shorts: bool,
}

impl Clothes {
    fn draw(rng: &mut Rng) -> Self {
        let j = rng.range(0.9, 1.08) as f32;
        Self {
            skin: rng.pick(&SKINS),
            hair: rng.pick(&HAIRS),
            top: scale(rng.pick(&TOPS), j),
            bottom: rng.pick(&BOTTOMS),
            shoe: rng.pick(&SHOES),
            bag: rng.pick(&[[0.1, 0.1, 0.1], [0.2, 0.25, 0.4], [0.45, 0.3, 0.2], [0.6, 0.15, 0.1]]),
            short_sleeves: rng.chance(0.35),
            shorts: rng.chance(0.15),
        }
    }
}

impl Person {
    /// A pedestrian 1.5–1.9 m tall at `frame`, standing or mid-stride.
    pub fn pedestrian(rng: &mut Rng, frame: Frame2) -> Self {
        let cl = Clothes::draw(rng);
        let h = rng.range(1.5, 1.9);
        let stride = if rng.chance(0.4) { 0.0 } else { rng.range(10.0f64, 24.0).to_radians() };
        let torso_w = h * rng.range(0.2, 0.25);
        let torso_d = h * rng.range(0.11, 0.14);
        let (leg_hx, leg_hy) = (rng.range(0.065, 0.08), rng.range(0.06, 0.075));
        let ankle = 0.07;
        let hip_z = 0.5 * h;
        let sh_z = hip_z + 0.32 * h;
        let yl = 0.5 * torso_w - leg_hy;
        let mut parts = Vec::new();
        let mut groups = Vec::new();
        for (y, sgn) in [(yl, 1.0), (-yl, -1.0)] {
            let fx = sgn * (hip_z - ankle) * stride.tan();
            parts.push(bar((0.0, hip_z), (fx, ankle), y, leg_hy, leg_hx, Mat::Leg));
            parts.push(cuboid([fx + 0.04, y, 0.045], [0.125, 0.05, 0.045], Mat::Shoe));
        }
        let n_legs = parts.len();
        let zt = 0.5 * (hip_z - 0.05 + sh_z);
        parts.push(cuboid([0.0, 0.0, zt], [0.5 * torso_d, 0.5 * torso_w, zt - hip_z + 0.05], Mat::Torso));
        let arm = 0.38 * h;
        for (y, sgn) in [(0.5 * torso_w + 0.045, 1.0), (-0.5 * torso_w - 0.045, -1.0)] {
            let phi = -0.8 * sgn * stride;
            let s = (0.0, sh_z - 0.04);
            let hand = (s.0 + arm * phi.sin(), s.1 - arm * phi.cos());
            parts.push(bar(s, hand, y, 0.042, 0.045, Mat::Arm));
        }
        parts.push(cuboid([0.0, 0.0, sh_z + 0.025 * h], [0.05, 0.05, 0.025 * h], Mat::Skin));
        let r = 0.065 * h;
        parts.push(Part::new(Shape::Sphere { c: [0.0, 0.0, sh_z + 0.05 * h + r], r }, Mat::Head));
        if rng.chance(0.25) {
            parts.push(cuboid([-0.5 * torso_d - 0.09, 0.0, sh_z - 0.22], [0.09, 0.15, 0.2], Mat::Bag));
        }
        group(&parts, &mut groups, &[(0, n_legs), (n_legs, parts.len())]);
        Self::assemble(rng, frame, parts, cl, [0.0; 3], groups, false)
    }

    /// A cyclist: a rider 1.6–1.9 m tall seated on a bicycle at `frame`, pedals at a random phase.
    pub fn cyclist(rng: &mut Rng, frame: Frame2) -> Self {
        let cl = Clothes::draw(rng);
        let bike = rng.pick(&BIKES);
        let h = rng.range(1.6, 1.9);
        let r = rng.range(0.33, 0.35);
        let wb = rng.range(1.02, 1.1);
        let (rear, front) = ((-0.5 * wb, r), (0.5 * wb, r));
        let bb = (-0.5 * wb + 0.43, 0.29);
        let (lt, ls) = (0.245 * h, 0.25 * h);
        // Seat tube at 73°; the hip (saddle top) within reach of the lowest pedal.
        let st = (-(73f64.to_radians().cos()), 73f64.to_radians().sin());
        let reach = 0.96 * (lt + ls) - 0.17;
        let hip = (bb.0 + reach * st.0, bb.1 + reach * st.1);
        let cluster = (bb.0 + 0.3 * h * st.0, bb.1 + 0.3 * h * st.1);
        let head_top = (0.5 * wb - 0.14, cluster.1);
        let head_bot = (0.5 * wb - 0.1, cluster.1 - 0.15);
        let grips = (0.5 * wb - 0.24, hip.1 - 0.03);
        let mut parts = Vec::new();
        let mut groups = Vec::new();
        // The wheels (tyre, rim, hub) and the frame.
        for c in [rear, front] {
            let c3 = [c.0, 0.0, c.1];
            parts.push(Part::new(Shape::Ring { c: c3, r, ri: r - 0.035, hw: 0.018 }, Mat::Tyre));
            parts.push(Part::new(Shape::Ring { c: c3, r: r - 0.035, ri: r - 0.06, hw: 0.012 }, Mat::Metal));
            parts.push(cuboid(c3, [0.035, 0.05, 0.035], Mat::Metal));
        }
        let n_wheels = parts.len();
        let t = 0.017;
        parts.push(bar(bb, cluster, 0.0, t, t, Mat::Frame));
        parts.push(bar(cluster, head_top, 0.0, t, t, Mat::Frame));
        parts.push(bar(bb, head_bot, 0.0, 0.02, 0.02, Mat::Frame));
        parts.push(bar(head_bot, head_top, 0.0, 0.022, 0.022, Mat::Frame));
        parts.push(bar(head_bot, front, 0.0, 0.045, 0.014, Mat::Frame));
        for y in [-0.06, 0.06] {
            parts.push(bar(bb, rear, y, 0.01, 0.012, Mat::Frame));
            parts.push(bar(cluster, rear, y, 0.01, 0.011, Mat::Frame));
        }
        parts.push(bar(head_top, grips, 0.0, 0.015, 0.015, Mat::Metal));
        parts.push(cuboid([grips.0, 0.0, grips.1], [0.016, 0.28, 0.016], Mat::Metal));
        parts.push(bar(cluster, (hip.0, hip.1 - 0.04), 0.0, 0.012, 0.012, Mat::Metal));
        parts.push(cuboid([hip.0 + 0.03, 0.0, hip.1 - 0.03], [0.13, 0.07, 0.025], Mat::Saddle));
        let n_bike = parts.len();
        // The rider: legs to the pedals, torso leaning forwards, arms to the grips, head.
        let phase = rng.range(0.0, std::f64::consts::TAU);
        let (pc, ps) = (0.17 * phase.cos(), 0.17 * phase.sin());
        for (y, sgn) in [(0.1, 1.0), (-0.1, -1.0)] {
            let foot = (bb.0 + sgn * pc, bb.1 + sgn * ps + 0.04);
            let hp = (hip.0, hip.1 + 0.02);
            let k = knee(hp, foot, lt, ls);
            parts.push(bar(hp, k, y, 0.07, 0.075, Mat::Leg));
            parts.push(bar(k, foot, y, 0.06, 0.06, Mat::Leg));
            parts.push(cuboid([foot.0 + 0.03, y, foot.1 - 0.005], [0.12, 0.05, 0.04], Mat::Shoe));
        }
        let lean = rng.range(30.0f64, 50.0).to_radians();
        let torso = 0.3 * h;
        let base = (hip.0, hip.1 + 0.02);
        let sh = (base.0 + torso * lean.sin(), base.1 + torso * lean.cos());
        let torso_w = h * rng.range(0.2, 0.24);
        parts.push(bar(base, sh, 0.0, 0.5 * torso_w, 0.11, Mat::Torso));
        for y in [0.5 * torso_w - 0.03, -0.5 * torso_w + 0.03] {
            parts.push(bar((sh.0, sh.1 - 0.03), (grips.0, grips.1 + 0.02), y, 0.042, 0.045, Mat::Arm));
        }
        let rh = 0.065 * h;
        let head = (sh.0 + 0.07, sh.1 + 0.045 * h + rh);
        parts.push(bar(sh, (head.0 - 0.02, head.1 - rh), 0.0, 0.05, 0.05, Mat::Skin));
        parts.push(Part::new(Shape::Sphere { c: [head.0, 0.0, head.1], r: rh }, Mat::Head));
        let n = parts.len();
        group(&parts, &mut groups, &[(0, n_wheels), (n_wheels, n_bike), (n_bike, n)]);
        Self::assemble(rng, frame, parts, cl, bike, groups, true)
    }

    fn assemble(
        rng: &mut Rng,
        frame: Frame2,
        parts: Vec<Part>,
        cl: Clothes,
        bike: Rgb,
        groups: Vec<(Aabb, usize, usize)>,
        cyclist: bool,
    ) -> Self {
        let bound = groups.iter().skip(1).fold(groups[0].0, |u, g| u.union(&g.0));
        Self {
            frame,
            bound,
            parts,
            groups,
            skin: cl.skin,
            hair: cl.hair,
            top: cl.top,
            bottom: cl.bottom,
            shoe: cl.shoe,
            bag: cl.bag,
            bike,
            short_sleeves: cl.short_sleeves,
            shorts: cl.shorts,
            cyclist,
            seed: rng.next_u64() as u32,
        }
    }

    pub fn height(&self) -> f64 {
        self.bound.hi[2]
    }

    /// Nearest hit of the world ray `r` in `(tmin, tmax)`.
    #[inline(always)]
    pub fn intersect(&self, r: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        let lr = self.frame.local_ray(r);
        let (t0, t1) = self.bound.span(&lr)?;
        if t1 <= tmin || t0 >= tmax {
            return None;
        }
        let mut best: Option<RawHit> = None;
        let mut tm = tmax;
        for (gb, a, b) in &self.groups {
            match gb.span(&lr) {
                Some((g0, g1)) if g0 < tm && g1 > tmin => {}
                _ => continue,
            }
            for (i, p) in self.parts[*a..*b].iter().enumerate() {
                if let Some((t, face)) = p.hit(&lr, tmin, tm) {
                    best = Some(RawHit { t, part: (a + i) as u8, face });
                    tm = t;
                }
            }
        }
        best
    }

    /// World normal and albedo at a hit; `w` = footprint (m) across the ray there.
    #[inline(always)]
    pub fn shade(&self, r: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        let lr = self.frame.local_od(r);
        let p = lr.at(raw.t);
        let part = &self.parts[raw.part as usize];
        let w = pmax(w, 1e-6);
        // Local normal and, for bars, the coordinate along the bar (m, towards its end point).
        let (n, along, half) = match part.shape {
            Shape::Box { c, h, cs, sn } => {
                let q = to_box(cs, sn, sub(p, c));
                (from_box(cs, sn, face_normal(raw.face)), q[2], h[2])
            }
            Shape::Sphere { c, r } => {
                let q = sub(p, c);
                ([q[0] / r, q[1] / r, q[2] / r], 0.0, 0.0)
            }
            Shape::Ring { c, .. } => {
                if raw.face == FACE_TREAD {
                    let (x, z) = (p[0] - c[0], p[2] - c[2]);
                    let rr = pmax((x * x + z * z).sqrt(), 1e-9);
                    ([x / rr, 0.0, z / rr], 0.0, 0.0)
                } else {
                    ([0.0, if lr.d[1] > 0.0 { -1.0 } else { 1.0 }, 0.0], 0.0, 0.0)
                }
            }
        };
        let g = detail(p[0] + 0.7 * p[1], p[2], 150.0, w, self.seed);
        let c = match part.mat {
            Mat::Head => {
                // Hair on the top and back of the head (a helmet for cyclists), the face skin.
                let (top, back) = if self.cyclist { (0.05, -0.2) } else { (0.3, -0.45) };
                let hair = pmax(
                    filtered_box(n[2], top, 2.0, w * 8.0),
                    filtered_box(n[0], -2.0, back, w * 8.0) * filtered_box(n[2], -0.2, 2.0, w * 8.0),
                );
                let hair_c = if self.cyclist { self.bike } else { self.hair };
                mix(self.skin, hair_c, hair)
            }
            Mat::Skin => self.skin,
            Mat::Torso => self.top,
            Mat::Arm => {
                let sleeve_end = if self.short_sleeves { -half + 0.6 * half } else { half - 0.1 };
                mix(self.top, self.skin, filtered_box(along, sleeve_end, half + 1.0, w))
            }
            Mat::Leg => {
                if self.shorts {
                    mix(self.bottom, self.skin, filtered_box(along, -half + 0.8 * half, half + 1.0, w))
                } else {
                    self.bottom
                }
            }
            Mat::Shoe => self.shoe,
            Mat::Bag => self.bag,
            Mat::Frame => self.bike,
            Mat::Tyre => [0.06, 0.06, 0.06],
            Mat::Metal => [0.58, 0.59, 0.61],
            Mat::Saddle => [0.09, 0.09, 0.09],
        };
        (self.frame.world_dir(n), scale(c, 1.0 + 0.12 * g))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn down(x: f64, y: f64) -> Ray {
        Ray::new([x, y, 5.0], [0.0, 0.0, -1.0])
    }

    #[test]
    fn pedestrians_are_people_sized_and_solid_where_a_body_is() {
        let mut rng = Rng::new(3);
        for i in 0..200 {
            let p = Person::pedestrian(&mut rng, Frame2::new(10.0, -4.0, 0.3 * i as f64));
            let h = p.height();
            assert!((1.5..=1.9).contains(&h), "height {h}");
            assert!(p.bound.lo[2] >= -1e-9, "below the ground: {}", p.bound.lo[2]);
            let (bx, by) = (p.bound.hi[0] - p.bound.lo[0], p.bound.hi[1] - p.bound.lo[1]);
            assert!(bx < 1.2 && by < 0.7, "footprint {bx} × {by}");
            // Straight down onto the head: hit near the top, normal up, a valid colour.
            let (x, y) = p.frame.world_point(0.0, 0.0);
            let r = down(x, y);
            let hit = p.intersect(&r, 1e-6, 100.0).expect("head");
            assert!((5.0 - hit.t - h).abs() < 1e-9, "top at {} vs {h}", 5.0 - hit.t);
            let (n, c) = p.shade(&r, &hit, 1e-3);
            assert!(n[2] > 0.9 && c.iter().all(|&v| (0.0..=1.2).contains(&v)));
            // Horizontally through the torso from the front: hit, normal towards the ray.
            let (ox, oy) = p.frame.world_point(3.0, 0.0);
            let d = p.frame.world_dir([-1.0, 0.0, 0.0]);
            let r = Ray::new([ox, oy, 0.65 * h], d);
            let hit = p.intersect(&r, 1e-6, 100.0).expect("torso");
            let (n, _) = p.shade(&r, &hit, 1e-3);
            assert!(n[0] * d[0] + n[1] * d[1] + n[2] * d[2] < 0.0);
            // Beside the person: nothing.
            let (ox, oy) = p.frame.world_point(0.0, 1.0);
            assert!(p.intersect(&down(ox, oy), 1e-6, 100.0).is_none());
        }
    }

    #[test]
    fn cyclists_have_two_wheels_with_the_road_seen_through_them() {
        let mut rng = Rng::new(8);
        for _ in 0..100 {
            let p = Person::cyclist(&mut rng, Frame2::new(0.0, 0.0, 0.0));
            assert!(p.cyclist && (1.3..=1.9).contains(&p.height()), "height {}", p.height());
            assert!(p.bound.lo[2] >= -1e-9 && p.bound.hi[0] - p.bound.lo[0] > 1.6);
            // From the side at axle height through a wheel's centre: the hub; a little above the
            // ground at the wheel's front: the tyre; inside the rim between hub and tyre: nothing
            // of the wheel (the ray may still meet the frame or a leg, so at the rear wheel only).
            let Shape::Ring { c, r, .. } = p.parts[0].shape else { panic!("rear tyre first") };
            let side = |x: f64, z: f64| Ray::new([x, -5.0, z], [0.0, 1.0, 0.0]);
            let hub = p.intersect(&side(c[0], c[2] - 0.025), 1e-6, 100.0).expect("hub");
            assert!((hub.t - 4.95).abs() < 1e-9);
            let tyre = p.intersect(&side(c[0], c[2] - r + 0.01), 1e-6, 100.0).expect("tyre");
            assert!((tyre.t - (5.0 - 0.018)).abs() < 1e-9);
            assert!(p.intersect(&side(c[0] - 0.5 * r, c[2] - 0.2 * r), 1e-6, 100.0).is_none());
            // Head-on along the bike at the tyre's bottom: the front tyre's tread.
            let r2 = Ray::new([5.0, 0.0, 0.1], [-1.0, 0.0, 0.0]);
            let h = p.intersect(&r2, 1e-6, 100.0).expect("front tread");
            assert_eq!(h.face, FACE_TREAD);
            let (n, _) = p.shade(&r2, &h, 1e-3);
            assert!(n[0] > 0.6);
        }
    }
}
