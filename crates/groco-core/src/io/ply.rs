//! Coloured point clouds as binary little-endian PLY (`x y z` float, `red green blue` uchar per
//! vertex), the layout MeshLab, CloudCompare, Open3D and plyfile read; `groco infer` writes one
//! per image, in the camera frame (`docs/conventions.md`).

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {points} points but {colors} colours: one colour per point is needed")]
    LengthMismatch { path: PathBuf, points: usize, colors: usize },
}

/// Bytes per vertex: three little-endian f32 and three u8.
const VERTEX_BYTES: usize = 15;

/// The exact header written for `n` vertices (PLY 1.0, binary little endian).
pub fn ply_header(n: usize) -> String {
    format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {n}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
}

/// Writes `points` (metres) with one RGB colour each as a binary little-endian PLY, atomically
/// (temp file + rename). Values are written as given (non-finite coordinates included).
pub fn write_ply(path: &Path, points: &[[f32; 3]], colors: &[[u8; 3]]) -> Result<(), PlyError> {
    if points.len() != colors.len() {
        return Err(PlyError::LengthMismatch { path: path.into(), points: points.len(), colors: colors.len() });
    }
    let header = ply_header(points.len());
    let mut bytes = Vec::with_capacity(header.len() + points.len() * VERTEX_BYTES);
    bytes.extend_from_slice(header.as_bytes());
    for (p, c) in points.iter().zip(colors) {
        for x in p {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        bytes.extend_from_slice(c);
    }
    super::write_atomic(path, &bytes).map_err(|source| PlyError::Io { path: path.into(), source })
}
