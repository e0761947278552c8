//! The written KITTI-layout world is consistent: the dense depth of the ground equals the analytic
//! ground prior of the drive's camera.toml, the LiDAR projected with the written calibration
//! agrees with the dense depth, every split line loads with its neighbours, and regeneration is
//! byte-identical — for the classic style and for the varied style, whose drives jitter the
//! camera's mount and intrinsics (the written files must describe the jittered camera exactly).

use std::path::{Path, PathBuf};

use groco_core::geometry::camera_file::CameraFile;
use groco_core::geometry::ground::{ground_prior, plane_ground_form, GroundOptions};
use groco_core::io::png::read_depth_png;
use groco_core::kitti::calib::KittiCalib;
use groco_core::kitti::gt::{velodyne_depth_map, DepthSource, GtMode};
use groco_core::kitti::{neighbours, read_split, read_velodyne, CalibCache};
use groco_synth::rig::{CameraRig, Preset};
use groco_synth::style_file::parse_style;
use groco_synth::world::{Drive, DriveParams, SurfaceClass, WorldStyle};
use groco_synth::writer::{write_world, ExplicitCamera, Extrinsics, SynthConfig};
use nalgebra::{Matrix3, Point3};

fn small_rig() -> CameraRig {
    let mut rig = Preset::Kitti.rig();
    rig.intrinsics = rig.intrinsics.scaled_to(414, 125);
    rig
}

fn config(lidar: bool) -> SynthConfig {
    SynthConfig {
        rig: small_rig(),
        drives: 3,
        frames: 4,
        seed: 11,
        height_range_m: Some((1.4, 2.3)),
        pitch_range_deg: Some((-4.0, 2.0)),
        roll_range_deg: Some((-2.0, 2.0)),
        explicit: ExplicitCamera::default(),
        lidar,
        stereo: false,
        drive_params: DriveParams::default(),
    }
}

/// The varied style with no ranges: every drive's height, pitch, roll, focal length and principal
/// point come from the style's camera jitter.
fn jittered(lidar: bool) -> SynthConfig {
    SynthConfig { height_range_m: None, pitch_range_deg: None, roll_range_deg: None, ..config(lidar) }
}

fn classic(cfg: SynthConfig) -> SynthConfig {
    SynthConfig { drive_params: DriveParams { style: WorldStyle::classic(), ..cfg.drive_params }, ..cfg }
}

fn no_progress(_: u64) {}

#[test]
fn ground_depth_equals_the_prior_of_the_written_camera_toml() {
    for (i, (h, p, r, y)) in
        [(1.65, 0.0, 0.0, 0.0), (2.2, -3.0, 1.0, 2.0), (1.45, 2.5, -2.0, -4.0)].into_iter().enumerate()
    {
        let rig = CameraRig { height_m: h, pitch_deg: p, roll_deg: r, yaw_deg: y, ..small_rig() };
        let drive = Drive::generate(&DriveParams { seed: 5 + i as u64, frames: 3, ..Default::default() });
        let pose = drive.world_from_vehicle(1) * rig.vehicle_from_cam(2);
        let frame = drive.render(1, &pose, &rig.intrinsics);
        // The camera.toml as written to disk, parsed back: an independent code path from the ray caster.
        let cam = CameraFile::parse(&rig.camera_file().to_toml_plane_form(), Path::new("camera.toml")).unwrap();
        let k = cam.intrinsics;
        let g = ground_prior(
            &plane_ground_form(&cam.ground_plane(), &k, &Matrix3::identity()),
            &k,
            &GroundOptions::default(),
        );
        let mut n = 0;
        for (idx, &c) in frame.class.iter().enumerate() {
            if SurfaceClass::from_u8(c).is_some_and(|c| c.is_ground()) {
                let (d, gg) = (frame.depth.data_m[idx] as f64, g.data_m[idx] as f64);
                assert!(gg > 0.0 && ((d - gg) / gg).abs() < 1e-4, "pixel {idx}: rendered {d} vs prior {gg} (rig {i})");
                n += 1;
            }
        }
        // A tenth at least: close traffic of the varied style may hide much of the road.
        assert!(n > frame.class.len() / 10, "only {n} ground pixels");
    }
}

