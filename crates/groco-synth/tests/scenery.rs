//! Scenery (trees, hedges, fences / walls, overpasses): they appear when the style asks for them,
//! with their classes; the ground keeps its exact plane depth around and under them; renders stay
//! deterministic and agree with the single-ray casts (grid footprints); the ego path stays free.

use groco_core::geometry::{rot_x, Intrinsics};
use groco_synth::world::style::SceneryStyle;
use groco_synth::world::WorldStyle;
use groco_synth::{Drive, DriveParams, SurfaceClass};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

const KITTI: Intrinsics =
    Intrinsics { fx: 721.5377, fy: 721.5377, cx: 609.5593, cy: 172.854, width: 1242, height: 375 };

fn small() -> Intrinsics {
    KITTI.scaled_to(414, 125)
}

/// Vehicle ← level camera at height `h`, pitched by `pitch_deg` (> 0 looks up).
fn vehicle_from_cam(h: f64, pitch_deg: f64) -> Isometry3<f64> {
    let axes = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0) * rot_x(pitch_deg.to_radians());
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, h),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes)),
    )
}

/// The classic world with the given scenery.
fn with_scenery(seed: u64, frames: usize, scenery: SceneryStyle) -> Drive {
    let mut style = WorldStyle::classic();
    style.scenery = scenery;
    Drive::generate(&DriveParams { seed, frames, moving_cars: Some(3), style, ..Default::default() })
}

fn lush() -> SceneryStyle {
    SceneryStyle { trees_per_100m: (12.0, 12.0), hedge_prob: 1.0, fence_prob: 1.0, overpass_prob: 1.0 }
}

fn count(class: &[u8], c: SurfaceClass) -> usize {
    class.iter().filter(|&&x| x == c as u8).count()
}

#[test]
fn trees_hedges_and_fences_appear_with_their_classes() {
    let only = |s: SceneryStyle| s;
    let (mut veg, mut wall) = (0, 0);
    for seed in 0..4 {
        let trees = with_scenery(
            seed,
            40,
            only(SceneryStyle { trees_per_100m: (20.0, 20.0), hedge_prob: 0.0, fence_prob: 0.0, overpass_prob: 0.0 }),
        );
        let r = trees.render(10, &(trees.world_from_vehicle(10) * vehicle_from_cam(1.65, 0.0)), &small());
        veg += count(&r.class, SurfaceClass::Vegetation);
        assert_eq!(count(&r.class, SurfaceClass::Wall) + count(&r.class, SurfaceClass::Bridge), 0);
        let fences = with_scenery(
            seed,
            40,
            only(SceneryStyle { trees_per_100m: (0.0, 0.0), hedge_prob: 0.0, fence_prob: 1.0, overpass_prob: 0.0 }),
        );
        let r = fences.render(10, &(fences.world_from_vehicle(10) * vehicle_from_cam(1.65, 0.0)), &small());
        wall += count(&r.class, SurfaceClass::Wall);
        assert_eq!(count(&r.class, SurfaceClass::Vegetation), 0);
    }
    assert!(veg > 2000, "only {veg} vegetation pixels with 20 trees / 100 m");
    assert!(wall > 100, "only {wall} wall pixels with fences on both sides");
    // Hedges are vegetation too.
    let mut hedge = 0;
    for seed in 0..4 {
        let d = with_scenery(
            seed,
            40,
            SceneryStyle { trees_per_100m: (0.0, 0.0), hedge_prob: 1.0, fence_prob: 0.0, overpass_prob: 0.0 },
        );
        let r = d.render(10, &(d.world_from_vehicle(10) * vehicle_from_cam(1.65, 0.0)), &small());
        hedge += count(&r.class, SurfaceClass::Vegetation);
    }
    assert!(hedge > 100, "only {hedge} hedge pixels");
}

