//! A restricted pickle reader for `torch.save` files: it builds plain values (numbers, strings,
//! tuples, lists, dicts) and records what `torch.save` writes for tensors, and never runs anything.
//!
//! Python's unpickler calls any global a pickle names (`os.system`, a class's constructor, ...);
//! here a global is only a name. The few that `torch.save` writes are understood
//! ([`ALLOWED`]: `collections.OrderedDict`, `torch._utils._rebuild_tensor_v2`, the storage types);
//! a call of any other becomes a [`Value::Call`] record and an instance of a class a
//! [`Value::Object`], which the caller refuses with the name of the global and the key it sits at.
//!
//! Hand-written because no crate fits: serde-pickle has no persistent ids (torch's storages) and
//! libtorch's own `pickle_load` reads neither legacy (pre-1.6) files nor `OrderedDict` state_dicts
//! (`tests/import_weights.rs` `libtorch_reader_reads_neither_legacy_files_nor_state_dicts`).

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

/// Limits of one pickle (against crafted files; a state_dict needs far less).
const MAX_STACK: usize = 1 << 20;
const MAX_MEMO: usize = 1 << 22;
const MAX_MARKS: usize = 1 << 16;
/// How deep [`Value::find_call`] looks into nested containers.
const MAX_SEARCH_DEPTH: usize = 64;

/// The element type of a storage, from its `torch.*Storage` global.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    F32,
    F64,
    F16,
    BF16,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl DType {
    /// The dtype of a storage class name (`FloatStorage`, ...).
    fn of_storage(name: &str) -> Option<DType> {
        Some(match name {
            "FloatStorage" => DType::F32,
            "DoubleStorage" => DType::F64,
            "HalfStorage" => DType::F16,
            "BFloat16Storage" => DType::BF16,
            "LongStorage" => DType::I64,
            "IntStorage" => DType::I32,
            "ShortStorage" => DType::I16,
            "CharStorage" => DType::I8,
            "ByteStorage" => DType::U8,
            "BoolStorage" => DType::Bool,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::F64 | DType::I64 => 8,
            DType::F32 | DType::I32 => 4,
            DType::F16 | DType::BF16 | DType::I16 => 2,
            DType::I8 | DType::U8 | DType::Bool => 1,
        }
    }

    /// PyTorch's name.
    pub fn name(self) -> &'static str {
        match self {
            DType::F32 => "float32",
            DType::F64 => "float64",
            DType::F16 => "float16",
            DType::BF16 => "bfloat16",
            DType::I64 => "int64",
            DType::I32 => "int32",
            DType::I16 => "int16",
            DType::I8 => "int8",
            DType::U8 => "uint8",
            DType::Bool => "bool",
        }
    }
}

/// A storage named by a persistent id: `('storage', torch.XStorage, key, location, numel[, view])`.
#[derive(Clone, Debug, PartialEq)]
pub struct StorageRef {
    pub dtype: DType,
    pub key: String,
    pub numel: u64,
    /// Legacy files only: a view `(view_key, offset, numel)` of the storage (elements).
    pub view: Option<(String, u64, u64)>,
}

/// A tensor as `_rebuild_tensor(_v2)` describes it: a strided view of a storage (in elements).
#[derive(Clone, Debug, PartialEq)]
pub struct TensorRef {
    pub storage: StorageRef,
    pub offset: u64,
    pub size: Vec<i64>,
    pub stride: Vec<i64>,
}

type Shared<T> = Rc<RefCell<T>>;

/// A value built by the pickle.
#[derive(Clone, Debug)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    /// An integer beyond i64: LONG1 / LONG4's little-endian two's-complement bytes (LONG's digits).
    BigInt(Vec<u8>),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Shared<Vec<Value>>),
    List(Shared<Vec<Value>>),
    /// A dict or `collections.OrderedDict`, in insertion order.
    Dict(Shared<Vec<(Value, Value)>>),
    /// A global named by the pickle (`module.name`), never imported.
    Global(Rc<(String, String)>),
    Storage(Rc<StorageRef>),
    Tensor(Rc<TensorRef>),
    /// An instance of a class the pickle names (`module.Class`), never built.
    Object(Rc<String>),
    /// The result of calling a global other than the allowed ones (`module.name`): never called.
    Call(Rc<String>),
}

