//! The road: an arc-length-parametrised centre line (heading a smooth seeded function of `s`,
//! bounded so the road never turns back), its cross-section (lanes, markings, parking strips,
//! curbs, sidewalks), projection of ground points to road coordinates `(s, d)` (`d` > 0 left of the
//! centre line), the ground's textures and the curb strips' ray intersection.

use super::rng::{Rng, Smooth};
use super::texture::{fbm, ffloor, filtered_box, filtered_pulse, hash2f, mix, octave_fade, value_noise, Rgb};
use super::SurfaceClass;

/// Centre-line sample spacing (m).
const DS: f64 = 1.0;

#[derive(Clone, Copy, Debug)]
struct Sample {
    x: f64,
    y: f64,
    /// Unit tangent.
    tx: f64,
    ty: f64,
    /// Curvature on `[s_i, s_i + DS)` (1/m, > 0 turns left).
    k: f64,
}

/// A point of the centre line with its frame.
#[derive(Clone, Copy, Debug)]
pub struct CurvePoint {
    pub x: f64,
    pub y: f64,
    /// Unit tangent (direction of increasing s).
    pub tx: f64,
    pub ty: f64,
    pub kappa: f64,
}

impl CurvePoint {
    /// Unit left normal.
    #[inline]
    pub fn nx(&self) -> f64 {
        -self.ty
    }
    #[inline]
    pub fn ny(&self) -> f64 {
        self.tx
    }
    /// Heading angle of the tangent (rad, from world x towards y).
    pub fn heading(&self) -> f64 {
        self.ty.atan2(self.tx)
    }
    /// The point at lateral offset `d` (left positive).
    #[inline]
    pub fn offset(&self, d: f64) -> (f64, f64) {
        (self.x + d * self.nx(), self.y + d * self.ny())
    }
}

/// The road centre line, sampled every `DS` metres on `[s_min, s_max]` and extended by straight
/// lines beyond. Positions are integrated with the exact second-order step
/// `c(s_i + Δ) = c_i + t_i·Δ + ½κ_i·Δ²·n_i`, so the curve is continuous everywhere.
#[derive(Clone, Debug)]
pub struct RoadCurve {
    s_min: f64,
    samples: Vec<Sample>,
    /// Initial guesses for projection: `s` at `x = xt_x0 + i·XT_STEP` (x(s) is monotone since
    /// the heading stays within ±1 rad).
    xt_x0: f64,
    xt: Vec<f64>,
    /// Arc-length guesses on a coarse grid over the road's surroundings (NaN far from the road):
    /// `lut[iy·lut_nx + ix]` for the cell with lower corner `(lut_x0 + ix·LUT_CELL, lut_y0 + iy·LUT_CELL)`.
    lut_x0: f64,
    lut_y0: f64,
    lut_nx: usize,
    lut_ny: usize,
    lut: Vec<f32>,
}

const XT_STEP: f64 = 2.0;
const LUT_CELL: f64 = 8.0;
/// The lookup grid covers points up to this far from the centre line.
const LUT_REACH: f64 = 90.0;

