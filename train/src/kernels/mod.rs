//! Fused CPU kernels for AVDC's factorized conv, GroupNorm, SiLU and the Adam step, as a burn
//! backend extension.
//!
//! Why: on the flex CPU backend the factorized conv written with burn's generic ops (a
//! `(1,k,k)` conv3d, then a matmul and shifted sums over frames) spent more time in layout copies
//! than in arithmetic, forward and backward, so the UNet's training step was several times slower
//! than PyTorch's on one thread (`docs/benchmarks.md#history-the-model-on-the-cpu`).
//! [`spatial_conv`] and [`temporal_conv`] run the same maths as im2col + gemm on contiguous memory
//! ([`cpu`]) with a hand-written backward pass (the adjoint of the same index map), registered with burn's
//! autodiff so gradients flow as for any burn op.
//! GroupNorm ([`norm`]: seven tensor-op passes and two kept intermediates per norm) and the
//! optimizer step ([`adam`]: about ten passes and four copies per parameter) are fused for the
//! same reason, and so are LayerNorm ([`layer_norm`], seven ops under autodiff in burn) and the softmax's
//! backward ([`act::softmax_backward`], five differentiated ops in burn); the trait keeps its first name.
//!
//! Only the flex CPU backend (and autodiff over it) implements the extension; on every other
//! device (Vulkan, wgpu, CUDA) [`is_supported`] is false and the callers (`model::conv`,
//! `model::layers`, `optim`) keep the generic path, which is backend-agnostic.

pub mod act;
pub mod adam;
mod backends;
pub mod cpu;
pub mod layer_norm;
pub mod norm;
pub mod simd;

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, backend_extension};
use burn::tensor::{DType, Device, Tensor};

/// The fused kernels of the CPU path: the factorized convs, SiLU, the norms, the softmax, the Adam step and
/// the gradient norm. Shapes as in [`cpu`]; `stride` is the spatial stride.
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// Per-frame k×k conv: `x [B, Ci, F, H, W]`, `weight [Co, Ci, k, k]`, `bias [Co]`.
    fn spatial_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
    ) -> FloatTensor<Self>;

    /// Gradients `(dx, dweight, dbias)` of [`FusedOps::spatial_conv`] for `grad`;
    /// `dx` is an empty tensor unless `need_dx`.
    fn spatial_conv_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        stride: usize,
        need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// Per-pixel conv over frames: `x [B, C, F, H, W]`, `weight [C, C, kt]`, `bias [C]`.
    fn temporal_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// Gradients `(dx, dweight, dbias)` of [`FusedOps::temporal_conv`] for `grad`;
    /// `dx` is an empty tensor unless `need_dx`.
    fn temporal_conv_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// SiLU `x·σ(x)`, any shape.
    fn silu(x: FloatTensor<Self>) -> FloatTensor<Self>;

    /// Gradient of [`FusedOps::silu`] at `x` for the output gradient `grad`.
    fn silu_backward(x: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self>;

    /// Softmax over the last dimension, any shape.
    fn softmax_last(x: FloatTensor<Self>) -> FloatTensor<Self>;

    /// Gradient of [`FusedOps::softmax_last`] from its output `y` for the output gradient `grad`
    /// ([`act::softmax_backward`]).
    fn softmax_last_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self>;

    /// One Adam step ([`adam::step`]) on flat tensors of one length (`grad`: any shape of that
    /// many elements): `(param, exp_avg, exp_avg_sq)` after the step. Updates in place where a
    /// tensor is not shared.
    fn adam_step(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        exp_avg: FloatTensor<Self>,
        exp_avg_sq: FloatTensor<Self>,
        consts: adam::StepConsts,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// `[‖x‖₂]` ([`adam::l2_norm`]), any shape.
    fn l2_norm(x: FloatTensor<Self>) -> FloatTensor<Self>;

    /// A [`Norm`] of `x` with `weight` and `bias` (per channel for GroupNorm `[N, C, ...]`, per element of
    /// the last dimension for LayerNorm `[..., d]`; zeros for a bias-free norm).
    fn norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        kind: Norm,
        eps: f64,
    ) -> FloatTensor<Self>;

    /// [`FusedOps::norm`] and its statistics: `(y, mean, rstd)`, one per group or row each.
    fn norm_with_stats(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        kind: Norm,
        eps: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// Gradients `(dx, dweight, dbias)` of [`FusedOps::norm`] ([`norm::backward`],
    /// [`layer_norm::backward`]).
    fn norm_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        rstd: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        kind: Norm,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

/// The normalisations of [`FusedOps::norm`]: both are a mean and a biased variance over a contiguous run of
/// values, then a per-channel affine map, and keep the input and two numbers per run for the backward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Norm {
    /// GroupNorm ([`norm`]) of `x [N, C, ...]`: statistics per `(n, group)`.
    Group {
        /// Groups (dividing `C`).
        groups: usize,
    },
    /// LayerNorm ([`layer_norm`]) over the last dimension: statistics per row.
    Layer,
}

/// True when the fused kernels can run on `device` for `dtype` (flex CPU, f32).
pub fn is_supported(device: &Device, dtype: DType) -> bool {
    dtype == DType::F32 && crate::device::is_cpu(device)
}

/// Per-frame k×k conv, padding k/2, spatial stride `stride`:
/// `x [B, Ci, F, H, W]` → `[B, Co, F, Ho, Wo]`. Only where [`is_supported`].
pub fn spatial_conv(x: Tensor<5>, weight: Tensor<4>, bias: Tensor<1>, stride: usize) -> Tensor<5> {
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::spatial_conv(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
    ))
}

