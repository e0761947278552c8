//! Scenery beside and above the road ([`SceneryStyle`]): street trees (a trunk cylinder under a
//! crown of one to three ellipsoids), hedges, fences and low walls along the back of the sidewalks,
//! and overpasses (a deck spanning the road on abutments or columns beyond the sidewalks).
//!
//! Placement keeps everything off the road (crowns reaching below [`CROWN_CLEAR_M`] stay over the
//! sidewalk; higher ones overhang the outer lane by at most [`LANE_OVERHANG_M`]), clear of
//! buildings, lamps, signs and one another (rectangles in road coordinates, [`Keepout`]), and
//! draws only from its own streams — 20 trees, 21 hedges, 22 fences, 23 overpass — so a style
//! whose scenery is zero adds nothing and leaves every other object and the classic look unchanged.
//! Textures are footprint-filtered (the detail pyramid), so distant foliage does not shimmer.

use super::geom::{cylinder_hit, face_normal, Aabb, Frame2, Ray};
use super::objects::{hyp1, Object, RawHit};
use super::rng::Rng;
use super::road::{Layout, RoadCurve};
use super::style::SceneryStyle;
use super::texture::{detail, ffloor, filtered_box, filtered_pulse, hash2f, mix, pmax, pmin, scale, Periodic, Rgb};

/// Crowns whose lowest point is below this height (m) must not overhang the road at all.
pub const CROWN_CLEAR_M: f64 = 4.6;
/// Crowns higher than [`CROWN_CLEAR_M`] may reach this far (m) over the outer lane.
pub const LANE_OVERHANG_M: f64 = 1.0;
/// Overpass deck underside (m above the ground) range.
pub const DECK_UNDERSIDE_M: (f64, f64) = (4.8, 6.0);

// ---------------------------------------------------------------------------------------------
// Trees

/// One ellipsoid of a crown: centre, horizontal radius and `k = r / r_z` (scaling z by k makes it
/// a sphere of radius r).
#[derive(Clone, Copy, Debug)]
struct Lobe {
    c: [f64; 3],
    r: f64,
    k: f64,
}

/// A tree's trunk (a vertical cylinder at `(x, y)` up into the crown) or its crown (`n`
/// ellipsoids): each tree is two objects, so that each has a tight screen rectangle and grid
/// footprint.
#[derive(Clone, Debug)]
pub struct Tree {
    /// The crown (else the trunk).
    crown: bool,
    x: f64,
    y: f64,
    trunk_r: f64,
    trunk_h: f64,
    lobes: [Lobe; 3],
    n: usize,
    /// Bounding sphere of the crown: centre and squared radius (cheap rejection).
    bc: [f64; 3],
    br2: f64,
    /// World bounding box.
    lo: [f64; 3],
    hi: [f64; 3],
    bark: Rgb,
    leaf_dark: Rgb,
    leaf_light: Rgb,
    seed: u32,
}

impl Tree {
    /// World-xy bounding box `(x0, x1, y0, y1)`.
    pub fn aabb_xy(&self) -> (f64, f64, f64, f64) {
        (self.lo[0], self.hi[0], self.lo[1], self.hi[1])
    }

    /// The world-axis bounding box (for screen culling).
    pub fn bound(&self) -> (Frame2, Aabb) {
        (Frame2::new(0.0, 0.0, 0.0), Aabb::new(self.lo, self.hi))
    }

    pub fn zmax(&self) -> f64 {
        self.hi[2]
    }

    /// Nearest hit in `(tmin, tmax)` of a world ray (unit direction): part 0 = trunk (face 6 side,
    /// 7 cap), 1 + i = crown lobe i.
    #[inline(always)]
    pub fn intersect(&self, r: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        if !self.crown {
            return cylinder_hit(r, self.x, self.y, self.trunk_r, 0.0, self.trunk_h, tmin, tmax)
                .map(|(t, cap)| RawHit { t, part: 0, face: if cap { 7 } else { 6 } });
        }
        let d = &r.d;
        if self.n > 1 {
            // Bounding sphere (unit direction): missed, behind, or entered beyond `tmax`.
            let o = [r.o[0] - self.bc[0], r.o[1] - self.bc[1], r.o[2] - self.bc[2]];
            let b = o[0] * d[0] + o[1] * d[1] + o[2] * d[2];
            let c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - self.br2;
            let disc = b * b - c;
            let near = -b - tmax;
            if disc < 0.0 || (c > 0.0 && b > 0.0) || (near > 0.0 && near * near > disc) {
                return None;
            }
        }
        let mut best = None;
        let mut tb = tmax;
        for (i, l) in self.lobes[..self.n].iter().enumerate() {
            let (ox, oy, oz) = (r.o[0] - l.c[0], r.o[1] - l.c[1], (r.o[2] - l.c[2]) * l.k);
            let dz = d[2] * l.k;
            let a = d[0] * d[0] + d[1] * d[1] + dz * dz;
            let b = ox * d[0] + oy * d[1] + oz * dz;
            let c = ox * ox + oy * oy + oz * oz - l.r * l.r;
            let disc = b * b - a * c;
            if disc < 0.0 || c < 0.0 {
                continue;
            }
            let t = (-b - disc.sqrt()) / a;
            if t > tmin && t < tb {
                tb = t;
                best = Some(RawHit { t, part: 1 + i as u8, face: 0 });
            }
        }
        best
    }

