//! Writes a synthetic world in the exact KITTI raw on-disk layout (plus dense GT, poses, per-drive
//! `camera.toml`, `extrinsics.json`, Monodepth2 split files and the world's `style.toml`), so that
//! groco's KITTI reader, trainer and evaluator run on it unchanged.
//!
//! The writer applies the style's camera jitter ([`crate::world::style::CameraStyle`], per drive,
//! described exactly by the written calibration, `camera.toml` and `extrinsics.json`) and its
//! sensor pipeline ([`crate::sensor`], to the written images only).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use groco_core::io::colormap::depth_to_magma_rgb;
use groco_core::io::png::encode_rgb8_png;
use groco_core::io::png::{encode_depth_png, encode_grey8_png};
use groco_core::kitti::calib::raw_calib_texts;
use nalgebra::Isometry3;
use rayon::prelude::*;

use crate::lidar::{encode_bin, scan, LidarSpec};
use crate::rig::CameraRig;
use crate::sensor::{SensorError, SensorParams};
use crate::style_file::style_toml;
use crate::world::style::CameraStyle;
use crate::world::{Drive, DriveParams, WorldStyle};

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{0} exists and is not empty (use --force to replace an earlier groco synth world there)")]
    NotEmpty(PathBuf),
    #[error(
        "{path}: --force replaces only an earlier groco synth world (extrinsics.json, splits/, date \
         directories, style.toml, contact_sheet.png), but it holds {entries}; move them or choose another --out"
    )]
    NotAWorld { path: PathBuf, entries: String },
    #[error("{path}: refusing to replace {reason}")]
    Protected { path: PathBuf, reason: String },
    #[error("{0} exists and is not a directory")]
    NotADirectory(PathBuf),
    /// A write into the temporary tree failed; `path` is the file's name in the finished world.
    #[error("writing {path}: {source} (the world was being built in a temporary directory, now removed: nothing was written)")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Png(#[from] groco_core::io::png::PngError),
    #[error(transparent)]
    Sensor(#[from] SensorError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io { path: path.to_path_buf(), source }
}

/// A closed range `[lo, hi]` from which a per-drive value is drawn uniformly.
pub type Range = (f64, f64);

/// What `groco synth` generates.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    /// The camera of every drive: its height, pitch and roll replaced by draws from the ranges when
    /// given, else offset by the style's camera jitter unless `explicit` says they were given.
    pub rig: CameraRig,
    pub drives: usize,
    pub frames: usize,
    pub seed: u64,
    pub height_range_m: Option<Range>,
    pub pitch_range_deg: Option<Range>,
    pub roll_range_deg: Option<Range>,
    /// Which rig values the user gave explicitly: the style's camera jitter leaves those as given.
    pub explicit: ExplicitCamera,
    pub lidar: bool,
    pub stereo: bool,
    /// Template of the drives' scene parameters (seed and frames are set per drive); its `style`
    /// is the world's style (the world's ranges, the camera jitter and the sensor).
    pub drive_params: DriveParams,
}

/// Rig values given explicitly (`groco synth --camera-height`, `--pitch`, `--roll`, any of
/// `--fx --fy --cx --cy`): the style's camera jitter does not touch them. A range
/// (`SynthConfig::*_range_*`) replaces the jitter of its parameter too.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExplicitCamera {
    pub height: bool,
    pub pitch: bool,
    pub roll: bool,
    /// fx, fy, cx and cy: no focal or principal-point jitter.
    pub intrinsics: bool,
}

/// A drive's draw from [`CameraStyle`]: offsets added to the rig's mount and a change of intrinsics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraJitter {
    pub height_offset_m: f64,
    pub pitch_offset_deg: f64,
    pub roll_offset_deg: f64,
    /// Multiplies fx and fy.
    pub focal_scale: f64,
    /// Principal-point offsets as fractions of the image width (cx) and height (cy).
    pub cx_offset: f64,
    pub cy_offset: f64,
}

