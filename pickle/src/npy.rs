//! `.npy` files: the `\x93NUMPY` header (versions 1, 2 and 3) and either raw array bytes or, for object arrays
//! (`descr '|O'`, e.g. Bridge's `out.npy` written by `np.save(list_of_dicts)`), a pickle of the array.
//!
//! The header is a Python dict literal; it is parsed by a tiny literal reader (strings, ints, bools, tuples,
//! lists, dicts) rather than evaluated.

use std::sync::Arc;

use crate::array::{ArrayData, NdArray, checked_numel};
use crate::value::{Dtype, DtypeKind, Value};
use crate::vm::{Limits, PickleError, load_with};

/// Why an `.npy` could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NpyError {
    /// The file does not start with `\x93NUMPY`.
    #[error("not an .npy file (no \\x93NUMPY magic)")]
    Magic,
    /// A format version other than 1, 2 or 3.
    #[error(".npy format version {major}.{minor} is not supported (1.0, 2.0, 3.0 are)")]
    Version {
        /// Major version byte.
        major: u8,
        /// Minor version byte.
        minor: u8,
    },
    /// The header (or its length field) is cut off.
    #[error(".npy header truncated: needs {needed} bytes, file has {available}")]
    Truncated {
        /// Bytes the header claims.
        needed: u64,
        /// Bytes present.
        available: usize,
    },
    /// The header dict is malformed or lacks a key.
    #[error(".npy header invalid: {0}")]
    Header(String),
    /// The array payload does not match the header.
    #[error(".npy payload: {0}")]
    Payload(String),
    /// The object array's pickle failed.
    #[error(".npy object-array pickle: {0}")]
    Pickle(#[from] PickleError),
}

/// The parsed header of an `.npy`.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyHeader {
    /// Format version (major, minor).
    pub version: (u8, u8),
    /// The `descr` type string (`<f8`, `|u1`, `|O`).
    pub descr: String,
    /// The `fortran_order` flag.
    pub fortran_order: bool,
    /// The `shape`.
    pub shape: Vec<usize>,
    /// Offset of the payload in the file.
    pub data_offset: usize,
}

/// Parses the header of an `.npy` held in `data`.
pub fn parse_header(data: &[u8]) -> Result<NpyHeader, NpyError> {
    if data.len() < 6 || &data[..6] != b"\x93NUMPY" {
        return Err(NpyError::Magic);
    }
    if data.len() < 8 {
        return Err(NpyError::Truncated {
            needed: 8,
            available: data.len(),
        });
    }
    let (major, minor) = (data[6], data[7]);
    let (len, start) = match major {
        1 => {
            if data.len() < 10 {
                return Err(NpyError::Truncated {
                    needed: 10,
                    available: data.len(),
                });
            }
            (u64::from(u16::from_le_bytes([data[8], data[9]])), 10usize)
        }
        2 | 3 => {
            if data.len() < 12 {
                return Err(NpyError::Truncated {
                    needed: 12,
                    available: data.len(),
                });
            }
            (
                u64::from(u32::from_le_bytes([data[8], data[9], data[10], data[11]])),
                12usize,
            )
        }
        _ => return Err(NpyError::Version { major, minor }),
    };
    let end = start as u64 + len;
    if end > data.len() as u64 {
        return Err(NpyError::Truncated {
            needed: end,
            available: data.len(),
        });
    }
    let raw = &data[start..end as usize];
    let text: String = if major == 3 {
        std::str::from_utf8(raw)
            .map_err(|_| NpyError::Header("header is not UTF-8".into()))?
            .to_string()
    } else {
        raw.iter().map(|&c| c as char).collect()
    };
    let lit = Literal::parse(&text).map_err(NpyError::Header)?;
    let Literal::Dict(items) = lit else {
        return Err(NpyError::Header("header is not a dict".into()));
    };
    let get = |k: &str| items.iter().find(|(key, _)| key == k).map(|(_, v)| v);
    let descr = match get("descr") {
        Some(Literal::Str(s)) => s.clone(),
        Some(_) => {
            return Err(NpyError::Header(
                "structured 'descr' (a list) is not supported".into(),
            ));
        }
        None => return Err(NpyError::Header("missing 'descr'".into())),
    };
    let fortran_order = match get("fortran_order") {
        Some(Literal::Bool(b)) => *b,
        _ => {
            return Err(NpyError::Header(
                "missing or non-bool 'fortran_order'".into(),
            ));
        }
    };
    let shape = match get("shape") {
        Some(Literal::Tuple(dims)) => dims
            .iter()
            .map(|d| match d {
                Literal::Int(i) if *i >= 0 => {
                    usize::try_from(*i).map_err(|_| NpyError::Header("shape".into()))
                }
                _ => Err(NpyError::Header(
                    "shape entry is not a non-negative int".into(),
                )),
            })
            .collect::<Result<Vec<_>, _>>()?,
        _ => return Err(NpyError::Header("missing or non-tuple 'shape'".into())),
    };
    Ok(NpyHeader {
        version: (major, minor),
        descr,
        fortran_order,
        shape,
        data_offset: end as usize,
    })
}

