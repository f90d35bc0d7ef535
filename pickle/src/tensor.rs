//! torch tensors as the pickle describes them: a view (offset, size, stride) of a storage that lives in the
//! checkpoint's zip archive, not in the pickle. Reading the bytes is [`crate::torch::TorchCheckpoint`]'s job.

/// Element type of a torch storage, from its class name (`torch.FloatStorage` → [`TorchDtype::F32`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TorchDtype {
    /// `FloatStorage`.
    F32,
    /// `DoubleStorage`.
    F64,
    /// `HalfStorage`.
    F16,
    /// `BFloat16Storage`.
    BF16,
    /// `LongStorage`.
    I64,
    /// `IntStorage`.
    I32,
    /// `ShortStorage`.
    I16,
    /// `CharStorage`.
    I8,
    /// `ByteStorage`.
    U8,
    /// `BoolStorage`.
    Bool,
}

impl TorchDtype {
    /// Maps a storage class name (`FloatStorage`, ...) to its dtype.
    pub fn from_storage_class(name: &str) -> Option<TorchDtype> {
        Some(match name {
            "FloatStorage" => TorchDtype::F32,
            "DoubleStorage" => TorchDtype::F64,
            "HalfStorage" => TorchDtype::F16,
            "BFloat16Storage" => TorchDtype::BF16,
            "LongStorage" => TorchDtype::I64,
            "IntStorage" => TorchDtype::I32,
            "ShortStorage" => TorchDtype::I16,
            "CharStorage" => TorchDtype::I8,
            "ByteStorage" => TorchDtype::U8,
            "BoolStorage" => TorchDtype::Bool,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            TorchDtype::F64 | TorchDtype::I64 => 8,
            TorchDtype::F32 | TorchDtype::I32 => 4,
            TorchDtype::F16 | TorchDtype::BF16 | TorchDtype::I16 => 2,
            TorchDtype::I8 | TorchDtype::U8 | TorchDtype::Bool => 1,
        }
    }

    /// The torch name (`float32`, `int64`, ...).
    pub fn name(self) -> &'static str {
        match self {
            TorchDtype::F32 => "float32",
            TorchDtype::F64 => "float64",
            TorchDtype::F16 => "float16",
            TorchDtype::BF16 => "bfloat16",
            TorchDtype::I64 => "int64",
            TorchDtype::I32 => "int32",
            TorchDtype::I16 => "int16",
            TorchDtype::I8 => "int8",
            TorchDtype::U8 => "uint8",
            TorchDtype::Bool => "bool",
        }
    }

    /// Whether the elements are floating point.
    pub fn is_float(self) -> bool {
        matches!(
            self,
            TorchDtype::F32 | TorchDtype::F64 | TorchDtype::F16 | TorchDtype::BF16
        )
    }
}

/// A storage reference: the persistent id `('storage', torch.<X>Storage, key, location, numel)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TorchStorage {
    /// Key of the zip record `<root>/data/<key>`.
    pub key: String,
    /// Element type.
    pub dtype: TorchDtype,
    /// Device the storage was saved from (`cpu`, `cuda:0`, ...); recorded, never acted on.
    pub location: String,
    /// Number of elements in the storage.
    pub numel: u64,
}

/// A tensor: a strided view of a storage (`torch._utils._rebuild_tensor_v2`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TorchTensor {
    /// The storage it views.
    pub storage: TorchStorage,
    /// Offset of element 0 in the storage, in elements.
    pub offset: u64,
    /// Shape (empty for a 0-d tensor).
    pub shape: Vec<u64>,
    /// Strides in elements, one per dimension.
    pub stride: Vec<u64>,
    /// `requires_grad` as saved.
    pub requires_grad: bool,
}

impl TorchTensor {
    /// Number of elements (saturating on absurd shapes; [`crate::torch`] checks shapes against the storage).
    pub fn numel(&self) -> u64 {
        self.shape.iter().fold(1u64, |a, &d| a.saturating_mul(d))
    }

    /// Whether the view is C-contiguous (strides are the row-major strides of `shape`).
    pub fn is_contiguous(&self) -> bool {
        let mut expect = 1u64;
        for (&d, &s) in self.shape.iter().zip(&self.stride).rev() {
            if d != 1 && s != expect {
                return false;
            }
            expect = expect.saturating_mul(d);
        }
        true
    }
}
