//! [`KittiDataset`]: split lines of a KITTI-layout tree → augmented, network-size [`Sample`]s.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::augment::JitterParams;
use super::options::{ColorJitter, DatasetOptions, GroundSource, GtSource, TauSetting};
use super::DatasetError;
use crate::geometry::camera_file::CameraFile;
use crate::geometry::depth_map::nearest_source;
use crate::geometry::ground::{GroundOptions, GROCO_GROUND_OFFSET_BELOW_LIDAR_M};
use crate::geometry::rotation::RotationWarp;
use crate::geometry::Rgb8;
use crate::geometry::{Camera, ImageF32, Intrinsics, Rotation};
use crate::io::image::{read_image_rgb8, resize_rgb8_antialiased};
use crate::io::png::{read_depth_png, read_grey8_png};
use crate::kitti::calib::KittiCalib;
use crate::kitti::gt::{velodyne_depth_map, DepthSource, GtMode};
use crate::kitti::{
    benchmark_gt_path, class_map_path, depth_gt_path, neighbours, read_velodyne, velodyne_path, CalibCache, SplitLine,
    GROUND_CLASS_IDS,
};
use crate::DepthMap;

/// How many missing files an open error lists.
const MISSING_LISTED: usize = 10;

/// The frame files and GT file of one split line.
type FilesOfLine = (Vec<PathBuf>, Option<PathBuf>);

/// One training / evaluation example at network resolution.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Position in the dataset.
    pub index: usize,
    pub line: SplitLine,
    /// Per frame offset (in `frame_offsets` order): the un-jittered frame (flipped / rotated like
    /// the sample), 3×H×W in `[0, 1]`. The losses use these.
    pub images: Vec<ImageF32>,
    /// The colour-jittered copies that feed the networks (equal to `images` when no jitter was drawn).
    pub images_aug: Vec<ImageF32>,
    /// Ground prior G, H×W metres, 0 = no ground, zeroed beyond `max_ground_depth_m`; computed in
    /// the unflipped geometry and mirrored when `flipped`.
    pub ground_m: Vec<f32>,
    /// Network-size intrinsics of `images` (after rotation crop/resize and flip, per `pixel_alignment`).
    pub intrinsics: Intrinsics,
    pub tau: f64,
    /// Height of the camera centre above the ground plane, metres.
    pub camera_height_m: f64,
    pub flipped: bool,
    /// The drawn rotation (identity without rotation augmentation).
    pub rotation: Rotation,
    /// Ground truth at native resolution (rotated and cropped through `RotationWarp::warp_depth`
    /// when the rotation path is used, mirrored when flipped), if requested.
    pub gt_depth_m: Option<DepthMap>,
    /// The true ground at network size, H×W, 1 = ground (class map, nearest pixel centre),
    /// mirrored when flipped; see `DatasetOptions::ground_mask`.
    pub ground_mask: Option<Vec<u8>>,
}

/// A camera of the dataset: one per (date, calibration camera, drive with its own camera.toml).
#[derive(Debug)]
struct CameraInfo {
    calib: Arc<KittiCalib>,
    cam: usize,
    camera: Camera,
    /// The unrotated, unflipped prior at network size (the same for every sample of the camera).
    ground_plain: Vec<f32>,
}

#[derive(Debug)]
struct Entry {
    line: SplitLine,
    frames: Vec<PathBuf>,
    camera: usize,
    gt_path: Option<PathBuf>,
    /// The class map of the target frame, when ground masks are asked for and it exists.
    class_path: Option<PathBuf>,
}

/// Decoded, resized un-augmented frames kept in memory, up to a byte budget.
#[derive(Debug, Default)]
struct ImageCache {
    inner: Mutex<(HashMap<PathBuf, Arc<Rgb8>>, usize)>,
    budget_bytes: usize,
}