impl RoadCurve {
    /// Heading `θ(s) = A·(g(s) − g(0))` with `|θ'| ≤ max_curvature·curviness`, `|θ| ≤ 1 rad`;
    /// `c(0) = origin0` with heading 0 (world x).
    pub fn generate(rng: &mut Rng, max_curvature: f64, s_min: f64, s_max: f64, origin0: (f64, f64)) -> Self {
        let g = Smooth::new(rng, 250.0, 1200.0);
        // 15% of drives straight, the rest with a random share of the allowed curvature.
        let curviness = if rng.chance(0.15) { 0.0 } else { rng.range(0.4, 1.0) };
        let mut amp =
            if g.max_derivative() > 0.0 { max_curvature.max(0.0) * curviness / g.max_derivative() } else { 0.0 };
        amp = amp.min(0.5); // |θ| ≤ 2·amp ≤ 1 rad
        let theta = |s: f64| amp * (g.eval(s) - g.eval(0.0));
        let n_back = ((-s_min) / DS).ceil().max(1.0) as usize;
        let n_fwd = (s_max / DS).ceil().max(1.0) as usize;
        let s_min = -(n_back as f64) * DS;
        let n = n_back + n_fwd + 1;
        let mut samples = vec![Sample { x: 0.0, y: 0.0, tx: 1.0, ty: 0.0, k: 0.0 }; n];
        let s_of = |i: usize| s_min + i as f64 * DS;
        for (i, smp) in samples.iter_mut().enumerate() {
            let (th0, th1) = (theta(s_of(i)), theta(s_of(i + 1)));
            let (sn, cs) = th0.sin_cos();
            *smp = Sample { x: 0.0, y: 0.0, tx: cs, ty: sn, k: (th1 - th0) / DS };
        }
        samples[n_back].tx = 1.0;
        samples[n_back].ty = 0.0;
        samples[n_back].x = origin0.0;
        samples[n_back].y = origin0.1;
        for i in n_back + 1..n {
            let p = samples[i - 1];
            samples[i].x = p.x + p.tx * DS + 0.5 * p.k * DS * DS * (-p.ty);
            samples[i].y = p.y + p.ty * DS + 0.5 * p.k * DS * DS * p.tx;
        }
        for i in (0..n_back).rev() {
            let (q, nx) = (samples[i], samples[i + 1]);
            samples[i].x = nx.x - (q.tx * DS + 0.5 * q.k * DS * DS * (-q.ty));
            samples[i].y = nx.y - (q.ty * DS + 0.5 * q.k * DS * DS * q.tx);
        }
        let mut curve = Self {
            s_min,
            samples,
            xt_x0: 0.0,
            xt: Vec::new(),
            lut_x0: 0.0,
            lut_y0: 0.0,
            lut_nx: 0,
            lut_ny: 0,
            lut: Vec::new(),
        };
        // x → s table by walking the (monotone in x) samples.
        let x0 = curve.samples[0].x;
        let x1 = curve.samples[n - 1].x;
        let m = ((x1 - x0) / XT_STEP).ceil() as usize + 1;
        let mut xt = Vec::with_capacity(m);
        let mut j = 0usize;
        for i in 0..m {
            let x = x0 + i as f64 * XT_STEP;
            while j + 2 < n && curve.samples[j + 1].x <= x {
                j += 1;
            }
            let (a, b) = (curve.samples[j], curve.samples[j + 1]);
            let f = if b.x > a.x { ((x - a.x) / (b.x - a.x)).clamp(0.0, 1.0) } else { 0.0 };
            xt.push(s_of(j) + f * DS);
        }
        curve.xt_x0 = x0;
        curve.xt = xt;
        // Coarse arc-length lookup: exact projections of the cell centres.
        let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
        for smp in &curve.samples {
            y0 = y0.min(smp.y);
            y1 = y1.max(smp.y);
        }
        let (lx0, ly0) = (x0 - LUT_REACH, y0 - LUT_REACH);
        let nx = ((x1 + LUT_REACH - lx0) / LUT_CELL).ceil() as usize + 1;
        let ny = ((y1 + LUT_REACH - ly0) / LUT_CELL).ceil() as usize + 1;
        let mut lut = vec![f32::NAN; nx * ny];
        for iy in 0..ny {
            for ix in 0..nx {
                let (cx, cy) = (lx0 + (ix as f64 + 0.5) * LUT_CELL, ly0 + (iy as f64 + 0.5) * LUT_CELL);
                let (s, d, _) = curve.project_robust(cx, cy, curve.guess(cx));
                if d.abs() < LUT_REACH + LUT_CELL {
                    lut[iy * nx + ix] = s as f32;
                }
            }
        }
        curve.lut_x0 = lx0;
        curve.lut_y0 = ly0;
        curve.lut_nx = nx;
        curve.lut_ny = ny;
        curve.lut = lut;
        curve
    }

    pub fn s_min(&self) -> f64 {
        self.s_min
    }

    pub fn s_max(&self) -> f64 {
        self.s_min + (self.samples.len() - 1) as f64 * DS
    }