    /// World normal and albedo at a hit; `w` = footprint (m) across the ray.
    #[inline(always)]
    pub fn shade(&self, r: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        let p = r.at(raw.t);
        if raw.part == 0 {
            if raw.face == 7 {
                return ([0.0, 0.0, 1.0], self.bark);
            }
            // Bark: vertical furrows (noise stretched along the trunk) and a darker foot.
            let inv_r = 1.0 / self.trunk_r;
            let (nx, ny) = ((p[0] - self.x) * inv_r, (p[1] - self.y) * inv_r);
            let cosi = pmax((nx * r.d[0] + ny * r.d[1]).abs(), 0.05);
            let eu = w / cosi;
            let ang = pseudo_angle(nx, ny) * self.trunk_r;
            let g = detail(ang * 5.0, p[2] * 0.7, 60.0, pmax(eu * 5.0, w * 0.7), self.seed);
            let foot = filtered_box(p[2], -1.0, 0.3, w);
            let c = scale(self.bark, (1.0 + 0.45 * g) * (1.0 - 0.25 * foot));
            return ([nx, ny, 0.0], c);
        }
        let l = &self.lobes[(raw.part - 1) as usize];
        let q = [p[0] - l.c[0], p[1] - l.c[1], p[2] - l.c[2]];
        let g = [q[0], q[1], q[2] * l.k * l.k];
        let inv = 1.0 / (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let n = [g[0] * inv, g[1] * inv, g[2] * inv];
        // Cylindrical texture coordinates (arc length around the vertical axis, height), the seam
        // on the side facing +x (away from cameras driving along the road); the footprint grows
        // where the crown is seen edge-on and towards its poles.
        let cosi = pmax((n[0] * r.d[0] + n[1] * r.d[1] + n[2] * r.d[2]).abs(), 0.2);
        let horiz = pmax((n[0] * n[0] + n[1] * n[1]).sqrt(), 0.15);
        let u = pseudo_angle(-q[0], -q[1]) * l.r;
        let ext = w / (cosi * horiz);
        let key = self.seed.wrapping_add(raw.part as u32 * 0x9E37);
        let mut c = foliage(u, p[2], ext, key, self.leaf_dark, self.leaf_light);
        // Inner shadow: the crown's underside is darker.
        c = scale(c, 0.8 + 0.2 * n[2] as f32);
        (n, c)
    }
}

/// Foliage albedo at texture coordinates `(u, v)` (m) with footprint `ext`: clumps (≈ 2.5 m … 2 cm,
/// mostly 0.3–2.5 m) and leaves (≈ 64 cm … 5 mm) of footprint-filtered detail noise between a
/// shadowed and a lit green; at a distance both fade to the mean colour (no shimmer).
#[inline(always)]
fn foliage(u: f64, v: f64, ext: f64, key: u32, dark: Rgb, light: Rgb) -> Rgb {
    let clumps = detail(u, v, 100.0, ext, key);
    let leaves = detail(u, v, 400.0, ext, key ^ 0x1EAF_0000);
    let m = (0.5 + 1.1 * clumps + 0.9 * leaves).clamp(0.0, 1.0);
    mix(dark, light, m)
}

/// The angle of `(x, y)` (rad, in (−π, π], seam towards −x) within 0.004 rad, from basic
/// arithmetic only (no libm, so identical on every machine and build): an octant fold of
/// `atan(a) ≈ a·(π/4 + 0.273·(1 − a))` for `a ∈ [0, 1]`.
#[inline(always)]
fn pseudo_angle(x: f64, y: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = (pmin(ax, ay), pmax(ax, ay));
    let a = if hi > 0.0 { lo / hi } else { 0.0 };
    let mut t = a * (std::f64::consts::FRAC_PI_4 + 0.273 * (1.0 - a));
    if ay > ax {
        t = std::f64::consts::FRAC_PI_2 - t;
    }
    if x < 0.0 {
        t = std::f64::consts::PI - t;
    }
    if y < 0.0 {
        -t
    } else {
        t
    }
}

// ---------------------------------------------------------------------------------------------
// Box sets: hedges, fences, walls, overpass decks and their supports

/// Surface material of a [`BoxSet`].
#[derive(Clone, Copy, Debug)]
enum Material {
    /// Hedge foliage.
    Leafy { dark: Rgb, light: Rgb },
    /// Vertical pickets (`width` of each `pitch`) on two rails, posts every `post` m; between the
    /// pickets the (opaque) shadowed garden behind.
    Picket { wood: Rgb, pitch: f64, width: f64, post: f64 },
    /// Closed board fence: vertical boards of `pitch` with seams, posts every `post` m.
    Boards { wood: Rgb, pitch: f64, post: f64 },
    /// Brick wall with a coping `coping_h` deep on top.
    Brick { brick: Rgb, coping: Rgb, coping_h: f64 },
    /// Cast concrete with formwork joints every `panel` m (walls, decks, abutments, columns).
    Concrete { col: Rgb, panel: f64 },
    /// Painted steel (decks) with stiffeners every `panel` m.
    Steel { col: Rgb, panel: f64 },
}

/// Up to three boxes in one yaw frame sharing a material (a hedge or fence segment, a deck with its
/// parapets, an abutment, a column). Texture coordinates along local x are offset by `u_off` (the
/// arc length of the frame's origin for strips along the road) so patterns continue across
/// segments.
#[derive(Clone, Debug)]
pub struct BoxSet {
    pub frame: Frame2,
    /// Union of the boxes (bounding box for the grid and the screen culling).
    pub bound: Aabb,
    boxes: [Aabb; 3],
    n: usize,
    mat: Material,
    u_off: f64,
    seed: u32,
}

impl BoxSet {
    fn new(frame: Frame2, boxes: &[Aabb], mat: Material, u_off: f64, seed: u32) -> Self {
        let mut all = [boxes[0]; 3];
        let mut bound = boxes[0];
        for (i, b) in boxes.iter().enumerate().take(3) {
            all[i] = *b;
            bound = bound.union(b);
        }
        Self { frame, bound, boxes: all, n: pmin(boxes.len(), 3), mat, u_off, seed }
    }

    pub fn zmax(&self) -> f64 {
        self.bound.hi[2]
    }

    /// Nearest hit in `(tmin, tmax)` of a world ray: part = box index, face = box face.
    #[inline(always)]
    pub fn intersect(&self, r: &Ray, tmin: f64, tmax: f64) -> Option<RawHit> {
        let lr = self.frame.local_ray(r);
        if self.n == 1 {
            let (t, face) = self.boxes[0].hit(&lr, tmin, tmax)?;
            return Some(RawHit { t, part: 0, face });
        }
        let (t0, t1) = self.bound.span(&lr)?;
        if t1 <= tmin || t0 >= tmax {
            return None;
        }
        let mut best: Option<RawHit> = None;
        for (i, b) in self.boxes[..self.n].iter().enumerate() {
            let tm = best.map_or(tmax, |h| h.t);
            if let Some((t, face)) = b.hit(&lr, tmin, tm) {
                best = Some(RawHit { t, part: i as u8, face });
            }
        }
        best
    }

