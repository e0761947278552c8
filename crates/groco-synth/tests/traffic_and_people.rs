//! The style's traffic and people: a close lead vehicle fills the bottom centre of the image at
//! its gap, heavy vehicles appear with `heavy_share = 1`, pedestrians and cyclists render as
//! `Person`, the ego vehicle's box stays free, and styled drives are deterministic.

use groco_core::geometry::Intrinsics;
use groco_synth::rig::Preset;
use groco_synth::world::WorldStyle;
use groco_synth::{Drive, DriveParams, SurfaceClass};
use nalgebra::{Point3, Vector3};

const KITTI: Intrinsics =
    Intrinsics { fx: 721.5377, fy: 721.5377, cx: 609.5593, cy: 172.854, width: 1242, height: 375 };

/// Classic in everything but the one feature a test is about.
fn classic_with(f: impl FnOnce(&mut WorldStyle)) -> WorldStyle {
    let mut s = WorldStyle::classic();
    f(&mut s);
    s
}

#[test]
fn a_close_lead_car_fills_the_bottom_centre_at_its_gap() {
    let rig = Preset::Kitti.rig();
    let style = classic_with(|s| {
        s.traffic.close_lead_prob = 1.0;
        s.traffic.close_lead_gap_m = (3.4, 4.8);
    });
    for seed in 0..6 {
        let d = Drive::generate(&DriveParams { seed, frames: 80, style: style.clone(), ..Default::default() });
        let i = d.close_lead().expect("a close lead");
        let len = d.moving_car_size_m(i)[0];
        for f in [0, 25, 79] {
            let vehicle = d.world_from_vehicle(f);
            let pose = vehicle * rig.vehicle_from_cam(2);
            // The lead's rear, seen from the camera (x forward in the vehicle frame); the bottom row
            // meets it 0.3–0.7 m up, on the body.
            let (p, _) = d.moving_car_position(f, i);
            let rear = vehicle.inverse_transform_point(&p).x - 0.5 * len - rig.vehicle_from_cam(2).translation.x;
            assert!((3.3..=4.9).contains(&rear), "seed {seed} frame {f}: gap {rear}");
            let hit = d.cast_pixel(f, &pose, &KITTI, KITTI.cx.round(), (KITTI.height - 1) as f64).expect("a hit");
            assert_eq!(hit.hit.class, SurfaceClass::Car, "seed {seed} frame {f}");
            assert!((hit.depth - rear).abs() < 0.03 * rear, "seed {seed} frame {f}: depth {} vs gap {rear}", hit.depth);
        }
    }
}

#[test]
fn with_heavy_share_one_every_moving_vehicle_is_heavy_and_tall() {
    let style = classic_with(|s| {
        s.traffic.heavy_share = 1.0;
        s.traffic.close_lead_prob = 1.0;
        s.traffic.extra_movers = (4, 4);
    });
    let mut n = 0;
    for seed in 0..6 {
        let d = Drive::generate(&DriveParams { seed, frames: 20, style: style.clone(), ..Default::default() });
        for i in 0..d.moving_car_count() {
            assert!(d.moving_car_is_heavy(i));
            let [l, w, h] = d.moving_car_size_m(i);
            assert!(l >= 5.4 && w >= 1.95 && h >= 2.45, "{l} × {w} × {h}");
            // Straight down onto its middle: a vehicle surface at least 2.4 m up, of class Car.
            let (p, _) = d.moving_car_position(10, i);
            let hit = d.cast(10, &Point3::new(p.x, p.y, 10.0), &Vector3::new(0.0, 0.0, -1.0), 1e-3, 20.0).unwrap();
            assert_eq!(hit.class, SurfaceClass::Car);
            assert!(hit.point_w.z > 2.4, "roof at {}", hit.point_w.z);
            n += 1;
        }
    }
    assert!(n >= 30, "{n} vehicles");
}