    /// The centre line at arc length `s` (straight extensions outside the sampled range).
    #[inline]
    pub fn at(&self, s: f64) -> CurvePoint {
        let f = (s - self.s_min) * (1.0 / DS);
        let last = self.samples.len() - 1;
        let (i, k) = if f < 0.0 {
            (0, 0.0)
        } else if f >= last as f64 {
            (last, 0.0)
        } else {
            let i = f as usize;
            (i, self.samples[i].k)
        };
        let smp = &self.samples[i];
        let dl = s - (self.s_min + i as f64 * DS);
        let (nx, ny) = (-smp.ty, smp.tx);
        let h = 0.5 * k * dl * dl;
        let x = smp.x + smp.tx * dl + h * nx;
        let y = smp.y + smp.ty * dl + h * ny;
        // Tangent rotated by κΔ (second-order, renormalised to first order).
        let a = k * dl;
        let r = 1.0 - 0.5 * a * a;
        let tx = (smp.tx + a * nx) * r;
        let ty = (smp.ty + a * ny) * r;
        CurvePoint { x, y, tx, ty, kappa: k }
    }

    /// Initial arc-length guess for a point at world `x`.
    #[inline]
    fn guess(&self, x: f64) -> f64 {
        let f = (x - self.xt_x0) * (1.0 / XT_STEP);
        let last = self.xt.len() - 1;
        if f <= 0.0 {
            let p = self.samples[0];
            return self.xt[0] + (x - self.xt_x0) / p.tx.max(0.3);
        }
        if f >= last as f64 {
            let p = self.samples[self.samples.len() - 1];
            return self.xt[last] + (x - (self.xt_x0 + last as f64 * XT_STEP)) / p.tx.max(0.3);
        }
        let i = f as usize;
        let fr = f - i as f64;
        self.xt[i] + (self.xt[i + 1] - self.xt[i]) * fr
    }

    /// Road coordinates `(s, d)` of the ground point `(x, y)` (foot point of the perpendicular on the
    /// centre line) and the centre-line frame there; `hint` is an arc length within a few metres of
    /// the answer. Near the road (within ~90 m) this is a coarse-grid guess plus two Newton steps
    /// (accurate to ~1e-6 m), farther away an iterated projection whose `s` is approximate (only `d`
    /// matters there).
    #[inline]
    pub fn project(&self, x: f64, y: f64, hint: Option<f64>) -> (f64, f64, CurvePoint) {
        let guess = hint.or_else(|| {
            let fx = (x - self.lut_x0) * (1.0 / LUT_CELL);
            let fy = (y - self.lut_y0) * (1.0 / LUT_CELL);
            if fx >= 0.0 && fy >= 0.0 && fx < self.lut_nx as f64 && fy < self.lut_ny as f64 {
                let g = self.lut[fy as usize * self.lut_nx + fx as usize];
                (!g.is_nan()).then_some(g as f64)
            } else {
                None
            }
        });
        match guess {
            Some(s0) => {
                let mut s = s0;
                let mut cp = self.at(s);
                for _ in 0..2 {
                    s += Self::newton_step(&cp, x, y);
                    cp = self.at(s);
                }
                let d = (x - cp.x) * cp.nx() + (y - cp.y) * cp.ny();
                (s, d, cp)
            }
            None => self.project_robust(x, y, self.guess(x)),
        }
    }

    /// One curvature-corrected Newton step of the foot-point arc length.
    #[inline(always)]
    fn newton_step(cp: &CurvePoint, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - cp.x, y - cp.y);
        let along = dx * cp.tx + dy * cp.ty;
        let d = dx * cp.nx() + dy * cp.ny();
        let denom = (1.0 - cp.kappa * d).max(0.25);
        (along / denom).clamp(-400.0, 400.0)
    }

    /// Iterated projection from a rough guess (up to 12 steps, until the step is < 1 µm).
    fn project_robust(&self, x: f64, y: f64, s0: f64) -> (f64, f64, CurvePoint) {
        let mut s = s0;
        let mut cp = self.at(s);
        for _ in 0..12 {
            let step = Self::newton_step(&cp, x, y);
            s += step;
            cp = self.at(s);
            if step.abs() < 1e-6 {
                break;
            }
        }
        let d = (x - cp.x) * cp.nx() + (y - cp.y) * cp.ny();
        (s, d, cp)
    }
}

