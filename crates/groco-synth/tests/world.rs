//! The procedural world and its ray caster: determinism, exact ground depth, sky, textures with
//! gradients and footprint filtering, moving cars, a free ego path, the speed profile, and the
//! agreement of the renderer with the single-ray casts.

use groco_core::geometry::{rot_x, rot_z, Intrinsics};
use groco_synth::world::WorldStyle;
use groco_synth::{Drive, DriveParams, SurfaceClass};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

const KITTI: Intrinsics =
    Intrinsics { fx: 721.5377, fy: 721.5377, cx: 609.5593, cy: 172.854, width: 1242, height: 375 };

/// KITTI intrinsics at a third of the size (fast tests).
fn small() -> Intrinsics {
    KITTI.scaled_to(414, 125)
}

/// Vehicle (x fwd, y left, z up) ← camera (x right, y down, z fwd) at height `h`, rotated in the
/// camera frame by `Rz(roll)·Rx(pitch)` (conventions.md: pitch > 0 looks up).
fn vehicle_from_cam(h: f64, pitch_deg: f64, roll_deg: f64) -> Isometry3<f64> {
    let axes = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    let r = axes * rot_z(roll_deg.to_radians()) * rot_x(pitch_deg.to_radians());
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, h),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    )
}

fn drive(seed: u64, frames: usize) -> Drive {
    Drive::generate(&DriveParams { seed, frames, ..Default::default() })
}

/// The classic world (no style traffic, people or scenery; its original light and road).
fn classic(seed: u64, frames: usize) -> DriveParams {
    DriveParams { seed, frames, style: WorldStyle::classic(), ..Default::default() }
}

#[test]
fn generation_and_rendering_are_deterministic() {
    let p = DriveParams { seed: 3, frames: 20, ..Default::default() };
    let (a, b) = (Drive::generate(&p), Drive::generate(&p));
    let k = small();
    for f in [0, 7, 19] {
        assert_eq!(a.world_from_vehicle(f), b.world_from_vehicle(f));
        let pose = a.world_from_vehicle(f) * vehicle_from_cam(1.65, 0.0, 0.0);
        let (ra, rb) = (a.render(f, &pose, &k), b.render(f, &pose, &k));
        assert!(ra == rb, "frame {f} differs between two generations");
    }
    // Thread count does not matter.
    let pose = a.world_from_vehicle(5) * vehicle_from_cam(1.65, 0.0, 0.0);
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| a.render(5, &pose, &k));
    let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap().install(|| a.render(5, &pose, &k));
    assert!(one == three, "render depends on the thread count");
    // Another seed is another world.
    let c = drive(4, 20);
    let pc = c.world_from_vehicle(0) * vehicle_from_cam(1.65, 0.0, 0.0);
    let pa = a.world_from_vehicle(0) * vehicle_from_cam(1.65, 0.0, 0.0);
    let (r3, r4) = (a.render(0, &pa, &k), c.render(0, &pc, &k));
    let differ = r3.rgb.iter().zip(&r4.rgb).filter(|(x, y)| x != y).count();
    assert!(differ > r3.rgb.len() / 4, "seeds 3 and 4 look alike ({differ} bytes differ)");
}

#[test]
fn ground_depth_is_the_exact_plane_intersection() {
    // The classic world and both randomised styles (heavy traffic, people, scenery on the ground
    // plane); close traffic hides more of the ground there.
    for (style, share) in [(WorldStyle::classic(), 5), (WorldStyle::varied(), 8), (WorldStyle::harsh(), 8)] {
        let d = Drive::generate(&DriveParams { seed: 1, frames: 10, style, ..Default::default() });
        ground_depth_is_exact(&d, share);
    }
}

