//! `torch.save` files read without Python and without running pickled code: the zip format
//! (PyTorch >= 1.6, `data.pkl` + one record per storage) and the legacy one (PyTorch 0.4 - 1.5, the
//! format of monodepth2's released weights: magic, protocol, system info, the object pickle, the
//! storage keys, then each storage's raw bytes), through the restricted reader of `pickle.rs`.
//!
//! A file's object must be a dict (or `OrderedDict`, what `state_dict()` returns) with string keys;
//! a `{"state_dict": {...}}` / `{"model": {...}}` wrapper is unwrapped. Tensors come back as
//! contiguous CPU tensors of their own dtype.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use tch::{Kind, Tensor};

use super::pickle::{self, DType, StorageRef, TensorRef, Value};
use super::zip;

/// The largest `.pth` file read (a ResNet-50 GroCo `encoder.pth` is ~95 MB).
pub const MAX_FILE_BYTES: u64 = 4 << 30;

/// torch's legacy-format magic number 0x1950a86a20f9469cfc6c, as pickled (LONG1, little-endian).
const LEGACY_MAGIC: [u8; 10] = [0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19];
const LEGACY_PROTOCOL: i64 = 1001;

/// Why a `.pth` file could not be read; the message starts with the file.
#[derive(Debug)]
pub enum TorchFileError {
    Io { path: PathBuf, source: std::io::Error },
    Format { path: PathBuf, message: String },
}

impl std::fmt::Display for TorchFileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TorchFileError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            TorchFileError::Format { path, message } => write!(f, "{}: {message}", path.display()),
        }
    }
}

impl std::error::Error for TorchFileError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            TorchFileError::Io { source, .. } => Some(source),
            TorchFileError::Format { .. } => None,
        }
    }
}

/// Which `torch.save` format a file is in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// PyTorch >= 1.6.
    Zip,
    /// PyTorch 0.4 - 1.5 (`_use_new_zipfile_serialization=False`).
    Legacy,
}

impl Format {
    pub fn describe(self) -> &'static str {
        match self {
            Format::Zip => "zip format, PyTorch >= 1.6",
            Format::Legacy => "legacy format, PyTorch < 1.6",
        }
    }
}

/// One value of the file's dict.
#[derive(Debug)]
pub enum Entry {
    Tensor(Tensor),
    Int(i64),
    Bool(bool),
    Float(f64),
    Str(String),
    /// An instance of a Python class (`module.Class`), never built.
    Object(String),
    /// Anything else, described (`a list of 3`, `None`, ...).
    Other(String),
    /// A value made by calling a global other than torch.save's: pickled code, refused.
    Code(String),
}

impl Entry {
    pub fn describe(&self) -> String {
        match self {
            Entry::Tensor(t) => format!("a {:?} tensor {:?}", t.kind(), t.size()),
            Entry::Int(i) => format!("an int ({i})"),
            Entry::Bool(b) => format!("a bool ({})", if *b { "True" } else { "False" }),
            Entry::Float(f) => format!("a float ({f})"),
            Entry::Str(s) => format!("a string ({s:?})"),
            Entry::Object(c) => format!("an object of class {c} (a pickled Python object)"),
            Entry::Other(d) | Entry::Code(d) => d.clone(),
        }
    }
}

/// A read `.pth` file: its entries in file order and its format.
#[derive(Debug)]
pub struct TorchFile {
    pub format: Format,
    pub entries: Vec<(String, Entry)>,
    /// The wrapper key unwrapped (`state_dict` / `model`), if any.
    pub unwrapped: Option<String>,
}

fn format_err(path: &Path, message: impl Into<String>) -> TorchFileError {
    TorchFileError::Format { path: path.to_owned(), message: message.into() }
}

/// Reads the `torch.save` file `path`.
pub fn read(path: &Path) -> Result<TorchFile, TorchFileError> {
    let io = |source| TorchFileError::Io { path: path.to_owned(), source };
    let meta = std::fs::metadata(path).map_err(io)?;
    if meta.is_dir() {
        return Err(format_err(path, "is a directory, not a .pth file"));
    }
    if !meta.is_file() {
        return Err(format_err(path, "is not a regular file"));
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(format_err(path, format!("{} bytes: larger than any weights file ({MAX_FILE_BYTES})", meta.len())));
    }
    let bytes = std::fs::read(path).map_err(io)?;
    from_bytes(&bytes, path)
}

