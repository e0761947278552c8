//! Camera images of any layout (PNG or JPEG; grey, grey+alpha, RGB, RGBA; 8 or 16 bit) read as
//! interleaved RGB8, and the two resizes `groco infer` needs to bring them to the network size.
//!
//! Which resize feeds the network: [`resize_rgb8_antialiased`]. It reproduces PIL's
//! `Image.resize(..., BILINEAR)`, which is what GroCo's data loader ends up calling
//! (its dataset asks for LANCZOS but never passes it, so torchvision's default bilinear on a PIL
//! image applies), and it averages over the whole footprint of an output pixel when downscaling
//! (KITTI 1242→640 ≈ 1.9×, DDAD 1936→640 ≈ 3×, 1936→320 ≈ 6×), where plain bilinear sampling
//! would alias. When upscaling the two are the same filter and agree to within one level of
//! rounding; either may be used there.
//! [`resize_rgb8_bilinear`] is the plain 2×2 sample, the RGB twin of
//! [`DepthMap::resized_bilinear`](crate::DepthMap::resized_bilinear).

use std::io::Cursor;
use std::path::{Path, PathBuf};

use crate::geometry::Rgb8;
use crate::io::read_bounded;
use crate::limits::{check_image_size, ImageSizeError, MAX_IMAGE_BYTES};

/// The largest file and decoded buffer accepted (bytes, at the file's own bit depth and channel
/// count): [`crate::limits::MAX_IMAGE_BYTES`], a 16-bit RGBA image of 64 Mpx. A corrupt header
/// claiming more, or a size beyond [`check_image_size`], is rejected before any allocation.
pub const MAX_DECODED_BYTES: u64 = MAX_IMAGE_BYTES;