/// A painted line: centred at lateral `d`, half width `half_w`, optionally dashed
/// (`period`, `dash` length, `phase`).
#[derive(Clone, Copy, Debug)]
pub struct Line {
    pub d: f64,
    pub half_w: f64,
    pub dash: Option<(f64, f64, f64)>,
}

/// One side of the street (index 0 = right, d < 0; 1 = left, d > 0); all distances are |d|.
#[derive(Clone, Copy, Debug)]
pub struct Side {
    pub parking: bool,
    /// The road surface ends (curb starts) here.
    pub road_edge: f64,
    pub curb_w: f64,
    /// Outer edge of the sidewalk (terrain/forecourt beyond).
    pub sidewalk_out: f64,
}

impl Side {
    pub fn curb_out(&self) -> f64 {
        self.road_edge + self.curb_w
    }
}

/// Street cross-section and ground materials.
#[derive(Clone, Debug)]
pub struct Layout {
    pub lanes_per_dir: usize,
    pub lane_w: f64,
    /// |d| of the outer edge lines (driving lanes end here).
    pub half_lanes: f64,
    pub park_w: f64,
    pub sides: [Side; 2],
    pub curb_h: f64,
    pub lines: Vec<Line>,
    /// Lateral position of the ego lane's centre.
    pub ego_d: f64,
    asphalt: Rgb,
    park_asphalt: Rgb,
    paint: Rgb,
    slab: Rgb,
    slab_size: f64,
    curb_col: Rgb,
    grass: Rgb,
    gravel: Rgb,
    seed: u32,
}

impl Layout {
    pub fn generate(rng: &mut Rng) -> Self {
        let lanes_per_dir = if rng.chance(0.25) { 2 } else { 1 };
        let lane_w = rng.range(3.0, 3.5);
        let half_lanes = lanes_per_dir as f64 * lane_w;
        let park_w = rng.range(2.0, 2.4);
        let curb_h = 0.12;
        let mut sides = [Side { parking: false, road_edge: 0.0, curb_w: 0.0, sidewalk_out: 0.0 }; 2];
        for side in sides.iter_mut() {
            let parking = rng.chance(0.8);
            let road_edge = half_lanes + if parking { park_w } else { rng.range(0.3, 0.6) };
            let curb_w = rng.range(0.15, 0.25);
            let sidewalk_out = road_edge + curb_w + rng.range(2.2, 4.0);
            *side = Side { parking, road_edge, curb_w, sidewalk_out };
        }
        let line_w = rng.range(0.10, 0.15);
        let mut lines = Vec::new();
        // Centre line: dashed on two-lane roads, solid between two-lane carriageways.
        if lanes_per_dir == 1 {
            lines.push(Line {
                d: 0.0,
                half_w: 0.5 * line_w,
                dash: Some((rng.range(8.0, 12.0), 3.0, rng.range(0.0, 10.0))),
            });
        } else {
            lines.push(Line { d: 0.0, half_w: 0.6 * line_w, dash: None });
            for sign in [-1.0, 1.0] {
                lines.push(Line {
                    d: sign * lane_w,
                    half_w: 0.5 * line_w,
                    dash: Some((12.0, 4.0, rng.range(0.0, 12.0))),
                });
            }
        }
        // Edge lines (solid) at the outer lane edges.
        for sign in [-1.0, 1.0] {
            lines.push(Line { d: sign * (half_lanes - 0.5 * line_w), half_w: 0.5 * line_w, dash: None });
        }
        let ego_lane = rng.below(lanes_per_dir);
        let ego_d = -(ego_lane as f64 + 0.5) * lane_w;
        let g = rng.range(0.26, 0.36) as f32;
        let tint = rng.range(-0.015, 0.015) as f32;
        let asphalt = [g + tint, g + 0.005, g - tint + 0.01];
        let park_asphalt = [g + 0.04 + tint, g + 0.045, g + 0.05];
        let paint = [0.86, 0.86, 0.82];
        let sl = rng.range(0.55, 0.72) as f32;
        let slab = rng.pick(&[[sl, sl * 0.97, sl * 0.92], [sl * 0.95, sl * 0.85, sl * 0.78], [sl, sl, sl]]);
        let slab_size = rng.pick(&[0.3, 0.4, 0.5, 0.6]);
        let curb_col = [0.62, 0.61, 0.58];
        let grass = [0.25, 0.36, 0.15];
        let gravel = [0.48, 0.44, 0.38];
        let seed = rng.next_u64() as u32;
        Self {
            lanes_per_dir,
            lane_w,
            half_lanes,
            park_w,
            sides,
            curb_h,
            lines,
            ego_d,
            asphalt,
            park_asphalt,
            paint,
            slab,
            slab_size,
            curb_col,
            grass,
            gravel,
            seed,
        }
    }