#[test]
fn ground_depth_of_jittered_drives_equals_the_prior_of_their_written_camera_toml() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w");
    let cfg = SynthConfig { frames: 3, ..jittered(false) };
    let ext = write_world(&cfg, &out, false, &no_progress).unwrap();
    let base = cfg.rig.intrinsics;
    let mut focal = vec![];
    for (name, rec) in &ext.drives {
        let cam = CameraFile::read(&out.join(name).join("camera.toml")).unwrap();
        let k = cam.intrinsics;
        assert_eq!(k, rec.intrinsics, "{name}");
        focal.push(k.fx);
        let g = ground_prior(
            &plane_ground_form(&cam.ground_plane(), &k, &Matrix3::identity()),
            &k,
            &GroundOptions::default(),
        );
        let gt = read_depth_png(&out.join(format!("{name}/proj_depth/groundtruth/image_02/0000000001.png"))).unwrap();
        let (_, _, class) =
            groco_core::io::png::read_grey8_png(&out.join(format!("{name}/class/image_02/0000000001.png"))).unwrap();
        let mut n = 0;
        for (i, &c) in class.iter().enumerate() {
            if SurfaceClass::from_u8(c).is_some_and(|c| c.is_ground()) && gt.data_m[i] < 255.0 {
                let (d, p) = (gt.data_m[i] as f64, g.data_m[i] as f64);
                assert!((d - p).abs() <= 0.5 / 256.0 + 1e-4 * p, "{name} pixel {i}: written {d} vs prior {p}");
                n += 1;
            }
        }
        assert!(n > class.len() / 5, "{name}: only {n} ground pixels");
    }
    // The jitter happened: focal lengths differ between drives and from the rig's.
    assert!(focal.iter().all(|&f| f != base.fx) && focal.windows(2).all(|w| w[0] != w[1]), "{focal:?}");
}

fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut out = vec![];
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn lidar_through_the_written_calibration_agrees_with_the_dense_depth() {
    lidar_agrees(SynthConfig { drives: 1, frames: 3, ..config(true) });
}

#[test]
fn lidar_of_a_jittered_drive_agrees_with_the_dense_depth() {
    lidar_agrees(SynthConfig { drives: 1, frames: 3, seed: 3, ..jittered(true) });
}

