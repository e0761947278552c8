//! Network weights in ONE safetensors file with string metadata (architecture, input size, τ, units, ...),
//! written atomically; strict loading that names every missing / unexpected / mismatched key; ImageNet
//! (torchvision) encoder initialisation with the conv1 surgery of the paper / monodepth2.
//!
//! A [`TensorSet`] maps file keys to VarStore variables: a whole VarStore ([`TensorSet::from_var_store`]),
//! several under file prefixes ([`TensorSet::insert_var_store`]), or the sub-tree of a VarStore under a
//! prefix with the prefix stripped ([`TensorSet::subtree`], to load monodepth2/GroCo `encoder.pth`-derived
//! files (`encoder.conv1.weight`) into e.g. `pose_encoder.encoder.conv1.weight`). PyTorch's BN
//! `num_batches_tracked` counters in files are ignored by default ([`LoadOptions`]).

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, View};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use crate::resnet::ResnetEncoder;

/// String metadata stored in the safetensors header (`__metadata__`).
pub type Metadata = HashMap<String, String>;

/// How many key names an error message lists per category.
const MAX_LISTED: usize = 12;

/// Why weights could not be saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a valid safetensors file: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: checkpoint does not match the network (another architecture?): {summary}")]
    KeyMismatch {
        path: PathBuf,
        summary: String,
        missing: Vec<String>,
        unexpected: Vec<String>,
        mismatched: Vec<String>,
    },
    #[error("duplicate tensor key {0}")]
    DuplicateKey(String),
    #[error("tensor {key}: unsupported kind {kind}")]
    UnsupportedKind { key: String, kind: String },
    #[error("ImageNet weights need width_mult 1.0 (torchvision layout), the encoder has width_mult {0}")]
    WidthMult(f64),
    #[error("no ImageNet conv1 surgery for {0} input channels (supported: 3, 4 = RGB+ground, 6 = two frames)")]
    Conv1Channels(i64),
    #[error("libtorch error: {0}")]
    Torch(#[from] tch::TchError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> WeightsError + '_ {
    move |source| WeightsError::Io { path: path.to_path_buf(), source }
}

fn format_err(path: &Path, message: impl std::fmt::Display) -> WeightsError {
    WeightsError::Format { path: path.to_path_buf(), message: message.to_string() }
}

/// File keys → variables (shallow clones: loading writes into the VarStore's tensors).
#[derive(Debug, Default)]
pub struct TensorSet {
    entries: BTreeMap<String, Tensor>,
}

impl TensorSet {
    /// An empty set.
    pub fn new() -> Self {
        TensorSet::default()
    }

    /// Every variable of `vs` (parameters and buffers) under its VarStore key.
    pub fn from_var_store(vs: &VarStore) -> Self {
        TensorSet { entries: vs.variables().into_iter().collect() }
    }

    /// Adds every variable of `vs` under `file_prefix.key` (`file_prefix` "" = the key itself).
    pub fn insert_var_store(&mut self, vs: &VarStore, file_prefix: &str) -> Result<(), WeightsError> {
        for (k, t) in vs.variables() {
            let key = if file_prefix.is_empty() { k } else { format!("{file_prefix}.{k}") };
            self.insert(key, t)?;
        }
        Ok(())
    }

    /// The variables of `vs` under `var_prefix.` with that prefix stripped from the file key.
    pub fn subtree(vs: &VarStore, var_prefix: &str) -> Self {
        let dotted = format!("{var_prefix}.");
        let entries = vs
            .variables()
            .into_iter()
            .filter_map(|(k, t)| k.strip_prefix(&dotted).map(|rest| (rest.to_owned(), t)))
            .collect();
        TensorSet { entries }
    }

    /// Adds one tensor under `key`.
    pub fn insert(&mut self, key: String, tensor: Tensor) -> Result<(), WeightsError> {
        if self.entries.contains_key(&key) {
            return Err(WeightsError::DuplicateKey(key));
        }
        self.entries.insert(key, tensor);
        Ok(())
    }

    /// Keeps only the entries whose file key satisfies `keep` (e.g. all but `encoder.*` for a `depth.pth`).
    pub fn retain(&mut self, mut keep: impl FnMut(&str) -> bool) {
        self.entries.retain(|k, _| keep(k));
    }

    /// The file keys, sorted.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    /// The tensor of a file key.
    pub fn get(&self, key: &str) -> Option<&Tensor> {
        self.entries.get(key)
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// No tensors.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// Which file keys loading ignores.
#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// File keys ending with one of these are ignored (default: `num_batches_tracked`).
    pub ignore_suffixes: Vec<String>,
    /// File keys starting with one of these are ignored (e.g. `encoder.fc.` for a GroCo `encoder.pth`).
    pub ignore_prefixes: Vec<String>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions { ignore_suffixes: vec!["num_batches_tracked".into()], ignore_prefixes: Vec::new() }
    }
}