/// Stream constant of the camera jitter (apart from the world's and the sensor's streams).
const CAMERA_STREAM: u64 = 0xCA4E_7A11_D3B9_6E2B;

impl CameraJitter {
    /// The jitter of the drive with seed `drive_seed` (one draw per value, in a fixed order).
    pub fn draw(style: &CameraStyle, drive_seed: u64) -> Self {
        let mut state = drive_seed ^ CAMERA_STREAM;
        Self {
            height_offset_m: uniform(&mut state, style.height_offset_m),
            pitch_offset_deg: uniform(&mut state, style.pitch_offset_deg),
            roll_offset_deg: uniform(&mut state, style.roll_offset_deg),
            focal_scale: uniform(&mut state, style.focal_scale),
            cx_offset: uniform(&mut state, style.principal_offset),
            cy_offset: uniform(&mut state, style.principal_offset),
        }
    }

    /// Applies the jitter to `rig`, except where `skip` says a value is the user's. Zero offsets and
    /// a unit scale leave the rig bit-identical.
    fn apply(&self, rig: &mut CameraRig, skip: ExplicitCamera) {
        let add = |v: &mut f64, d: f64| {
            if d != 0.0 {
                *v += d;
            }
        };
        if !skip.height {
            add(&mut rig.height_m, self.height_offset_m);
        }
        if !skip.pitch {
            add(&mut rig.pitch_deg, self.pitch_offset_deg);
        }
        if !skip.roll {
            add(&mut rig.roll_deg, self.roll_offset_deg);
        }
        if !skip.intrinsics {
            let k = &mut rig.intrinsics;
            if self.focal_scale != 1.0 {
                k.fx *= self.focal_scale;
                k.fy *= self.focal_scale;
            }
            add(&mut k.cx, self.cx_offset * k.width as f64);
            add(&mut k.cy, self.cy_offset * k.height as f64);
        }
    }
}

/// One written drive, as recorded in `extrinsics.json`.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DriveRecord {
    /// `<date>/<date>_drive_NNNN_sync`, the split-file drive name.
    pub drive: String,
    pub seed: u64,
    pub frames: usize,
    pub intrinsics: groco_core::Intrinsics,
    pub camera_height_m: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub yaw_deg: f64,
    /// The ground plane in camera-2 coordinates: `normal · X = distance_m` (the camera.toml plane form).
    pub ground_normal: [f64; 3],
    pub ground_distance_m: f64,
    pub lidar_height_m: f64,
    pub moving_cars: usize,
    /// Train / val / test.
    pub split: String,
    /// The drive's sensor pipeline as drawn from the style (omitted when clean).
    #[serde(default, skip_serializing_if = "SensorParams::is_identity")]
    pub sensor: SensorParams,
}

/// `extrinsics.json`: per drive, keyed by the split-file drive name.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Extrinsics {
    pub drives: BTreeMap<String, DriveRecord>,
}

/// SplitMix64: a tiny deterministic generator for the per-drive draws.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn uniform(state: &mut u64, r: Range) -> f64 {
    let u = (splitmix(state) >> 11) as f64 / (1u64 << 53) as f64;
    r.0 + (r.1 - r.0) * u
}

/// The KITTI-style date of drive `i`: 2026_01_01 plus `i` days (one date, one calibration, per drive).
pub fn drive_date(i: usize) -> String {
    let (mut y, mut d) = (2026i64, i as i64);
    loop {
        let leap = (y % 4 == 0 && y % 100 != 0) || y % 400 == 0;
        let len = if leap { 366 } else { 365 };
        if d < len {
            let months = [31, if leap { 29 } else { 28 }, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31];
            let mut m = 0;
            while d >= months[m] {
                d -= months[m];
                m += 1;
            }
            return format!("{y:04}_{:02}_{:02}", m + 1, d + 1);
        }
        d -= len;
        y += 1;
    }
}

/// Which split each drive goes to: the last ⌈20 %⌉ of the drives are held out for test (with a
/// single drive, its frames serve every split).
pub fn drive_split(i: usize, drives: usize) -> &'static str {
    if drives < 2 {
        return "train";
    }
    let test = drives.div_ceil(5);
    if i >= drives - test {
        "test"
    } else {
        "train"
    }
}

