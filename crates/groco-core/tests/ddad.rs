//! DDAD / DGP reader against the shared sample (`ddad_dgp_sample`): dataset index with a missing
//! scene, scene + calibration parsing, extrinsic direction, LiDAR `.npz`, LiDAR → camera GT and
//! the vehicle-frame ground prior checked against the LiDAR road returns; malformed inputs give
//! errors naming the file and key.

use std::path::{Path, PathBuf};

use groco_core::ddad::*;
use groco_core::geometry::ground::{horizon_row, GroundOptions};
use groco_core::io::npy::encode_npy_f32;
use groco_core::io::npy::read_npz;
use groco_core::testing::shared_data;
use nalgebra::{Isometry3, Point3, Vector3};
use serde_json::Value;

const SCENE: &str = "scene_01/scene_a8dc5ed1da0923563f85ea129f0e0a83e7fe1867.json";
const MISSING_SCENE: &str = "scene_02/scene_fe9f29d3bde25d182dcf88caf1011acd8cc13624.json";
const CALIB: &str = "scene_01/calibration/c0e1a6f1c439b282be0066d8dfcad9dd54782030.json";

fn root() -> PathBuf {
    shared_data().join("ddad_dgp_sample")
}

fn scene() -> DdadScene {
    DdadScene::load(&root().join(SCENE)).unwrap()
}

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

#[test]
fn dataset_opens_and_reports_the_missing_scene() {
    let ds = DdadDataset::open(&root()).unwrap();
    assert_eq!(ds.index_path, root().join("scene_dataset_v1.0.json"));
    assert_eq!(ds.splits.keys().cloned().collect::<Vec<_>>(), ["0", "1"]);
    assert!(ds.splits.values().all(|f| f.len() == 2));
    // Listed in both splits, reported once.
    assert_eq!(ds.missing, vec![root().join(MISSING_SCENE)]);
    assert_eq!(ds.scene_files(), vec![root().join(SCENE)]);
    assert_eq!(ds.split_scene_files("1"), vec![root().join(SCENE)]);
    let warning = ds.missing_warning().unwrap();
    assert!(warning.contains(MISSING_SCENE) && warning.contains("scene_dataset_v1.0.json"), "{warning}");
    // Opening the index file directly is the same.
    let direct = DdadDataset::open(&root().join("scene_dataset_v1.0.json")).unwrap();
    assert_eq!(direct.missing, ds.missing);

    let err = DdadDataset::open_strict(&root()).unwrap_err();
    assert!(matches!(err, DdadError::MissingScenes { .. }));
    let msg = err.to_string();
    assert!(msg.contains(MISSING_SCENE) && msg.contains("not found"), "{msg}");

    let err = DdadDataset::open(&root().join("scene_01")).unwrap_err().to_string();
    assert!(err.contains("no dataset index") && err.contains("ddad.json"), "{err}");
}

#[test]
fn scene_has_three_samples_with_lidar_and_cameras() {
    let s = scene();
    assert_eq!(s.samples.len(), 3);
    assert_eq!(s.calibration_path, root().join(CALIB));
    assert_eq!(s.cameras.keys().cloned().collect::<Vec<_>>(), ["CAMERA_01", "CAMERA_05", "CAMERA_06"]);
    let stamps = ["15569195938", "15569195939", "15569195940"];
    for (i, (smp, stamp)) in s.samples.iter().zip(stamps).enumerate() {
        assert_eq!(smp.index, i);
        assert_eq!(smp.lidar_name, "LIDAR");
        assert!(smp.lidar_path.file_name().unwrap().to_str().unwrap().starts_with(stamp));
        assert!(smp.lidar_path.is_file());
        assert_eq!(smp.lidar_vehicle_from_sensor, Isometry3::identity());
        assert_eq!(smp.images.keys().cloned().collect::<Vec<_>>(), ["CAMERA_01", "CAMERA_05", "CAMERA_06"]);
        let img = smp.image_path("CAMERA_01").unwrap();
        assert!(img.is_file() && img.parent().unwrap().ends_with("scene_01/rgb/CAMERA_01"));
        assert!(img.file_name().unwrap().to_str().unwrap().starts_with(stamp));
    }
    assert!(s.samples.windows(2).all(|w| w[0].timestamp < w[1].timestamp));
    assert_eq!(s.samples[0].timestamp, "2463-05-15T00:38:58.203752Z");
    for c in s.cameras.values() {
        assert_eq!((c.intrinsics.width, c.intrinsics.height), DDAD_NATIVE_SIZE);
    }
    let k = s.cameras["CAMERA_01"].intrinsics;
    assert!((k.fx - 2167.6926048451924).abs() < 1e-9 && (k.cy - 604.9892891421556).abs() < 1e-9);
    print!("{}", describe_cameras(&s));
}