/// Reads `torch.save` bytes; `path` names them in errors.
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<TorchFile, TorchFileError> {
    let (format, parsed, storages) = if bytes.starts_with(b"PK\x03\x04") {
        let (v, s) = read_zip(bytes).map_err(|m| format_err(path, m))?;
        (Format::Zip, v, s)
    } else if bytes.first() == Some(&0x80) {
        let (v, s) = read_legacy(bytes).map_err(|m| format_err(path, m))?;
        (Format::Legacy, v, s)
    } else if bytes.len() > 262 && &bytes[257..262] == b"ustar" {
        return Err(format_err(
            path,
            "a tar archive: the torch.save format of PyTorch < 0.4, not read here; convert it with a PyTorch that \
             reads it: python -c \"import torch; torch.save(torch.load('OLD.pth'), 'NEW.pth')\"",
        ));
    } else if bytes.is_empty() {
        return Err(format_err(path, "is empty, not a PyTorch .pth file"));
    } else {
        return Err(format_err(path, "not a PyTorch .pth file (neither torch.save's zip archive nor a pickle)"));
    };
    // `parsed` empties its containers when dropped: it lives to the end of this function.
    let (dict, unwrapped) = top_dict(&parsed.value).map_err(|m| format_err(path, m))?;
    if let (Some(w), Value::Dict(outer)) = (&unwrapped, &parsed.value) {
        // What a wrapper holds beside its state_dict is not imported, but pickled code is refused anywhere.
        for (k, v) in outer.borrow().iter() {
            if let Some(f) = v.find_call() {
                let k = match k {
                    Value::Str(s) => s.clone(),
                    other => other.describe(),
                };
                return Err(format_err(
                    path,
                    format!("refused: key {k:?} (beside {w:?}) holds the result of calling {f}: pickled code, not run"),
                ));
            }
        }
    }
    let mut cache: HashMap<String, Tensor> = HashMap::new();
    let mut entries = Vec::with_capacity(dict.len());
    let mut seen = std::collections::HashSet::new();
    for (k, v) in dict {
        let key = match k {
            Value::Str(s) => s,
            other => return Err(format_err(path, format!("a dict key is {}, not a string", other.describe()))),
        };
        if !seen.insert(key.clone()) {
            return Err(format_err(path, format!("key {key:?} appears twice")));
        }
        let entry = match v {
            Value::Tensor(t) => Entry::Tensor(
                materialize(&t, &storages, &mut cache).map_err(|m| format_err(path, format!("key {key:?}: {m}")))?,
            ),
            Value::Int(i) => Entry::Int(i),
            Value::Bool(b) => Entry::Bool(b),
            Value::Float(f) => Entry::Float(f),
            Value::Str(s) => Entry::Str(s),
            Value::Object(c) => Entry::Object(c.to_string()),
            other => match other.find_call() {
                Some(f) => Entry::Code(format!("the result of calling {f} (pickled code, not run)")),
                None => Entry::Other(other.describe()),
            },
        };
        entries.push((key, entry));
    }
    Ok(TorchFile { format, entries, unwrapped })
}

/// A dict's entries.
type Items = Vec<(Value, Value)>;

/// The file's dict, unwrapping `{"state_dict": dict}` / `{"model": dict}`.
fn top_dict(value: &Value) -> Result<(Items, Option<String>), String> {
    let Value::Dict(d) = value else {
        return Err(match value.find_call() {
            Some(f) => format!(
                "refused: the file's object would be made by calling {f}: pickled code, which is never run here \
                 (a weights file holds tensors, numbers and plain containers only)"
            ),
            None => format!("the file holds {}, not a dict of tensors (a state_dict)", value.describe()),
        });
    };
    let d = d.borrow().clone();
    for wrapper in ["state_dict", "model"] {
        let inner = d.iter().find_map(|(k, v)| match (k, v) {
            (Value::Str(s), Value::Dict(inner)) if s == wrapper => Some(inner.borrow().clone()),
            _ => None,
        });
        if let Some(inner) = inner {
            return Ok((inner, Some(wrapper.to_owned())));
        }
    }
    Ok((d, None))
}

