//! KITTI raw layout (docs/training.md, Data): Monodepth2 split lists, image / velodyne / ground-truth paths,
//! temporal neighbours, a per-date calibration cache and velodyne `.bin` reading.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::io::{open_regular, read_text_bounded};
use crate::kitti::calib::{CalibError, KittiCalib};
use crate::limits::{MAX_LIDAR_POINTS, MAX_TEXT_BYTES};

#[derive(Debug, thiserror::Error)]
pub enum KittiError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: expected 3 fields `<date>/<drive> <frame> <side>`, got {got} in {text:?}")]
    FieldCount { path: PathBuf, line: usize, got: usize, text: String },
    #[error("{path}:{line}: bad drive {token:?}: expected `<date>/<drive>` (two relative path components)")]
    BadDrive { path: PathBuf, line: usize, token: String },
    #[error("{path}:{line}: bad frame number {token:?}: expected a non-negative integer (zero padding allowed)")]
    BadFrame { path: PathBuf, line: usize, token: String },
    #[error("{path}:{line}: unknown side {token:?}: expected l, r, 2 or 3")]
    BadSide { path: PathBuf, line: usize, token: String },
    #[error("split {split}: neighbour frame {frame}{offset:+} is out of range (frames start at 0)")]
    FrameOutOfRange { split: SplitLine, frame: u32, offset: i64 },
    #[error("split {split}: frame {frame} (offset {offset:+}) is missing: neither {png} nor its .jpg exists")]
    MissingFrame { split: SplitLine, frame: u32, offset: i64, png: PathBuf },
    #[error(
        "{path}: {bytes} bytes is not a whole number of velodyne points (16 bytes each: float32 x, y, z, reflectance)"
    )]
    VelodyneSize { path: PathBuf, bytes: usize },
    #[error(
        "{path}: {bytes} bytes is more than {} velodyne points of 16 bytes (the limit of a sweep)",
        MAX_LIDAR_POINTS
    )]
    VelodyneTooLarge { path: PathBuf, bytes: u64 },
    #[error(transparent)]
    Calib(#[from] CalibError),
}

/// Which colour camera of the stereo rig a split line refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    /// `image_02`, the left colour camera (split token `l` or `2`).
    Left,
    /// `image_03`, the right colour camera (split token `r` or `3`).
    Right,
}

impl Side {
    /// Parses a split-list side token: `l`/`2` → Left, `r`/`3` → Right.
    pub fn from_token(token: &str) -> Option<Self> {
        match token {
            "l" | "2" => Some(Side::Left),
            "r" | "3" => Some(Side::Right),
            _ => None,
        }
    }

    /// KITTI camera index: 2 (left colour) or 3 (right colour).
    pub fn cam_index(self) -> usize {
        match self {
            Side::Left => 2,
            Side::Right => 3,
        }
    }

    /// The other camera of the stereo pair.
    pub fn other(self) -> Self {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    /// Image folder name, `image_02` or `image_03`.
    pub fn image_dir(self) -> &'static str {
        match self {
            Side::Left => "image_02",
            Side::Right => "image_03",
        }
    }

    /// The split-list token, `l` or `r`.
    pub fn token(self) -> char {
        match self {
            Side::Left => 'l',
            Side::Right => 'r',
        }
    }
}

/// One line of a Monodepth2 split list: `<date>/<drive> <frame> <side>`.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct SplitLine {
    /// `<date>/<drive>`, e.g. `2011_09_26/2011_09_26_drive_0002_sync`.
    pub drive: String,
    /// Frame index within the drive (the split may zero-pad it).
    pub frame: u32,
    pub side: Side,
    /// 1-based line number in the split file, for messages.
    pub line: usize,
}

impl SplitLine {
    /// The date folder (first path component of `drive`), which holds the calibration.
    pub fn date(&self) -> &str {
        self.drive.split('/').next().unwrap_or("")
    }

    /// KITTI camera index of this line's side (2 or 3).
    pub fn cam_index(&self) -> usize {
        self.side.cam_index()
    }
}

impl fmt::Display for SplitLine {
    /// `line N (<drive> <frame> <side>)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {} ({} {} {})", self.line, self.drive, self.frame, self.side.token())
    }
}

fn valid_drive(drive: &str) -> bool {
    let parts: Vec<&str> = drive.split('/').collect();
    parts.len() == 2 && parts.iter().all(|p| !p.is_empty() && *p != "." && *p != ".." && !p.contains('\\'))
}