/// The extrinsic maps camera → vehicle: CAMERA_01 looks forward (+x), 05 front-left (+y), 06
/// front-right (−y), every camera's y (down) is the vehicle's −z; the side cameras sit on their
/// side; and the datum poses agree exactly with `world_from_lidar · vehicle_from_cam`.
#[test]
fn extrinsics_map_camera_to_vehicle() {
    let s = scene();
    let axis = |n: &str| s.cameras[n].optical_axis_vehicle();
    let down = |n: &str| s.cameras[n].vehicle_from_cam.rotation * Vector3::y();
    let a1 = axis("CAMERA_01");
    assert!(a1.x > 0.99 && a1.y.abs() < 0.05 && a1.z.abs() < 0.05, "{a1:?}");
    let a5 = axis("CAMERA_05");
    assert!(a5.x > 0.3 && a5.y > 0.6 && a5.z.abs() < 0.05, "front-left {a5:?}");
    let a6 = axis("CAMERA_06");
    assert!(a6.x > 0.3 && a6.y < -0.6 && a6.z.abs() < 0.05, "front-right {a6:?}");
    for n in ["CAMERA_01", "CAMERA_05", "CAMERA_06"] {
        assert!(down(n).z < -0.99, "{n}: camera y in vehicle {:?}", down(n));
        let h = s.cameras[n].height_m();
        assert!((1.3..1.4).contains(&h), "{n}: height {h}");
    }
    assert!(s.cameras["CAMERA_05"].vehicle_from_cam.translation.y > 0.3);
    assert!(s.cameras["CAMERA_06"].vehicle_from_cam.translation.y < -0.4);

    for smp in &s.samples {
        let wl = smp.world_from_lidar.unwrap();
        for (name, wc) in &smp.world_from_camera {
            let pred = wl * smp.lidar_vehicle_from_sensor.inverse() * s.cameras[name].vehicle_from_cam;
            let dt = (pred.translation.vector - wc.translation.vector).norm();
            let dr = pred.rotation.angle_to(&wc.rotation);
            assert!(dt < 1e-5 && dr < 1e-5, "sample {} {name}: {dt} m, {dr} rad", smp.index);
            // The opposite reading of the extrinsic (vehicle → camera) is far off.
            let wrong = wl * s.cameras[name].vehicle_from_cam.inverse();
            assert!(wrong.rotation.angle_to(&wc.rotation) > 0.5);
        }
    }
}

