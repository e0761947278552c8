//! The inputs of `groco import`: videos (decoded by ffmpeg, `infer_stream`'s reader) and folders
//! of PNG/JPEG frames (natural order, EXIF orientation applied), read in order in chunks.

use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;

use anyhow::{bail, Context, Result};
use groco_core::geometry::Rgb8;
use groco_core::io::image::read_image_rgb8;
use image::metadata::Orientation;
use image::ImageDecoder;
use rayon::prelude::*;

use super::natural_order::natural_cmp;
use crate::infer_stream::{input_kind, spawn_reader, Ffmpeg, Frame, InputKind, VideoDecode};

/// What to do without ffmpeg, for the error of a video input.
const WITHOUT_FFMPEG: &str = "extract the frames yourself (ffmpeg -i VIDEO -vf fps=10 frames/%06d.png) and \
                              import the folder";

/// One frame file of a folder: its path and its size after the EXIF orientation.
#[derive(Clone, Debug)]
pub struct FrameFile {
    pub path: PathBuf,
    pub orientation: Orientation,
    pub width: usize,
    pub height: usize,
}

/// An input of `groco import`, scanned: a video, or a folder with its frame files in order.
#[derive(Clone, Debug)]
pub enum Input {
    Video(PathBuf),
    Folder { dir: PathBuf, files: Vec<FrameFile> },
}

impl Input {
    pub fn path(&self) -> &Path {
        match self {
            Input::Video(p) => p,
            Input::Folder { dir, .. } => dir,
        }
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Input::Video(_) => "video",
            Input::Folder { .. } => "folder",
        }
    }

    /// The frame size, when known before decoding (folders).
    pub fn size(&self) -> Option<(usize, usize)> {
        match self {
            Input::Video(_) => None,
            Input::Folder { files, .. } => files.first().map(|f| (f.width, f.height)),
        }
    }
}

/// Whether a file name is a PNG or JPEG frame (by extension).
fn is_frame_name(name: &str) -> bool {
    let ext = Path::new(name).extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg"))
}

/// Scans an input: a directory is a folder of frames (every one read for its size and
/// orientation: an empty folder and mixed sizes are errors naming the file), anything else a
/// video (checked to exist and ffmpeg to be on PATH).
pub fn scan_input(path: &Path, fps: Option<f64>) -> Result<Input> {
    if path.is_dir() {
        if fps.is_some() {
            bail!(
                "input {}: --fps applies to videos only (ffmpeg's fps filter); a folder of frames is thinned \
                 with --stride N",
                path.display()
            );
        }
        return Ok(Input::Folder { dir: path.to_path_buf(), files: scan_folder(path)? });
    }
    if !path.exists() {
        bail!("input {}: no such file or folder", path.display());
    }
    if input_kind(path) != InputKind::Video && is_frame_name(&path.to_string_lossy()) {
        bail!(
            "input {}: a single image is not a recording; put the frames in a folder and give the folder",
            path.display()
        );
    }
    crate::infer_stream::check_video(path, &video_decode(fps))?;
    Ok(Input::Video(path.to_path_buf()))
}

fn video_decode(fps: Option<f64>) -> VideoDecode<'static> {
    VideoDecode { flag: "input", filter: fps.map(|f| format!("fps={f}")), without_ffmpeg: WITHOUT_FFMPEG }
}

