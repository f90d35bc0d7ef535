//! A small protobuf decoder and encoder for `tf.train.Example`, the payload of every RLDS tfrecord record.
//!
//! Why hand-written: the schema is three nested messages (`docs/formats.md#example-records`) and a generated-code
//! dependency
//! (prost + build script) would cost more than the decoder. The decoder never panics and never trusts a length:
//! a varint longer than 10 bytes, a length past the end of its buffer or a wire type that does not fit the field
//! is an error naming the byte offset.
//!
//! ```text
//! Example  { 1: Features }
//! Features { 1: repeated MapEntry { 1: string key, 2: Feature value } }
//! Feature  { oneof 1: BytesList { 1: repeated bytes } | 2: FloatList { 1: repeated float [packed] }
//!                 | 3: Int64List { 1: repeated int64 [packed] } }
//! ```
//! Protobuf merge rules apply: a repeated map key keeps the last value; a list field seen twice in one Feature
//! appends; a different oneof member replaces the earlier one. Unknown fields are skipped.

use std::collections::BTreeMap;

/// The value list of one feature.
#[derive(Debug, Clone, PartialEq)]
pub enum Feature {
    /// A Feature with no list set (TensorFlow reads it as empty).
    Empty,
    /// `BytesList`: encoded images, text, serialized tensors.
    Bytes(Vec<Vec<u8>>),
    /// `FloatList`: f32 values (TFDS also stores float64 tensors here, as f32).
    Floats(Vec<f32>),
    /// `Int64List`: int64, int32 and bool values.
    Int64s(Vec<i64>),
}

impl Feature {
    /// Number of values in the list.
    pub fn len(&self) -> usize {
        match self {
            Feature::Empty => 0,
            Feature::Bytes(v) => v.len(),
            Feature::Floats(v) => v.len(),
            Feature::Int64s(v) => v.len(),
        }
    }

    /// Whether the list is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The list kind's name, for error messages.
    pub fn kind_name(&self) -> &'static str {
        match self {
            Feature::Empty => "empty",
            Feature::Bytes(_) => "bytes_list",
            Feature::Floats(_) => "float_list",
            Feature::Int64s(_) => "int64_list",
        }
    }
}

/// A decoded `tf.train.Example`: flattened feature key → values, sorted by key.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Example {
    /// The features (`steps/observation/image_0`, `episode_metadata/file_path`, ...).
    pub features: BTreeMap<String, Feature>,
}

/// A malformed protobuf, with the byte offset (in the record payload) where it was found.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtoError {
    /// A varint ran past 10 bytes or past 64 bits.
    #[error("varint longer than 64 bits at byte {offset}")]
    VarintOverflow {
        /// Offset of the varint's first byte.
        offset: usize,
    },
    /// A field or length ran past the end of its enclosing buffer.
    #[error("{what} at byte {offset} needs {needed} bytes but only {available} remain")]
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Offset where it starts.
        offset: usize,
        /// Bytes needed.
        needed: u64,
        /// Bytes left in the enclosing message.
        available: usize,
    },
    /// A wire type that protobuf does not define (6, 7) or groups (3, 4), which tf.train.Example never uses.
    #[error("unsupported wire type {wire_type} for field {field} at byte {offset}")]
    BadWireType {
        /// Field number.
        field: u64,
        /// The wire type.
        wire_type: u8,
        /// Offset of the tag.
        offset: usize,
    },
    /// A known field arrived with a wire type that does not fit it.
    #[error("{message}.{field} has wire type {wire_type} at byte {offset}, expected {expected}")]
    WrongWireType {
        /// Message being decoded (`Example`, `Feature`, ...).
        message: &'static str,
        /// Field number.
        field: u64,
        /// The wire type found.
        wire_type: u8,
        /// The wire type(s) allowed.
        expected: &'static str,
        /// Offset of the tag.
        offset: usize,
    },
    /// Field number 0 is invalid in protobuf.
    #[error("field number 0 at byte {offset}")]
    FieldZero {
        /// Offset of the tag.
        offset: usize,
    },
    /// A packed float list whose byte length is not a multiple of 4.
    #[error("packed float list at byte {offset} has {len} bytes, not a multiple of 4")]
    PackedFloatLength {
        /// Offset of the packed payload.
        offset: usize,
        /// Its length.
        len: usize,
    },
    /// A map key that is not UTF-8.
    #[error("feature key at byte {offset} is not UTF-8")]
    KeyNotUtf8 {
        /// Offset of the key.
        offset: usize,
    },
    /// A map entry without a value.
    #[error("feature {key:?} has no value")]
    MissingValue {
        /// The key.
        key: String,
    },
}

