//! The road: an arc-length-parametrised centre line (heading a smooth seeded function of `s`,
//! bounded so the road never turns back), its cross-section (lanes, markings, parking strips,
//! curbs, sidewalks), projection of ground points to road coordinates `(s, d)` (`d` > 0 left of the
//! centre line), the ground's textures and the curb strips' ray intersection.

use super::rng::{Rng, Smooth};
use super::style::RoadStyle;
use super::texture::{
    detail, ffloor, filtered_box, filtered_pulse, filtered_rect, hash2f, mix, octave_fade, scale, smoothstep,
    value_noise, Periodic, Rgb,
};
use super::texture::{pmax, pmin};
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
    /// A coarse grid over the road's surroundings holding, per cell, the centre line's foot point
    /// of the cell centre (`s` NaN far from the road); cell `iy·lut_nx + ix` has its lower corner
    /// at `(lut_x0 + ix·LUT_CELL, lut_y0 + iy·LUT_CELL)`.
    lut_x0: f64,
    lut_y0: f64,
    lut_nx: usize,
    lut_ny: usize,
    lut: Vec<LutCell>,
}

/// The foot point of a lookup cell's centre: arc length, offset from the cell centre, unit
/// tangent and curvature there.
#[derive(Clone, Copy, Debug)]
struct LutCell {
    s: f64,
    ox: f32,
    oy: f32,
    tx: f32,
    ty: f32,
    k: f32,
}