/// The storages of a file: key → (dtype, raw little-endian bytes).
type Storages<'a> = HashMap<String, (DType, &'a [u8])>;

/// Every storage the object names, checked against its record.
fn collect_storages(value: &Value, out: &mut Vec<StorageRef>) {
    // Only the top dict (and one wrapper level) can hold tensors that are used; walking just that
    // avoids recursing into crafted cyclic containers.
    let visit = |v: &Value, out: &mut Vec<StorageRef>| {
        if let Value::Tensor(t) = v {
            out.push(t.storage.clone());
        }
    };
    if let Value::Dict(d) = value {
        for (_, v) in d.borrow().iter() {
            visit(v, out);
            if let Value::Dict(inner) = v {
                for (_, w) in inner.borrow().iter() {
                    visit(w, out);
                }
            }
        }
    }
}

fn read_zip(bytes: &[u8]) -> Result<(pickle::Parsed, Storages<'_>), String> {
    let z = zip::read(bytes)?;
    let pkl: Vec<&String> = z.records.keys().filter(|n| n.ends_with("data.pkl")).collect();
    let pkl = match pkl.as_slice() {
        [one] => *one,
        [] if z.records.keys().any(|n| n.ends_with("constants.pkl")) => {
            return Err("a TorchScript module (torch.jit.save), not a torch.save file of weights".into())
        }
        [] => return Err("a zip archive without data.pkl: not a torch.save file".into()),
        _ => return Err("a zip archive with several data.pkl records: not a torch.save file".into()),
    };
    let prefix = &pkl[..pkl.len() - "data.pkl".len()];
    if let Some(r) = z.records.get(&format!("{prefix}byteorder")) {
        if &bytes[r.clone()] != b"little" {
            return Err(format!("byte order {:?}: only little-endian files are read", &bytes[r.clone()]));
        }
    }
    let parsed = pickle::parse(&bytes[z.records[pkl].clone()], 0).map_err(|e| format!("{pkl}: {e}"))?;
    let mut refs = Vec::new();
    collect_storages(&parsed.value, &mut refs);
    let mut storages = Storages::new();
    for s in refs {
        let rec = format!("{prefix}data/{}", s.key);
        let r = z.records.get(&rec).ok_or_else(|| format!("no record {rec} for a tensor's storage (truncated?)"))?;
        let want = s.numel.checked_mul(s.dtype.size() as u64);
        if want != Some(r.len() as u64) {
            return Err(format!(
                "record {rec} holds {} bytes, its storage {} of {} elements of {} bytes",
                r.len(),
                s.key,
                s.numel,
                s.dtype.size()
            ));
        }
        check_dtype(&mut storages, &s, &bytes[r.clone()])?;
    }
    Ok((parsed, storages))
}

/// One storage per key, with one dtype.
fn check_dtype<'a>(storages: &mut Storages<'a>, s: &StorageRef, data: &'a [u8]) -> Result<(), String> {
    match storages.get(&s.key) {
        Some((d, _)) if *d != s.dtype => {
            Err(format!("storage {} is read as {} and {}", s.key, d.name(), s.dtype.name()))
        }
        _ => {
            storages.insert(s.key.clone(), (s.dtype, data));
            Ok(())
        }
    }
}