impl LoadOptions {
    fn ignores(&self, key: &str) -> bool {
        self.ignore_suffixes.iter().any(|s| key.ends_with(s.as_str()))
            || self.ignore_prefixes.iter().any(|p| key.starts_with(p.as_str()))
    }
}

/// A tensor's bytes for the safetensors writer.
struct RawTensor {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &RawTensor {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

fn kind_to_dtype(key: &str, kind: Kind) -> Result<Dtype, WeightsError> {
    Ok(match kind {
        Kind::Float => Dtype::F32,
        Kind::Double => Dtype::F64,
        Kind::Half => Dtype::F16,
        Kind::BFloat16 => Dtype::BF16,
        Kind::Int64 => Dtype::I64,
        Kind::Int => Dtype::I32,
        Kind::Uint8 => Dtype::U8,
        other => return Err(WeightsError::UnsupportedKind { key: key.into(), kind: format!("{other:?}") }),
    })
}

fn dtype_to_kind(dtype: Dtype) -> Option<Kind> {
    Some(match dtype {
        Dtype::F32 => Kind::Float,
        Dtype::F64 => Kind::Double,
        Dtype::F16 => Kind::Half,
        Dtype::BF16 => Kind::BFloat16,
        Dtype::I64 => Kind::Int64,
        Dtype::I32 => Kind::Int,
        Dtype::U8 => Kind::Uint8,
        _ => return None,
    })
}

fn is_float(kind: Kind) -> bool {
    matches!(kind, Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16)
}

fn raw_of(key: &str, t: &Tensor) -> Result<RawTensor, WeightsError> {
    let dtype = kind_to_dtype(key, t.kind())?;
    let cpu = t.f_detach()?.f_to_device(Device::Cpu)?.f_contiguous()?;
    let numel = cpu.numel();
    let mut data = vec![0u8; numel * cpu.kind().elt_size_in_bytes()];
    cpu.f_copy_data_u8(&mut data, numel)?;
    let shape = cpu.size().iter().map(|&d| d as usize).collect();
    Ok(RawTensor { dtype, shape, data })
}

/// Writes `set` with `metadata` to `path` atomically (temp file + rename). Tensors keep their kind
/// (bit-exact) and the header's metadata is sorted by key, so the same tensors and metadata always
/// give the same bytes (safetensors itself writes a `HashMap` in random order).
pub fn save(path: &Path, set: &TensorSet, metadata: &Metadata) -> Result<(), WeightsError> {
    let bytes = serialize(set, metadata).map_err(|e| format_err(path, e))?;
    groco_core::io::write_atomic(path, &bytes).map_err(io_err(path))
}

/// The safetensors bytes of `set` with `metadata`, deterministic: safetensors lays out the tensors
/// (sorted by dtype and name) without metadata, then the metadata is added to the header as a
/// key-sorted object and the header re-padded to a multiple of 8 bytes with spaces.
pub fn serialize(set: &TensorSet, metadata: &Metadata) -> Result<Vec<u8>, String> {
    let raws: Vec<(String, RawTensor)> = set
        .entries
        .iter()
        .map(|(k, t)| Ok((k.clone(), raw_of(k, t)?)))
        .collect::<Result<_, WeightsError>>()
        .map_err(|e| e.to_string())?;
    let bytes =
        safetensors::serialize(raws.iter().map(|(k, r)| (k.as_str(), r)), &None).map_err(|e| format!("{e:?}"))?;
    if metadata.is_empty() {
        return Ok(bytes);
    }
    let header_len = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
        .filter(|&n| n <= bytes.len() - 8)
        .ok_or("safetensors wrote no valid header")?;
    let mut header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + header_len]).map_err(|e| format!("safetensors header: {e}"))?;
    let sorted: BTreeMap<&String, &String> = metadata.iter().collect();
    let meta: serde_json::Map<String, serde_json::Value> =
        sorted.into_iter().map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone()))).collect();
    header.insert("__metadata__".into(), serde_json::Value::Object(meta));
    let mut text = serde_json::to_vec(&header).map_err(|e| e.to_string())?;
    text.resize(text.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - header_len);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[8 + header_len..]);
    Ok(out)
}