impl Value {
    /// What the value is, for messages: `a tensor`, `an int (192)`, `an object of class x.Y`, ...
    pub fn describe(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(b) => format!("a bool ({})", if *b { "True" } else { "False" }),
            Value::Int(i) => format!("an int ({i})"),
            Value::BigInt(_) => "a big int".into(),
            Value::Float(f) => format!("a float ({f})"),
            Value::Str(s) => format!("a string ({:?})", s.chars().take(40).collect::<String>()),
            Value::Bytes(b) => format!("bytes ({} bytes)", b.len()),
            Value::Tuple(t) => format!("a tuple of {}", t.borrow().len()),
            Value::List(l) => format!("a list of {}", l.borrow().len()),
            Value::Dict(d) => format!("a dict of {} entries", d.borrow().len()),
            Value::Global(g) => format!("the Python global {}.{}", g.0, g.1),
            Value::Storage(_) => "a storage".into(),
            Value::Tensor(t) => format!("a {} tensor {:?}", t.storage.dtype.name(), t.size),
            Value::Object(c) => format!("an object of class {c} (pickled Python object)"),
            Value::Call(f) => format!("the result of calling {f} (pickled code, not run)"),
        }
    }

    /// The first call of a global other than torch.save's anywhere inside the value (containers
    /// searched once each, so shared or cyclic ones cost nothing more).
    pub fn find_call(&self) -> Option<String> {
        fn walk(v: &Value, depth: usize, seen: &mut std::collections::HashSet<usize>) -> Option<String> {
            if depth > MAX_SEARCH_DEPTH {
                return None;
            }
            let children: Vec<Value> = match v {
                Value::Call(f) => return Some(f.to_string()),
                Value::Tuple(l) | Value::List(l) if seen.insert(Rc::as_ptr(l) as usize) => l.borrow().clone(),
                Value::Dict(d) if seen.insert(Rc::as_ptr(d) as usize) => {
                    d.borrow().iter().flat_map(|(k, v)| [k.clone(), v.clone()]).collect()
                }
                _ => return None,
            };
            children.iter().find_map(|c| walk(c, depth + 1, seen))
        }
        walk(self, 0, &mut std::collections::HashSet::new())
    }

    fn global_name(&self) -> Option<String> {
        match self {
            Value::Global(g) => Some(format!("{}.{}", g.0, g.1)),
            _ => None,
        }
    }
}

/// Why a pickle could not be read (groco-cli has no thiserror: Display by hand).
#[derive(Debug)]
pub struct PickleError {
    pub offset: usize,
    pub message: String,
}

impl std::fmt::Display for PickleError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pickle byte {}: {}", self.offset, self.message)
    }
}

impl std::error::Error for PickleError {}

/// The globals the reader understands; every other one only becomes a [`Value::Call`] /
/// [`Value::Object`] record when the pickle calls or instantiates it.
pub const ALLOWED: &[&str] = &[
    "collections.OrderedDict",
    "torch._utils._rebuild_tensor(_v2)",
    "torch._utils._rebuild_parameter(_with_state)",
    "torch.*Storage",
];

/// Every container a pickle built. Dropped, it empties each one before letting go of them, so
/// that no drop recurses: a crafted pickle can nest containers a million deep (one byte each)
/// or in cycles, whose plain recursive drop would overflow the stack (or leak).
#[derive(Default)]
pub struct Containers {
    lists: Vec<Shared<Vec<Value>>>,
    dicts: Vec<Shared<Vec<(Value, Value)>>>,
}

impl Drop for Containers {
    fn drop(&mut self) {
        // Every container is still held here, so dropping any one's contents is shallow.
        for l in &self.lists {
            let items = std::mem::take(&mut *l.borrow_mut());
            drop(items);
        }
        for d in &self.dicts {
            let items = std::mem::take(&mut *d.borrow_mut());
            drop(items);
        }
    }
}

impl std::fmt::Debug for Containers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} lists/tuples, {} dicts", self.lists.len(), self.dicts.len())
    }
}

/// The result of reading one pickle: its value and the byte after its STOP. Its containers are
/// emptied when it is dropped: keep it while the value is in use.
#[derive(Debug)]
pub struct Parsed {
    pub value: Value,
    pub end: usize,
    _containers: Containers,
}