fn lidar_agrees(cfg: SynthConfig) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w");
    let ext = write_world(&cfg, &out, false, &no_progress).unwrap();
    let (name, rec) = ext.drives.iter().next().unwrap();
    let calib = KittiCalib::load(&out.join(name.split('/').next().unwrap())).unwrap();
    let (rig, seed) = cfg.drive_rig(0);
    assert_eq!(seed, rec.seed);
    assert_eq!((rig.intrinsics, rig.height_m, rig.pitch_deg), (rec.intrinsics, rec.camera_height_m, rec.pitch_deg));
    let drive = Drive::generate(&DriveParams { seed, frames: 3, ..cfg.drive_params.clone() });
    let (mut agree, mut checked, mut occluded, mut edges, mut total) = (0usize, 0usize, 0usize, 0usize, 0usize);
    for f in 0..3 {
        let pts = read_velodyne(&out.join(format!("{name}/velodyne_points/data/{f:010}.bin"))).unwrap();
        let dense = read_depth_png(&out.join(format!("{name}/proj_depth/groundtruth/image_02/{f:010}.png"))).unwrap();
        let (w, h) = (dense.width, dense.height);
        // What `groco gt --mode exact` computes, on the written calibration.
        let lidar = velodyne_depth_map(&calib, &pts, 2, (w, h), GtMode::Exact, DepthSource::CameraZ).unwrap();
        let cam_pose = drive.world_from_vehicle(f) * rig.vehicle_from_cam(2);
        let cam_centre = cam_pose.transform_point(&Point3::origin());
        for v in 1..h - 1 {
            for u in 1..w - 1 {
                let z = lidar.get(u, v) as f64;
                if z <= 0.0 {
                    continue;
                }
                total += 1;
                // Parallax: the LiDAR (0.27 m behind, 0.08 m above the camera) sees surfaces the
                // camera cannot; such a point is hidden from the camera by a nearer surface.
                let x_cam = rig.intrinsics.ray(u as f64, v as f64) * z; // approximately the point
                let target = cam_pose.transform_point(&Point3::from(x_cam));
                let to = target - cam_centre;
                let dist = to.norm();
                let seen = drive.cast(f, &cam_centre, &(to / dist), 1e-3, dist * 1.05).map(|hit| hit.t);
                if seen.is_some_and(|t| t < dist * 0.97) {
                    occluded += 1;
                    continue;
                }
                // Depth edges: the pixel's 3x3 neighbourhood spans a discontinuity (or sky).
                let nb: Vec<f64> = (v - 1..=v + 1)
                    .flat_map(|y| (u - 1..=u + 1).map(move |x| (x, y)))
                    .map(|(x, y)| dense.get(x, y) as f64)
                    .collect();
                let (lo, hi) = nb.iter().fold((f64::INFINITY, 0f64), |(a, b), &d| (a.min(d), b.max(d)));
                if lo <= 0.0 || hi / lo > 1.15 {
                    edges += 1;
                    continue;
                }
                checked += 1;
                let d = dense.get(u, v) as f64;
                // The point is rounded to the nearest pixel centre: allow half the local depth
                // change per pixel, plus the PNG's 1/256 m quantisation and 0.5 %.
                let grad = ((dense.get(u + 1, v) - dense.get(u - 1, v)).abs()
                    + (dense.get(u, v + 1) - dense.get(u, v - 1)).abs()) as f64
                    / 2.0;
                if (z - d).abs() <= 0.005 * d + 0.5 * grad + 1.0 / 256.0 {
                    agree += 1;
                }
            }
        }
    }
    eprintln!("LiDAR pixels {total}: occluded from the camera {occluded}, at depth edges {edges}, checked {checked}, agree {agree}");
    assert!(total > 3000, "too few LiDAR pixels: {total}");
    assert!(checked as f64 > 0.75 * total as f64, "checked {checked} of {total} (occluded {occluded}, edges {edges})");
    let frac = agree as f64 / checked as f64;
    assert!(frac > 0.99, "only {:.4} agree ({agree}/{checked}; occluded {occluded}, edges {edges})", frac);
}

#[test]
fn splits_load_with_neighbours_and_hold_out_drives() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w");
    let ext: Extrinsics = write_world(&config(false), &out, false, &no_progress).unwrap();
    calibration_round_trips(&out, &ext);
    let cache = CalibCache::default();
    let mut drives_of = std::collections::BTreeMap::new();
    for split in ["train", "val", "test"] {
        let lines = read_split(&out.join(format!("splits/{split}_files.txt"))).unwrap();
        assert!(!lines.is_empty(), "{split} is empty");
        for l in &lines {
            neighbours(&out, l, &[-1, 0, 1]).unwrap();
            let rec = &ext.drives[&l.drive];
            assert_eq!(cache.image_size(&out, l.date(), 2).unwrap(), (rec.intrinsics.width, rec.intrinsics.height));
            drives_of.entry(split).or_insert_with(std::collections::BTreeSet::new).insert(l.drive.clone());
        }
    }
    assert!(drives_of["test"].is_disjoint(&drives_of["train"]));
    // Per-drive camera.toml and extrinsics.json describe the same plane, and the heights were drawn.
    let mut heights = vec![];
    for (name, rec) in &ext.drives {
        let cam = CameraFile::read(&out.join(name).join("camera.toml")).unwrap();
        let p = cam.ground_plane();
        assert!((p.height_m - rec.ground_distance_m).abs() < 1e-12);
        assert!((p.normal_cam - nalgebra::Vector3::from(rec.ground_normal)).norm() < 1e-12);
        assert!((1.4..=2.3).contains(&rec.camera_height_m));
        heights.push(rec.camera_height_m);
    }
    assert!(heights.windows(2).any(|w| w[0] != w[1]));
    let json: Extrinsics =
        serde_json::from_str(&std::fs::read_to_string(out.join("extrinsics.json")).unwrap()).unwrap();
    assert_eq!(json.drives.len(), 3);
}

