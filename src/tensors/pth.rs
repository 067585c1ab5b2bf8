//! Reading PyTorch checkpoints (`torch.save` files) without Python.
//!
//! Two containers exist: the zip format of torch >= 1.6 (`<folder>/data.pkl` plus one entry
//! `<folder>/data/<key>` per storage; the folder name is whatever the file was saved as) and
//! the legacy format (a sequence of pickles followed by the raw storages), which the DISK
//! `depth-save.pth` still uses. Both describe the object tree with a pickle whose tensors are
//! `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, ...)` calls and whose storages
//! are persistent ids `('storage', torch.FloatStorage, key, location, numel[, view])`.
//!
//! The pickle machine below implements only what `torch.save` emits; it never runs code, so an
//! unknown callable just becomes an opaque [`Value::Object`].

use std::cell::RefCell;
use std::collections::HashMap;
use std::io::{Cursor, Read};
use std::rc::Rc;

use crate::error::{Error, Result};

/// Element type of a storage.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Scalar {
    F64,
    F32,
    F16,
    BF16,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl Scalar {
    fn from_storage(name: &str) -> Option<Self> {
        Some(match name {
            "DoubleStorage" => Self::F64,
            "FloatStorage" => Self::F32,
            "HalfStorage" => Self::F16,
            "BFloat16Storage" => Self::BF16,
            "LongStorage" => Self::I64,
            "IntStorage" => Self::I32,
            "ShortStorage" => Self::I16,
            "CharStorage" => Self::I8,
            "ByteStorage" => Self::U8,
            "BoolStorage" => Self::Bool,
            _ => return None,
        })
    }

    pub(crate) fn size(self) -> usize {
        match self {
            Self::F64 | Self::I64 => 8,
            Self::F32 | Self::I32 => 4,
            Self::F16 | Self::BF16 | Self::I16 => 2,
            Self::I8 | Self::U8 | Self::Bool => 1,
        }
    }

    pub(crate) fn is_float(self) -> bool {
        matches!(self, Self::F64 | Self::F32 | Self::F16 | Self::BF16)
    }

    /// The name `str(tensor.dtype)` gives.
    pub(crate) fn torch_name(self) -> &'static str {
        match self {
            Self::F64 => "torch.float64",
            Self::F32 => "torch.float32",
            Self::F16 => "torch.float16",
            Self::BF16 => "torch.bfloat16",
            Self::I64 => "torch.int64",
            Self::I32 => "torch.int32",
            Self::I16 => "torch.int16",
            Self::I8 => "torch.int8",
            Self::U8 => "torch.uint8",
            Self::Bool => "torch.bool",
        }
    }

    /// One little-endian element as f32 (rounded to nearest like `tensor.to(torch.float32)`).
    fn to_f32(self, b: &[u8]) -> f32 {
        match self {
            Self::F64 => f64::from_le_bytes(b.try_into().unwrap()) as f32,
            Self::F32 => f32::from_le_bytes(b.try_into().unwrap()),
            Self::F16 => crate::tensors::f16_to_f32(u16::from_le_bytes([b[0], b[1]])),
            Self::BF16 => f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16),
            Self::I64 => i64::from_le_bytes(b.try_into().unwrap()) as f32,
            Self::I32 => i32::from_le_bytes(b.try_into().unwrap()) as f32,
            Self::I16 => i16::from_le_bytes([b[0], b[1]]) as f32,
            Self::I8 => b[0] as i8 as f32,
            Self::U8 | Self::Bool => b[0] as f32,
        }
    }
}

/// A storage named by a persistent id.
#[derive(Debug)]
pub(crate) struct StorageRef {
    key: String,
    dtype: Scalar,
    /// First element of this storage within the stored one (legacy storage views).
    base: usize,
}

/// A tensor as `_rebuild_tensor_v2` describes it: a strided view of a storage.
#[derive(Debug)]
pub(crate) struct TensorRef {
    storage: Rc<StorageRef>,
    offset: usize,
    pub(crate) shape: Vec<usize>,
    stride: Vec<usize>,
}

