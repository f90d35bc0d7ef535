//! numpy arrays as plain data, with checked conversions.
//!
//! An array keeps its raw bytes exactly as pickled (or as stored in an `.npy`) together with the dtype, shape and
//! memory order; conversions decode the bytes on demand, honouring byte order and Fortran order, so that nothing
//! is decoded that a reader does not ask for (a Bridge `out.npy` holds thousands of frames).

use std::sync::Arc;

use crate::value::{ByteOrder, Dtype, DtypeKind, Value};

/// What a conversion of an array failed on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ArrayError {
    /// The dtype cannot be converted to the requested type.
    #[error("cannot convert a numpy array of dtype {dtype} to {target}")]
    Dtype {
        /// The array's dtype (`<f8`, `|O`, ...).
        dtype: String,
        /// The requested element type.
        target: &'static str,
    },
    /// The payload length does not match shape × itemsize.
    #[error(
        "numpy array payload is {actual} bytes but shape {shape:?} × itemsize {itemsize} needs {expected}"
    )]
    Length {
        /// The shape.
        shape: Vec<usize>,
        /// Bytes per element.
        itemsize: usize,
        /// Bytes required.
        expected: usize,
        /// Bytes present.
        actual: usize,
    },
    /// The element count overflows `usize`.
    #[error("numpy array shape {shape:?} overflows")]
    Overflow {
        /// The shape.
        shape: Vec<usize>,
    },
    /// Borrowing raw bytes needs C order.
    #[error("a Fortran-ordered array with shape {shape:?} cannot be borrowed as C-ordered bytes")]
    FortranOrder {
        /// The shape.
        shape: Vec<usize>,
    },
}

/// The elements of an array.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    /// Raw element bytes in memory order (C or Fortran, see [`NdArray::fortran_order`]).
    Raw(Arc<[u8]>),
    /// Object arrays (`dtype('O')`): one value per element, in memory order.
    Objects(Vec<Value>),
}

/// A numpy array: dtype, shape, memory order and elements.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// Element type.
    pub dtype: Dtype,
    /// Shape; empty for a 0-d array (numpy scalar).
    pub shape: Vec<usize>,
    /// Whether the elements are stored column-major.
    pub fortran_order: bool,
    /// The elements.
    pub data: ArrayData,
}

