//! The factorized "Conv3d" of AVDC: a per-frame 2D conv, then a per-pixel temporal 1D conv.
//!
//! Paper §3.2 / `docs/reference.md#factorized-conv`; original:
//! `flowdiffusion/guided_diffusion/guided_diffusion/nn.py:30-87`
//! (`conv_nd(3, …)` returns this module, not a real `nn.Conv3d`).
//!
//! - kernel k > 1: `spatial_conv` = Conv2d(c_in→c_out, k×k, padding k//2, spatial stride s) applied
//!   to every frame, then `temporal_conv` = Conv1d(c_out→c_out, k, padding k//2) applied at every
//!   pixel along the frame axis (symmetric zero padding, *not* causal despite the original
//!   comment), initialised to the identity (dirac weight, zero bias) so that at init the layer
//!   equals the 2D conv;
//! - kernel 1 (the ResBlock skip projection): only the 1×1 Conv2d.
//! - The callers' `padding` argument is ignored by the original; padding is always k//2.
//!
//! How: the spatial stage is exactly a Conv3d with kernel (1,k,k) / stride (1,s,s) on the
//! `[B, C, F, H, W]` tensor (no permutes); the temporal stage, a (k,1,1) conv, is computed as one
//! matmul plus shifted sums (see [`TemporalConv`]), at least as fast on the CPU backend. The stored
//! weights keep the original 2D/1D shapes (`[c_out, c_in, k, k]`, `[c_out, c_out, k]`).

use burn::module::{Module, Param};
use burn::tensor::Tensor;
use burn::tensor::module::conv3d;
use burn::tensor::ops::ConvOptions;

use super::init::ParamInit;
use crate::kernels;

/// The per-frame `nn.Conv2d` of a factorized conv (`*.spatial_conv`).
#[derive(Module, Debug)]
pub struct SpatialConv {
    /// `[c_out, c_in, k, k]`.
    pub weight: Param<Tensor<4>>,
    /// `[c_out]`.
    pub bias: Param<Tensor<1>>,
}

/// The per-pixel `nn.Conv1d` over frames of a factorized conv (`*.temporal_conv`).
#[derive(Module, Debug)]
pub struct TemporalConv {
    /// `[c_out, c_out, k]`, init dirac.
    pub weight: Param<Tensor<3>>,
    /// `[c_out]`, init 0.
    pub bias: Param<Tensor<1>>,
}

/// `conv_nd(3, c_in, c_out, k, stride=(1, s, s))` of AVDC.
#[derive(Module, Debug)]
pub struct FactorizedConv {
    /// The per-frame 2D conv.
    pub spatial_conv: SpatialConv,
    /// The temporal 1D conv; `None` for kernel 1.
    pub temporal_conv: Option<TemporalConv>,
    kernel: usize,
    stride: usize,
}

impl FactorizedConv {
    /// A factorized conv named `name` (`{name}.spatial_conv.weight`, ...), spatial stride `stride`.
    pub fn new(
        init: &ParamInit,
        name: &str,
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
    ) -> Self {
        let fan_in = c_in * kernel * kernel;
        let spatial_conv = SpatialConv {
            weight: init.fan_in_uniform(
                &format!("{name}.spatial_conv.weight"),
                [c_out, c_in, kernel, kernel],
                fan_in,
            ),
            bias: init.fan_in_uniform(&format!("{name}.spatial_conv.bias"), [c_out], fan_in),
        };
        let temporal_conv = (kernel > 1).then(|| TemporalConv {
            weight: init.dirac(&format!("{name}.temporal_conv.weight"), c_out, kernel),
            bias: init.constant(&format!("{name}.temporal_conv.bias"), [c_out], 0.0),
        });
        Self {
            spatial_conv,
            temporal_conv,
            kernel,
            stride,
        }
    }