impl TensorRef {
    pub(crate) fn dtype(&self) -> Scalar {
        self.storage.dtype
    }

    pub(crate) fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// A dict with Python's semantics: insertion order, a repeated key keeps its first place.
#[derive(Debug, Default)]
pub(crate) struct Dict {
    /// Built by `collections.OrderedDict` rather than `{}` (it shows in `type(x).__name__`).
    pub(crate) ordered: bool,
    pub(crate) items: Vec<(Value, Value)>,
}

impl Dict {
    pub(crate) fn get(&self, key: &str) -> Option<&Value> {
        self.items
            .iter()
            .find(|(k, _)| matches!(k, Value::Str(s) if &**s == key))
            .map(|(_, v)| v)
    }

    fn insert(&mut self, key: Value, value: Value) {
        match self.items.iter_mut().find(|(k, _)| k.same_key(&key)) {
            Some(slot) => slot.1 = value,
            None => self.items.push((key, value)),
        }
    }
}

/// A pickled value. Lists and dicts are shared so that the memo sees later mutations.
#[derive(Clone, Debug)]
pub(crate) enum Value {
    None,
    Bool(bool),
    Int(i128),
    // Payloads only torch's own metadata has; kept for error messages (Debug).
    #[allow(dead_code)]
    Float(f64),
    Str(Rc<str>),
    #[allow(dead_code)]
    Bytes(Rc<[u8]>),
    Tuple(Rc<[Value]>),
    List(Rc<RefCell<Vec<Value>>>),
    Dict(Rc<RefCell<Dict>>),
    Global(Rc<str>, Rc<str>),
    Storage(Rc<StorageRef>),
    Tensor(Rc<TensorRef>),
    /// The result of calling something other than the few callables torch needs.
    Object(Rc<str>),
}

impl Value {
    fn same_key(&self, other: &Value) -> bool {
        match (self, other) {
            (Value::Str(a), Value::Str(b)) => a == b,
            (Value::Int(a), Value::Int(b)) => a == b,
            (Value::Bool(a), Value::Bool(b)) => a == b,
            (Value::None, Value::None) => true,
            (Value::Tuple(a), Value::Tuple(b)) => {
                a.len() == b.len() && a.iter().zip(b.iter()).all(|(x, y)| x.same_key(y))
            }
            _ => false,
        }
    }

    /// Python's `type(value).__name__`.
    pub(crate) fn type_name(&self) -> String {
        match self {
            Value::None => "NoneType".into(),
            Value::Bool(_) => "bool".into(),
            Value::Int(_) => "int".into(),
            Value::Float(_) => "float".into(),
            Value::Str(_) => "str".into(),
            Value::Bytes(_) => "bytes".into(),
            Value::Tuple(_) => "tuple".into(),
            Value::List(_) => "list".into(),
            Value::Dict(d) if d.borrow().ordered => "OrderedDict".into(),
            Value::Dict(_) => "dict".into(),
            Value::Global(..) => "type".into(),
            Value::Storage(_) => "TypedStorage".into(),
            Value::Tensor(_) => "Tensor".into(),
            Value::Object(name) => name.rsplit('.').next().unwrap_or(name).into(),
        }
    }

    fn usize(&self, what: &str) -> Result<usize, String> {
        match self {
            Value::Int(i) => usize::try_from(*i).map_err(|_| format!("{what} {i} out of range")),
            v => Err(format!("{what}: expected an int, found {}", v.type_name())),
        }
    }

    fn usizes(&self, what: &str) -> Result<Vec<usize>, String> {
        match self {
            Value::Tuple(t) => t.iter().map(|v| v.usize(what)).collect(),
            v => Err(format!("{what}: expected a tuple, found {}", v.type_name())),
        }
    }
}

/// The pickle machine; `storages` collects every persistent id it met.
struct Unpickler<'a> {
    data: &'a [u8],
    pos: usize,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
    storages: Vec<Rc<StorageRef>>,
}

