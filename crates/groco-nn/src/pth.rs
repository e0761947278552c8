//! libtorch serialization through the C++ shim `csrc/pickle_save.cpp`:
//!
//! - PyTorch `torch.save` files (`.pth`): a dict of named tensors, ints and bools, written and
//!   read by libtorch's own serializer ([`to_bytes`], [`save`], [`from_bytes`], [`load`]). Files
//!   load with `torch.load` in Python, `weights_only=True` included (PyTorch's default since 2.6):
//!   the dict is written untagged, as Python's `torch.save` writes a plain dict. Used to export
//!   GroCo's / monodepth2's `encoder.pth` / `depth.pth` (a state_dict plus `height`, `width`, ...).
//! - Traced TorchScript modules ([`trace_module`]): `tch::CModule::create_by_tracing` registers
//!   each output of the trace separately, which libtorch refuses to save when there are several
//!   ("Exportable methods must have a single return value"); here several outputs become one
//!   tuple, as Python's `torch.jit.trace` of a function returning a tuple gives. The inputs carry
//!   their names, the module has the `training` attribute (false) of every scripted module, and
//!   the device the tracer records for every tensor the trace creates or converts (a constant:
//!   the CPU) is replaced by the first input's, so that the module runs where its inputs are.
//!
//! Every shim function catches C++ exceptions: failures are [`PthError`]s, never aborts, with
//! libtorch's message cut short (no C++ backtrace).

use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::path::{Path, PathBuf};

use tch::Tensor;
use torch_sys::C_tensor;

extern "C" {
    fn groco_pth_free(p: *mut c_void);
    #[allow(clippy::too_many_arguments)]
    fn groco_pth_save(
        keys: *const *const c_char,
        kinds: *const c_int,
        tensors: *const *const C_tensor,
        ints: *const i64,
        n: i64,
        out: *mut *mut c_char,
        out_len: *mut usize,
        err: *mut *mut c_char,
    ) -> c_int;
    fn groco_trace_begin(
        name: *const c_char,
        inputs: *const *const C_tensor,
        names: *const *const c_char,
        n: i64,
        err: *mut *mut c_char,
    ) -> *mut c_void;
    fn groco_trace_end(
        module: *mut c_void,
        fn_name: *const c_char,
        outputs: *const *const C_tensor,
        n: i64,
        err: *mut *mut c_char,
    ) -> c_int;
    fn groco_trace_abandon();
    fn groco_trace_save(
        module: *mut c_void,
        out: *mut *mut c_char,
        out_len: *mut usize,
        err: *mut *mut c_char,
    ) -> c_int;
    fn groco_trace_free(module: *mut c_void);
    fn groco_pth_load(
        data: *const c_char,
        len: usize,
        ctx: *mut c_void,
        entry: extern "C" fn(*mut c_void, *const c_char, c_int, *mut C_tensor, i64),
        err: *mut *mut c_char,
    ) -> c_int;
}

const KIND_TENSOR: c_int = 0;
const KIND_INT: c_int = 1;
const KIND_BOOL: c_int = 2;

/// One value of a `.pth` dict.
#[derive(Debug)]
pub enum PthValue {
    Tensor(Tensor),
    Int(i64),
    Bool(bool),
}

/// Why a `.pth` file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum PthError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("pth key {0:?} holds a NUL byte")]
    NulInKey(String),
    #[error("pth key {0:?} appears twice")]
    DuplicateKey(String),
    #[error("{path}: entry {key:?} is neither a tensor, an int nor a bool")]
    UnsupportedValue { path: String, key: String },
    #[error("{path}: libtorch serializer: {message}")]
    Torch { path: String, message: String },
    #[error("TorchScript trace: {0}")]
    Trace(String),
}

/// The shim's message without the C++ backtrace libtorch appends, at most [`MAX_MESSAGE`]
/// characters (libtorch messages may print whole tensors), freed.
fn take_message(err: *mut c_char) -> String {
    if err.is_null() {
        return "no message".to_owned();
    }
    // SAFETY: the shim wrote a NUL-terminated malloc'd string, freed here by its own free.
    let s = unsafe { CStr::from_ptr(err) }.to_string_lossy().into_owned();
    unsafe { groco_pth_free(err.cast()) };
    let s = s.split("Exception raised from").next().unwrap_or_default().trim();
    let s = s.strip_prefix("Internal torch error:").unwrap_or(s).trim();
    let short: String = s.chars().take(MAX_MESSAGE).collect();
    if short.len() < s.len() {
        format!("{short}...")
    } else if short.is_empty() {
        "no message".to_owned()
    } else {
        short
    }
}

/// The longest libtorch message kept, in characters.
const MAX_MESSAGE: usize = 600;