const XT_STEP: f64 = 2.0;
const LUT_CELL: f64 = 4.0;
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
            if g.max_derivative() > 0.0 { pmax(max_curvature, 0.0) * curviness / g.max_derivative() } else { 0.0 };
        amp = pmin(amp, 0.5); // |θ| ≤ 2·amp ≤ 1 rad
        let theta = |s: f64| amp * (g.eval(s) - g.eval(0.0));
        let n_back = pmax(((-s_min) / DS).ceil(), 1.0) as usize;
        let n_fwd = pmax((s_max / DS).ceil(), 1.0) as usize;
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
            y0 = pmin(y0, smp.y);
            y1 = pmax(y1, smp.y);
        }
        let (lx0, ly0) = (x0 - LUT_REACH, y0 - LUT_REACH);
        let nx = ((x1 + LUT_REACH - lx0) / LUT_CELL).ceil() as usize + 1;
        let ny = ((y1 + LUT_REACH - ly0) / LUT_CELL).ceil() as usize + 1;
        let mut lut = vec![LutCell { s: f64::NAN, ox: 0.0, oy: 0.0, tx: 1.0, ty: 0.0, k: 0.0 }; nx * ny];
        for iy in 0..ny {
            for ix in 0..nx {
                let (cx, cy) = (lx0 + (ix as f64 + 0.5) * LUT_CELL, ly0 + (iy as f64 + 0.5) * LUT_CELL);
                let (s, d, cp) = curve.project_robust(cx, cy, curve.guess(cx));
                if d.abs() < LUT_REACH + LUT_CELL {
                    lut[iy * nx + ix] = LutCell {
                        s,
                        ox: (cp.x - cx) as f32,
                        oy: (cp.y - cy) as f32,
                        tx: cp.tx as f32,
                        ty: cp.ty as f32,
                        k: cp.kappa as f32,
                    };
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

    /// The centre line at arc length `s` (straight extensions outside the sampled range).
    #[inline]
    pub fn at(&self, s: f64) -> CurvePoint {
        let f = (s - self.s_min) * (1.0 / DS);
        let last = self.samples.len() - 1;
        let (i, k) = if f < 0.0 {
            (0, 0.0)
        } else if f >= last as i64 as f64 {
            (last, 0.0)
        } else {
            let i = to_index(f);
            (i, self.samples[i].k)
        };
        let smp = &self.samples[i];
        let dl = s - (self.s_min + i as i64 as f64 * DS);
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
            return self.xt[0] + (x - self.xt_x0) / pmax(p.tx, 0.3);
        }
        if f >= last as i64 as f64 {
            let p = self.samples[self.samples.len() - 1];
            return self.xt[last] + (x - (self.xt_x0 + last as i64 as f64 * XT_STEP)) / pmax(p.tx, 0.3);
        }
        let i = to_index(f);
        let fr = f - i as i64 as f64;
        self.xt[i] + (self.xt[i + 1] - self.xt[i]) * fr
    }

    /// Road coordinates from the lookup grid, if `(x, y)` is within its reach: the centre line is
    /// taken as the osculating circle at the cell centre's foot point, whose foot point of
    /// `(x, y)` is solved to third order, and the frame there follows from the same circle.
    #[inline(always)]
    fn lut_project(&self, x: f64, y: f64) -> Option<(f64, f64, CurvePoint)> {
        let fx = (x - self.lut_x0) * (1.0 / LUT_CELL);
        let fy = (y - self.lut_y0) * (1.0 / LUT_CELL);
        if !(fx >= 0.0 && fy >= 0.0 && fx < self.lut_nx as i64 as f64 && fy < self.lut_ny as i64 as f64) {
            return None;
        }
        let (ix, iy) = (to_index(fx), to_index(fy));
        let c = self.lut[iy * self.lut_nx + ix];
        if c.s.is_nan() {
            return None;
        }
        let cx = self.lut_x0 + (ix as i64 as f64 + 0.5) * LUT_CELL + c.ox as f64;
        let cy = self.lut_y0 + (iy as i64 as f64 + 0.5) * LUT_CELL + c.oy as f64;
        let (tx, ty, k) = (c.tx as f64, c.ty as f64, c.k as f64);
        let (nx, ny) = (-ty, tx);
        let (dx, dy) = (x - cx, y - cy);
        let along = dx * tx + dy * ty;
        let lat = dx * nx + dy * ny;
        // Foot point on the circle: angle atan(κ·a / (1 − κ·l)), to third order.
        let b = 1.0 / pmax(1.0 - k * lat, 0.25);
        let q = along * b;
        let kq = k * q;
        let step = q * (1.0 - kq * kq * (1.0 / 3.0));
        let a = k * step;
        let h = 0.5 * a * step;
        let r = 1.0 - 0.5 * a * a;
        let cp = CurvePoint {
            x: cx + tx * step + h * nx,
            y: cy + ty * step + h * ny,
            tx: (tx + a * nx) * r,
            ty: (ty + a * ny) * r,
            kappa: k,
        };
        let d = (x - cp.x) * cp.nx() + (y - cp.y) * cp.ny();
        Some((c.s + step, d, cp))
    }

    /// One Newton step from `s0` and the resulting road coordinates.
    #[inline(always)]
    fn refine(&self, x: f64, y: f64, s0: f64) -> (f64, f64, CurvePoint) {
        let c0 = self.at(s0);
        let step = Self::newton_step(&c0, x, y);
        // The frame at s0 + step by the local second-order expansion (no second lookup).
        let k = c0.kappa;
        let h = 0.5 * k * step * step;
        let (nx, ny) = (c0.nx(), c0.ny());
        let a = k * step;
        let r = 1.0 - 0.5 * a * a;
        let cp = CurvePoint {
            x: c0.x + c0.tx * step + h * nx,
            y: c0.y + c0.ty * step + h * ny,
            tx: (c0.tx + a * nx) * r,
            ty: (c0.ty + a * ny) * r,
            kappa: k,
        };
        let d = (x - cp.x) * cp.nx() + (y - cp.y) * cp.ny();
        (s0 + step, d, cp)
    }

    /// Road coordinates `(s, d)` of the ground point `(x, y)` (foot point of the perpendicular on the
    /// centre line) and the centre-line frame there; `hint` is an arc length within a few cm of the
    /// answer (a Newton step from it is exact to ~1e-6 m). Without a hint, near the road (within
    /// ~90 m) the coarse grid's osculating circle gives `d` to ~1e-4 m and `s` to a few mm;
    /// farther away an iterated projection (whose `s` is approximate: only `d` matters there).
    #[inline(always)]
    pub fn project(&self, x: f64, y: f64, hint: Option<f64>) -> (f64, f64, CurvePoint) {
        if let Some(s0) = hint {
            return self.refine(x, y, s0);
        }
        match self.lut_project(x, y) {
            Some(r) => r,
            None => self.project_robust(x, y, self.guess(x)),
        }
    }

    /// One curvature-corrected Newton step of the foot-point arc length.
    #[inline(always)]
    fn newton_step(cp: &CurvePoint, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - cp.x, y - cp.y);
        let along = dx * cp.tx + dy * cp.ty;
        let d = dx * cp.nx() + dy * cp.ny();
        let denom = pmax(1.0 - cp.kappa * d, 0.25);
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
    surface: Surface,
}

/// Per-drive variation of the carriageway (the style's [`RoadStyle`]): cobbles, repair patches
/// and puddles (the asphalt tone and missing markings change the [`Layout`] itself). Albedo only:
/// the ground stays the plane z = 0 and keeps its classes.
#[derive(Clone, Debug, Default)]
struct Surface {
    cobble: Option<Cobble>,
    /// Patches and puddles; `bin_items[bin_start[b]..bin_start[b + 1]]` are those overlapping arc
    /// lengths `[bin_s0 + b·SPOT_BIN_M, bin_s0 + (b + 1)·SPOT_BIN_M)`.
    spots: Vec<Spot>,
    bin_s0: f64,
    bin_start: Vec<u32>,
    bin_items: Vec<u32>,
    /// Sky-tinted sheen of wet asphalt.
    sheen: Rgb,
}

/// Setts in running bond: `len` along the road, `wid` across (m), rows offset by half a sett.
#[derive(Clone, Copy, Debug)]
struct Cobble {
    len: f64,
    wid: f64,
    joint: f64,
    stone: Rgb,
    grout: Rgb,
    seed: u32,
}

/// A repair patch or a puddle, within its bounding rectangle in road coordinates.
#[derive(Clone, Copy, Debug)]
struct Spot {
    s0: f64,
    s1: f64,
    d0: f64,
    d1: f64,
    kind: SpotKind,
}

#[derive(Clone, Copy, Debug)]
enum SpotKind {
    /// The rectangle's asphalt times `lum`, with a dark seam `seam` metres wide along its edge.
    Patch { lum: f32, seam: f64 },
    /// A wet area: an ellipse (centre, reciprocal radii) with a noisy edge.
    Puddle { cs: f64, cd: f64, inv_rs: f64, inv_rd: f64, key: u32 },
}

/// Bin length (m of arc length) of the spot index.
const SPOT_BIN_M: f64 = 8.0;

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
            surface: Surface::default(),
        }
    }

    /// This layout with the drive's road surface from `style` (streams 24: choices, 25: placement of
    /// patches and puddles along arc lengths `[s_from, s_to]`); `sheen` tints wet asphalt (the sky's
    /// horizon colour). Zero ranges and probabilities draw nothing that changes the layout.
    pub fn with_surface(mut self, seed: u64, style: &RoadStyle, s_from: f64, s_to: f64, sheen: Rgb) -> Self {
        let mut rng = Rng::stream(seed, 24);
        let no_markings = rng.chance(style.no_markings_prob);
        let cobble = rng.chance(style.cobble_prob);
        let tone = rng.range(style.asphalt_tone.0, style.asphalt_tone.1) as f32;
        let patch_rate = rng.range(style.patches_per_100m.0, style.patches_per_100m.1);
        let puddle_rate = rng.range(style.puddles_per_100m.0, style.puddles_per_100m.1);
        if no_markings {
            self.lines.clear();
        }
        if tone != 1.0 {
            self.asphalt = scale(self.asphalt, tone);
            self.park_asphalt = scale(self.park_asphalt, tone);
        }
        if cobble {
            let g = rng.range(0.34, 0.48) as f32 * tone;
            let warm = rng.range(0.0, 0.06) as f32;
            self.surface.cobble = Some(Cobble {
                len: rng.range(0.16, 0.26),
                wid: rng.range(0.09, 0.14),
                joint: rng.range(0.01, 0.02),
                stone: [g * (1.0 + warm), g, g * (1.0 - warm)],
                grout: scale([0.2, 0.19, 0.18], tone),
                seed: rng.next_u64() as u32,
            });
        }
        self.surface.sheen = sheen;
        let mut place = Rng::stream(seed, 25);
        let len = pmax(s_to - s_from, 0.0);
        let (right, left) = (-self.sides[0].road_edge, self.sides[1].road_edge);
        let mut spots = Vec::new();
        let n_patches = (patch_rate * len / 100.0 + place.f64()) as usize;
        for _ in 0..n_patches {
            let s0 = place.range(s_from, s_to);
            let l = place.range(1.5, 9.0);
            // A whole lane now and then, otherwise a random width somewhere across.
            let (d0, d1) = if place.chance(0.3) {
                let lane = place.below(2 * self.lanes_per_dir) as f64 - self.lanes_per_dir as f64;
                (lane * self.lane_w, (lane + 1.0) * self.lane_w)
            } else {
                let (lo, hi) = (pmax(right + 0.2, -self.half_lanes - 1.0), pmin(left - 0.2, self.half_lanes + 1.0));
                let w = pmin(place.range(0.8, 3.5), hi - lo);
                let c = place.range(lo + 0.5 * w, hi - 0.5 * w);
                (c - 0.5 * w, c + 0.5 * w)
            };
            let lum = if place.chance(0.6) { place.range(0.68, 0.88) } else { place.range(1.08, 1.25) } as f32;
            let seam = place.range(0.015, 0.045);
            spots.push(Spot { s0, s1: s0 + l, d0, d1, kind: SpotKind::Patch { lum, seam } });
        }
        let n_puddles = (puddle_rate * len / 100.0 + place.f64()) as usize;
        for _ in 0..n_puddles {
            let cs = place.range(s_from, s_to);
            let rs = place.range(0.6, 3.2);
            let rd = pmin(place.range(0.35, 1.5), 0.45 * (left - right));
            // Anywhere on the driving lanes, a third of them along their outer edges (the parking
            // strips' would mostly hide under the parked cars).
            let h = self.half_lanes;
            let cd = if place.chance(0.35) {
                let edge = if place.chance(0.5) { -h } else { h };
                edge + place.range(-0.6, 0.6)
            } else {
                place.range(-h + 0.3, h - 0.3)
            };
            let key = place.next_u64() as u32;
            // The noisy edge reaches to q ≈ 1.3 (radius × 1.15).
            let (bs, bd) = (1.2 * rs, 1.2 * rd);
            spots.push(Spot {
                s0: cs - bs,
                s1: cs + bs,
                d0: cd - bd,
                d1: cd + bd,
                kind: SpotKind::Puddle { cs, cd, inv_rs: 1.0 / rs, inv_rd: 1.0 / rd, key },
            });
        }
        if !spots.is_empty() {
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for sp in &spots {
                lo = pmin(lo, sp.s0);
                hi = pmax(hi, sp.s1);
            }
            let s0 = lo - 1.0;
            let nb = ((hi + 1.0 - s0) / SPOT_BIN_M).ceil() as usize + 1;
            let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nb];
            for (i, sp) in spots.iter().enumerate() {
                // Footprints reach a little past the rectangle: list the spot in the bins around it too.
                let b0 = ((sp.s0 - 1.0 - s0) / SPOT_BIN_M).floor().max(0.0) as usize;
                let b1 = (((sp.s1 + 1.0 - s0) / SPOT_BIN_M).floor() as usize).min(nb - 1);
                for l in &mut lists[b0..=b1] {
                    l.push(i as u32);
                }
            }
            let mut start = vec![0u32];
            let mut items = Vec::new();
            for l in lists {
                items.extend(l);
                start.push(items.len() as u32);
            }
            self.surface.bin_s0 = s0;
            self.surface.bin_start = start;
            self.surface.bin_items = items;
            self.surface.spots = spots;
        }
        self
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
    /// footprints `ext_s`, `ext_d` along the road tangent and normal and `ext` for isotropic noise.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn ground(&self, x: f64, y: f64, s: f64, d: f64, ext_s: f64, ext_d: f64, ext: f64) -> (SurfaceClass, Rgb) {
        let side = self.side(d);
        let ad = d.abs();
        let seed = self.seed;
        if ad < side.road_edge {
            // Asphalt: fine grain (2.5 mm texels: features 1 cm … 64 cm, repeating every 2.6 m)
            // under one octave of 5 m value noise that hides the repeat (both footprint-filtered);
            // darker wheel tracks.
            let grain = detail(x, y, 400.0, ext, seed);
            let mut c = if let Some(cb) = &self.surface.cobble {
                cb.albedo(x, y, s, d, ext_s, ext_d, ext)
            } else {
                let coarse = (2.0 * value_noise(x * 0.2, y * 0.2, seed) - 1.0) * octave_fade(5.0, ext);
                let mut lum = 1.0 + 0.5 * grain + 0.08 * coarse;
                let base = if ad > self.half_lanes { self.park_asphalt } else { self.asphalt };
                if ad < self.half_lanes {
                    // Wheel tracks, 0.78 m either side of each lane centre (a smooth bump, faded
                    // once it is narrower than the footprint).
                    let lane_pos = (ad / self.lane_w).fract() * self.lane_w - 0.5 * self.lane_w;
                    let q = ((lane_pos.abs() - 0.78) / 0.45) as f32;
                    let bump = pmax(1.0 - q * q, 0.0);
                    lum -= 0.10 * bump * bump * octave_fade(0.6, ext_d);
                }
                [base[0] * lum, base[1] * lum, base[2] * lum]
            };
            if !self.surface.spots.is_empty() {
                c = self.surface.spots(c, s, d, ext_s, ext_d, ext);
            }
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
                paint = pmax(paint, cov);
            }
            if paint > 0.0 {
                let wear = 0.9 + 0.25 * grain;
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
            let ip = 1.0 / p;
            let dd = ad - side.curb_out();
            let jw = 0.012;
            let js = Periodic::new(s, p, ip, ext_s).cover(0.0, jw);
            let jd = Periodic::new(dd, p, ip, ext_d).cover(0.0, jw);
            let joint = 1.0 - (1.0 - js) * (1.0 - jd);
            let tint =
                (hash2f(ffloor(s * ip) as i64 as i32, ffloor(dd * ip) as i32, seed ^ 0x77) - 0.5) * octave_fade(p, ext);
            let grain = detail(x, y, 160.0, ext, seed ^ 0x0099_0000);
            let lum = 1.0 + 0.12 * tint + 0.3 * grain;
            let c = [self.slab[0] * lum, self.slab[1] * lum, self.slab[2] * lum];
            return (SurfaceClass::Sidewalk, mix(c, [0.3, 0.3, 0.3], 0.6 * joint));
        }
        // Terrain beyond the sidewalk (forecourts, verges, behind buildings): grass / gravel.
        let m = detail(x, y, 4.0, ext, seed ^ 0x1234_0000);
        let grain = detail(x, y, 90.0, ext, seed ^ 0x4321);
        let c = mix(self.grass, self.gravel, smooth01(0.5 + 2.5 * m));
        let lum = 1.0 + 0.5 * grain;
        (SurfaceClass::Sidewalk, [c[0] * lum, c[1] * lum, c[2] * lum])
    }

    /// Albedo of a curb at arc length `s`; `v` is the second texture coordinate (height on the
    /// faces, lateral position on the top); `ext` the footprint.
    #[inline(always)]
    pub fn curb(&self, x: f64, y: f64, s: f64, v: f64, ext_s: f64, ext: f64) -> Rgb {
        let joint = Periodic::new(s, 1.0, 1.0, ext_s).cover(0.0, 0.012);
        let grain = detail(x + v, y - v, 250.0, ext, self.seed ^ 0xC0B);
        let lum = 1.0 + 0.3 * grain;
        let c = [self.curb_col[0] * lum, self.curb_col[1] * lum, self.curb_col[2] * lum];
        mix(c, [0.35, 0.35, 0.34], 0.7 * joint)
    }
}

