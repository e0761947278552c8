//! PNG: KITTI depth-benchmark PNG (16-bit grey, value = depth·256, 0 = invalid), 8-bit grey and
//! RGB8 writing, and a PNG's size from its header. Decoding colour images: [`super::image`].

use std::path::{Path, PathBuf};

use crate::geometry::depth_map::DepthMap;
use crate::io::open_regular;
use crate::limits::{check_image_size, ImageSizeError};

#[derive(Debug, thiserror::Error)]
pub enum PngError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: cannot decode PNG: {reason}")]
    Decode { path: PathBuf, reason: String },
    #[error("{path}: expected a single-channel {expected}-bit PNG, got {got}")]
    Layout { path: PathBuf, expected: u8, got: String },
    #[error("{path}: cannot encode PNG: {reason}")]
    Encode { path: PathBuf, reason: String },
    #[error("{path}: {source}")]
    Size { path: PathBuf, source: ImageSizeError },
}

/// A decoded single-channel image: samples widened to u16.
struct Grey {
    width: usize,
    height: usize,
    bit_depth: u8,
    data: Vec<u16>,
}

/// Opens a PNG (a regular file only) and reads its header, refusing sizes beyond the limits.
fn open_png(path: &Path) -> Result<png::Reader<std::io::BufReader<std::fs::File>>, PngError> {
    let file = open_regular(path).map_err(|source| PngError::Io { path: path.into(), source })?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::IDENTITY);
    let reader = dec.read_info().map_err(|e| PngError::Decode { path: path.into(), reason: e.to_string() })?;
    let info = reader.info();
    check_image_size(info.width as usize, info.height as usize, "PNG header")
        .map_err(|source| PngError::Size { path: path.into(), source })?;
    Ok(reader)
}

fn decode_grey(path: &Path) -> Result<Grey, PngError> {
    let mut reader = open_png(path)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| PngError::Decode { path: path.into(), reason: "image too large for memory".into() })?;
    let mut buf = vec![0; size];
    let info =
        reader.next_frame(&mut buf).map_err(|e| PngError::Decode { path: path.into(), reason: e.to_string() })?;
    let (w, h) = (info.width as usize, info.height as usize);
    if info.color_type != png::ColorType::Grayscale {
        return Err(PngError::Layout {
            path: path.into(),
            expected: 16,
            got: format!("{:?} {:?}", info.color_type, info.bit_depth),
        });
    }
    let data = match info.bit_depth {
        png::BitDepth::Sixteen => buf[..w * h * 2].chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect(),
        png::BitDepth::Eight => buf[..w * h].iter().map(|&b| b as u16).collect(),
        other => return Err(PngError::Layout { path: path.into(), expected: 16, got: format!("Grayscale {other:?}") }),
    };
    let bit_depth = if info.bit_depth == png::BitDepth::Sixteen { 16 } else { 8 };
    Ok(Grey { width: w, height: h, bit_depth, data })
}

/// Reads a KITTI depth PNG (uint16, depth = value / 256, 0 = invalid).
pub fn read_depth_png(path: &Path) -> Result<DepthMap, PngError> {
    let g = decode_grey(path)?;
    if g.bit_depth != 16 {
        return Err(PngError::Layout { path: path.into(), expected: 16, got: format!("{}-bit grey", g.bit_depth) });
    }
    Ok(DepthMap::from_vec(g.width, g.height, g.data.iter().map(|&x| x as f32 / 256.0).collect()))
}

/// Reads an 8-bit single-channel PNG as raw values.
pub fn read_grey8_png(path: &Path) -> Result<(usize, usize, Vec<u8>), PngError> {
    let g = decode_grey(path)?;
    if g.bit_depth != 8 {
        return Err(PngError::Layout { path: path.into(), expected: 8, got: format!("{}-bit grey", g.bit_depth) });
    }
    Ok((g.width, g.height, g.data.iter().map(|&x| x as u8).collect()))
}