    /// World normal and albedo at a hit; `w` = footprint (m) across the ray.
    #[inline(always)]
    pub fn shade(&self, r: &Ray, raw: &RawHit, w: f64) -> ([f64; 3], Rgb) {
        let lr = self.frame.local_od(r);
        let p = lr.at(raw.t);
        let n = self.frame.world_dir(face_normal(raw.face));
        let e = face_ext(w, &lr.d, raw.face);
        let b = &self.boxes[raw.part as usize];
        let axis = raw.face >> 1;
        // (u, v): across the face and up it on vertical faces; along x and y on horizontal ones.
        let (u, v, eu, ev) = match axis {
            0 => (p[1], p[2], e[1], e[2]),
            1 => (p[0] + self.u_off, p[2], e[0], e[2]),
            _ => (p[0] + self.u_off, p[1], e[0], e[1]),
        };
        let vertical = axis < 2;
        let emax = pmax(eu, ev);
        let c = match self.mat {
            Material::Leafy { dark, light } => {
                let c = foliage(u, v, emax, self.seed, dark, light);
                // Darker towards the ground and inside (bottom of the side faces).
                let low = if vertical { filtered_box(v, -1.0, 0.25, ev) } else { 0.0 };
                scale(c, 1.0 - 0.3 * low)
            }
            Material::Picket { wood, pitch, width, post } => {
                let g = detail(u, v * 0.3, 80.0, emax, self.seed);
                let wood_c = scale(wood, 1.0 + 0.3 * g);
                if !vertical || axis == 0 {
                    wood_c
                } else {
                    let posts = filtered_pulse(u, post, 0.0, 0.1, eu);
                    let pickets = pmax(filtered_pulse(u, pitch, 0.0, width, eu), posts);
                    let top = b.hi[2];
                    let rails =
                        pmin(filtered_box(v, 0.18, 0.28, ev) + filtered_box(v, top - 0.32, top - 0.22, ev), 1.0);
                    let back = mix([0.10, 0.12, 0.08], scale(wood, 0.7), rails);
                    mix(back, scale(wood_c, 1.0 - 0.15 * posts), pickets)
                }
            }
            Material::Boards { wood, pitch, post } => {
                let g = detail(u, v * 0.25, 80.0, emax, self.seed);
                let mut c = scale(wood, 1.0 + 0.35 * g);
                if vertical && axis == 1 {
                    let seam = Periodic::new(u, pitch, 1.0 / pitch, eu).cover(0.0, 0.012);
                    let posts = filtered_pulse(u, post, 0.0, 0.1, eu);
                    let tint =
                        (hash2f(ffloor(u / pitch) as i32, 7, self.seed) - 0.5) * super::texture::octave_fade(pitch, eu);
                    c = scale(c, 1.0 + 0.2 * tint);
                    c = mix(c, scale(c, 0.45), seam);
                    c = mix(c, scale(wood, 0.75), posts);
                }
                c
            }
            Material::Brick { brick, coping, coping_h } => {
                let g = detail(u, v, 80.0, emax, self.seed);
                let top = b.hi[2];
                if !vertical {
                    scale(coping, 1.0 + 0.25 * g)
                } else {
                    let c = bricks(u, v, eu, ev, brick, self.seed);
                    let cap = filtered_box(v, top - coping_h, top + 1.0, ev);
                    mix(scale(c, 1.0 + 0.2 * g), scale(coping, 1.0 + 0.25 * g), cap)
                }
            }
            Material::Concrete { col, panel } => {
                let g = detail(u, v, 60.0, emax, self.seed);
                let mut c = scale(col, 1.0 + 0.3 * g);
                if vertical {
                    // Rain streaks (noise stretched vertically), formwork joints, a drip line.
                    let streak = detail(u, v * 0.12, 12.0, pmax(eu, ev * 0.12), self.seed ^ 0x57EA);
                    c = scale(c, 1.0 - 0.18 * pmax(streak, 0.0));
                    let joint = Periodic::new(u, panel, 1.0 / panel, eu).cover(0.0, 0.02);
                    let drip = filtered_box(v, b.lo[2] - 1.0, b.lo[2] + 0.06, ev) * (b.lo[2] > 0.5) as u8 as f32;
                    c = mix(c, scale(col, 0.6), 0.7 * joint + 0.5 * drip);
                } else {
                    let joint = Periodic::new(u, panel, 1.0 / panel, eu).cover(0.0, 0.03);
                    c = mix(c, scale(col, 0.65), 0.6 * joint);
                }
                c
            }
            Material::Steel { col, panel } => {
                let g = detail(u, v, 120.0, emax, self.seed);
                let mut c = scale(col, 1.0 + 0.15 * g);
                if vertical {
                    let rib = filtered_pulse(u, panel, 0.0, 0.12, eu);
                    let flange = filtered_box(v, b.lo[2] - 1.0, b.lo[2] + 0.12, ev)
                        + filtered_box(v, b.hi[2] - 0.12, b.hi[2] + 1.0, ev);
                    c = mix(c, scale(col, 0.7), pmin(0.6 * rib + 0.5 * flange, 1.0));
                }
                c
            }
        };
        (n, c)
    }
}

/// Running-bond bricks (7.5 cm courses, 24 cm bricks) with mortar joints and per-brick tint, all
/// faded once smaller than the footprint.
#[inline(always)]
fn bricks(u: f64, v: f64, eu: f64, ev: f64, brick: Rgb, seed: u32) -> Rgb {
    const COURSE: f64 = 0.075;
    const BRICK: f64 = 0.24;
    let mv = Periodic::new(v, COURSE, 1.0 / COURSE, ev).cover(0.0, 0.012);
    let row = ffloor(v * (1.0 / COURSE));
    let shift = if (row as i64) & 1 == 1 { 0.5 * BRICK } else { 0.0 };
    let mu = Periodic::new(u + shift, BRICK, 1.0 / BRICK, eu).cover(0.0, 0.012);
    let fade = super::texture::octave_fade(COURSE, ev);
    let tint = (hash2f(ffloor((u + shift) * (1.0 / BRICK)) as i32, row as i32, seed) - 0.5) * fade;
    let mortar = 1.0 - (1.0 - mv) * (1.0 - mu);
    mix(scale(brick, 1.0 + 0.25 * tint), [0.70, 0.68, 0.64], 0.8 * mortar)
}

/// Footprints (m) along the two tangent axes of box face `face` for a footprint `w` across the ray
/// (the ray's ellipse on the face; as the buildings' texture filtering).
#[inline(always)]
fn face_ext(w: f64, dir: &[f64; 3], face: u8) -> [f64; 3] {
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

// ---------------------------------------------------------------------------------------------
// Placement

/// A box in road coordinates that placement keeps clear: arc length `s0..s1` on `side` (0 right,
/// 1 left), lateral distance `l0..l1` from the centre line on that side, height `z0..z1`.
#[derive(Clone, Copy, Debug)]
struct Keepout {
    side: usize,
    s0: f64,
    s1: f64,
    l0: f64,
    l1: f64,
    z0: f64,
    z1: f64,
}

impl Keepout {
    fn hits(&self, o: &Keepout) -> bool {
        self.side == o.side
            && self.s0 < o.s1
            && o.s0 < self.s1
            && self.l0 < o.l1
            && o.l0 < self.l1
            && self.z0 < o.z1
            && o.z0 < self.z1
    }
}

/// The keepout of an object: its bounding box's corners and edge midpoints in road coordinates,
/// with a margin for straight edges bowing away from a curved road between the samples.
fn keepout_of(curve: &RoadCurve, o: &Object) -> Keepout {
    let (fr, b) = o.bound();
    let (xm, ym) = (0.5 * (b.lo[0] + b.hi[0]), 0.5 * (b.lo[1] + b.hi[1]));
    let (cx, cy) = fr.world_point(xm, ym);
    let side = (curve.project(cx, cy, None).1 > 0.0) as usize;
    let mut k = Keepout {
        side,
        s0: f64::INFINITY,
        s1: f64::NEG_INFINITY,
        l0: f64::INFINITY,
        l1: f64::NEG_INFINITY,
        z0: b.lo[2],
        z1: b.hi[2],
    };
    for (lx, ly) in [
        (b.lo[0], b.lo[1]),
        (xm, b.lo[1]),
        (b.hi[0], b.lo[1]),
        (b.hi[0], ym),
        (b.hi[0], b.hi[1]),
        (xm, b.hi[1]),
        (b.lo[0], b.hi[1]),
        (b.lo[0], ym),
    ] {
        let (x, y) = fr.world_point(lx, ly);
        let (s, d, _) = curve.project(x, y, None);
        let l = if side == 1 { d } else { -d };
        k.s0 = pmin(k.s0, s);
        k.s1 = pmax(k.s1, s);
        k.l0 = pmin(k.l0, l);
        k.l1 = pmax(k.l1, l);
    }
    const MARGIN: f64 = 0.15;
    Keepout { s0: k.s0 - MARGIN, s1: k.s1 + MARGIN, l0: k.l0 - MARGIN, l1: k.l1 + MARGIN, ..k }
}

/// Whether two convex quadrilaterals (world xy, corners in order) overlap (separating axes).
fn quads_overlap(a: &[(f64, f64); 4], b: &[(f64, f64); 4]) -> bool {
    for q in [a, b] {
        for e in 0..2 {
            let (nx, ny) = (-(q[e + 1].1 - q[e].1), q[e + 1].0 - q[e].0);
            let proj = |p: &[(f64, f64); 4]| {
                p.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(x, y)| {
                    let v = x * nx + y * ny;
                    (pmin(lo, v), pmax(hi, v))
                })
            };
            let ((a0, a1), (b0, b1)) = (proj(a), proj(b));
            if a1 <= b0 || b1 <= a0 {
                return false;
            }
        }
    }
    true
}

/// The footprint quadrilateral of local box `b` in frame `fr`.
fn quad(fr: &Frame2, b: &Aabb) -> [(f64, f64); 4] {
    [(b.lo[0], b.lo[1]), (b.hi[0], b.lo[1]), (b.hi[0], b.hi[1]), (b.lo[0], b.hi[1])].map(|(x, y)| fr.world_point(x, y))
}

/// The street that scenery is placed along.
struct Street<'a> {
    curve: &'a RoadCurve,
    layout: &'a Layout,
}

