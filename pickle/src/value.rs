//! The value model a pickle turns into.
//!
//! The pickle machine builds a tree of plain data: nothing in it can run code. Python built-ins map to the obvious
//! variants; the few globals we understand (numpy arrays and dtypes, torch tensors, `OrderedDict`) get typed variants
//! of their own; every other global becomes [`Value::Global`] (a reference) or [`Value::Object`] (a recorded call
//! that was never made). Array payloads are reference counted ([`std::sync::Arc`]) so that a frame referenced twice
//! through the pickle memo (Bridge `observations` / `next_observations`) is stored once.

use std::sync::Arc;

use crate::array::NdArray;
use crate::tensor::TorchTensor;

/// A numpy dtype as recorded by `numpy.dtype(...)` plus its `BUILD` state (or parsed from an `.npy` `descr`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dtype {
    /// Kind of element.
    pub kind: DtypeKind,
    /// Bytes per element (`8` for `f8`, `1` for `u1`; for `U` the number of bytes, i.e. 4 × characters).
    pub itemsize: usize,
    /// Byte order of multi-byte elements.
    pub byte_order: ByteOrder,
    /// The type string exactly as given (`"f8"`, `"u1"`, `"O8"`, `"<f4"`).
    pub name: String,
}

/// numpy's one-letter dtype kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DtypeKind {
    /// `b` / `?`: bool, one byte.
    Bool,
    /// `i`: signed integer.
    Int,
    /// `u`: unsigned integer.
    UInt,
    /// `f`: IEEE float (2, 4 or 8 bytes).
    Float,
    /// `c`: complex.
    Complex,
    /// `O`: Python objects (the array payload is a list of values, not bytes).
    Object,
    /// `S`: fixed-width bytes.
    Bytes,
    /// `U`: fixed-width UCS-4 text.
    Unicode,
    /// `V`: raw or structured records.
    Void,
    /// `M`: datetime64.
    Datetime,
    /// `m`: timedelta64.
    Timedelta,
}

/// Byte order of an array's elements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    /// `<` (and `=`, the writer's native order, which is little-endian on every platform numpy and torch ship for).
    Little,
    /// `>`.
    Big,
    /// `|`: not applicable (one-byte and object elements).
    NotApplicable,
}

impl Dtype {
    /// Parses a numpy type string such as `f8`, `<f4`, `|u1`, `O8`, `?`, `<U5`.
    ///
    /// Returns `None` for strings that are not a simple typestr (structured descriptions are lists, not strings).
    pub fn parse(s: &str) -> Option<Dtype> {
        let mut chars = s.chars().peekable();
        let byte_order = match chars.peek() {
            Some('<') | Some('=') => {
                chars.next();
                ByteOrder::Little
            }
            Some('>') => {
                chars.next();
                ByteOrder::Big
            }
            Some('|') => {
                chars.next();
                ByteOrder::NotApplicable
            }
            _ => ByteOrder::Little,
        };
        let kind_char = chars.next()?;
        let digits: String = chars.collect();
        let kind = match kind_char {
            'b' | '?' => DtypeKind::Bool,
            'i' => DtypeKind::Int,
            'u' => DtypeKind::UInt,
            'f' => DtypeKind::Float,
            'c' => DtypeKind::Complex,
            'O' => DtypeKind::Object,
            'S' | 'a' => DtypeKind::Bytes,
            'U' => DtypeKind::Unicode,
            'V' => DtypeKind::Void,
            'M' => DtypeKind::Datetime,
            'm' => DtypeKind::Timedelta,
            _ => return None,
        };
        // Datetime units ("M8[ns]") follow the size in brackets.
        let size_part = digits.split('[').next().unwrap_or("");
        let itemsize = if size_part.is_empty() {
            match kind {
                DtypeKind::Bool => 1,
                DtypeKind::Object => 8,
                DtypeKind::Bytes | DtypeKind::Unicode | DtypeKind::Void => 0,
                _ => return None,
            }
        } else {
            let n: usize = size_part.parse().ok()?;
            if kind == DtypeKind::Unicode {
                n.checked_mul(4)?
            } else {
                n
            }
        };
        let valid_size = match kind {
            DtypeKind::Bool => itemsize == 1,
            DtypeKind::Int | DtypeKind::UInt => matches!(itemsize, 1 | 2 | 4 | 8),
            DtypeKind::Float => matches!(itemsize, 2 | 4 | 8 | 16),
            DtypeKind::Complex => matches!(itemsize, 8 | 16 | 32),
            DtypeKind::Object => itemsize == 8 || itemsize == 4,
            DtypeKind::Datetime | DtypeKind::Timedelta => itemsize == 8,
            DtypeKind::Bytes | DtypeKind::Unicode | DtypeKind::Void => true,
        };
        if !valid_size {
            return None;
        }
        let byte_order = if itemsize <= 1 || kind == DtypeKind::Object {
            ByteOrder::NotApplicable
        } else {
            byte_order
        };
        Some(Dtype {
            kind,
            itemsize,
            byte_order,
            name: s.to_string(),
        })
    }

    /// The `.npy`-style type string with an explicit byte order, e.g. `<f8`, `|u1`, `|O`.
    pub fn typestr(&self) -> String {
        let bo = match self.byte_order {
            ByteOrder::Little => '<',
            ByteOrder::Big => '>',
            ByteOrder::NotApplicable => '|',
        };
        let kind = match self.kind {
            DtypeKind::Bool => 'b',
            DtypeKind::Int => 'i',
            DtypeKind::UInt => 'u',
            DtypeKind::Float => 'f',
            DtypeKind::Complex => 'c',
            DtypeKind::Object => return "|O".to_string(),
            DtypeKind::Bytes => 'S',
            DtypeKind::Unicode => return format!("{bo}U{}", self.itemsize / 4),
            DtypeKind::Void => 'V',
            DtypeKind::Datetime => 'M',
            DtypeKind::Timedelta => 'm',
        };
        format!("{bo}{kind}{}", self.itemsize)
    }
}