/// The bytes of a `torch.save` file holding the dict `entries` (in this order). Tensors are
/// written as they are (device, dtype, strides; their `requires_grad` flag too): pass detached
/// contiguous CPU tensors for plain weights files.
pub fn to_bytes(entries: &[(String, PthValue)]) -> Result<Vec<u8>, PthError> {
    let mut seen = std::collections::HashSet::new();
    let mut keys = Vec::with_capacity(entries.len());
    for (k, _) in entries {
        if !seen.insert(k.as_str()) {
            return Err(PthError::DuplicateKey(k.clone()));
        }
        keys.push(CString::new(k.as_str()).map_err(|_| PthError::NulInKey(k.clone()))?);
    }
    let key_ptrs: Vec<*const c_char> = keys.iter().map(|k| k.as_ptr()).collect();
    let mut kinds = Vec::with_capacity(entries.len());
    let mut tensors = Vec::with_capacity(entries.len());
    let mut ints = Vec::with_capacity(entries.len());
    for (_, v) in entries {
        let (kind, t, i) = match v {
            PthValue::Tensor(t) => (KIND_TENSOR, t.as_ptr(), 0),
            PthValue::Int(i) => (KIND_INT, std::ptr::null(), *i),
            PthValue::Bool(b) => (KIND_BOOL, std::ptr::null(), i64::from(*b)),
        };
        kinds.push(kind);
        tensors.push(t);
        ints.push(i);
    }
    let (mut out, mut len, mut err) = (std::ptr::null_mut(), 0usize, std::ptr::null_mut());
    // SAFETY: n-element arrays of live keys, kinds, tensors (non-null where the kind is a tensor)
    // and ints; the shim catches every C++ exception.
    let ok = unsafe {
        groco_pth_save(
            key_ptrs.as_ptr(),
            kinds.as_ptr(),
            tensors.as_ptr(),
            ints.as_ptr(),
            entries.len() as i64,
            &mut out,
            &mut len,
            &mut err,
        )
    };
    if ok != 1 {
        return Err(PthError::Torch { path: "(in memory)".into(), message: take_message(err) });
    }
    // SAFETY: on success `out` is a malloc'd buffer of `len` bytes, copied and then freed.
    let bytes = unsafe { std::slice::from_raw_parts(out as *const u8, len) }.to_vec();
    unsafe { groco_pth_free(out.cast()) };
    Ok(bytes)
}

/// [`to_bytes`] written atomically to `path` (temp file + rename).
pub fn save(path: &Path, entries: &[(String, PthValue)]) -> Result<(), PthError> {
    let bytes = to_bytes(entries).map_err(|e| match e {
        PthError::Torch { message, .. } => PthError::Torch { path: path.display().to_string(), message },
        e => e,
    })?;
    groco_core::io::write_atomic(path, &bytes).map_err(|source| PthError::Io { path: path.to_owned(), source })
}

/// A module being traced: abandons the trace (if still in progress) and frees the module when
/// dropped, also when the traced function fails or panics.
struct Tracing {
    module: *mut c_void,
    in_progress: bool,
}

impl Drop for Tracing {
    fn drop(&mut self) {
        // SAFETY: `module` came from groco_trace_begin and is freed once, here.
        unsafe {
            if self.in_progress {
                groco_trace_abandon();
            }
            groco_trace_free(self.module);
        }
    }
}

