//! groco's lens undistortion (geometry/distortion.rs) against OpenCV 4.x, on the fixtures of
//! `tools/ref/undistort_ref.py` (tests/fixtures/undistort/: 96×64 textured distorted images of a
//! plumb_bob and an equidistant lens, OpenCV's undistorted images, new K and undistortPoints, and
//! new K of five full-size cameras).
//!
//! Measured with OpenCV 4.14.0 (the numbers each test prints):
//! - undistortPoints (OpenCV converged with tight criteria): ≤ 5e-13 apart (normalised); asserted < 1e-6.
//! - undistorted images, resampled to OpenCV's own new K (so that only the resampling is
//!   compared): 100 % of the channel values within ±2 grey levels (max |Δ| 1) more than 2 pixels
//!   from the border, for both models; asserted ≥ 99 %. OpenCV's remap rounds the source position
//!   to 1/32 pixel and its weights to 1/32768, groco samples exactly.
//! - new K, plumb_bob vs getOptimalNewCameraMatrix(alpha = 0), asserted < 0.5 px in fx, fy, cx,
//!   cy: ≤ 0.002 px on the 96×64 fixture, 0.18 px (fx, 1280×720 barrel), 0.29 px (fy, OpenCV's
//!   640×480 sample), 0.000 px (pincushion). OpenCV takes the inner rectangle from 9 points a
//!   side (corners skipped) undistorted with 5 fixed-point iterations; groco from every border
//!   pixel with the converged inverse, so the residue is OpenCV's sampling and non-convergence.
//! - new K, equidistant vs fisheye.estimateNewCameraMatrixForUndistortRectify(balance = 0),
//!   asserted within 1 % in fx, fy and 1 % of the image size in cx, cy: 96×64 fixture fx, fy
//!   +0.09 px (0.25 %), cx 0.67 px, cy 0.21 px; 1280×720 wide-angle fx, fy −0.75 px (0.14 %),
//!   cx 0.46 px, cy 0.16 px. Both centre the view on the mean of the 4 undistorted mid-edge
//!   points and take the smallest focal length at K's aspect ratio whose view stays inside; OpenCV
//!   samples those points at `(W/2, 0)`, `(W, H/2)`, … and fits `W/2` pixels a side, groco at
//!   `((W−1)/2, 0)`, `(W−1, (H−1)/2)`, … with `(W−1)/2` (pixel centres at integers) and bounds the
//!   view by the whole undistorted border. Where one of OpenCV's points lies 90° or more
//!   off-axis (the 848×800 T265-like lens) its estimate rests on undistortPoints' failure value
//!   `(−1e6, −1e6)` (fx 47.4 against groco's 28.8) and is not compared; there, as everywhere,
//!   groco's view is checked to be all-valid and to touch the border (within 2e-4 px).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use groco_core::geometry::{Distortion, Intrinsics, LensCamera, Rgb8, Undistorter};
use groco_core::io::image::read_image_rgb8;

#[derive(serde::Deserialize)]
struct Reference {
    opencv_version: String,
    width: usize,
    height: usize,
    images: BTreeMap<String, ImageCase>,
    new_k_cases: Vec<KCase>,
}

#[derive(serde::Deserialize)]
#[allow(non_snake_case)]
struct ImageCase {
    K: [[f64; 3]; 3],
    D: Vec<f64>,
    new_K: [[f64; 3]; 3],
    points_px: Vec<[f64; 2]>,
    undistorted_normalised: Vec<[f64; 2]>,
}

#[derive(serde::Deserialize)]
#[allow(non_snake_case)]
struct KCase {
    model: String,
    what: String,
    width: usize,
    height: usize,
    K: [[f64; 3]; 3],
    D: Vec<f64>,
    new_K: [[f64; 3]; 3],
}

/// plumb_bob new K: |Δ| in fx, fy, cx, cy (pixels).
const PLUMB_BOB_TOL_PX: f64 = 0.5;
/// Equidistant new K: relative |Δ| in fx, fy, and |Δ| in cx, cy as a share of the image size.
const FISHEYE_TOL_F: f64 = 0.01;
const FISHEYE_TOL_C: f64 = 0.01;

/// Model, description, width, height, K, D, OpenCV's new K.
type Case = (String, String, usize, usize, [[f64; 3]; 3], Vec<f64>, [[f64; 3]; 3]);

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/undistort")
}

fn reference() -> Reference {
    serde_json::from_str(&std::fs::read_to_string(dir().join("reference.json")).unwrap()).unwrap()
}

fn intrinsics(k: &[[f64; 3]; 3], width: usize, height: usize) -> Intrinsics {
    Intrinsics::new(k[0][0], k[1][1], k[0][2], k[1][2], width, height).unwrap()
}

fn lens(model: &str, k: &[[f64; 3]; 3], d: &[f64], width: usize, height: usize) -> LensCamera {
    LensCamera::new(intrinsics(k, width, height), Distortion::from_model(model, d).unwrap()).unwrap()
}

/// |ours − OpenCV's| for fx, fy, cx, cy.
fn k_diff(ours: &Intrinsics, theirs: &Intrinsics) -> [f64; 4] {
    [ours.fx - theirs.fx, ours.fy - theirs.fy, ours.cx - theirs.cx, ours.cy - theirs.cy].map(f64::abs)
}