/// The `.npz` is float64 N×4; its points (identity LiDAR extrinsic: vehicle frame) put the road
/// at z ≈ 0, the vehicle frame's ground, to about ±0.15 m (the nearby road lies ~0.1 m below,
/// the road 10–40 m ahead slightly above: the road is not exactly the plane).
#[test]
fn lidar_npz_loads_in_the_vehicle_frame() {
    let s = scene();
    let a = read_npz(&s.samples[0].lidar_path, "data").unwrap();
    assert_eq!(a.shape, vec![40733, 4]);
    assert_eq!(a.descr, "<f8");
    let pts = s.samples[0].lidar_points_vehicle().unwrap();
    assert_eq!(pts.len(), 40733);
    assert_eq!(pts, read_lidar_npz(&s.samples[0].lidar_path).unwrap());
    assert_eq!(pts[7], [a.data[28], a.data[29], a.data[30]]);
    // Within 15 m of the vehicle most returns are the road: the most populated 4 cm bin of z.
    let mut bins = std::collections::BTreeMap::<i64, usize>::new();
    for p in pts.iter().filter(|p| p[0].hypot(p[1]) < 15.0 && p[2].abs() < 1.0) {
        *bins.entry((p[2] / 0.04).round() as i64).or_default() += 1;
    }
    let (mode_bin, count) = bins.iter().max_by_key(|(_, &c)| c).unwrap();
    let mode_z = *mode_bin as f64 * 0.04;
    // The lowest returns ahead (5th percentile of z, 0–20 m, |y| < 6 m).
    let mut ahead: Vec<f64> =
        pts.iter().filter(|p| p[0] > 0.0 && p[0] < 20.0 && p[1].abs() < 6.0).map(|p| p[2]).collect();
    ahead.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let p5 = ahead[ahead.len() / 20];
    println!("ground level: most returns within 15 m at z = {mode_z:.2} m ({count}); 5th percentile z ahead {p5:.3} m");
    assert!(mode_z.abs() <= 0.15, "mode z {mode_z}");
    assert!((-0.3..0.0).contains(&p5), "5th percentile z {p5}");
    for smp in &s.samples {
        let n = smp.lidar_points_vehicle().unwrap().len();
        assert!((40_000..41_000).contains(&n), "{n}");
    }
}

#[test]
fn lidar_projects_into_camera_01_as_sparse_gt() {
    let s = scene();
    let cam = &s.cameras["CAMERA_01"];
    let pts = s.samples[0].lidar_points_vehicle().unwrap();
    let (w, h) = DDAD_NATIVE_SIZE;
    let gt = project_lidar(&pts, cam, w, h).unwrap();
    assert_eq!((gt.width, gt.height), (w, h));
    let vals: Vec<f32> = gt.data_m.iter().copied().filter(|&d| d > 0.0).collect();
    let (lo, hi) = vals.iter().fold((f32::MAX, 0f32), |(a, b), &d| (a.min(d), b.max(d)));
    println!("CAMERA_01 native GT: {} valid pixels, {lo:.2}..{hi:.2} m", vals.len());
    assert!((2_000..40_000).contains(&vals.len()), "{}", vals.len());
    let far = vals.iter().filter(|&&d| d > 200.0).count();
    println!("  {far} pixels beyond 200 m");
    assert!(lo >= 1.0 && hi <= 250.0 && far * 100 < vals.len(), "{lo}..{hi}, {far} beyond 200 m");
    // By hand for one point: the nearest point at its pixel wins.
    let cv = cam.cam_from_vehicle();
    let k = cam.intrinsics;
    let best = pts
        .iter()
        .map(|p| cv * Point3::new(p[0], p[1], p[2]))
        .filter(|q| q.z > 0.0)
        .map(|q| ((k.fx * q.x / q.z + k.cx).round(), (k.fy * q.y / q.z + k.cy).round(), q.z))
        .filter(|&(u, v, _)| u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64)
        .min_by(|a, b| a.2.partial_cmp(&b.2).unwrap())
        .unwrap();
    assert_eq!(gt.get(best.0 as usize, best.1 as usize), best.2 as f32);

    let (ew, eh) = DDAD_EVAL_SIZE;
    let small = project_lidar(&pts, cam, ew, eh).unwrap();
    println!("CAMERA_01 {ew}x{eh} GT: {} valid pixels", small.count_valid());
    assert!((1_000..vals.len()).contains(&small.count_valid()));
    // Points behind the camera are dropped.
    let behind: Vec<[f64; 3]> = pts.iter().filter(|p| p[0] < 0.0).copied().collect();
    assert_eq!(project_lidar(&behind, cam, w, h).unwrap().count_valid(), 0);
}