impl Street<'_> {
    /// +1 on the left side (1), −1 on the right (0).
    fn sign(side: usize) -> f64 {
        if side == 1 {
            1.0
        } else {
            -1.0
        }
    }

    /// Free lateral depth (m, up to `cap`) beyond lateral distance `lat` at arc length `s` on
    /// `side`: the nearest keepout there reaching below 2.5 m.
    fn free_depth(keep: &[Keepout], side: usize, s: f64, lat: f64, cap: f64) -> f64 {
        let mut free = cap;
        for k in keep {
            if k.side == side && k.s0 < s && s < k.s1 && k.z0 < 2.5 && k.l1 > lat {
                free = pmin(free, pmax(k.l0 - lat, 0.0));
            }
        }
        free
    }

    /// Runs `[s0, s1]` (≥ 2 m) within `[s_from, s_to]` where `need` metres beyond lateral `lat` are
    /// free on `side`, sampled every 0.25 m, ends pulled in by 0.05 m.
    fn runs(keep: &[Keepout], side: usize, lat: f64, need: f64, s_from: f64, s_to: f64) -> Vec<(f64, f64)> {
        const DS: f64 = 0.25;
        let keep: Vec<Keepout> =
            keep.iter().filter(|k| k.side == side && k.z0 < 2.5 && k.l1 > lat && k.l0 < lat + need).copied().collect();
        let keep = &keep[..];
        let mut out = Vec::new();
        let mut start: Option<f64> = None;
        let n = pmax(((s_to - s_from) / DS) as i64, 0);
        let mut last = s_from;
        for i in 0..=n {
            let s = s_from + i as f64 * DS;
            let ok = Self::free_depth(keep, side, s, lat, need + 1.0) >= need;
            match (ok, start) {
                (true, None) => start = Some(s),
                (false, Some(a)) => {
                    if last - a >= 2.1 {
                        out.push((a + 0.05, last - 0.05));
                    }
                    start = None;
                }
                _ => {}
            }
            if ok {
                last = s;
            }
        }
        if let Some(a) = start {
            if last - a >= 2.1 {
                out.push((a + 0.05, last - 0.05));
            }
        }
        out
    }

    /// A strip (hedge, fence, wall) on `side` from arc length `s0` to `s1`, `lat0..lat0 + thick`
    /// from the centre line, `h` tall, as segments of at most 8 m (each a box along the road's
    /// tangent at its middle, its length scaled to the offset curve so segments meet).
    #[allow(clippy::too_many_arguments)]
    fn strip(
        &self,
        side: usize,
        (s0, s1): (f64, f64),
        lat0: f64,
        thick: f64,
        h: f64,
        mat: Material,
        seed: u32,
        out: &mut Vec<BoxSet>,
    ) {
        let n = pmax(((s1 - s0) / 8.0).ceil() as usize, 1);
        let len = (s1 - s0) / n as f64;
        let sign = Self::sign(side);
        let lc = lat0 + 0.5 * thick;
        for i in 0..n {
            let sm = s0 + (i as f64 + 0.5) * len;
            let cp = self.curve.at(sm);
            let (x, y) = cp.offset(sign * lc);
            let frame = Frame2 { cx: x, cy: y, c: cp.tx, s: cp.ty };
            let hl = 0.5 * len * pmax(1.0 - cp.kappa * sign * lc, 0.5);
            let b = Aabb::new([-hl, -0.5 * thick, 0.0], [hl, 0.5 * thick, h]);
            out.push(BoxSet::new(frame, &[b], mat, sm, seed));
        }
    }
}

/// Keepout of a strip of [`Street::strip`].
fn strip_keepout(side: usize, (s0, s1): (f64, f64), lat0: f64, thick: f64, h: f64) -> Keepout {
    Keepout { side, s0, s1, l0: lat0, l1: lat0 + thick, z0: 0.0, z1: h }
}