impl ImageCache {
    fn get(&self, path: &Path) -> Option<Arc<Rgb8>> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner()).0.get(path).cloned()
    }

    fn insert(&self, path: &Path, img: &Arc<Rgb8>) {
        let mut guard = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let (map, bytes) = &mut *guard;
        let size = img.data.len();
        if *bytes + size <= self.budget_bytes && !map.contains_key(path) {
            map.insert(path.to_path_buf(), Arc::clone(img));
            *bytes += size;
        }
    }

    fn stats(&self) -> (usize, usize) {
        let guard = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        (guard.0.len(), guard.1)
    }
}

/// A KITTI raw split (Monodepth2 layout, docs/training.md) ready to produce samples; cheap to share
/// between loader threads (`Arc<KittiDataset>`), every method takes `&self`.
#[derive(Debug)]
pub struct KittiDataset {
    root: PathBuf,
    opts: DatasetOptions,
    entries: Vec<Entry>,
    cameras: Vec<CameraInfo>,
    cache: ImageCache,
}

impl KittiDataset {
    /// Opens the split `lines` under `root`: validates the options, loads each date's calibration
    /// and each drive's `camera.toml` once, and checks that every frame (target and neighbours)
    /// and GT file exists, listing the first missing ones with their split lines.
    pub fn open(root: &Path, lines: Vec<SplitLine>, opts: DatasetOptions) -> Result<Self, DatasetError> {
        opts.validate().map_err(DatasetError::Options)?;
        let offsets: Vec<i64> = opts.frame_offsets.iter().map(|&o| o as i64).collect();

        // Files first (in parallel: a stat per frame), so a missing frame is reported up front.
        let checked: Vec<Result<FilesOfLine, String>> = lines
            .par_iter()
            .map(|line| {
                let frames = neighbours(root, line, &offsets).map_err(|e| e.to_string())?;
                let gt_path = match opts.gt {
                    GtSource::None => None,
                    GtSource::Dense => Some(match &opts.gt_dir {
                        Some(dir) => benchmark_gt_path(dir, line),
                        None => depth_gt_path(root, line),
                    }),
                    GtSource::Velodyne => Some(velodyne_path(root, &line.drive, line.frame)),
                };
                if let Some(p) = &gt_path {
                    if !p.is_file() {
                        return Err(format!("split {line}: ground truth {} is missing", p.display()));
                    }
                }
                Ok((frames, gt_path))
            })
            .collect();
        let missing: Vec<&String> = checked.iter().filter_map(|r| r.as_ref().err()).collect();
        if !missing.is_empty() {
            let listing = missing.iter().take(MISSING_LISTED).map(|m| format!("\n  {m}")).collect::<String>();
            return Err(DatasetError::MissingFiles { count: missing.len(), total: lines.len(), listing });
        }

        let calibs = CalibCache::new();
        let fixed_plane = match &opts.ground {
            GroundSource::Camera { path } => Some(CameraFile::read_pinhole(path)?.ground_plane()),
            _ => None,
        };
        // Per drive: its camera.toml (path and contents), if it has one.
        let mut drive_files: HashMap<String, Option<(PathBuf, CameraFile)>> = HashMap::new();
        let mut camera_of: HashMap<(String, usize, String), usize> = HashMap::new();
        let mut cameras: Vec<CameraInfo> = Vec::new();
        let mut entries = Vec::with_capacity(lines.len());
        for (line, files) in lines.into_iter().zip(checked) {
            let (frames, gt_path) = files.expect("checked above");
            let cam = if opts.side_uses_own_calib { line.cam_index() } else { 2 };
            // The drive-specific plane, if this source uses one.
            let drive_file = match &opts.ground {
                GroundSource::Auto => {
                    if !drive_files.contains_key(&line.drive) {
                        let p = root.join(&line.drive).join("camera.toml");
                        let file = if p.is_file() { Some((p.clone(), CameraFile::read_pinhole(&p)?)) } else { None };
                        drive_files.insert(line.drive.clone(), file);
                    }
                    drive_files[&line.drive].as_ref()
                }
                _ => None,
            };
            let drive_plane = drive_file.map(|(_, f)| f.ground_plane());
            let key =
                (line.date().to_string(), cam, if drive_plane.is_some() { line.drive.clone() } else { String::new() });
            let camera = match camera_of.get(&key) {
                Some(&c) => c,
                None => {
                    let calib = calibs.for_line(root, &line)?;
                    if let Some((path, file)) = drive_file {
                        check_camera_file_matches_calib(path, file, &calib)?;
                    }
                    let fallback = calib.image_size.get(2).copied().flatten();
                    let size = calib.image_size(cam, fallback)?;
                    let camera = match (&opts.ground, drive_plane.or(fixed_plane)) {
                        (_, Some(plane)) => Camera::with_plane(calib.intrinsics(cam, size)?, plane),
                        (GroundSource::Groco { offset_below_lidar_m }, None) => {
                            calib.camera(cam, size, *offset_below_lidar_m)?
                        }
                        (_, None) => calib.camera(cam, size, GROCO_GROUND_OFFSET_BELOW_LIDAR_M)?,
                    };
                    let ground_plain = camera
                        .ground_prior_at(opts.width, opts.height, opts.pixel_alignment, Some(opts.max_ground_depth_m))
                        .data_m;
                    cameras.push(CameraInfo { calib, cam, camera, ground_plain });
                    camera_of.insert(key, cameras.len() - 1);
                    cameras.len() - 1
                }
            };
            let class_path = Some(class_map_path(root, &line)).filter(|p| opts.ground_mask && p.is_file());
            entries.push(Entry { line, frames, camera, gt_path, class_path });
        }
        let budget_bytes = if opts.cache_images { opts.cache_max_mib.saturating_mul(1 << 20) } else { 0 };
        Ok(Self {
            root: root.to_path_buf(),
            opts,
            entries,
            cameras,
            cache: ImageCache { inner: Mutex::default(), budget_bytes },
        })
    }

