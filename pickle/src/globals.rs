//! The whitelist: what `REDUCE`, `NEWOBJ` and `BUILD` mean for the few globals we understand.
//!
//! Nothing is ever imported or called. numpy's array/dtype/scalar reconstructors (both the numpy 1.x
//! `numpy.core.multiarray` and the numpy 2.x `numpy._core.multiarray` spelling), `collections.OrderedDict`,
//! `set`/`frozenset`/`bytearray`, `_codecs.encode` (how protocol 2 stores `bytes`), `copyreg._reconstructor` and
//! torch's tensor rebuilders are interpreted from their arguments; every other callable is recorded as an opaque
//! [`crate::Value::Object`] (e.g. the ROS genpy messages in Bridge's `agent_data.pkl`).

use std::sync::Arc;

use crate::array::{ArrayData, NdArray, checked_numel};
use crate::tensor::{TorchDtype, TorchStorage, TorchTensor};
use crate::value::{ByteOrder, Dtype, DtypeKind};
use crate::vm::{Id, Machine, Node, ObjectNode, PickleError};

fn is_multiarray(module: &str) -> bool {
    module == "numpy.core.multiarray" || module == "numpy._core.multiarray"
}

impl Machine<'_> {
    fn global_of(&self, id: Id) -> Option<(&str, &str)> {
        match &self.nodes[id as usize] {
            Node::Global(g) => Some((g.0.as_str(), g.1.as_str())),
            _ => None,
        }
    }

    fn bad_args(&self, module: &str, name: &str, reason: impl Into<String>) -> PickleError {
        PickleError::BadGlobalArgs {
            global: format!("{module}.{name}"),
            offset: self.op_at,
            reason: reason.into(),
        }
    }

    fn opaque(&self, module: &str, name: &str, args: Id) -> Node {
        Node::Object(Box::new(ObjectNode {
            module: module.to_string(),
            name: name.to_string(),
            args,
            state: None,
            list_items: Vec::new(),
            dict_items: Vec::new(),
        }))
    }

    /// `REDUCE` (and `INST`/`OBJ`): `callable(*args)`, interpreted or recorded.
    pub(crate) fn call(&mut self, callable: Id, args: Id) -> Result<Node, PickleError> {
        let Some((module, name)) = self.global_of(callable) else {
            // Calling something that is not a global (e.g. the result of `getattr`): record it opaquely.
            let pair = self.alloc(Node::Tuple(Box::new([callable, args])))?;
            let kind = self.kind(callable);
            return Ok(self.opaque("<call>", kind, pair));
        };
        let (module, name) = (module.to_string(), name.to_string());
        let argv: Vec<Id> = match &self.nodes[args as usize] {
            Node::Tuple(v) => v.to_vec(),
            _ => return Err(self.type_err("argument tuple", args)),
        };
        match (module.as_str(), name.as_str()) {
            (m, "_reconstruct") if is_multiarray(m) => Ok(Node::ArrayPending),
            ("numpy", "dtype") => {
                let s = argv.first().and_then(|&a| self.str_of(a));
                let s = s.ok_or_else(|| {
                    self.bad_args(&module, &name, "first argument is not a type string")
                })?;
                let d = Dtype::parse(s)
                    .ok_or_else(|| self.bad_args(&module, &name, format!("type string {s:?}")))?;
                Ok(Node::Dtype(Box::new(d)))
            }
            (m, "scalar") if is_multiarray(m) => self.numpy_scalar(&module, &name, &argv),
            ("collections", "OrderedDict") => self.ordered_dict(&module, &name, &argv),
            ("builtins" | "__builtin__", "set" | "frozenset") => {
                let items = match argv.first() {
                    None => Vec::new(),
                    Some(&a) => self
                        .seq_of(a)
                        .ok_or_else(|| self.bad_args(&module, &name, "not a list"))?
                        .to_vec(),
                };
                Ok(if name == "set" {
                    Node::Set(items)
                } else {
                    Node::FrozenSet(items.into())
                })
            }
            ("builtins" | "__builtin__", "bytearray") | ("_codecs", "encode") => {
                self.encode(&module, &name, &argv)
            }
            ("copyreg" | "copy_reg", "_reconstructor") => {
                let cls = argv
                    .first()
                    .and_then(|&c| self.global_of(c))
                    .map(|(m, n)| (m.to_string(), n.to_string()));
                let (m, n) = cls.ok_or_else(|| {
                    self.bad_args(&module, &name, "first argument is not a class")
                })?;
                Ok(self.opaque(&m, &n, args))
            }
            ("torch._utils", "_rebuild_tensor_v2" | "_rebuild_tensor") => {
                self.rebuild_tensor(&module, &name, &argv)
            }
            ("torch._utils", "_rebuild_parameter" | "_rebuild_parameter_with_state") => {
                let data = argv
                    .first()
                    .copied()
                    .ok_or_else(|| self.bad_args(&module, &name, "no arguments"))?;
                let requires_grad = argv.get(1).and_then(|&a| self.int_of(a)).unwrap_or(0) != 0;
                match &self.nodes[data as usize] {
                    Node::Tensor(t) => {
                        let mut t = t.clone();
                        t.requires_grad = requires_grad;
                        Ok(Node::Tensor(t))
                    }
                    _ => Err(self.bad_args(
                        &module,
                        &name,
                        format!("data is a {}, not a tensor", self.kind(data)),
                    )),
                }
            }
            _ => Ok(self.opaque(&module, &name, args)),
        }
    }

    /// `NEWOBJ`: `cls.__new__(cls, *args)`.
    pub(crate) fn new_obj(&mut self, cls: Id, args: Id) -> Result<Node, PickleError> {
        match self.global_of(cls) {
            Some(("collections", "OrderedDict")) => Ok(Node::Dict(Vec::new())),
            Some(("builtins" | "__builtin__", "set")) => Ok(Node::Set(Vec::new())),
            Some((m, n)) => {
                let (m, n) = (m.to_string(), n.to_string());
                Ok(self.opaque(&m, &n, args))
            }
            None => Err(self.type_err("class (global)", cls)),
        }
    }

    /// `BUILD`: `obj.__setstate__(state)`.
    pub(crate) fn build(&mut self, obj: Id, state: Id) -> Result<(), PickleError> {
        match &self.nodes[obj as usize] {
            Node::ArrayPending => {
                let node = self.array_from_state(state)?;
                self.nodes[obj as usize] = node;
            }
            Node::Dtype(_) => {
                let endian = self
                    .seq_of(state)
                    .and_then(|s| s.get(1).copied())
                    .and_then(|e| self.str_of(e));
                let order = match endian {
                    Some("<") | Some("=") => ByteOrder::Little,
                    Some(">") => ByteOrder::Big,
                    Some("|") => ByteOrder::NotApplicable,
                    _ => return Err(self.invalid("numpy dtype state without a byte-order string")),
                };
                if let Node::Dtype(d) = &mut self.nodes[obj as usize]
                    && d.itemsize > 1
                    && d.kind != DtypeKind::Object
                {
                    d.byte_order = order;
                }
            }
            Node::Object(_) => {
                if let Node::Object(o) = &mut self.nodes[obj as usize] {
                    o.state = Some(state);
                }
            }
            // OrderedDict instances carry attributes (torch's `_metadata`); a plain dict cannot hold them.
            Node::Dict(_) => {}
            _ => return Err(self.type_err("object, ndarray or dtype to BUILD", obj)),
        }
        Ok(())
    }

    /// numpy's `ndarray.__setstate__((version, shape, dtype, is_fortran, data))`.
    fn array_from_state(&self, state: Id) -> Result<Node, PickleError> {
        let st = self
            .seq_of(state)
            .ok_or_else(|| self.type_err("ndarray state tuple", state))?;
        let st = match st.len() {
            5 => &st[1..],
            4 => st,
            n => return Err(self.invalid(format!("ndarray state of {n} items (expected 4 or 5)"))),
        };
        let shape = self.shape_of(st[0])?;
        let dtype = match &self.nodes[st[1] as usize] {
            Node::Dtype(d) => (**d).clone(),
            _ => return Err(self.type_err("dtype in ndarray state", st[1])),
        };
        let fortran = self
            .int_of(st[2])
            .ok_or_else(|| self.type_err("bool is_fortran", st[2]))?
            != 0;
        let numel = checked_numel(&shape)
            .ok_or_else(|| self.invalid(format!("array shape {shape:?} overflows")))?;
        if dtype.kind == DtypeKind::Object {
            let n = self
                .seq_of(st[3])
                .ok_or_else(|| self.type_err("list of objects", st[3]))?
                .len();
            if n != numel {
                return Err(
                    self.invalid(format!("object array of shape {shape:?} holds {n} objects"))
                );
            }
            let a = NdArray {
                dtype,
                shape,
                fortran_order: fortran,
                data: ArrayData::Objects(Vec::new()),
            };
            return Ok(Node::ObjArray(Box::new((a, st[3]))));
        }
        let bytes = self.bytes_of(st[3])?;
        NdArray::from_raw(dtype, shape, fortran, bytes)
            .map(|a| Node::Array(Box::new(a)))
            .map_err(|source| PickleError::Array {
                offset: self.op_at,
                source,
            })
    }

    fn shape_of(&self, id: Id) -> Result<Vec<usize>, PickleError> {
        let dims = self
            .seq_of(id)
            .ok_or_else(|| self.type_err("shape tuple", id))?;
        dims.iter()
            .map(|&d| match self.int_of(d) {
                Some(v) if v >= 0 => Ok(v as usize),
                _ => Err(self.invalid("shape entry (not a non-negative int)")),
            })
            .collect()
    }

    /// Raw bytes, also from a latin-1 `str` (Python 2 pickles).
    fn bytes_of(&self, id: Id) -> Result<Arc<[u8]>, PickleError> {
        match &self.nodes[id as usize] {
            Node::Bytes(b) => Ok(b.clone()),
            Node::Str(s) => latin1_bytes(s)
                .map(Arc::from)
                .ok_or_else(|| self.invalid("non-latin-1 str as bytes")),
            _ => Err(self.type_err("bytes", id)),
        }
    }

    fn numpy_scalar(&self, module: &str, name: &str, argv: &[Id]) -> Result<Node, PickleError> {
        let (&d, rest) = argv
            .split_first()
            .ok_or_else(|| self.bad_args(module, name, "no arguments"))?;
        let dtype = match &self.nodes[d as usize] {
            Node::Dtype(d) => (**d).clone(),
            _ => return Err(self.bad_args(module, name, "first argument is not a dtype")),
        };
        let &data = rest
            .first()
            .ok_or_else(|| self.bad_args(module, name, "no payload"))?;
        if dtype.kind == DtypeKind::Object {
            return Err(self.bad_args(module, name, "object scalars are not supported"));
        }
        let bytes = self.bytes_of(data)?;
        NdArray::from_raw(dtype, Vec::new(), false, bytes)
            .map(|a| Node::Array(Box::new(a)))
            .map_err(|source| PickleError::Array {
                offset: self.op_at,
                source,
            })
    }

    fn ordered_dict(&self, module: &str, name: &str, argv: &[Id]) -> Result<Node, PickleError> {
        let Some(&items) = argv.first() else {
            return Ok(Node::Dict(Vec::new()));
        };
        let items = self
            .seq_of(items)
            .ok_or_else(|| self.bad_args(module, name, "argument is not a list"))?;
        let mut pairs = Vec::with_capacity(items.len());
        for &p in items {
            match self.seq_of(p) {
                Some([k, v]) => pairs.push((*k, *v)),
                _ => return Err(self.bad_args(module, name, "item is not a (key, value) pair")),
            }
        }
        Ok(Node::Dict(pairs))
    }

    /// `_codecs.encode(text, 'latin1')` (protocol-2 `bytes`) and `bytearray(...)`.
    fn encode(&self, module: &str, name: &str, argv: &[Id]) -> Result<Node, PickleError> {
        let Some(&first) = argv.first() else {
            return Ok(Node::Bytes(Arc::from(&[][..])));
        };
        if let Node::Bytes(b) = &self.nodes[first as usize] {
            return Ok(Node::Bytes(b.clone()));
        }
        let text = self
            .str_of(first)
            .ok_or_else(|| self.bad_args(module, name, "first argument is not a str"))?;
        let enc = argv
            .get(1)
            .and_then(|&e| self.str_of(e))
            .unwrap_or("utf-8")
            .to_ascii_lowercase();
        let bytes = match enc.as_str() {
            "latin1" | "latin-1" | "iso-8859-1" => latin1_bytes(text)
                .ok_or_else(|| self.bad_args(module, name, "text is not latin-1"))?,
            "utf8" | "utf-8" => text.as_bytes().to_vec(),
            other => return Err(self.bad_args(module, name, format!("encoding {other:?}"))),
        };
        Ok(Node::Bytes(Arc::from(bytes)))
    }

    /// `_rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad, backward_hooks[, metadata])`
    /// where `storage` is the persistent id `('storage', torch.<X>Storage, key, location, numel)`.
    fn rebuild_tensor(&self, module: &str, name: &str, argv: &[Id]) -> Result<Node, PickleError> {
        if argv.len() < 4 {
            return Err(self.bad_args(
                module,
                name,
                format!("{} arguments (expected at least 4)", argv.len()),
            ));
        }
        let storage = self
            .storage_of(argv[0])
            .map_err(|r| self.bad_args(module, name, r))?;
        let offset = self.int_of(argv[1]).filter(|&o| o >= 0);
        let offset = offset.ok_or_else(|| {
            self.bad_args(module, name, "storage offset is not a non-negative int")
        })?;
        let shape = self.shape_of(argv[2])?;
        let stride = self.shape_of(argv[3])?;
        if shape.len() != stride.len() {
            return Err(self.bad_args(
                module,
                name,
                format!("size {shape:?} and stride {stride:?} differ in rank"),
            ));
        }
        let requires_grad = argv.get(4).and_then(|&a| self.int_of(a)).unwrap_or(0) != 0;
        Ok(Node::Tensor(Box::new(TorchTensor {
            storage,
            offset: offset as u64,
            shape: shape.into_iter().map(|d| d as u64).collect(),
            stride: stride.into_iter().map(|d| d as u64).collect(),
            requires_grad,
        })))
    }

    fn storage_of(&self, id: Id) -> Result<TorchStorage, String> {
        let Node::PersistentId(pid) = &self.nodes[id as usize] else {
            return Err(format!(
                "storage is a {}, not a persistent id",
                self.kind(id)
            ));
        };
        let t = self.seq_of(*pid).ok_or("persistent id is not a tuple")?;
        if t.len() != 5 || self.str_of(t[0]) != Some("storage") {
            return Err("persistent id is not ('storage', class, key, location, numel)".into());
        }
        let (m, cls) = self
            .global_of(t[1])
            .ok_or("storage class is not a global")?;
        let dtype = TorchDtype::from_storage_class(cls)
            .filter(|_| m == "torch")
            .ok_or_else(|| format!("unknown storage class {m}.{cls}"))?;
        let key = match (self.str_of(t[2]), self.int_of(t[2])) {
            (Some(s), _) => s.to_string(),
            (None, Some(i)) => i.to_string(),
            _ => return Err("storage key is not a str".into()),
        };
        let location = self
            .str_of(t[3])
            .ok_or("storage location is not a str")?
            .to_string();
        let numel = self
            .int_of(t[4])
            .filter(|&n| n >= 0)
            .ok_or("storage numel is not a non-negative int")?;
        Ok(TorchStorage {
            key,
            dtype,
            location,
            numel: numel as u64,
        })
    }
}

fn latin1_bytes(s: &str) -> Option<Vec<u8>> {
    s.chars().map(|c| u8::try_from(u32::from(c)).ok()).collect()
}
