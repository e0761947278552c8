//! Generation of a [`Drive`]: the road, buildings, parked cars and street furniture, the
//! vehicle's trajectory, the moving cars' poses per frame and the lighting, each drawn from its
//! own seeded stream so that changing one aspect does not reshuffle the others. The style's
//! traffic and people draw from streams 16 (moving traffic), 17 (parked heavy vehicles),
//! 18 (pedestrians) and 19 (cyclists).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::geom::{Aabb, Frame2};
use super::grid::{self, Grid};
use super::lighting::Lighting;
use super::objects::{Building, Car, Object, Pole, Sign};
use super::people::Person;
use super::rng::{Rng, Smooth};
use super::road::{Layout, RoadCurve};
use super::scenery;
use super::style::PeopleStyle;
use super::texture::{self, pmax, pmin};
use super::vehicles::{HeavyKind, VehicleModel};
use super::{Drive, DriveParams, Motion, Mover, MoverRole};

/// Grid cell size (m).
const CELL: f64 = 4.0;
/// Buildings and furniture extend this far ahead of the last pose (and the road 100 m more).
const AHEAD_M: f64 = 320.0;
/// Buildings and furniture start this far behind the first pose (and the road 100 m more).
const BEHIND_M: f64 = 60.0;
/// The ego vehicle's half length and half width (m) around its origin: movers keep clear of it.
pub(super) const EGO_HALF_LEN_M: f64 = 2.25;
#[cfg_attr(not(test), allow(dead_code))]
pub(super) const EGO_HALF_WID_M: f64 = 0.9;
/// Close-lead gaps are measured from the camera, this far ahead of the vehicle origin (camera 2).
const CAMERA_X_M: f64 = crate::rig::CAMERA_FORWARD_OF_LIDAR_M;
/// Smallest close-lead gap (m from the camera): the lead's rear stays 0.3 m clear of the ego's front.
const MIN_LEAD_GAP_M: f64 = EGO_HALF_LEN_M + 0.3 - CAMERA_X_M;
/// Most moving vehicles in a drive.
const MAX_MOVERS: usize = 64;