/// Adds the scenery of [`SceneryStyle`] to `objects` (after the buildings, parked cars and street
/// furniture, which it avoids): an overpass over the vehicle's path `ego_s` (removing the
/// buildings under its deck and the lamps taller than its underside), fences / walls and hedges
/// along the back of the sidewalks where there is room, and trees on the sidewalks' outer part
/// or in building gaps, all within `[s_from, s_to]`. Deterministic in `seed`; draws only from
/// streams 20..=23; adds and removes nothing when the style's scenery is zero.
pub fn generate(
    seed: u64,
    style: &SceneryStyle,
    curve: &RoadCurve,
    layout: &Layout,
    (s_from, s_to): (f64, f64),
    ego_s: &[f64],
    objects: &mut Vec<Object>,
) {
    let (mut trees_rng, mut hedge_rng, mut fence_rng, mut bridge_rng) =
        (Rng::stream(seed, 20), Rng::stream(seed, 21), Rng::stream(seed, 22), Rng::stream(seed, 23));
    let (t_lo, t_hi) = (pmax(style.trees_per_100m.0, 0.0), pmax(style.trees_per_100m.1, 0.0));
    let tree_rate = if t_hi > 0.0 { trees_rng.range(t_lo, pmax(t_lo, t_hi)) } else { 0.0 };
    let hedge_sides = [hedge_rng.chance(style.hedge_prob), hedge_rng.chance(style.hedge_prob)];
    let fence_sides = [fence_rng.chance(style.fence_prob), fence_rng.chance(style.fence_prob)];
    let overpass = bridge_rng.chance(style.overpass_prob);
    if tree_rate <= 0.0 && hedge_sides == [false; 2] && fence_sides == [false; 2] && !overpass {
        return;
    }
    let street = Street { curve, layout };
    let mut added: Vec<Object> = Vec::new();
    let mut corridor: Option<(f64, f64)> = None;
    if overpass {
        corridor = Some(gen_overpass(&mut bridge_rng, &street, ego_s, objects, &mut added));
    }
    let mut keep: Vec<Keepout> = objects.iter().map(|o| keepout_of(curve, o)).collect();
    if let Some((c0, c1)) = corridor {
        for side in 0..2 {
            keep.push(Keepout { side, s0: c0, s1: c1, l0: -1.0, l1: 1e9, z0: -1.0, z1: 1e9 });
        }
    }
    let s_end = s_to - 40.0;
    // Fences and walls first (in front), then hedges (behind a fence where a side has both).
    let mut strips: Vec<BoxSet> = Vec::new();
    let mut strip_depth = [0.0f64; 2];
    let mut fence_thick = [0.0f64; 2];
    for side in 0..2 {
        // Every side draws its fence parameters (kept or not) so sides stay independent.
        let kind = fence_rng.below(4);
        let (h, thick, mat) = match kind {
            0 => (
                fence_rng.range(0.6, 2.0),
                fence_rng.pick(&[0.24, 0.36]),
                Material::Brick {
                    brick: scale(
                        fence_rng.pick(&[
                            [0.58, 0.30, 0.22],
                            [0.66, 0.42, 0.30],
                            [0.52, 0.36, 0.30],
                            [0.74, 0.62, 0.46],
                        ]),
                        fence_rng.range(0.9, 1.08) as f32,
                    ),
                    coping: fence_rng.pick(&[[0.62, 0.62, 0.60], [0.50, 0.48, 0.45], [0.70, 0.66, 0.58]]),
                    coping_h: fence_rng.range(0.05, 0.12),
                },
            ),
            1 => (
                fence_rng.range(0.6, 2.0),
                fence_rng.range(0.2, 0.3),
                Material::Concrete {
                    col: scale([0.62, 0.61, 0.58], fence_rng.range(0.8, 1.15) as f32),
                    panel: fence_rng.range(1.5, 3.0),
                },
            ),
            2 => (
                fence_rng.range(0.9, 1.6),
                fence_rng.range(0.04, 0.06),
                Material::Picket {
                    wood: fence_rng.pick(&[
                        [0.88, 0.87, 0.84],
                        [0.55, 0.40, 0.26],
                        [0.42, 0.46, 0.40],
                        [0.70, 0.62, 0.50],
                    ]),
                    pitch: fence_rng.range(0.11, 0.16),
                    width: fence_rng.range(0.06, 0.09),
                    post: fence_rng.range(2.0, 2.6),
                },
            ),
            _ => (
                fence_rng.range(1.0, 1.8),
                fence_rng.range(0.04, 0.06),
                Material::Boards {
                    wood: fence_rng.pick(&[
                        [0.52, 0.38, 0.25],
                        [0.62, 0.50, 0.36],
                        [0.40, 0.32, 0.24],
                        [0.45, 0.47, 0.44],
                    ]),
                    pitch: fence_rng.range(0.09, 0.15),
                    post: fence_rng.range(1.8, 2.5),
                },
            ),
        };
        let fseed = fence_rng.next_u64() as u32;
        if !fence_sides[side] {
            continue;
        }
        let lat0 = layout.sides[side].sidewalk_out + 0.02;
        for run in Street::runs(&keep, side, lat0, thick + 0.1, s_from, s_end) {
            street.strip(side, run, lat0, thick, h, mat, fseed, &mut strips);
            keep.push(strip_keepout(side, run, lat0, thick, h));
        }
        fence_thick[side] = thick;
        strip_depth[side] = thick + 0.02;
    }
    for side in 0..2 {
        let h = hedge_rng.range(0.8, 1.6);
        let thick = hedge_rng.range(0.5, 1.0);
        let g = hedge_rng.range(0.8, 1.15) as f32;
        let dark = scale([0.07, 0.13, 0.05], g);
        let light = scale(hedge_rng.pick(&[[0.24, 0.36, 0.12], [0.20, 0.33, 0.14], [0.30, 0.38, 0.13]]), g);
        let hseed = hedge_rng.next_u64() as u32;
        if !hedge_sides[side] {
            continue;
        }
        let behind = if fence_thick[side] > 0.0 { fence_thick[side] + 0.08 } else { 0.02 };
        let lat0 = layout.sides[side].sidewalk_out + behind;
        for run in Street::runs(&keep, side, lat0, thick + 0.1, s_from, s_end) {
            street.strip(side, run, lat0, thick, h, Material::Leafy { dark, light }, hseed, &mut strips);
            keep.push(strip_keepout(side, run, lat0, thick, h));
        }
        strip_depth[side] = behind + thick;
    }
    for s in strips {
        let fence = !matches!(s.mat, Material::Leafy { .. });
        added.push(if fence { Object::Fence(s) } else { Object::Hedge(s) });
    }
    if tree_rate > 0.0 {
        gen_trees(&mut trees_rng, &street, tree_rate, strip_depth, (s_from, s_end), &mut keep, &mut added);
    }
    objects.extend(added);
}

