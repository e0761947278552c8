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
    #[error("{path}: PLY header line {line}: {reason}")]
    Header { path: PathBuf, line: usize, reason: String },
    #[error("{path}: the PLY header has no end (no `end_header` line)")]
    NoEndHeader { path: PathBuf },
    #[error("{path}: {vertices} vertices need {expected} bytes of data after the header, the file has {got}")]
    DataLength { path: PathBuf, vertices: u64, expected: u64, got: u64 },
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

/// The header lines expected after `element vertex N`, with the type names PLY allows for them.
const PROPERTIES: [(&[&str], &str); 6] = [
    (&["float", "float32"], "x"),
    (&["float", "float32"], "y"),
    (&["float", "float32"], "z"),
    (&["uchar", "uint8"], "red"),
    (&["uchar", "uint8"], "green"),
    (&["uchar", "uint8"], "blue"),
];

/// Reads a PLY in exactly the layout [`write_ply`] produces: `format binary_little_endian 1.0`,
/// one `element vertex N` with the properties `float x, y, z` and `uchar red, green, blue` in
/// that order (`float32`/`uint8` spellings and `comment`/`obj_info` lines accepted), and exactly
/// `15·N` data bytes. Anything else is an error naming the file and the line.
pub fn read_ply(path: &Path) -> Result<crate::geometry::pointcloud::ColoredPoints, PlyError> {
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io { path: path.into(), source })?;
    let header_err = |line: usize, reason: String| PlyError::Header { path: path.into(), line, reason };

    // Split the header into lines, up to and including `end_header`.
    let mut pos = 0usize;
    let mut lines: Vec<String> = Vec::new();
    loop {
        let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(PlyError::NoEndHeader { path: path.into() });
        };
        let raw = &bytes[pos..pos + nl];
        pos += nl + 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| header_err(lines.len() + 1, "not ASCII text".into()))?
            .trim_end_matches('\r')
            .to_string();
        let done = line.trim() == "end_header";
        lines.push(line);
        if done {
            break;
        }
        if lines.len() > 10_000 || pos > 1 << 20 {
            return Err(PlyError::NoEndHeader { path: path.into() });
        }
    }

    // Meaningful lines (comments dropped), with their 1-based line numbers.
    let mut it = lines
        .iter()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split_whitespace().collect::<Vec<_>>()))
        .filter(|(_, w)| !matches!(w.first(), Some(&"comment") | Some(&"obj_info")));
    let mut next = |what: &str| -> Result<(usize, Vec<&str>), PlyError> {
        it.next().ok_or_else(|| header_err(lines.len(), format!("header ends before {what}")))
    };

    let (n, w) = next("`ply`")?;
    if n != 1 || w != ["ply"] {
        return Err(header_err(n, format!("expected `ply` as the first line, got {:?}", lines[n - 1])));
    }
    let (n, w) = next("the format line")?;
    if w != ["format", "binary_little_endian", "1.0"] {
        return Err(header_err(n, format!("expected `format binary_little_endian 1.0`, got {:?}", lines[n - 1])));
    }
    let (n, w) = next("`element vertex N`")?;
    let vertices: u64 = match w.as_slice() {
        ["element", "vertex", count] => {
            count.parse().map_err(|_| header_err(n, format!("vertex count {count:?} is not a non-negative integer")))?
        }
        _ => return Err(header_err(n, format!("expected `element vertex N`, got {:?}", lines[n - 1]))),
    };
    for (types, name) in PROPERTIES {
        let (n, w) = next(&format!("`property {} {name}`", types[0]))?;
        let ok = w.len() == 3 && w[0] == "property" && types.contains(&w[1]) && w[2] == name;
        if !ok {
            return Err(header_err(n, format!("expected `property {} {name}`, got {:?}", types[0], lines[n - 1])));
        }
    }
    let (n, w) = next("`end_header`")?;
    if w != ["end_header"] {
        return Err(header_err(
            n,
            format!(
                "expected `end_header` (only x y z float, red green blue uchar vertices are supported), got {:?}",
                lines[n - 1]
            ),
        ));
    }

    let data = &bytes[pos..];
    let expected = vertices.checked_mul(VERTEX_BYTES as u64);
    if expected != Some(data.len() as u64) {
        return Err(PlyError::DataLength {
            path: path.into(),
            vertices,
            expected: expected.unwrap_or(u64::MAX),
            got: data.len() as u64,
        });
    }
    let mut points = Vec::with_capacity(vertices as usize);
    let mut colors = Vec::with_capacity(vertices as usize);
    for v in data.chunks_exact(VERTEX_BYTES) {
        let f = |i: usize| f32::from_le_bytes([v[i], v[i + 1], v[i + 2], v[i + 3]]);
        points.push([f(0), f(4), f(8)]);
        colors.push([v[12], v[13], v[14]]);
    }
    Ok((points, colors))
}