/// The varied style (and scenery forced on) leaves every road, marking and sidewalk pixel at the
/// exact depth of the plane z = 0: `h·fy / (v − cy)` for a level camera.
#[test]
fn ground_depth_stays_exact_with_scenery() {
    let k = KITTI;
    let h = 1.65;
    let mut drives: Vec<Drive> = (0..3).map(|seed| with_scenery(seed, 60, lush())).collect();
    drives
        .extend((0..3).map(|seed| Drive::generate(&DriveParams { seed: 20 + seed, frames: 60, ..Default::default() })));
    for (i, d) in drives.iter().enumerate() {
        for f in [5, 40] {
            let r = d.render(f, &(d.world_from_vehicle(f) * vehicle_from_cam(h, 0.0)), &k);
            let mut n = 0;
            for v in 0..k.height {
                for u in 0..k.width {
                    let j = v * k.width + u;
                    if SurfaceClass::from_u8(r.class[j]).unwrap().is_ground() {
                        let exact = h * k.fy / (v as f64 - k.cy);
                        let z = r.depth.data_m[j] as f64;
                        assert!(((z - exact) / exact).abs() < 1e-6, "drive {i} frame {f} ({u}, {v}): {z} vs {exact}");
                        n += 1;
                    }
                }
            }
            // A twelfth at least: close traffic of the varied style may hide much of the road.
            assert!(n > k.width * k.height / 12, "drive {i} frame {f}: only {n} ground pixels");
        }
    }
}

/// Where the drive passes under its overpass: straight up from the ego path at some frame there is
/// a bridge 4.8–6 m up; some frames before, the deck shows above the road in the image, and the
/// road beneath keeps its exact depth.
#[test]
fn an_overpass_spans_the_road_and_the_road_under_it_keeps_exact_depth() {
    let k = small();
    let h = 1.65;
    for seed in 0..5 {
        let d = with_scenery(
            seed,
            150,
            SceneryStyle { trees_per_100m: (0.0, 0.0), hedge_prob: 0.0, fence_prob: 0.0, overpass_prob: 1.0 },
        );
        let up = Vector3::z();
        let under: Vec<usize> = (0..d.num_frames())
            .filter(|&f| {
                let o = d.world_from_vehicle(f).transform_point(&Point3::new(0.0, 0.0, 0.1));
                d.cast(f, &o, &up, 1e-3, 50.0).is_some_and(|hit| {
                    assert_eq!(hit.class, SurfaceClass::Bridge, "seed {seed} frame {f}: {:?} overhead", hit.class);
                    assert!((4.8..=6.0).contains(&hit.point_w.z), "seed {seed}: deck underside at {}", hit.point_w.z);
                    true
                })
            })
            .collect();
        assert!(!under.is_empty(), "seed {seed}: the drive never passes under the overpass");
        assert!(*under.last().unwrap() < d.num_frames() - 1, "seed {seed}: the drive does not come out again");
        // ~12–30 m before the deck: bridge pixels with road pixels below them in the same column.
        let f0 = under[0];
        let s0 = d.vehicle_arc_length(f0);
        let f = (0..f0).rev().find(|&f| s0 - d.vehicle_arc_length(f) > 12.0).unwrap_or(0);
        let r = d.render(f, &(d.world_from_vehicle(f) * vehicle_from_cam(h, 0.0)), &k);
        let mut spanning = 0;
        for u in 0..k.width {
            let col: Vec<u8> = (0..k.height).map(|v| r.class[v * k.width + u]).collect();
            if let Some(vb) = col.iter().rposition(|&c| c == SurfaceClass::Bridge as u8) {
                if col[vb..].contains(&(SurfaceClass::Road as u8)) {
                    spanning += 1;
                }
            }
        }
        assert!(spanning > k.width / 3, "seed {seed} frame {f}: the deck spans only {spanning} columns above the road");
        for (j, &c) in r.class.iter().enumerate() {
            if SurfaceClass::from_u8(c).unwrap().is_ground() {
                let v = j / k.width;
                let exact = h * k.fy / (v as f64 - k.cy);
                assert!(((r.depth.data_m[j] as f64 - exact) / exact).abs() < 1e-6);
            }
        }
    }
}