#[test]
fn pedestrians_and_cyclists_render_as_people() {
    let rig = Preset::Kitti.rig();
    let k = KITTI.scaled_to(621, 188);
    for (name, style) in [
        ("pedestrians", classic_with(|s| s.people.pedestrians_per_100m = (15.0, 15.0))),
        ("cyclists", classic_with(|s| s.people.cyclists_per_100m = (8.0, 8.0))),
    ] {
        let mut people = 0;
        for seed in 0..4 {
            let d = Drive::generate(&DriveParams { seed, frames: 3, style: style.clone(), ..Default::default() });
            let r = d.render(1, &(d.world_from_vehicle(1) * rig.vehicle_from_cam(2)), &k);
            for (i, &c) in r.class.iter().enumerate() {
                if c == SurfaceClass::Person as u8 {
                    assert!(r.depth.data_m[i] > 1.0 && r.depth.data_m[i] < 400.0);
                    people += 1;
                }
            }
        }
        assert!(people > 400, "{name}: {people} person pixels");
    }
    // None in the classic world.
    let d = Drive::generate(&DriveParams { seed: 1, frames: 3, style: WorldStyle::classic(), ..Default::default() });
    let r = d.render(1, &(d.world_from_vehicle(1) * rig.vehicle_from_cam(2)), &k);
    assert!(!r.class.contains(&(SurfaceClass::Person as u8)));
}

#[test]
fn the_ego_vehicles_box_stays_free_in_styled_drives() {
    for style in [WorldStyle::varied(), WorldStyle::harsh()] {
        let mut style = style;
        (style.traffic.close_lead_prob, style.traffic.beside_prob) = (1.0, 1.0);
        for seed in 0..6 {
            let d = Drive::generate(&DriveParams { seed, frames: 100, style: style.clone(), ..Default::default() });
            for f in (0..100).step_by(3) {
                let pose = d.world_from_vehicle(f);
                let (fwd, left) = (pose.transform_vector(&Vector3::x()), pose.transform_vector(&Vector3::y()));
                for z in [0.3, 0.8, 1.4] {
                    for lat in [-0.85, 0.0, 0.85] {
                        let o = pose.transform_point(&Point3::new(-2.25, lat, z));
                        if let Some(h) = d.cast(f, &o, &fwd, 1e-3, 4.5) {
                            panic!("seed {seed} frame {f}: {:?} {:.2} m from the ego's rear", h.class, h.t);
                        }
                    }
                    for x in [-2.2, 0.0, 2.2] {
                        let o = pose.transform_point(&Point3::new(x, -0.9, z));
                        if let Some(h) = d.cast(f, &o, &left, 1e-3, 1.8) {
                            panic!("seed {seed} frame {f}: {:?} across the ego at x = {x}", h.class);
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn styled_drives_are_deterministic_on_any_thread_count() {
    let rig = Preset::Kitti.rig();
    let k = KITTI.scaled_to(414, 125);
    let mut style = WorldStyle::harsh();
    style.traffic.heavy_share = 0.8;
    let p = DriveParams { seed: 4, frames: 20, style, ..Default::default() };
    let (a, b) = (Drive::generate(&p), Drive::generate(&p));
    assert_eq!(a.moving_car_count(), b.moving_car_count());
    for f in [0, 9, 19] {
        let pose = a.world_from_vehicle(f) * rig.vehicle_from_cam(2);
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| a.render(f, &pose, &k));
        let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap().install(|| b.render(f, &pose, &k));
        assert!(one == three, "frame {f} differs");
        for i in 0..a.moving_car_count() {
            assert_eq!(a.moving_car_position(f, i), b.moving_car_position(f, i));
        }
    }
}

/// Frame time at KITTI size on two threads: classic, and classic with the harsh style's traffic
/// and people (release, `--ignored --nocapture`; the renderer's budget is ~35 ms on 2 cores).
#[test]
#[ignore]
fn traffic_and_people_frame_time() {
    let rig = Preset::Kitti.rig();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let busy = classic_with(|s| {
        s.traffic = WorldStyle::harsh().traffic;
        s.people = WorldStyle::harsh().people;
    });
    for (name, style) in [("classic", WorldStyle::classic()), ("traffic + people", busy)] {
        let mut ms = Vec::new();
        for seed in 0..4 {
            let d = Drive::generate(&DriveParams { seed, frames: 40, style: style.clone(), ..Default::default() });
            for f in [5, 25] {
                let pose = d.world_from_vehicle(f) * rig.vehicle_from_cam(2);
                let best = (0..4)
                    .map(|_| {
                        let t = std::time::Instant::now();
                        pool.install(|| d.render(f, &pose, &KITTI));
                        t.elapsed().as_secs_f64() * 1e3
                    })
                    .fold(f64::INFINITY, f64::min);
                ms.push(best);
            }
        }
        eprintln!("{name}: {:.1} ms per frame (mean of the best of 4, 2 threads)", ms.iter().sum::<f64>() / 8.0);
    }
}