/// Parses a Monodepth2 split list; blank lines are skipped, `path` names the file in errors.
/// Never panics.
pub fn parse_split(text: &str, path: &Path) -> Result<Vec<SplitLine>, KittiError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let fields: Vec<&str> = raw.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        if fields.len() != 3 {
            return Err(KittiError::FieldCount { path: path.into(), line, got: fields.len(), text: raw.to_string() });
        }
        let drive = fields[0].trim_end_matches('/');
        if !valid_drive(drive) {
            return Err(KittiError::BadDrive { path: path.into(), line, token: fields[0].to_string() });
        }
        let frame = fields[1]
            .parse::<u32>()
            .ok()
            .filter(|_| fields[1].bytes().all(|b| b.is_ascii_digit()))
            .ok_or_else(|| KittiError::BadFrame { path: path.into(), line, token: fields[1].to_string() })?;
        let side = Side::from_token(fields[2]).ok_or_else(|| KittiError::BadSide {
            path: path.into(),
            line,
            token: fields[2].to_string(),
        })?;
        out.push(SplitLine { drive: drive.to_string(), frame, side, line });
    }
    Ok(out)
}

/// Reads and parses a split file (e.g. `splits/eigen/test_files.txt`): a regular file of at most
/// [`MAX_TEXT_BYTES`].
pub fn read_split(path: &Path) -> Result<Vec<SplitLine>, KittiError> {
    let text = read_text_bounded(path, MAX_TEXT_BYTES, "a split list")
        .map_err(|source| KittiError::Io { path: path.into(), source })?;
    parse_split(&text, path)
}

/// `<root>/<drive>/image_0{2,3}/data/<%010d>.<ext>` for an explicit frame.
pub fn frame_image_path(root: &Path, drive: &str, side: Side, frame: u32, ext: &str) -> PathBuf {
    root.join(drive).join(side.image_dir()).join("data").join(format!("{frame:010}.{ext}"))
}

fn offset_frame(line: &SplitLine, frame_offset: i64) -> Result<u32, KittiError> {
    (line.frame as i64)
        .checked_add(frame_offset)
        .and_then(|f| u32::try_from(f).ok())
        .ok_or_else(|| KittiError::FrameOutOfRange { split: line.clone(), frame: line.frame, offset: frame_offset })
}

/// Image of `line`'s side at frame `line.frame + frame_offset`; a negative frame is an error.
pub fn image_path(root: &Path, line: &SplitLine, frame_offset: i64, ext: &str) -> Result<PathBuf, KittiError> {
    Ok(frame_image_path(root, &line.drive, line.side, offset_frame(line, frame_offset)?, ext))
}

/// `<root>/<drive>/velodyne_points/data/<%010d>.bin`.
pub fn velodyne_path(root: &Path, drive: &str, frame: u32) -> PathBuf {
    root.join(drive).join("velodyne_points/data").join(format!("{frame:010}.bin"))
}

/// Improved (depth-benchmark) ground truth: `<root>/<drive>/proj_depth/groundtruth/image_0{2,3}/<%010d>.png`.
pub fn depth_gt_path(root: &Path, line: &SplitLine) -> PathBuf {
    root.join(&line.drive)
        .join("proj_depth/groundtruth")
        .join(line.side.image_dir())
        .join(format!("{:010}.png", line.frame))
}

/// groco's per-pixel surface classes beside a KITTI-layout drive (written by `groco synth`):
/// `<root>/<drive>/class/image_0{2,3}/<%010d>.png`, 8-bit ids.
pub fn class_map_path(root: &Path, line: &SplitLine) -> PathBuf {
    root.join(&line.drive).join("class").join(line.side.image_dir()).join(format!("{:010}.png", line.frame))
}

/// The class ids of a class map that lie on the ground plane: road, lane marking, sidewalk
/// (`groco_synth::world::SurfaceClass::is_ground`; curbs are raised and are not ground).
pub const GROUND_CLASS_IDS: [u8; 3] = [1, 2, 3];

/// The improved GT of `line` in a separate KITTI depth-benchmark tree `dir`: the first existing of
/// `<dir>/<drive>/…`, `<dir>/train/<drive>/…`, `<dir>/val/<drive>/…`, `<dir>/<date>/<drive>/…`
/// (`<drive>` = the drive folder name, `…` as in [`depth_gt_path`]); the first candidate when none
/// exists, so that the "missing" message names a path.
pub fn benchmark_gt_path(dir: &Path, line: &SplitLine) -> PathBuf {
    let name = Path::new(&line.drive).file_name().map(PathBuf::from).unwrap_or_else(|| PathBuf::from(&line.drive));
    let tail = Path::new("proj_depth/groundtruth").join(line.side.image_dir()).join(format!("{:010}.png", line.frame));
    let candidates =
        [dir.join(&name), dir.join("train").join(&name), dir.join("val").join(&name), dir.join(&line.drive)];
    candidates.iter().map(|d| d.join(&tail)).find(|p| p.is_file()).unwrap_or_else(|| candidates[0].join(&tail))
}