/// An overpass over the vehicle's path: a deck (with parapets) across the road and sidewalks on
/// abutments or columns beyond the sidewalks. Removes the buildings under the deck, objects taller
/// than its underside below it and anything standing where its supports go. Returns the arc-length
/// corridor it occupies (kept clear of other scenery).
fn gen_overpass(
    rng: &mut Rng,
    street: &Street,
    ego_s: &[f64],
    objects: &mut Vec<Object>,
    added: &mut Vec<Object>,
) -> (f64, f64) {
    let layout = street.layout;
    let width = rng.range(8.0, 20.0);
    let under = rng.range(DECK_UNDERSIDE_M.0, DECK_UNDERSIDE_M.1);
    let thick = rng.range(0.8, 1.5);
    let side_out = pmax(layout.sides[0].sidewalk_out, layout.sides[1].sidewalk_out);
    let reach = side_out + rng.range(25.0, 60.0);
    let abutments = rng.chance(0.5);
    let insets = [rng.range(0.5, 2.0), rng.range(0.5, 2.0)];
    let col_w = rng.range(0.6, 1.2);
    let col_pitch = rng.range(7.0, 12.0);
    let (par_h, par_t) = (rng.range(0.8, 1.2), rng.range(0.2, 0.35));
    let steel = rng.chance(0.3);
    let grey = scale([0.64, 0.63, 0.60], rng.range(0.8, 1.12) as f32);
    let paint = rng.pick(&[[0.30, 0.42, 0.36], [0.30, 0.36, 0.48], [0.50, 0.50, 0.50], [0.55, 0.30, 0.22]]);
    let panel = rng.range(1.5, 3.0);
    let seed = rng.next_u64() as u32;
    // Within the camera path: the vehicle approaches for ≥ 15 m and passes under it; a drive too
    // short for that gets it just ahead.
    let (a, b) = (ego_s[0], *ego_s.last().unwrap_or(&ego_s[0]));
    let (lo, hi) = (a + 15.0 + 0.5 * width, b - 0.5 * width - 3.0);
    let s_b = if hi > lo { rng.range(lo, hi) } else { rng.range(lo, lo + 25.0) };
    let cp = street.curve.at(s_b);
    let frame = Frame2 { cx: cp.x, cy: cp.y, c: cp.tx, s: cp.ty };
    let hw = 0.5 * width;
    let top = under + thick;
    let deck = Aabb::new([-hw, -reach, under], [hw, reach, top]);
    let par_a = Aabb::new([-hw, -reach, top], [-hw + par_t, reach, top + par_h]);
    let par_b = Aabb::new([hw - par_t, -reach, top], [hw, reach, top + par_h]);
    let deck_mat = if steel { Material::Steel { col: paint, panel } } else { Material::Concrete { col: grey, panel } };
    let support_mat = Material::Concrete { col: scale(grey, 0.95), panel };
    let mut parts = vec![BoxSet::new(frame, &[deck, par_a, par_b], deck_mat, 0.0, seed)];
    // Supports beyond the sidewalks, with a margin for the road bending away under the deck.
    let bend = hw * hw * cp.kappa.abs() * 0.5 + 0.1;
    for side in 0..2 {
        let sign = Street::sign(side);
        let y_in = layout.sides[side].sidewalk_out + insets[side] + bend;
        if abutments {
            let (y0, y1) = if side == 1 { (y_in, reach) } else { (-reach, -y_in) };
            let ab = Aabb::new([-hw + 0.3, y0, 0.0], [hw - 0.3, y1, under]);
            parts.push(BoxSet::new(frame, &[ab], support_mat, 0.0, seed ^ 0xAB));
        } else {
            let xs: &[f64] = if width >= 10.0 { &[-hw + 0.4 + 0.5 * col_w, hw - 0.4 - 0.5 * col_w] } else { &[0.0] };
            let mut y = y_in + 0.5 * col_w;
            while y + 0.5 * col_w <= reach {
                for &x in xs {
                    let c = Aabb::new(
                        [x - 0.5 * col_w, sign * y - 0.5 * col_w, 0.0],
                        [x + 0.5 * col_w, sign * y + 0.5 * col_w, under],
                    );
                    parts.push(BoxSet::new(frame, &[c], support_mat, 0.0, seed ^ 0xC0));
                }
                y += col_pitch;
            }
        }
    }
    // Clear the ground: buildings and anything reaching above the deck's underside within 3 m of
    // its footprint, and anything where a support stands.
    let deck_wide = quad(&frame, &Aabb::new([-hw - 3.0, -reach - 3.0, 0.0], [hw + 3.0, reach + 3.0, 0.0]));
    let supports: Vec<[(f64, f64); 4]> = parts[1..].iter().map(|p| quad(&p.frame, &p.bound)).collect();
    objects.retain(|o| {
        let (fr, b) = o.bound();
        let q = quad(&fr, &b);
        let tall = matches!(o, Object::Building(_)) || o.zmax() > under - 0.3;
        !((tall && quads_overlap(&q, &deck_wide)) || supports.iter().any(|s| quads_overlap(&q, s)))
    });
    added.extend(parts.into_iter().map(Object::Bridge));
    let half = hw * (1.0 + reach * cp.kappa.abs()) + 3.0;
    (s_b - half, s_b + half)
}