/// The written calibration, camera.toml and extrinsics.json describe the same camera.
fn calibration_round_trips(out: &Path, ext: &Extrinsics) {
    for (name, rec) in &ext.drives {
        let calib = KittiCalib::load(&out.join(name.split('/').next().unwrap())).unwrap();
        let p = calib.p_rect(2).unwrap();
        let k = rec.intrinsics;
        for (got, want) in [(p[(0, 0)], k.fx), (p[(1, 1)], k.fy), (p[(0, 2)], k.cx), (p[(1, 2)], k.cy)] {
            assert!((got - want).abs() < 1e-6 * want.abs().max(1.0), "{name}: P_rect_02 {got} vs {want}");
        }
        let cam = CameraFile::read(&out.join(name).join("camera.toml")).unwrap();
        assert_eq!(cam.intrinsics, k, "{name}");
        let plane = cam.ground_plane();
        assert!((plane.height_m - rec.ground_distance_m).abs() < 1e-12, "{name}");
        assert!((plane.normal_cam - nalgebra::Vector3::from(rec.ground_normal)).norm() < 1e-12, "{name}");
        // GroCo's KITTI mode on the written calibration, at the recorded LiDAR height: the same plane.
        let groco = calib.ground_plane(2, rec.lidar_height_m).unwrap();
        assert!((groco.normal_cam - plane.normal_cam).norm() < 1e-9 && (groco.height_m - plane.height_m).abs() < 1e-9);
    }
}

#[test]
fn a_varied_world_records_its_style_and_each_drives_jittered_camera_and_sensor() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w");
    let cfg = SynthConfig { drives: 4, frames: 3, ..jittered(false) };
    let ext = write_world(&cfg, &out, false, &no_progress).unwrap();
    calibration_round_trips(&out, &ext);
    let style = parse_style(&std::fs::read_to_string(out.join("style.toml")).unwrap(), Path::new("style.toml"));
    assert_eq!(style.unwrap(), cfg.drive_params.style);
    let json: Extrinsics =
        serde_json::from_str(&std::fs::read_to_string(out.join("extrinsics.json")).unwrap()).unwrap();
    let (mut heights, mut sensors) = (vec![], vec![]);
    for (i, (name, rec)) in ext.drives.iter().enumerate() {
        let (rig, seed) = cfg.drive_rig(i);
        assert_eq!(rec.sensor, cfg.drive_sensor(seed), "{name}");
        // extrinsics.json holds it (to the last bit or so: serde_json's float parsing).
        let read = &json.drives[name].sensor;
        assert_eq!(read.jpeg_quality, rec.sensor.jpeg_quality);
        assert!(
            (read.noise_sigma - rec.sensor.noise_sigma).abs() < 1e-12
                && (read.exposure_ev - rec.sensor.exposure_ev).abs() < 1e-12
        );
        assert_eq!(rec.camera_height_m, rig.height_m);
        let c = &cfg.drive_params.style.camera;
        let h0 = cfg.rig.height_m;
        assert!((h0 + c.height_offset_m.0..=h0 + c.height_offset_m.1).contains(&rec.camera_height_m));
        heights.push(rec.camera_height_m);
        sensors.push(rec.sensor.clone());
    }
    assert!(heights.windows(2).all(|w| w[0] != w[1]), "{heights:?}");
    assert!(sensors.windows(2).all(|w| w[0] != w[1]) && sensors.iter().any(|s| !s.is_identity()));
    // Explicit values win over the jitter: a fixed mount and intrinsics are written as given.
    let fixed = SynthConfig {
        explicit: ExplicitCamera { height: true, pitch: true, roll: true, intrinsics: true },
        ..cfg.clone()
    };
    for i in 0..4 {
        let (rig, _) = fixed.drive_rig(i);
        assert_eq!(rig, cfg.rig);
    }
    // Ranges replace the jitter of their parameter only.
    let ranged = SynthConfig { pitch_range_deg: Some((1.0, 1.0)), ..cfg.clone() };
    let (rig, _) = ranged.drive_rig(0);
    assert_eq!(rig.pitch_deg, 1.0);
    assert_eq!((rig.height_m, rig.intrinsics), (cfg.drive_rig(0).0.height_m, cfg.drive_rig(0).0.intrinsics));
    // A jitter that could take the camera below the ground is refused.
    let mut low = cfg.clone();
    low.drive_params.style.camera.height_offset_m = (-1.6, 0.0);
    let e = write_world(&low, &dir.path().join("low"), false, &no_progress).unwrap_err().to_string();
    assert!(e.contains("camera height") && e.contains("jitter"), "{e}");
    let mut bad = cfg.clone();
    bad.drive_params.style.sensor.jpeg_prob = 2.0;
    let e = write_world(&bad, &dir.path().join("bad"), false, &no_progress).unwrap_err().to_string();
    assert!(e.contains("sensor.jpeg_prob"), "{e}");
}