/// Saves every variable of `vs` under its VarStore key.
pub fn save_var_store(path: &Path, vs: &VarStore, metadata: &Metadata) -> Result<(), WeightsError> {
    save(path, &TensorSet::from_var_store(vs), metadata)
}

/// The `__metadata__` of a safetensors file, reading only its header (empty if it has none).
pub fn read_metadata(path: &Path) -> Result<Metadata, WeightsError> {
    let mut f = std::fs::File::open(path).map_err(io_err(path))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).map_err(io_err(path))?;
    let n = u64::from_le_bytes(len);
    let file_len = f.metadata().map_err(io_err(path))?.len();
    if n > file_len.saturating_sub(8) || n > 100_000_000 {
        return Err(format_err(path, format!("header length {n} exceeds the file ({file_len} bytes)")));
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header).map_err(io_err(path))?;
    let json: serde_json::Value = serde_json::from_slice(&header).map_err(|e| format_err(path, e))?;
    let mut out = Metadata::new();
    if let Some(m) = json.get("__metadata__") {
        let obj = m.as_object().ok_or_else(|| format_err(path, "__metadata__ is not an object"))?;
        for (k, v) in obj {
            let s = v.as_str().ok_or_else(|| format_err(path, format!("metadata {k} is not a string")))?;
            out.insert(k.clone(), s.to_owned());
        }
    }
    Ok(out)
}

fn read_file(path: &Path) -> Result<Vec<u8>, WeightsError> {
    std::fs::read(path).map_err(io_err(path))
}

fn list(names: &[String]) -> String {
    let mut s = names.iter().take(MAX_LISTED).cloned().collect::<Vec<_>>().join(", ");
    if names.len() > MAX_LISTED {
        s.push_str(&format!(", ... ({} more)", names.len() - MAX_LISTED));
    }
    s
}

/// `N missing [a, b]; M unexpected [...]; K mismatched [...]`, empty categories left out.
fn summarize(missing: &[String], unexpected: &[String], mismatched: &[String]) -> String {
    [("missing", missing), ("unexpected", unexpected), ("mismatched", mismatched)]
        .iter()
        .filter(|(_, v)| !v.is_empty())
        .map(|(what, v)| format!("{} {what} [{}]", v.len(), list(v)))
        .collect::<Vec<_>>()
        .join("; ")
}

/// A file tensor as a CPU tensor of its own kind.
fn tensor_of(path: &Path, key: &str, view: &safetensors::tensor::TensorView<'_>) -> Result<Tensor, WeightsError> {
    let kind = dtype_to_kind(view.dtype())
        .ok_or_else(|| WeightsError::UnsupportedKind { key: key.into(), kind: format!("{:?}", view.dtype()) })?;
    let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
    Tensor::f_from_data_size(view.data(), &shape, kind).map_err(|e| format_err(path, format!("{key}: {e}")))
}

/// Loads `path` into `set`: every set key must be in the file with the same shape (float tensors of any
/// float kind are converted), every file key must be in the set unless `opts` ignores it. Nothing is
/// written unless everything matches. Returns the file's metadata.
pub fn load(path: &Path, set: &TensorSet, opts: &LoadOptions) -> Result<Metadata, WeightsError> {
    let bytes = read_file(path)?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| format_err(path, format!("{e:?}")))?;
    let file: HashMap<String, safetensors::tensor::TensorView<'_>> = st.tensors().into_iter().collect();
    let (mut missing, mut unexpected, mut mismatched) = (Vec::new(), Vec::new(), Vec::new());
    for (k, t) in &set.entries {
        match file.get(k) {
            None => missing.push(k.clone()),
            Some(v) => {
                let fshape: Vec<i64> = v.shape().iter().map(|&d| d as i64).collect();
                let fkind = dtype_to_kind(v.dtype());
                let kinds_ok = match fkind {
                    Some(fk) => (is_float(fk) && is_float(t.kind())) || fk == t.kind(),
                    None => false,
                };
                if fshape != t.size() || !kinds_ok {
                    mismatched.push(format!(
                        "{k} (file {:?} {fshape:?}, network {:?} {:?})",
                        v.dtype(),
                        t.kind(),
                        t.size()
                    ));
                }
            }
        }
    }
    for k in file.keys() {
        if !set.entries.contains_key(k) && !opts.ignores(k) {
            unexpected.push(k.clone());
        }
    }
    if !(missing.is_empty() && unexpected.is_empty() && mismatched.is_empty()) {
        unexpected.sort();
        let summary = summarize(&missing, &unexpected, &mismatched);
        return Err(WeightsError::KeyMismatch { path: path.to_path_buf(), summary, missing, unexpected, mismatched });
    }
    tch::no_grad(|| -> Result<(), WeightsError> {
        for (k, t) in &set.entries {
            let src = tensor_of(path, k, &file[k])?;
            t.shallow_clone().f_copy_(&src.f_to_kind(t.kind())?)?;
        }
        Ok(())
    })?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| format_err(path, format!("{e:?}")))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// Loads a file saved by [`save_var_store`] into `vs` (strict, default [`LoadOptions`]).