impl<'a> Unpickler<'a> {
    fn new(data: &'a [u8], pos: usize) -> Self {
        Self {
            data,
            pos,
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            storages: Vec::new(),
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or_else(|| format!("pickle truncated at byte {}", self.pos))?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }

    fn u64(&mut self) -> Result<usize, String> {
        let n = u64::from_le_bytes(self.take(8)?.try_into().unwrap());
        usize::try_from(n).map_err(|_| format!("length {n} out of range"))
    }

    fn line(&mut self) -> Result<&'a str, String> {
        let rest = &self.data[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or("unterminated GLOBAL")?;
        let line = self.take(n + 1)?;
        std::str::from_utf8(&line[..n]).map_err(|_| "GLOBAL name is not UTF-8".into())
    }

    fn utf8(&mut self, n: usize) -> Result<Value, String> {
        let s = std::str::from_utf8(self.take(n)?).map_err(|_| "string is not UTF-8")?;
        Ok(Value::Str(s.into()))
    }

    fn pop(&mut self) -> Result<Value, String> {
        if self.marks.last().is_some_and(|&m| m >= self.stack.len()) {
            return Err("stack underflow (pop across a MARK)".into());
        }
        self.stack.pop().ok_or_else(|| "stack underflow".into())
    }

    fn pop_mark(&mut self) -> Result<Vec<Value>, String> {
        let mark = self.marks.pop().ok_or("no MARK on the stack")?;
        Ok(self.stack.split_off(mark))
    }

    fn top(&mut self) -> Result<&mut Value, String> {
        self.stack
            .last_mut()
            .ok_or_else(|| "stack underflow".into())
    }

    fn memoize(&mut self, index: u32) -> Result<(), String> {
        let v = self.top()?.clone();
        self.memo.insert(index, v);
        Ok(())
    }

    fn get(&mut self, index: u32) -> Result<(), String> {
        let v = self.memo.get(&index).ok_or(format!("memo {index} unset"))?;
        self.stack.push(v.clone());
        Ok(())
    }

    fn set_items(&mut self, items: Vec<Value>) -> Result<(), String> {
        if !items.len().is_multiple_of(2) {
            return Err("SETITEMS with an odd number of items".into());
        }
        let Value::Dict(d) = self.top()? else {
            return Err("SETITEM on a non-dict".into());
        };
        let mut d = d.borrow_mut();
        let mut it = items.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            d.insert(k, v);
        }
        Ok(())
    }

    fn append(&mut self, items: Vec<Value>) -> Result<(), String> {
        let Value::List(l) = self.top()? else {
            return Err("APPEND on a non-list".into());
        };
        l.borrow_mut().extend(items);
        Ok(())
    }

    fn persistent_load(&mut self, pid: Value) -> Result<Value, String> {
        let bad = || format!("unsupported persistent id {pid:?}");
        let Value::Tuple(t) = &pid else {
            return Err(bad());
        };
        let (Some(Value::Str(tag)), Some(Value::Global(_, ty)), Some(Value::Str(key))) =
            (t.first(), t.get(1), t.get(2))
        else {
            return Err(bad());
        };
        if &**tag != "storage" || t.len() < 5 {
            return Err(bad());
        }
        let dtype = Scalar::from_storage(ty).ok_or(format!("unsupported storage type {ty}"))?;
        // Legacy files may store a view: (root key, offset, size).
        let (key, base) = match t.get(5) {
            Some(Value::Tuple(view)) if view.len() == 3 => match &view[0] {
                Value::Str(root) => (root.to_string(), view[1].usize("view offset")?),
                _ => return Err(bad()),
            },
            _ => (key.to_string(), 0),
        };
        let s = Rc::new(StorageRef { key, dtype, base });
        self.storages.push(s.clone());
        Ok(Value::Storage(s))
    }