/// FNV-1a over the relative paths and bytes of every file of a tree.
fn tree_hash(root: &Path) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for p in files_under(root) {
        for &b in p.strip_prefix(root).unwrap().to_str().unwrap().as_bytes().iter().chain(&std::fs::read(&p).unwrap()) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01B3);
        }
    }
    h
}

/// The classic style writes exactly the tree groco wrote before styles (hashed at commit 5fedd24):
/// same files, same bytes, no style.toml.
#[test]
fn a_classic_world_is_written_exactly_as_before_styles() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let cfg = classic(SynthConfig { stereo: true, ..jittered(true) });
    write_world(&cfg, &a, false, &no_progress).unwrap();
    assert!(!a.join("style.toml").exists());
    let b = dir.path().join("b");
    write_world(&classic(SynthConfig { roll_range_deg: None, ..config(false) }), &b, false, &no_progress).unwrap();
    let got = [tree_hash(&a), tree_hash(&b)];
    println!("{got:#x?}");
    assert_eq!(got, CLASSIC_TREES);
}

const CLASSIC_TREES: [u64; 2] = [0x7cd728edf4bcb7f2, 0x724b3e1ea471b986];

#[test]
fn regeneration_is_byte_identical_and_existing_dirs_are_protected() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig { drives: 2, frames: 3, ..config(true) };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    write_world(&cfg, &a, false, &no_progress).unwrap();
    write_world(&cfg, &b, false, &no_progress).unwrap();
    let (fa, fb) = (files_under(&a), files_under(&b));
    assert_eq!(fa.len(), fb.len());
    assert!(fa.len() > 30);
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.strip_prefix(&a).unwrap(), y.strip_prefix(&b).unwrap());
        assert!(std::fs::read(x).unwrap() == std::fs::read(y).unwrap(), "{} differs", x.display());
    }
    // Another seed gives other images.
    let c = dir.path().join("c");
    write_world(&SynthConfig { seed: 12, ..cfg.clone() }, &c, false, &no_progress).unwrap();
    let img = "2026_01_01/2026_01_01_drive_0001_sync/image_02/data/0000000001.png";
    assert_ne!(std::fs::read(a.join(img)).unwrap(), std::fs::read(c.join(img)).unwrap());
    // A non-empty output directory is refused without force, and kept intact.
    let e = write_world(&cfg, &a, false, &no_progress).unwrap_err().to_string();
    assert!(e.contains("not empty") && e.contains("--force"), "{e}");
    assert!(a.join(img).is_file());
    write_world(&SynthConfig { seed: 12, ..cfg.clone() }, &a, true, &no_progress).unwrap();
    assert_eq!(std::fs::read(a.join(img)).unwrap(), std::fs::read(c.join(img)).unwrap());
    // Bad configurations are refused before anything is written.
    let d = dir.path().join("d");
    assert!(write_world(&SynthConfig { frames: 2, ..cfg.clone() }, &d, false, &no_progress).is_err());
    assert!(!d.exists());
}