const VARINT: u8 = 0;
const FIXED64: u8 = 1;
const LEN: u8 = 2;
const FIXED32: u8 = 5;

/// A cursor over one message's bytes; offsets are absolute within the record payload.
struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    end: usize,
}

impl<'a> Cursor<'a> {
    fn new(buf: &'a [u8], start: usize, end: usize) -> Self {
        Cursor {
            buf,
            pos: start,
            end,
        }
    }

    fn at_end(&self) -> bool {
        self.pos >= self.end
    }

    fn varint(&mut self) -> Result<u64, ProtoError> {
        let start = self.pos;
        let mut value = 0u64;
        for i in 0..10 {
            let Some(&b) = self.buf.get(self.pos).filter(|_| self.pos < self.end) else {
                return Err(ProtoError::Truncated {
                    what: "varint",
                    offset: start,
                    needed: i + 1,
                    available: i as usize,
                });
            };
            self.pos += 1;
            // The 10th byte may only carry the top bit of a u64.
            if i == 9 && b > 1 {
                return Err(ProtoError::VarintOverflow { offset: start });
            }
            value |= u64::from(b & 0x7f) << (7 * i);
            if b & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(ProtoError::VarintOverflow { offset: start })
    }

    /// Reads a tag: (field, wire type, tag offset).
    fn tag(&mut self) -> Result<(u64, u8, usize), ProtoError> {
        let offset = self.pos;
        let tag = self.varint()?;
        let field = tag >> 3;
        let wire_type = (tag & 7) as u8;
        if field == 0 {
            return Err(ProtoError::FieldZero { offset });
        }
        if !matches!(wire_type, VARINT | FIXED64 | LEN | FIXED32) {
            return Err(ProtoError::BadWireType {
                field,
                wire_type,
                offset,
            });
        }
        Ok((field, wire_type, offset))
    }

    /// Takes `n` bytes, returning their (start, end) range.
    fn take(&mut self, n: u64, what: &'static str) -> Result<(usize, usize), ProtoError> {
        let available = self.end - self.pos;
        if n > available as u64 {
            return Err(ProtoError::Truncated {
                what,
                offset: self.pos,
                needed: n,
                available,
            });
        }
        let start = self.pos;
        self.pos += n as usize;
        Ok((start, self.pos))
    }

    /// Reads a length-delimited field's range.
    fn len_delimited(&mut self, what: &'static str) -> Result<(usize, usize), ProtoError> {
        let n = self.varint()?;
        self.take(n, what)
    }

    fn skip(&mut self, field: u64, wire_type: u8, offset: usize) -> Result<(), ProtoError> {
        match wire_type {
            VARINT => self.varint().map(drop),
            FIXED64 => self.take(8, "fixed64 field").map(drop),
            LEN => self.len_delimited("length-delimited field").map(drop),
            FIXED32 => self.take(4, "fixed32 field").map(drop),
            _ => Err(ProtoError::BadWireType {
                field,
                wire_type,
                offset,
            }),
        }
    }

    fn sub(&self, (start, end): (usize, usize)) -> Cursor<'a> {
        Cursor::new(self.buf, start, end)
    }
}

fn wrong(
    message: &'static str,
    field: u64,
    wire_type: u8,
    expected: &'static str,
    offset: usize,
) -> ProtoError {
    ProtoError::WrongWireType {
        message,
        field,
        wire_type,
        expected,
        offset,
    }
}

impl Example {
    /// Decodes a serialized `tf.train.Example`.
    pub fn decode(buf: &[u8]) -> Result<Example, ProtoError> {
        let mut example = Example::default();
        let mut c = Cursor::new(buf, 0, buf.len());
        while !c.at_end() {
            let (field, wt, off) = c.tag()?;
            if field != 1 {
                c.skip(field, wt, off)?;
                continue;
            }
            if wt != LEN {
                return Err(wrong("Example", field, wt, "2 (length-delimited)", off));
            }
            let range = c.len_delimited("Example.features")?;
            decode_features(&mut c.sub(range), &mut example.features)?;
        }
        Ok(example)
    }