/// SiLU `x·σ(x)` with a vectorised exp ([`act`]). Only where [`is_supported`].
pub fn silu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::silu(
        x.into_dispatch(),
    ))
}

/// [`FusedOps::softmax_last`]: softmax over the last dimension, differentiated by one fused pass
/// ([`act::softmax_backward`]) instead of burn's five ops. Only where [`is_supported`].
pub fn softmax_last<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::softmax_last(
        x.into_dispatch(),
    ))
}

/// [`FusedOps::adam_step`] on flat `[n]` tensors and a gradient of any shape with `n`
/// elements (in its own layout: a transposed one is read in place): `(param, exp_avg, exp_avg_sq)`.
/// Only where [`is_supported`]; inputs must be untracked (no autodiff graph).
pub fn adam_step<const D: usize>(
    param: Tensor<1>,
    grad: Tensor<D>,
    exp_avg: Tensor<1>,
    exp_avg_sq: Tensor<1>,
    consts: adam::StepConsts,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let (p, m, v) = <burn::backend::Dispatch as FusedOps>::adam_step(
        param.into_dispatch(),
        grad.into_dispatch(),
        exp_avg.into_dispatch(),
        exp_avg_sq.into_dispatch(),
        consts,
    );
    (
        Tensor::from_dispatch(p),
        Tensor::from_dispatch(m),
        Tensor::from_dispatch(v),
    )
}

/// `‖x‖₂` of any tensor in f64, rounded once ([`adam::l2_norm`]). Only where [`is_supported`].
pub fn l2_norm<const D: usize>(x: Tensor<D>) -> Tensor<1> {
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::l2_norm(
        x.into_dispatch(),
    ))
}

/// GroupNorm of `x [N, C, ...]` in `groups` groups (biased variance, `eps`), then `weight` and
/// `bias [C]` per channel, with a backward pass that keeps only `x` and two numbers per group.
/// Only where [`is_supported`].
pub fn group_norm<const D: usize>(
    x: Tensor<D>,
    weight: Tensor<1>,
    bias: Tensor<1>,
    groups: usize,
    eps: f64,
) -> Tensor<D> {
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::norm(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        Norm::Group { groups },
        eps,
    ))
}