#[test]
fn scenery_renders_are_deterministic_and_agree_with_the_casts() {
    let p = DriveParams {
        seed: 7,
        frames: 60,
        moving_cars: Some(3),
        style: WorldStyle { scenery: lush(), ..WorldStyle::classic() },
        ..Default::default()
    };
    let (a, b) = (Drive::generate(&p), Drive::generate(&p));
    let k = small();
    let pose = a.world_from_vehicle(20) * vehicle_from_cam(1.65, 0.0);
    let ra = a.render(20, &pose, &k);
    assert!(ra == b.render(20, &pose, &k), "two generations differ");
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| a.render(20, &pose, &k));
    let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap().install(|| a.render(20, &pose, &k));
    assert!(one == ra && three == ra, "render depends on the thread count");
    // The varied style too.
    let p = DriveParams { seed: 8, frames: 30, ..Default::default() };
    let (c, e) = (Drive::generate(&p), Drive::generate(&p));
    let pose_c = c.world_from_vehicle(9) * vehicle_from_cam(1.65, 0.0);
    assert!(c.render(9, &pose_c, &k) == e.render(9, &pose_c, &k));
    // Render, the pixel cast and the grid cast (the objects' footprints) find the same surfaces.
    let origin = pose.transform_point(&Point3::origin());
    let mut seen = [0usize; 13];
    for v in (0..k.height).step_by(2) {
        for u in (0..k.width).step_by(3) {
            let i = v * k.width + u;
            let Some(px) = a.cast_pixel(20, &pose, &k, u as f64, v as f64) else {
                assert_eq!(ra.class[i], 0);
                continue;
            };
            assert_eq!(ra.class[i], px.hit.class as u8, "pixel ({u}, {v})");
            assert_eq!(ra.depth.data_m[i], px.depth as f32, "pixel ({u}, {v})");
            let ray = k.ray(u as f64, v as f64);
            let footprint = 1.0 / ((k.fx * k.fy).sqrt() * ray.norm());
            let c = a.cast(20, &origin, &(pose.rotation * ray), footprint, f64::INFINITY).expect("cast hits too");
            assert_eq!(c.class, px.hit.class, "pixel ({u}, {v})");
            assert!((c.t - px.hit.t).abs() <= 1e-9 * (1.0 + c.t), "pixel ({u}, {v}): {} vs {}", c.t, px.hit.t);
            seen[px.hit.class as usize] += 1;
        }
    }
    for c in [SurfaceClass::Vegetation, SurfaceClass::Wall, SurfaceClass::Bridge] {
        assert!(seen[c as usize] > 20, "{c:?}: {seen:?}");
    }
}

/// No scenery stands in the lanes: rays along the lanes at heights up to 4.4 m (the tallest
/// vehicles) from every third frame's ego position meet no vegetation, wall or bridge within 20 m.
#[test]
fn the_lanes_stay_free_under_scenery() {
    let mut style = WorldStyle::classic();
    style.scenery = SceneryStyle { trees_per_100m: (25.0, 25.0), hedge_prob: 1.0, fence_prob: 1.0, overpass_prob: 1.0 };
    for seed in 0..6 {
        let d = Drive::generate(&DriveParams {
            seed,
            frames: 150,
            moving_cars: Some(0),
            style: style.clone(),
            ..Default::default()
        });
        let (lane_w, ego_d) = d.lane_geometry();
        for f in (0..d.num_frames()).step_by(3) {
            let pose = d.world_from_vehicle(f);
            let fwd = pose.transform_vector(&Vector3::x());
            // The ego lane and its neighbour towards the centre line (the oncoming lane on
            // two-lane roads), both lane edges and the centre.
            for lane in [0.0, -ego_d.signum() * lane_w] {
                for lat in [-0.45 * lane_w, 0.0, 0.45 * lane_w] {
                    for z in [0.3, 1.5, 3.0, 4.4] {
                        let o = pose.transform_point(&Point3::new(0.0, lane + lat, z));
                        // (Parked cars may come into these rays where the road bends.)
                        if let Some(hit) = d.cast(f, &o, &fwd, 1e-3, 20.0) {
                            assert!(
                                !matches!(
                                    hit.class,
                                    SurfaceClass::Vegetation | SurfaceClass::Wall | SurfaceClass::Bridge
                                ),
                                "seed {seed} frame {f}: {:?} {:.2} m ahead in the lanes at z {z}",
                                hit.class,
                                hit.t
                            );
                        }
                    }
                }
            }
        }
    }
}