fn read_legacy(bytes: &[u8]) -> Result<(pickle::Parsed, Storages<'_>), String> {
    let magic = pickle::parse(bytes, 0).map_err(|e| format!("legacy header: {e}"))?;
    if !matches!(&magic.value, Value::BigInt(b) if b.as_slice() == LEGACY_MAGIC) {
        return Err("a pickle, but not a torch.save file (no torch magic number)".into());
    }
    let proto = pickle::parse(bytes, magic.end).map_err(|e| format!("legacy header: {e}"))?;
    if !matches!(proto.value, Value::Int(LEGACY_PROTOCOL)) {
        return Err(format!("legacy torch.save protocol {} (only {LEGACY_PROTOCOL} is read)", proto.value.describe()));
    }
    let info = pickle::parse(bytes, proto.end).map_err(|e| format!("legacy header: {e}"))?;
    if let Value::Dict(d) = &info.value {
        for (k, v) in d.borrow().iter() {
            if matches!(k, Value::Str(s) if s == "little_endian") && !matches!(v, Value::Bool(true)) {
                return Err("written on a big-endian machine: only little-endian files are read".into());
            }
        }
    }
    let obj = pickle::parse(bytes, info.end).map_err(|e| format!("the object's pickle: {e}"))?;
    let keys = pickle::parse(bytes, obj.end).map_err(|e| format!("the storage list: {e}"))?;
    let Value::List(keys_list) = &keys.value else {
        return Err(format!("the storage list is {}", keys.value.describe()));
    };
    let mut refs = Vec::new();
    collect_storages(&obj.value, &mut refs);
    let dtypes: HashMap<&str, DType> = refs.iter().map(|s| (s.key.as_str(), s.dtype)).collect();
    let mut storages = Storages::new();
    let mut at = keys.end;
    for k in keys_list.borrow().iter() {
        let Value::Str(key) = k else { return Err(format!("a storage key is {}", k.describe())) };
        let dtype = *dtypes.get(key.as_str()).ok_or_else(|| format!("storage {key} belongs to no tensor"))?;
        let n = bytes
            .get(at..at + 8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            .ok_or_else(|| format!("the file ends before storage {key} (truncated?)"))?;
        let len = n
            .checked_mul(dtype.size() as u64)
            .and_then(|l| usize::try_from(l).ok())
            .filter(|&l| l <= bytes.len().saturating_sub(at + 8))
            .ok_or_else(|| format!("storage {key}: {n} elements run past the end of the file (truncated?)"))?;
        storages.insert(key.clone(), (dtype, &bytes[at + 8..at + 8 + len]));
        at += 8 + len;
    }
    for s in &refs {
        let (_, data) = storages.get(&s.key).ok_or_else(|| format!("no data for storage {}", s.key))?;
        if s.numel.checked_mul(s.dtype.size() as u64).is_none_or(|need| (data.len() as u64) < need) {
            return Err(format!("storage {}: {} bytes, {} elements wanted", s.key, data.len(), s.numel));
        }
    }
    Ok((obj, storages))
}

fn kind_of(d: DType) -> Kind {
    match d {
        DType::F32 => Kind::Float,
        DType::F64 => Kind::Double,
        DType::F16 => Kind::Half,
        DType::BF16 => Kind::BFloat16,
        DType::I64 => Kind::Int64,
        DType::I32 => Kind::Int,
        DType::I16 => Kind::Int16,
        DType::I8 => Kind::Int8,
        DType::U8 => Kind::Uint8,
        DType::Bool => Kind::Bool,
    }
}

/// The contiguous tensor of `t`: its strided view of its storage, every index checked in bounds.
fn materialize(t: &TensorRef, storages: &Storages, cache: &mut HashMap<String, Tensor>) -> Result<Tensor, String> {
    let s = &t.storage;
    let (dtype, data) = storages.get(&s.key).ok_or_else(|| format!("no data for storage {}", s.key))?;
    // A legacy view shifts the tensor's offset within its root storage.
    let base = s.view.as_ref().map(|v| v.1).unwrap_or(0);
    let numel = (data.len() / dtype.size()) as u64;
    let mut count: u64 = 1;
    let mut last: u64 = 0;
    for (&n, &st) in t.size.iter().zip(&t.stride) {
        count = count.checked_mul(n as u64).ok_or("the size overflows")?;
        if n > 0 {
            last = ((n - 1) as u64).checked_mul(st as u64).and_then(|x| x.checked_add(last)).ok_or("overflow")?;
        }
    }
    let start = base.checked_add(t.offset).ok_or("the offset overflows")?;
    if count > 0 && start.checked_add(last).is_none_or(|end| end >= numel) {
        return Err(format!(
            "size {:?} / stride {:?} at offset {} reaches past its storage of {numel} elements (corrupt file)",
            t.size, t.stride, start
        ));
    }
    let kind = kind_of(*dtype);
    let storage = match cache.get(&s.key) {
        Some(st) => st.shallow_clone(),
        None => {
            let st = Tensor::f_from_data_size(data, &[numel as i64], kind).map_err(|e| e.to_string())?;
            cache.insert(s.key.clone(), st.shallow_clone());
            st
        }
    };
    if count == 0 {
        return Tensor::f_zeros(&t.size, (kind, tch::Device::Cpu)).map_err(|e| e.to_string());
    }
    storage
        .f_as_strided(&t.size, &t.stride, Some(start as i64))
        .and_then(|v| v.f_contiguous())
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture(name: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pth").join(name)
    }

    /// tools/ref/make_pth_fixtures.py's `values`.
    fn values(n: usize) -> Vec<f64> {
        (0..n).map(|i| (i % 7) as f64 * 0.25 - 0.5 + i as f64 / 64.0).collect()
    }

    fn f64s(t: &Tensor) -> Vec<f64> {
        Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
    }

    fn get<'a>(f: &'a TorchFile, k: &str) -> &'a Entry {
        &f.entries.iter().find(|(key, _)| key == k).unwrap_or_else(|| panic!("no {k}")).1
    }

    fn tensor<'a>(f: &'a TorchFile, k: &str) -> &'a Tensor {
        match get(f, k) {
            Entry::Tensor(t) => t,
            other => panic!("{k}: {other:?}"),
        }
    }

    #[test]
    fn zip_and_legacy_files_of_pytorch_read_alike() {
        for (name, format) in [("groco_encoder_zip.pth", Format::Zip), ("groco_encoder_legacy.pth", Format::Legacy)] {
            let f = read(&fixture(name)).unwrap();
            assert_eq!(f.format, format, "{name}");
            let keys: Vec<&str> = f.entries.iter().map(|(k, _)| k.as_str()).collect();
            assert_eq!(&keys[..3], ["encoder.conv1.weight", "encoder.bn1.weight", "encoder.bn1.bias"], "{name}");
            assert_eq!(keys.len(), 21, "{name}");
            let conv = tensor(&f, "encoder.conv1.weight");
            assert_eq!((conv.size(), conv.kind()), (vec![2, 4, 1, 1], Kind::Float));
            assert_eq!(f64s(conv), values(8));
            assert_eq!(tensor(&f, "encoder.bn1.num_batches_tracked").int64_value(&[]), 1234);
            assert!(matches!(get(&f, "height"), Entry::Int(192)));
            assert!(matches!(get(&f, "width"), Entry::Int(640)));
            assert!(matches!(get(&f, "use_stereo"), Entry::Bool(false)));
            assert_eq!(f64s(tensor(&f, "parse.slice")), values(8)[2..5]);
            let tr = tensor(&f, "parse.transposed");
            assert_eq!(tr.size(), [3, 2]);
            let v = values(6);
            assert_eq!(f64s(tr), [v[0], v[3], v[1], v[4], v[2], v[5]]);
            assert_eq!(tensor(&f, "parse.f64").kind(), Kind::Double);
            assert_eq!(f64s(tensor(&f, "parse.f64")), values(3));
            assert_eq!(tensor(&f, "parse.f16").kind(), Kind::Half);
            assert_eq!(f64s(tensor(&f, "parse.f16")), values(3)); // exact in float16
            assert_eq!(Vec::<i64>::try_from(tensor(&f, "parse.i64")).unwrap(), [-3, 0, 1 << 40]);
            assert_eq!(Vec::<bool>::try_from(tensor(&f, "parse.bool")).unwrap(), [true, false, true]);
            assert_eq!(Vec::<u8>::try_from(tensor(&f, "parse.u8")).unwrap(), [0, 7, 255]);
            let sc = tensor(&f, "parse.scalar");
            assert_eq!((sc.size(), sc.double_value(&[])), (vec![], 2.5));
            assert_eq!(tensor(&f, "parse.empty").size(), [0, 3]);
        }
        let d = read(&fixture("groco_depth_zip.pth")).unwrap();
        assert_eq!(tensor(&d, "scale_param").double_value(&[0, 0, 0, 0]), 2.75);
        let p = read(&fixture("md2_pose_legacy.pth")).unwrap();
        let keys: Vec<&str> = p.entries.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, (0..4).flat_map(|i| [format!("net.{i}.weight"), format!("net.{i}.bias")]).collect::<Vec<_>>());
        assert_eq!(tensor(&p, "net.3.weight").size(), [12, 2, 1, 1]);
    }

    #[test]
    fn objects_and_code_are_records_never_run() {
        let f = read(&fixture("custom_object.pth")).unwrap();
        assert!(matches!(get(&f, "net"), Entry::Object(c) if c == "__main__.Custom"), "{:?}", get(&f, "net"));
        let m = read(&fixture("malicious.pth")).unwrap();
        assert!(matches!(get(&m, "encoder.conv1.weight"), Entry::Code(d) if d.contains("io.open")));
    }

    /// A legacy-format file of `obj` (a pickle without tensors), written by hand.
    fn legacy_file(obj: &[u8]) -> Vec<u8> {
        let mut b = vec![0x80, 2, 0x8a, 10];
        b.extend_from_slice(&LEGACY_MAGIC);
        b.extend_from_slice(b".\x80\x02M\xe9\x03.\x80\x02}.");
        b.extend_from_slice(obj);
        b.extend_from_slice(b"\x80\x02].");
        b
    }

    #[test]
    fn wrapped_state_dicts_are_unwrapped_and_code_beside_them_is_refused() {
        let sd = b"\x80\x02}(X\x0a\x00\x00\x00state_dict}(X\x01\x00\x00\x00aK\x01uX\x05\x00\x00\x00epochK\x03u.";
        let f = from_bytes(&legacy_file(sd), Path::new("w.pth")).unwrap();
        assert_eq!((f.format, f.unwrapped.as_deref()), (Format::Legacy, Some("state_dict")));
        assert!(matches!(f.entries.as_slice(), [(k, Entry::Int(1))] if k == "a"), "{:?}", f.entries);
        let evil =
            b"\x80\x02}(X\x0a\x00\x00\x00state_dict}X\x03\x00\x00\x00optcposix\nsystem\nX\x01\x00\x00\x00x\x85Ru.";
        let e = from_bytes(&legacy_file(evil), Path::new("w.pth")).unwrap_err().to_string();
        assert!(e.starts_with("w.pth: refused: key \"opt\"") && e.contains("posix.system"), "{e}");
    }

    #[test]
    fn damaged_files_are_errors_naming_the_file() {
        let bytes = std::fs::read(fixture("groco_encoder_legacy.pth")).unwrap();
        let zip = std::fs::read(fixture("groco_encoder_zip.pth")).unwrap();
        for data in [&bytes, &zip] {
            for cut in [1, 10, data.len() / 3, data.len() / 2, data.len() - 8, data.len() - 1] {
                let e = from_bytes(&data[..cut], Path::new("x/cut.pth")).unwrap_err().to_string();
                assert!(e.starts_with("x/cut.pth: "), "{e}");
            }
        }
        // Single corrupted bytes anywhere: an error or a file, never a panic.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for data in [&bytes, &zip] {
            for _ in 0..3000 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let mut d = data.clone();
                let i = (x % d.len() as u64) as usize;
                d[i] = (x >> 32) as u8;
                let _ = from_bytes(&d, Path::new("fuzz.pth"));
            }
        }
        let e = from_bytes(b"not a pickle", Path::new("t.pth")).unwrap_err().to_string();
        assert!(e.contains("not a PyTorch .pth file"), "{e}");
        let e = read(&fixture("")).unwrap_err().to_string();
        assert!(e.contains("is a directory"), "{e}");
    }
}
