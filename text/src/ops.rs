//! Small building blocks shared by the CLIP and T5 encoders: linear layers, the two norms, activations and masked
//! softmax attention. They are plain structs holding frozen tensors (no `Param`, no autodiff): the encoders are
//! never trained, and their outputs enter the diffusion model as data.

use burn::tensor::activation::{gelu, gelu_approximate, relu, sigmoid, softmax};
use burn::tensor::{Device, Tensor, TensorData};

use crate::error::{Result, TextError};
use crate::weights::{Init, ParamSource, linear_weight, vector};

/// The value added to masked attention scores: `torch.finfo(float32).min`, as HF does.
pub(crate) const MASKED: f32 = f32::MIN;

/// A frozen `nn.Linear`, weight stored `[in, out]`.
#[derive(Debug, Clone)]
pub(crate) struct Linear {
    w: Tensor<2>,
    b: Option<Tensor<1>>,
    d_out: usize,
}

impl Linear {
    /// Loads `{prefix}.weight` (and `{prefix}.bias` when `bias`).
    pub(crate) fn load(
        src: &mut dyn ParamSource,
        prefix: &str,
        d_in: usize,
        d_out: usize,
        bias: bool,
        std: f32,
        device: &Device,
    ) -> Result<Self> {
        let w = linear_weight(
            src,
            &format!("{prefix}.weight"),
            d_in,
            d_out,
            Init::Normal(std),
            device,
        )?;
        let b = if bias {
            Some(vector(
                src,
                &format!("{prefix}.bias"),
                d_out,
                Init::Zeros,
                device,
            )?)
        } else {
            None
        };
        Ok(Self { w, b, d_out })
    }

    /// `[B, L, in] → [B, L, out]`.
    pub(crate) fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, l, d] = x.dims();
        let y = x.reshape([b * l, d]).matmul(self.w.clone());
        let y = match &self.b {
            Some(bias) => y + bias.clone().unsqueeze_dim::<2>(0),
            None => y,
        };
        y.reshape([b, l, self.d_out])
    }
}

/// `nn.LayerNorm` over the last dimension (biased variance, affine).
#[derive(Debug, Clone)]
pub(crate) struct LayerNorm {
    w: Tensor<1>,
    b: Tensor<1>,
    eps: f64,
}

impl LayerNorm {
    /// Loads `{prefix}.weight` and `{prefix}.bias`.
    pub(crate) fn load(
        src: &mut dyn ParamSource,
        prefix: &str,
        d: usize,
        eps: f64,
        device: &Device,
    ) -> Result<Self> {
        Ok(Self {
            w: vector(src, &format!("{prefix}.weight"), d, Init::Ones, device)?,
            b: vector(src, &format!("{prefix}.bias"), d, Init::Zeros, device)?,
            eps,
        })
    }

    /// `(x − mean) / sqrt(var + eps) · w + b`, over the last dim of `[B, L, D]`.
    pub(crate) fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let mean = x.clone().mean_dim(2);
        let xc = x - mean;
        let var = xc.clone().powi_scalar(2).mean_dim(2);
        let y = xc / (var + self.eps).sqrt();
        y * self.w.clone().unsqueeze_dims::<3>(&[0, 1])
            + self.b.clone().unsqueeze_dims::<3>(&[0, 1])
    }
}

/// T5's `T5LayerNorm`: RMS norm without mean subtraction and without bias.
#[derive(Debug, Clone)]
pub(crate) struct RmsNorm {
    w: Tensor<1>,
    eps: f64,
}

impl RmsNorm {
    /// Loads `{prefix}.weight`.
    pub(crate) fn load(
        src: &mut dyn ParamSource,
        prefix: &str,
        d: usize,
        eps: f64,
        device: &Device,
    ) -> Result<Self> {
        Ok(Self {
            w: vector(src, &format!("{prefix}.weight"), d, Init::Ones, device)?,
            eps,
        })
    }

    /// `x · rsqrt(mean(x²) + eps) · w`, over the last dim of `[B, L, D]`.
    pub(crate) fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let ms = x.clone().powi_scalar(2).mean_dim(2);
        x / (ms + self.eps).sqrt() * self.w.clone().unsqueeze_dims::<3>(&[0, 1])
    }
}

/// Activation functions named as in HF's `ACT2FN`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `x · sigmoid(1.702 x)` (CLIP).
    QuickGelu,
    /// Exact GELU with erf.
    Gelu,
    /// Tanh-approximate GELU (`gelu_new`, `gelu_pytorch_tanh`; T5 v1.1).
    GeluTanh,
    /// ReLU (t5-base).
    Relu,
    /// SiLU / swish.
    Silu,
}