/// The bytes of a TorchScript module (as `torch.jit.save` writes it, in eval mode) named `name`,
/// whose method `forward(input_names...)` is the trace of `f` run on `inputs`: every libtorch op `f` applies to
/// them is recorded, tensors it uses from elsewhere (weights) become constants of the graph and so
/// must not require grad. `forward` returns the one output of `f`, or the tuple of its outputs.
/// Shapes that `f` reads from the tensors (`size()`) are recorded as constants, as with any trace.
/// Errors of `f` (and panics) abandon the trace.
pub fn trace_module<F>(name: &str, inputs: &[Tensor], input_names: &[&str], f: F) -> Result<Vec<u8>, PthError>
where
    F: FnOnce(&[Tensor]) -> Result<Vec<Tensor>, String>,
{
    let c_string = |s: &str| CString::new(s).map_err(|_| PthError::Trace(format!("name {s:?} holds a NUL byte")));
    if input_names.len() != inputs.len() {
        return Err(PthError::Trace(format!("{} inputs but {} input names", inputs.len(), input_names.len())));
    }
    let c_name = c_string(name)?;
    let c_names: Vec<CString> = input_names.iter().map(|n| c_string(n)).collect::<Result<_, _>>()?;
    let name_ptrs: Vec<*const c_char> = c_names.iter().map(|n| n.as_ptr()).collect();
    let c_inputs: Vec<*const C_tensor> = inputs.iter().map(|t| t.as_ptr()).collect();
    let mut err = std::ptr::null_mut();
    // SAFETY: live NUL-terminated name and names, `inputs.len()` live tensors; C++ exceptions caught.
    let module = unsafe {
        groco_trace_begin(c_name.as_ptr(), c_inputs.as_ptr(), name_ptrs.as_ptr(), inputs.len() as i64, &mut err)
    };
    if module.is_null() {
        return Err(PthError::Trace(take_message(err)));
    }
    let mut tracing = Tracing { module, in_progress: true };
    let outputs = f(inputs).map_err(PthError::Trace)?;
    let c_outputs: Vec<*const C_tensor> = outputs.iter().map(|t| t.as_ptr()).collect();
    let forward = CString::new("forward").expect("no NUL");
    // SAFETY: the module of this trace, live outputs; the trace ends (or is abandoned) here.
    let ok = unsafe {
        groco_trace_end(tracing.module, forward.as_ptr(), c_outputs.as_ptr(), outputs.len() as i64, &mut err)
    };
    tracing.in_progress = false;
    if ok != 1 {
        return Err(PthError::Trace(take_message(err)));
    }
    let (mut out, mut len) = (std::ptr::null_mut(), 0usize);
    // SAFETY: a complete module; on success `out` is a malloc'd buffer of `len` bytes.
    if unsafe { groco_trace_save(tracing.module, &mut out, &mut len, &mut err) } != 1 {
        return Err(PthError::Trace(format!("saving the module: {}", take_message(err))));
    }
    let bytes = unsafe { std::slice::from_raw_parts(out as *const u8, len) }.to_vec();
    unsafe { groco_pth_free(out.cast()) };
    Ok(bytes)
}

/// What the load callback collects: entries, or the key of the first unsupported value.
struct Collected {
    entries: Vec<(String, PthValue)>,
    unsupported: Option<String>,
}

extern "C" fn collect_entry(ctx: *mut c_void, key: *const c_char, kind: c_int, t: *mut C_tensor, v: i64) {
    // SAFETY: `ctx` is the `Collected` that `from_bytes_named` passes, alive for the whole call;
    // `key` a NUL-terminated string; `t` (kind 0) a heap tensor whose ownership passes to us.
    let c = unsafe { &mut *(ctx as *mut Collected) };
    let key = unsafe { CStr::from_ptr(key) }.to_string_lossy().into_owned();
    let value = match kind {
        KIND_TENSOR => PthValue::Tensor(unsafe { Tensor::from_ptr(t) }),
        KIND_INT => PthValue::Int(v),
        KIND_BOOL => PthValue::Bool(v != 0),
        _ => {
            c.unsupported.get_or_insert(key);
            return;
        }
    };
    c.entries.push((key, value));
}

/// The dict of a `torch.save` file's bytes (from [`to_bytes`] or Python's `torch.save` of a plain
/// dict of tensors / ints / bools), in file order; `what` names the source in errors. A Python
/// `state_dict()` is a `collections.OrderedDict`, which libtorch's unpickler cannot read: refused
/// with an error saying so (`torch.save(dict(sd), path)` writes one it reads).
fn from_bytes_named(bytes: &[u8], what: &str) -> Result<Vec<(String, PthValue)>, PthError> {
    let mut c = Collected { entries: Vec::new(), unsupported: None };
    let mut err = std::ptr::null_mut();
    // SAFETY: `bytes` is live for the call; the callback only touches `c`; C++ exceptions caught.
    let ok = unsafe {
        groco_pth_load(
            bytes.as_ptr() as *const c_char,
            bytes.len(),
            (&mut c as *mut Collected).cast(),
            collect_entry,
            &mut err,
        )
    };
    if ok != 1 {
        return Err(PthError::Torch { path: what.to_owned(), message: take_message(err) });
    }
    if let Some(key) = c.unsupported {
        return Err(PthError::UnsupportedValue { path: what.to_owned(), key });
    }
    Ok(c.entries)
}

/// [`from_bytes_named`] of in-memory bytes.
pub fn from_bytes(bytes: &[u8]) -> Result<Vec<(String, PthValue)>, PthError> {
    from_bytes_named(bytes, "(in memory)")
}

/// The dict of the `torch.save` file `path`, in file order.
pub fn load(path: &Path) -> Result<Vec<(String, PthValue)>, PthError> {
    let bytes = std::fs::read(path).map_err(|source| PthError::Io { path: path.to_owned(), source })?;
    from_bytes_named(&bytes, &path.display().to_string())
}