    /// Serializes to protobuf bytes (keys in sorted order, lists packed), as TensorFlow would parse them.
    pub fn encode(&self) -> Vec<u8> {
        let mut features = Vec::new();
        for (key, value) in &self.features {
            let mut entry = Vec::new();
            put_len_field(&mut entry, 1, key.as_bytes());
            put_len_field(&mut entry, 2, &encode_feature(value));
            put_len_field(&mut features, 1, &entry);
        }
        let mut out = Vec::with_capacity(features.len() + 10);
        put_len_field(&mut out, 1, &features);
        out
    }

    /// Looks a feature up by its flattened key.
    pub fn get(&self, key: &str) -> Option<&Feature> {
        self.features.get(key)
    }
}

fn decode_features(
    c: &mut Cursor<'_>,
    map: &mut BTreeMap<String, Feature>,
) -> Result<(), ProtoError> {
    while !c.at_end() {
        let (field, wt, off) = c.tag()?;
        if field != 1 {
            c.skip(field, wt, off)?;
            continue;
        }
        if wt != LEN {
            return Err(wrong("Features", field, wt, "2 (length-delimited)", off));
        }
        let range = c.len_delimited("Features.feature entry")?;
        let mut entry = c.sub(range);
        let mut key: Option<String> = None;
        let mut value: Option<Feature> = None;
        while !entry.at_end() {
            let (f, wt, off) = entry.tag()?;
            match f {
                1 | 2 if wt != LEN => {
                    return Err(wrong(
                        "Features.FeatureEntry",
                        f,
                        wt,
                        "2 (length-delimited)",
                        off,
                    ));
                }
                1 => {
                    let (s, e) = entry.len_delimited("feature key")?;
                    let k = std::str::from_utf8(&entry.buf[s..e])
                        .map_err(|_| ProtoError::KeyNotUtf8 { offset: s })?;
                    key = Some(k.to_owned());
                }
                2 => {
                    let range = entry.len_delimited("Feature")?;
                    decode_feature(&mut entry.sub(range), &mut value)?;
                }
                _ => entry.skip(f, wt, off)?,
            }
        }
        // proto3 map semantics: a missing key is "", a missing value is the default (an empty Feature).
        let key = key.unwrap_or_default();
        map.insert(key, value.unwrap_or(Feature::Empty));
    }
    Ok(())
}

fn decode_feature(c: &mut Cursor<'_>, value: &mut Option<Feature>) -> Result<(), ProtoError> {
    while !c.at_end() {
        let (field, wt, off) = c.tag()?;
        if !(1..=3).contains(&field) {
            c.skip(field, wt, off)?;
            continue;
        }
        if wt != LEN {
            return Err(wrong("Feature", field, wt, "2 (length-delimited)", off));
        }
        let range = c.len_delimited("Feature list")?;
        let mut list = c.sub(range);
        // Merge into the same oneof member, replace a different one.
        let current = value.take();
        *value = Some(match field {
            1 => {
                let mut v = match current {
                    Some(Feature::Bytes(v)) => v,
                    _ => Vec::new(),
                };
                decode_bytes_list(&mut list, &mut v)?;
                Feature::Bytes(v)
            }
            2 => {
                let mut v = match current {
                    Some(Feature::Floats(v)) => v,
                    _ => Vec::new(),
                };
                decode_float_list(&mut list, &mut v)?;
                Feature::Floats(v)
            }
            _ => {
                let mut v = match current {
                    Some(Feature::Int64s(v)) => v,
                    _ => Vec::new(),
                };
                decode_int64_list(&mut list, &mut v)?;
                Feature::Int64s(v)
            }
        });
    }
    Ok(())
}