impl Activation {
    /// Parses an HF activation name; `None` when this crate does not implement it.
    pub fn from_hf(name: &str) -> Option<Self> {
        Some(match name {
            "quick_gelu" => Self::QuickGelu,
            "gelu" => Self::Gelu,
            "gelu_new" | "gelu_pytorch_tanh" | "gelu_fast" => Self::GeluTanh,
            "relu" => Self::Relu,
            "silu" | "swish" => Self::Silu,
            _ => return None,
        })
    }

    /// Applies the activation element-wise.
    pub(crate) fn forward<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Self::QuickGelu => x.clone() * sigmoid(x * 1.702),
            Self::Gelu => gelu(x),
            Self::GeluTanh => gelu_approximate(x),
            Self::Relu => relu(x),
            Self::Silu => x.clone() * sigmoid(x),
        }
    }
}

/// Splits `[B, L, H·dh]` into heads `[B, H, L, dh]`.
pub(crate) fn split_heads(x: Tensor<3>, heads: usize) -> Tensor<4> {
    let [b, l, d] = x.dims();
    x.reshape([b, l, heads, d / heads]).swap_dims(1, 2)
}

/// Merges heads `[B, H, L, dh]` back into `[B, L, H·dh]`.
pub(crate) fn merge_heads(x: Tensor<4>) -> Tensor<3> {
    let [b, h, l, dh] = x.dims();
    x.swap_dims(1, 2).reshape([b, l, h * dh])
}

/// `softmax(q·kᵀ · scale + bias) · v` with `q, k, v: [B, H, L, dh]` and an additive `bias` broadcastable to
/// `[B, H, L, L]`.
pub(crate) fn attention(
    q: Tensor<4>,
    k: Tensor<4>,
    v: Tensor<4>,
    scale: Option<f64>,
    bias: Tensor<4>,
) -> Tensor<4> {
    let scores = q.matmul(k.swap_dims(2, 3));
    let scores = match scale {
        Some(s) => scores * s,
        None => scores,
    };
    softmax(scores + bias, 3).matmul(v)
}

/// Checks a `[B, L]` batch of ids and mask and returns `(B, L)`.
pub(crate) fn check_batch(
    ids: &[Vec<u32>],
    mask: &[Vec<u32>],
    vocab: usize,
    max_len: usize,
) -> Result<(usize, usize)> {
    let b = ids.len();
    if b == 0 {
        return Err(TextError::Input("empty batch".into()));
    }
    let l = ids[0].len();
    if l == 0 || l > max_len {
        return Err(TextError::Input(format!(
            "sequence length {l} is outside 1..={max_len}"
        )));
    }
    if mask.len() != b {
        return Err(TextError::Input(format!(
            "{b} id rows but {} mask rows",
            mask.len()
        )));
    }
    for (r, (row, m)) in ids.iter().zip(mask).enumerate() {
        if row.len() != l || m.len() != l {
            return Err(TextError::Input(format!(
                "row {r} has {} ids and {} mask entries, expected {l} (rows must be padded to one length)",
                row.len(),
                m.len()
            )));
        }
        if let Some(&bad) = row.iter().find(|&&t| t as usize >= vocab) {
            return Err(TextError::Input(format!(
                "row {r} has token id {bad} outside the vocabulary of {vocab}"
            )));
        }
    }
    Ok((b, l))
}

/// Int tensor `[B, L]` of token ids (for embedding lookups).
pub(crate) fn ids_tensor(ids: &[Vec<u32>], device: &Device) -> Tensor<1, burn::tensor::Int> {
    let flat: Vec<i64> = ids.iter().flatten().map(|&t| t as i64).collect();
    let n = flat.len();
    Tensor::from_data(TensorData::new(flat, [n]), device)
}

/// Additive key-padding bias `[B, 1, 1, L]`: 0 where `mask` is 1, [`MASKED`] where it is 0.
pub(crate) fn key_padding_bias(mask: &[Vec<u32>], device: &Device) -> Tensor<4> {
    let b = mask.len();
    let l = mask[0].len();
    let flat: Vec<f32> = mask
        .iter()
        .flatten()
        .map(|&m| if m == 0 { MASKED } else { 0.0 })
        .collect();
    Tensor::from_data(TensorData::new(flat, [b, 1, 1, l]), device)
}

/// Drops `null` members of a HF config object, so that they take the serde default (HF writes `null` for unset
/// optional fields, e.g. `"pad_token_id": null`).
pub(crate) fn without_nulls(value: serde_json::Value) -> serde_json::Value {
    match value {
        serde_json::Value::Object(map) => {
            serde_json::Value::Object(map.into_iter().filter(|(_, v)| !v.is_null()).collect())
        }
        other => other,
    }
}