/// Process CPU time (user + system, ms) from /proc/self/stat (Linux; 0 elsewhere).
fn cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<f64> = rest.split_whitespace().map(|x| x.parse().unwrap_or(0.0)).collect();
    // Fields 14 and 15 (utime, stime) are the 12th and 13th after the command name; 100 ticks/s.
    f.get(11).zip(f.get(12)).map_or(0.0, |(u, s)| (u + s) * 10.0)
}

/// Frame cost at KITTI size for the classic world with each preset's scenery: wall-clock median
/// and CPU time per frame (less sensitive to a loaded machine); release, `--ignored`, thread
/// count from RAYON_NUM_THREADS. Writes PPMs to $SCENERY_DUMP if set.
#[test]
#[ignore]
fn scenery_frame_time() {
    let k = KITTI;
    let dump = std::env::var("SCENERY_DUMP").ok();
    let seeds: u64 = std::env::var("SCENERY_SEEDS").ok().and_then(|s| s.parse().ok()).unwrap_or(8);
    for (name, scenery) in [
        ("classic", WorldStyle::classic().scenery),
        ("varied", WorldStyle::varied().scenery),
        ("harsh", WorldStyle::harsh().scenery),
        ("lush", lush()),
        ("forest", SceneryStyle { trees_per_100m: (40.0, 40.0), hedge_prob: 1.0, fence_prob: 1.0, overpass_prob: 0.0 }),
    ]
    .into_iter()
    .chain(
        std::env::var("SCENERY_PARTS")
            .is_ok()
            .then(|| {
                [
                    (
                        "trees12",
                        SceneryStyle {
                            trees_per_100m: (12.0, 12.0),
                            hedge_prob: 0.0,
                            fence_prob: 0.0,
                            overpass_prob: 0.0,
                        },
                    ),
                    (
                        "strips",
                        SceneryStyle {
                            trees_per_100m: (0.0, 0.0),
                            hedge_prob: 1.0,
                            fence_prob: 1.0,
                            overpass_prob: 0.0,
                        },
                    ),
                    (
                        "bridge",
                        SceneryStyle {
                            trees_per_100m: (0.0, 0.0),
                            hedge_prob: 0.0,
                            fence_prob: 0.0,
                            overpass_prob: 1.0,
                        },
                    ),
                ]
            })
            .into_iter()
            .flatten(),
    ) {
        if std::env::var("SCENERY_ONLY").is_ok_and(|only| only != name) {
            continue;
        }
        let (mut wall, mut cpu, mut generate_ms) = (Vec::new(), 0.0, 0.0);
        let mut frames = 0;
        for seed in 0..seeds {
            let mut style = WorldStyle::classic();
            style.scenery = scenery.clone();
            let t = std::time::Instant::now();
            let d = Drive::generate(&DriveParams { seed, frames: 64, style, ..Default::default() });
            generate_ms += t.elapsed().as_secs_f64() * 1e3 / seeds as f64;
            let cam = vehicle_from_cam(1.65, 0.0);
            let _ = d.render(0, &(d.world_from_vehicle(0) * cam), &k);
            let c0 = cpu_ms();
            let step = std::env::var("SCENERY_STEP").ok().and_then(|s| s.parse().ok()).unwrap_or(2);
            for f in (0..64).step_by(step) {
                let pose = d.world_from_vehicle(f) * cam;
                let t = std::time::Instant::now();
                let r = std::hint::black_box(d.render(f, &pose, &k));
                wall.push(t.elapsed().as_secs_f64() * 1e3);
                frames += 1;
                if let (Some(dir), true) = (&dump, f % 16 == 0 && seed < 4) {
                    let mut ppm = format!("P6\n{} {}\n255\n", k.width, k.height).into_bytes();
                    ppm.extend_from_slice(&r.rgb);
                    std::fs::write(format!("{dir}/{name}_s{seed}_f{f}.ppm"), ppm).unwrap();
                }
            }
            cpu += cpu_ms() - c0;
        }
        wall.sort_by(f64::total_cmp);
        eprintln!(
            "{name}: wall median {:.1} ms, CPU {:.1} ms per frame, threads {}, generation {generate_ms:.1} ms",
            wall[wall.len() / 2],
            cpu / frames as f64,
            rayon::current_num_threads()
        );
    }
}