/// Trees at `rate` per 100 m on each side: mostly in building gaps (behind the strips, which
/// reach `strip_depth` beyond the sidewalk) where there is room, else on the sidewalk — on its
/// outer part, or near the curb with a clear trunk of ≥ [`CROWN_CLEAR_M`] (its crown may then
/// overhang the parking strip and, by at most [`LANE_OVERHANG_M`], the outer lane). Each is shrunk
/// until it keeps clear of every keepout and of the road, trying the other sidewalk position,
/// else left out.
fn gen_trees(
    rng: &mut Rng,
    street: &Street,
    rate: f64,
    strip_depth: [f64; 2],
    (s_from, s_to): (f64, f64),
    keep: &mut Vec<Keepout>,
    out: &mut Vec<Object>,
) {
    let layout = street.layout;
    let spacing = 100.0 / rate;
    for side in 0..2 {
        let sd = &layout.sides[side];
        let sign = Street::sign(side);
        let mut s = s_from + rng.range(0.0, spacing);
        while s < s_to {
            // Every candidate draws the same numbers, placed or not.
            let gap_roll = rng.f64();
            let curb_first = rng.chance(0.5);
            let spots = [
                // (trunk's lateral distance, crown's lowest point): outer sidewalk, curb side, gap.
                (pmax(sd.sidewalk_out - rng.range(0.45, 0.75), sd.curb_out() + 0.6), rng.range(2.6, 5.4)),
                (sd.curb_out() + rng.range(0.5, 0.8), rng.range(CROWN_CLEAR_M, 6.0)),
                (sd.sidewalk_out + strip_depth[side] + rng.range(1.2, 3.0), rng.range(1.9, 4.0)),
            ];
            // Crown shape: round (half), broad, or columnar (narrower and taller); `e` = height / width.
            let (shape, shape_u) = (rng.below(4), rng.f64());
            let (e, r0) = match shape {
                2 => (0.6 + 0.25 * shape_u, rng.range(1.8, 3.4)),
                3 => (1.5 + 0.6 * shape_u, rng.range(1.0, 1.8)),
                _ => (0.85 + 0.45 * shape_u, rng.range(1.4, 3.4)),
            };
            let n = 1 + rng.below(3);
            let mut rel = [(0.0, 0.0, 1.0); 3]; // (along-road offset, height offset, radius) in units of R
            for l in rel.iter_mut().skip(1) {
                *l = (rng.range(-0.6, 0.6), rng.range(-0.15, 0.45), rng.range(0.55, 0.8));
            }
            let trunk_k = rng.range(0.8, 1.2);
            let bark = rng.pick(&[[0.30, 0.24, 0.18], [0.38, 0.34, 0.30], [0.24, 0.20, 0.16], [0.45, 0.42, 0.38]]);
            let tone = rng.range(0.8, 1.2) as f32;
            let (dark, light) = rng.pick(&[
                ([0.06, 0.11, 0.04], [0.26, 0.40, 0.12]),
                ([0.05, 0.10, 0.05], [0.18, 0.32, 0.12]),
                ([0.08, 0.12, 0.04], [0.34, 0.42, 0.14]),
                ([0.07, 0.10, 0.05], [0.30, 0.36, 0.18]),
                ([0.12, 0.09, 0.03], [0.55, 0.42, 0.12]),
            ]);
            let tseed = rng.next_u64() as u32;
            let s_here = s;
            s += spacing * rng.range(0.75, 1.25);

            let gap_from = sd.sidewalk_out + strip_depth[side] + 0.05;
            let in_gap = gap_roll < 0.7 && Street::free_depth(keep, side, s_here, gap_from, 5.0) >= 5.0;
            let order: &[usize] = if in_gap {
                &[2]
            } else if curb_first {
                &[1, 0]
            } else {
                &[0, 1]
            };
            // Crown extents in units of R: lowest point, top, reach along the road.
            let zlo = rel[..n].iter().map(|&(_, dz, r)| dz - r * e).fold(f64::INFINITY, pmin);
            let ztop = rel[..n].iter().map(|&(_, dz, r)| dz + r * e).fold(f64::NEG_INFINITY, pmax);
            let along = rel[..n].iter().map(|&(ds, _, r)| ds.abs() + r).fold(0.0, pmax);
            let cp = street.curve.at(s_here);
            let mut placed = None;
            'spots: for &spot in order {
                let (lat, hb) = spots[spot];
                // The road: low crowns stay over the sidewalk, high ones overhang the outer lane a little.
                let road_limit =
                    if hb < CROWN_CLEAR_M { sd.road_edge + 0.05 } else { layout.half_lanes - LANE_OVERHANG_M };
                let grow = 1.15 * (1.0 + (lat + 4.0) * cp.kappa.abs());
                let mut r = pmin(r0, lat - road_limit);
                for _ in 0..5 {
                    if r < 1.0 {
                        break;
                    }
                    let trunk_r = (0.07 + 0.045 * r) * trunk_k;
                    let crown = Keepout {
                        side,
                        s0: s_here - along * r * grow - 0.1,
                        s1: s_here + along * r * grow + 0.1,
                        l0: lat - r - 0.1,
                        l1: lat + r + 0.1,
                        z0: hb,
                        z1: hb + (ztop - zlo) * r,
                    };
                    let trunk = Keepout {
                        side,
                        s0: s_here - trunk_r - 0.1,
                        s1: s_here + trunk_r + 0.1,
                        l0: lat - trunk_r - 0.1,
                        l1: lat + trunk_r + 0.1,
                        z0: 0.0,
                        z1: hb,
                    };
                    if keep.iter().all(|k| !k.hits(&crown) && !k.hits(&trunk)) {
                        placed = Some((lat, hb, r, trunk_r, crown, trunk));
                        break 'spots;
                    }
                    r *= 0.85;
                }
            }
            let Some((lat, hb, r, trunk_r, crown, trunk)) = placed else { continue };
            keep.push(crown);
            keep.push(trunk);
            let (x, y) = cp.offset(sign * lat);
            let zc = hb - zlo * r;
            let mut lobes = [Lobe { c: [x, y, zc], r, k: 1.0 / e }; 3];
            for (l, &(ds, dz, rr)) in lobes.iter_mut().zip(&rel).take(n) {
                *l = Lobe { c: [x + cp.tx * ds * r, y + cp.ty * ds * r, zc + dz * r], r: rr * r, k: 1.0 / e };
            }
            let [trunk, crown] = Tree::new(
                x,
                y,
                trunk_r,
                zc,
                &lobes[..n],
                scale(bark, tone),
                scale(dark, tone),
                scale(light, tone),
                tseed,
            );
            out.push(Object::Tree(trunk));
            out.push(Object::Tree(crown));
        }
    }
}

