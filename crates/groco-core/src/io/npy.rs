//! NumPy `.npy` (format 1.0/2.0/3.0) reading of little-endian float32/float64/uint8/uint16
//! arrays, of one array of a `.npz` archive, and writing of float32 C-order arrays, readable by
//! `numpy.load`.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::geometry::depth_map::DepthMap;

#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a .npy file ({reason})")]
    Format { path: PathBuf, reason: String },
    #[error("{path}: unsupported dtype {descr:?} (supported: <f4, <f8, |u1, <u2)")]
    Dtype { path: PathBuf, descr: String },
    #[error("{path}: expected a 2-D array (H, W) or (1, H, W), got shape {shape:?}")]
    Shape { path: PathBuf, shape: Vec<usize> },
    #[error("{path}: {reason}")]
    Npz { path: PathBuf, reason: String },
}

/// A decoded array, converted to f64 for uniform handling, with its shape.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
    /// NumPy dtype descriptor as found in the header, e.g. `<f4`.
    pub descr: String,
}

fn header_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let k = format!("'{key}'");
    let start = header.find(&k)? + k.len();
    let rest = header[start..].trim_start().strip_prefix(':')?.trim_start();
    Some(rest)
}

/// Parses `.npy` bytes; `path` is used for error messages only.
pub fn parse_npy(bytes: &[u8], path: &Path) -> Result<NpyArray, NpyError> {
    let fmt = |reason: &str| NpyError::Format { path: path.to_path_buf(), reason: reason.to_string() };
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(fmt("missing \\x93NUMPY magic"));
    }
    let major = bytes[6];
    let (hlen, hstart) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(fmt("truncated header"));
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(fmt(&format!("unknown format version {v}"))),
    };
    let header = bytes.get(hstart..hstart + hlen).ok_or_else(|| fmt("truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| fmt("header is not text"))?;
    let descr = header_value(header, "descr")
        .and_then(|r| {
            let q = r.chars().next()?;
            let r = &r[q.len_utf8()..];
            r.find(q).map(|e| r[..e].to_string())
        })
        .ok_or_else(|| fmt("no 'descr' in header"))?;
    let fortran = header_value(header, "fortran_order")
        .map(|r| r.starts_with("True"))
        .ok_or_else(|| fmt("no 'fortran_order' in header"))?;
    if fortran {
        return Err(fmt("Fortran-order arrays are not supported"));
    }
    let shape_txt = header_value(header, "shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.find(')').map(|e| &r[..e]))
        .ok_or_else(|| fmt("no 'shape' in header"))?;
    let mut shape = Vec::new();
    for s in shape_txt.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        shape.push(s.parse::<usize>().map_err(|_| fmt(&format!("bad shape entry {s:?}")))?);
    }
    let n = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| fmt(&format!("shape {shape:?} is too large")))?;
    let body = &bytes[hstart + hlen..];
    let elem = match descr.as_str() {
        "<f4" | "<f8" | "<u2" => descr[2..].parse::<usize>().unwrap(),
        "|u1" | "<u1" | "|b1" => 1,
        _ => return Err(NpyError::Dtype { path: path.to_path_buf(), descr }),
    };
    let nbytes = n.checked_mul(elem).ok_or_else(|| fmt(&format!("shape {shape:?} is too large")))?;
    if body.len() < nbytes {
        return Err(fmt(&format!("data truncated: {} bytes for {} elements of {}", body.len(), n, descr)));
    }
    let body = &body[..nbytes];
    let data: Vec<f64> = match descr.as_str() {
        "<f4" => body.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect(),
        "<f8" => body.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect(),
        "<u2" => body.chunks_exact(2).map(|c| u16::from_le_bytes(c.try_into().unwrap()) as f64).collect(),
        _ => body.iter().map(|&b| b as f64).collect(),
    };
    Ok(NpyArray { shape, data, descr })
}

/// Reads an `.npy` file.
pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    let bytes = std::fs::read(path).map_err(|source| NpyError::Io { path: path.to_path_buf(), source })?;
    parse_npy(&bytes, path)
}

/// Reads a 2-D (H, W) or (1, H, W) array as a float32 depth map.
pub fn read_depth_npy(path: &Path) -> Result<DepthMap, NpyError> {
    let a = read_npy(path)?;
    let (h, w) = match a.shape.as_slice() {
        [h, w] | [1, h, w] | [h, w, 1] => (*h, *w),
        _ => return Err(NpyError::Shape { path: path.to_path_buf(), shape: a.shape }),
    };
    Ok(DepthMap::from_vec(w, h, a.data.iter().map(|&x| x as f32).collect()))
}