    /// `[B, c_in, F, H, W]` → `[B, c_out, F, ⌈H/s⌉, ⌈W/s⌉]` (time is never strided).
    ///
    /// On the flex CPU backend this runs the fused kernels of [`crate::kernels`]; elsewhere the
    /// backend-agnostic composition below ([`Self::forward_generic`]). Both compute the same maths
    /// (unit test `fused_kernels_match_the_generic_path`).
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        if kernels::is_supported(&x.device(), x.dtype()) {
            let h = kernels::spatial_conv(
                x,
                self.spatial_conv.weight.val(),
                self.spatial_conv.bias.val(),
                self.stride,
            );
            return match &self.temporal_conv {
                None => h,
                Some(t) => kernels::temporal_conv(h, t.weight.val(), t.bias.val()),
            };
        }
        self.forward_generic(x)
    }

    /// [`Self::forward`] with burn's generic ops only (any backend).
    pub fn forward_generic(&self, x: Tensor<5>) -> Tensor<5> {
        let (k, s, p) = (self.kernel, self.stride, self.kernel / 2);
        let w = self.spatial_conv.weight.val();
        let [c_out, c_in, kh, kw] = w.dims();
        let h = conv3d(
            x,
            w.reshape([c_out, c_in, 1, kh, kw]),
            Some(self.spatial_conv.bias.val()),
            ConvOptions::new([1, s, s], [0, p, p], [1, 1, 1], 1),
        );
        match &self.temporal_conv {
            None => h,
            Some(t) => t.forward(h, k),
        }
    }
}