/// Number of elements of `shape`, or `None` on overflow.
pub fn checked_numel(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

impl NdArray {
    /// Builds an array from raw bytes, checking that the length matches shape × itemsize.
    pub fn from_raw(
        dtype: Dtype,
        shape: Vec<usize>,
        fortran_order: bool,
        data: Arc<[u8]>,
    ) -> Result<NdArray, ArrayError> {
        let numel = checked_numel(&shape).ok_or_else(|| ArrayError::Overflow {
            shape: shape.clone(),
        })?;
        let expected = numel
            .checked_mul(dtype.itemsize)
            .ok_or_else(|| ArrayError::Overflow {
                shape: shape.clone(),
            })?;
        if expected != data.len() {
            return Err(ArrayError::Length {
                shape,
                itemsize: dtype.itemsize,
                expected,
                actual: data.len(),
            });
        }
        Ok(NdArray {
            dtype,
            shape,
            fortran_order,
            data: ArrayData::Raw(data),
        })
    }

    /// Number of elements.
    pub fn numel(&self) -> usize {
        checked_numel(&self.shape).unwrap_or(usize::MAX)
    }

    /// The values of an object array, in memory order.
    pub fn objects(&self) -> Option<&[Value]> {
        match &self.data {
            ArrayData::Objects(v) => Some(v),
            ArrayData::Raw(_) => None,
        }
    }

    /// The raw bytes of a C-ordered (or at most 1-d) `u1`/`b1` array, borrowed without copying.
    pub fn as_u8(&self) -> Result<&[u8], ArrayError> {
        match (&self.data, self.dtype.kind, self.dtype.itemsize) {
            (ArrayData::Raw(bytes), DtypeKind::UInt | DtypeKind::Bool, 1) => {
                if self.fortran_order && self.shape.iter().filter(|&&d| d > 1).count() > 1 {
                    return Err(ArrayError::FortranOrder {
                        shape: self.shape.clone(),
                    });
                }
                Ok(bytes)
            }
            _ => Err(self.dtype_error("u8")),
        }
    }

    /// All elements as `f64`, in C (row-major) order. Floats, ints and bools convert; other dtypes are an error.
    pub fn to_f64_vec(&self) -> Result<Vec<f64>, ArrayError> {
        let v = self.decode(|e| e.as_f64(), "f64")?;
        Ok(self.c_order(v))
    }

    /// All elements as `f32`, in C (row-major) order (f64 values are rounded to nearest).
    pub fn to_f32_vec(&self) -> Result<Vec<f32>, ArrayError> {
        let v = self.decode(|e| e.as_f64().map(|x| x as f32), "f32")?;
        Ok(self.c_order(v))
    }

    /// All elements as `i64`, in C order. Only integer and bool dtypes convert (u8 values above `i64::MAX` fail).
    pub fn to_i64_vec(&self) -> Result<Vec<i64>, ArrayError> {
        let v = self.decode(|e| e.as_i64(), "i64")?;
        Ok(self.c_order(v))
    }

    fn dtype_error(&self, target: &'static str) -> ArrayError {
        ArrayError::Dtype {
            dtype: self.dtype.typestr(),
            target,
        }
    }

    fn decode<T>(
        &self,
        f: impl Fn(Elem) -> Option<T>,
        target: &'static str,
    ) -> Result<Vec<T>, ArrayError> {
        let bytes = match &self.data {
            ArrayData::Raw(b) => b,
            ArrayData::Objects(_) => return Err(self.dtype_error(target)),
        };
        let size = self.dtype.itemsize;
        let big = self.dtype.byte_order == ByteOrder::Big;
        let kind = self.dtype.kind;
        if size == 0 || bytes.len() % size != 0 {
            return Err(self.dtype_error(target));
        }
        let mut out = Vec::with_capacity(bytes.len() / size);
        for chunk in bytes.chunks_exact(size) {
            let e = Elem::read(kind, chunk, big).ok_or_else(|| self.dtype_error(target))?;
            out.push(f(e).ok_or_else(|| self.dtype_error(target))?);
        }
        Ok(out)
    }

    /// Reorders Fortran-ordered elements into C order.
    fn c_order<T: Copy>(&self, v: Vec<T>) -> Vec<T> {
        if !self.fortran_order || self.shape.len() < 2 || v.is_empty() {
            return v;
        }
        let nd = self.shape.len();
        // Fortran strides (in elements): stride[0] = 1, stride[i] = stride[i-1] * shape[i-1].
        let mut fstride = vec![1usize; nd];
        for i in 1..nd {
            fstride[i] = fstride[i - 1] * self.shape[i - 1];
        }
        let mut out = Vec::with_capacity(v.len());
        let mut idx = vec![0usize; nd];
        for _ in 0..v.len() {
            let off: usize = idx.iter().zip(&fstride).map(|(i, s)| i * s).sum();
            out.push(v[off]);
            // Increment the C-order multi-index (last axis fastest).
            for ax in (0..nd).rev() {
                idx[ax] += 1;
                if idx[ax] < self.shape[ax] {
                    break;
                }
                idx[ax] = 0;
            }
        }
        out
    }
}

/// One decoded element.
#[derive(Clone, Copy)]
enum Elem {
    F(f64),
    I(i64),
    U(u64),
}

impl Elem {
    fn read(kind: DtypeKind, b: &[u8], big: bool) -> Option<Elem> {
        let mut buf = [0u8; 8];
        let n = b.len();
        if n > 8 {
            return None;
        }
        // Normalise to little-endian.
        if big {
            for (i, x) in b.iter().rev().enumerate() {
                buf[i] = *x;
            }
        } else {
            buf[..n].copy_from_slice(b);
        }
        let raw = u64::from_le_bytes(buf);
        Some(match (kind, n) {
            (DtypeKind::Float, 8) => Elem::F(f64::from_bits(raw)),
            (DtypeKind::Float, 4) => Elem::F(f64::from(f32::from_bits(raw as u32))),
            (DtypeKind::Float, 2) => Elem::F(f64::from(f16_to_f32(raw as u16))),
            (DtypeKind::Int, 1 | 2 | 4 | 8) => {
                let shift = 64 - 8 * n as u32;
                Elem::I(((raw << shift) as i64) >> shift)
            }
            (DtypeKind::UInt, 1 | 2 | 4 | 8) => Elem::U(raw),
            (DtypeKind::Bool, 1) => Elem::U(u64::from(raw != 0)),
            _ => return None,
        })
    }

    fn as_f64(self) -> Option<f64> {
        Some(match self {
            Elem::F(f) => f,
            Elem::I(i) => i as f64,
            Elem::U(u) => u as f64,
        })
    }

    fn as_i64(self) -> Option<i64> {
        match self {
            Elem::F(_) => None,
            Elem::I(i) => Some(i),
            Elem::U(u) => i64::try_from(u).ok(),
        }
    }
}

/// IEEE 754 half → single precision (exact).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let mant = u32::from(h & 0x3ff);
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: normalise.
            let mut e: i32 = -14;
            let mut m = m;
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            sign | (((e + 127) as u32) << 23) | ((m & 0x3ff) << 13)
        }
        (0x1f, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

/// bfloat16 → single precision (exact).
pub fn bf16_to_f32(h: u16) -> f32 {
    f32::from_bits(u32::from(h) << 16)
}