    #[inline]
    pub fn side(&self, d: f64) -> &Side {
        &self.sides[(d > 0.0) as usize]
    }

    /// Lateral centre of the driving lane `i` on the right-hand carriageway (i = 0 next to the centre
    /// line); negative of it for the oncoming carriageway.
    pub fn lane_centre(&self, i: usize) -> f64 {
        (i as f64 + 0.5) * self.lane_w
    }

    /// Class and albedo of the ground (z = 0) at world `(x, y)`, road coordinates `(s, d)`, with
    /// footprints `ext_s`, `ext_d` along the road tangent and normal and `ext` (the larger).
    pub fn ground(&self, x: f64, y: f64, s: f64, d: f64, ext_s: f64, ext_d: f64, ext: f64) -> (SurfaceClass, Rgb) {
        let side = self.side(d);
        let ad = d.abs();
        let seed = self.seed;
        if ad < side.road_edge {
            // Asphalt: large patches + fine grain (multi-octave), wheel tracks, repairs.
            let grain = fbm(x, y, 1.6, 7, 0.62, ext, seed);
            let patch = fbm(x, y, 14.0, 2, 0.5, ext, seed ^ 0x51);
            let mut lum = 1.0 + 0.16 * grain + 0.10 * patch;
            let base = if ad > self.half_lanes { self.park_asphalt } else { self.asphalt };
            if ad < self.half_lanes {
                // Darker wheel tracks, 0.75 m either side of each lane centre.
                let lane_pos = (ad / self.lane_w).fract() * self.lane_w - 0.5 * self.lane_w;
                let q = (lane_pos.abs() - 0.78) / 0.28;
                let track = (-q * q).exp() as f32 * octave_fade(0.6, ext_d);
                lum -= 0.10 * track;
            }
            let mut c = [base[0] * lum, base[1] * lum, base[2] * lum];
            // Painted lines.
            let mut paint = 0.0f32;
            for l in &self.lines {
                if (d - l.d).abs() > l.half_w + ext_d {
                    continue;
                }
                let mut cov = filtered_box(d, l.d - l.half_w, l.d + l.half_w, ext_d);
                if let Some((period, dash, phase)) = l.dash {
                    if cov > 0.0 {
                        cov *= filtered_pulse(s + phase, period, 0.0, dash, ext_s);
                    }
                }
                paint = paint.max(cov);
            }
            if paint > 0.0 {
                let wear = 0.88 + 0.12 * grain;
                c = mix(c, [self.paint[0] * wear, self.paint[1] * wear, self.paint[2] * wear], paint);
            }
            let class = if paint > 0.5 { SurfaceClass::LaneMarking } else { SurfaceClass::Road };
            return (class, c);
        }
        if ad < side.curb_out() {
            // Only reached at grazing numerical edges of the curb; give it the curb's colour.
            return (SurfaceClass::Sidewalk, self.curb_col);
        }
        if ad < side.sidewalk_out {
            // Paving slabs: joints (box-filtered), per-slab tint faded by the footprint, grain.
            let p = self.slab_size;
            let dd = ad - side.curb_out();
            let jw = 0.012;
            let js = filtered_pulse(s, p, 0.0, jw, ext_s);
            let jd = filtered_pulse(dd, p, 0.0, jw, ext_d);
            let joint = 1.0 - (1.0 - js) * (1.0 - jd);
            let tint =
                (hash2f(ffloor(s / p) as i64 as i32, ffloor(dd / p) as i32, seed ^ 0x77) - 0.5) * octave_fade(p, ext);
            let grain = fbm(x, y, 2.5, 6, 0.6, ext, seed ^ 0x99);
            let lum = 1.0 + 0.12 * tint + 0.12 * grain;
            let c = [self.slab[0] * lum, self.slab[1] * lum, self.slab[2] * lum];
            return (SurfaceClass::Sidewalk, mix(c, [0.3, 0.3, 0.3], 0.6 * joint));
        }
        // Terrain beyond the sidewalk (forecourts, verges, behind buildings): grass / gravel.
        let m = value_noise(x * 0.08, y * 0.08, seed ^ 0x1234);
        let grain = fbm(x, y, 3.0, 7, 0.62, ext, seed ^ 0x4321);
        let c = mix(self.grass, self.gravel, smooth01((m - 0.45) * 6.0));
        let lum = 1.0 + 0.22 * grain;
        (SurfaceClass::Sidewalk, [c[0] * lum, c[1] * lum, c[2] * lum])
    }