impl Drive {
    /// Generates the drive (deterministic in `params`).
    pub fn generate(params: &DriveParams) -> Drive {
        let seed = params.seed;
        let frames = pmax(params.frames, 1);
        let (lo, hi) = {
            let (a, b) = params.speed_range_m;
            let (a, b) = (pmax(a, 0.0), pmax(b, 0.0));
            (pmin(a, b), pmax(a, b))
        };
        let layout = Layout::generate(&mut Rng::stream(seed, 2));
        let mut traj = Rng::stream(seed, 3);
        let wander = Smooth::new(&mut traj, 80.0, 250.0);
        let wander_amp = 0.15;
        let ego_d = |s: f64| layout.ego_d + wander_amp * wander.eval(s);
        let s_reach = frames as f64 * hi * 1.02 + AHEAD_M + 120.0;
        let curve = RoadCurve::generate(
            &mut Rng::stream(seed, 1),
            params.max_curvature,
            -(BEHIND_M + 100.0),
            s_reach,
            (0.0, -ego_d(0.0)),
        );
        // The vehicle's path: lane centre + a slow lateral wander; per-frame chord lengths follow
        // a smooth speed profile strictly inside speed_range_m.
        let path = |s: f64| curve.at(s).offset(ego_d(s));
        let speed = Smooth::new(&mut traj, 60.0, 300.0);
        let drift = Smooth::new(&mut traj, 40.0, 200.0);
        let (lo_in, hi_in) = (lo + 0.01 * (hi - lo), hi - 0.01 * (hi - lo));
        let mut ego_s = Vec::with_capacity(frames);
        ego_s.push(0.0);
        for f in 1..frames {
            let s = ego_s[f - 1];
            let target = lo_in + (hi_in - lo_in) * (0.5 + 0.5 * speed.eval(f as f64));
            let p0 = path(s);
            let mut s1 = s + target;
            for _ in 0..6 {
                let p1 = path(s1);
                let chord = ((p1.0 - p0.0).powi(2) + (p1.1 - p0.1).powi(2)).sqrt();
                if chord < 1e-12 {
                    break;
                }
                s1 = s + (s1 - s) * target / chord;
            }
            ego_s.push(s1);
        }
        let poses: Vec<Isometry3<f64>> = ego_s
            .iter()
            .enumerate()
            .map(|(f, &s)| {
                let (x, y) = path(s);
                let (xa, ya) = path(s - 0.25);
                let (xb, yb) = path(s + 0.25);
                let yaw = (yb - ya).atan2(xb - xa) + params.yaw_drift_deg.to_radians() * drift.eval(f as f64);
                Isometry3::from_parts(
                    Translation3::new(x, y, 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                )
            })
            .collect();
        let s_end = *ego_s.last().unwrap_or(&0.0);
        let (s_from, s_to) = (-BEHIND_M, s_end + AHEAD_M);

        let density = pmax(params.object_density, 0.0);
        let mut objects = Vec::new();
        gen_buildings(&mut Rng::stream(seed, 4), &curve, &layout, s_from, s_to, density, &mut objects);
        let heavy = (&mut Rng::stream(seed, 17), params.style.traffic.heavy_share);
        gen_parked(
            &mut Rng::stream(seed, 5),
            heavy,
            &curve,
            &layout,
            s_from + 20.0,
            s_to - 60.0,
            density,
            &mut objects,
        );
        gen_furniture(&mut Rng::stream(seed, 6), &curve, &layout, s_from, s_to - 40.0, density, &mut objects);
        // Trees, hedges, fences, overpass (streams 20..=23), around what stands already.
        scenery::generate(seed, &params.style.scenery, &curve, &layout, (s_from, s_to), &ego_s, &mut objects);
        // Pedestrians and cyclists (streams 18, 19), clear of everything above.
        gen_people(seed, &params.style.people, &curve, &layout, (s_from, s_to - 40.0), &mut objects);
        let footprints: Vec<grid::Footprint> = objects.iter().map(|o| o.footprint()).collect();
        let bounds = objects.iter().map(|o| o.bound()).collect();
        let grid = Grid::build(&footprints, CELL);

        let movers = gen_movers(&mut Rng::stream(seed, 7), &mut Rng::stream(seed, 16), params, &layout, &ego_s);
        let mut mover_frames = Vec::with_capacity(frames * movers.len());
        for f in 0..frames {
            for m in &movers {
                mover_frames.push(mover_pose(&curve, m, f, &ego_s));
            }
        }

        texture::init_detail();
        // Light and weather (lighting.rs), then the road surface, whose puddles reflect the sky.
        let light = Lighting::generate(seed, frames, &params.style.light, &objects, &movers);
        let layout = layout.with_surface(seed, &params.style.road, s_from - 100.0, s_to + 100.0, light.sky.horizon);
        Drive {
            params: DriveParams { frames, ..params.clone() },
            curve,
            layout,
            ego_s,
            poses,
            objects,
            bounds,
            grid,
            movers,
            mover_frames,
            light,
        }
    }
}

/// Rows of buildings along both sides, with gaps; a second row behind on some drives.
fn gen_buildings(
    rng: &mut Rng,
    curve: &RoadCurve,
    layout: &Layout,
    s_from: f64,
    s_to: f64,
    density: f64,
    out: &mut Vec<Object>,
) {
    let back_row = rng.chance(0.7);
    for side in 0..2 {
        let sign = if side == 0 { -1.0 } else { 1.0 };
        let base = layout.sides[side].sidewalk_out;
        for row in 0..(1 + back_row as usize) {
            let mut s = s_from - rng.range(0.0, 10.0);
            while s < s_to {
                let gap_p = if row == 0 { 0.15 } else { 0.3 } * density;
                if rng.chance(pmin(gap_p, 0.9)) {
                    s += rng.range(4.0, 16.0);
                    continue;
                }
                let width = rng.range(8.0, 30.0);
                let depth = rng.range(10.0, 18.0);
                let height = if row == 0 { rng.range(6.0, 25.0) } else { rng.range(10.0, 25.0) };
                let setback = if rng.chance(0.4) { 0.0 } else { rng.range(0.3, 2.5) };
                let lateral = base + setback + if row == 0 { 0.0 } else { 22.0 + rng.range(0.0, 15.0) };
                let cp = curve.at(s + 0.5 * width);
                let (x, y) = cp.offset(sign * lateral);
                let front = Frame2 { cx: x, cy: y, c: cp.tx, s: cp.ty };
                out.push(Object::Building(Building::generate(rng, front, width, depth, height, side)));
                s += width + if rng.chance(0.5) { 0.0 } else { rng.range(0.2, 1.5) };
            }
        }
    }
}

/// Parked vehicles in the parking strips; `heavy` = (its stream, the heavy share): a heavy vehicle
/// that does not fit the strip leaves its slot empty.
#[allow(clippy::too_many_arguments)]
fn gen_parked(
    rng: &mut Rng,
    (heavy, heavy_share): (&mut Rng, f64),
    curve: &RoadCurve,
    layout: &Layout,
    s_from: f64,
    s_to: f64,
    density: f64,
    out: &mut Vec<Object>,
) {
    if density <= 0.0 {
        return;
    }
    for side in 0..2 {
        if !layout.sides[side].parking {
            continue;
        }
        let sign = if side == 0 { -1.0 } else { 1.0 };
        let reversed_side = side == 1 && rng.chance(0.5);
        let mut s = s_from + rng.range(0.0, 8.0);
        let p_car = pmin(0.6 * density, 0.97);
        while s < s_to {
            if !rng.chance(p_car) {
                s += rng.range(3.0, 9.0);
                continue;
            }
            let mut model = VehicleModel::car(rng);
            let mut skip = false;
            if heavy_share > 0.0 && heavy.chance(heavy_share) {
                let kind = HeavyKind::draw(heavy);
                model = VehicleModel::heavy(heavy, kind);
                let hw = 0.5 * model.wid;
                skip = layout.half_lanes + 0.1 + hw > layout.sides[side].road_edge - 0.08 - hw;
            }
            let hw = 0.5 * model.wid;
            let (inner, outer) = (layout.half_lanes + 0.1 + hw, layout.sides[side].road_edge - 0.08 - hw);
            let centre = 0.5 * (layout.half_lanes + layout.sides[side].road_edge) + rng.range(-0.12, 0.12);
            let lat = if inner <= outer { centre.clamp(inner, outer) } else { 0.5 * (inner + outer) };
            let sc = s + 0.5 * model.len;
            let cp = curve.at(sc);
            let (x, y) = cp.offset(sign * lat);
            let flip = if reversed_side { std::f64::consts::PI } else { 0.0 };
            // Long vehicles are parked straighter (their corners stay in the strip).
            let jitter = rng.range(-1.5, 1.5f64).to_radians() * if model.len > 5.2 { 0.3 } else { 1.0 };
            let yaw = cp.heading() + flip + jitter;
            s += model.len + rng.range(0.7, 3.0);
            if !skip {
                out.push(Object::Car(Car { frame: Frame2::new(x, y, yaw), model }));
            }
        }
    }
}

/// Street lamps and signs along the sidewalks.
fn gen_furniture(
    rng: &mut Rng,
    curve: &RoadCurve,
    layout: &Layout,
    s_from: f64,
    s_to: f64,
    density: f64,
    out: &mut Vec<Object>,
) {
    if density <= 0.0 {
        return;
    }
    for side in 0..2 {
        let sign = if side == 0 { -1.0 } else { 1.0 };
        let sd = &layout.sides[side];
        let mut s = s_from + rng.range(0.0, 20.0);
        while s < s_to {
            let cp = curve.at(s);
            let (x, y) = cp.offset(sign * (sd.curb_out() + 0.35));
            let towards = cp.heading() + sign * -std::f64::consts::FRAC_PI_2;
            out.push(Object::Pole(Pole::lamp(rng, x, y, towards)));
            s += rng.range(22.0, 40.0) / density;
        }
        let mut s = s_from + rng.range(5.0, 40.0);
        while s < s_to {
            let cp = curve.at(s);
            let (x, y) = cp.offset(sign * (sd.curb_out() + 0.6));
            out.push(Object::Sign(Sign::generate(rng, x, y, cp.heading(), side == 0)));
            s += rng.range(35.0, 110.0) / density;
        }
    }
}

/// Whether the ground footprints of two yaw-oriented boxes, grown by `margin` (m), overlap
/// (separating axes of both rectangles).
pub(super) fn footprints_overlap(fa: &Frame2, a: &Aabb, fb: &Frame2, b: &Aabb, margin: f64) -> bool {
    let corners = |f: &Frame2, b: &Aabb| {
        [(b.lo[0], b.lo[1]), (b.hi[0], b.lo[1]), (b.hi[0], b.hi[1]), (b.lo[0], b.hi[1])]
            .map(|(x, y)| f.world_point(x, y))
    };
    let (ca, cb) = (corners(fa, a), corners(fb, b));
    for (ax, ay) in [(fa.c, fa.s), (-fa.s, fa.c), (fb.c, fb.s), (-fb.s, fb.c)] {
        let span = |c: &[(f64, f64); 4]| {
            c.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                let v = p.0 * ax + p.1 * ay;
                (pmin(lo, v), pmax(hi, v))
            })
        };
        let ((a0, a1), (b0, b1)) = (span(&ca), span(&cb));
        if a1 + margin < b0 || b1 + margin < a0 {
            return false;
        }
    }
    true
}

