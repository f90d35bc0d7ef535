//! The pickle machine: opcodes in, a [`Value`] tree out, nothing executed.
//!
//! Pickle is a stack language whose containers are mutable and shared through a memo: a list is memoised while it
//! is still empty and filled later by `APPENDS`, and a later `BINGET` must see the filled list. So the machine works
//! on an arena of [`Node`]s addressed by index (the stack and the memo hold indices), mutates nodes in place, and
//! only at `STOP` turns the graph into a tree. Every length read from the input is checked against the bytes that
//! are actually left before anything is allocated, and stack, memo, arena, nesting depth and output size are capped
//! by [`Limits`], so a hostile file costs at most a bounded amount of memory and time.

use std::collections::HashMap;
use std::sync::Arc;

use crate::array::NdArray;
pub use crate::error::PickleError;
use crate::tensor::TorchTensor;
use crate::value::{Dtype, Value};

/// Caps on what one pickle may use. The defaults are far above what numpy, torch and Bridge files need.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Most items on the stack at once.
    pub max_stack: usize,
    /// Most memo entries.
    pub max_memo: usize,
    /// Most nodes (values created by opcodes).
    pub max_nodes: usize,
    /// Deepest nesting of containers in the result.
    pub max_depth: usize,
    /// Most values in the result tree (memo sharing can expand a small pickle exponentially).
    pub max_values: usize,
    /// Most bytes of text copied into the result tree (array and bytes payloads are shared, not copied).
    pub max_copied_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_stack: 1 << 22,
            max_memo: 1 << 24,
            max_nodes: 1 << 24,
            max_depth: 200,
            max_values: 1 << 24,
            max_copied_bytes: 1 << 30,
        }
    }
}

pub(crate) type Id = u32;

/// A memo/stack-addressable value under construction. Kept small (32 bytes): big payloads are boxed.
#[derive(Debug)]
pub(crate) enum Node {
    None,
    Bool(bool),
    Int(i64),
    BigInt(Box<[u8]>),
    Float(f64),
    Str(Box<str>),
    Bytes(Arc<[u8]>),
    List(Vec<Id>),
    Tuple(Box<[Id]>),
    Dict(Vec<(Id, Id)>),
    Set(Vec<Id>),
    FrozenSet(Box<[Id]>),
    Global(Box<(String, String)>),
    Object(Box<ObjectNode>),
    PersistentId(Id),
    Dtype(Box<Dtype>),
    /// `_reconstruct(ndarray, ...)` before its BUILD.
    ArrayPending,
    Array(Box<NdArray>),
    /// An object array: the elements are the list node `items`.
    ObjArray(Box<(NdArray, Id)>),
    Tensor(Box<TorchTensor>),
}

#[derive(Debug)]
pub(crate) struct ObjectNode {
    pub module: String,
    pub name: String,
    pub args: Id,
    pub state: Option<Id>,
    pub list_items: Vec<Id>,
    pub dict_items: Vec<(Id, Id)>,
}

#[derive(Debug, Clone, Copy)]
enum Slot {
    Mark,
    Val(Id),
}

/// The machine state.
pub(crate) struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    /// Offset of the opcode being executed.
    pub(crate) op_at: usize,
    pub(crate) op: &'static str,
    pub(crate) nodes: Vec<Node>,
    stack: Vec<Slot>,
    memo: HashMap<u64, Id>,
    limits: Limits,
}

/// Reads one pickle from `data` with the default [`Limits`].
pub fn load(data: &[u8]) -> Result<Value, PickleError> {
    load_with(data, &Limits::default())
}

/// Reads one pickle from `data`; returns the value and the number of bytes consumed (up to and including STOP).
pub fn load_with_len(data: &[u8], limits: &Limits) -> Result<(Value, usize), PickleError> {
    let mut m = Machine {
        data,
        pos: 0,
        op_at: 0,
        op: "",
        nodes: Vec::new(),
        stack: Vec::new(),
        memo: HashMap::new(),
        limits: *limits,
    };
    let root = m.run()?;
    let used = m.pos;
    let mut b = crate::build::Builder::new(&m.nodes, limits);
    Ok((b.build(root, 0)?, used))
}