/// The existing image file (`.png`, else `.jpg`) for each `frame + offset` of `line`, in order;
/// errors name the split line and the missing (or negative) frame.
pub fn neighbours(root: &Path, line: &SplitLine, offsets: &[i64]) -> Result<Vec<PathBuf>, KittiError> {
    offsets
        .iter()
        .map(|&off| {
            let frame = offset_frame(line, off)?;
            let png = frame_image_path(root, &line.drive, line.side, frame, "png");
            if png.is_file() {
                return Ok(png);
            }
            let jpg = png.with_extension("jpg");
            if jpg.is_file() {
                return Ok(jpg);
            }
            Err(KittiError::MissingFrame { split: line.clone(), frame, offset: off, png })
        })
        .collect()
}

/// Loads each date's calibration (`<root>/<date>/calib_*.txt`) once and shares it; safe to use
/// from several loader threads.
#[derive(Debug, Default)]
pub struct CalibCache {
    map: Mutex<HashMap<PathBuf, Arc<KittiCalib>>>,
}

impl CalibCache {
    pub fn new() -> Self {
        Self::default()
    }

    /// The calibration of `<root>/<date>`, loaded on first use.
    pub fn get(&self, root: &Path, date: &str) -> Result<Arc<KittiCalib>, KittiError> {
        let dir = root.join(date);
        let mut map = self.map.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(c) = map.get(&dir) {
            return Ok(Arc::clone(c));
        }
        let calib = Arc::new(KittiCalib::load(&dir)?);
        map.insert(dir, Arc::clone(&calib));
        Ok(calib)
    }

    /// Calibration of a split line's date.
    pub fn for_line(&self, root: &Path, line: &SplitLine) -> Result<Arc<KittiCalib>, KittiError> {
        self.get(root, line.date())
    }

    /// Rectified image size (width, height) of camera `cam` on `date`, from `S_rect_0<cam>`.
    pub fn image_size(&self, root: &Path, date: &str, cam: usize) -> Result<(usize, usize), KittiError> {
        Ok(self.get(root, date)?.image_size(cam, None)?)
    }