/// The prior of the plane z_vehicle = 0 at 320×192 has its horizon in the middle rows and agrees
/// with the LiDAR's road returns (|z_vehicle| ≤ 0.1 m) to a few percent.
#[test]
fn ground_prior_agrees_with_lidar_road() {
    let s = scene();
    for n in ["CAMERA_01", "CAMERA_05", "CAMERA_06"] {
        let plane = ground_plane(&s.cameras[n]).unwrap();
        println!(
            "{n}: camera height {:.4} m, normal (cam) {:?}, pitch/roll {:?}",
            plane.height_m,
            plane.normal_cam.as_slice(),
            plane.pitch_roll_deg()
        );
        assert!((plane.height_m - s.cameras[n].height_m()).abs() < 1e-12);
        assert!(plane.normal_cam.y > 0.99);
    }
    let cam = &s.cameras["CAMERA_01"];
    let (w, h) = DDAD_EVAL_SIZE;
    let g = ground_prior_for(cam, w, h, &GroundOptions::default()).unwrap();
    let horizon = horizon_row(&g).unwrap();
    println!("CAMERA_01 {w}x{h}: first ground row {horizon}, {} ground pixels", g.count_valid());
    assert!((60..130).contains(&horizon), "{horizon}");
    assert!(g.get(w / 2, h - 1) > 0.0 && g.get(w / 2, 0) == 0.0);

    let k = cam.intrinsics.scaled_to(w, h);
    let cv = cam.cam_from_vehicle();
    let mut rel = Vec::new();
    let mut rel_native = Vec::new();
    let form = groco_core::geometry::ground::plane_ground_form(
        &ground_plane(cam).unwrap(),
        &cam.intrinsics,
        &nalgebra::Matrix3::identity(),
    );
    for smp in &s.samples {
        for p in smp.lidar_points_vehicle().unwrap() {
            if p[2].abs() > 0.1 {
                continue;
            }
            let q = cv * Point3::new(p[0], p[1], p[2]);
            if q.z <= 0.0 {
                continue;
            }
            let (u, v) = k.project(&q.coords);
            let (u, v) = (u.round(), v.round());
            if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
                continue;
            }
            let gv = g.get(u as usize, v as usize) as f64;
            rel.push(if gv > 0.0 { (gv - q.z).abs() / q.z } else { 1.0 });
            let (un, vn) = cam.intrinsics.project(&q.coords);
            rel_native.push((form.at(un, vn) - q.z).abs() / q.z);
        }
    }
    let m = median(rel.clone());
    let m_native = median(rel_native);
    println!(
        "road agreement CAMERA_01: {} ground returns, median |G − z|/z = {:.2}% (320x192 pixel), {:.2}% (exact native ray)",
        rel.len(),
        m * 100.0,
        m_native * 100.0
    );
    assert!(rel.len() > 500, "{}", rel.len());
    assert!(m < 0.05, "median relative difference {m}");
}