    fn reduce(&mut self, callable: Value, args: Value) -> Result<Value, String> {
        let Value::Global(module, name) = &callable else {
            return Err(format!("REDUCE on {}", callable.type_name()));
        };
        let Value::Tuple(a) = &args else {
            return Err(format!("REDUCE arguments are a {}", args.type_name()));
        };
        Ok(match (&**module, &**name) {
            ("collections", "OrderedDict") if a.is_empty() => {
                Value::Dict(Rc::new(RefCell::new(Dict {
                    ordered: true,
                    items: Vec::new(),
                })))
            }
            ("torch._utils", "_rebuild_tensor_v2" | "_rebuild_tensor") if a.len() >= 4 => {
                let Value::Storage(storage) = &a[0] else {
                    return Err(format!("{name}: first argument is a {}", a[0].type_name()));
                };
                let shape = a[2].usizes("tensor size")?;
                let stride = a[3].usizes("tensor stride")?;
                if shape.len() != stride.len() {
                    return Err(format!("{name}: size {shape:?} but stride {stride:?}"));
                }
                Value::Tensor(Rc::new(TensorRef {
                    storage: storage.clone(),
                    offset: a[1].usize("storage offset")?,
                    shape,
                    stride,
                }))
            }
            ("torch._utils", "_rebuild_parameter" | "_rebuild_parameter_with_state")
                if matches!(a.first(), Some(Value::Tensor(_))) =>
            {
                a[0].clone()
            }
            ("torch", "Size") if a.len() == 1 => a[0].clone(),
            // Tensor subclasses: `func(*args)` rebuilds the tensor, the type is dropped.
            ("torch._tensor", "_rebuild_from_type_v2") if a.len() >= 3 => {
                self.reduce(a[0].clone(), a[2].clone())?
            }
            _ => Value::Object(format!("{module}.{name}").into()),
        })
    }

    /// Runs until STOP; returns the result and the position after the pickle.
    fn load(mut self) -> Result<(Value, usize, Vec<Rc<StorageRef>>), String> {
        loop {
            let at = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(format!("pickle protocol {proto} is not supported"));
                    }
                }
                0x95 => {
                    self.take(8)?;
                }
                b'.' => {
                    let v = self.pop()?;
                    return Ok((v, self.pos, self.storages));
                }
                b'(' => self.marks.push(self.stack.len()),
                b'}' => self.stack.push(Value::Dict(Default::default())),
                b']' => self.stack.push(Value::List(Default::default())),
                b')' => self.stack.push(Value::Tuple(Rc::new([]))),
                b't' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::Tuple(items.into()));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n + self.marks.last().copied().unwrap_or(0) {
                        return Err("stack underflow".into());
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.stack.push(Value::Tuple(items.into()));
                }
                b'q' => {
                    let i = self.u8()? as u32;
                    self.memoize(i)?;
                }
                b'r' => {
                    let i = self.u32()?;
                    self.memoize(i)?;
                }
                0x94 => self.memoize(self.memo.len() as u32)?,
                b'h' => {
                    let i = self.u8()? as u32;
                    self.get(i)?;
                }
                b'j' => {
                    let i = self.u32()?;
                    self.get(i)?;
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let v = self.utf8(n)?;
                    self.stack.push(v);
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let v = self.utf8(n)?;
                    self.stack.push(v);
                }
                0x8d => {
                    let n = self.u64()?;
                    let v = self.utf8(n)?;
                    self.stack.push(v);
                }
                b'B' | b'C' => {
                    let n = if op == b'B' {
                        self.u32()? as usize
                    } else {
                        self.u8()? as usize
                    };
                    let b = self.take(n)?;
                    self.stack.push(Value::Bytes(b.into()));
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.stack.push(Value::Global(module.into(), name.into()));
                }
                0x93 => {
                    let (name, module) = (self.pop()?, self.pop()?);
                    let (Value::Str(module), Value::Str(name)) = (module, name) else {
                        return Err("STACK_GLOBAL needs two strings".into());
                    };
                    self.stack.push(Value::Global(module, name));
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let v = self.persistent_load(pid)?;
                    self.stack.push(v);
                }
                b'J' => {
                    let v = i32::from_le_bytes(self.take(4)?.try_into().unwrap());
                    self.stack.push(Value::Int(v.into()));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.stack.push(Value::Int(v.into()));
                }
                b'M' => {
                    let v = u16::from_le_bytes(self.take(2)?.try_into().unwrap());
                    self.stack.push(Value::Int(v.into()));
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?;
                    if n > 16 {
                        return Err(format!("LONG1 of {n} bytes is too large"));
                    }
                    // Two's complement, little-endian: sign-extend from the top byte.
                    let fill = if b.last().is_some_and(|&x| x & 0x80 != 0) {
                        0xff
                    } else {
                        0
                    };
                    let mut full = [fill; 16];
                    full[..n].copy_from_slice(b);
                    self.stack.push(Value::Int(i128::from_le_bytes(full)));
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.take(8)?.try_into().unwrap());
                    self.stack.push(Value::Float(v));
                }
                b'N' => self.stack.push(Value::None),
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'R' | 0x81 => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = self.reduce(callable, args)?;
                    self.stack.push(v);
                }
                // The state of a state dict (`_metadata`) or an object: not needed.
                b'b' => {
                    self.pop()?;
                    self.top()?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.set_items(vec![k, v])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    self.set_items(items)?;
                }
                b'a' => {
                    let v = self.pop()?;
                    self.append(vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.append(items)?;
                }
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let v = self.top()?.clone();
                    self.stack.push(v);
                }
                _ => return Err(format!("unsupported pickle opcode 0x{op:02x} at byte {at}")),
            }
        }
    }
}