/// Encodes raw samples as PNG bytes; `path` names the file in errors.
pub(crate) fn encode(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<Vec<u8>, PngError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width as u32, height as u32);
        enc.set_color(color);
        enc.set_depth(depth);
        let err = |e: png::EncodingError| PngError::Encode { path: path.into(), reason: e.to_string() };
        let mut w = enc.write_header().map_err(err)?;
        w.write_image_data(data).map_err(err)?;
    }
    Ok(out)
}

/// KITTI encoding of one depth value: `round(d·256)` clamped to u16; ≤0 or non-finite → 0.
pub fn depth_to_kitti_u16(depth_m: f32) -> u16 {
    if depth_m.is_finite() && depth_m > 0.0 {
        (depth_m as f64 * 256.0).round().clamp(0.0, 65535.0) as u16
    } else {
        0
    }
}

/// KITTI depth PNG bytes of a depth map.
pub fn encode_depth_png(path: &Path, map: &DepthMap) -> Result<Vec<u8>, PngError> {
    let mut bytes = Vec::with_capacity(map.data_m.len() * 2);
    for &d in &map.data_m {
        bytes.extend_from_slice(&depth_to_kitti_u16(d).to_be_bytes());
    }
    encode(path, map.width, map.height, png::ColorType::Grayscale, png::BitDepth::Sixteen, &bytes)
}

/// Writes a depth map as a KITTI depth PNG, atomically.
pub fn write_depth_png(path: &Path, map: &DepthMap) -> Result<(), PngError> {
    let png = encode_depth_png(path, map)?;
    super::write_atomic(path, &png).map_err(|source| PngError::Io { path: path.into(), source })
}

/// 8-bit grey PNG bytes.
pub fn encode_grey8_png(path: &Path, width: usize, height: usize, data: &[u8]) -> Result<Vec<u8>, PngError> {
    encode(path, width, height, png::ColorType::Grayscale, png::BitDepth::Eight, data)
}

/// Writes 8-bit grey pixels, atomically.
pub fn write_grey8_png(path: &Path, width: usize, height: usize, data: &[u8]) -> Result<(), PngError> {
    let png = encode_grey8_png(path, width, height, data)?;
    super::write_atomic(path, &png).map_err(|source| PngError::Io { path: path.into(), source })
}

/// Width and height of a PNG, from its header only (checked against the image-size limits).
pub fn png_size(path: &Path) -> Result<(usize, usize), PngError> {
    let reader = open_png(path)?;
    let info = reader.info();
    Ok((info.width as usize, info.height as usize))
}

/// RGB8 PNG bytes of interleaved pixels.
pub fn encode_rgb8_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>, PngError> {
    encode(path, width, height, png::ColorType::Rgb, png::BitDepth::Eight, rgb)
}

/// Writes interleaved RGB8 pixels as a PNG, atomically.
pub fn write_rgb8_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<(), PngError> {
    let out = encode_rgb8_png(path, width, height, rgb)?;
    super::write_atomic(path, &out).map_err(|source| PngError::Io { path: path.into(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_png_round_trip_and_quantisation() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        let m = DepthMap::from_vec(3, 2, vec![0.0, 1.0, 80.5, 65535.0 / 256.0, -3.0, f32::NAN]);
        write_depth_png(&p, &m).unwrap();
        let r = read_depth_png(&p).unwrap();
        assert_eq!(r.data_m, vec![0.0, 1.0, 80.5, 65535.0 / 256.0, 0.0, 0.0]);
        assert_eq!(depth_to_kitti_u16(10.0), 2560);
        assert_eq!(depth_to_kitti_u16(1e9), 65535);
        // An 8-bit PNG is not a depth PNG.
        let q = dir.path().join("g.png");
        write_grey8_png(&q, 2, 1, &[1, 2]).unwrap();
        assert!(read_depth_png(&q).unwrap_err().to_string().contains("16-bit"));
        assert_eq!(read_grey8_png(&q).unwrap(), (2, 1, vec![1, 2]));
        let e = read_depth_png(&dir.path().join("missing.png")).unwrap_err().to_string();
        assert!(e.contains("missing.png"), "{e}");
    }
}