/// A static object's world xy box, yaw frame and local box.
type Placement = ((f64, f64, f64, f64), Frame2, Aabb);

/// Static objects' footprints for keeping new ones clear.
struct Placed(Vec<Placement>);

impl Placed {
    /// Adds `o` to `out` unless its footprint comes within `margin` of one already there.
    fn add(&mut self, o: Object, margin: f64, out: &mut Vec<Object>) -> bool {
        let xy = o.aabb_xy();
        let (fr, b) = o.bound();
        let m = margin;
        let hit = self.0.iter().any(|(q, f2, b2)| {
            q.0 <= xy.1 + m
                && q.1 >= xy.0 - m
                && q.2 <= xy.3 + m
                && q.3 >= xy.2 - m
                && footprints_overlap(&fr, &b, f2, b2, m)
        });
        if !hit {
            self.0.push((xy, fr, b));
            out.push(o);
        }
        !hit
    }
}

/// Pedestrians on both sidewalks (stream 18; standing or walking along, some in pairs) and
/// cyclists at the road's edge (stream 19; in the parking strip by the curb, riding with the
/// traffic, or on the sidewalk where there is no strip), static and clear of every object placed.
fn gen_people(
    seed: u64,
    style: &PeopleStyle,
    curve: &RoadCurve,
    layout: &Layout,
    (s_from, s_to): (f64, f64),
    out: &mut Vec<Object>,
) {
    use std::f64::consts::{PI, TAU};
    const MARGIN_M: f64 = 0.12;
    let mut placed: Option<Placed> = None;
    let placed_now = |out: &Vec<Object>| -> Placed {
        Placed(
            out.iter()
                .map(|o| {
                    let (f, b) = o.bound();
                    (o.aabb_xy(), f, b)
                })
                .collect(),
        )
    };
    let mut rng = Rng::stream(seed, 18);
    let rate = rng.range(style.pedestrians_per_100m.0, style.pedestrians_per_100m.1);
    if rate > 0.0 {
        let placed = placed.get_or_insert_with(|| placed_now(out));
        let mean = 100.0 / rate;
        for side in 0..2 {
            let sign = if side == 0 { -1.0 } else { 1.0 };
            let sd = &layout.sides[side];
            let (d0, d1) = (sd.curb_out() + 0.4, pmax(sd.sidewalk_out - 0.35, sd.curb_out() + 0.4));
            let mut s = s_from + rng.range(0.0, mean);
            while s < s_to {
                let d = rng.range(d0, d1);
                let cp = curve.at(s);
                let yaw = match rng.below(10) {
                    0..=3 => cp.heading(),
                    4..=7 => cp.heading() + PI,
                    _ => rng.range(0.0, TAU),
                } + rng.range(-0.25, 0.25);
                let (x, y) = cp.offset(sign * d);
                let p = Person::pedestrian(&mut rng, Frame2::new(x, y, yaw));
                placed.add(Object::Person(p), MARGIN_M, out);
                if rng.chance(0.25) {
                    // A companion walking beside.
                    let d2 = if d + 0.65 <= d1 { d + 0.65 } else { d - 0.65 };
                    let cp2 = curve.at(s + rng.range(-0.3, 0.3));
                    let (x, y) = cp2.offset(sign * d2);
                    let yaw2 = yaw + rng.range(-0.1, 0.1);
                    let p = Person::pedestrian(&mut rng, Frame2::new(x, y, yaw2));
                    placed.add(Object::Person(p), MARGIN_M, out);
                }
                s += rng.range(0.2, 1.8) * mean;
            }
        }
    }
    let mut rng = Rng::stream(seed, 19);
    let rate = rng.range(style.cyclists_per_100m.0, style.cyclists_per_100m.1);
    if rate > 0.0 {
        let placed = placed.get_or_insert_with(|| placed_now(out));
        let mean = 100.0 / rate;
        let mut s = s_from + rng.range(0.0, mean);
        while s < s_to {
            let side = if rng.chance(0.6) { 0 } else { 1 };
            let sign = if side == 0 { -1.0 } else { 1.0 };
            let sd = &layout.sides[side];
            let cp = curve.at(s);
            let (d, yaw) = if sd.parking {
                let along = if side == 0 { cp.heading() } else { cp.heading() + PI };
                (sd.road_edge - 0.42 - rng.range(0.0, 0.25), along + rng.range(-0.05, 0.05))
            } else {
                let along = cp.heading() + if rng.chance(0.5) { 0.0 } else { PI };
                (sd.curb_out() + 0.5 + rng.range(0.0, 0.4), along + rng.range(-0.08, 0.08))
            };
            let (x, y) = cp.offset(sign * d);
            let p = Person::cyclist(&mut rng, Frame2::new(x, y, yaw));
            placed.add(Object::Person(p), MARGIN_M, out);
            s += rng.range(0.2, 1.8) * mean;
        }
    }
}