/// A value read from a pickle. Nothing in it was executed.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An int that fits in 64 bits.
    Int(i64),
    /// A larger int: little-endian two's-complement bytes, as `LONG1`/`LONG4` store them.
    BigInt(Vec<u8>),
    /// A float.
    Float(f64),
    /// A `str` (Python 2 `str` from `STRING`/`BINSTRING` is decoded as latin-1, like numpy's `encoding='latin1'`).
    Str(String),
    /// `bytes` / `bytearray`.
    Bytes(Arc<[u8]>),
    /// A list.
    List(Vec<Value>),
    /// A tuple.
    Tuple(Vec<Value>),
    /// A dict (or `collections.OrderedDict`), in insertion order. Keys that a hostile pickle sets twice (Python
    /// would keep the last value) are kept in order; [`Value::get`] and [`Value::get_int`] return the last.
    Dict(Vec<(Value, Value)>),
    /// A set.
    Set(Vec<Value>),
    /// A frozenset.
    FrozenSet(Vec<Value>),
    /// A numpy array (or numpy scalar, as a 0-d array).
    NdArray(NdArray),
    /// A bare numpy dtype object (not inside an array).
    Dtype(Dtype),
    /// A torch tensor (`torch._utils._rebuild_tensor_v2`): a view of a storage, whose bytes live outside the pickle.
    Tensor(TorchTensor),
    /// A reference to a global (`module.name`) that was never imported.
    Global {
        /// Module path, e.g. `torch`.
        module: String,
        /// Attribute name, e.g. `FloatStorage`.
        name: String,
    },
    /// A call or instantiation of a global we do not interpret, recorded instead of executed
    /// (`REDUCE`, `NEWOBJ`, `NEWOBJ_EX`, `INST`, `OBJ`, `copyreg._reconstructor`).
    Object {
        /// Module of the callable.
        module: String,
        /// Name of the callable.
        name: String,
        /// The argument tuple (for `NEWOBJ_EX`: a 2-tuple `(args, kwargs)`).
        args: Box<Value>,
        /// The `BUILD` state, if any (`__setstate__` argument).
        state: Option<Box<Value>>,
        /// Items added by `APPEND(S)` (list subclasses).
        list_items: Vec<Value>,
        /// Items added by `SETITEM(S)` (dict subclasses such as `defaultdict`).
        dict_items: Vec<(Value, Value)>,
    },
    /// A persistent id (`PERSID`/`BINPERSID`) that no interpreted global consumed.
    PersistentId(Box<Value>),
}

impl Value {
    /// A short name of the variant, for error messages.
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) | Value::BigInt(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::List(_) => "list",
            Value::Tuple(_) => "tuple",
            Value::Dict(_) => "dict",
            Value::Set(_) => "set",
            Value::FrozenSet(_) => "frozenset",
            Value::NdArray(_) => "ndarray",
            Value::Dtype(_) => "dtype",
            Value::Tensor(_) => "tensor",
            Value::Global { .. } => "global",
            Value::Object { .. } => "object",
            Value::PersistentId(_) => "persistent id",
        }
    }

    /// Looks up a string key in a dict (`None` for other variants or a missing key).
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items
                .iter()
                .rev()
                .find(|(k, _)| matches!(k, Value::Str(s) if s == key))
                .map(|(_, v)| v),
            _ => None,
        }
    }

    /// Looks up an integer key in a dict (torch optimizer state is keyed by parameter index).
    pub fn get_int(&self, key: i64) -> Option<&Value> {
        match self {
            Value::Dict(items) => items
                .iter()
                .rev()
                .find(|(k, _)| matches!(k, Value::Int(i) if *i == key))
                .map(|(_, v)| v),
            _ => None,
        }
    }

    /// The items of a list or tuple.
    pub fn as_seq(&self) -> Option<&[Value]> {
        match self {
            Value::List(v) | Value::Tuple(v) => Some(v),
            _ => None,
        }
    }

    /// The pairs of a dict.
    pub fn as_dict(&self) -> Option<&[(Value, Value)]> {
        match self {
            Value::Dict(v) => Some(v),
            _ => None,
        }
    }

    /// The text of a `str`.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    /// An int (`bool` counts as 0/1, like Python; a 0-d integer numpy scalar counts too).
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(i64::from(*b)),
            Value::NdArray(a) if a.shape.is_empty() => {
                a.to_i64_vec().ok().and_then(|v| v.first().copied())
            }
            _ => None,
        }
    }

    /// A float (ints convert; a 0-d numeric numpy scalar counts too).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Float(f) => Some(*f),
            Value::Int(i) => Some(*i as f64),
            Value::Bool(b) => Some(f64::from(u8::from(*b))),
            Value::NdArray(a) if a.shape.is_empty() => {
                a.to_f64_vec().ok().and_then(|v| v.first().copied())
            }
            _ => None,
        }
    }

    /// A bool (`True`/`False` only).
    pub fn as_bool(&self) -> Option<bool> {
        match self {
            Value::Bool(b) => Some(*b),
            _ => None,
        }
    }

    /// The array, if this is a numpy array or scalar.
    pub fn as_ndarray(&self) -> Option<&NdArray> {
        match self {
            Value::NdArray(a) => Some(a),
            _ => None,
        }
    }

    /// The tensor, if this is a torch tensor.
    pub fn as_tensor(&self) -> Option<&TorchTensor> {
        match self {
            Value::Tensor(t) => Some(t),
            _ => None,
        }
    }
}