impl TemporalConv {
    /// Conv1d over frames at every pixel, `[B, C, F, H, W]` → same shape (zero padding k//2).
    ///
    /// Computed as one matmul `Y = W_all·x` with `W_all[k·C + o, i] = W[o, i, k]` over all
    /// `F·H·W` positions, then `out[f] = Σ_k Y_k[f + k − k//2]` (out-of-range frames are the zero
    /// padding). Same result as a (k,1,1) conv3d (unit test below), and on flex at least as fast
    /// (measurements: docs/benchmarks.md#history-the-model-on-the-cpu).
    fn forward(&self, x: Tensor<5>, k: usize) -> Tensor<5> {
        let [b, c, f, h, w] = x.dims();
        let p = k / 2;
        let w_all = self.weight.val().permute([2, 0, 1]).reshape([1, k * c, c]);
        let y = w_all
            .expand([b, k * c, c])
            .matmul(x.reshape([b, c, f * h * w]))
            .reshape([b, k, c, f, h * w]);
        let device = y.device();
        let mut out = y.clone().narrow(1, p, 1).reshape([b, c, f, h * w]);
        for tap in (0..k).filter(|&tap| tap != p) {
            let shift = tap as isize - p as isize;
            let n = shift.unsigned_abs();
            if n >= f {
                continue; // this tap only ever sees padding
            }
            let y_k = y.clone().narrow(1, tap, 1).reshape([b, c, f, h * w]);
            let zeros = Tensor::<4>::zeros([b, c, n, h * w], &device);
            // shift > 0: out[f] += Y_k[f + n]; shift < 0: out[f] += Y_k[f − n].
            let shifted = if shift > 0 {
                Tensor::cat(vec![y_k.narrow(2, n, f - n), zeros], 2)
            } else {
                Tensor::cat(vec![zeros, y_k.narrow(2, 0, f - n)], 2)
            };
            out = out + shifted;
        }
        (out + self.bias.val().reshape([1, c, 1, 1])).reshape([b, c, f, h, w])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::module::conv2d;
    use burn::tensor::{Device, Distribution};

    #[test]
    fn at_init_the_factorized_conv_is_the_per_frame_2d_conv() {
        // nn.py: the temporal Conv1d starts as dirac + zero bias, so conv3d(x) == conv2d per frame.
        let device = Device::flex();
        device.seed(11);
        let init = ParamInit::new(&device, 4);
        let conv = FactorizedConv::new(&init, "c", 4, 8, 3, 2);
        let x = Tensor::<5>::random([2, 4, 3, 6, 10], Distribution::Normal(0.0, 1.0), &device);
        let got = conv.forward(x.clone());
        assert_eq!(got.dims(), [2, 8, 3, 3, 5]);

        let frames = x.swap_dims(1, 2).reshape([6, 4, 6, 10]);
        let want = conv2d(
            frames,
            conv.spatial_conv.weight.val(),
            Some(conv.spatial_conv.bias.val()),
            ConvOptions::new([2, 2], [1, 1], [1, 1], 1),
        )
        .reshape([2, 3, 8, 3, 5])
        .swap_dims(1, 2);
        let diff = (got - want).abs().max().into_scalar::<f32>();
        assert!(diff < 1e-5, "max diff {diff}");
    }

    #[test]
    fn temporal_matmul_form_equals_a_k11_conv3d() {
        // Random (non-identity) temporal weights, F = 1, 2 and 5 (the padding edge cases).
        let device = Device::flex();
        device.seed(5);
        let normal = Distribution::Normal(0.0, 1.0);
        for (frames, k) in [(1, 3), (2, 3), (5, 3), (5, 5)] {
            let t = TemporalConv {
                weight: Param::from_tensor(Tensor::random([6, 6, k], normal, &device)),
                bias: Param::from_tensor(Tensor::random([6], normal, &device)),
            };
            let x = Tensor::<5>::random([2, 6, frames, 3, 4], normal, &device);
            let got = t.forward(x.clone(), k);
            let want = conv3d(
                x,
                t.weight.val().reshape([6, 6, k, 1, 1]),
                Some(t.bias.val()),
                ConvOptions::new([1, 1, 1], [k / 2, 0, 0], [1, 1, 1], 1),
            );
            let diff = (got - want).abs().max().into_scalar::<f32>();
            assert!(diff < 1e-4, "F={frames} k={k}: max diff {diff}");
        }
    }

    /// The fused flex kernels and the generic composition agree, forward and in every gradient
    /// (random non-identity temporal weights; strides 1 and 2; kernels 3 and 1).
    #[test]
    fn fused_kernels_match_the_generic_path() {
        let device = Device::flex().autodiff();
        assert!(kernels::is_supported(&device, burn::tensor::DType::F32));
        assert!(kernels::is_supported(
            &Device::flex(),
            burn::tensor::DType::F32
        ));
        device.seed(3);
        let normal = Distribution::Normal(0.0, 1.0);
        for (c_in, c_out, k, s, f) in [
            (4, 6, 3, 1, 3),
            (3, 5, 3, 2, 2),
            (4, 6, 1, 1, 3),
            (2, 2, 3, 1, 1),
        ] {
            let init = ParamInit::new(&device, 9);
            let mut conv = FactorizedConv::new(&init, "c", c_in, c_out, k, s);
            if let Some(t) = conv.temporal_conv.as_mut() {
                t.weight = Param::from_tensor(Tensor::random([c_out, c_out, k], normal, &device));
                t.bias = Param::from_tensor(Tensor::random([c_out], normal, &device));
            }
            let x = Tensor::<5>::random([2, c_in, f, 7, 6], normal, &device).require_grad();
            let weights =
                Tensor::<5>::random(conv.forward_generic(x.clone()).dims(), normal, &device);
            let fused = conv.forward(x.clone());
            let generic = conv.forward_generic(x.clone());
            let diff = (fused.clone() - generic.clone())
                .abs()
                .max()
                .into_scalar::<f32>();
            assert!(diff < 1e-4, "forward {c_in}->{c_out} k{k} s{s}: {diff}");
            let g1 = (fused * weights.clone()).sum().backward();
            let g2 = (generic * weights).sum().backward();
            let close = |a: Option<Tensor<5>>, b: Option<Tensor<5>>, what: &str| {
                let (a, b) = (a.expect(what), b.expect(what));
                let d = (a - b).abs().max().into_scalar::<f32>();
                assert!(d < 1e-3, "{what} k{k} s{s}: {d}");
            };
            close(x.grad(&g1), x.grad(&g2), "dx");
            let sw = &conv.spatial_conv.weight;
            close(
                sw.val().grad(&g1).map(|g| g.unsqueeze()),
                sw.val().grad(&g2).map(|g| g.unsqueeze()),
                "spatial dw",
            );
            let sb = &conv.spatial_conv.bias;
            close(
                sb.val().grad(&g1).map(|g| g.unsqueeze()),
                sb.val().grad(&g2).map(|g| g.unsqueeze()),
                "spatial db",
            );
            if let Some(t) = &conv.temporal_conv {
                close(
                    t.weight.val().grad(&g1).map(|g| g.unsqueeze()),
                    t.weight.val().grad(&g2).map(|g| g.unsqueeze()),
                    "temporal dw",
                );
                close(
                    t.bias.val().grad(&g1).map(|g| g.unsqueeze()),
                    t.bias.val().grad(&g2).map(|g| g.unsqueeze()),
                    "temporal db",
                );
            }
        }
    }

    #[test]
    fn kernel_one_has_no_temporal_part() {
        let init = ParamInit::new(&Device::flex(), 0);
        let conv = FactorizedConv::new(&init, "skip", 4, 8, 1, 1);
        assert!(conv.temporal_conv.is_none());
    }
}
