//! NumPy `.npy` (format 1.0/2.0/3.0) reading of little-endian float32/float64/uint8/uint16
//! arrays, of one array of a `.npz` archive, and writing of float32 C-order arrays, readable by
//! `numpy.load`. Reading is bounded: the header's shape is checked against a limit (and the
//! caller's expectations) before any data is read, and only the data it announces is read.

use std::io::{BufReader, Cursor, Read};
use std::path::{Path, PathBuf};

use crate::geometry::depth_map::DepthMap;
use crate::io::open_regular;
use crate::limits::{check_image_size, MAX_IMAGE_PIXELS, MAX_NPY_HEADER_BYTES};

/// The most elements accepted in an `.npy` array by default: a depth map of the largest
/// accepted image ([`MAX_IMAGE_PIXELS`]); held as f64 that is 512 MiB.
pub const MAX_NPY_ELEMENTS: usize = MAX_IMAGE_PIXELS;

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
    #[error("{path}: refused: {reason}")]
    TooLarge { path: PathBuf, reason: String },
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

/// A parsed `.npy` header: the array's dtype and shape, known before any data is read, so that a
/// caller can refuse an array it cannot legitimately need before memory is allocated for it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NpyHeader {
    /// NumPy dtype descriptor, e.g. `<f4`.
    pub descr: String,
    pub shape: Vec<usize>,
    /// The product of `shape` (1 for a 0-d array).
    pub elements: usize,
    /// Bytes per element of `descr`.
    pub element_bytes: usize,
    /// Bytes before the data: magic, version, length and header text.
    pub data_offset: usize,
}

impl NpyHeader {
    /// Bytes of array data that follow the header (`elements · element_bytes`, no overflow:
    /// checked when the header was parsed).
    pub fn data_bytes(&self) -> usize {
        self.elements * self.element_bytes
    }
}

/// Reads and parses the header from the start of `r`; `path` names the file in errors.
fn read_header(r: &mut impl Read, path: &Path) -> Result<NpyHeader, NpyError> {
    let fmt = |reason: &str| NpyError::Format { path: path.to_path_buf(), reason: reason.to_string() };
    let io = |source| NpyError::Io { path: path.to_path_buf(), source };
    let mut pre = Vec::with_capacity(12);
    r.by_ref().take(10).read_to_end(&mut pre).map_err(io)?;
    if pre.len() < 10 || &pre[..6] != b"\x93NUMPY" {
        return Err(fmt("missing \\x93NUMPY magic"));
    }
    let (hlen, hstart) = match pre[6] {
        1 => (u16::from_le_bytes([pre[8], pre[9]]) as usize, 10),
        2 | 3 => {
            r.by_ref().take(2).read_to_end(&mut pre).map_err(io)?;
            if pre.len() < 12 {
                return Err(fmt("truncated header"));
            }
            (u32::from_le_bytes([pre[8], pre[9], pre[10], pre[11]]) as usize, 12)
        }
        v => return Err(fmt(&format!("unknown format version {v}"))),
    };
    if hlen > MAX_NPY_HEADER_BYTES {
        return Err(fmt(&format!("header of {hlen} bytes is over the {MAX_NPY_HEADER_BYTES}-byte limit")));
    }
    let mut header = Vec::with_capacity(hlen);
    r.by_ref().take(hlen as u64).read_to_end(&mut header).map_err(io)?;
    if header.len() < hlen {
        return Err(fmt("truncated header"));
    }
    let header = std::str::from_utf8(&header).map_err(|_| fmt("header is not text"))?;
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
    let too_large = || fmt(&format!("shape {shape:?} is too large"));
    let elements = shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)).ok_or_else(too_large)?;
    let element_bytes = match descr.as_str() {
        "<f8" => 8,
        "<f4" => 4,
        "<u2" => 2,
        "|u1" | "<u1" | "|b1" => 1,
        _ => return Err(NpyError::Dtype { path: path.to_path_buf(), descr }),
    };
    elements.checked_mul(element_bytes).ok_or_else(too_large)?;
    Ok(NpyHeader { descr, shape, elements, element_bytes, data_offset: hstart + hlen })
}