/// Reads one pickle from `data` with explicit [`Limits`]. Bytes after STOP are ignored, as `pickle.loads` does.
pub fn load_with(data: &[u8], limits: &Limits) -> Result<Value, PickleError> {
    load_with_len(data, limits).map(|(v, _)| v)
}

impl<'a> Machine<'a> {
    // ---- errors -------------------------------------------------------------------------------------------

    pub(crate) fn type_err(&self, expected: &'static str, id: Id) -> PickleError {
        PickleError::Type {
            opcode: self.op,
            offset: self.op_at,
            expected,
            found: self.kind(id),
        }
    }

    pub(crate) fn invalid(&self, what: impl Into<String>) -> PickleError {
        PickleError::Invalid {
            opcode: self.op,
            offset: self.op_at,
            what: what.into(),
        }
    }

    pub(crate) fn kind(&self, id: Id) -> &'static str {
        match &self.nodes[id as usize] {
            Node::None => "None",
            Node::Bool(_) => "bool",
            Node::Int(_) | Node::BigInt(_) => "int",
            Node::Float(_) => "float",
            Node::Str(_) => "str",
            Node::Bytes(_) => "bytes",
            Node::List(_) => "list",
            Node::Tuple(_) => "tuple",
            Node::Dict(_) => "dict",
            Node::Set(_) => "set",
            Node::FrozenSet(_) => "frozenset",
            Node::Global(_) => "global",
            Node::Object(_) => "object",
            Node::PersistentId(_) => "persistent id",
            Node::Dtype(_) => "dtype",
            Node::ArrayPending => "ndarray (unbuilt)",
            Node::Array(_) | Node::ObjArray(_) => "ndarray",
            Node::Tensor(_) => "tensor",
        }
    }

    // ---- input --------------------------------------------------------------------------------------------

    fn take(&mut self, n: u64) -> Result<&'a [u8], PickleError> {
        let available = self.data.len() - self.pos;
        if n > available as u64 {
            return Err(PickleError::Truncated {
                opcode: self.op,
                offset: self.op_at,
                needed: n,
                available,
            });
        }
        let n = n as usize;
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, PickleError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> Result<u32, PickleError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64, PickleError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn line(&mut self) -> Result<&'a [u8], PickleError> {
        let rest = &self.data[self.pos..];
        match rest.iter().position(|&b| b == b'\n') {
            Some(i) => {
                self.pos += i + 1;
                let l = &rest[..i];
                Ok(l.strip_suffix(b"\r").unwrap_or(l))
            }
            None => Err(PickleError::Truncated {
                opcode: self.op,
                offset: self.op_at,
                needed: rest.len() as u64 + 1,
                available: rest.len(),
            }),
        }
    }

    fn line_str(&mut self) -> Result<&'a str, PickleError> {
        let l = self.line()?;
        std::str::from_utf8(l).map_err(|_| self.invalid("non-UTF-8 text line"))
    }

    /// The decimal memo index of the text opcodes `PUT` / `GET`.
    fn memo_index_line(&mut self) -> Result<u64, PickleError> {
        let l = self.line_str()?;
        l.trim()
            .parse()
            .map_err(|_| self.invalid(format!("memo index {l:?}")))
    }

    fn utf8(&self, b: &[u8]) -> Result<Box<str>, PickleError> {
        match std::str::from_utf8(b) {
            Ok(s) => Ok(s.into()),
            Err(e) => Err(self.invalid(format!("UTF-8 in string ({e})"))),
        }
    }

    // ---- arena, stack, memo -------------------------------------------------------------------------------

    pub(crate) fn alloc(&mut self, n: Node) -> Result<Id, PickleError> {
        if self.nodes.len() >= self.limits.max_nodes {
            return Err(PickleError::Limit {
                what: "node",
                limit: self.limits.max_nodes,
                offset: self.op_at,
            });
        }
        self.nodes.push(n);
        Ok((self.nodes.len() - 1) as Id)
    }

    fn push_id(&mut self, id: Id) -> Result<(), PickleError> {
        if self.stack.len() >= self.limits.max_stack {
            return Err(PickleError::Limit {
                what: "stack",
                limit: self.limits.max_stack,
                offset: self.op_at,
            });
        }
        self.stack.push(Slot::Val(id));
        Ok(())
    }

    fn push(&mut self, n: Node) -> Result<(), PickleError> {
        let id = self.alloc(n)?;
        self.push_id(id)
    }

    fn pop(&mut self) -> Result<Id, PickleError> {
        match self.stack.pop() {
            Some(Slot::Val(id)) => Ok(id),
            Some(Slot::Mark) => Err(PickleError::UnexpectedMark {
                opcode: self.op,
                offset: self.op_at,
            }),
            None => Err(PickleError::StackUnderflow {
                opcode: self.op,
                offset: self.op_at,
            }),
        }
    }

    fn top(&self) -> Result<Id, PickleError> {
        match self.stack.last() {
            Some(Slot::Val(id)) => Ok(*id),
            Some(Slot::Mark) => Err(PickleError::UnexpectedMark {
                opcode: self.op,
                offset: self.op_at,
            }),
            None => Err(PickleError::StackUnderflow {
                opcode: self.op,
                offset: self.op_at,
            }),
        }
    }

    /// Pops everything above the topmost MARK (and the MARK).
    fn pop_mark(&mut self) -> Result<Vec<Id>, PickleError> {
        let at = self
            .stack
            .iter()
            .rposition(|s| matches!(s, Slot::Mark))
            .ok_or(PickleError::NoMark {
                opcode: self.op,
                offset: self.op_at,
            })?;
        let items = self.stack.split_off(at + 1);
        self.stack.pop();
        Ok(items
            .into_iter()
            .map(|s| match s {
                Slot::Val(id) => id,
                Slot::Mark => unreachable!("rposition found the topmost mark"),
            })
            .collect())
    }

    fn memo_put(&mut self, index: u64) -> Result<(), PickleError> {
        let id = self.top()?;
        if self.memo.len() >= self.limits.max_memo && !self.memo.contains_key(&index) {
            return Err(PickleError::Limit {
                what: "memo",
                limit: self.limits.max_memo,
                offset: self.op_at,
            });
        }
        self.memo.insert(index, id);
        Ok(())
    }

    fn memo_get(&mut self, index: u64) -> Result<(), PickleError> {
        let id = *self.memo.get(&index).ok_or(PickleError::MissingMemo {
            opcode: self.op,
            offset: self.op_at,
            index,
        })?;
        self.push_id(id)
    }

    pub(crate) fn str_of(&self, id: Id) -> Option<&str> {
        match &self.nodes[id as usize] {
            Node::Str(s) => Some(s),
            _ => None,
        }
    }

    pub(crate) fn int_of(&self, id: Id) -> Option<i64> {
        match &self.nodes[id as usize] {
            Node::Int(i) => Some(*i),
            Node::Bool(b) => Some(i64::from(*b)),
            _ => None,
        }
    }

    pub(crate) fn seq_of(&self, id: Id) -> Option<&[Id]> {
        match &self.nodes[id as usize] {
            Node::Tuple(v) => Some(v),
            Node::List(v) => Some(v),
            _ => None,
        }
    }

    // ---- the loop -----------------------------------------------------------------------------------------

    fn run(&mut self) -> Result<Id, PickleError> {
        loop {
            if self.pos >= self.data.len() {
                return Err(PickleError::NoStop {
                    offset: self.data.len(),
                });
            }
            self.op_at = self.pos;
            let code = self.data[self.pos];
            self.pos += 1;
            self.op = crate::opcodes::name(code).ok_or(PickleError::UnknownOpcode {
                opcode: code,
                offset: self.op_at,
            })?;
            if code == b'.' {
                return self.pop();
            }
            self.step(code)?;
        }
    }

    fn step(&mut self, code: u8) -> Result<(), PickleError> {
        match code {
            // framing and protocol
            0x80 => {
                let p = self.u8()?;
                if p > 5 {
                    return Err(self.invalid(format!("protocol {p} (this reader knows 0..=5)")));
                }
            }
            0x95 => {
                let n = self.u64()?;
                let available = self.data.len() - self.pos;
                if n > available as u64 {
                    return Err(PickleError::Truncated {
                        opcode: self.op,
                        offset: self.op_at,
                        needed: n,
                        available,
                    });
                }
            }
            // constants
            b'N' => self.push(Node::None)?,
            0x88 => self.push(Node::Bool(true))?,
            0x89 => self.push(Node::Bool(false))?,
            b'J' => {
                let v = self.u32()? as i32;
                self.push(Node::Int(i64::from(v)))?
            }
            b'K' => {
                let v = self.u8()?;
                self.push(Node::Int(i64::from(v)))?
            }
            b'M' => {
                let v = self.u16()?;
                self.push(Node::Int(i64::from(v)))?
            }
            0x8a => {
                let n = self.u8()?;
                let b = self.take(u64::from(n))?;
                self.push(long_node(b))?
            }
            0x8b => {
                let n = self.u32()? as i32;
                if n < 0 {
                    return Err(self.invalid(format!("negative length {n}")));
                }
                let b = self.take(n as u64)?;
                self.push(long_node(b))?
            }
            b'G' => {
                let b = self.take(8)?;
                let mut a = [0u8; 8];
                a.copy_from_slice(b);
                self.push(Node::Float(f64::from_be_bytes(a)))?
            }
            b'I' | b'L' | b'F' => self.text_number(code)?,
            // strings and bytes
            0x8c => {
                let n = self.u8()?;
                let b = self.take(u64::from(n))?;
                let s = self.utf8(b)?;
                self.push(Node::Str(s))?
            }
            b'X' => {
                let n = self.u32()?;
                let b = self.take(u64::from(n))?;
                let s = self.utf8(b)?;
                self.push(Node::Str(s))?
            }
            0x8d => {
                let n = self.u64()?;
                let b = self.take(n)?;
                let s = self.utf8(b)?;
                self.push(Node::Str(s))?
            }
            b'C' => {
                let n = self.u8()?;
                let b = self.take(u64::from(n))?;
                self.push(Node::Bytes(Arc::from(b)))?
            }
            b'B' => {
                let n = self.u32()?;
                let b = self.take(u64::from(n))?;
                self.push(Node::Bytes(Arc::from(b)))?
            }
            0x8e | 0x96 => {
                let n = self.u64()?;
                let b = self.take(n)?;
                self.push(Node::Bytes(Arc::from(b)))?
            }
            b'U' => {
                let n = self.u8()?;
                let b = self.take(u64::from(n))?;
                self.push(Node::Str(latin1(b)))?
            }
            b'T' => {
                let n = self.u32()? as i32;
                if n < 0 {
                    return Err(self.invalid(format!("negative length {n}")));
                }
                let b = self.take(n as u64)?;
                self.push(Node::Str(latin1(b)))?
            }
            b'S' => {
                let l = self.line()?;
                let s = crate::text::unquote_py_string(l)
                    .ok_or_else(|| self.invalid("quoted STRING literal"))?;
                self.push(Node::Str(s.into()))?
            }
            b'V' => {
                let l = self.line()?;
                let s = crate::text::raw_unicode_escape(l)
                    .ok_or_else(|| self.invalid("raw-unicode-escape text"))?;
                self.push(Node::Str(s.into()))?
            }
            // containers
            b'}' => self.push(Node::Dict(Vec::new()))?,
            b']' => self.push(Node::List(Vec::new()))?,
            b')' => self.push(Node::Tuple(Box::new([])))?,
            0x8f => self.push(Node::Set(Vec::new()))?,
            b'(' => {
                if self.stack.len() >= self.limits.max_stack {
                    return Err(PickleError::Limit {
                        what: "stack",
                        limit: self.limits.max_stack,
                        offset: self.op_at,
                    });
                }
                self.stack.push(Slot::Mark)
            }
            b't' => {
                let items = self.pop_mark()?;
                self.push(Node::Tuple(items.into()))?
            }
            0x85..=0x87 => {
                let n = (code - 0x84) as usize;
                let mut items = vec![0; n];
                for i in (0..n).rev() {
                    items[i] = self.pop()?;
                }
                self.push(Node::Tuple(items.into()))?
            }
            b'l' => {
                let items = self.pop_mark()?;
                self.push(Node::List(items))?
            }
            b'd' => {
                let items = self.pop_mark()?;
                if items.len() % 2 != 0 {
                    return Err(self.invalid("odd number of items for a dict"));
                }
                let pairs = items.chunks_exact(2).map(|c| (c[0], c[1])).collect();
                self.push(Node::Dict(pairs))?
            }
            0x91 => {
                let items = self.pop_mark()?;
                self.push(Node::FrozenSet(items.into()))?
            }
            b'a' => {
                let v = self.pop()?;
                let l = self.top()?;
                self.extend(l, vec![v])?
            }
            b'e' => {
                let items = self.pop_mark()?;
                let l = self.top()?;
                self.extend(l, items)?
            }
            b's' => {
                let v = self.pop()?;
                let k = self.pop()?;
                let d = self.top()?;
                self.set_items(d, vec![k, v])?
            }
            b'u' => {
                let items = self.pop_mark()?;
                if items.len() % 2 != 0 {
                    return Err(self.invalid("odd number of items for SETITEMS"));
                }
                let d = self.top()?;
                self.set_items(d, items)?
            }
            0x90 => {
                let items = self.pop_mark()?;
                let s = self.top()?;
                match &mut self.nodes[s as usize] {
                    Node::Set(v) => v.extend(items),
                    _ => return Err(self.type_err("set", s)),
                }
            }
            // stack manipulation
            b'0' => {
                if self.stack.pop().is_none() {
                    return Err(PickleError::StackUnderflow {
                        opcode: self.op,
                        offset: self.op_at,
                    });
                }
            }
            b'1' => {
                self.pop_mark()?;
            }
            b'2' => {
                let id = self.top()?;
                self.push_id(id)?
            }
            // memo
            b'p' => {
                let i = self.memo_index_line()?;
                self.memo_put(i)?
            }
            b'q' => {
                let i = self.u8()?;
                self.memo_put(u64::from(i))?
            }
            b'r' => {
                let i = self.u32()?;
                self.memo_put(u64::from(i))?
            }
            0x94 => {
                let i = self.memo.len() as u64;
                self.memo_put(i)?
            }
            b'g' => {
                let i = self.memo_index_line()?;
                self.memo_get(i)?
            }
            b'h' => {
                let i = self.u8()?;
                self.memo_get(u64::from(i))?
            }
            b'j' => {
                let i = self.u32()?;
                self.memo_get(u64::from(i))?
            }
            // globals and objects: see globals.rs
            b'c' => {
                let module = self.line_str()?.to_string();
                let name = self.line_str()?.to_string();
                self.push(Node::Global(Box::new((module, name))))?
            }
            0x93 => {
                let name = self.pop()?;
                let module = self.pop()?;
                let (Some(m), Some(n)) = (self.str_of(module), self.str_of(name)) else {
                    return Err(self.type_err("two str (module, name)", module));
                };
                let g = Node::Global(Box::new((m.to_string(), n.to_string())));
                self.push(g)?
            }
            b'R' => {
                let args = self.pop()?;
                let callable = self.pop()?;
                let n = self.call(callable, args)?;
                self.push(n)?
            }
            0x81 => {
                let args = self.pop()?;
                let cls = self.pop()?;
                let n = self.new_obj(cls, args)?;
                self.push(n)?
            }
            0x92 => {
                let kwargs = self.pop()?;
                let args = self.pop()?;
                let cls = self.pop()?;
                let pair = self.alloc(Node::Tuple(Box::new([args, kwargs])))?;
                let n = self.new_obj(cls, pair)?;
                self.push(n)?
            }
            b'i' => {
                let module = self.line_str()?.to_string();
                let name = self.line_str()?.to_string();
                let items = self.pop_mark()?;
                let cls = self.alloc(Node::Global(Box::new((module, name))))?;
                let args = self.alloc(Node::Tuple(items.into()))?;
                let n = self.call(cls, args)?;
                self.push(n)?
            }
            b'o' => {
                let items = self.pop_mark()?;
                let (&cls, rest) = items.split_first().ok_or(PickleError::StackUnderflow {
                    opcode: self.op,
                    offset: self.op_at,
                })?;
                let args = self.alloc(Node::Tuple(rest.into()))?;
                let n = self.call(cls, args)?;
                self.push(n)?
            }
            b'b' => {
                let state = self.pop()?;
                let obj = self.top()?;
                self.build(obj, state)?
            }
            b'P' => {
                let l = self.line()?;
                let s = latin1(l);
                let pid = self.alloc(Node::Str(s))?;
                self.push(Node::PersistentId(pid))?
            }
            b'Q' => {
                let pid = self.pop()?;
                self.push(Node::PersistentId(pid))?
            }
            0x82..=0x84 => {
                return Err(PickleError::Unsupported {
                    opcode: self.op,
                    offset: self.op_at,
                    reason: "the copyreg extension registry is not available",
                });
            }
            0x97 => {
                return Err(PickleError::Unsupported {
                    opcode: self.op,
                    offset: self.op_at,
                    reason: "out-of-band buffers are not provided",
                });
            }
            0x98 => {
                self.top()?;
            }
            _ => {
                return Err(PickleError::UnknownOpcode {
                    opcode: code,
                    offset: self.op_at,
                });
            }
        }
        Ok(())
    }

    fn text_number(&mut self, code: u8) -> Result<(), PickleError> {
        let l = self.line_str()?.trim().to_string();
        let node =
            match code {
                b'I' if l == "00" => Node::Bool(false),
                b'I' if l == "01" => Node::Bool(true),
                b'I' => Node::Int(
                    l.parse()
                        .map_err(|_| self.invalid(format!("INT literal {l:?}")))?,
                ),
                b'L' => {
                    let digits = l.strip_suffix('L').unwrap_or(&l);
                    Node::Int(digits.parse().map_err(|_| {
                        self.invalid(format!("LONG literal {l:?} (beyond 64 bits?)"))
                    })?)
                }
                _ => Node::Float(
                    l.parse()
                        .map_err(|_| self.invalid(format!("FLOAT literal {l:?}")))?,
                ),
            };
        self.push(node)
    }

    fn extend(&mut self, target: Id, items: Vec<Id>) -> Result<(), PickleError> {
        match &mut self.nodes[target as usize] {
            Node::List(v) => v.extend(items),
            Node::Object(o) => o.list_items.extend(items),
            _ => return Err(self.type_err("list", target)),
        }
        Ok(())
    }

    fn set_items(&mut self, target: Id, items: Vec<Id>) -> Result<(), PickleError> {
        let pairs = items.chunks_exact(2).map(|c| (c[0], c[1]));
        match &mut self.nodes[target as usize] {
            Node::Dict(v) => v.extend(pairs),
            Node::Object(o) => o.dict_items.extend(pairs),
            _ => return Err(self.type_err("dict", target)),
        }
        Ok(())
    }
}

/// LONG1/LONG4 payload: little-endian two's complement.
fn long_node(b: &[u8]) -> Node {
    if b.is_empty() {
        return Node::Int(0);
    }
    if b.len() <= 8 {
        let neg = b[b.len() - 1] & 0x80 != 0;
        let mut a = if neg { [0xffu8; 8] } else { [0u8; 8] };
        a[..b.len()].copy_from_slice(b);
        return Node::Int(i64::from_le_bytes(a));
    }
    Node::BigInt(b.into())
}

/// Python 2 `str` payloads decode as latin-1 (numpy's `encoding='latin1'` convention), so bytes survive.
fn latin1(b: &[u8]) -> Box<str> {
    b.iter().map(|&c| c as char).collect::<String>().into()
}
