//! One input becomes one drive: its frames read in order, checked for size, undistorted, cropped,
//! filtered for a still camera and written as `image_02/data/NNNNNNNNNN.png`, in parallel chunks.

use std::path::Path;

use anyhow::{bail, Context, Result};
use groco_core::geometry::distortion::Undistorter;
use groco_core::geometry::Rgb8;
use groco_core::io::png::encode_rgb8_png;
use indicatif::ProgressBar;
use rayon::prelude::*;

use super::crop::Crop;
use super::frames::{FrameSource, Input, ReadFrame};
use super::layout::{frame_file, write_file};
use super::static_filter::{Signature, StaticFilter};

/// What turns a read frame into a written one.
pub struct FrameProcessing<'a> {
    /// The calibration's image size, which every frame must have.
    pub size: (usize, usize),
    /// `None` for a lens without distortion.
    pub undistorter: Option<&'a Undistorter>,
    pub crop: Crop,
    /// The `--camera` file, for the size error.
    pub camera_file: &'a Path,
}

impl FrameProcessing<'_> {
    fn apply(&self, f: &ReadFrame) -> Result<Rgb8> {
        let (w, h) = self.size;
        if (f.img.width, f.img.height) != (w, h) {
            bail!(
                "{} is {}x{}, but {} describes {w}x{h} images: give the calibration of this recording at its \
                 resolution",
                f.name,
                f.img.width,
                f.img.height,
                self.camera_file.display()
            );
        }
        let img = match self.undistorter {
            Some(u) => u.apply(&f.img).with_context(|| format!("undistorting {}", f.name))?,
            None => f.img.clone(),
        };
        Ok(self.crop.apply(img))
    }
}

/// How frames are chosen.
pub struct Selection {
    pub stride: usize,
    pub fps: Option<f64>,
    pub max_frames: Option<usize>,
    pub static_threshold: f64,
    pub keep_static: bool,
}

/// The counts of one drive and its first written frame.
pub struct DriveOutcome {
    pub frames_read: usize,
    pub stride_skipped: usize,
    pub static_dropped: usize,
    pub kept: usize,
    pub first: Option<Rgb8>,
}

/// Reads `input` and writes its kept frames under `drive_dir`; `bar` counts frames read.
pub fn import_drive(
    input: &Input,
    processing: &FrameProcessing,
    select: &Selection,
    drive_dir: &Path,
    bar: &ProgressBar,
) -> Result<DriveOutcome> {
    let chunk = (2 * rayon::current_num_threads()).clamp(4, 32);
    let mut source = FrameSource::open(input, select.stride, select.fps, chunk)?;
    if let Some(n) = source.len_hint() {
        bar.set_length(n as u64);
    }
    let mut filter = StaticFilter::new(select.static_threshold, !select.keep_static);
    let (mut kept, mut looked_at, mut static_dropped, mut frames_read) = (0usize, 0usize, 0usize, 0usize);
    let mut first = None;
    let max = select.max_frames.unwrap_or(usize::MAX);
    'read: loop {
        let frames = source.next_chunk(chunk)?;
        if frames.is_empty() {
            break;
        }
        let processed: Vec<Rgb8> = frames.par_iter().map(|f| processing.apply(f)).collect::<Result<_>>()?;
        let signatures: Vec<Signature> =
            processed.par_iter().map(|img| Signature::of(img.width, img.height, &img.data)).collect();
        let mut to_write = Vec::new();
        for ((img, sig), f) in processed.into_iter().zip(signatures).zip(&frames) {
            looked_at += 1;
            frames_read = f.index + 1;
            if !filter.keep(sig) {
                static_dropped += 1;
                continue;
            }
            if first.is_none() {
                first = Some(img.clone());
            }
            to_write.push((kept, img));
            kept += 1;
            if kept >= max {
                break;
            }
        }
        to_write.par_iter().try_for_each(|(k, img)| -> Result<()> {
            let path = drive_dir.join(frame_file(*k));
            let png = encode_rgb8_png(&path, img.width, img.height, &img.data)?;
            write_file(&path, &png)
        })?;
        bar.set_position(source.consumed as u64);
        if kept >= max {
            break 'read;
        }
    }
    if kept < max {
        // The whole input was read (its last frames may all have been skipped by the stride).
        frames_read = source.consumed;
    }
    let stride_skipped = frames_read - looked_at;
    drop(source);
    Ok(DriveOutcome { frames_read, stride_skipped, static_dropped, kept, first })
}