/// Arc length of the ego vehicle at any (possibly future) frame: extrapolated at the mean speed.
fn ego_s_at(ego_s: &[f64], f: f64) -> f64 {
    let n = ego_s.len();
    if f <= 0.0 {
        return ego_s[0] + f * mean_speed(ego_s);
    }
    if f >= (n - 1) as f64 {
        return ego_s[n - 1] + (f - (n - 1) as f64) * mean_speed(ego_s);
    }
    let i = f as usize;
    ego_s[i] + (ego_s[i + 1] - ego_s[i]) * (f - i as f64)
}

fn mean_speed(ego_s: &[f64]) -> f64 {
    if ego_s.len() < 2 {
        1.0
    } else {
        (ego_s[ego_s.len() - 1] - ego_s[0]) / (ego_s.len() - 1) as f64
    }
}

/// Vehicles moving with the ego vehicle in one lane, `s(f) = s_ego(f) + offset + amp·g(f)`: a
/// common `g` keeps their offsets' differences, so they never close up.
struct Convoy {
    d: f64,
    amp: f64,
    g: Smooth,
    /// Offsets and half lengths taken (m).
    taken: Vec<(f64, f64)>,
}

impl Convoy {
    /// The first offset at or after `want` where a vehicle of half length `hl` keeps `gap` (m)
    /// from the others.
    fn fit(&self, mut want: f64, hl: f64, gap: f64) -> f64 {
        while let Some(&(o, h)) = self.taken.iter().find(|&&(o, h)| (o - want).abs() < h + hl + gap) {
            want = o + h + hl + gap + 1e-6;
        }
        want
    }