impl SynthConfig {
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::Config(m));
        if self.drives == 0 {
            return bad("--drives must be at least 1".into());
        }
        if self.frames < 3 {
            return bad(format!(
                "--frames must be at least 3 (every split frame needs both neighbours), got {}",
                self.frames
            ));
        }
        // The image size first, by its flags: a huge one must be refused before any allocation.
        let k = &self.rig.intrinsics;
        groco_core::check_image_size(k.width, k.height, "--width x --height")
            .map_err(|e| SynthError::Config(e.to_string()))?;
        self.rig.intrinsics.validate().map_err(|e| SynthError::Config(e.to_string()))?;
        let style = &self.drive_params.style;
        style.validate().map_err(|e| SynthError::Config(format!("style: {e}")))?;
        for (name, r) in
            [("camera-height", self.height_range_m), ("pitch", self.pitch_range_deg), ("roll", self.roll_range_deg)]
        {
            if let Some((a, b)) = r {
                if !(a.is_finite() && b.is_finite() && a <= b) {
                    return bad(format!("--{name}-range {a} {b}: expected two finite numbers, low ≤ high"));
                }
            }
        }
        // The extremes a drive can reach: a range, else the rig's value plus the style's jitter.
        let reach = |range: Option<Range>, v: f64, explicit: bool, jitter: Range| {
            range.unwrap_or(if explicit { (v, v) } else { (v + jitter.0, v + jitter.1) })
        };
        let cam = &style.camera;
        let e = self.explicit;
        let min_h = reach(self.height_range_m, self.rig.height_m, e.height, cam.height_offset_m).0;
        if !(min_h > 0.2) {
            return bad(format!("the camera height must be above 0.2 m, got {min_h} (with the style's camera jitter)"));
        }
        for (name, r, v, explicit, jitter) in [
            ("pitch", self.pitch_range_deg, self.rig.pitch_deg, e.pitch, cam.pitch_offset_deg),
            ("roll", self.roll_range_deg, self.rig.roll_deg, e.roll, cam.roll_offset_deg),
        ] {
            let (lo, hi) = reach(r, v, explicit, jitter);
            if lo < -30.0 || hi > 30.0 {
                return bad(format!("{name} must stay within ±30°, got {lo}..{hi} (with the style's camera jitter)"));
            }
        }
        if !e.intrinsics {
            let k = self.rig.intrinsics;
            let (s, o) = (cam.focal_scale, cam.principal_offset);
            for (fs, po) in [(s.0, o.0), (s.1, o.1)] {
                let j = groco_core::Intrinsics {
                    fx: k.fx * fs,
                    fy: k.fy * fs,
                    cx: k.cx + po * k.width as f64,
                    cy: k.cy + po * k.height as f64,
                    ..k
                };
                j.validate().map_err(|err| SynthError::Config(format!("the style's intrinsics jitter: {err}")))?;
            }
        }
        Ok(())
    }

    /// The rig and drive seed of drive `i` (deterministic in the configuration): the ranges' draws,
    /// then the style's camera jitter on the values neither a range nor `explicit` fixes.
    pub fn drive_rig(&self, i: usize) -> (CameraRig, u64) {
        let mut state = self.seed ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
        let drive_seed = splitmix(&mut state);
        let mut rig = self.rig;
        if let Some(r) = self.height_range_m {
            rig.height_m = uniform(&mut state, r);
        }
        if let Some(r) = self.pitch_range_deg {
            rig.pitch_deg = uniform(&mut state, r);
        }
        if let Some(r) = self.roll_range_deg {
            rig.roll_deg = uniform(&mut state, r);
        }
        let e = self.explicit;
        let skip = ExplicitCamera {
            height: e.height || self.height_range_m.is_some(),
            pitch: e.pitch || self.pitch_range_deg.is_some(),
            roll: e.roll || self.roll_range_deg.is_some(),
            intrinsics: e.intrinsics,
        };
        CameraJitter::draw(&self.drive_params.style.camera, drive_seed).apply(&mut rig, skip);
        (rig, drive_seed)
    }

    /// The sensor of the drive with seed `drive_seed` (from [`SynthConfig::drive_rig`]).
    pub fn drive_sensor(&self, drive_seed: u64) -> SensorParams {
        SensorParams::draw(&self.drive_params.style.sensor, drive_seed)
    }
}