impl Cobble {
    /// Albedo of the setts at road coordinates `(s, d)`: filtered joints (the half-sett offset
    /// between rows fades out once the footprint spans rows), a per-sett tint and grain.
    /// Out of line, so that the plain asphalt's code keeps its inlining.
    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    fn albedo(&self, x: f64, y: f64, s: f64, d: f64, ext_s: f64, ext_d: f64, ext: f64) -> Rgb {
        let (il, iw) = (1.0 / self.len, 1.0 / self.wid);
        let row = ffloor(d * iw);
        let odd = (row as i64 & 1) as f64;
        let s2 = s + 0.5 * self.len * odd;
        let col = ffloor(s2 * il);
        let duty = (self.joint * il) as f32;
        let js = Periodic::new(s2, self.len, il, ext_s).cover(0.0, self.joint);
        let js = duty + (js - duty) * octave_fade(2.0 * self.wid, ext_d);
        let jd = Periodic::new(d, self.wid, iw, ext_d).cover(0.0, self.joint);
        let joint = 1.0 - (1.0 - js) * (1.0 - jd);
        let tint = (hash2f(col as i64 as i32, row as i64 as i32, self.seed) - 0.5) * octave_fade(self.wid, ext);
        let grain = detail(x, y, 300.0, ext, self.seed ^ 0x5E77);
        let lum = 1.0 + 0.3 * tint + 0.35 * grain;
        mix(scale(self.stone, lum), self.grout, 0.85 * joint)
    }
}