    fn mover(&mut self, model: VehicleModel, offset: f64, role: MoverRole) -> Mover {
        self.taken.push((offset, 0.5 * model.len));
        let motion = Motion::Lead { base: offset, amp: self.amp, g: self.g.clone() };
        Mover { model, d: self.d, dir: 1.0, motion, role }
    }
}

/// Constant-speed vehicles placed so far: lane key, `s0` and half length (m).
type Spaced = Vec<(i64, f64, f64)>;

/// Moving vehicles. Classic traffic (stream 7): a lead car in the ego lane (always ≥ 22 m ahead),
/// oncoming traffic and, on four-lane roads, traffic in the other same-direction lane; vehicles
/// sharing a lane share its speed and keep ≥ 14 m apart (centres; more for long ones). The style's
/// traffic (stream 16, one draw per decision): heavy vehicles, a close lead (instead of the
/// classic one) heading a queue, vehicles beside the camera, extra movers; at most 64 in all.
fn gen_movers(rng: &mut Rng, trng: &mut Rng, params: &DriveParams, layout: &Layout, ego_s: &[f64]) -> Vec<Mover> {
    let ts = &params.style.traffic;
    let close = trng.chance(ts.close_lead_prob);
    let queue = trng.chance(ts.queue_prob) && close;
    let beside = trng.chance(ts.beside_prob);
    let (e0, e1) = (pmin(ts.extra_movers.0, ts.extra_movers.1), pmax(ts.extra_movers.0, ts.extra_movers.1));
    let n_extra = e0 + trng.below(e1 - e0 + 1);
    let share = ts.heavy_share;
    let pick = |trng: &mut Rng, car: VehicleModel| VehicleModel::heavy_or(trng, share, car);
    let fresh = |trng: &mut Rng| {
        if share > 0.0 && trng.chance(share) {
            let kind = HeavyKind::draw(trng);
            VehicleModel::heavy(trng, kind)
        } else {
            VehicleModel::car(trng)
        }
    };

    let count = pmin(params.moving_cars.unwrap_or_else(|| rng.below(5)), MAX_MOVERS);
    let frames = ego_s.len() as f64;
    let l = layout.lanes_per_dir;
    let ego_lane = ((-layout.ego_d / layout.lane_w) - 0.5).round() as usize;
    let other_lane = 1 - pmin(ego_lane, 1);
    let oncoming_v: Vec<f64> = (0..l).map(|_| rng.range(0.6, 1.6)).collect();
    let same_v = rng.range(0.5, 1.8);
    let mut movers: Vec<Mover> = Vec::new();
    let mut have_lead = close;
    // (lane key, s0, half length) of constant-speed vehicles for spacing: key = signed lane index.
    let mut placed: Spaced = Vec::new();
    let place = |placed: &mut Spaced, key: i64, mut s0: f64, hl: f64| {
        while placed.iter().any(|&(k, s, h)| k == key && (s - s0).abs() < pmax(14.0, h + hl + 4.0)) {
            s0 += pmax(15.0, 2.0 * hl + 5.0);
        }
        placed.push((key, s0, hl));
        s0
    };
    let oncoming = |model: VehicleModel, lane: usize, s0: f64, role: MoverRole| Mover {
        model,
        d: layout.lane_centre(lane),
        dir: -1.0,
        motion: Motion::Constant { s0, v: -oncoming_v[lane] },
        role,
    };
    // Beside the camera: in the other same-direction lane, moving with the ego vehicle (then all
    // same-direction traffic of that lane joins that convoy); on two-lane roads oncoming vehicles
    // passing during the drive instead.
    let mut side: Option<Convoy> = None;
    let mut style_movers: Vec<Mover> = Vec::new();
    if beside && l == 2 {
        let amp = trng.range(0.5, 3.0);
        let g = Smooth::new(trng, 80.0, 300.0);
        let mut cv = Convoy { d: -layout.lane_centre(other_lane), amp, g, taken: Vec::new() };
        let reach = 10.0 - amp;
        for _ in 0..1 + trng.below(2) {
            let model = fresh(trng);
            let off = cv.fit(trng.range(-reach, reach), 0.5 * model.len, trng.range(3.0, 8.0));
            if off.abs() <= reach {
                style_movers.push(cv.mover(model, off, MoverRole::Beside));
            }
        }
        side = Some(cv);
    } else if beside {
        let f_meet = trng.range(0.0, 0.8 * frames);
        let mut want = ego_s_at(ego_s, f_meet) + oncoming_v[0] * f_meet;
        for _ in 0..2 + trng.below(3) {
            let model = fresh(trng);
            let hl = 0.5 * model.len;
            let s0 = place(&mut placed, 1, want, hl);
            want = s0 + hl + trng.range(6.0, 20.0);
            style_movers.push(oncoming(model, 0, s0, MoverRole::Beside));
        }
    }
    let same_direction =
        |side: &mut Option<Convoy>, placed: &mut Spaced, model: VehicleModel, want: f64, role| match side.as_mut() {
            Some(cv) => {
                let off = cv.fit(want, 0.5 * model.len, 4.0);
                cv.mover(model, off, role)
            }
            None => {
                let s0 = place(placed, -(other_lane as i64) - 1, want, 0.5 * model.len);
                let motion = Motion::Constant { s0, v: same_v };
                Mover { model, d: -layout.lane_centre(other_lane), dir: 1.0, motion, role }
            }
        };
    for _ in 0..count {
        let model = pick(trng, VehicleModel::car(rng));
        let roll = rng.f64();
        if !have_lead && roll < 0.3 {
            have_lead = true;
            let g = Smooth::new(rng, 120.0, 400.0);
            let motion = Motion::Lead { base: 36.0, amp: 13.0, g };
            movers.push(Mover { model, d: layout.ego_d, dir: 1.0, motion, role: MoverRole::Classic });
        } else if l == 2 && roll < 0.55 {
            let want = rng.range(-40.0, 150.0);
            movers.push(same_direction(&mut side, &mut placed, model, want, MoverRole::Classic));
        } else {
            let lane = rng.below(l);
            let v = oncoming_v[lane];
            let f_meet = rng.range(0.0, frames + 60.0);
            let s_meet = ego_s_at(ego_s, f_meet);
            let s0 = place(&mut placed, lane as i64 + 1, s_meet + v * f_meet, 0.5 * model.len);
            movers.push(oncoming(model, lane, s0, MoverRole::Classic));
        }
    }
    // The close lead in the ego lane, its gap to the camera varying smoothly within the range, and
    // its queue (1.5–4 m gaps) moving with it.
    if close {
        let (lo, hi) = ts.close_lead_gap_m;
        let lo = pmax(lo, MIN_LEAD_GAP_M);
        let hi = pmax(hi, lo);
        let g = Smooth::new(trng, 60.0, 250.0);
        let mut cv = Convoy { d: layout.ego_d, amp: 0.5 * (hi - lo), g, taken: Vec::new() };
        let model = fresh(trng);
        let base = CAMERA_X_M + 0.5 * (lo + hi) + 0.5 * model.len;
        let mut front = base + 0.5 * model.len;
        style_movers.insert(0, cv.mover(model, base, MoverRole::CloseLead));
        if queue {
            for _ in 0..2 + trng.below(3) {
                let model = fresh(trng);
                let off = front + trng.range(1.5, 4.0) + 0.5 * model.len;
                front = off + 0.5 * model.len;
                style_movers.push(cv.mover(model, off, MoverRole::Queue));
            }
        }
    }
    for _ in 0..n_extra {
        let model = fresh(trng);
        if l == 2 && trng.chance(0.4) {
            let want = trng.range(-40.0, 150.0);
            style_movers.push(same_direction(&mut side, &mut placed, model, want, MoverRole::Extra));
        } else {
            let lane = trng.below(l);
            let f_meet = trng.range(0.0, frames + 60.0);
            let s_meet = ego_s_at(ego_s, f_meet) + oncoming_v[lane] * f_meet;
            let s0 = place(&mut placed, lane as i64 + 1, s_meet, 0.5 * model.len);
            style_movers.push(oncoming(model, lane, s0, MoverRole::Extra));
        }
    }
    let room = MAX_MOVERS - pmin(movers.len(), MAX_MOVERS);
    movers.extend(style_movers.into_iter().take(room));
    movers
}