/// The first lines of a world's `style.toml`.
const STYLE_TOML_HEADER: &str =
    "# The world style this world was generated with (`groco synth --style style.toml` draws from it again).\n\n";

/// Writes a file of the tree under construction. No per-file fsync or rename: the whole tree is
/// built in a temporary directory and renamed into place when complete.
fn write_file(path: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    std::fs::write(path, bytes).map_err(io_err(path))
}

fn pose_line(t: &Isometry3<f64>) -> String {
    let m = t.to_homogeneous();
    (0..3)
        .flat_map(|r| (0..4).map(move |c| (r, c)))
        .map(|(r, c)| format!("{:.12e}", m[(r, c)]))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Where [`write_world`] will write, as checked before anything is written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WorldTarget {
    /// The output directory, absolute, `.` and `..` resolved.
    pub path: PathBuf,
    /// Entries of an earlier groco world at `path` that `force` replaces (`None`: nothing there).
    pub replaces: Option<usize>,
}

/// Whether a top-level entry is one [`write_tree`] writes: `extrinsics.json`, `style.toml`,
/// `contact_sheet.png`, `splits/` and the drives' date directories (`YYYY_MM_DD/`).
fn is_world_entry(name: &str, is_dir: bool) -> bool {
    let date = name.len() == 10
        && name.bytes().enumerate().all(|(i, b)| if i == 4 || i == 7 { b == b'_' } else { b.is_ascii_digit() });
    match name {
        "extrinsics.json" | "style.toml" | "contact_sheet.png" => !is_dir,
        "splits" => is_dir,
        _ => is_dir && date,
    }
}

/// `path` absolute with `.` and `..` resolved ([`groco_core::io::resolve_path`]).
pub fn resolve_path(path: &Path) -> Result<PathBuf, SynthError> {
    groco_core::io::resolve_path(path).map_err(io_err(Path::new(".")))
}

/// Checks the output directory before anything is written: an existing `out` must be a directory,
/// empty, or (with `force`) an earlier groco world — nothing else is ever removed — and not `/`,
/// the home directory or a directory holding the current one.
pub fn check_target(out: &Path, force: bool) -> Result<WorldTarget, SynthError> {
    let path = resolve_path(out)?;
    if path.file_name().is_none() {
        return Err(SynthError::Protected { path, reason: "the root directory".into() });
    }
    if !path.exists() {
        return Ok(WorldTarget { path, replaces: None });
    }
    if !path.is_dir() {
        return Err(SynthError::NotADirectory(path));
    }
    let mut entries = Vec::new();
    for e in std::fs::read_dir(&path).map_err(io_err(&path))? {
        let e = e.map_err(io_err(&path))?;
        let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
        entries.push((e.file_name().to_string_lossy().into_owned(), is_dir));
    }
    if entries.is_empty() {
        return Ok(WorldTarget { path, replaces: None });
    }
    if !force {
        return Err(SynthError::NotEmpty(path));
    }
    let home = std::env::var_os("HOME").and_then(|h| Path::new(&h).canonicalize().ok());
    if home.as_deref() == Some(path.as_path()) {
        return Err(SynthError::Protected { path, reason: "the home directory".into() });
    }
    if let Ok(cwd) = std::env::current_dir().and_then(|c| c.canonicalize()) {
        if cwd.starts_with(&path) {
            let reason = format!("a directory that holds the current directory ({})", cwd.display());
            return Err(SynthError::Protected { path, reason });
        }
    }
    entries.sort();
    let foreign: Vec<String> =
        entries.iter().filter(|(n, d)| !is_world_entry(n, *d)).map(|(n, _)| format!("'{n}'")).collect();
    let has_world = entries.iter().any(|(n, d)| n == "extrinsics.json" && !d);
    if !foreign.is_empty() || !has_world {
        let mut listed = foreign.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
        if foreign.len() > 5 {
            listed.push_str(&format!(" and {} more", foreign.len() - 5));
        }
        if foreign.is_empty() {
            listed = "no extrinsics.json".into();
        }
        return Err(SynthError::NotAWorld { path, entries: listed });
    }
    Ok(WorldTarget { path, replaces: Some(entries.len()) })
}

/// Whether process `pid` is alive (Linux: `/proc/PID`; without `/proc`, assumed alive and kept).
fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    pid == std::process::id() || !proc.is_dir() || proc.join(pid.to_string()).exists()
}