/// Ground pixels' depth is the plane's; at least `1/share` of the pixels are ground.
fn ground_depth_is_exact(d: &Drive, share: usize) {
    let h = 1.65;
    let k = KITTI;
    let pose = d.world_from_vehicle(4) * vehicle_from_cam(h, 0.0, 0.0);
    // f64 through cast_pixel (what render computes per pixel): depth(v) = h·fy/(v − cy).
    let mut n = 0;
    for v in (180..375).step_by(7) {
        for u in (0..1242).step_by(13) {
            let Some(p) = d.cast_pixel(4, &pose, &k, u as f64, v as f64) else { continue };
            if !p.hit.class.is_ground() {
                continue;
            }
            let exact = h * k.fy / (v as f64 - k.cy);
            assert!(((p.depth - exact) / exact).abs() < 1e-9, "({u}, {v}): {} vs {exact}", p.depth);
            n += 1;
        }
    }
    assert!(n > 2500 / share, "only {n} ground samples");
    // The rendered (f32) map agrees to f32 precision.
    let r = d.render(4, &pose, &k);
    let mut m = 0;
    for v in 175..375 {
        for u in 0..1242 {
            let i = v * 1242 + u;
            if SurfaceClass::from_u8(r.class[i]).unwrap().is_ground() {
                let exact = h * k.fy / (v as f64 - k.cy);
                assert!(((r.depth.data_m[i] as f64 - exact) / exact).abs() < 1e-6);
                m += 1;
            }
        }
    }
    assert!(m > 1242 * 375 / share, "only {m} ground pixels");
    // Pitched and rolled cameras: the ground pixel's 3-D point is on z = 0.
    for (pitch, roll, hh) in [(-3.0, 0.0, 2.2), (2.0, -2.5, 1.45), (-1.0, 4.0, 1.7)] {
        let pose = d.world_from_vehicle(2) * vehicle_from_cam(hh, pitch, roll);
        let ks = small();
        let mut n = 0;
        for v in (0..125).step_by(3) {
            for u in (0..414).step_by(5) {
                let Some(p) = d.cast_pixel(2, &pose, &ks, u as f64, v as f64) else { continue };
                if !p.hit.class.is_ground() {
                    continue;
                }
                let x_cam = ks.ray(u as f64, v as f64) * p.depth;
                let x_w = pose.transform_point(&Point3::from(x_cam));
                assert!(x_w.z.abs() < 1e-9, "pitch {pitch} roll {roll}: z = {}", x_w.z);
                assert!((x_w - p.hit.point_w).norm() < 1e-9 * (1.0 + p.depth));
                n += 1;
            }
        }
        assert!(n > 500 / share);
    }
}

#[test]
fn sky_has_no_depth_and_everything_else_has() {
    let d = drive(2, 5);
    let k = small();
    // Looking up a little so that there is plenty of sky.
    let pose = d.world_from_vehicle(1) * vehicle_from_cam(1.65, 4.0, 0.0);
    let r = d.render(1, &pose, &k);
    let mut sky = 0;
    for (i, (&c, &z)) in r.class.iter().zip(&r.depth.data_m).enumerate() {
        if c == SurfaceClass::Sky as u8 {
            assert_eq!(z, 0.0, "sky pixel {i} has depth {z}");
            sky += 1;
        } else {
            assert!(z > 0.0 && z.is_finite(), "pixel {i} of class {c} has depth {z}");
        }
    }
    assert!(sky > 200, "only {sky} sky pixels");
    // Every class value is a valid SurfaceClass, and the street has its parts.
    let mut seen = [0usize; SurfaceClass::ALL.len()];
    for &c in &r.class {
        seen[SurfaceClass::from_u8(c).expect("valid class") as usize] += 1;
    }
    for c in [SurfaceClass::Road, SurfaceClass::Building, SurfaceClass::Sidewalk, SurfaceClass::LaneMarking] {
        assert!(seen[c as usize] > 0, "no {c:?} pixels: {seen:?}");
    }
}

fn grey(rgb: &[u8], i: usize) -> f64 {
    (rgb[3 * i] as f64 + rgb[3 * i + 1] as f64 + rgb[3 * i + 2] as f64) / 3.0
}

#[test]
fn surfaces_have_gradients_and_distant_road_does_not_shimmer() {
    // The classic world's textures and light.
    let k = KITTI;
    let (w, h) = (k.width, k.height);
    let (mut road_g, mut road_n, mut bld_g, mut bld_n) = (0.0, 0usize, 0.0, 0usize);
    let (mut near_var, mut far_var) = (Vec::new(), Vec::new());
    for seed in [1u64, 6] {
        let d = Drive::generate(&classic(seed, 30));
        let pose = d.world_from_vehicle(10) * vehicle_from_cam(1.65, 0.0, 0.0);
        let r = d.render(10, &pose, &k);
        let road = |i: usize| r.class[i] == SurfaceClass::Road as u8;
        for v in 0..h {
            for u in 0..w - 1 {
                let i = v * w + u;
                let same = r.class[i] == r.class[i + 1];
                let g = (grey(&r.rgb, i) - grey(&r.rgb, i + 1)).abs();
                if same && road(i) {
                    road_g += g;
                    road_n += 1;
                } else if same && r.class[i] == SurfaceClass::Building as u8 {
                    bld_g += g;
                    bld_n += 1;
                }
            }
        }
        // Variance of the road's grey level in a near band and in a far band (both inside the
        // ego lane's image, class Road only).
        let band_var = |v0: usize, v1: usize| {
            let vals: Vec<f64> = (v0..v1)
                .flat_map(|v| (0..w).map(move |u| v * w + u))
                .filter(|&i| road(i) && r.depth.data_m[i] > 0.0)
                .map(|i| grey(&r.rgb, i))
                .collect();
            let m = vals.iter().sum::<f64>() / vals.len().max(1) as f64;
            (vals.iter().map(|x| (x - m).powi(2)).sum::<f64>() / vals.len().max(1) as f64, vals.len())
        };
        let (nv, nn) = band_var(300, 375);
        let (fv, fnn) = band_var(180, 186);
        assert!(nn > 1000 && fnn > 50, "road bands too small: {nn} {fnn}");
        near_var.push(nv);
        far_var.push(fv);
    }
    let (road_g, bld_g) = (road_g / road_n as f64, bld_g / bld_n as f64);
    eprintln!(
        "mean |∂x grey|: road {road_g:.2}, building {bld_g:.2}; road variance near {near_var:?}, far {far_var:?}"
    );
    assert!(road_g > 0.8, "road too flat: {road_g}");
    assert!(bld_g > 1.5, "facades too flat: {bld_g}");
    for (n, f) in near_var.iter().zip(&far_var) {
        assert!(f <= n, "distant road varies more than near road: {f} > {n}");
    }
}

