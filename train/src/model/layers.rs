//! PyTorch-layout primitive layers: Linear, Conv1d, GroupNorm, the two LayerNorm kinds, Embedding.
//!
//! Why not `burn::nn`: burn's `Linear` stores its weight as `[in, out]` and names its norm parameters
//! `gamma`/`beta`, while AVDC checkpoints store `nn.Linear.weight` as `[out, in]` and use
//! `weight`/`bias` (and imagen's `g`). Keeping PyTorch's layout and field names makes the struct
//! tree *be* the state-dict key path, so loading is a name lookup with no transposes or renames.
//! The marker modules at the end fill the parameter-free slots of `nn.Sequential`s (SiLU, GELU,
//! Dropout) so that tuple indices equal the original's `Sequential` indices (`in_layers.2`, ...).

use burn::module::{Module, Param};
use burn::tensor::Tensor;
use burn::tensor::module::{conv1d, layer_norm, linear};
use burn::tensor::ops::ConvOptions;

use super::init::ParamInit;

/// `nn.Linear`: `y = x·Wᵀ + b`, weight `[out, in]`.
#[derive(Module, Debug)]
pub struct Linear {
    /// `[out, in]`, PyTorch layout.
    pub weight: Param<Tensor<2>>,
    /// `[out]`; absent for the Perceiver's bias-free projections.
    pub bias: Option<Param<Tensor<1>>>,
}

impl Linear {
    /// `nn.Linear(d_in, d_out, bias)` with PyTorch's default init, named `{name}.weight/bias`.
    pub fn new(init: &ParamInit, name: &str, d_in: usize, d_out: usize, bias: bool) -> Self {
        Self {
            weight: init.fan_in_uniform(&format!("{name}.weight"), [d_out, d_in], d_in),
            bias: bias.then(|| init.fan_in_uniform(&format!("{name}.bias"), [d_out], d_in)),
        }
    }

    /// `[..., d_in]` → `[..., d_out]`.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        linear(
            x,
            self.weight.val().transpose(),
            self.bias.as_ref().map(Param::val),
        )
    }
}

/// `nn.Conv1d` (stride 1, symmetric zero padding k/2); here only used with k = 1 (attention qkv
/// and proj_out), weight `[out, in, k]`.
#[derive(Module, Debug)]
pub struct Conv1d {
    /// `[out, in, k]`.
    pub weight: Param<Tensor<3>>,
    /// `[out]`.
    pub bias: Param<Tensor<1>>,
}

impl Conv1d {
    /// `nn.Conv1d(c_in, c_out, k, padding=k//2)` with PyTorch's default init.
    pub fn new(init: &ParamInit, name: &str, c_in: usize, c_out: usize, kernel: usize) -> Self {
        let fan_in = c_in * kernel;
        Self {
            weight: init.fan_in_uniform(&format!("{name}.weight"), [c_out, c_in, kernel], fan_in),
            bias: init.fan_in_uniform(&format!("{name}.bias"), [c_out], fan_in),
        }
    }

    /// `[N, c_in, L]` → `[N, c_out, L]`.
    ///
    /// With k = 1 (every use in the model) the conv is the product `W [c_out, c_in] · x[n]` for each
    /// `n`. On flex it runs as a 1×1 per-frame conv of the fused kernels ([`crate::kernels::spatial_conv`]
    /// on `[N, c_in, 1, 1, L]`: blocked gemms, the weight gradient accumulated in place); elsewhere as one
    /// batched matmul with the weight broadcast over `N`. Either way no im2col copy of `x`, as burn's
    /// `conv1d` makes.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let weight = self.weight.val();
        let [c_out, c_in, k] = weight.dims();
        if k == 1 {
            if crate::kernels::is_supported(&x.device(), x.dtype()) {
                let [n, _, l] = x.dims();
                let y = crate::kernels::spatial_conv(
                    x.reshape([n, c_in, 1, 1, l]),
                    weight.reshape([c_out, c_in, 1, 1]),
                    self.bias.val(),
                    1,
                );
                return y.reshape([n, c_out, l]);
            }
            let w = weight.reshape([1, c_out, c_in]);
            return w.matmul(x) + self.bias.val().reshape([1, c_out, 1]);
        }
        conv1d(
            x,
            weight,
            Some(self.bias.val()),
            ConvOptions::new([1], [k / 2], [1], 1),
        )
    }
}

/// `GroupNorm32` (nn.py:161-168): `nn.GroupNorm(32, C, eps=1e-5)` with affine weight and bias.
///
/// The statistics span every dimension after the channel one within a group: on a 5D ResBlock tensor
/// `[B, C, F, H, W]` that is `(C/32, F, H, W)` jointly; on the attention block's `[(B·F), C, H·W]`
/// it is per frame.
#[derive(Module, Debug)]
pub struct GroupNorm {
    /// `[C]`, init 1.
    pub weight: Param<Tensor<1>>,
    /// `[C]`, init 0.
    pub bias: Param<Tensor<1>>,
    groups: usize,
    eps: f64,
}

impl GroupNorm {
    /// AVDC's `normalization(channels)`: 32 groups, eps 1e-5.
    pub fn new(init: &ParamInit, name: &str, channels: usize) -> Self {
        Self {
            weight: init.constant(&format!("{name}.weight"), [channels], 1.0),
            bias: init.constant(&format!("{name}.bias"), [channels], 0.0),
            groups: 32,
            eps: 1e-5,
        }
    }

