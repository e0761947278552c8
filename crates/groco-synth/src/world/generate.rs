//! Generation of a [`Drive`]: the road, buildings, parked cars and street furniture, the
//! vehicle's trajectory, the moving cars' poses per frame and the lighting, each drawn from its
//! own seeded stream so that changing one aspect does not reshuffle the others.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::geom::Frame2;
use super::grid::{self, Grid};
use super::objects::{Building, Car, CarModel, Object, Pole, Sign};
use super::rng::{Rng, Smooth};
use super::road::{Layout, RoadCurve};
use super::texture::{self, mix, pmax, pmin};
use super::{Drive, DriveParams, Motion, Mover, Sky};

/// Grid cell size (m).
const CELL: f64 = 4.0;
/// Buildings and furniture extend this far ahead of the last pose (and the road 100 m more).
const AHEAD_M: f64 = 320.0;
/// Buildings and furniture start this far behind the first pose (and the road 100 m more).
const BEHIND_M: f64 = 60.0;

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
        gen_parked(&mut Rng::stream(seed, 5), &curve, &layout, s_from + 20.0, s_to - 60.0, density, &mut objects);
        gen_furniture(&mut Rng::stream(seed, 6), &curve, &layout, s_from, s_to - 40.0, density, &mut objects);
        let footprints: Vec<grid::Footprint> = objects.iter().map(|o| o.footprint()).collect();
        let bounds = objects.iter().map(|o| o.bound()).collect();
        let grid = Grid::build(&footprints, CELL);

        let movers = gen_movers(&mut Rng::stream(seed, 7), params, &layout, &ego_s);
        let mut mover_frames = Vec::with_capacity(frames * movers.len());
        for f in 0..frames {
            for m in &movers {
                mover_frames.push(mover_pose(&curve, m, f, &ego_s));
            }
        }

        texture::init_detail();
        let mut light = Rng::stream(seed, 8);
        let az = light.range(0.0, std::f64::consts::TAU);
        let el = light.range(25f64.to_radians(), 60f64.to_radians());
        let sun = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
        let ill = Smooth::new(&mut light, 80.0, 300.0);
        let illum = (0..frames).map(|f| (1.0 + 0.035 * ill.eval(f as f64)) as f32).collect();
        let haze = light.range(0.0, 1.0) as f32;
        let sky = Sky {
            horizon: mix([0.80, 0.86, 0.93], [0.86, 0.87, 0.88], haze),
            zenith: mix([0.30, 0.50, 0.82], [0.52, 0.62, 0.76], haze),
            cloud_cover: light.range(0.0, 0.8) as f32,
            seed: light.next_u64() as u32,
        };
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
            sun,
            ambient: 0.52,
            sun_k: 0.6,
            illum,
            sky,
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

/// Parked cars in the parking strips.
fn gen_parked(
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
            let model = CarModel::generate(rng);
            let hw = 0.5 * model.wid;
            let (inner, outer) = (layout.half_lanes + 0.1 + hw, layout.sides[side].road_edge - 0.08 - hw);
            let centre = 0.5 * (layout.half_lanes + layout.sides[side].road_edge) + rng.range(-0.12, 0.12);
            let lat = if inner <= outer { centre.clamp(inner, outer) } else { 0.5 * (inner + outer) };
            let sc = s + 0.5 * model.len;
            let cp = curve.at(sc);
            let (x, y) = cp.offset(sign * lat);
            let flip = if reversed_side { std::f64::consts::PI } else { 0.0 };
            let yaw = cp.heading() + flip + rng.range(-1.5, 1.5f64).to_radians();
            s += model.len + rng.range(0.7, 3.0);
            out.push(Object::Car(Car { frame: Frame2::new(x, y, yaw), model }));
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

/// Moving cars: a lead car in the ego lane (always ≥ 22 m ahead), oncoming traffic and, on
/// four-lane roads, traffic in the other same-direction lane. Cars sharing a lane share its speed
/// and keep ≥ 14 m apart.
fn gen_movers(rng: &mut Rng, params: &DriveParams, layout: &Layout, ego_s: &[f64]) -> Vec<Mover> {
    let count = pmin(params.moving_cars.unwrap_or_else(|| rng.below(5)), 64);
    let frames = ego_s.len() as f64;
    let l = layout.lanes_per_dir;
    let ego_lane = ((-layout.ego_d / layout.lane_w) - 0.5).round() as usize;
    let oncoming_v: Vec<f64> = (0..l).map(|_| rng.range(0.6, 1.6)).collect();
    let same_v = rng.range(0.5, 1.8);
    let mut movers: Vec<Mover> = Vec::new();
    let mut have_lead = false;
    // (lane key, s0) of constant-speed cars for spacing: key = signed lane index.
    let mut placed: Vec<(i64, f64)> = Vec::new();
    let place = |placed: &mut Vec<(i64, f64)>, key: i64, mut s0: f64| {
        while placed.iter().any(|&(k, s)| k == key && (s - s0).abs() < 14.0) {
            s0 += 15.0;
        }
        placed.push((key, s0));
        s0
    };
    for _ in 0..count {
        let model = CarModel::generate(rng);
        let roll = rng.f64();
        if !have_lead && roll < 0.3 {
            have_lead = true;
            let g = Smooth::new(rng, 120.0, 400.0);
            movers.push(Mover { model, d: layout.ego_d, dir: 1.0, motion: Motion::Lead { base: 36.0, amp: 13.0, g } });
        } else if l == 2 && roll < 0.55 {
            let lane = 1 - pmin(ego_lane, 1);
            let s0 = place(&mut placed, -(lane as i64) - 1, rng.range(-40.0, 150.0));
            movers.push(Mover {
                model,
                d: -layout.lane_centre(lane),
                dir: 1.0,
                motion: Motion::Constant { s0, v: same_v },
            });
        } else {
            let lane = rng.below(l);
            let v = oncoming_v[lane];
            let f_meet = rng.range(0.0, frames + 60.0);
            let s_meet = ego_s_at(ego_s, f_meet);
            let s0 = place(&mut placed, lane as i64 + 1, s_meet + v * f_meet);
            movers.push(Mover {
                model,
                d: layout.lane_centre(lane),
                dir: -1.0,
                motion: Motion::Constant { s0, v: -v },
            });
        }
    }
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

    #[test]
    fn lead_car_keeps_its_distance() {
        for seed in 0..20 {
            let d = Drive::generate(&DriveParams { seed, frames: 120, moving_cars: Some(4), ..Default::default() });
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
}