/// LayerNorm of `x [..., d]` over its last dimension (biased variance, `eps`), then `weight` and, when
/// given, `bias [d]`, with a backward pass that keeps only `x` and two numbers per row.
/// Only where [`is_supported`].
pub fn layer_norm<const D: usize>(
    x: Tensor<D>,
    weight: Tensor<1>,
    bias: Option<Tensor<1>>,
    eps: f64,
) -> Tensor<D> {
    // A bias-free norm adds zeros: a constant, so autodiff computes no gradient for it.
    let bias = bias.unwrap_or_else(|| weight.zeros_like());
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::norm(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        Norm::Layer,
        eps,
    ))
}

/// Per-pixel conv over frames, zero padding kt/2: `x [B, C, F, H, W]` → same shape.
/// Only where [`is_supported`].
pub fn temporal_conv(x: Tensor<5>, weight: Tensor<3>, bias: Tensor<1>) -> Tensor<5> {
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::temporal_conv(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
    ))
}

/// Below this many floats (256 KiB) a buffer is filled on the calling thread: a fork costs more.
const FILL_SERIAL_BELOW: usize = 1 << 16;

/// A buffer of `len` zeros for a kernel's output, zeroed by the pool's threads when it has several.
///
/// Why: `vec![0.0; len]` zeroes on the calling thread before the kernel's parallel loop starts: calloc's
/// `memset` over a reused block, or, for a fresh mapping, the page faults of that `memset`. In the Bridge
/// forward at two threads, those serial passes (Winograd's and SiLU's outputs above all) were 2.7% of all
/// samples, with the other thread idle. Here each thread zeroes (and faults in) its share. At one thread, and
/// inside a replica's one-thread pool, it is `vec![0.0; len]` as before.
pub(crate) fn zeroed(len: usize) -> Vec<f32> {
    let threads = rayon::current_num_threads();
    if threads == 1 || len < FILL_SERIAL_BELOW {
        return vec![0.0; len];
    }
    filled_rows(
        len,
        len.div_ceil(4 * threads).max(FILL_SERIAL_BELOW / 4),
        |_| 0.0,
    )
}

/// `len` floats in rows of `row` (the last may be shorter), row `j` all `value(j)`, each written once: on the
/// pool's threads when it has several and the buffer is large ([`zeroed`]'s reason), without zeroing first.
pub(crate) fn filled_rows(
    len: usize,
    row: usize,
    value: impl Fn(usize) -> f32 + Sync + Send,
) -> Vec<f32> {
    use rayon::prelude::*;
    use std::mem::MaybeUninit;
    let mut v = Vec::<f32>::with_capacity(len);
    let fill = |(j, r): (usize, &mut [MaybeUninit<f32>])| r.fill(MaybeUninit::new(value(j)));
    let buf = &mut v.spare_capacity_mut()[..len];
    if rayon::current_num_threads() > 1 && len >= FILL_SERIAL_BELOW {
        buf.par_chunks_mut(row.max(1)).enumerate().for_each(fill);
    } else {
        buf.chunks_mut(row.max(1)).enumerate().for_each(fill);
    }
    // SAFETY: the loop above wrote all `len` elements, and `len` is within the capacity.
    unsafe { v.set_len(len) };
    v
}

/// `f(i)` for `i` in `0..count`, in order; on the pool's threads when `worth_it` (the work is large enough to
/// pay for a fork) and the pool has more than one. Each value is computed by one thread, so the result does
/// not depend on the thread count.
pub(crate) fn map_indices<R: Send>(
    count: usize,
    worth_it: bool,
    f: impl Fn(usize) -> R + Sync + Send,
) -> Vec<R> {
    use rayon::prelude::*;
    if worth_it && rayon::current_num_threads() > 1 {
        (0..count).into_par_iter().with_min_len(4).map(f).collect()
    } else {
        (0..count).map(f).collect()
    }
}