#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a PNG or JPEG image (the file starts with {head})")]
    UnknownFormat { path: PathBuf, head: String },
    #[error("{path}: cannot decode {format}: {reason}")]
    Decode { path: PathBuf, format: &'static str, reason: String },
    #[error("{path}: {format} image is {width}x{height}: an image needs at least one pixel")]
    Empty { path: PathBuf, format: &'static str, width: u32, height: u32 },
    #[error("{path}: {source}")]
    Size { path: PathBuf, source: ImageSizeError },
}

const PNG_SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
const JPEG_SIGNATURE: &[u8] = &[0xFF, 0xD8, 0xFF];

/// The first bytes of a file, for an error message: printable ASCII as text, else hex.
fn describe_head(bytes: &[u8]) -> String {
    let head = &bytes[..bytes.len().min(8)];
    if head.is_empty() {
        "nothing (empty file)".into()
    } else if head.iter().all(|b| b.is_ascii_graphic() || *b == b' ') {
        format!("{:?}", String::from_utf8_lossy(head))
    } else {
        head.iter().map(|b| format!("{b:02x}")).collect::<Vec<_>>().join(" ")
    }
}

/// Reads a PNG or JPEG (detected from the file's signature, not its extension) as RGB8.
///
/// Grey is replicated into the three channels, alpha is dropped (colours are kept as stored,
/// not premultiplied), 16-bit samples keep their high byte (as PNG's strip-16, PIL and
/// libpng do). No colour management and no EXIF
/// rotation are applied (neither does PIL's `Image.open(...).convert('RGB')`).
/// Corrupt or truncated files (a JPEG must reach its end-of-image marker; a PNG whose pixel data
/// is complete but whose final `IEND` chunk is cut off is accepted, as by libpng), other formats,
/// empty images and headers whose size exceeds [`MAX_DECODED_BYTES`] or [`check_image_size`]
/// are errors naming the file; so is anything but a regular file of at most [`MAX_DECODED_BYTES`].
pub fn read_image_rgb8(path: &Path) -> Result<Rgb8, ImageError> {
    let bytes = read_bounded(path, MAX_DECODED_BYTES, "a PNG/JPEG image")
        .map_err(|source| ImageError::Io { path: path.into(), source })?;
    decode_image_rgb8(&bytes, path)
}

/// [`read_image_rgb8`] of bytes already in memory; `path` names them in errors.
pub fn decode_image_rgb8(bytes: &[u8], path: &Path) -> Result<Rgb8, ImageError> {
    let (format, name) = if bytes.starts_with(PNG_SIGNATURE) {
        (::image::ImageFormat::Png, "PNG")
    } else if bytes.starts_with(JPEG_SIGNATURE) {
        (::image::ImageFormat::Jpeg, "JPEG")
    } else {
        return Err(ImageError::UnknownFormat { path: path.into(), head: describe_head(bytes) });
    };
    let decode_err =
        |e: ::image::ImageError| ImageError::Decode { path: path.into(), format: name, reason: e.to_string() };
    let mut reader = ::image::ImageReader::with_format(Cursor::new(bytes), format);
    let mut limits = ::image::Limits::default();
    limits.max_alloc = Some(MAX_DECODED_BYTES);
    reader.limits(limits);
    let decoder = reader.into_decoder().map_err(decode_err)?;
    let (width, height) = ::image::ImageDecoder::dimensions(&decoder);
    if width == 0 || height == 0 {
        return Err(ImageError::Empty { path: path.into(), format: name, width, height });
    }
    // The header's size, checked before the pixels are decoded (the decoder only read headers).
    check_image_size(width as usize, height as usize, &format!("{name} header"))
        .map_err(|source| ImageError::Size { path: path.into(), source })?;
    let img = ::image::DynamicImage::from_decoder(decoder).map_err(decode_err)?;
    if format == ::image::ImageFormat::Jpeg && jpeg_is_truncated(bytes) {
        // The JPEG decoder fills missing entropy data with grey instead of failing; a JPEG cut
        // short is an error here, as in PIL (`image file is truncated`).
        return Err(ImageError::Decode {
            path: path.into(),
            format: name,
            reason: "truncated: the file ends before the JPEG end-of-image marker".into(),
        });
    }
    Ok(dynamic_to_rgb8(&img))
}

/// Whether a JPEG (that the decoder accepted) ends before its end-of-image marker: walks the
/// marker segments and the entropy-coded scans (where `FF 00` is a stuffed byte and `FF D0..D7`
/// a restart marker). Structures it does not expect are left to the decoder's judgement.
fn jpeg_is_truncated(b: &[u8]) -> bool {
    let n = b.len();
    let mut i = 2; // after SOI
    loop {
        while i + 1 < n && b[i] == 0xFF && b[i + 1] == 0xFF {
            i += 1; // fill bytes before a marker
        }
        if i + 1 >= n {
            return true;
        }
        if b[i] != 0xFF {
            return false;
        }
        let marker = b[i + 1];
        i += 2;
        match marker {
            0xD9 => return false,           // EOI
            0x01 | 0xD0..=0xD7 => continue, // stand-alone markers
            _ => {
                if i + 2 > n {
                    return true;
                }
                let len = u16::from_be_bytes([b[i], b[i + 1]]) as usize;
                if len < 2 {
                    return false;
                }
                i += len;
                if i > n {
                    return true;
                }
                if marker == 0xDA {
                    // Entropy-coded data up to the next real marker.
                    loop {
                        if i + 1 >= n {
                            return true;
                        }
                        if b[i] == 0xFF && b[i + 1] != 0x00 && !(0xD0..=0xD7).contains(&b[i + 1]) {
                            break;
                        }
                        i += 1;
                    }
                }
            }
        }
    }
}

/// Converts every layout the decoders produce to RGB8 with the rules of [`read_image_rgb8`].
fn dynamic_to_rgb8(img: &::image::DynamicImage) -> Rgb8 {
    use ::image::DynamicImage as D;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut data = Vec::with_capacity(w * h * 3);
    let hi = |x: u16| (x >> 8) as u8;
    match img {
        D::ImageLuma8(b) => b.as_raw().iter().for_each(|&g| data.extend_from_slice(&[g, g, g])),
        D::ImageLumaA8(b) => b.as_raw().chunks_exact(2).for_each(|p| data.extend_from_slice(&[p[0], p[0], p[0]])),
        D::ImageRgb8(b) => data.extend_from_slice(b.as_raw()),
        D::ImageRgba8(b) => b.as_raw().chunks_exact(4).for_each(|p| data.extend_from_slice(&p[..3])),
        D::ImageLuma16(b) => b.as_raw().iter().for_each(|&g| data.extend_from_slice(&[hi(g); 3])),
        D::ImageLumaA16(b) => b.as_raw().chunks_exact(2).for_each(|p| data.extend_from_slice(&[hi(p[0]); 3])),
        D::ImageRgb16(b) => data.extend(b.as_raw().iter().map(|&c| hi(c))),
        D::ImageRgba16(b) => {
            b.as_raw().chunks_exact(4).for_each(|p| data.extend_from_slice(&[hi(p[0]), hi(p[1]), hi(p[2])]))
        }
        // Float layouts (and any future one): the crate's own conversion (alpha dropped).
        other => data = other.to_rgb8().into_raw(),
    }
    Rgb8 { width: w, height: h, data }
}

fn check_buffer(img: &Rgb8, what: &str) {
    assert_eq!(
        img.data.len(),
        img.width * img.height * 3,
        "{what}: Rgb8 data length != width·height·3 ({}x{})",
        img.width,
        img.height
    );
}

#[inline]
fn to_u8(x: f32) -> u8 {
    // NaN cannot occur (finite weights of u8 values); clamp guards rounding at the ends.
    (x + 0.5).clamp(0.0, 255.0) as u8
}

/// Plain bilinear resize to `width`×`height` with pixel-area alignment: output pixel `u` samples
/// the source at `x = (u + 0.5)·W/W' − 0.5`, clamped to the border (OpenCV `INTER_LINEAR`, the
/// same convention as [`DepthMap::resized_bilinear`](crate::DepthMap::resized_bilinear)),
/// rounded to the nearest level. Use it for upscaling; it aliases when shrinking by more than 2×.
/// A zero-sized source or target gives an all-zero image of the target size.
pub fn resize_rgb8_bilinear(img: &Rgb8, width: usize, height: usize) -> Rgb8 {
    check_buffer(img, "resize_rgb8_bilinear");
    if width == img.width && height == img.height {
        return img.clone();
    }
    let mut data = vec![0u8; width * height * 3];
    if img.width == 0 || img.height == 0 {
        return Rgb8 { width, height, data };
    }
    let (sw, sh) = (img.width, img.height);
    let taps = |n_out: usize, n_in: usize| -> Vec<(usize, usize, f32)> {
        let s = n_in as f64 / n_out as f64;
        (0..n_out)
            .map(|o| {
                let x = ((o as f64 + 0.5) * s - 0.5).clamp(0.0, n_in as f64 - 1.0);
                let x0 = x.floor() as usize;
                (x0, (x0 + 1).min(n_in - 1), (x - x0 as f64) as f32)
            })
            .collect()
    };
    let xs = taps(width, sw);
    let ys = taps(height, sh);
    let px = |x: usize, y: usize, c: usize| img.data[(y * sw + x) * 3 + c] as f32;
    for (v, &(y0, y1, fy)) in ys.iter().enumerate() {
        for (u, &(x0, x1, fx)) in xs.iter().enumerate() {
            for c in 0..3 {
                let top = px(x0, y0, c) * (1.0 - fx) + px(x1, y0, c) * fx;
                let bot = px(x0, y1, c) * (1.0 - fx) + px(x1, y1, c) * fx;
                data[(v * width + u) * 3 + c] = to_u8(top * (1.0 - fy) + bot * fy);
            }
        }
    }
    Rgb8 { width, height, data }
}

/// Fixed-point precision of PIL's 8-bit resampling weights (`PRECISION_BITS = 32 − 8 − 2`).
const PRECISION_BITS: u32 = 22;

/// One output sample of a separable filter: the first source index and the weights, in PIL's
/// fixed point (`round(w·2^22)`).
struct Taps {
    start: usize,
    weights: Vec<i64>,
}

/// PIL's `precompute_coeffs` + `normalize_coeffs_8bpc` for its bilinear (triangle) filter:
/// output pixel `o` is centred at source coordinate `(o + 0.5)·s` (pixel-area alignment,
/// `s = in/out`), the triangle is stretched by `max(s, 1)` so it covers the whole footprint when
/// downscaling, taps outside the image are dropped and the remaining weights renormalised.
fn triangle_taps(n_out: usize, n_in: usize) -> Vec<Taps> {
    let scale = n_in as f64 / n_out as f64;
    let filter_scale = scale.max(1.0);
    let support = filter_scale; // the triangle's support is 1 source pixel at scale 1
    (0..n_out)
        .map(|o| {
            let center = (o as f64 + 0.5) * scale;
            // C's `(int)` truncation, as in PIL.
            let lo = (center - support + 0.5).trunc().max(0.0) as usize;
            let hi = ((center + support + 0.5).trunc() as usize).min(n_in);
            // `· (1/filter_scale)`, not `/ filter_scale`: the same rounding as PIL.
            let ss = 1.0 / filter_scale;
            let weights: Vec<f64> = (lo..hi)
                .map(|x| {
                    let t = ((x as f64 - center + 0.5) * ss).abs();
                    if t < 1.0 {
                        1.0 - t
                    } else {
                        0.0
                    }
                })
                .collect();
            let sum: f64 = weights.iter().sum();
            if sum <= 0.0 {
                // Unreachable for n_in ≥ 1 (the nearest pixel always has weight > 0): nearest.
                return Taps { start: (center.floor() as usize).min(n_in - 1), weights: vec![1 << PRECISION_BITS] };
            }
            let one = (1u64 << PRECISION_BITS) as f64;
            Taps { start: lo, weights: weights.iter().map(|w| (0.5 + w / sum * one) as i64).collect() }
        })
        .collect()
}

/// PIL's rounding and clipping of a fixed-point sum to 8 bits.
#[inline]
fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// One separable pass along rows (`along_x`) or columns, PIL's `ImagingResampleHorizontal_8bpc`
/// / `ImagingResampleVertical_8bpc` on interleaved RGB.
fn resample_pass(src: &[u8], sw: usize, sh: usize, taps: &[Taps], along_x: bool) -> Vec<u8> {
    let half = 1i64 << (PRECISION_BITS - 1);
    if along_x {
        let w = taps.len();
        let mut out = vec![0u8; w * sh * 3];
        for y in 0..sh {
            let row = &src[y * sw * 3..(y + 1) * sw * 3];
            for (u, t) in taps.iter().enumerate() {
                let mut acc = [half; 3];
                for (i, &k) in t.weights.iter().enumerate() {
                    let p = &row[(t.start + i) * 3..(t.start + i) * 3 + 3];
                    for c in 0..3 {
                        acc[c] += p[c] as i64 * k;
                    }
                }
                for c in 0..3 {
                    out[(y * w + u) * 3 + c] = clip8(acc[c]);
                }
            }
        }
        out
    } else {
        let stride = sw * 3;
        let mut out = vec![0u8; taps.len() * stride];
        for (v, t) in taps.iter().enumerate() {
            for (j, o) in out[v * stride..(v + 1) * stride].iter_mut().enumerate() {
                let mut acc = half;
                for (i, &k) in t.weights.iter().enumerate() {
                    acc += src[(t.start + i) * stride + j] as i64 * k;
                }
                *o = clip8(acc);
            }
        }
        out
    }
}

/// Antialiased bilinear resize, PIL's `Image.resize((width, height), Image.BILINEAR)` bit for
/// bit: a separable triangle filter whose support grows with the downscale factor, so every
/// source pixel under an output pixel contributes (an area-like average without aliasing), with
/// PIL's fixed-point weights, horizontal pass first and 8-bit rounding between the passes. This
/// is the resize for the **network input** when the image is shrunk (what GroCo's torchvision/PIL
/// loader does). When enlarging it is ordinary bilinear interpolation (same as
/// [`resize_rgb8_bilinear`] to within one level). Checked against Pillow 13.0: identical for
/// KITTI/DDAD-like resizes; Pillow ≥ 13 runs the vertical pass first when the height shrinks
/// much more than the width (Pillow PR #9549), and then differs by at most one level.
/// A zero-sized source or target gives an all-zero image of the target size.
pub fn resize_rgb8_antialiased(img: &Rgb8, width: usize, height: usize) -> Rgb8 {
    check_buffer(img, "resize_rgb8_antialiased");
    if width == img.width && height == img.height {
        return img.clone();
    }
    if img.width == 0 || img.height == 0 || width == 0 || height == 0 {
        return Rgb8 { width, height, data: vec![0u8; width * height * 3] };
    }
    // PIL skips a pass whose size does not change (an identity pass would be exact anyway).
    let mut data = std::borrow::Cow::Borrowed(&img.data[..]);
    if width != img.width {
        data = resample_pass(&data, img.width, img.height, &triangle_taps(width, img.width), true).into();
    }
    if height != img.height {
        data = resample_pass(&data, width, img.height, &triangle_taps(height, img.height), false).into();
    }
    Rgb8 { width, height, data: data.into_owned() }
}
