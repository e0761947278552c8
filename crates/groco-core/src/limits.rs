//! The documented resource limits of groco's readers and image allocations (docs/cli.md, Limits):
//! what a legitimate input can need, so that a hostile or corrupt file is refused with its name
//! before memory is allocated for it, instead of exhausting the machine.

/// The longest image side accepted anywhere (pixels): `--width`/`--height`, image headers,
/// calibration and camera-file sizes. 16384 is 8× DDAD's 1936 px width.
pub const MAX_IMAGE_SIDE_PX: usize = 16_384;

/// The most pixels an image may have (64 Mpx, 64·2²⁰): a float32 map of it is 256 MiB.
pub const MAX_IMAGE_PIXELS: usize = 64 << 20;

/// The most points accepted in one LiDAR sweep (KITTI `.bin`, DDAD `.npz`): 2²¹ ≈ 2.1 M, over
/// 15× a KITTI HDL-64E sweep (~120 k) and 50× a DDAD sweep (~40 k).
pub const MAX_LIDAR_POINTS: usize = 1 << 21;

/// The most columns accepted per point of a DDAD `.npz` sweep (DGP writes 4: X, Y, Z, INTENSITY),
/// so that a sweep is at most 2²¹ × 8 × 8 bytes = 128 MiB as float64.
pub const MAX_LIDAR_COLUMNS: usize = 8;

/// The largest `.npy` header accepted (bytes); NumPy writes 64–128 bytes, format 2.0 allows 4 GiB.
pub const MAX_NPY_HEADER_BYTES: usize = 64 << 10;

/// The largest DGP JSON file accepted (dataset index, scene, calibration): 256 MiB, over 100×
/// a full DDAD scene file.
pub const MAX_JSON_BYTES: u64 = 256 << 20;

/// The largest text input accepted (calibration, `camera.toml`, split list): 64 MiB, over 20×
/// the largest Monodepth2 split list.
pub const MAX_TEXT_BYTES: u64 = 64 << 20;

/// The largest PNG/JPEG file and decoded buffer accepted (bytes): a 16-bit RGBA image of
/// [`MAX_IMAGE_PIXELS`] (8 bytes a pixel), 512 MiB.
pub const MAX_IMAGE_BYTES: u64 = (MAX_IMAGE_PIXELS as u64) * 8;

/// An image size beyond [`MAX_IMAGE_SIDE_PX`] / [`MAX_IMAGE_PIXELS`], or zero; `what` names
/// where the size comes from (a flag, a file and key).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what}: {}", self.reason())]
pub struct ImageSizeError {
    pub what: String,
    pub width: usize,
    pub height: usize,
}

impl ImageSizeError {
    /// What is wrong with the size, without `what` (for messages that name the origin themselves).
    pub fn reason(&self) -> String {
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 {
            format!("image size {w}x{h} has no pixels")
        } else {
            format!(
                "image size {w}x{h} is over the limit of {MAX_IMAGE_SIDE_PX} pixels a side and {MAX_IMAGE_PIXELS} \
                 pixels (64 Mpx) in all"
            )
        }
    }
}

/// Checks an image size against the limits; `what` names its origin (a flag, a file and key).
pub fn check_image_size(width: usize, height: usize, what: &str) -> Result<(), ImageSizeError> {
    let pixels = width.checked_mul(height);
    let too_large =
        width > MAX_IMAGE_SIDE_PX || height > MAX_IMAGE_SIDE_PX || pixels.is_none_or(|p| p > MAX_IMAGE_PIXELS);
    if width == 0 || height == 0 || too_large {
        return Err(ImageSizeError { what: what.to_string(), width, height });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_size_limits() {
        assert!(check_image_size(1936, 1216, "x").is_ok());
        assert!(check_image_size(MAX_IMAGE_SIDE_PX, MAX_IMAGE_PIXELS / MAX_IMAGE_SIDE_PX, "x").is_ok());
        let e = check_image_size(MAX_IMAGE_SIDE_PX + 1, 1, "--width").unwrap_err().to_string();
        assert!(e.starts_with("--width: image size 16385x1 is over the limit"), "{e}");
        let e = check_image_size(8192, 8193, "cam.toml").unwrap_err().to_string();
        assert!(e.contains("8192x8193") && e.contains("64 Mpx"), "{e}");
        assert!(check_image_size(usize::MAX, usize::MAX, "x").is_err());
        let e = check_image_size(0, 5, "--height").unwrap_err().to_string();
        assert!(e.contains("0x5") && e.contains("no pixels"), "{e}");
    }
}