fn mover_pose(curve: &RoadCurve, m: &Mover, f: usize, ego_s: &[f64]) -> Frame2 {
    let s = match &m.motion {
        Motion::Constant { s0, v } => s0 + v * f as f64,
        Motion::Lead { base, amp, g } => ego_s_at(ego_s, f as f64) + base + amp * g.eval(f as f64),
    };
    let cp = curve.at(s);
    let (x, y) = cp.offset(m.d);
    let yaw = cp.heading() + if m.dir < 0.0 { std::f64::consts::PI } else { 0.0 };
    Frame2::new(x, y, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::style::WorldStyle;

    #[test]
    fn lead_car_keeps_its_distance() {
        // The classic lead car; the style's close lead has its own test below.
        for seed in 0..20 {
            let p = DriveParams {
                seed,
                frames: 120,
                moving_cars: Some(4),
                style: WorldStyle::classic(),
                ..Default::default()
            };
            let d = Drive::generate(&p);
            for (i, m) in d.movers.iter().enumerate() {
                if let Motion::Lead { .. } = m.motion {
                    for f in 0..d.num_frames() {
                        let (p, _) = d.moving_car_position(f, i);
                        let e = d.world_from_vehicle(f).translation.vector;
                        let dist = ((p.x - e.x).powi(2) + (p.y - e.y).powi(2)).sqrt();
                        assert!(dist > 20.0, "seed {seed} frame {f}: lead car {dist} m away");
                    }
                }
            }
        }
    }

    /// Every traffic feature on, all vehicles heavy, many extra movers.
    fn dense() -> WorldStyle {
        let mut s = WorldStyle::harsh();
        let t = &mut s.traffic;
        (t.close_lead_prob, t.queue_prob, t.beside_prob, t.heavy_share, t.extra_movers) = (1.0, 1.0, 1.0, 1.0, (8, 8));
        s.people.pedestrians_per_100m = (12.0, 12.0);
        s.people.cyclists_per_100m = (4.0, 4.0);
        s
    }

    /// The ego vehicle's box at `frame` (yaw frame at the vehicle origin).
    fn ego_box(d: &Drive, f: usize) -> (Frame2, Aabb) {
        let pose = d.world_from_vehicle(f);
        let t = pose.translation.vector;
        let x = pose.rotation * nalgebra::Vector3::x();
        let fr = Frame2::new(t.x, t.y, x.y.atan2(x.x));
        (fr, Aabb::new([-EGO_HALF_LEN_M, -EGO_HALF_WID_M, 0.0], [EGO_HALF_LEN_M, EGO_HALF_WID_M, 1.5]))
    }

    #[test]
    fn the_close_lead_follows_within_its_gap() {
        let mut seen = 0;
        for (k, style) in [WorldStyle::varied(), WorldStyle::harsh(), dense()].into_iter().enumerate() {
            let mut style = style;
            style.traffic.close_lead_prob = 1.0;
            let (lo, hi) = style.traffic.close_lead_gap_m;
            for seed in 0..12 {
                let d = Drive::generate(&DriveParams { seed, frames: 150, style: style.clone(), ..Default::default() });
                let i = d.close_lead().expect("a close lead");
                assert_eq!(d.movers.iter().filter(|m| m.role == MoverRole::CloseLead).count(), 1);
                let (mut gmin, mut gmax) = (f64::INFINITY, f64::NEG_INFINITY);
                for f in 0..d.num_frames() {
                    let (p, yaw) = d.moving_car_position(f, i);
                    let local = d.world_from_vehicle(f).inverse_transform_point(&p);
                    let gap = local.x - 0.5 * d.movers[i].model.len - CAMERA_X_M;
                    assert!(gap >= lo - 0.1 && gap <= hi + 0.1, "style {k} seed {seed} frame {f}: gap {gap}");
                    assert!(local.y.abs() < 0.4, "style {k} seed {seed} frame {f}: lateral {}", local.y);
                    let (ego, _) = ego_box(&d, f);
                    let dyaw = (yaw - ego.s.atan2(ego.c) + 3.0 * std::f64::consts::PI) % std::f64::consts::TAU
                        - std::f64::consts::PI;
                    assert!(dyaw.abs() < 0.05, "heading differs by {dyaw}");
                    gmin = pmin(gmin, gap);
                    gmax = pmax(gmax, gap);
                }
                // Stop-and-go: the gap varies over the drive.
                assert!(gmax - gmin > 0.1 * (hi - lo), "style {k} seed {seed}: gap {gmin}..{gmax}");
                seen += 1;
            }
        }
        assert_eq!(seen, 36);
    }

    #[test]
    fn movers_never_touch_the_ego_each_other_parked_vehicles_or_people() {
        let mut features = [0usize; 5];
        for (k, style) in [WorldStyle::varied(), WorldStyle::harsh(), dense()].into_iter().enumerate() {
            for seed in 0..10 {
                let d = Drive::generate(&DriveParams { seed, frames: 120, style: style.clone(), ..Default::default() });
                let n = d.movers.len();
                assert!(n <= MAX_MOVERS);
                for m in &d.movers {
                    features[m.role as usize] += 1;
                }
                let statics: Vec<(f64, f64, f64, f64, Frame2, Aabb)> = d
                    .objects
                    .iter()
                    .filter(|o| matches!(o, Object::Car(_) | Object::Person(_)))
                    .map(|o| {
                        let (x0, x1, y0, y1) = o.aabb_xy();
                        let (f, b) = o.bound();
                        (x0, x1, y0, y1, f, b)
                    })
                    .collect();
                for f in 0..d.num_frames() {
                    let (ef, eb) = ego_box(&d, f);
                    let fr = &d.mover_frames[f * n..(f + 1) * n];
                    for i in 0..n {
                        let b = &d.movers[i].model.bound;
                        let what = format!("style {k} seed {seed} frame {f} mover {i} ({:?})", d.movers[i].role);
                        assert!(!footprints_overlap(&ef, &eb, &fr[i], b, 0.05), "{what} touches the ego vehicle");
                        for j in i + 1..n {
                            assert!(
                                !footprints_overlap(&fr[i], b, &fr[j], &d.movers[j].model.bound, 0.0),
                                "{what} touches mover {j} ({:?})",
                                d.movers[j].role
                            );
                        }
                        let r = 0.5 * d.movers[i].model.len + 1.0;
                        for (x0, x1, y0, y1, sf, sb) in &statics {
                            if fr[i].cx + r < *x0 || fr[i].cx - r > *x1 || fr[i].cy + r < *y0 || fr[i].cy - r > *y1 {
                                continue;
                            }
                            assert!(
                                !footprints_overlap(&fr[i], b, sf, sb, 0.0),
                                "{what} touches a parked vehicle or person"
                            );
                        }
                    }
                }
            }
        }
        // Every feature occurred: [classic, close lead, queue, beside, extra].
        assert!(features.iter().all(|&c| c > 0), "{features:?}");
    }

    #[test]
    fn heavy_share_one_makes_every_vehicle_heavy_and_parked_ones_fit_their_strip() {
        let mut parked = 0;
        let mut kinds = std::collections::HashSet::new();
        for seed in 0..12 {
            let d = Drive::generate(&DriveParams { seed, frames: 40, style: dense(), ..Default::default() });
            for m in &d.movers {
                kinds.insert(format!("{:?}", m.model.heavy_kind().expect("a heavy mover")));
            }
            let lay = &d.layout;
            for o in &d.objects {
                let Object::Car(c) = o else { continue };
                assert!(c.model.heavy_kind().is_some(), "seed {seed}: a parked car");
                let (fr, b) = o.bound();
                for (x, y) in [(b.lo[0], b.lo[1]), (b.hi[0], b.lo[1]), (b.hi[0], b.hi[1]), (b.lo[0], b.hi[1])] {
                    let (wx, wy) = fr.world_point(x, y);
                    let (_, dd, _) = d.curve.project(wx, wy, None);
                    let side = &lay.sides[(dd > 0.0) as usize];
                    assert!(dd.abs() > lay.half_lanes && dd.abs() < side.road_edge, "seed {seed}: corner at d = {dd}");
                }
                parked += 1;
            }
        }
        assert!(parked > 10, "only {parked} parked heavy vehicles");
        assert_eq!(kinds.len(), 4, "{kinds:?}");
        // None at share 0.
        let mut s = dense();
        s.traffic.heavy_share = 0.0;
        let d = Drive::generate(&DriveParams { seed: 1, frames: 40, style: s, ..Default::default() });
        assert!(d.movers.iter().all(|m| m.model.heavy_kind().is_none()));
    }

    #[test]
    fn the_classic_style_has_only_the_classic_traffic_and_no_people() {
        for seed in 0..10 {
            let p = DriveParams { seed, frames: 50, style: WorldStyle::classic(), ..Default::default() };
            let d = Drive::generate(&p);
            assert!(d.movers.iter().all(|m| m.role == MoverRole::Classic && m.model.heavy_kind().is_none()));
            assert!(d.movers.len() <= 4);
            for o in &d.objects {
                assert!(!matches!(o, Object::Person(_)));
                if let Object::Car(c) = o {
                    assert!(c.model.heavy_kind().is_none());
                }
            }
        }
    }

    #[test]
    fn people_stand_on_the_sidewalks_and_at_the_road_edge_clear_of_everything() {
        let (mut walkers, mut riders) = (0, 0);
        for seed in 0..8 {
            let d = Drive::generate(&DriveParams { seed, frames: 40, style: dense(), ..Default::default() });
            let lay = &d.layout;
            let bounds: Vec<(Frame2, Aabb)> = d.objects.iter().map(|o| o.bound()).collect();
            for (i, o) in d.objects.iter().enumerate() {
                let Object::Person(p) = o else { continue };
                let (_, dd, _) = d.curve.project(p.frame.cx, p.frame.cy, None);
                let side = &lay.sides[(dd > 0.0) as usize];
                if p.cyclist {
                    riders += 1;
                    assert!(dd.abs() > lay.half_lanes + 0.5 && dd.abs() < side.sidewalk_out, "cyclist at d = {dd}");
                } else {
                    walkers += 1;
                    assert!(dd.abs() > side.curb_out() && dd.abs() < side.sidewalk_out, "pedestrian at d = {dd}");
                    assert!((1.5..=1.9).contains(&p.height()));
                }
                for (j, (f2, b2)) in bounds.iter().enumerate() {
                    if j != i {
                        assert!(
                            !footprints_overlap(&p.frame, &p.bound, f2, b2, 0.0),
                            "seed {seed}: person {i} overlaps {j}"
                        );
                    }
                }
            }
        }
        assert!(walkers > 200 && riders > 30, "{walkers} pedestrians, {riders} cyclists");
    }

    #[test]
    fn footprint_overlap_is_the_rectangles_intersection() {
        let b = Aabb::new([-1.0, -0.5, 0.0], [1.0, 0.5, 1.0]);
        let a = Frame2::new(0.0, 0.0, 0.0);
        assert!(footprints_overlap(&a, &b, &Frame2::new(1.9, 0.0, 0.0), &b, 0.0));
        assert!(!footprints_overlap(&a, &b, &Frame2::new(2.1, 0.0, 0.0), &b, 0.0));
        assert!(footprints_overlap(&a, &b, &Frame2::new(2.1, 0.0, 0.0), &b, 0.2));
        // Rotated 45°: the corner reaches √(1.25)·… past x = 1.
        let r = Frame2::new(2.0, 0.0, std::f64::consts::FRAC_PI_4);
        assert!(footprints_overlap(&a, &b, &r, &b, 0.0));
        assert!(!footprints_overlap(&a, &b, &Frame2::new(2.0, 1.6, std::f64::consts::FRAC_PI_4), &b, 0.0));
    }
}
