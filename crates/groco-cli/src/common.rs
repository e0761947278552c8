//! Helpers shared by the subcommands: checks of image sizes, one-line summaries of depth maps.

use anyhow::{bail, Result};

/// Checks an output size: both positive.
pub fn check_size(width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 {
        bail!("--width and --height must be positive, got {width}x{height}");
    }
    Ok(())
}

/// Checks a network input size: both positive multiples of 32 (the encoder's five halvings).
pub fn check_network_size(width: usize, height: usize) -> Result<()> {
    if height == 0 || width == 0 || !height.is_multiple_of(32) || !width.is_multiple_of(32) {
        bail!("--width {width} / --height {height}: both must be positive multiples of 32");
    }
    Ok(())
}

/// Prints a one-line summary of a depth map.
pub fn describe(name: &str, map: &groco_core::DepthMap) -> String {
    let valid: Vec<f32> = map.data_m.iter().copied().filter(|&d| d > 0.0).collect();
    if valid.is_empty() {
        return format!("{name}: {}x{}, no valid pixel", map.width, map.height);
    }
    let min = valid.iter().copied().fold(f32::INFINITY, f32::min);
    let max = valid.iter().copied().fold(0f32, f32::max);
    format!(
        "{name}: {}x{}, {} valid pixels ({:.1}%), {:.3}..{:.3} m",
        map.width,
        map.height,
        valid.len(),
        100.0 * valid.len() as f64 / map.data_m.len() as f64,
        min,
        max
    )
}