/// Removes the `.NAME.partial-PID` / `.NAME.old-PID` trees of `name` in `parent` left by runs that
/// were killed (their process is gone); a tree of a live process is left alone.
fn remove_stale_partials(parent: &Path, name: &str) {
    let Ok(rd) = std::fs::read_dir(parent) else { return };
    for e in rd.flatten() {
        let file = e.file_name().to_string_lossy().into_owned();
        let pid = [".partial-", ".old-"]
            .iter()
            .find_map(|tag| file.strip_prefix(&format!(".{name}{tag}")))
            .and_then(|p| p.parse::<u32>().ok());
        if pid.is_some_and(|p| !process_alive(p)) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// Generates the world into `out` (created; must be absent, empty, or with `force` an earlier
/// groco world: see [`check_target`]). The tree is built in a hidden sibling `.NAME.partial-PID` of
/// the resolved `out` and moved into place at the end, so an interrupted run never leaves a
/// half-written `out`; such trees of killed runs are removed on the next run of the same `out`.
/// `progress(frames_done)` is called as frames complete.
pub fn write_world(
    cfg: &SynthConfig,
    out: &Path,
    force: bool,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Extrinsics, SynthError> {
    cfg.validate()?;
    let target = check_target(out, force)?;
    let out = target.path.as_path();
    let name = out.file_name().expect("check_target refuses /").to_string_lossy().into_owned();
    let parent = out.parent().expect("a path with a file name has a parent");
    std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    remove_stale_partials(parent, &name);
    let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    let result = write_tree(cfg, &tmp, progress).and_then(|ext| {
        // The target is checked again: it may have changed while the world was generated.
        let target = check_target(out, force)?;
        move_into_place(&tmp, out, target.replaces.is_some())?;
        Ok(ext)
    });
    result.map_err(|e| {
        let _ = std::fs::remove_dir_all(&tmp);
        match e {
            SynthError::Io { path, source } if path.starts_with(&tmp) => {
                SynthError::Write { path: out.join(path.strip_prefix(&tmp).expect("checked")), source }
            }
            e => e,
        }
    })
}

/// Moves the finished tree `tmp` to `out`: renamed whole when `out` is absent or (`replace`) an
/// earlier world, which is moved aside first and removed after; entry by entry into an existing
/// empty `out` (kept: it may be the current directory).
fn move_into_place(tmp: &Path, out: &Path, replace: bool) -> Result<(), SynthError> {
    if out.is_dir() && !replace {
        for e in std::fs::read_dir(tmp).map_err(io_err(tmp))? {
            let e = e.map_err(io_err(tmp))?;
            let to = out.join(e.file_name());
            std::fs::rename(e.path(), &to).map_err(io_err(&to))?;
        }
        return std::fs::remove_dir(tmp).map_err(io_err(tmp));
    }
    let old = tmp.with_file_name(format!(
        ".{}.old-{}",
        out.file_name().expect("checked").to_string_lossy(),
        std::process::id()
    ));
    if replace {
        std::fs::rename(out, &old).map_err(io_err(out))?;
    }
    if let Err(source) = std::fs::rename(tmp, out) {
        if replace {
            let _ = std::fs::rename(&old, out);
        }
        return Err(SynthError::Io { path: out.to_path_buf(), source });
    }
    if replace {
        std::fs::remove_dir_all(&old).map_err(io_err(&old))?;
    }
    Ok(())
}

fn write_tree(cfg: &SynthConfig, root: &Path, progress: &(dyn Fn(u64) + Sync)) -> Result<Extrinsics, SynthError> {
    let mut drives = BTreeMap::new();
    let mut splits: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    let mut sheet: Vec<(Vec<u8>, groco_core::DepthMap)> = vec![];
    let done = std::sync::atomic::AtomicU64::new(0);
    for i in 0..cfg.drives {
        let (rig, seed) = cfg.drive_rig(i);
        let date = drive_date(i);
        let drive_name = format!("{date}_drive_{:04}_sync", i + 1);
        let date_dir = root.join(&date);
        let dir = date_dir.join(&drive_name);
        // Calibration of this date (one drive per date, so each drive has its own camera).
        let calib = rig.calibration();
        let (c2c, v2c) = raw_calib_texts(&calib, "01-Jan-2026 00:00:00");
        write_file(&date_dir.join("calib_cam_to_cam.txt"), c2c.as_bytes())?;
        write_file(&date_dir.join("calib_velo_to_cam.txt"), v2c.as_bytes())?;
        write_file(
            &date_dir.join("calib_imu_to_velo.txt"),
            b"calib_time: 01-Jan-2026 00:00:00\nR: 1.000000000000e+00 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00\nT: -8.086759000000e-01 3.195559000000e-01 -7.997231000000e-01\n",
        )?;
        write_file(&dir.join("camera.toml"), rig.camera_file().to_toml_plane_form().as_bytes())?;

        let params = DriveParams { seed, frames: cfg.frames, ..cfg.drive_params.clone() };
        let drive = Drive::generate(&params);
        let sensor = cfg.drive_sensor(seed);
        let k = rig.intrinsics;
        let cams: &[usize] = if cfg.stereo { &[2, 3] } else { &[2] };
        let lidar = LidarSpec::default();
        let kept: Vec<Option<(Vec<u8>, groco_core::DepthMap)>> = (0..cfg.frames)
            .into_par_iter()
            .map(|f| -> Result<_, SynthError> {
                let world_from_vehicle = drive.world_from_vehicle(f);
                let mut keep = None;
                for &cam in cams {
                    let pose = world_from_vehicle * rig.vehicle_from_cam(cam);
                    let mut r = drive.render(f, &pose, &k);
                    sensor.apply(&mut r.rgb, k.width, k.height, seed, f, cam)?;
                    let p = dir.join(format!("image_0{cam}/data/{f:010}.png"));
                    write_file(&p, &encode_rgb8_png(&p, k.width, k.height, &r.rgb)?)?;
                    let p = dir.join(format!("proj_depth/groundtruth/image_0{cam}/{f:010}.png"));
                    write_file(&p, &encode_depth_png(&p, &r.depth)?)?;
                    let p = dir.join(format!("class/image_0{cam}/{f:010}.png"));
                    write_file(&p, &encode_grey8_png(&p, k.width, k.height, &r.class)?)?;
                    if cam == 2 && f == cfg.frames / 2 {
                        keep = Some((r.rgb, r.depth));
                    }
                }
                if cfg.lidar {
                    let pts = scan(&drive, f, &(world_from_vehicle * rig.vehicle_from_velodyne()), &lidar);
                    write_file(&dir.join(format!("velodyne_points/data/{f:010}.bin")), &encode_bin(&pts))?;
                }
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                Ok(keep)
            })
            .collect::<Result<_, _>>()?;
        if sheet.len() < 4 {
            sheet.extend(kept.into_iter().flatten());
        }
        let poses: String = (0..cfg.frames)
            .map(|f| pose_line(&(drive.world_from_vehicle(f) * rig.vehicle_from_cam(2))) + "\n")
            .collect();
        write_file(&dir.join("poses.txt"), poses.as_bytes())?;

        let split = drive_split(i, cfg.drives);
        let drive_key = format!("{date}/{drive_name}");
        for f in 1..cfg.frames - 1 {
            let line = format!("{drive_key} {f} l");
            // Validation: every 10th interior frame of the training drives (the last interior frame
            // of the first drive when drives are shorter than that).
            let val_frame = f % 10 == 5 || (cfg.frames < 7 && i == 0 && f == cfg.frames - 2);
            let list = match (split, cfg.drives) {
                ("test", _) => "test",
                (_, 1) => "train",
                _ if val_frame => "val",
                _ => "train",
            };
            splits.entry(list).or_default().push(line.clone());
            if cfg.drives == 1 && val_frame {
                splits.entry("val").or_default().push(line.clone());
                splits.entry("test").or_default().push(line.clone());
            }
            if cfg.stereo && list == "train" {
                splits.entry("train").or_default().push(format!("{drive_key} {f} r"));
            }
        }
        let plane = rig.ground_plane();
        drives.insert(
            drive_key.clone(),
            DriveRecord {
                drive: drive_key,
                seed,
                frames: cfg.frames,
                intrinsics: k,
                camera_height_m: rig.height_m,
                pitch_deg: rig.pitch_deg,
                roll_deg: rig.roll_deg,
                yaw_deg: rig.yaw_deg,
                ground_normal: [plane.normal_cam.x, plane.normal_cam.y, plane.normal_cam.z],
                ground_distance_m: plane.height_m,
                lidar_height_m: rig.lidar_height_m(),
                moving_cars: drive.moving_car_count(),
                split: split.to_string(),
                sensor,
            },
        );
    }
    for name in ["train", "val", "test"] {
        let lines = splits.get(name).cloned().unwrap_or_default();
        let text: String = lines.iter().map(|l| format!("{l}\n")).collect();
        write_file(&root.join(format!("splits/{name}_files.txt")), text.as_bytes())?;
    }
    let ext = Extrinsics { drives };
    let json = serde_json::to_string_pretty(&ext).expect("serialisable");
    write_file(&root.join("extrinsics.json"), json.as_bytes())?;
    // How the world was made, readable back by `groco synth --style style.toml`. None for the
    // classic style (as every world written before styles), so a classic world is unchanged.
    let style = &cfg.drive_params.style;
    if *style != WorldStyle::classic() {
        let text = format!("{STYLE_TOML_HEADER}{}", style_toml(style));
        write_file(&root.join("style.toml"), text.as_bytes())?;
    }
    write_contact_sheet(&root.join("contact_sheet.png"), &sheet)?;
    Ok(ext)
}

/// Halves an RGB8 image (2×2 box filter).
fn half_rgb(rgb: &[u8], w: usize, h: usize) -> (Vec<u8>, usize, usize) {
    let (w2, h2) = (w / 2, h / 2);
    let mut out = vec![0u8; w2 * h2 * 3];
    for y in 0..h2 {
        for x in 0..w2 {
            for c in 0..3 {
                let s: u32 = [(0, 0), (1, 0), (0, 1), (1, 1)]
                    .iter()
                    .map(|(dx, dy)| rgb[((2 * y + dy) * w + 2 * x + dx) * 3 + c] as u32)
                    .sum();
                out[(y * w2 + x) * 3 + c] = (s / 4) as u8;
            }
        }
    }
    (out, w2, h2)
}

/// A PNG of sample frames (left) and their dense depth (right, magma on disparity), half size.
fn write_contact_sheet(path: &Path, samples: &[(Vec<u8>, groco_core::DepthMap)]) -> Result<(), SynthError> {
    let Some((_, d0)) = samples.first() else { return Ok(()) };
    let (w, h) = (d0.width, d0.height);
    let (w2, h2) = (w / 2, h / 2);
    let mut sheet = vec![0u8; 2 * w2 * 3 * h2 * samples.len()];
    for (i, (rgb, depth)) in samples.iter().enumerate() {
        let (a, _, _) = half_rgb(rgb, w, h);
        let (b, _, _) = half_rgb(&depth_to_magma_rgb(depth, 0.95), w, h);
        for y in 0..h2 {
            let row = (i * h2 + y) * 2 * w2 * 3;
            sheet[row..row + w2 * 3].copy_from_slice(&a[y * w2 * 3..(y + 1) * w2 * 3]);
            sheet[row + w2 * 3..row + 2 * w2 * 3].copy_from_slice(&b[y * w2 * 3..(y + 1) * w2 * 3]);
        }
    }
    write_file(path, &encode_rgb8_png(path, 2 * w2, h2 * samples.len(), &sheet)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_are_valid_calendar_days() {
        assert_eq!(drive_date(0), "2026_01_01");
        assert_eq!(drive_date(31), "2026_02_01");
        assert_eq!(drive_date(364), "2026_12_31");
        assert_eq!(drive_date(365), "2027_01_01");
        assert_eq!(drive_date(365 + 365 + 31 + 28), "2028_02_29");
    }

    #[test]
    fn only_the_writers_entries_count_as_a_world() {
        for (name, dir) in [("extrinsics.json", false), ("splits", true), ("2026_01_01", true), ("style.toml", false)] {
            assert!(is_world_entry(name, dir), "{name}");
        }
        for (name, dir) in [("extrinsics.json", true), ("splits", false), ("2026_1_01", true), ("notes.txt", false)] {
            assert!(!is_world_entry(name, dir), "{name}");
        }
    }

    #[test]
    fn targets_are_resolved_and_only_an_earlier_world_is_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().canonicalize().unwrap();
        std::fs::create_dir(root.join("a")).unwrap();
        assert_eq!(resolve_path(&root.join("a/..")).unwrap(), root);
        assert_eq!(resolve_path(&root.join("a/./b/../c/d")).unwrap(), root.join("a/c/d"));
        // Absent and empty targets are fine; a non-world is refused even with force.
        assert_eq!(check_target(&root.join("new"), false).unwrap().replaces, None);
        assert_eq!(check_target(&root.join("a"), false).unwrap().replaces, None);
        std::fs::write(root.join("a/extrinsics.json"), "{}").unwrap();
        assert!(matches!(check_target(&root.join("a"), false), Err(SynthError::NotEmpty(_))));
        assert_eq!(check_target(&root.join("a"), true).unwrap().replaces, Some(1));
        std::fs::write(root.join("a/mine.txt"), "x").unwrap();
        let e = check_target(&root.join("a/../a"), true).unwrap_err().to_string();
        assert!(e.contains("'mine.txt'") && e.contains(&root.join("a").display().to_string()), "{e}");
        // A directory holding the current one (here, an ancestor of the test's working directory).
        let cwd = std::env::current_dir().unwrap().canonicalize().unwrap();
        let e = check_target(cwd.parent().unwrap(), true).unwrap_err();
        assert!(matches!(e, SynthError::Protected { .. }), "{e}");
        assert!(matches!(check_target(Path::new("/"), true), Err(SynthError::Protected { .. })));
    }

    #[test]
    fn partial_trees_of_dead_processes_only_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let names = [
            format!(".w.partial-{dead}"),
            format!(".w.old-{dead}"),
            format!(".w.partial-{}", std::process::id()),
            format!(".x.partial-{dead}"),
        ];
        for n in &names {
            std::fs::create_dir(dir.path().join(n)).unwrap();
        }
        remove_stale_partials(dir.path(), "w");
        let kept: Vec<bool> = names.iter().map(|n| dir.path().join(n).exists()).collect();
        assert_eq!(kept, [false, false, true, true]);
    }

    #[test]
    fn splits_hold_out_the_last_drives() {
        assert_eq!((0..5).map(|i| drive_split(i, 5)).collect::<Vec<_>>(), ["train", "train", "train", "train", "test"]);
        assert_eq!((0..6).filter(|&i| drive_split(i, 6) == "test").count(), 2);
        assert_eq!(drive_split(0, 1), "train");
    }
}