    /// Albedo of a curb at arc length `s`; `v` is the second texture coordinate (height on the
    /// faces, lateral position on the top); `ext` the footprint.
    pub fn curb(&self, x: f64, y: f64, s: f64, v: f64, ext_s: f64, ext: f64) -> Rgb {
        let joint = filtered_pulse(s, 1.0, 0.0, 0.012, ext_s);
        let grain = fbm(x + v, y - v, 0.8, 5, 0.6, ext, self.seed ^ 0xC0B);
        let lum = 1.0 + 0.12 * grain;
        let c = [self.curb_col[0] * lum, self.curb_col[1] * lum, self.curb_col[2] * lum];
        mix(c, [0.35, 0.35, 0.34], 0.7 * joint)
    }
}

/// A ray's hit on a curb strip (the raised band `|d| ∈ [road_edge, curb_out]`, `0 ≤ z ≤ curb_h`).
#[derive(Clone, Copy, Debug)]
pub struct CurbHit {
    pub t: f64,
    pub normal: [f64; 3],
    /// Arc length and second texture coordinate (height on a face, |d| on the top).
    pub s: f64,
    pub v: f64,
    /// Road tangent at the hit (for footprints).
    pub tangent: [f64; 2],
}

/// Whether the descending ray `o + t·d` meets a curb strip before reaching the ground at `t_g`
/// (whose road coordinates are `s_g`, `d_g`, frame `cp_g`). The ray is above the strips until
/// `t_top` (where it crosses the curb height); between `t_top` and `t_g` its lateral coordinate is
/// interpolated linearly and refined by one exact projection.
#[allow(clippy::too_many_arguments)]
pub fn curb_hit(
    curve: &RoadCurve,
    layout: &Layout,
    o: &[f64; 3],
    d: &[f64; 3],
    t_top: f64,
    t_g: f64,
    s_g: f64,
    d_g: f64,
    cp_g: &CurvePoint,
) -> Option<CurbHit> {
    let (px, py) = (o[0] + t_top * d[0], o[1] + t_top * d[1]);
    let (gx, gy) = (o[0] + t_g * d[0], o[1] + t_g * d[1]);
    let (ex, ey) = (px - gx, py - gy);
    let along = ex * cp_g.tx + ey * cp_g.ty;
    let lat = ex * cp_g.nx() + ey * cp_g.ny();
    let d_top_lin = d_g + lat;
    let margin = 0.05 + cp_g.kappa.abs() * (ex * ex + ey * ey) + 1e-3 * d_g.abs();
    let (lo, hi) = (d_top_lin.min(d_g) - margin, d_top_lin.max(d_g) + margin);
    let mut best: Option<CurbHit> = None;
    let mut top: Option<(f64, f64, CurvePoint)> = None;
    for (i, side) in layout.sides.iter().enumerate() {
        {
            let (b0, b1) = if i == 0 { (-side.curb_out(), -side.road_edge) } else { (side.road_edge, side.curb_out()) };
            if hi < b0 || lo > b1 {
                continue;
            }
            let (s_top, d_top, cp_top) = *top.get_or_insert_with(|| curve.project(px, py, Some(s_g + along)));
            if d_top >= b0 && d_top <= b1 {
                let h = CurbHit {
                    t: t_top,
                    normal: [0.0, 0.0, 1.0],
                    s: s_top,
                    v: d_top.abs(),
                    tangent: [cp_top.tx, cp_top.ty],
                };
                if best.map_or(true, |b| h.t < b.t) {
                    best = Some(h);
                }
                continue;
            }
            let (b, sign) = if d_top < b0 { (b0, -1.0) } else { (b1, 1.0) };
            if (d_top - b) * (d_g - b) > 0.0 || d_g == d_top {
                continue;
            }
            let slope = (d_g - d_top) / (t_g - t_top);
            let mut t = t_top + (b - d_top) / slope;
            let (qx, qy) = (o[0] + t * d[0], o[1] + t * d[1]);
            let (s_q, d_q, _) =
                curve.project(qx, qy, Some(s_top + (t - t_top) * (d[0] * cp_top.tx + d[1] * cp_top.ty)));
            t = (t + (b - d_q) / slope).clamp(t_top, t_g);
            let (qx, qy) = (o[0] + t * d[0], o[1] + t * d[1]);
            let (s_q2, _, cp_q) = curve.project(qx, qy, Some(s_q));
            let z = o[2] + t * d[2];
            let h = CurbHit {
                t,
                normal: [sign * cp_q.nx(), sign * cp_q.ny(), 0.0],
                s: s_q2,
                v: z,
                tangent: [cp_q.tx, cp_q.ty],
            };
            if best.map_or(true, |bb| h.t < bb.t) {
                best = Some(h);
            }
        }
    }
    best
}