/// Encodes a float32 C-order array of the given shape as `.npy` (format 1.0) bytes.
pub fn encode_npy_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    assert_eq!(shape.iter().product::<usize>(), data.len(), "encode_npy_f32: shape/data mismatch");
    let shape_txt = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!("({})", shape.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // Pad so that magic(6)+version(2)+len(2)+header is a multiple of 64, ending in '\n'.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for x in data {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// Writes a depth map as a float32 (H, W) `.npy`, atomically.
pub fn write_depth_npy(path: &Path, map: &DepthMap) -> Result<(), NpyError> {
    let bytes = encode_npy_f32(&[map.height, map.width], &map.data_m);
    super::write_atomic(path, &bytes).map_err(|source| NpyError::Io { path: path.to_path_buf(), source })
}

/// Largest decompressed `.npy` member we agree to read from an `.npz` (guards against zip bombs).
pub const MAX_NPZ_MEMBER_BYTES: u64 = 1 << 31;

/// Reads array `key` (member `<key>.npy`) of a NumPy `.npz` (stored or deflated zip).
pub fn read_npz(path: &Path, key: &str) -> Result<NpyArray, NpyError> {
    let npz = |reason: String| NpyError::Npz { path: path.to_path_buf(), reason };
    let file = std::fs::File::open(path).map_err(|source| NpyError::Io { path: path.to_path_buf(), source })?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .map_err(|e| npz(format!("not a readable .npz (zip) archive: {e}")))?;
    let member = format!("{key}.npy");
    let names: Vec<String> = zip.file_names().map(str::to_string).collect();
    let mut f = match zip.by_name(&member) {
        Ok(f) => f,
        Err(zip::result::ZipError::FileNotFound) => {
            let mut keys: Vec<_> = names.iter().map(|n| n.strip_suffix(".npy").unwrap_or(n)).collect();
            keys.sort();
            return Err(npz(format!("no array {key:?} (has: {})", keys.join(", "))));
        }
        Err(e) => return Err(npz(format!("array {key:?}: {e}"))),
    };
    if f.size() > MAX_NPZ_MEMBER_BYTES {
        return Err(npz(format!("array {key:?} is {} bytes, over the {MAX_NPZ_MEMBER_BYTES}-byte limit", f.size())));
    }
    let mut bytes = Vec::with_capacity(f.size() as usize);
    (&mut f).take(MAX_NPZ_MEMBER_BYTES + 1).read_to_end(&mut bytes).map_err(|e| npz(format!("array {key:?}: {e}")))?;
    if bytes.len() as u64 > MAX_NPZ_MEMBER_BYTES {
        return Err(npz(format!("array {key:?} is over the {MAX_NPZ_MEMBER_BYTES}-byte limit")));
    }
    let mut label = path.as_os_str().to_owned();
    label.push(format!(":{member}"));
    parse_npy(&bytes, Path::new(&label))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_f32() {
        let m = DepthMap::from_vec(3, 2, vec![0.0, 1.5, -2.0, 1e-7, 80.0, f32::MAX]);
        let bytes = encode_npy_f32(&[2, 3], &m.data_m);
        assert_eq!((10 + u16::from_le_bytes([bytes[8], bytes[9]]) as usize) % 64, 0);
        let a = parse_npy(&bytes, Path::new("x.npy")).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.descr, "<f4");
        assert_eq!(a.data.iter().map(|&x| x as f32).collect::<Vec<_>>(), m.data_m);
    }

    #[test]
    fn known_numpy_header_bytes() {
        // What numpy 1.x/2.x writes for np.zeros((2,3), np.float32): header text is fixed.
        let bytes = encode_npy_f32(&[2, 3], &[0.0; 6]);
        let h = std::str::from_utf8(&bytes[10..10 + u16::from_le_bytes([bytes[8], bytes[9]]) as usize]).unwrap();
        assert!(h.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"));
        assert!(h.ends_with('\n'));
    }

    #[test]
    fn hostile_headers_do_not_panic() {
        let p = Path::new("h.npy");
        for header in [
            "{'descr': \u{e9}<f4\u{e9}, 'fortran_order': False, 'shape': (2, 3), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (18446744073709551615, 3), }",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (4611686018427387904,), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (2, x), }",
            "{'descr': '<f4'",
        ] {
            let mut b = b"\x93NUMPY\x01\x00".to_vec();
            b.extend_from_slice(&(header.len() as u16).to_le_bytes());
            b.extend_from_slice(header.as_bytes());
            assert!(parse_npy(&b, p).is_err(), "{header}");
        }
    }

    #[test]
    fn rejects_bad_input_clearly() {
        let p = Path::new("bad.npy");
        let e = parse_npy(b"hello world!", p).unwrap_err().to_string();
        assert!(e.contains("bad.npy") && e.contains("magic"), "{e}");
        let mut bytes = encode_npy_f32(&[4, 4], &[1.0; 16]);
        bytes.truncate(bytes.len() - 3);
        let e = parse_npy(&bytes, p).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        let bytes = encode_npy_f32(&[2, 2, 2], &[1.0; 8]);
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("three.npy");
        std::fs::write(&f, bytes).unwrap();
        let e = read_depth_npy(&f).unwrap_err().to_string();
        assert!(e.contains("shape"), "{e}");
    }
}