/// Points inside the bounding boxes of the moving cars are found by casting down onto them (the
/// classic traffic: exactly `moving_cars` cars; the style's traffic is tested in traffic_and_people.rs).
#[test]
fn moving_cars_move() {
    let mut checked = 0;
    for seed in 0..6 {
        let d = Drive::generate(&DriveParams { moving_cars: Some(3), ..classic(seed, 60) });
        assert_eq!(d.moving_car_count(), 3);
        for i in 0..3 {
            let (p0, _) = d.moving_car_position(10, i);
            let (p1, _) = d.moving_car_position(40, i);
            assert!((p1 - p0).norm() > 5.0, "car {i} of seed {seed} barely moved");
            // Straight down onto the car's roof at frame 10 hits a car; at frame 40 it is gone.
            let top = Point3::new(p0.x, p0.y, 10.0);
            let down = Vector3::new(0.0, 0.0, -1.0);
            let at10 = d.cast(10, &top, &down, 1e-3, 100.0).expect("ground or car");
            let at40 = d.cast(40, &top, &down, 1e-3, 100.0).expect("ground or car");
            assert_eq!(at10.class, SurfaceClass::Car, "seed {seed} car {i}");
            assert!(at10.point_w.z > 0.9, "roof at {}", at10.point_w.z);
            assert!(at40.point_w.z < at10.point_w.z - 0.5, "something still there at frame 40");
            checked += 1;
        }
    }
    assert_eq!(checked, 18);
    // Drawn from the seed when not given.
    let counts: Vec<usize> = (0..20).map(|s| Drive::generate(&classic(s, 5)).moving_car_count()).collect();
    assert!(counts.iter().all(|&c| c <= 4) && counts.iter().any(|&c| c > 0), "{counts:?}");
}

#[test]
fn the_ego_path_is_free_and_speeds_stay_in_range() {
    // 15 m ahead free: the classic traffic (the style's close lead follows at 3–10 m; the ego's box
    // stays free there too, see traffic_and_people.rs).
    for seed in 0..8 {
        let p = DriveParams { moving_cars: Some(4), ..classic(seed, 120) };
        let d = Drive::generate(&p);
        assert_eq!(d.num_frames(), 120);
        for f in 0..d.num_frames() {
            let pose = d.world_from_vehicle(f);
            // Level, on the ground.
            assert!(pose.translation.vector.z == 0.0);
            let up = pose.rotation * Vector3::z();
            assert!((up - Vector3::z()).norm() < 1e-12);
            for (z, lat) in [(1.0, 0.0), (0.5, 0.6), (0.5, -0.6), (1.4, 0.0)] {
                let o = pose.transform_point(&Point3::new(0.5, lat, z));
                let fwd = pose.transform_vector(&Vector3::x());
                if let Some(hit) = d.cast(f, &o, &fwd, 1e-3, 15.0) {
                    panic!("seed {seed} frame {f}: {:?} {:.2} m ahead (z {z}, lateral {lat})", hit.class, hit.t);
                }
            }
            if f > 0 {
                let step = (pose.translation.vector - d.world_from_vehicle(f - 1).translation.vector).norm();
                assert!(
                    step >= p.speed_range_m.0 && step <= p.speed_range_m.1,
                    "seed {seed} frame {f}: displacement {step}"
                );
            }
        }
    }
    // A custom range is honoured, including a stationary vehicle.
    let p = DriveParams { seed: 1, frames: 40, speed_range_m: (0.2, 0.3), ..Default::default() };
    let d = Drive::generate(&p);
    for f in 1..40 {
        let step = (d.world_from_vehicle(f).translation.vector - d.world_from_vehicle(f - 1).translation.vector).norm();
        assert!((0.2..=0.3).contains(&step), "{step}");
    }
    let d = Drive::generate(&DriveParams { speed_range_m: (0.0, 0.0), frames: 5, ..Default::default() });
    assert_eq!(d.world_from_vehicle(4).translation.vector, d.world_from_vehicle(0).translation.vector);
}