impl Tree {
    /// The trunk and the crown of a tree.
    #[allow(clippy::too_many_arguments)]
    fn new(
        x: f64,
        y: f64,
        trunk_r: f64,
        trunk_h: f64,
        crown: &[Lobe],
        bark: Rgb,
        leaf_dark: Rgb,
        leaf_light: Rgb,
        seed: u32,
    ) -> [Self; 2] {
        let n = pmin(crown.len(), 3);
        let mut lobes = [crown[0]; 3];
        lobes[..n].copy_from_slice(&crown[..n]);
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for l in &lobes[..n] {
            let rz = l.r / l.k;
            for (a, ext) in [l.r, l.r, rz].into_iter().enumerate() {
                lo[a] = pmin(lo[a], l.c[a] - ext);
                hi[a] = pmax(hi[a], l.c[a] + ext);
            }
        }
        let bc = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])];
        let mut br: f64 = 0.0;
        for l in &lobes[..n] {
            let d = ((l.c[0] - bc[0]).powi(2) + (l.c[1] - bc[1]).powi(2) + (l.c[2] - bc[2]).powi(2)).sqrt();
            br = pmax(br, d + pmax(l.r, l.r / l.k));
        }
        let br = br * (1.0 + 1e-9) + 1e-9;
        let crown = Self {
            crown: true,
            x,
            y,
            trunk_r,
            trunk_h,
            lobes,
            n,
            bc,
            br2: br * br,
            lo,
            hi,
            bark,
            leaf_dark,
            leaf_light,
            seed,
        };
        let trunk = Self {
            crown: false,
            lo: [x - trunk_r, y - trunk_r, 0.0],
            hi: [x + trunk_r, y + trunk_r, trunk_h],
            ..crown.clone()
        };
        [trunk, crown]
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Drive, DriveParams, WorldStyle};
    use super::*;

    /// A classic world with every kind of scenery forced on.
    fn lush(seed: u64, frames: usize) -> Drive {
        let mut style = WorldStyle::classic();
        style.scenery =
            SceneryStyle { trees_per_100m: (12.0, 12.0), hedge_prob: 1.0, fence_prob: 1.0, overpass_prob: 1.0 };
        Drive::generate(&DriveParams { seed, frames, style, ..Default::default() })
    }

    #[test]
    fn pseudo_angle_is_close_to_atan2_and_continuous() {
        let mut prev = pseudo_angle(1.0, -1e-12);
        for i in 1..=20000 {
            let a = -std::f64::consts::PI + i as f64 * std::f64::consts::TAU / 20000.0;
            let (x, y) = (a.cos() * 2.5, a.sin() * 2.5);
            let p = pseudo_angle(x, y);
            assert!((p - y.atan2(x)).abs() < 0.005, "{a}: {p}");
            if i < 20000 {
                assert!((p - prev).abs() < 0.002 || i == 1, "jump at {a}");
            }
            prev = p;
        }
    }

    #[test]
    fn a_zero_scenery_adds_nothing() {
        for seed in 0..4 {
            let classic =
                Drive::generate(&DriveParams { seed, frames: 30, style: WorldStyle::classic(), ..Default::default() });
            assert!(classic
                .objects
                .iter()
                .all(|o| !matches!(o, Object::Tree(_) | Object::Hedge(_) | Object::Fence(_) | Object::Bridge(_))));
        }
    }

    /// Every piece of scenery stays off the road (low crowns over the sidewalk at most), off the
    /// sidewalk (strips and supports beyond it), and clear of the buildings.
    #[test]
    fn scenery_stays_off_the_road_and_clear_of_buildings() {
        let mut counts = [0usize; 4];
        for seed in 0..12 {
            let d = lush(seed, 150);
            let l = &d.layout;
            let side_of = |x: f64, y: f64| {
                let (s, dd, _) = d.curve.project(x, y, None);
                (s, dd.abs(), l.side(dd))
            };
            let buildings: Vec<[(f64, f64); 4]> = d
                .objects
                .iter()
                .filter_map(|o| match o {
                    Object::Building(b) => Some(quad(&b.frame, &Aabb::new([-b.hx, -b.hy, 0.0], [b.hx, b.hy, b.h]))),
                    _ => None,
                })
                .collect();
            for o in &d.objects {
                match o {
                    Object::Tree(t) if !t.crown => {
                        counts[0] += 1;
                        let (_, lat, sd) = side_of(t.x, t.y);
                        assert!(lat >= sd.curb_out() + 0.5, "seed {seed}: trunk {lat} m from the centre line");
                        let tr = t.trunk_r;
                        let trunk =
                            [(t.x - tr, t.y - tr), (t.x + tr, t.y - tr), (t.x + tr, t.y + tr), (t.x - tr, t.y + tr)];
                        assert!(
                            buildings.iter().all(|b| !quads_overlap(b, &trunk)),
                            "seed {seed}: trunk in a building"
                        );
                    }
                    Object::Tree(t) => {
                        let (_, lat, sd) = side_of(t.x, t.y);
                        assert!(lat >= sd.curb_out() + 0.5, "seed {seed}: trunk {lat} m from the centre line");
                        let crown_bottom =
                            t.lobes[..t.n].iter().map(|lb| lb.c[2] - lb.r / lb.k).fold(f64::INFINITY, pmin);
                        for lb in &t.lobes[..t.n] {
                            let (_, lat, sd) = side_of(lb.c[0], lb.c[1]);
                            let bottom = lb.c[2] - lb.r / lb.k;
                            let limit = if crown_bottom < CROWN_CLEAR_M - 1e-9 {
                                sd.road_edge
                            } else {
                                l.half_lanes - LANE_OVERHANG_M - 0.05
                            };
                            assert!(lat - lb.r >= limit - 0.02, "seed {seed}: crown over the road ({lat} − {})", lb.r);
                            assert!(bottom >= 1.8, "seed {seed}: crown down to {bottom} m");
                        }
                    }
                    Object::Hedge(p) | Object::Fence(p) => {
                        counts[if matches!(o, Object::Hedge(_)) { 1 } else { 2 }] += 1;
                        let q = quad(&p.frame, &p.bound);
                        for &(x, y) in &q {
                            let (_, lat, sd) = side_of(x, y);
                            assert!(lat >= sd.sidewalk_out - 0.01, "seed {seed}: strip on the sidewalk ({lat})");
                        }
                        assert!(p.bound.hi[2] <= 2.0 + 1e-9);
                        assert!(buildings.iter().all(|b| !quads_overlap(b, &q)), "seed {seed}: strip in a building");
                    }
                    Object::Bridge(p) => {
                        counts[3] += 1;
                        let q = quad(&p.frame, &p.bound);
                        assert!(buildings.iter().all(|b| !quads_overlap(b, &q)), "seed {seed}: bridge in a building");
                        if p.bound.lo[2] > 0.0 {
                            assert!(p.bound.lo[2] >= DECK_UNDERSIDE_M.0 && p.bound.lo[2] <= DECK_UNDERSIDE_M.1);
                        } else {
                            for &(x, y) in &q {
                                let (_, lat, sd) = side_of(x, y);
                                assert!(lat >= sd.sidewalk_out + 0.4, "seed {seed}: support at {lat} m");
                            }
                        }
                    }
                    _ => {}
                }
            }
        }
        eprintln!("trees, hedges, fences, bridge parts: {counts:?}");
        assert!(counts.iter().all(|&c| c > 10), "{counts:?}");
    }

    #[test]
    fn the_overpass_is_over_the_path_and_clear_of_lamps() {
        for seed in 0..10 {
            let d = lush(seed, 200);
            let decks: Vec<&BoxSet> = d
                .objects
                .iter()
                .filter_map(|o| match o {
                    Object::Bridge(p) if p.bound.lo[2] > 0.0 => Some(p),
                    _ => None,
                })
                .collect();
            assert_eq!(decks.len(), 1, "seed {seed}");
            let deck = decks[0];
            let (s_b, _, _) = d.curve.project(deck.frame.cx, deck.frame.cy, None);
            let (a, b) = (d.ego_s[0], *d.ego_s.last().unwrap());
            assert!(s_b > a + 15.0 && s_b < b, "seed {seed}: deck at {s_b} outside ({a}, {b})");
            let fp = quad(&deck.frame, &deck.bound);
            for o in &d.objects {
                if matches!(o, Object::Bridge(_)) {
                    continue;
                }
                let (fr, bb) = o.bound();
                if o.zmax() > deck.bound.lo[2] - 0.3 {
                    assert!(
                        !quads_overlap(&quad(&fr, &bb), &fp),
                        "seed {seed}: {} m tall object under the deck",
                        o.zmax()
                    );
                }
            }
        }
    }
}