/// The PNG/JPEG files of `dir` in natural order, with their sizes after orientation; all of one size.
fn scan_folder(dir: &Path) -> Result<Vec<FrameFile>> {
    let mut names = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("input {}: reading the folder", dir.display()))? {
        let e = e.with_context(|| format!("input {}: reading the folder", dir.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if is_frame_name(&name) && e.path().is_file() {
            names.push(name);
        }
    }
    if names.is_empty() {
        bail!("input {}: the folder holds no PNG or JPEG frames (*.png, *.jpg, *.jpeg)", dir.display());
    }
    names.sort_by(|a, b| natural_cmp(a, b));
    let files: Vec<FrameFile> = names.par_iter().map(|n| frame_header(&dir.join(n))).collect::<Result<Vec<_>>>()?;
    let first = &files[0];
    if let Some(odd) = files.iter().find(|f| (f.width, f.height) != (first.width, first.height)) {
        bail!(
            "input {}: frames of different sizes in one drive: {} is {}x{}, but the first frame {} is {}x{}",
            dir.display(),
            odd.path.display(),
            odd.width,
            odd.height,
            first.path.display(),
            first.width,
            first.height
        );
    }
    Ok(files)
}

/// Whether an orientation swaps width and height.
fn swaps_axes(o: Orientation) -> bool {
    matches!(
        o,
        Orientation::Rotate90 | Orientation::Rotate270 | Orientation::Rotate90FlipH | Orientation::Rotate270FlipH
    )
}

/// A frame file's size (after its EXIF orientation) and orientation, from its header.
fn frame_header(path: &Path) -> Result<FrameFile> {
    let file = groco_core::io::open_regular(path).with_context(|| format!("opening {}", path.display()))?;
    let reader = image::ImageReader::new(BufReader::new(file))
        .with_guessed_format()
        .with_context(|| format!("reading {}", path.display()))?;
    let mut decoder =
        reader.into_decoder().with_context(|| format!("{}: not a readable PNG or JPEG", path.display()))?;
    let (w, h) = decoder.dimensions();
    let orientation = decoder.orientation().unwrap_or(Orientation::NoTransforms);
    let (w, h) = if swaps_axes(orientation) { (h, w) } else { (w, h) };
    Ok(FrameFile { path: path.to_path_buf(), orientation, width: w as usize, height: h as usize })
}

/// Decodes a frame file and applies its orientation.
fn read_frame(f: &FrameFile) -> Result<Rgb8> {
    let img = read_image_rgb8(&f.path)?;
    let img = if f.orientation == Orientation::NoTransforms {
        img
    } else {
        let buf = image::RgbImage::from_raw(img.width as u32, img.height as u32, img.data)
            .context("an RGB buffer of its own size")?;
        let mut d = image::DynamicImage::ImageRgb8(buf);
        d.apply_orientation(f.orientation);
        let rgb = d.into_rgb8();
        Rgb8 { width: rgb.width() as usize, height: rgb.height() as usize, data: rgb.into_raw() }
    };
    if (img.width, img.height) != (f.width, f.height) {
        bail!(
            "{}: decoded as {}x{}, its header said {}x{} (the file changed?)",
            f.path.display(),
            img.width,
            img.height,
            f.width,
            f.height
        );
    }
    Ok(img)
}

/// One read frame: its position in the input, its name for messages (the file, or `VIDEO frame
/// N`) and pixels.
pub struct ReadFrame {
    pub index: usize,
    pub name: String,
    pub img: Rgb8,
}

/// Frames of one input in order, thinned by `stride` (every `stride`-th frame from the first).
pub struct FrameSource {
    inner: Source,
    stride: usize,
    /// Input frames consumed so far (those skipped by the stride included).
    pub consumed: usize,
}

enum Source {
    Folder { files: Vec<FrameFile>, next: usize },
    Video { name: String, ffmpeg: Option<Ffmpeg>, rx: Receiver<Result<Frame>> },
}

impl FrameSource {
    /// Starts reading `input` (a video starts its ffmpeg, `fps` its filter).
    pub fn open(input: &Input, stride: usize, fps: Option<f64>, queue: usize) -> Result<Self> {
        let inner = match input {
            Input::Folder { files, .. } => Source::Folder { files: files.clone(), next: 0 },
            Input::Video(path) => {
                let (ffmpeg, stdout) = Ffmpeg::spawn_with(path, &video_decode(fps))?;
                let name = path.display().to_string();
                let rx = spawn_reader(stdout, &name, queue);
                Source::Video { name, ffmpeg: Some(ffmpeg), rx }
            }
        };
        Ok(Self { inner, stride: stride.max(1), consumed: 0 })
    }

    /// The input's frame count when known in advance (folders: files, before the stride).
    pub fn len_hint(&self) -> Option<usize> {
        match &self.inner {
            Source::Folder { files, .. } => Some(files.len()),
            Source::Video { .. } => None,
        }
    }

    /// Up to `n` more frames (after the stride), decoded in parallel for a folder; empty at the end.
    pub fn next_chunk(&mut self, n: usize) -> Result<Vec<ReadFrame>> {
        match &mut self.inner {
            Source::Folder { files, next } => {
                let mut picked = Vec::with_capacity(n);
                while picked.len() < n && *next < files.len() {
                    if *next % self.stride == 0 {
                        picked.push((*next, &files[*next]));
                    }
                    *next += 1;
                }
                self.consumed = *next;
                picked
                    .par_iter()
                    .map(|(index, f)| {
                        Ok(ReadFrame { index: *index, name: f.path.display().to_string(), img: read_frame(f)? })
                    })
                    .collect()
            }
            Source::Video { name, ffmpeg, rx } => {
                let mut out = Vec::with_capacity(n);
                while out.len() < n {
                    match rx.recv() {
                        Ok(Ok(frame)) => {
                            self.consumed += 1;
                            if frame.index % self.stride == 0 {
                                let name = format!("{name} frame {}", frame.index);
                                out.push(ReadFrame { index: frame.index, name, img: frame.img });
                            }
                        }
                        Ok(Err(e)) => {
                            let tail = ffmpeg.take().map(Ffmpeg::stop).unwrap_or_default();
                            if tail.is_empty() {
                                return Err(e);
                            }
                            return Err(e.context(format!("ffmpeg said: {tail}")));
                        }
                        Err(_) => {
                            // The stream ended: ffmpeg's exit status says whether it all went well.
                            if let Some(ff) = ffmpeg.take() {
                                ff.finish()?;
                            }
                            break;
                        }
                    }
                }
                Ok(out)
            }
        }
    }
}

/// Dropped before the end (`--max-frames` reached, an error): ffmpeg is stopped.
impl Drop for FrameSource {
    fn drop(&mut self) {
        if let Source::Video { ffmpeg, .. } = &mut self.inner {
            if let Some(ff) = ffmpeg.take() {
                let _ = ff.stop();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_names_by_extension() {
        assert!(is_frame_name("a.PNG") && is_frame_name("b.jpeg") && is_frame_name("c.JPG"));
        assert!(!is_frame_name("notes.txt") && !is_frame_name("png"));
    }
}