/// Reads the pickle starting at `data[start]` up to its STOP opcode.
pub fn parse(data: &[u8], start: usize) -> Result<Parsed, PickleError> {
    let mut vm = Vm {
        containers: Containers::default(),
        data,
        pos: start,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
    };
    let value = vm.run()?;
    let containers = std::mem::take(&mut vm.containers);
    Ok(Parsed { value, end: vm.pos, _containers: containers })
}

/// The pickle machine. `containers` is dropped first (declared first): it empties every container
/// while the stack and memo still hold them.
struct Vm<'a> {
    containers: Containers,
    data: &'a [u8],
    pos: usize,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u64, Value>,
}

impl<'a> Vm<'a> {
    /// A new tuple or list (`make`) of `items`, registered in `containers`.
    fn container(&mut self, make: fn(Shared<Vec<Value>>) -> Value, items: Vec<Value>) -> Value {
        let c = Rc::new(RefCell::new(items));
        self.containers.lists.push(Rc::clone(&c));
        make(c)
    }

    /// A new dict of `items`, registered in `containers`.
    fn dict(&mut self, items: Vec<(Value, Value)>) -> Value {
        let d = Rc::new(RefCell::new(items));
        self.containers.dicts.push(Rc::clone(&d));
        Value::Dict(d)
    }