    /// Number of samples (split lines).
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn options(&self) -> &DatasetOptions {
        &self.opts
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The split line of sample `index`.
    pub fn line(&self, index: usize) -> Option<&SplitLine> {
        self.entries.get(index).map(|e| &e.line)
    }

    /// The frame files of sample `index`, in `frame_offsets` order.
    pub fn frame_paths(&self, index: usize) -> Option<&[PathBuf]> {
        self.entries.get(index).map(|e| &e.frames[..])
    }

    /// The camera of sample `index` (native intrinsics and ground model, no augmentation).
    pub fn camera(&self, index: usize) -> Option<&Camera> {
        self.entries.get(index).map(|e| &self.cameras[e.camera].camera)
    }

    /// Frames held by the image cache and their bytes.
    pub fn cache_stats(&self) -> (usize, usize) {
        self.cache.stats()
    }

    /// Sample `index` with the augmentations drawn from `seed` (ChaCha8): the same `(index, seed)`
    /// gives the same sample bit for bit, on any thread, cached or not.
    pub fn get(&self, index: usize, seed: u64) -> Result<Sample, DatasetError> {
        let entry = self.entries.get(index).ok_or(DatasetError::IndexOutOfRange { index, len: self.len() })?;
        let cam = &self.cameras[entry.camera];
        let opts = &self.opts;
        let (w, h) = (opts.width, opts.height);

        // A fixed sequence of draws, whatever is enabled: flip, jitter (apply, order, 4 factors),
        // rotation (axis, amplitude).
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let u_flip: f64 = rng.gen();
        let jitter = opts.jitter.unwrap_or(ColorJitter { prob: 0.0, ..ColorJitter::default() }).draw(&mut rng);
        let (u_axis, u_amp): (f64, f64) = (rng.gen(), rng.gen());
        let flipped = opts.train && u_flip < opts.flip_prob;
        let jitter: Option<JitterParams> = jitter.filter(|_| opts.train);

        // With rotation augmentation every sample takes the warp path, even a zero rotation
        // (which still crops to the output aspect ratio), as GroCo does.
        let drawn = opts.sample_rotation(u_axis, u_amp);
        let rotation = drawn.unwrap_or_default();
        let rotation_err =
            |source| DatasetError::Rotation { line: entry.line.to_string(), rotation, source: Box::new(source) };
        let warp = match drawn {
            Some(r) => Some(RotationWarp::new(&cam.camera.intrinsics, r, w, h).map_err(rotation_err)?),
            None => None,
        };

        let mut images = Vec::with_capacity(entry.frames.len());
        for path in &entry.frames {
            let rgb = match &warp {
                Some(warp) => {
                    let native = self.read_native(path, &cam.camera.intrinsics, &entry.line)?;
                    let data = warp.warp_image_rgb(&native.data, native.width, native.height).map_err(rotation_err)?;
                    Arc::new(Rgb8 { width: w, height: h, data })
                }
                None => self.read_resized(path, &cam.camera.intrinsics, &entry.line)?,
            };
            let img = ImageF32::from_rgb8(&rgb);
            images.push(if flipped { img.flipped_horizontally() } else { img });
        }
        let images_aug = match &jitter {
            Some(p) => images
                .iter()
                .map(|img| {
                    let mut a = img.clone();
                    p.apply(&mut a);
                    a
                })
                .collect(),
            None => images.clone(),
        };

        let (k_unflipped, ground_m) = match &warp {
            Some(warp) => {
                // Analytic prior of the rotated camera at the output intrinsics (never a warped G).
                let ground_opts = GroundOptions { max_depth_m: Some(opts.max_ground_depth_m), flip: flipped };
                let g = cam.camera.ground_prior(&warp.k_out, &warp.rotation, &ground_opts);
                (warp.k_out, g.data_m)
            }
            None => {
                let k_net = cam.camera.intrinsics_at(w, h, opts.pixel_alignment);
                let g = if flipped {
                    DepthMap::from_vec(w, h, cam.ground_plain.clone()).flipped_horizontally().data_m
                } else {
                    cam.ground_plain.clone()
                };
                (k_net, g)
            }
        };
        let intrinsics = if flipped { k_unflipped.flipped(opts.pixel_alignment) } else { k_unflipped };
        let camera_height_m = cam.camera.height_m();
        let tau = match opts.tau {
            TauSetting::Rule { pathway_width_m } => cam.camera.tau(pathway_width_m, w, h),
            TauSetting::Fixed(t) => t,
        };

        let gt_depth_m = match &entry.gt_path {
            None => None,
            Some(p) => {
                let gt = self.read_gt(p, cam, &entry.line)?;
                let gt = match &warp {
                    Some(warp) => warp.warp_depth(&gt).map_err(rotation_err)?,
                    None => gt,
                };
                Some(if flipped { gt.flipped_horizontally() } else { gt })
            }
        };

        let ground_mask = match (&entry.class_path, &warp) {
            (Some(p), None) => {
                let mask = self.read_ground_mask(p, &cam.camera.intrinsics, &entry.line)?;
                Some(if flipped { mirror_rows(mask, w) } else { mask })
            }
            _ => None,
        };

        Ok(Sample {
            index,
            line: entry.line.clone(),
            images,
            images_aug,
            ground_m,
            intrinsics,
            tau,
            camera_height_m,
            flipped,
            rotation,
            gt_depth_m,
            ground_mask,
        })
    }

    /// The ground mask of a class map at the network size: each network pixel takes the class of
    /// the native pixel under its centre.
    fn read_ground_mask(&self, path: &Path, k_native: &Intrinsics, line: &SplitLine) -> Result<Vec<u8>, DatasetError> {
        let (width, height, classes) = read_grey8_png(path)?;
        let (nw, nh) = (k_native.width, k_native.height);
        if (width, height) != (nw, nh) {
            return Err(DatasetError::ImageSize {
                path: path.to_path_buf(),
                line: line.to_string(),
                width,
                height,
                expected_width: nw,
                expected_height: nh,
            });
        }
        let (w, h) = (self.opts.width, self.opts.height);
        let mut mask = vec![0u8; w * h];
        for v in 0..h {
            let sv = nearest_source(v, h, nh);
            for u in 0..w {
                let su = nearest_source(u, w, nw);
                mask[v * w + u] = u8::from(GROUND_CLASS_IDS.contains(&classes[sv * nw + su]));
            }
        }
        Ok(mask)
    }

    /// Decodes a frame and checks it has the calibration's native size.
    fn read_native(&self, path: &Path, k_native: &Intrinsics, line: &SplitLine) -> Result<Rgb8, DatasetError> {
        let img = read_image_rgb8(path)?;
        if (img.width, img.height) != (k_native.width, k_native.height) {
            return Err(DatasetError::ImageSize {
                path: path.to_path_buf(),
                line: line.to_string(),
                width: img.width,
                height: img.height,
                expected_width: k_native.width,
                expected_height: k_native.height,
            });
        }
        Ok(img)
    }

    /// The frame resized to the network size with PIL's antialiased bilinear filter (what
    /// GroCo's torchvision resize of a PIL image does), through the cache.
    fn read_resized(&self, path: &Path, k_native: &Intrinsics, line: &SplitLine) -> Result<Arc<Rgb8>, DatasetError> {
        if let Some(img) = self.cache.get(path) {
            return Ok(img);
        }
        let native = self.read_native(path, k_native, line)?;
        let img = Arc::new(resize_rgb8_antialiased(&native, self.opts.width, self.opts.height));
        if self.cache.budget_bytes > 0 {
            self.cache.insert(path, &img);
        }
        Ok(img)
    }

    fn read_gt(&self, path: &Path, cam: &CameraInfo, line: &SplitLine) -> Result<DepthMap, DatasetError> {
        let size = (cam.camera.intrinsics.width, cam.camera.intrinsics.height);
        let gt = match self.opts.gt {
            GtSource::Dense => read_depth_png(path)?,
            _ => {
                let points = read_velodyne(path)?;
                velodyne_depth_map(&cam.calib, &points, cam.cam, size, GtMode::Monodepth2, DepthSource::VelodyneX)?
            }
        };
        if (gt.width, gt.height) != size {
            return Err(DatasetError::ImageSize {
                path: path.to_path_buf(),
                line: line.to_string(),
                width: gt.width,
                height: gt.height,
                expected_width: size.0,
                expected_height: size.1,
            });
        }
        Ok(gt)
    }
}

/// The largest relative difference between a drive's `camera.toml` intrinsics and its
/// calibration's `P_rect_02` that counts as the same camera.
const INTRINSICS_REL_TOLERANCE: f64 = 1e-6;

/// Refuses a drive whose `camera.toml` and calibration files describe different cameras (image
/// size, or fx fy cx cy differing by more than [`INTRINSICS_REL_TOLERANCE`]), naming both files.
fn check_camera_file_matches_calib(path: &Path, file: &CameraFile, calib: &KittiCalib) -> Result<(), DatasetError> {
    let c2c = calib.source.join("calib_cam_to_cam.txt");
    let c2c = if c2c.is_file() { c2c } else { calib.source.clone() };
    let invalid = |message: String| {
        DatasetError::CameraFile(crate::geometry::CameraFileError::Invalid { path: path.to_path_buf(), message })
    };
    let t = &file.intrinsics;
    let size = calib.image_size(2, None)?;
    if (t.width, t.height) != size {
        return Err(invalid(format!(
            "[intrinsics] describe {}x{} images, but {} (S_rect_02) says {}x{}: the two files describe different \
             cameras; make them agree",
            t.width,
            t.height,
            c2c.display(),
            size.0,
            size.1
        )));
    }
    let k = calib.intrinsics(2, size)?;
    let differing: Vec<String> = [("fx", t.fx, k.fx), ("fy", t.fy, k.fy), ("cx", t.cx, k.cx), ("cy", t.cy, k.cy)]
        .iter()
        .filter(|(_, a, b)| (a - b).abs() > INTRINSICS_REL_TOLERANCE * a.abs().max(b.abs()).max(1.0))
        .map(|(name, a, b)| format!("{name} {a} vs {b}"))
        .collect();
    if !differing.is_empty() {
        return Err(invalid(format!(
            "[intrinsics] disagree with P_rect_02 of {} ({}; relative tolerance {INTRINSICS_REL_TOLERANCE:e}): the two \
             files describe different cameras; make them agree",
            c2c.display(),
            differing.join(", ")
        )));
    }
    Ok(())
}

/// Mirrors each `width`-long row of a mask.
fn mirror_rows(mut mask: Vec<u8>, width: usize) -> Vec<u8> {
    for row in mask.chunks_exact_mut(width.max(1)) {
        row.reverse();
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::png::write_rgb8_png;
    use crate::kitti::calib::raw_calib_texts;
    use crate::kitti::parse_split;
    use nalgebra::{Matrix3, Matrix3x4, Matrix4};

    const DRIVE: &str = "2026_01_01/2026_01_01_drive_0001_sync";

    /// A drive of 3 frames at 64×32 whose calibration has `P_rect_02 = [K | 0]`, K = (50, 50, 31.5, 15.5),
    /// and a camera.toml with `toml_intrinsics`.
    fn tree(toml_intrinsics: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let mut p = Matrix3x4::zeros();
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::new(50.0, 0.0, 31.5, 0.0, 50.0, 15.5, 0.0, 0.0, 1.0));
        let calib = KittiCalib {
            p_rect: [Some(p), None, Some(p), None],
            r_rect_00: Matrix3::identity(),
            cam_from_velo: Matrix4::new(0., -1., 0., 0., 0., 0., -1., 0., 1., 0., 0., 0., 0., 0., 0., 1.),
            image_size: [Some((64, 32)), None, Some((64, 32)), None],
            source: "mem".into(),
        };
        let (c2c, v2c) = raw_calib_texts(&calib, "01-Jan-2026 00:00:00");
        let date = dir.path().join("2026_01_01");
        let images = dir.path().join(DRIVE).join("image_02/data");
        std::fs::create_dir_all(&images).unwrap();
        std::fs::write(date.join("calib_cam_to_cam.txt"), c2c).unwrap();
        std::fs::write(date.join("calib_velo_to_cam.txt"), v2c).unwrap();
        for f in 0..3 {
            write_rgb8_png(&images.join(format!("{f:010}.png")), 64, 32, &[90; 64 * 32 * 3]).unwrap();
        }
        let toml =
            format!("[intrinsics]\n{toml_intrinsics}\n[mount]\nheight_m = 1.5\npitch_deg = 0.0\nroll_deg = 0.0\n");
        std::fs::write(dir.path().join(DRIVE).join("camera.toml"), toml).unwrap();
        dir
    }

    fn open(dir: &Path) -> Result<KittiDataset, DatasetError> {
        let lines = parse_split(&format!("{DRIVE} 1 l\n"), Path::new("split.txt")).unwrap();
        KittiDataset::open(dir, lines, DatasetOptions { width: 64, height: 32, ..DatasetOptions::default() })
    }

    #[test]
    fn a_camera_toml_that_disagrees_with_the_calibration_is_refused_naming_both() {
        let agree = tree("fx = 50.0\nfy = 50.0\ncx = 31.5\ncy = 15.5\nwidth = 64\nheight = 32");
        assert!(open(agree.path()).is_ok());
        // Within the relative tolerance: the same camera.
        let close = tree("fx = 50.00001\nfy = 50.0\ncx = 31.5\ncy = 15.5\nwidth = 64\nheight = 32");
        assert!(open(close.path()).is_ok());
        let off = tree("fx = 50.0\nfy = 50.0\ncx = 32.0\ncy = 15.5\nwidth = 64\nheight = 32");
        let e = open(off.path()).unwrap_err().to_string();
        let toml_path = format!("{DRIVE}/camera.toml");
        for want in [toml_path.as_str(), "2026_01_01/calib_cam_to_cam.txt", "cx 32 vs 31.5", "P_rect_02"] {
            assert!(e.contains(want), "expected '{want}' in: {e}");
        }
        assert!(!e.contains("fx "), "{e}");
        let size = tree("fx = 100.0\nfy = 100.0\ncx = 63.5\ncy = 31.5\nwidth = 128\nheight = 64");
        let e = open(size.path()).unwrap_err().to_string();
        assert!(e.contains("128x64") && e.contains("64x32") && e.contains("S_rect_02"), "{e}");
    }
}