/// Reads an `.npy` held in `data` into an array value ([`Value::NdArray`]).
///
/// Numeric arrays keep their bytes (one copy out of `data`); object arrays are unpickled with `limits`, and the
/// pickled array must agree with the header's shape.
pub fn load(data: &[u8], limits: &Limits) -> Result<Value, NpyError> {
    let h = parse_header(data)?;
    let dtype =
        Dtype::parse(&h.descr).ok_or_else(|| NpyError::Header(format!("descr {:?}", h.descr)))?;
    let payload = &data[h.data_offset..];
    if dtype.kind == DtypeKind::Object {
        let v = load_with(payload, limits)?;
        let ok = match &v {
            Value::NdArray(a) => a.shape == h.shape && matches!(a.data, ArrayData::Objects(_)),
            _ => false,
        };
        if !ok {
            return Err(NpyError::Payload(format!(
                "object pickle is a {} that does not match header shape {:?}",
                v.type_name(),
                h.shape
            )));
        }
        return Ok(v);
    }
    let numel = checked_numel(&h.shape)
        .ok_or_else(|| NpyError::Header(format!("shape {:?} overflows", h.shape)))?;
    let need = numel
        .checked_mul(dtype.itemsize)
        .ok_or_else(|| NpyError::Header(format!("shape {:?} overflows", h.shape)))?;
    if payload.len() < need {
        return Err(NpyError::Payload(format!(
            "shape {:?} of {} needs {need} bytes, file has {}",
            h.shape,
            h.descr,
            payload.len()
        )));
    }
    let bytes: Arc<[u8]> = Arc::from(&payload[..need]);
    NdArray::from_raw(dtype, h.shape, h.fortran_order, bytes)
        .map(Value::NdArray)
        .map_err(|e| NpyError::Payload(e.to_string()))
}

/// A Python literal as found in `.npy` headers.
#[derive(Debug, Clone, PartialEq)]
enum Literal {
    Str(String),
    Int(i64),
    Bool(bool),
    None,
    Tuple(Vec<Literal>),
    List(Vec<Literal>),
    Dict(Vec<(String, Literal)>),
}

impl Literal {
    fn parse(s: &str) -> Result<Literal, String> {
        let mut p = LitParser {
            s: s.as_bytes(),
            i: 0,
            depth: 0,
        };
        let v = p.value()?;
        p.ws();
        if p.i != p.s.len() {
            return Err(format!("trailing text at column {}", p.i));
        }
        Ok(v)
    }
}

struct LitParser<'a> {
    s: &'a [u8],
    i: usize,
    depth: usize,
}

impl LitParser<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && (self.s[self.i] as char).is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.ws();
        self.s.get(self.i).copied()
    }

    fn value(&mut self) -> Result<Literal, String> {
        self.depth += 1;
        if self.depth > 32 {
            return Err("header literal nested too deeply".into());
        }
        let r = match self.peek() {
            Some(b'\'') | Some(b'"') => self.string().map(Literal::Str),
            Some(b'(') => self.seq(b')').map(Literal::Tuple),
            Some(b'[') => self.seq(b']').map(Literal::List),
            Some(b'{') => self.dict(),
            Some(c) if c == b'-' || c.is_ascii_digit() => self.int(),
            Some(_) => self.word(),
            None => Err("unexpected end of header".into()),
        };
        self.depth -= 1;
        r
    }

    fn string(&mut self) -> Result<String, String> {
        let q = self.s[self.i];
        self.i += 1;
        let start = self.i;
        while self.i < self.s.len() && self.s[self.i] != q {
            if self.s[self.i] == b'\\' {
                return Err("escapes in header strings are not supported".into());
            }
            self.i += 1;
        }
        if self.i >= self.s.len() {
            return Err("unterminated string".into());
        }
        let out = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
        self.i += 1;
        Ok(out)
    }

    fn int(&mut self) -> Result<Literal, String> {
        let start = self.i;
        if self.s[self.i] == b'-' {
            self.i += 1;
        }
        while self.i < self.s.len() && self.s[self.i].is_ascii_digit() {
            self.i += 1;
        }
        // Python 2 headers may write longs as `3L`.
        let text = std::str::from_utf8(&self.s[start..self.i]).map_err(|e| e.to_string())?;
        if self.s.get(self.i) == Some(&b'L') {
            self.i += 1;
        }
        text.parse()
            .map(Literal::Int)
            .map_err(|_| format!("integer {text:?}"))
    }

    fn word(&mut self) -> Result<Literal, String> {
        let start = self.i;
        while self.i < self.s.len() && self.s[self.i].is_ascii_alphanumeric() {
            self.i += 1;
        }
        match &self.s[start..self.i] {
            b"True" => Ok(Literal::Bool(true)),
            b"False" => Ok(Literal::Bool(false)),
            b"None" => Ok(Literal::None),
            w => Err(format!(
                "unexpected {:?} at column {start}",
                String::from_utf8_lossy(w)
            )),
        }
    }

    fn seq(&mut self, close: u8) -> Result<Vec<Literal>, String> {
        self.i += 1;
        let mut items = Vec::new();
        loop {
            match self.peek() {
                Some(c) if c == close => {
                    self.i += 1;
                    return Ok(items);
                }
                None => return Err("unterminated tuple/list".into()),
                _ => {}
            }
            items.push(self.value()?);
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(c) if c == close => {}
                _ => return Err(format!("expected ',' at column {}", self.i)),
            }
        }
    }

    fn dict(&mut self) -> Result<Literal, String> {
        self.i += 1;
        let mut items = Vec::new();
        loop {
            match self.peek() {
                Some(b'}') => {
                    self.i += 1;
                    return Ok(Literal::Dict(items));
                }
                Some(b'\'') | Some(b'"') => {}
                _ => return Err(format!("expected a string key at column {}", self.i)),
            }
            let k = self.string()?;
            if self.peek() != Some(b':') {
                return Err(format!("expected ':' at column {}", self.i));
            }
            self.i += 1;
            let v = self.value()?;
            items.push((k, v));
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(b'}') => {}
                _ => return Err(format!("expected ',' at column {}", self.i)),
            }
        }
    }
}