#[test]
fn render_agrees_with_cast_pixel_and_cast() {
    let d = Drive::generate(&DriveParams { seed: 9, frames: 30, moving_cars: Some(4), ..Default::default() });
    let k = small();
    for (f, pitch, roll) in [(5, 0.0, 0.0), (17, -2.0, 1.5)] {
        let pose = d.world_from_vehicle(f) * vehicle_from_cam(1.65, pitch, roll);
        let r = d.render(f, &pose, &k);
        let origin = pose.transform_point(&Point3::origin());
        for v in (0..k.height).step_by(4) {
            for u in (0..k.width).step_by(3) {
                let i = v * k.width + u;
                let p = d.cast_pixel(f, &pose, &k, u as f64, v as f64);
                match p {
                    None => assert_eq!((r.class[i], r.depth.data_m[i]), (0, 0.0)),
                    Some(p) => {
                        assert_eq!(r.class[i], p.hit.class as u8, "pixel ({u}, {v})");
                        assert_eq!(r.depth.data_m[i], p.depth as f32, "pixel ({u}, {v})");
                        let rgb = p.hit.rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
                        assert_eq!(&r.rgb[3 * i..3 * i + 3], &rgb, "pixel ({u}, {v})");
                        // The grid-traversal cast (with the pixel's footprint) finds the same surface.
                        let ray = k.ray(u as f64, v as f64);
                        let footprint = 1.0 / ((k.fx * k.fy).sqrt() * ray.norm());
                        let c = d
                            .cast(f, &origin, &(pose.rotation * ray), footprint, f64::INFINITY)
                            .expect("cast hits too");
                        assert_eq!(c.class, p.hit.class, "pixel ({u}, {v})");
                        assert!(
                            (c.t - p.hit.t).abs() <= 1e-9 * (1.0 + c.t),
                            "pixel ({u}, {v}): {} vs {}",
                            c.t,
                            p.hit.t
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn drives_honour_their_parameters() {
    // Straight road: the vehicle keeps heading along x (within the yaw drift).
    let d = Drive::generate(&DriveParams {
        seed: 2,
        frames: 200,
        max_curvature: 0.0,
        yaw_drift_deg: 0.0,
        ..Default::default()
    });
    for f in 0..200 {
        let t = d.world_from_vehicle(f);
        let yaw = (t.rotation * Vector3::x()).y.atan2((t.rotation * Vector3::x()).x);
        assert!(yaw.abs() < 0.02, "frame {f}: yaw {yaw}");
        assert!(t.translation.vector.y.abs() < 0.5);
    }
    // Curving roads turn the vehicle, within the curvature bound.
    let mut turned = 0;
    for seed in 0..10 {
        let d = Drive::generate(&DriveParams { seed, frames: 300, ..Default::default() });
        let heading = |f: usize| {
            let x = d.world_from_vehicle(f).rotation * Vector3::x();
            x.y.atan2(x.x)
        };
        let dist = (d.world_from_vehicle(299).translation.vector - d.world_from_vehicle(0).translation.vector).norm();
        let dh = (heading(299) - heading(0)).abs();
        assert!(dh <= dist / 300.0 + 2.0 * 1f64.to_radians() + 0.05, "seed {seed}: turned {dh} over {dist} m");
        if dh > 0.05 {
            turned += 1;
        }
    }
    assert!(turned >= 3, "only {turned} of 10 drives curve");
    // Object density 0: no parked cars, poles or signs; buildings still there (the classic world:
    // the style's traffic comes on top of `moving_cars`).
    let d = Drive::generate(&DriveParams { object_density: 0.0, moving_cars: Some(0), ..classic(3, 10) });
    let r = d.render(0, &(d.world_from_vehicle(0) * vehicle_from_cam(1.65, 0.0, 0.0)), &small());
    for c in [SurfaceClass::Car, SurfaceClass::Pole, SurfaceClass::Sign] {
        assert!(!r.class.contains(&(c as u8)), "{c:?} present at density 0");
    }
    assert!(r.class.contains(&(SurfaceClass::Building as u8)));
}
