//! Colour PNG reading into interleaved RGB8 (grey, grey+alpha, RGB, RGBA; 8- or 16-bit).

use std::path::Path;

use super::depth_png::PngError;

/// An interleaved RGB8 image.
#[derive(Clone, Debug, PartialEq)]
pub struct Rgb8 {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

/// Width and height of a PNG, from its header only.
pub fn png_size(path: &Path) -> Result<(usize, usize), PngError> {
    let f = std::fs::File::open(path).map_err(|source| PngError::Io { path: path.into(), source })?;
    let reader = png::Decoder::new(std::io::BufReader::new(f))
        .read_info()
        .map_err(|e| PngError::Decode { path: path.into(), reason: e.to_string() })?;
    let info = reader.info();
    Ok((info.width as usize, info.height as usize))
}

/// Reads any PNG as RGB8 (alpha dropped, grey replicated, 16-bit reduced to its high byte).
pub fn read_rgb8_png(path: &Path) -> Result<Rgb8, PngError> {
    let file = std::fs::File::open(path).map_err(|source| PngError::Io { path: path.into(), source })?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().map_err(|e| PngError::Decode { path: path.into(), reason: e.to_string() })?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info =
        reader.next_frame(&mut buf).map_err(|e| PngError::Decode { path: path.into(), reason: e.to_string() })?;
    let (w, h) = (info.width as usize, info.height as usize);
    let ch = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => return Err(PngError::Layout { path: path.into(), expected: 8, got: format!("{other:?}") }),
    };
    let mut data = Vec::with_capacity(w * h * 3);
    for px in buf[..w * h * ch].chunks_exact(ch) {
        match ch {
            1 | 2 => data.extend_from_slice(&[px[0], px[0], px[0]]),
            _ => data.extend_from_slice(&px[..3]),
        }
    }
    Ok(Rgb8 { width: w, height: h, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_rgb_and_grey() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        crate::io::colormap::write_rgb8_png(&p, 2, 1, &[1, 2, 3, 4, 5, 6]).unwrap();
        assert_eq!(read_rgb8_png(&p).unwrap(), Rgb8 { width: 2, height: 1, data: vec![1, 2, 3, 4, 5, 6] });
        let g = dir.path().join("g.png");
        crate::io::depth_png::write_grey8_png(&g, 1, 1, &[9]).unwrap();
        assert_eq!(read_rgb8_png(&g).unwrap().data, vec![9, 9, 9]);
        assert!(read_rgb8_png(&dir.path().join("nope.png")).unwrap_err().to_string().contains("nope.png"));
    }
}