impl Surface {
    /// `c` with the patches and puddles at road coordinates `(s, d)` applied (footprints `ext_s`,
    /// `ext_d` along and across the road, `ext` isotropic). Out of line, as [`Cobble::albedo`].
    #[inline(never)]
    fn spots(&self, mut c: Rgb, s: f64, d: f64, ext_s: f64, ext_d: f64, ext: f64) -> Rgb {
        let b = (s - self.bin_s0) * (1.0 / SPOT_BIN_M);
        if !(b >= 0.0 && b < (self.bin_start.len() - 1) as f64) {
            return c;
        }
        let b = to_index(b);
        for &i in &self.bin_items[self.bin_start[b] as usize..self.bin_start[b + 1] as usize] {
            let sp = &self.spots[i as usize];
            if s + ext_s < sp.s0 || s - ext_s > sp.s1 || d + ext_d < sp.d0 || d - ext_d > sp.d1 {
                continue;
            }
            match sp.kind {
                SpotKind::Patch { lum, seam } => {
                    let outer = filtered_rect(s, d, sp.s0, sp.s1, sp.d0, sp.d1, ext_s, ext_d);
                    let (a0, a1, b0, b1) = (sp.s0 + seam, sp.s1 - seam, sp.d0 + seam, sp.d1 - seam);
                    let inner = filtered_rect(s, d, a0, a1, b0, b1, ext_s, ext_d);
                    let k = (1.0 + (lum - 1.0) * inner) * (1.0 - 0.45 * pmax(outer - inner, 0.0));
                    c = scale(c, k);
                }
                SpotKind::Puddle { cs, cd, inv_rs, inv_rd, key } => {
                    let (u, v) = ((s - cs) * inv_rs, (d - cd) * inv_rd);
                    let q = (u * u + v * v) as f32;
                    if q > 1.7 {
                        continue;
                    }
                    let n = (value_noise(s * 1.4, d * 1.4, key) - 0.5) * octave_fade(0.7, ext);
                    let wet = smoothstep(1.0, 0.6, q + 0.6 * n);
                    // Darker (wet), with a faint reflection of the sky.
                    let (k, r) = (1.0 - 0.6 * wet, 0.05 * wet);
                    c = [c[0] * k + r * self.sheen[0], c[1] * k + r * self.sheen[1], c[2] * k + r * self.sheen[2]];
                }
            }
        }
        c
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
#[inline(always)]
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
    // The lateral coordinate changes by at most the horizontal run between t_top and t_g.
    let reach = (t_g - t_top) + 0.06 + 1e-3 * d_g.abs();
    let near = |side: &Side, sign: f64| {
        let (b0, b1) = if sign < 0.0 { (-side.curb_out(), -side.road_edge) } else { (side.road_edge, side.curb_out()) };
        d_g + reach >= b0 && d_g - reach <= b1
    };
    if !near(&layout.sides[0], -1.0) && !near(&layout.sides[1], 1.0) {
        return None;
    }
    let (px, py) = (o[0] + t_top * d[0], o[1] + t_top * d[1]);
    let (gx, gy) = (o[0] + t_g * d[0], o[1] + t_g * d[1]);
    let (ex, ey) = (px - gx, py - gy);
    let along = ex * cp_g.tx + ey * cp_g.ty;
    let lat = ex * cp_g.nx() + ey * cp_g.ny();
    let d_top_lin = d_g + lat;
    let margin = 0.05 + cp_g.kappa.abs() * (ex * ex + ey * ey) + 1e-3 * d_g.abs();
    let (lo, hi) = (pmin(d_top_lin, d_g) - margin, pmax(d_top_lin, d_g) + margin);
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
                if !best.is_some_and(|b| h.t >= b.t) {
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
            if !best.is_some_and(|bb| h.t >= bb.t) {
                best = Some(h);
            }
        }
    }
    best
}