    /// `[N, C, ...]` → same shape; biased variance, as `torch.nn.functional.group_norm`.
    /// On flex the fused kernel of [`crate::kernels::norm`] (same arithmetic as torch's CPU kernel,
    /// and a backward pass that keeps no full-size intermediate); burn tensor ops elsewhere.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        if crate::kernels::is_supported(&x.device(), x.dtype()) {
            return crate::kernels::group_norm(
                x,
                self.weight.val(),
                self.bias.val(),
                self.groups,
                self.eps,
            );
        }
        self.forward_generic(x)
    }

    /// The tensor-op form (any backend).
    pub fn forward_generic<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let dims = x.dims();
        let (n, c) = (dims[0], dims[1]);
        let per_group = dims.iter().product::<usize>() / (n * self.groups);
        let xg = x.reshape([n, self.groups, per_group]);
        let mean = xg.clone().mean_dim(2);
        let centered = xg - mean;
        let var = centered.clone().square().mean_dim(2);
        let normed = (centered / var.add_scalar(self.eps).sqrt()).reshape(dims);
        let mut affine_shape = [1usize; D];
        affine_shape[1] = c;
        normed * self.weight.val().reshape(affine_shape) + self.bias.val().reshape(affine_shape)
    }
}

/// `torch.nn.LayerNorm(dim)` (weight and bias, eps 1e-5) over the last dimension.
#[derive(Module, Debug)]
pub struct LayerNorm {
    /// `[dim]`, init 1.
    pub weight: Param<Tensor<1>>,
    /// `[dim]`, init 0.
    pub bias: Param<Tensor<1>>,
}

impl LayerNorm {
    /// `nn.LayerNorm(dim)`.
    pub fn new(init: &ParamInit, name: &str, dim: usize) -> Self {
        Self {
            weight: init.constant(&format!("{name}.weight"), [dim], 1.0),
            bias: init.constant(&format!("{name}.bias"), [dim], 0.0),
        }
    }

    /// `[..., dim]` → same shape.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        normalize_last_dim(x, self.weight.val(), Some(self.bias.val()))
    }
}

/// LayerNorm over the last dimension with eps 1e-5, both LayerNorm kinds' arithmetic: on flex the fused
/// kernel of [`crate::kernels::layer_norm`], burn's `layer_norm` elsewhere.
fn normalize_last_dim<const D: usize>(
    x: Tensor<D>,
    weight: Tensor<1>,
    bias: Option<Tensor<1>>,
) -> Tensor<D> {
    if crate::kernels::is_supported(&x.device(), x.dtype()) {
        return crate::kernels::layer_norm(x, weight, bias, 1e-5);
    }
    layer_norm(x, weight, bias, 1e-5)
}

/// imagen-pytorch's bias-free `LayerNorm` (imagen.py:198-211): `(x − mean)·rsqrt(var + 1e-5)·g`,
/// biased variance over the last dimension (eps 1e-5 is the float32 branch).
#[derive(Module, Debug)]
pub struct LayerNormNoBias {
    /// `[dim]`, init 1.
    pub g: Param<Tensor<1>>,
}

impl LayerNormNoBias {
    /// imagen `LayerNorm(dim)`.
    pub fn new(init: &ParamInit, name: &str, dim: usize) -> Self {
        Self {
            g: init.constant(&format!("{name}.g"), [dim], 1.0),
        }
    }

    /// `[..., dim]` → same shape.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        normalize_last_dim(x, self.g.val(), None)
    }
}

/// `nn.Embedding(num, dim)` used as a learned table indexed by `arange(n)` (the Perceiver's `pos_emb`).
#[derive(Module, Debug)]
pub struct Embedding {
    /// `[num, dim]`, init N(0, 1).
    pub weight: Param<Tensor<2>>,
}

impl Embedding {
    /// `nn.Embedding(num, dim)`.
    pub fn new(init: &ParamInit, name: &str, num: usize, dim: usize) -> Self {
        Self {
            weight: init.normal(&format!("{name}.weight"), [num, dim]),
        }
    }

    /// Rows `0..n` (`pos_emb(arange(n))`), `[n, dim]`; the caller checks `n ≤ num`.
    pub fn first_rows(&self, n: usize) -> Tensor<2> {
        self.weight.val().narrow(0, 0, n)
    }
}

/// Softmax over the last dimension (the attention weights over keys): flex's fused softmax with the
/// fused backward of [`crate::kernels::softmax_last`] on flex, burn's `softmax` elsewhere.
pub fn softmax_last_dim<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if crate::kernels::is_supported(&x.device(), x.dtype()) {
        return crate::kernels::softmax_last(x);
    }
    burn::tensor::activation::softmax(x, D - 1)
}

/// The `nn.SiLU()` slot of a `Sequential` (no parameters).
#[derive(Module, Debug, Default)]
pub struct Silu;

impl Silu {
    /// `x·σ(x)`: the vectorised kernel of [`crate::kernels::act`] on flex, burn's `silu`
    /// elsewhere.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        if crate::kernels::is_supported(&x.device(), x.dtype()) {
            return crate::kernels::silu(x);
        }
        burn::tensor::activation::silu(x)
    }
}

/// The `nn.GELU()` slot (exact erf form; no parameters).
#[derive(Module, Debug, Default)]
pub struct Gelu;

impl Gelu {
    /// `x·Φ(x)` with the erf-based Φ.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        burn::tensor::activation::gelu(x)
    }
}

/// The `nn.Dropout(p)` slot of a ResBlock's `out_layers`: every AVDC config trains with
/// dropout = 0, so this is the identity; it exists so that the conv after it is index 3.
#[derive(Module, Debug, Default)]
pub struct NoDropout;

impl NoDropout {
    /// Identity.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        x
    }
}