#[inline]
fn smooth01(x: f32) -> f32 {
    let t = x.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_is_continuous_and_unit_speed() {
        for seed in 0..8 {
            let mut rng = Rng::new(seed);
            let c = RoadCurve::generate(&mut rng, 1.0 / 150.0, -100.0, 800.0, (0.0, 1.6));
            let p0 = c.at(0.0);
            assert!((p0.x - 0.0).abs() < 1e-12 && (p0.y - 1.6).abs() < 1e-12 && (p0.tx - 1.0).abs() < 1e-12);
            let mut prev = c.at(-150.0);
            let mut s = -150.0;
            while s < 900.0 {
                s += 0.13;
                let p = c.at(s);
                let step = ((p.x - prev.x).powi(2) + (p.y - prev.y).powi(2)).sqrt();
                assert!((step - 0.13).abs() < 1e-4, "seed {seed} s {s}: step {step}");
                assert!((p.tx * p.tx + p.ty * p.ty - 1.0).abs() < 1e-6);
                assert!(p.heading().abs() <= 1.0 + 1e-9);
                prev = p;
            }
        }
    }

    #[test]
    fn projection_inverts_offsets() {
        let mut rng = Rng::new(5);
        let c = RoadCurve::generate(&mut rng, 1.0 / 200.0, -100.0, 800.0, (0.0, 0.0));
        for i in 0..400 {
            let s = -80.0 + i as f64 * 2.1;
            let d = ((i * 37) % 80) as f64 - 40.0;
            let (x, y) = c.at(s).offset(d);
            let (s2, d2, _) = c.project(x, y, None);
            assert!((s2 - s).abs() < 1e-6 && (d2 - d).abs() < 1e-6, "{s} {d} -> {s2} {d2}");
        }
    }
}
