//! [`WorldStyle`] as TOML: the files of `groco synth --style PATH.toml` (sections `[traffic]`
//! `[people]` `[scenery]` `[road]` `[light]` `[sensor]` `[camera]`; missing fields take the varied
//! defaults) and the `style.toml` a styled world records at its root.

use std::path::{Path, PathBuf};

use crate::world::WorldStyle;

#[derive(Debug, thiserror::Error)]
pub enum StyleFileError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// TOML syntax, an unknown field or a wrong type (toml's message names the key and its line).
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    /// A range out of bounds ([`WorldStyle::validate`] names the field).
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// Parses and validates a style; `path` only names the source in errors.
pub fn parse_style(text: &str, path: &Path) -> Result<WorldStyle, StyleFileError> {
    let style: WorldStyle = toml::from_str(text).map_err(|e| StyleFileError::Parse {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    style.validate().map_err(|message| StyleFileError::Invalid { path: path.to_path_buf(), message })?;
    Ok(style)
}

/// Reads a style file.
pub fn read_style(path: &Path) -> Result<WorldStyle, StyleFileError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| StyleFileError::Io { path: path.to_path_buf(), source })?;
    parse_style(&text, path)
}

/// The style as a complete TOML document (every field), readable back by [`parse_style`].
pub fn style_toml(style: &WorldStyle) -> String {
    toml::to_string(style).expect("a WorldStyle serialises to TOML")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::StylePreset;

    #[test]
    fn presets_round_trip_and_partial_files_take_the_varied_defaults() {
        for p in [StylePreset::Classic, StylePreset::Varied, StylePreset::Harsh] {
            let text = style_toml(&p.style());
            for section in ["[traffic]", "[people]", "[scenery]", "[road]", "[light]", "[sensor]", "[camera]"] {
                assert!(text.contains(section), "{section} missing:\n{text}");
            }
            assert_eq!(parse_style(&text, Path::new("p.toml")).unwrap(), p.style());
        }
        let s = parse_style("[sensor]\njpeg_prob = 1\nnoise_sigma = [2, 3]\n", Path::new("s.toml")).unwrap();
        assert_eq!((s.sensor.jpeg_prob, s.sensor.noise_sigma), (1.0, (2.0, 3.0)));
        assert_eq!(s.sensor.blur_px, WorldStyle::varied().sensor.blur_px);
        assert_eq!(s.traffic, WorldStyle::varied().traffic);
    }

    #[test]
    fn errors_name_the_file_and_the_field() {
        let p = Path::new("my_style.toml");
        let e = parse_style("[sensor]\nnoise_sigmaa = [1, 2]\n", p).unwrap_err().to_string();
        assert!(e.contains("my_style.toml") && e.contains("noise_sigmaa"), "{e}");
        let e = parse_style("[road]\nasphalt_tone = \"dark\"\n", p).unwrap_err().to_string();
        assert!(e.contains("my_style.toml") && e.contains("asphalt_tone"), "{e}");
        let e = parse_style("[light]\nfog_prob = 1.5\n", p).unwrap_err().to_string();
        assert!(e.contains("my_style.toml") && e.contains("light.fog_prob"), "{e}");
        let e = read_style(Path::new("/nonexistent/style.toml")).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/style.toml"), "{e}");
    }
}