/// `f as usize` for `0 ≤ f < 2⁵³` (callers check the range) in one truncating conversion
/// (`as usize` from a float adds saturation and unsigned fix-ups).
#[inline(always)]
fn to_index(f: f64) -> usize {
    debug_assert!((0.0..9.0e15).contains(&f));
    // A saturating cast (NaN → 0): defined for any input, whatever a camera description makes of the rays.
    f as i64 as usize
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
        let (mut es, mut ed) = (0.0f64, 0.0f64);
        for i in 0..4000 {
            let s = -80.0 + i as f64 * 0.21;
            let d = ((i * 37) % 80) as f64 - 40.0 + (i % 7) as f64 * 0.13;
            let (x, y) = c.at(s).offset(d);
            let (s2, d2, _) = c.project(x, y, None);
            es = es.max((s2 - s).abs());
            ed = ed.max((d2 - d).abs());
        }
        // Near the road: the coarse grid's osculating circle.
        eprintln!("max projection errors near the road: s {es:.2e}, d {ed:.2e}");
        assert!(es < 5e-3 && ed < 2e-4, "max errors: s {es}, d {ed}");
        // Far from the road: the iterated fallback.
        let (x, y) = c.at(300.0).offset(250.0);
        let (_, d2, _) = c.project(x, y, None);
        assert!((d2 - 250.0).abs() < 1e-3, "{d2}");
    }
}