/// Reads one array from `r`: the header, then `accept` (which returns the error to give) and the
/// `max_elements` limit are checked on it, then only the data it announces is read. `known_len` is the total size when known (a
/// file, a buffer), for an early truncation check; without it, memory grows with the data read.
fn read_array(
    r: &mut impl Read,
    path: &Path,
    known_len: Option<u64>,
    max_elements: usize,
    accept: impl FnOnce(&NpyHeader) -> Result<(), NpyError>,
) -> Result<NpyArray, NpyError> {
    let h = read_header(r, path)?;
    // The caller's own expectations first (their messages are the most specific), then the limit.
    accept(&h)?;
    if h.elements > max_elements {
        return Err(NpyError::TooLarge {
            path: path.to_path_buf(),
            reason: format!("shape {:?} has {} elements, over the limit of {max_elements}", h.shape, h.elements),
        });
    }
    let nbytes = h.data_bytes();
    let truncated = |got: u64| NpyError::Format {
        path: path.to_path_buf(),
        reason: format!("data truncated: {got} bytes for {} elements of {}", h.elements, h.descr),
    };
    let mut body = Vec::new();
    if let Some(len) = known_len {
        let have = len.saturating_sub(h.data_offset as u64);
        if have < nbytes as u64 {
            return Err(truncated(have));
        }
        body.reserve_exact(nbytes);
    }
    r.take(nbytes as u64).read_to_end(&mut body).map_err(|source| NpyError::Io { path: path.to_path_buf(), source })?;
    if body.len() < nbytes {
        return Err(truncated(body.len() as u64));
    }
    let data: Vec<f64> = match h.descr.as_str() {
        "<f4" => body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64).collect(),
        "<f8" => body.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk"))).collect(),
        "<u2" => body.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]]) as f64).collect(),
        _ => body.iter().map(|&b| b as f64).collect(),
    };
    Ok(NpyArray { shape: h.shape, data, descr: h.descr })
}

/// Parses `.npy` bytes (at most [`MAX_NPY_ELEMENTS`] elements); `path` names the file in errors.
pub fn parse_npy(bytes: &[u8], path: &Path) -> Result<NpyArray, NpyError> {
    read_array(&mut Cursor::new(bytes), path, Some(bytes.len() as u64), MAX_NPY_ELEMENTS, |_| Ok(()))
}

/// Reads an `.npy` file whose header passes `accept` and announces at most `max_elements`
/// elements; only the announced data is read, and only from a regular file.
pub fn read_npy_with(
    path: &Path,
    max_elements: usize,
    accept: impl FnOnce(&NpyHeader) -> Result<(), NpyError>,
) -> Result<NpyArray, NpyError> {
    let io = |source| NpyError::Io { path: path.to_path_buf(), source };
    let file = open_regular(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    read_array(&mut BufReader::new(file), path, Some(len), max_elements, accept)
}

/// Reads an `.npy` file of at most [`MAX_NPY_ELEMENTS`] elements.
pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    read_npy_with(path, MAX_NPY_ELEMENTS, |_| Ok(()))
}

/// The (height, width) of a depth-map shape (H, W), (1, H, W) or (H, W, 1).
fn depth_shape(shape: &[usize]) -> Option<(usize, usize)> {
    match shape {
        [h, w] | [1, h, w] | [h, w, 1] => Some((*h, *w)),
        _ => None,
    }
}

/// Reads a 2-D (H, W) or (1, H, W) array as a float32 depth map; the shape is checked against
/// the image-size limits ([`check_image_size`]) before the data is read.
pub fn read_depth_npy(path: &Path) -> Result<DepthMap, NpyError> {
    let a = read_npy_with(path, MAX_NPY_ELEMENTS, |h| {
        let (height, width) = depth_shape(&h.shape)
            .ok_or_else(|| NpyError::Shape { path: path.to_path_buf(), shape: h.shape.clone() })?;
        check_image_size(width, height, "depth map")
            .map_err(|e| NpyError::TooLarge { path: path.to_path_buf(), reason: e.to_string() })
    })?;
    let (h, w) = depth_shape(&a.shape).expect("checked on the header");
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

/// Reads array `key` (member `<key>.npy`) of a NumPy `.npz` (stored or deflated zip), at most
/// [`MAX_NPY_ELEMENTS`] elements.
pub fn read_npz(path: &Path, key: &str) -> Result<NpyArray, NpyError> {
    read_npz_with(path, key, MAX_NPY_ELEMENTS, |_| Ok(()))
}

/// [`read_npz`] with a caller's limit and header check. Zip bombs are bounded three ways: the
/// member's declared size must fit the limit, its header must announce at most `max_elements`
/// elements and pass `accept`, and no more is decompressed than that header announces.
pub fn read_npz_with(
    path: &Path,
    key: &str,
    max_elements: usize,
    accept: impl FnOnce(&NpyHeader) -> Result<(), NpyError>,
) -> Result<NpyArray, NpyError> {
    let npz = |reason: String| NpyError::Npz { path: path.to_path_buf(), reason };
    let file = open_regular(path).map_err(|source| NpyError::Io { path: path.to_path_buf(), source })?;
    let mut zip = zip::ZipArchive::new(BufReader::new(file))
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
    // The largest member the limit allows: the largest header and 8-byte elements.
    let max_bytes = (MAX_NPY_HEADER_BYTES as u64 + 12).saturating_add((max_elements as u64).saturating_mul(8));
    if f.size() > max_bytes {
        return Err(NpyError::TooLarge {
            path: path.to_path_buf(),
            reason: format!(
                "array {key:?} decompresses to {} bytes (declared), over the {max_bytes}-byte limit for up to \
                 {max_elements} elements",
                f.size()
            ),
        });
    }
    let mut label = path.as_os_str().to_owned();
    label.push(format!(":{member}"));
    let label = PathBuf::from(label);
    // Not `known_len`: the declared size is not trusted for allocation; memory follows the data.
    read_array(&mut (&mut f).take(max_bytes), &label, None, max_elements, accept)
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