    /// Number of dates loaded so far.
    pub fn len(&self) -> usize {
        self.map.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[inline(always)]
fn decode_point(c: &[u8]) -> [f32; 4] {
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    [f(&c[0..4]), f(&c[4..8]), f(&c[8..12]), f(&c[12..16])]
}

/// Decodes velodyne bytes (little-endian float32 x, y, z, reflectance per point), at most
/// [`MAX_LIDAR_POINTS`] points.
pub fn parse_velodyne(bytes: &[u8], path: &Path) -> Result<Vec<[f32; 4]>, KittiError> {
    if bytes.len() as u64 > MAX_VELODYNE_BYTES {
        return Err(KittiError::VelodyneTooLarge { path: path.into(), bytes: bytes.len() as u64 });
    }
    let points = bytes.chunks_exact(16);
    if !points.remainder().is_empty() {
        return Err(KittiError::VelodyneSize { path: path.into(), bytes: bytes.len() });
    }
    Ok(points.map(decode_point).collect())
}

/// The largest velodyne `.bin` accepted: [`MAX_LIDAR_POINTS`] points of 16 bytes (32 MiB).
pub const MAX_VELODYNE_BYTES: u64 = MAX_LIDAR_POINTS as u64 * 16;

/// Reads a KITTI velodyne scan (`.bin`; a regular file of at most [`MAX_VELODYNE_BYTES`]).
/// Streams through a 64 KiB buffer into the one output allocation, so no second scan-sized
/// buffer is allocated and faulted in (docs/speed.md).
pub fn read_velodyne(path: &Path) -> Result<Vec<[f32; 4]>, KittiError> {
    use std::io::Read;
    let io = |source| KittiError::Io { path: path.into(), source };
    let file = open_regular(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    if len > MAX_VELODYNE_BYTES {
        return Err(KittiError::VelodyneTooLarge { path: path.into(), bytes: len });
    }
    // Bounded in case the file grows while it is read.
    let mut file = file.take(MAX_VELODYNE_BYTES + 1);
    let mut out = Vec::with_capacity((len / 16) as usize);
    let mut buf = vec![0u8; 1 << 16];
    let mut filled = 0;
    loop {
        match file.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(k) => filled += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(io(e)),
        }
        let whole = filled / 16 * 16;
        out.extend(buf[..whole].chunks_exact(16).map(decode_point));
        buf.copy_within(whole..filled, 0);
        filled -= whole;
    }
    let total = out.len() as u64 * 16 + filled as u64;
    if total > MAX_VELODYNE_BYTES {
        return Err(KittiError::VelodyneTooLarge { path: path.into(), bytes: total });
    }
    if filled != 0 {
        return Err(KittiError::VelodyneSize { path: path.into(), bytes: total as usize });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn side_tokens() {
        assert_eq!(Side::from_token("l"), Some(Side::Left));
        assert_eq!(Side::from_token("2"), Some(Side::Left));
        assert_eq!(Side::from_token("r"), Some(Side::Right));
        assert_eq!(Side::from_token("3"), Some(Side::Right));
        assert_eq!(Side::from_token("L"), None);
        assert_eq!(Side::Left.cam_index(), 2);
        assert_eq!(Side::Right.cam_index(), 3);
        assert_eq!(Side::Left.other(), Side::Right);
    }

    #[test]
    fn split_errors_name_file_line_and_token() {
        let p = Path::new("s/test_files.txt");
        let e = parse_split("a/b 1 l\n\na/b 0x10 l\n", p).unwrap_err().to_string();
        assert!(e.contains("s/test_files.txt:3") && e.contains("\"0x10\""), "{e}");
        let e = parse_split("a/b -1 l\n", p).unwrap_err().to_string();
        assert!(e.contains(":1") && e.contains("\"-1\""), "{e}");
        let e = parse_split("a/b +1 l\n", p).unwrap_err().to_string();
        assert!(e.contains("\"+1\""), "{e}");
        let e = parse_split("a/b 1\n", p).unwrap_err().to_string();
        assert!(e.contains(":1") && e.contains("got 2"), "{e}");
        let e = parse_split("/etc 1 l\n", p).unwrap_err().to_string();
        assert!(e.contains("bad drive") && e.contains("/etc"), "{e}");
        let e = parse_split("a/../b 1 l\n", p).unwrap_err().to_string();
        assert!(e.contains("bad drive"), "{e}");
    }

    #[test]
    fn split_accepts_padding_crlf_and_trailing_blank_lines() {
        let s = parse_split("  2011_09_26/d 0000000069 l\r\n2011_09_26/d 7 3\n\n   \n", Path::new("x")).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].frame, s[0].side, s[0].line), (69, Side::Left, 1));
        assert_eq!((s[1].frame, s[1].side, s[1].line), (7, Side::Right, 2));
        assert_eq!(s[1].date(), "2011_09_26");
        assert_eq!(s[0].to_string(), "line 1 (2011_09_26/d 69 l)");
    }

    #[test]
    fn paths() {
        let l =
            SplitLine { drive: "2011_09_26/2011_09_26_drive_0002_sync".into(), frame: 69, side: Side::Right, line: 1 };
        let r = Path::new("/k");
        assert_eq!(
            image_path(r, &l, -1, "png").unwrap(),
            PathBuf::from("/k/2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000068.png")
        );
        assert_eq!(
            velodyne_path(r, &l.drive, 69),
            PathBuf::from("/k/2011_09_26/2011_09_26_drive_0002_sync/velodyne_points/data/0000000069.bin")
        );
        assert_eq!(
            depth_gt_path(r, &l),
            PathBuf::from("/k/2011_09_26/2011_09_26_drive_0002_sync/proj_depth/groundtruth/image_03/0000000069.png")
        );
        assert!(image_path(r, &l, -70, "png").is_err());
        assert!(image_path(r, &l, i64::MAX, "png").is_err());
    }

    #[test]
    fn velodyne_bytes() {
        let mut b = Vec::new();
        for x in [1.0f32, -2.5, 3.25, 0.5, 7.0, 8.0, 9.0, 0.0] {
            b.extend_from_slice(&x.to_le_bytes());
        }
        let pts = parse_velodyne(&b, Path::new("v.bin")).unwrap();
        assert_eq!(pts, vec![[1.0, -2.5, 3.25, 0.5], [7.0, 8.0, 9.0, 0.0]]);
        let e = parse_velodyne(&b[..31], Path::new("v.bin")).unwrap_err().to_string();
        assert!(e.contains("v.bin") && e.contains("31 bytes"), "{e}");
        assert!(parse_velodyne(&[], Path::new("e.bin")).unwrap().is_empty());
    }
}