/// Runs `f` in a rayon pool of `threads` threads: the kernels read the pool's size to choose their split, so
/// the thread-count tests run each kernel this way.
#[cfg(test)]
pub(crate) fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a test thread pool")
        .install(f)
}

/// Deterministic test values in `[-0.5, 0.5)` (a 64-bit LCG), shared by the kernel tests.
#[cfg(test)]
pub(crate) fn test_values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect()
}

/// [`test_values`] spread to `[-1.5, 2.5)`: not centred, so a norm's means are not zero.
#[cfg(test)]
pub(crate) fn uncentred_test_values(n: usize, seed: u64) -> Vec<f32> {
    test_values(n, seed)
        .into_iter()
        .map(|v| v * 4.0 + 0.5)
        .collect()
}

/// Checks a norm's gradients `grads = (dx, dweight, dbias)` for the output gradient `dy` against central
/// differences of `⟨dy, reference(x, w, b)⟩` (the norm's definition, in f64) with step `h`: each within
/// `2e-3·(1 + |fd|)`. `what` names the case in a failure.
#[cfg(test)]
pub(crate) fn check_norm_gradients(
    what: &str,
    reference: impl Fn(&[f32], &[f32], &[f32]) -> Vec<f64>,
    dy: &[f32],
    inputs: [&[f32]; 3],
    grads: [&[f32]; 3],
    h: f32,
) {
    let loss = |x: &[f32], w: &[f32], b: &[f32]| -> f64 {
        reference(x, w, b)
            .iter()
            .zip(dy)
            .map(|(y, g)| y * f64::from(*g))
            .sum()
    };
    for (which, (name, got)) in ["dx", "dweight", "dbias"].iter().zip(grads).enumerate() {
        for (k, g) in got.iter().enumerate() {
            let mut plus = inputs.map(<[f32]>::to_vec);
            let mut minus = plus.clone();
            plus[which][k] += h;
            minus[which][k] -= h;
            // The step actually taken in f32 (the loss itself is evaluated in f64).
            let step = f64::from(plus[which][k]) - f64::from(minus[which][k]);
            let fd =
                (loss(&plus[0], &plus[1], &plus[2]) - loss(&minus[0], &minus[1], &minus[2])) / step;
            assert!(
                (f64::from(*g) - fd).abs() < 2e-3 * (1.0 + fd.abs()),
                "{what} {name}[{k}]: {g} vs {fd}"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// `zeroed` gives `len` zeros on every path: serial below its threshold or at one thread, split over the
    /// threads above it (lengths that do not divide into the chunks included), into a reused block as well as
    /// a fresh one.
    #[test]
    fn zeroed_buffers_are_all_zero_at_any_length_and_thread_count() {
        for threads in [1, 2, 3] {
            for len in [
                0,
                1,
                1000,
                (1 << 16) - 1,
                1 << 16,
                (1 << 16) * 3 + 17,
                1 << 21,
            ] {
                on_threads(threads, || {
                    // Dirty a block of the same size first, so the allocator may hand it out again.
                    drop(vec![1.5f32; len]);
                    let v = zeroed(len);
                    assert_eq!(v.len(), len, "{threads} threads, {len}");
                    assert!(v.iter().all(|&x| x == 0.0), "{threads} threads, {len}");
                });
            }
        }
    }

    /// `filled_rows` gives row `j` the value `j`'s, the last row short, below and above the parallel threshold.
    #[test]
    fn filled_rows_hold_each_rows_value_at_any_thread_count() {
        for threads in [1, 2, 3] {
            for (len, row) in [(10, 4), ((1 << 16) * 2 + 5, 1000)] {
                let v = on_threads(threads, || filled_rows(len, row, |j| j as f32 + 0.5));
                assert_eq!(v.len(), len);
                for (i, x) in v.iter().enumerate() {
                    assert_eq!(
                        *x,
                        (i / row) as f32 + 0.5,
                        "{threads} threads, {len}, element {i}"
                    );
                }
            }
        }
    }

    /// The fused GroupNorm through autodiff equals the tensor-op GroupNorm in value and in the
    /// gradients of input, weight and bias, on a ResBlock-like 5-D and an attention-like 3-D input.
    #[test]
    fn group_norm_kernel_matches_the_tensor_ops_with_gradients() {
        use crate::model::init::ParamInit;
        use crate::model::layers::GroupNorm;
        let device = Device::flex().autodiff();
        device.seed(4);
        let init = ParamInit::new(&device, 4);
        let mut gn = GroupNorm::new(&init, "gn", 64);
        // Non-trivial affine parameters.
        gn.weight = burn::module::Param::from_tensor(Tensor::random(
            [64],
            Distribution::Normal(1.0, 0.5),
            &device,
        ));
        gn.bias = burn::module::Param::from_tensor(Tensor::random(
            [64],
            Distribution::Normal(0.0, 0.5),
            &device,
        ));
        fn check<const D: usize>(gn: &GroupNorm, x: Tensor<D>, w: Tensor<D>) {
            let x = x.require_grad();
            let ours = gn.forward(x.clone());
            let theirs = gn.forward_generic(x.clone());
            let d = (ours.clone() - theirs.clone())
                .abs()
                .max()
                .into_scalar::<f32>();
            assert!(d < 2e-5, "forward {d}");
            let g1 = (ours * w.clone()).sum().backward();
            let g2 = (theirs * w).sum().backward();
            let flat = |t: Option<Tensor<1>>| t.expect("grad");
            let pairs = [
                (
                    flat(x.grad(&g1).map(|t| t.reshape([-1]))),
                    flat(x.grad(&g2).map(|t| t.reshape([-1]))),
                ),
                (
                    flat(gn.weight.val().grad(&g1)),
                    flat(gn.weight.val().grad(&g2)),
                ),
                (flat(gn.bias.val().grad(&g1)), flat(gn.bias.val().grad(&g2))),
            ];
            for (i, (a, b)) in pairs.into_iter().enumerate() {
                let scale = b.clone().abs().max().into_scalar::<f32>().max(1.0);
                let d = (a - b).abs().max().into_scalar::<f32>();
                assert!(d < 1e-4 * scale, "gradient {i}: {d} (scale {scale})");
            }
        }
        let n = Distribution::Normal(0.3, 2.0);
        check(
            &gn,
            Tensor::<5>::random([2, 64, 3, 4, 5], n, &device),
            Tensor::<5>::random([2, 64, 3, 4, 5], n, &device),
        );
        check(
            &gn,
            Tensor::<3>::random([3, 64, 7], n, &device),
            Tensor::<3>::random([3, 64, 7], n, &device),
        );
    }

    /// The fused LayerNorm through autodiff equals burn's `layer_norm` in value and in the gradients of
    /// input, weight and bias, with a bias and without (imagen's bias-free norm), on a Perceiver-like 3-D input.
    #[test]
    fn layer_norm_kernel_matches_burn_layer_norm_with_gradients() {
        let device = Device::flex().autodiff();
        device.seed(5);
        let n = Distribution::Normal(0.3, 2.0);
        let x = Tensor::<3>::random([2, 5, 48], n, &device).require_grad();
        let probe = Tensor::<3>::random([2, 5, 48], n, &device);
        let w = Tensor::<1>::random([48], Distribution::Normal(1.0, 0.5), &device).require_grad();
        let b = Tensor::<1>::random([48], Distribution::Normal(0.0, 0.5), &device).require_grad();
        for bias in [Some(b.clone()), None] {
            let ours = layer_norm(x.clone(), w.clone(), bias.clone(), 1e-5);
            let theirs = burn::tensor::module::layer_norm(x.clone(), w.clone(), bias.clone(), 1e-5);
            let d = (ours.clone() - theirs.clone())
                .abs()
                .max()
                .into_scalar::<f32>();
            assert!(d < 2e-5, "forward {d}");
            let g1 = (ours * probe.clone()).sum().backward();
            let g2 = (theirs * probe.clone()).sum().backward();
            let mut pairs = vec![
                (
                    x.grad(&g1).expect("dx").reshape([-1]),
                    x.grad(&g2).expect("dx").reshape([-1]),
                ),
                (w.grad(&g1).expect("dw"), w.grad(&g2).expect("dw")),
            ];
            if bias.is_some() {
                pairs.push((b.grad(&g1).expect("db"), b.grad(&g2).expect("db")));
            }
            for (i, (a, e)) in pairs.into_iter().enumerate() {
                let scale = e.clone().abs().max().into_scalar::<f32>().max(1.0);
                let d = (a - e).abs().max().into_scalar::<f32>();
                assert!(d < 1e-4 * scale, "gradient {i}: {d} (scale {scale})");
            }
        }
    }

    /// The kernel SiLU through autodiff equals burn's `silu` in value and gradient.
    #[test]
    fn silu_kernel_matches_burn_silu_with_gradients() {
        let device = Device::flex().autodiff();
        device.seed(2);
        let x =
            Tensor::<3>::random([2, 5, 7], Distribution::Normal(0.0, 3.0), &device).require_grad();
        let w = Tensor::<3>::random([2, 5, 7], Distribution::Normal(0.0, 1.0), &device);
        let ours = silu(x.clone());
        let theirs = burn::tensor::activation::silu(x.clone());
        let d = (ours.clone() - theirs.clone())
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(d < 1e-5, "forward {d}");
        let g1 = x.grad(&(ours * w.clone()).sum().backward()).expect("grad");
        let g2 = x.grad(&(theirs * w).sum().backward()).expect("grad");
        let d = (g1 - g2).abs().max().into_scalar::<f32>();
        assert!(d < 1e-5, "gradient {d}");
    }

    /// The fused softmax through autodiff equals burn's `softmax` (its five differentiated ops) in value and
    /// gradient: on attention-like rows (192 keys, logits up to ±12) and rows of one.
    #[test]
    fn softmax_kernel_matches_burn_softmax_with_gradients() {
        let device = Device::flex().autodiff();
        device.seed(3);
        for shape in [[3, 40, 192], [2, 5, 1]] {
            let x =
                Tensor::<3>::random(shape, Distribution::Normal(0.0, 4.0), &device).require_grad();
            let w = Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let ours = softmax_last(x.clone());
            let theirs = burn::tensor::activation::softmax(x.clone(), 2);
            let d = (ours.clone() - theirs.clone())
                .abs()
                .max()
                .into_scalar::<f32>();
            assert!(d < 1e-6, "{shape:?}: forward {d}");
            let g1 = x.grad(&(ours * w.clone()).sum().backward()).expect("grad");
            let g2 = x.grad(&(theirs * w).sum().backward()).expect("grad");
            let scale = g2.clone().abs().max().into_scalar::<f32>().max(1e-3);
            let d = (g1 - g2).abs().max().into_scalar::<f32>();
            assert!(
                d < 1e-5 * scale,
                "{shape:?}: gradient {d} (largest {scale})"
            );
        }
    }

    /// The softmax backward kernel splits whole rows over threads: the same bits at 1, 2 and 3 threads,
    /// on a length that does not divide into its chunks.
    #[test]
    fn softmax_backward_is_the_same_bits_at_any_thread_count() {
        let d = 192;
        let rows = 2 * (1 << 15) / d + 37;
        let y: Vec<f32> = test_values(rows * d, 5).iter().map(|v| v + 0.5).collect();
        let dy = test_values(rows * d, 6);
        let one = on_threads(1, || act::softmax_backward(&y, &dy, d));
        for threads in [2, 3] {
            let many = on_threads(threads, || act::softmax_backward(&y, &dy, d));
            assert!(
                one.iter()
                    .zip(&many)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{threads} threads"
            );
        }
    }
}