fn decode_bytes_list(c: &mut Cursor<'_>, out: &mut Vec<Vec<u8>>) -> Result<(), ProtoError> {
    while !c.at_end() {
        let (field, wt, off) = c.tag()?;
        if field != 1 {
            c.skip(field, wt, off)?;
            continue;
        }
        if wt != LEN {
            return Err(wrong("BytesList", field, wt, "2 (length-delimited)", off));
        }
        let (s, e) = c.len_delimited("BytesList value")?;
        out.push(c.buf[s..e].to_vec());
    }
    Ok(())
}

fn decode_float_list(c: &mut Cursor<'_>, out: &mut Vec<f32>) -> Result<(), ProtoError> {
    while !c.at_end() {
        let (field, wt, off) = c.tag()?;
        if field != 1 {
            c.skip(field, wt, off)?;
            continue;
        }
        match wt {
            LEN => {
                let (s, e) = c.len_delimited("packed FloatList")?;
                if (e - s) % 4 != 0 {
                    return Err(ProtoError::PackedFloatLength {
                        offset: s,
                        len: e - s,
                    });
                }
                out.reserve((e - s) / 4);
                out.extend(
                    c.buf[s..e]
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                );
            }
            FIXED32 => {
                let (s, _) = c.take(4, "FloatList value")?;
                let b = &c.buf[s..s + 4];
                out.push(f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
            }
            _ => {
                return Err(wrong(
                    "FloatList",
                    field,
                    wt,
                    "2 (packed) or 5 (fixed32)",
                    off,
                ));
            }
        }
    }
    Ok(())
}

fn decode_int64_list(c: &mut Cursor<'_>, out: &mut Vec<i64>) -> Result<(), ProtoError> {
    while !c.at_end() {
        let (field, wt, off) = c.tag()?;
        if field != 1 {
            c.skip(field, wt, off)?;
            continue;
        }
        match wt {
            LEN => {
                let range = c.len_delimited("packed Int64List")?;
                let mut packed = c.sub(range);
                while !packed.at_end() {
                    out.push(packed.varint()? as i64);
                }
            }
            VARINT => out.push(c.varint()? as i64),
            _ => {
                return Err(wrong(
                    "Int64List",
                    field,
                    wt,
                    "2 (packed) or 0 (varint)",
                    off,
                ));
            }
        }
    }
    Ok(())
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_len_field(out: &mut Vec<u8>, field: u64, data: &[u8]) {
    put_varint(out, (field << 3) | u64::from(LEN));
    put_varint(out, data.len() as u64);
    out.extend_from_slice(data);
}

fn encode_feature(f: &Feature) -> Vec<u8> {
    let mut list = Vec::new();
    let field = match f {
        Feature::Empty => return Vec::new(),
        Feature::Bytes(v) => {
            for b in v {
                put_len_field(&mut list, 1, b);
            }
            1
        }
        Feature::Floats(v) => {
            let packed: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            if !v.is_empty() {
                put_len_field(&mut list, 1, &packed);
            }
            2
        }
        Feature::Int64s(v) => {
            let mut packed = Vec::new();
            for &x in v {
                put_varint(&mut packed, x as u64);
            }
            if !v.is_empty() {
                put_len_field(&mut list, 1, &packed);
            }
            3
        }
    };
    let mut out = Vec::with_capacity(list.len() + 10);
    put_len_field(&mut out, field, &list);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Example {
        let mut e = Example::default();
        e.features.insert(
            "a/bytes".into(),
            Feature::Bytes(vec![b"x".to_vec(), vec![], vec![0xff; 300]]),
        );
        e.features.insert(
            "b/floats".into(),
            Feature::Floats(vec![1.5, -0.25, f32::MAX]),
        );
        e.features.insert(
            "c/ints".into(),
            Feature::Int64s(vec![0, 1, -1, i64::MAX, i64::MIN, 300]),
        );
        e.features
            .insert("d/empty_floats".into(), Feature::Floats(vec![]));
        e.features.insert("e/none".into(), Feature::Empty);
        e
    }

    #[test]
    fn encode_decode_round_trip() {
        let e = sample();
        assert_eq!(Example::decode(&e.encode()).unwrap(), e);
    }

    #[test]
    fn accepts_unpacked_lists_and_merges() {
        // Feature{float_list{1: fixed32 2.0, 1: fixed32 3.0}} written by hand, unpacked.
        let mut floats = vec![0x0d];
        floats.extend(2.0f32.to_le_bytes());
        floats.push(0x0d);
        floats.extend(3.0f32.to_le_bytes());
        // Int64List unpacked: 1: varint 5, 1: varint 150 (0x96 0x01).
        let ints = vec![0x08, 5, 0x08, 0x96, 0x01];
        let mut feat_f = Vec::new();
        put_len_field(&mut feat_f, 2, &floats);
        let mut feat_i = Vec::new();
        put_len_field(&mut feat_i, 3, &ints);
        put_len_field(&mut feat_i, 3, &[0x08, 7]); // seen twice → appended
        let mut features = Vec::new();
        for (k, v) in [("f", &feat_f), ("i", &feat_i)] {
            let mut entry = Vec::new();
            put_len_field(&mut entry, 1, k.as_bytes());
            put_len_field(&mut entry, 2, v);
            put_len_field(&mut features, 1, &entry);
        }
        let mut ex = Vec::new();
        put_len_field(&mut ex, 1, &features);
        ex.extend([0x18, 42]); // unknown field 3 (varint): skipped
        let e = Example::decode(&ex).unwrap();
        assert_eq!(e.get("f"), Some(&Feature::Floats(vec![2.0, 3.0])));
        assert_eq!(e.get("i"), Some(&Feature::Int64s(vec![5, 150, 7])));
    }

    #[test]
    fn malformed_inputs_are_errors() {
        // Varint overflow: 11 continuation bytes.
        let err = Example::decode(&[
            0x0a, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01,
        ])
        .unwrap_err();
        assert_eq!(err, ProtoError::VarintOverflow { offset: 1 });
        // Length past the end: features claims 100 bytes, 2 present.
        let err = Example::decode(&[0x0a, 100, 0, 0]).unwrap_err();
        assert!(
            matches!(
                err,
                ProtoError::Truncated {
                    needed: 100,
                    available: 2,
                    ..
                }
            ),
            "{err}"
        );
        // Example.features as a varint.
        let err = Example::decode(&[0x08, 1]).unwrap_err();
        assert!(
            matches!(
                err,
                ProtoError::WrongWireType {
                    message: "Example",
                    field: 1,
                    wire_type: 0,
                    ..
                }
            ),
            "{err}"
        );
        // Wire type 7.
        let err = Example::decode(&[0x0f]).unwrap_err();
        assert!(
            matches!(err, ProtoError::BadWireType { wire_type: 7, .. }),
            "{err}"
        );
        // Field 0.
        assert!(matches!(
            Example::decode(&[0x00]).unwrap_err(),
            ProtoError::FieldZero { offset: 0 }
        ));
        // Truncated varint at the end.
        assert!(matches!(
            Example::decode(&[0x0a, 0x80]).unwrap_err(),
            ProtoError::Truncated { what: "varint", .. }
        ));
        // Packed float list of 3 bytes inside a valid frame.
        let mut feat = Vec::new();
        put_len_field(&mut feat, 2, &[0x0a, 3, 1, 2, 3]);
        let mut entry = Vec::new();
        put_len_field(&mut entry, 1, b"k");
        put_len_field(&mut entry, 2, &feat);
        let mut features = Vec::new();
        put_len_field(&mut features, 1, &entry);
        let mut ex = Vec::new();
        put_len_field(&mut ex, 1, &features);
        assert!(matches!(
            Example::decode(&ex).unwrap_err(),
            ProtoError::PackedFloatLength { len: 3, .. }
        ));
    }

    #[test]
    fn never_panics_on_mutations() {
        // Every truncation and every single-byte change of a valid Example decodes or errors, never panics.
        let bytes = sample().encode();
        assert_eq!(Example::decode(&[]).unwrap(), Example::default());
        // The whole payload is one `features` field, so every proper prefix is truncated.
        for cut in 1..bytes.len() {
            assert!(
                Example::decode(&bytes[..cut]).is_err(),
                "prefix of {cut} bytes decoded"
            );
        }
        for i in 0..bytes.len() {
            for v in [0x00, 0x01, 0x07, 0x7f, 0x80, 0xff] {
                let mut b = bytes.clone();
                b[i] = v;
                let _ = Example::decode(&b);
            }
        }
    }
}