    fn err(&self, message: impl Into<String>) -> PickleError {
        PickleError { offset: self.pos, message: message.into() }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len()).ok_or_else(|| {
            self.err(format!("the pickle ends inside an opcode ({n} more bytes wanted; truncated file?)"))
        })?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, PickleError> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().expect("2 bytes")))
    }

    fn u32(&mut self) -> Result<u32, PickleError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }

    fn u64(&mut self) -> Result<u64, PickleError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }

    /// A newline-terminated line (protocol 0 arguments), without the newline.
    fn line(&mut self) -> Result<&'a str, PickleError> {
        let rest = &self.data[self.pos..];
        let n = rest.iter().position(|&b| b == b'\n').ok_or_else(|| self.err("unterminated text argument"))?;
        let s = std::str::from_utf8(&rest[..n]).map_err(|_| self.err("text argument is not UTF-8"))?;
        self.pos += n + 1;
        Ok(s)
    }

    fn utf8(&self, b: &[u8]) -> Result<String, PickleError> {
        String::from_utf8(b.to_vec()).map_err(|_| self.err("a string is not valid UTF-8"))
    }

    fn push(&mut self, v: Value) -> Result<(), PickleError> {
        if self.stack.len() >= MAX_STACK {
            return Err(self.err(format!("more than {MAX_STACK} values on the stack")));
        }
        self.stack.push(v);
        Ok(())
    }

    fn pop(&mut self) -> Result<Value, PickleError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow (corrupt pickle)"));
        }
        Ok(self.stack.pop().expect("checked"))
    }

    fn top(&mut self) -> Result<&mut Value, PickleError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow (corrupt pickle)"));
        }
        Ok(self.stack.last_mut().expect("checked"))
    }

    /// The values pushed since the last MARK (which is removed).
    fn pop_mark(&mut self) -> Result<Vec<Value>, PickleError> {
        let m = self.marks.pop().ok_or_else(|| self.err("no MARK for this opcode (corrupt pickle)"))?;
        Ok(self.stack.split_off(m))
    }

    fn memo_put(&mut self, idx: u64) -> Result<(), PickleError> {
        if self.memo.len() >= MAX_MEMO && !self.memo.contains_key(&idx) {
            return Err(self.err(format!("more than {MAX_MEMO} memo entries")));
        }
        let v = self.top()?.clone();
        self.memo.insert(idx, v);
        Ok(())
    }

    fn memo_get(&mut self, idx: u64) -> Result<(), PickleError> {
        let v = self.memo.get(&idx).cloned().ok_or_else(|| self.err(format!("memo entry {idx} was never stored")))?;
        self.push(v)
    }

    fn global(&mut self, module: String, name: String) -> Result<(), PickleError> {
        self.push(Value::Global(Rc::new((module, name))))
    }

    fn set_items(&mut self, target: &Value, items: Vec<Value>) -> Result<(), PickleError> {
        if !items.len().is_multiple_of(2) {
            return Err(self.err("SETITEMS with an odd number of values"));
        }
        let Value::Dict(d) = target else {
            return Err(self.err(format!("SETITEM(S) on {}, not a dict", target.describe())));
        };
        let mut d = d.borrow_mut();
        let mut it = items.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            d.push((k, v));
        }
        Ok(())
    }

    fn append(&mut self, target: &Value, items: Vec<Value>) -> Result<(), PickleError> {
        match target {
            Value::List(l) => {
                l.borrow_mut().extend(items);
                Ok(())
            }
            other => Err(self.err(format!("APPEND(S) on {}, not a list", other.describe()))),
        }
    }

    /// REDUCE: `callable(*args)` for the allowed globals; any other call is recorded, not made.
    fn reduce(&mut self, callable: Value, args: Value) -> Result<Value, PickleError> {
        let Some(name) = callable.global_name() else {
            return Err(self.err(format!("REDUCE calls {}, not a global (corrupt pickle)", callable.describe())));
        };
        let Value::Tuple(args) = args else {
            return Err(self.err(format!("REDUCE of {name} with {} as arguments, not a tuple", args.describe())));
        };
        let args = args.borrow().clone();
        match name.as_str() {
            "collections.OrderedDict" => {
                let d: Vec<(Value, Value)> = match args.first() {
                    None => Vec::new(),
                    Some(Value::List(items)) => {
                        let mut out = Vec::new();
                        for it in items.borrow().iter() {
                            match it {
                                Value::Tuple(kv) if kv.borrow().len() == 2 => {
                                    let kv = kv.borrow();
                                    out.push((kv[0].clone(), kv[1].clone()))
                                }
                                other => {
                                    return Err(self.err(format!("OrderedDict item {}, not a pair", other.describe())))
                                }
                            }
                        }
                        out
                    }
                    Some(other) => return Err(self.err(format!("OrderedDict({})", other.describe()))),
                };
                Ok(self.dict(d))
            }
            "torch._utils._rebuild_tensor" | "torch._utils._rebuild_tensor_v2" => {
                if args.len() < 4 {
                    return Err(self.err(format!("{name} with {} arguments (at least 4 expected)", args.len())));
                }
                let Value::Storage(storage) = &args[0] else {
                    return Err(self.err(format!("{name}: the storage is {}", args[0].describe())));
                };
                let offset = match &args[1] {
                    Value::Int(o) if *o >= 0 => *o as u64,
                    other => return Err(self.err(format!("{name}: storage offset {}", other.describe()))),
                };
                let ints = |v: &Value, what: &str| -> Result<Vec<i64>, PickleError> {
                    let Value::Tuple(t) = v else {
                        return Err(self.err(format!("{name}: {what} is {}, not a tuple", v.describe())));
                    };
                    t.borrow()
                        .iter()
                        .map(|x| match x {
                            Value::Int(i) if *i >= 0 => Ok(*i),
                            other => Err(self.err(format!("{name}: {what} holds {}", other.describe()))),
                        })
                        .collect()
                };
                let size = ints(&args[2], "the size")?;
                let stride = ints(&args[3], "the stride")?;
                if size.len() != stride.len() {
                    return Err(self.err(format!("{name}: size {size:?} and stride {stride:?} differ in length")));
                }
                Ok(Value::Tensor(Rc::new(TensorRef { storage: (**storage).clone(), offset, size, stride })))
            }
            "torch._utils._rebuild_parameter" | "torch._utils._rebuild_parameter_with_state" => match args.first() {
                Some(t @ Value::Tensor(_)) => Ok(t.clone()),
                other => Err(self.err(format!(
                    "{name} of {}, not a tensor",
                    other.map(Value::describe).unwrap_or_else(|| "nothing".into())
                ))),
            },
            // Python's copyreg builds an instance of args[0] this way (protocol < 2).
            "copyreg._reconstructor" => match args.first().and_then(Value::global_name) {
                Some(class) => Ok(Value::Object(Rc::new(class))),
                None => Ok(Value::Call(Rc::new(name))),
            },
            _ => Ok(Value::Call(Rc::new(name))),
        }
    }

    /// `('storage', torch.XStorage, key, location, numel[, view_metadata])`.
    fn persistent_load(&self, pid: Value) -> Result<Value, PickleError> {
        let Value::Tuple(t) = &pid else {
            return Err(self.err(format!("persistent id {}, not a storage tuple", pid.describe())));
        };
        let t = t.borrow();
        match t.first() {
            Some(Value::Str(s)) if s == "storage" => {}
            Some(Value::Str(s)) if s == "module" => {
                return Err(self.err(
                    "the file holds a whole pickled nn.Module (torch.save(model)), which only Python with the \
                     model's source code can rebuild: save its state_dict() instead (torch.save(model.state_dict(), p))",
                ))
            }
            _ => return Err(self.err(format!("persistent id {}: not a storage", pid.describe()))),
        }
        if t.len() != 5 && t.len() != 6 {
            return Err(self.err(format!("storage persistent id of {} fields (5 or 6 expected)", t.len())));
        }
        let class = t[1].global_name().unwrap_or_default();
        let short = class.strip_prefix("torch.cuda.").or_else(|| class.strip_prefix("torch.")).unwrap_or("");
        let dtype = DType::of_storage(short)
            .ok_or_else(|| self.err(format!("storage type {} is not a torch storage class", t[1].describe())))?;
        let key = match &t[2] {
            Value::Str(k) => k.clone(),
            other => return Err(self.err(format!("storage key {}", other.describe()))),
        };
        let numel = match &t[4] {
            Value::Int(n) if *n >= 0 => *n as u64,
            other => return Err(self.err(format!("storage size {}", other.describe()))),
        };
        let view = match t.get(5) {
            None | Some(Value::None) => None,
            Some(Value::Tuple(v)) if v.borrow().len() == 3 => match (&v.borrow()[0], &v.borrow()[1], &v.borrow()[2]) {
                (Value::Str(k), Value::Int(o), Value::Int(n)) if *o >= 0 && *n >= 0 => {
                    Some((k.clone(), *o as u64, *n as u64))
                }
                _ => return Err(self.err("malformed storage view metadata")),
            },
            Some(other) => return Err(self.err(format!("storage view metadata {}", other.describe()))),
        };
        Ok(Value::Storage(Rc::new(StorageRef { dtype, key, numel, view })))
    }

    fn run(&mut self) -> Result<Value, PickleError> {
        loop {
            let at = self.pos;
            let op = self.u8().map_err(|_| self.err("the pickle ends without a STOP opcode (truncated file?)"))?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(self.err(format!("pickle protocol {proto} (at most 5 known)")));
                    }
                }
                0x95 => {
                    self.u64()?; // FRAME: a length hint only
                }
                b'.' => {
                    let v = self.pop()?;
                    if !self.marks.is_empty() || !self.stack.is_empty() {
                        return Err(self.err("STOP with values left on the stack (corrupt pickle)"));
                    }
                    return Ok(v);
                }
                b'(' => {
                    if self.marks.len() >= MAX_MARKS {
                        return Err(self.err("too many nested MARKs"));
                    }
                    self.marks.push(self.stack.len());
                }
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let v = self.top()?.clone();
                    self.push(v)?;
                }
                // Numbers.
                b'N' => self.push(Value::None)?,
                0x88 => self.push(Value::Bool(true))?,
                0x89 => self.push(Value::Bool(false))?,
                b'J' => {
                    let v = self.u32()? as i32 as i64;
                    self.push(Value::Int(v))?
                }
                b'K' => {
                    let v = self.u8()? as i64;
                    self.push(Value::Int(v))?
                }
                b'M' => {
                    let v = self.u16()? as i64;
                    self.push(Value::Int(v))?
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a { self.u8()? as usize } else { self.u32()? as usize };
                    let b = self.take(n)?;
                    let v = if n == 0 {
                        Value::Int(0)
                    } else if n <= 8 {
                        let neg = b[n - 1] & 0x80 != 0;
                        let mut buf = [if neg { 0xFF } else { 0 }; 8];
                        buf[..n].copy_from_slice(b);
                        Value::Int(i64::from_le_bytes(buf))
                    } else {
                        Value::BigInt(b.to_vec())
                    };
                    self.push(v)?
                }
                b'I' => {
                    let l = self.line()?;
                    let v = match l {
                        "00" => Value::Bool(false),
                        "01" => Value::Bool(true),
                        _ => Value::Int(l.trim().parse().map_err(|_| self.err(format!("INT {l:?}")))?),
                    };
                    self.push(v)?
                }
                b'L' => {
                    let l = self.line()?;
                    let t = l.trim().trim_end_matches('L');
                    let v = t.parse().map(Value::Int).unwrap_or_else(|_| Value::BigInt(t.as_bytes().to_vec()));
                    self.push(v)?
                }
                b'F' => {
                    let l = self.line()?;
                    let v = l.trim().parse().map_err(|_| self.err(format!("FLOAT {l:?}")))?;
                    self.push(Value::Float(v))?
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.take(8)?.try_into().expect("8 bytes"));
                    self.push(Value::Float(v))?
                }
                // Strings and bytes.
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.u32()? as usize,
                        0x8c => self.u8()? as usize,
                        _ => usize::try_from(self.u64()?).map_err(|_| self.err("string too long"))?,
                    };
                    let b = self.take(n)?;
                    let s = self.utf8(b)?;
                    self.push(Value::Str(s))?
                }
                b'T' | b'U' => {
                    // Python 2 byte strings (protocol < 3): text as far as torch.save is concerned.
                    let n = if op == b'T' { self.u32()? as usize } else { self.u8()? as usize };
                    let b = self.take(n)?;
                    self.push(Value::Str(String::from_utf8_lossy(b).into_owned()))?
                }
                b'S' => {
                    let l = self.line()?;
                    let s = l.trim().trim_matches(|c| c == '\'' || c == '"').to_owned();
                    self.push(Value::Str(s))?
                }
                b'V' => {
                    let l = self.line()?.to_owned();
                    self.push(Value::Str(l))?
                }
                b'B' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'B' => self.u32()? as usize,
                        b'C' => self.u8()? as usize,
                        _ => usize::try_from(self.u64()?).map_err(|_| self.err("bytes too long"))?,
                    };
                    let b = self.take(n)?.to_vec();
                    self.push(Value::Bytes(b))?
                }
                // Containers.
                b')' => {
                    let v = self.container(Value::Tuple, Vec::new());
                    self.push(v)?
                }
                b't' => {
                    let items = self.pop_mark()?;
                    let v = self.container(Value::Tuple, items);
                    self.push(v)?
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    let v = self.container(Value::Tuple, items);
                    self.push(v)?
                }
                b']' | 0x8f => {
                    let v = self.container(Value::List, Vec::new());
                    self.push(v)?
                }
                b'l' => {
                    let items = self.pop_mark()?;
                    let v = self.container(Value::List, items);
                    self.push(v)?
                }
                b'}' => {
                    let v = self.dict(Vec::new());
                    self.push(v)?
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    let d = self.dict(Vec::new());
                    self.set_items(&d, items)?;
                    self.push(d)?
                }
                0x90 => {
                    let items = self.pop_mark()?;
                    let target = self.top()?.clone();
                    self.append(&target, items)?;
                }
                0x91 => {
                    let items = self.pop_mark()?;
                    let v = self.container(Value::List, items);
                    self.push(v)?
                }
                b'a' => {
                    let v = self.pop()?;
                    let target = self.top()?.clone();
                    self.append(&target, vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    let target = self.top()?.clone();
                    self.append(&target, items)?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    let target = self.top()?.clone();
                    self.set_items(&target, vec![k, v])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let target = self.top()?.clone();
                    self.set_items(&target, items)?;
                }
                // Memo.
                b'p' => {
                    let l = self.line()?;
                    let i = l.trim().parse().map_err(|_| self.err(format!("PUT {l:?}")))?;
                    self.memo_put(i)?
                }
                b'q' => {
                    let i = self.u8()? as u64;
                    self.memo_put(i)?
                }
                b'r' => {
                    let i = self.u32()? as u64;
                    self.memo_put(i)?
                }
                0x94 => {
                    let i = self.memo.len() as u64;
                    self.memo_put(i)?
                }
                b'g' => {
                    let l = self.line()?;
                    let i = l.trim().parse().map_err(|_| self.err(format!("GET {l:?}")))?;
                    self.memo_get(i)?
                }
                b'h' => {
                    let i = self.u8()? as u64;
                    self.memo_get(i)?
                }
                b'j' => {
                    let i = self.u32()? as u64;
                    self.memo_get(i)?
                }
                // Globals and calls: names only, nothing imported or called.
                b'c' => {
                    let module = self.line()?.to_owned();
                    let name = self.line()?.to_owned();
                    self.global(module, name)?
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (module, name) {
                        (Value::Str(m), Value::Str(n)) => self.global(m, n)?,
                        _ => return Err(self.err("STACK_GLOBAL of non-strings")),
                    }
                }
                b'R' => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = self.reduce(callable, args)?;
                    self.push(v)?
                }
                0x81 | 0x92 => {
                    if op == 0x92 {
                        self.pop()?; // kwargs
                    }
                    self.pop()?; // args
                    let cls = self.pop()?;
                    let v = Value::Object(Rc::new(cls.global_name().unwrap_or_else(|| "?".into())));
                    self.push(v)?
                }
                b'i' => {
                    let module = self.line()?.to_owned();
                    let name = self.line()?.to_owned();
                    self.pop_mark()?;
                    self.push(Value::Object(Rc::new(format!("{module}.{name}"))))?
                }
                b'o' => {
                    let mut items = self.pop_mark()?;
                    if items.is_empty() {
                        return Err(self.err("OBJ without a class"));
                    }
                    let cls = items.remove(0);
                    self.push(Value::Object(Rc::new(cls.global_name().unwrap_or_else(|| "?".into()))))?
                }
                b'b' => {
                    // BUILD: a state_dict's `_metadata` (an OrderedDict's attributes) is dropped;
                    // the state of an object stays as unbuilt as the object.
                    self.pop()?;
                    match self.top()? {
                        Value::Dict(_) | Value::Tensor(_) | Value::Object(_) | Value::Call(_) => {}
                        other => {
                            let d = other.describe();
                            return Err(self.err(format!("BUILD on {d}")));
                        }
                    }
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let v = self.persistent_load(pid)?;
                    self.push(v)?
                }
                b'P' => return Err(self.err("a text persistent id (PERSID): not written by torch.save")),
                0x82..=0x84 => {
                    return Err(self.err("an extension-registry global (EXT1/2/4): not written by torch.save"))
                }
                0x97 | 0x98 => return Err(self.err("out-of-band buffers (protocol 5): not written by torch.save")),
                other => {
                    self.pos = at;
                    return Err(self.err(format!("unknown pickle opcode 0x{other:02x} (not a pickle, or corrupt)")));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_values_and_unknown_calls_are_records() {
        // {'a': 1, 'b': posix.system('x')} at protocol 2, written by hand.
        let mut p = vec![0x80, 2, b'}', b'(', b'X', 1, 0, 0, 0, b'a', b'K', 1, b'X', 1, 0, 0, 0, b'b'];
        p.extend_from_slice(b"cposix\nsystem\n");
        p.extend_from_slice(&[b'X', 1, 0, 0, 0, b'x', 0x85, b'R', b'u', b'.']);
        let parsed = parse(&p, 0).unwrap();
        let Value::Dict(d) = &parsed.value else { panic!("not a dict") };
        let d = d.borrow();
        assert!(matches!(&d[0], (Value::Str(k), Value::Int(1)) if k == "a"));
        assert!(matches!(&d[1].1, Value::Call(f) if f.as_str() == "posix.system"));
        // Truncated and garbage input are errors, never panics.
        for cut in 0..p.len() - 1 {
            assert!(parse(&p[..cut], 0).is_err(), "cut at {cut}");
        }
        assert!(parse(b"hello world", 0).is_err());
        assert!(parse(b"u.", 0).unwrap_err().message.contains("MARK"));
        // A million nested tuples and lists, and a list holding itself: read and dropped
        // without recursion (and without leaking the cycle).
        let mut deep = vec![0x80, 2, b')'];
        deep.extend(std::iter::repeat_n(0x85, 1_000_000));
        deep.extend_from_slice(b"]2a");
        deep.extend_from_slice(&[0x86, b'.']);
        let v = parse(&deep, 0).unwrap();
        assert_eq!(v.value.find_call(), None);
        drop(v);
        deep.pop();
        assert!(parse(&deep, 0).is_err(), "truncated: the error path drops the same nesting");
    }
}