/// A loaded checkpoint: the object tree and the bytes of every storage (little-endian).
pub(crate) struct Checkpoint {
    pub(crate) root: Value,
    storages: HashMap<String, Vec<u8>>,
}

const LEGACY_MAGIC: i128 = 0x1950a86a20f9469cfc6c;

impl Checkpoint {
    /// Parses a checkpoint held in memory; `name` is used in error messages.
    pub(crate) fn from_bytes(bytes: &[u8], name: &str) -> Result<Self> {
        let result = if bytes.starts_with(b"PK\x03\x04") {
            Self::from_zip(bytes)
        } else if bytes.starts_with(&[0x80, 0x02, 0x8a, 0x0a]) {
            Self::from_legacy(bytes)
        } else {
            Err("neither a zip checkpoint (torch >= 1.6) nor a legacy one".into())
        };
        result.map_err(|message| Error::Checkpoint {
            path: name.to_string(),
            message,
        })
    }

    fn from_zip(bytes: &[u8]) -> Result<Self, String> {
        let mut zip = zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| format!("zip: {e}"))?;
        let pkl = zip
            .file_names()
            .filter(|n| *n == "data.pkl" || n.ends_with("/data.pkl") && n.matches('/').count() == 1)
            .min_by_key(|n| n.len())
            .ok_or("no data.pkl in the zip")?
            .to_string();
        let prefix = &pkl[..pkl.len() - "data.pkl".len()];
        let mut read = |name: &str| -> Result<Option<Vec<u8>>, String> {
            let mut f = match zip.by_name(name) {
                Ok(f) => f,
                Err(zip::result::ZipError::FileNotFound) => return Ok(None),
                Err(e) => return Err(format!("zip entry {name}: {e}")),
            };
            let mut buf = Vec::with_capacity(f.size().min(1 << 30) as usize);
            f.read_to_end(&mut buf)
                .map_err(|e| format!("zip entry {name}: {e}"))?;
            Ok(Some(buf))
        };
        let pickle = read(&pkl)?.ok_or("no data.pkl")?;
        let big_endian = read(&format!("{prefix}byteorder"))?.is_some_and(|b| b == b"big");
        let (root, _, refs) = Unpickler::new(&pickle, 0).load()?;
        let mut storages = HashMap::new();
        for s in &refs {
            if storages.contains_key(&s.key) {
                continue;
            }
            let name = format!("{prefix}data/{}", s.key);
            let mut data = read(&name)?.ok_or(format!("missing storage {name}"))?;
            if big_endian {
                data.chunks_exact_mut(s.dtype.size())
                    .for_each(|c| c.reverse());
            }
            storages.insert(s.key.clone(), data);
        }
        Ok(Self { root, storages })
    }

    fn from_legacy(bytes: &[u8]) -> Result<Self, String> {
        let mut pos = 0;
        let mut next = |what: &str| -> Result<(Value, Vec<Rc<StorageRef>>), String> {
            let (v, end, refs) = Unpickler::new(bytes, pos)
                .load()
                .map_err(|e| format!("{what}: {e}"))?;
            pos = end;
            Ok((v, refs))
        };
        if !matches!(next("magic number")?.0, Value::Int(LEGACY_MAGIC)) {
            return Err("bad magic number".into());
        }
        if !matches!(next("protocol version")?.0, Value::Int(1001)) {
            return Err("unsupported legacy protocol version".into());
        }
        if let Value::Dict(info) = next("system info")?.0 {
            if matches!(info.borrow().get("little_endian"), Some(Value::Bool(false))) {
                return Err("big-endian legacy checkpoints are not supported".into());
            }
        }
        let (root, refs) = next("object tree")?;
        let Value::List(keys) = next("storage keys")?.0 else {
            return Err("storage keys are not a list".into());
        };
        let dtypes: HashMap<&str, Scalar> = refs.iter().map(|s| (&*s.key, s.dtype)).collect();
        let mut storages = HashMap::new();
        for key in keys.borrow().iter() {
            let Value::Str(key) = key else {
                return Err("a storage key is not a string".into());
            };
            let dtype = *dtypes.get(&**key).ok_or(format!("storage {key} unused"))?;
            let mut u = Unpickler::new(bytes, pos);
            let numel = u.u64()?;
            let data = numel
                .checked_mul(dtype.size())
                .ok_or("storage size overflows")
                .and_then(|n| u.take(n).map_err(|_| "storage data truncated"))
                .map_err(|e| format!("storage {key}: {e}"))?;
            pos = u.pos;
            storages.insert(key.to_string(), data.to_vec());
        }
        Ok(Self { root, storages })
    }

    /// A tensor's values as f32, contiguous in row-major order.
    pub(crate) fn f32(&self, t: &TensorRef, name: &str) -> Result<Vec<f32>> {
        let bad = |message: String| Error::Checkpoint {
            path: name.to_string(),
            message,
        };
        let size = t.dtype().size();
        let data = self
            .storages
            .get(&t.storage.key)
            .ok_or_else(|| bad(format!("storage {} is not in the file", t.storage.key)))?;
        // Checked: sizes and strides come from the file.
        let n = t.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        let n = n
            .filter(|&n| n <= 1 << 31)
            .ok_or_else(|| bad(format!("tensor of size {:?} is too large", t.shape)))?;
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut last = t.storage.base.checked_add(t.offset);
        for (&d, &s) in t.shape.iter().zip(&t.stride) {
            last = last.and_then(|l| l.checked_add((d - 1).checked_mul(s)?));
        }
        if !matches!(last, Some(l) if l < data.len() / size) {
            return Err(bad(format!(
                "tensor of size {:?}, stride {:?}, offset {} overruns its storage of {} elements",
                t.shape,
                t.stride,
                t.offset,
                data.len() / size
            )));
        }
        let mut out = Vec::with_capacity(n);
        let mut index = vec![0usize; t.shape.len()];
        let mut at = t.storage.base + t.offset;
        for _ in 0..n {
            out.push(t.dtype().to_f32(&data[at * size..(at + 1) * size]));
            // Odometer over the indices, innermost fastest.
            for d in (0..index.len()).rev() {
                index[d] += 1;
                at += t.stride[d];
                if index[d] < t.shape[d] {
                    break;
                }
                at -= t.stride[d] * t.shape[d];
                index[d] = 0;
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::io::Write;

    /// A tensor entry: name, storage type, storage key, offset, size, stride.
    pub(crate) type Entry<'a> = (&'a str, &'a str, &'a str, usize, &'a [usize], &'a [usize]);

    /// A pickle of `{name: _rebuild_tensor_v2(storage, offset, size, stride, ...)}` as torch
    /// writes it (protocol 2); `legacy` adds the sixth persistent-id field of old files.
    pub(crate) fn state_dict_pickle(entries: &[Entry], legacy: bool) -> Vec<u8> {
        let mut p = vec![0x80, 2, b'}', b'q', 0, b'('];
        for &(name, storage, key, offset, size, stride) in entries {
            let str_op = |p: &mut Vec<u8>, s: &str| {
                p.push(b'X');
                p.extend((s.len() as u32).to_le_bytes());
                p.extend(s.as_bytes());
            };
            let tuple = |p: &mut Vec<u8>, v: &[usize]| {
                p.push(b'(');
                for &x in v {
                    p.extend([b'J']);
                    p.extend((x as i32).to_le_bytes());
                }
                p.push(b't');
            };
            str_op(&mut p, name);
            p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n");
            p.push(b'(');
            p.push(b'(');
            str_op(&mut p, "storage");
            p.extend(format!("ctorch\n{storage}\n").as_bytes());
            str_op(&mut p, key);
            str_op(&mut p, "cpu");
            p.extend([b'K', 6]);
            if legacy {
                p.push(b'N');
            }
            p.extend([b't', b'Q']);
            p.extend([b'K', offset as u8]);
            tuple(&mut p, size);
            tuple(&mut p, stride);
            p.push(0x89);
            p.extend(b"ccollections\nOrderedDict\n)R");
            p.extend([b't', b'R']);
        }
        p.extend([b'u', b'.']);
        p
    }

    pub(crate) fn zip_checkpoint(pickle: &[u8], storages: &[(&str, Vec<u8>)]) -> Vec<u8> {
        let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        w.start_file("my_model/data.pkl", opts).unwrap();
        w.write_all(pickle).unwrap();
        for (key, data) in storages {
            w.start_file(format!("my_model/data/{key}"), opts).unwrap();
            w.write_all(data).unwrap();
        }
        w.start_file("my_model/version", opts).unwrap();
        w.write_all(b"3\n").unwrap();
        w.finish().unwrap().into_inner()
    }

    fn f32_bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn tensor(c: &Checkpoint, name: &str) -> Rc<TensorRef> {
        let Value::Dict(d) = &c.root else { panic!() };
        let Some(Value::Tensor(t)) = d.borrow().get(name).cloned() else {
            panic!("{name}")
        };
        t
    }

    #[test]
    fn zip_with_strides_offsets_and_halves() {
        let pickle = state_dict_pickle(
            &[
                ("w", "FloatStorage", "0", 1, &[2, 3], &[1, 2]), // transposed view, offset 1
                ("h", "HalfStorage", "1", 0, &[2], &[1]),
                ("s", "FloatStorage", "0", 6, &[], &[]), // scalar sharing storage 0
            ],
            false,
        );
        let bytes = zip_checkpoint(
            &pickle,
            &[
                ("0", f32_bytes(&[9.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0])),
                (
                    "1",
                    [0x3c00u16, 0xc000]
                        .iter()
                        .flat_map(|h| h.to_le_bytes())
                        .collect(),
                ),
            ],
        );
        let c = Checkpoint::from_bytes(&bytes, "t.pth").unwrap();
        let w = tensor(&c, "w");
        assert_eq!(w.shape, [2, 3]);
        assert_eq!(c.f32(&w, "w").unwrap(), [0.0, 2.0, 4.0, 1.0, 3.0, 5.0]);
        let h = tensor(&c, "h");
        assert_eq!(h.dtype(), Scalar::F16);
        assert_eq!(c.f32(&h, "h").unwrap(), [1.0, -2.0]);
        assert_eq!(c.f32(&tensor(&c, "s"), "s").unwrap(), [5.0]);
    }

    #[test]
    fn overrun_missing_storage_and_garbage_are_errors() {
        let pickle = state_dict_pickle(&[("w", "FloatStorage", "0", 0, &[4], &[1])], false);
        let short = zip_checkpoint(&pickle, &[("0", f32_bytes(&[1.0, 2.0]))]);
        let c = Checkpoint::from_bytes(&short, "t.pth").unwrap();
        let e = c.f32(&tensor(&c, "w"), "t.pth").unwrap_err().to_string();
        assert!(e.contains("overruns its storage"), "{e}");

        let missing = zip_checkpoint(&pickle, &[]);
        let e = Checkpoint::from_bytes(&missing, "t.pth")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("missing storage my_model/data/0"), "{e}");

        for bad in [
            &b"PK\x03\x04garbage"[..],
            b"hello",
            &pickle[..pickle.len() / 2],
        ] {
            let e = Checkpoint::from_bytes(bad, "bad.pth")
                .err()
                .unwrap()
                .to_string();
            assert!(
                e.starts_with("bad.pth: not a readable PyTorch checkpoint"),
                "{e}"
            );
        }
        // Every truncation of the pickle is an error, never a panic.
        for n in 0..pickle.len() {
            let cut = zip_checkpoint(&pickle[..n], &[("0", f32_bytes(&[1.0; 4]))]);
            assert!(Checkpoint::from_bytes(&cut, "t.pth").is_err(), "{n}");
        }
    }

    #[test]
    fn memo_shares_mutated_dicts_and_long_ints() {
        // d = {}; memo; d['k'] = 1; [get d] -> must see 'k'.  Then LONG1 -1 and a 10-byte magic.
        let mut p = vec![0x80, 2, b'(', b'}', b'q', 7];
        p.extend([0x8c, 1, b'k', b'K', 1, b's']);
        p.extend([b'h', 7, 0x8a, 1, 0xff, 0x8a, 10]);
        p.extend(LEGACY_MAGIC.to_le_bytes()[..10].iter());
        p.extend([b't', b'.']);
        let (v, end, _) = Unpickler::new(&p, 0).load().unwrap();
        assert_eq!(end, p.len());
        let Value::Tuple(t) = v else { panic!() };
        let (Value::Dict(a), Value::Dict(b)) = (&t[0], &t[1]) else {
            panic!()
        };
        assert!(Rc::ptr_eq(a, b));
        assert!(matches!(b.borrow().get("k"), Some(Value::Int(1))));
        assert!(matches!(t[2], Value::Int(-1)));
        assert!(matches!(t[3], Value::Int(LEGACY_MAGIC)));
    }

    #[test]
    fn legacy_format() {
        let pickle = |body: &[u8]| [&[0x80, 2][..], body, b"."].concat();
        let mut f = pickle(&[&[0x8a, 10][..], &LEGACY_MAGIC.to_le_bytes()[..10]].concat());
        f.extend(pickle(&[b'M', 0xe9, 0x03]));
        f.extend(pickle(b"}"));
        f.extend(state_dict_pickle(
            &[("w", "FloatStorage", "94", 0, &[2], &[1])],
            true,
        ));
        f.extend(pickle(b"](X\x02\x00\x00\x0094e"));
        f.extend(2u64.to_le_bytes());
        f.extend(f32_bytes(&[1.5, -2.5]));
        let c = Checkpoint::from_bytes(&f, "old.pth").unwrap();
        assert_eq!(c.f32(&tensor(&c, "w"), "w").unwrap(), [1.5, -2.5]);
        let e = Checkpoint::from_bytes(&f[..f.len() - 1], "old.pth")
            .err()
            .unwrap();
        assert!(
            e.to_string().contains("storage 94: storage data truncated"),
            "{e}"
        );
    }
}