#[test]
fn missing_files_are_reported_when_requested() {
    let s = scene();
    let smp = &s.samples[0];
    let err = smp.image_path("CAMERA_05").unwrap_err();
    assert!(matches!(err, DdadError::MissingFile { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("rgb/CAMERA_05/15569195938415230.jpg") && msg.contains("not found") && msg.contains(SCENE),
        "{msg}"
    );
    let msg = smp.image_path("CAMERA_09").unwrap_err().to_string();
    assert!(msg.contains("CAMERA_09") && msg.contains("CAMERA_01, CAMERA_05, CAMERA_06"), "{msg}");
    let msg = s.camera("CAMERA_09").unwrap_err().to_string();
    assert!(msg.contains("CAMERA_09") && msg.contains(CALIB), "{msg}");

    let mut gone = smp.clone();
    gone.lidar_path = gone.lidar_path.with_file_name("0.npz");
    let msg = gone.lidar_points_vehicle().unwrap_err().to_string();
    assert!(msg.contains("LIDAR/0.npz") && msg.contains("not found"), "{msg}");
    let msg = read_lidar_npz(&gone.lidar_path).unwrap_err().to_string();
    assert!(msg.contains("LIDAR/0.npz"), "{msg}");
}

// ------------------------------------------------------------------------------------------------
// Malformed inputs, in a copy of the scene in a temp dir

struct Copy {
    _dir: tempfile::TempDir,
    scene: PathBuf,
    calib: PathBuf,
    scene_json: Value,
    calib_json: Value,
}

fn copy_scene() -> Copy {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join(SCENE);
    let calib = dir.path().join(CALIB);
    std::fs::create_dir_all(calib.parent().unwrap()).unwrap();
    std::fs::copy(root().join(SCENE), &scene).unwrap();
    std::fs::copy(root().join(CALIB), &calib).unwrap();
    let scene_json = serde_json::from_slice(&std::fs::read(&scene).unwrap()).unwrap();
    let calib_json = serde_json::from_slice(&std::fs::read(&calib).unwrap()).unwrap();
    Copy { _dir: dir, scene, calib, scene_json, calib_json }
}

fn write(path: &Path, v: &Value) {
    std::fs::write(path, serde_json::to_vec_pretty(v).unwrap()).unwrap();
}

fn scene_err(c: &Copy, edit: impl FnOnce(&mut Value)) -> String {
    let mut v = c.scene_json.clone();
    edit(&mut v);
    write(&c.scene, &v);
    let msg = DdadScene::load(&c.scene).unwrap_err().to_string();
    assert!(msg.contains(&c.scene.display().to_string()), "file not named: {msg}");
    msg
}

fn calib_err(c: &Copy, edit: impl FnOnce(&mut Value)) -> String {
    let mut v = c.calib_json.clone();
    edit(&mut v);
    write(&c.calib, &v);
    write(&c.scene, &c.scene_json);
    let msg = DdadScene::load(&c.scene).unwrap_err().to_string();
    assert!(msg.contains(&c.calib.display().to_string()), "file not named: {msg}");
    msg
}

#[test]
fn malformed_scene_json_names_file_and_key() {
    let c = copy_scene();
    // The unchanged copy loads.
    assert_eq!(DdadScene::load(&c.scene).unwrap().samples.len(), 3);

    let text = std::fs::read_to_string(root().join(SCENE)).unwrap();
    std::fs::write(&c.scene, &text[..text.len() / 2]).unwrap();
    let msg = DdadScene::load(&c.scene).unwrap_err().to_string();
    assert!(
        msg.contains(&c.scene.display().to_string()) && msg.contains("invalid JSON") && msg.contains("line"),
        "{msg}"
    );

    let msg = scene_err(&c, |v| {
        v["samples"][1].as_object_mut().unwrap().remove("calibration_key");
    });
    assert!(msg.contains("`samples[1].calibration_key`: missing"), "{msg}");
    let msg = scene_err(&c, |v| {
        v.as_object_mut().unwrap().remove("samples");
    });
    assert!(msg.contains("`samples`: missing"), "{msg}");
    let msg = scene_err(&c, |v| v["data"][1]["datum"]["image"]["width"] = Value::from("1936"));
    assert!(msg.contains("`data[1].datum.image.width`: expected a non-negative integer, got \"1936\""), "{msg}");
    let msg = scene_err(&c, |v| v["data"][2]["datum"]["image"]["pose"]["rotation"]["qw"] = Value::from("x"));
    assert!(msg.contains("`data[2].datum.image.pose.rotation.qw`: expected a finite number"), "{msg}");
    let msg = scene_err(&c, |v| v["data"][0]["datum"]["point_cloud"]["pose"]["rotation"]["qw"] = Value::from(3.0));
    assert!(msg.contains("`data[0].datum.point_cloud.pose.rotation`") && msg.contains("norm"), "{msg}");
    let msg = scene_err(&c, |v| v["samples"][2]["datum_keys"][3] = Value::from("nope"));
    assert!(msg.contains("`samples[2].datum_keys[3]`: no datum in `data` has key \"nope\""), "{msg}");
    let msg = scene_err(&c, |v| v["samples"] = Value::from(7));
    assert!(msg.contains("`samples`: expected an array, got 7"), "{msg}");
    let msg = scene_err(&c, |v| v["data"][4]["datum"]["point_cloud"]["filename"] = Value::from("../../../etc/passwd"));
    assert!(msg.contains("`data[4].datum.point_cloud.filename`") && msg.contains("relative path"), "{msg}");
    let msg =
        scene_err(&c, |v| v["data"][0]["datum"]["point_cloud"]["point_format"] = serde_json::json!(["Y", "X", "Z"]));
    assert!(msg.contains("`data[0].datum.point_cloud.point_format`"), "{msg}");
    let msg = scene_err(&c, |v| v["data"][5]["datum"]["image"]["height"] = Value::from(1200));
    assert!(msg.contains("CAMERA_01 image is 1936x1200") && msg.contains("data[1]"), "{msg}");
    let msg = scene_err(&c, |v| v["samples"][0]["calibration_key"] = Value::from("0000"));
    assert!(msg.contains("calibration/0000.json") && msg.contains("not found"), "{msg}");
    let msg = scene_err(&c, |v| v["samples"][2]["calibration_key"] = Value::from("0000"));
    assert!(msg.contains("`samples[2].calibration_key`") && msg.contains("one calibration per scene"), "{msg}");
    let msg = scene_err(&c, |v| {
        v["samples"][1]["datum_keys"].as_array_mut().unwrap().remove(0);
    });
    assert!(msg.contains("`samples[1].datum_keys`: no point_cloud datum"), "{msg}");
}

#[test]
fn malformed_calibration_and_index_name_file_and_key() {
    let c = copy_scene();
    let msg = calib_err(&c, |v| v["intrinsics"][1]["fx"] = Value::from("2167"));
    assert!(msg.contains("`intrinsics[1].fx`: expected a finite number, got \"2167\""), "{msg}");
    let msg = calib_err(&c, |v| v["intrinsics"][2]["fx"] = Value::from(-1.0));
    assert!(msg.contains("`intrinsics[2]`") && msg.contains("fx must be"), "{msg}");
    let msg = calib_err(&c, |v| {
        v.as_object_mut().unwrap().remove("extrinsics");
    });
    assert!(msg.contains("`extrinsics`: missing"), "{msg}");
    let msg = calib_err(&c, |v| {
        v["names"].as_array_mut().unwrap().pop();
    });
    assert!(msg.contains("`names`") && msg.contains("parallel"), "{msg}");
    let msg = calib_err(&c, |v| v["names"][3] = Value::from("CAMERA_07"));
    assert!(msg.contains("`names`") && msg.contains("\"CAMERA_06\""), "{msg}");
    let msg = calib_err(&c, |v| v["extrinsics"][1]["translation"] = Value::from(true));
    assert!(msg.contains("`extrinsics[1].translation`: expected an object, got true"), "{msg}");
    let msg = calib_err(&c, |v| v["intrinsics"][1]["skew"] = Value::from(3.0));
    assert!(msg.contains("`intrinsics[1].skew`"), "{msg}");
    // Camera below the ground: the prior refuses it.
    let mut v = c.calib_json.clone();
    v["extrinsics"][1]["translation"]["z"] = Value::from(-1.0);
    write(&c.calib, &v);
    let s = DdadScene::load(&c.scene).unwrap();
    let msg = ground_plane(&s.cameras["CAMERA_01"]).unwrap_err().to_string();
    assert!(msg.contains("CAMERA_01") && msg.contains("height_m"), "{msg}");

    // Dataset index.
    let index = c._dir.path().join("scene_dataset_v1.0.json");
    std::fs::write(&index, r#"{"scene_splits": {"0": {"filenames": ["a.json", 3]}}}"#).unwrap();
    let msg = DdadDataset::open(c._dir.path()).unwrap_err().to_string();
    assert!(
        msg.contains("scene_dataset_v1.0.json")
            && msg.contains("`scene_splits.0.filenames[1]`: expected a string, got 3"),
        "{msg}"
    );
    std::fs::write(&index, r#"{"scene_split": {}}"#).unwrap();
    let msg = DdadDataset::open(c._dir.path()).unwrap_err().to_string();
    assert!(msg.contains("`scene_splits`: missing"), "{msg}");
    std::fs::write(&index, r#"{"scene_splits": {"0": {"filenames": ["/etc/passwd"]}}}"#).unwrap();
    let msg = DdadDataset::open(c._dir.path()).unwrap_err().to_string();
    assert!(msg.contains("relative path"), "{msg}");
    std::fs::write(&index, format!(r#"{{"scene_splits": {{"0": {{"filenames": ["{SCENE}"]}}}}}}"#)).unwrap();
    let ds = DdadDataset::open_strict(c._dir.path()).unwrap();
    assert!(ds.missing.is_empty() && ds.missing_warning().is_none());
}

#[test]
fn malformed_npz_names_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let npz = |name: &str, members: &[(&str, Vec<u8>)]| {
        let p = dir.path().join(name);
        let mut z = zip::ZipWriter::new(std::fs::File::create(&p).unwrap());
        for (m, bytes) in members {
            z.start_file(*m, zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Deflated))
                .unwrap();
            std::io::Write::write_all(&mut z, bytes).unwrap();
        }
        z.finish().unwrap();
        p
    };
    // A float32 N×4 sweep is read too.
    let ok = npz("ok.npz", &[("data.npy", encode_npy_f32(&[2, 4], &[1., 2., 3., 9., 4., 5., 6., 9.]))]);
    assert_eq!(read_lidar_npz(&ok).unwrap(), vec![[1., 2., 3.], [4., 5., 6.]]);

    let p = npz("other.npz", &[("points.npy", encode_npy_f32(&[1, 4], &[0.; 4]))]);
    let msg = read_lidar_npz(&p).unwrap_err().to_string();
    assert!(msg.contains("other.npz") && msg.contains("no array \"data\" (has: points)"), "{msg}");
    let p = npz("flat.npz", &[("data.npy", encode_npy_f32(&[8], &[0.; 8]))]);
    let msg = read_lidar_npz(&p).unwrap_err().to_string();
    assert!(msg.contains("flat.npz") && msg.contains("shape (N, 4)") && msg.contains("[8]"), "{msg}");
    let p = npz("junk.npz", &[("data.npy", b"not numpy".to_vec())]);
    let msg = read_lidar_npz(&p).unwrap_err().to_string();
    assert!(msg.contains("junk.npz:data.npy") && msg.contains("not a .npy"), "{msg}");
    let p = dir.path().join("text.npz");
    std::fs::write(&p, "hello").unwrap();
    let msg = read_lidar_npz(&p).unwrap_err().to_string();
    assert!(msg.contains("text.npz") && msg.contains("zip"), "{msg}");
    // A truncated real sweep.
    let real = std::fs::read(scene().samples[0].lidar_path.clone()).unwrap();
    let p = dir.path().join("cut.npz");
    std::fs::write(&p, &real[..real.len() / 2]).unwrap();
    let msg = read_lidar_npz(&p).unwrap_err().to_string();
    assert!(msg.contains("cut.npz"), "{msg}");
}

/// Truncating or corrupting the scene and calibration JSON at many points never panics and
/// always gives an error naming a file.
#[test]
fn corrupted_json_never_panics() {
    let c = copy_scene();
    let scene_text = std::fs::read(root().join(SCENE)).unwrap();
    let calib_text = std::fs::read(root().join(CALIB)).unwrap();
    for (target, text, other, other_text) in
        [(&c.scene, &scene_text, &c.calib, &calib_text), (&c.calib, &calib_text, &c.scene, &scene_text)]
    {
        std::fs::write(other, other_text).unwrap();
        for cut in (0..text.len()).step_by(97) {
            std::fs::write(target, &text[..cut]).unwrap();
            let msg = DdadScene::load(&c.scene).unwrap_err().to_string();
            assert!(msg.contains(&target.display().to_string()), "{msg}");
        }
        // Swap digits for letters one at a time: invalid JSON or a wrong value, never a panic.
        for i in (0..text.len()).filter(|&i| text[i].is_ascii_digit()).step_by(13) {
            let mut t = text.clone();
            t[i] = b'z';
            std::fs::write(target, &t).unwrap();
            let _ = DdadScene::load(&c.scene);
        }
        std::fs::write(target, text).unwrap();
    }
}