/// Largest distance (pixels) of an output pixel's source position outside the source image.
fn worst_outside(u: &Undistorter, width: usize, height: usize) -> f64 {
    let k = u.intrinsics();
    let mut worst = f64::NEG_INFINITY;
    for v in 0..k.height {
        for x in 0..k.width {
            let (sx, sy) = u.source_position(x, v).unwrap();
            worst = worst.max(-sx).max(sx - (width - 1) as f64).max(-sy).max(sy - (height - 1) as f64);
        }
    }
    worst
}

#[test]
fn new_intrinsics_match_opencv() {
    let r = reference();
    println!("OpenCV {}", r.opencv_version);
    let mut cases: Vec<Case> = r
        .images
        .iter()
        .map(|(m, c)| {
            (m.clone(), format!("{m} {}x{} fixture", r.width, r.height), r.width, r.height, c.K, c.D.clone(), c.new_K)
        })
        .collect();
    cases.extend(
        r.new_k_cases.iter().map(|c| (c.model.clone(), c.what.clone(), c.width, c.height, c.K, c.D.clone(), c.new_K)),
    );
    let mut failures = vec![];
    for (model, what, w, h, k, d, new_k) in cases {
        let l = lens(&model, &k, &d, w, h);
        let u = Undistorter::new(&l).unwrap_or_else(|e| panic!("{what}: {e}"));
        let (ours, theirs) = (*u.intrinsics(), intrinsics(&new_k, w, h));
        let diff = k_diff(&ours, &theirs);
        let outside = worst_outside(&u, w, h);
        println!(
            "{what}: ours fx {:.3} fy {:.3} cx {:.3} cy {:.3}, OpenCV {:.3} {:.3} {:.3} {:.3}, |Δ| {:.3?} px; \
             source positions at most {outside:.2e} px outside",
            ours.fx, ours.fy, ours.cx, ours.cy, theirs.fx, theirs.fy, theirs.cx, theirs.cy, diff
        );
        // All-valid (to f32 map precision), and tight: the view touches the border.
        if !(outside < 1e-3 && outside > -0.05) {
            failures.push(format!("{what}: source positions {outside} px outside"));
        }
        let ok = if model == "plumb_bob" {
            diff.iter().all(|d| *d < PLUMB_BOB_TOL_PX)
        } else if beyond_90(&l) {
            true // OpenCV's estimate is not defined there
        } else {
            diff[0] / theirs.fx < FISHEYE_TOL_F
                && diff[1] / theirs.fy < FISHEYE_TOL_F
                && diff[2] < FISHEYE_TOL_C * w as f64
                && diff[3] < FISHEYE_TOL_C * h as f64
        };
        if !ok {
            failures.push(format!("{what}: |Δ| {diff:?}"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Whether one of OpenCV's fisheye sample points `(W/2, 0)`, `(W, H/2)`, `(W/2, H)`, `(0, H/2)`
/// is 90° or more off-axis.
fn beyond_90(l: &LensCamera) -> bool {
    let k = &l.intrinsics;
    let (w, h) = (k.width as f64, k.height as f64);
    [(w / 2.0, 0.0), (w, h / 2.0), (w / 2.0, h), (0.0, h / 2.0)]
        .iter()
        .any(|&(u, v)| l.distortion.undistort((u - k.cx) / k.fx, (v - k.cy) / k.fy).is_none())
}

#[test]
fn undistort_points_match_opencv() {
    let r = reference();
    for (model, c) in &r.images {
        let l = lens(model, &c.K, &c.D, r.width, r.height);
        let mut worst = 0f64;
        for (p, want) in c.points_px.iter().zip(&c.undistorted_normalised) {
            let (xd, yd) = ((p[0] - c.K[0][2]) / c.K[0][0], (p[1] - c.K[1][2]) / c.K[1][1]);
            let (x, y) = l.distortion.undistort(xd, yd).unwrap_or_else(|| panic!("{model}: {p:?}"));
            worst = worst.max((x - want[0]).abs()).max((y - want[1]).abs());
        }
        println!("{model}: undistortPoints max |Δ| = {worst:.2e} (normalised)");
        assert!(worst < 1e-6, "{model}: {worst}");
    }
}

#[test]
fn undistorted_images_match_opencv() {
    let r = reference();
    for (model, c) in &r.images {
        let l = lens(model, &c.K, &c.D, r.width, r.height);
        let distorted = read_image_rgb8(&dir().join(format!("{model}_distorted.png"))).unwrap();
        let opencv = read_image_rgb8(&dir().join(format!("{model}_opencv.png"))).unwrap();
        let u = Undistorter::with_intrinsics(&l, intrinsics(&c.new_K, r.width, r.height)).unwrap();
        let ours = u.apply(&distorted).unwrap();
        let (within, total, max) = compare_inside(&ours, &opencv, 2);
        let share = within as f64 / total as f64;
        println!("{model}: {within} of {total} values ({:.3} %) within ±2 grey levels, max |Δ| {max}", 100.0 * share);
        assert!(share >= 0.99, "{model}: {share}");
    }
}

/// Channel values within ±2 of each other, their count and the largest difference, more than
/// `border` pixels from the image edge.
fn compare_inside(a: &Rgb8, b: &Rgb8, border: usize) -> (usize, usize, u8) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let (mut within, mut total, mut max) = (0, 0, 0u8);
    for v in border..a.height - border {
        for i in (v * a.width + border) * 3..(v * a.width + a.width - border) * 3 {
            let d = a.data[i].abs_diff(b.data[i]);
            within += usize::from(d <= 2);
            total += 1;
            max = max.max(d);
        }
    }
    (within, total, max)
}