pub fn load_var_store(path: &Path, vs: &VarStore) -> Result<Metadata, WeightsError> {
    load(path, &TensorSet::from_var_store(vs), &LoadOptions::default())
}

/// Loads a file whose keys are relative to `var_prefix` (e.g. a converted monodepth2 `pose_encoder.pth`
/// into `pose_encoder.*`) into that sub-tree of `vs`.
pub fn load_var_store_prefixed(
    path: &Path,
    vs: &VarStore,
    var_prefix: &str,
    opts: &LoadOptions,
) -> Result<Metadata, WeightsError> {
    load(path, &TensorSet::subtree(vs, var_prefix), opts)
}

/// Trainable parameter count of `vs` (BN running stats excluded): 32,596,918 for the ResNet-50 GroCo depth
/// net (docs/verification.md); paper Table 4's "35M" also counts the unused ResNet `fc` layer.
pub fn count_parameters(vs: &VarStore) -> i64 {
    vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
}

/// Initialises `encoder` from a torchvision ResNet safetensors file (`conv1.weight`, `layer1.0.conv1.weight`,
/// ...; `fc.*` and `num_batches_tracked` ignored; see tools/ref/convert_torchvision.py). conv1 surgery by the
/// encoder's input channels: 3 → W; 4 (RGB + ground) → [W, 0] (paper: ground channel starts at 0);
/// 6 (two frames) → [W, W]/2 (monodepth2). Needs width_mult 1.0 and the matching ResNet depth.
pub fn load_imagenet_encoder(encoder: &ResnetEncoder, torchvision_path: &Path) -> Result<(), WeightsError> {
    let cfg = encoder.config();
    if cfg.width_mult != 1.0 {
        return Err(WeightsError::WidthMult(cfg.width_mult));
    }
    if !matches!(cfg.in_channels, 3 | 4 | 6) {
        return Err(WeightsError::Conv1Channels(cfg.in_channels));
    }
    // Validate every key except conv1's channel count through `load`'s checks on a staging set.
    let path = torchvision_path;
    let bytes = read_file(path)?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| format_err(path, format!("{e:?}")))?;
    let file: HashMap<String, safetensors::tensor::TensorView<'_>> = st.tensors().into_iter().collect();
    let opts = LoadOptions { ignore_prefixes: vec!["fc.".into()], ..LoadOptions::default() };
    let (mut missing, mut unexpected, mut mismatched) = (Vec::new(), Vec::new(), Vec::new());
    let mut staged = Vec::new();
    for (k, t) in encoder.named_tensors() {
        let Some(v) = file.get(k) else {
            missing.push(k.clone());
            continue;
        };
        let src = tensor_of(path, k, v)?.f_to_kind(t.kind())?;
        let src = if k == "conv1.weight" && src.dim() == 4 && src.size()[1] == 3 {
            match cfg.in_channels {
                4 => Tensor::f_cat(&[&src, &src.f_narrow(1, 0, 1)?.f_zeros_like()?], 1)?,
                6 => Tensor::f_cat(&[&src, &src], 1)? / 2.0,
                _ => src,
            }
        } else {
            src
        };
        if src.size() != t.size() {
            mismatched.push(format!("{k} (file {:?}, network {:?})", v.shape(), t.size()));
            continue;
        }
        staged.push((t.shallow_clone(), src));
    }
    let known: std::collections::HashSet<&str> = encoder.named_tensors().iter().map(|(k, _)| k.as_str()).collect();
    for k in file.keys() {
        if !known.contains(k.as_str()) && !opts.ignores(k) {
            unexpected.push(k.clone());
        }
    }
    if !(missing.is_empty() && unexpected.is_empty() && mismatched.is_empty()) {
        unexpected.sort();
        let summary = format!(
            "torchvision ResNet-{} expected: {}",
            cfg.depth.num_layers(),
            summarize(&missing, &unexpected, &mismatched)
        );
        return Err(WeightsError::KeyMismatch { path: path.to_path_buf(), summary, missing, unexpected, mismatched });
    }
    tch::no_grad(|| -> Result<(), WeightsError> {
        for (mut dst, src) in staged {
            dst.f_copy_(&src)?;
        }
        Ok(())
    })
}
