//! Turning the machine's node graph into a [`Value`] tree.
//!
//! Shared nodes (memo references) are expanded once per reference; array and bytes payloads are reference
//! counted so that expansion copies no pixels. Cycles, nesting depth, value count and copied text are checked
//! against [`Limits`], so a "billion laughs" pickle fails instead of exhausting memory.

use crate::array::ArrayData;
use crate::value::Value;
use crate::vm::{Id, Limits, Node, PickleError};

pub(crate) struct Builder<'n> {
    nodes: &'n [Node],
    limits: Limits,
    on_path: Vec<bool>,
    values: usize,
    copied: usize,
}

impl<'n> Builder<'n> {
    pub(crate) fn new(nodes: &'n [Node], limits: &Limits) -> Self {
        // Legitimate sharing (frames referenced from two lists, torch storages) at most doubles the tree, so a
        // result far larger than the arena is an expansion attack: cap it relative to the arena as well.
        let mut limits = *limits;
        limits.max_values = limits.max_values.min((1 << 20) + 16 * nodes.len());
        Builder {
            nodes,
            limits,
            on_path: vec![false; nodes.len()],
            values: 0,
            copied: 0,
        }
    }

    fn limit(&self, what: &'static str, limit: usize) -> PickleError {
        PickleError::Limit {
            what,
            limit,
            offset: 0,
        }
    }

    fn copy(&mut self, n: usize) -> Result<(), PickleError> {
        self.copied = self.copied.saturating_add(n);
        if self.copied > self.limits.max_copied_bytes {
            return Err(self.limit("copied text bytes", self.limits.max_copied_bytes));
        }
        Ok(())
    }

    fn all(&mut self, ids: &[Id], depth: usize) -> Result<Vec<Value>, PickleError> {
        ids.iter().map(|&i| self.build(i, depth + 1)).collect()
    }

    fn pairs(
        &mut self,
        ids: &[(Id, Id)],
        depth: usize,
    ) -> Result<Vec<(Value, Value)>, PickleError> {
        ids.iter()
            .map(|&(k, v)| Ok((self.build(k, depth + 1)?, self.build(v, depth + 1)?)))
            .collect()
    }

    pub(crate) fn build(&mut self, id: Id, depth: usize) -> Result<Value, PickleError> {
        if depth > self.limits.max_depth {
            return Err(self.limit("nesting depth", self.limits.max_depth));
        }
        self.values += 1;
        if self.values > self.limits.max_values {
            return Err(self.limit("result value count", self.limits.max_values));
        }
        let i = id as usize;
        if self.on_path[i] {
            return Err(PickleError::Recursive);
        }
        self.on_path[i] = true;
        let nodes = self.nodes;
        let v = match &nodes[i] {
            Node::None => Value::None,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(v) => Value::Int(*v),
            Node::BigInt(b) => {
                self.copy(b.len())?;
                Value::BigInt(b.to_vec())
            }
            Node::Float(f) => Value::Float(*f),
            Node::Str(s) => {
                self.copy(s.len())?;
                Value::Str(s.to_string())
            }
            Node::Bytes(b) => Value::Bytes(b.clone()),
            Node::List(v) => Value::List(self.all(v, depth)?),
            Node::Tuple(v) => Value::Tuple(self.all(v, depth)?),
            Node::Set(v) => Value::Set(self.all(v, depth)?),
            Node::FrozenSet(v) => Value::FrozenSet(self.all(v, depth)?),
            Node::Dict(p) => Value::Dict(self.pairs(p, depth)?),
            Node::Global(g) => {
                self.copy(g.0.len() + g.1.len())?;
                Value::Global {
                    module: g.0.clone(),
                    name: g.1.clone(),
                }
            }
            Node::Object(o) => {
                self.copy(o.module.len() + o.name.len())?;
                let args = Box::new(self.build(o.args, depth + 1)?);
                let state = match o.state {
                    Some(s) => Some(Box::new(self.build(s, depth + 1)?)),
                    None => None,
                };
                Value::Object {
                    module: o.module.clone(),
                    name: o.name.clone(),
                    args,
                    state,
                    list_items: self.all(&o.list_items, depth)?,
                    dict_items: self.pairs(&o.dict_items, depth)?,
                }
            }
            Node::PersistentId(p) => Value::PersistentId(Box::new(self.build(*p, depth + 1)?)),
            Node::Dtype(d) => Value::Dtype((**d).clone()),
            Node::ArrayPending => {
                return Err(PickleError::Invalid {
                    opcode: "STOP",
                    offset: 0,
                    what: "numpy _reconstruct without the BUILD that fills it".into(),
                });
            }
            Node::Array(a) => Value::NdArray((**a).clone()),
            Node::ObjArray(b) => {
                let (a, items) = &**b;
                let objs = match &nodes[*items as usize] {
                    Node::List(v) | Node::Set(v) => self.all(v, depth)?,
                    Node::Tuple(v) => self.all(v, depth)?,
                    _ => Vec::new(),
                };
                if objs.len() != a.numel() {
                    return Err(PickleError::Invalid {
                        opcode: "STOP",
                        offset: 0,
                        what: format!(
                            "object array of shape {:?} ends up holding {} objects",
                            a.shape,
                            objs.len()
                        ),
                    });
                }
                let mut a = a.clone();
                a.data = ArrayData::Objects(objs);
                Value::NdArray(a)
            }
            Node::Tensor(t) => Value::Tensor((**t).clone()),
        };
        self.on_path[i] = false;
        Ok(v)
    }
}
