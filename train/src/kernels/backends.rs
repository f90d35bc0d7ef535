//! [`FusedOps`] for flex (the slice kernels of [`super::cpu`]) and for autodiff over any
//! backend that implements it (the backward passes registered as burn autodiff steps).

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{AutodiffBackend, Backend, Flex, TensorMetadata};
use burn::tensor::{DType, TensorData};

use super::act;
use super::adam;
use super::cpu::{self, SpatialShape, TemporalShape};
use super::layer_norm;
use super::norm::{self, NormShape};
use super::{FusedOps, Norm};

fn contiguous_f32(t: &FlexTensor, what: &str) -> FlexTensor {
    let t = t.to_contiguous();
    assert!(
        t.as_slice::<f32>().is_some(),
        "factorized conv kernel: {what} must be f32 (got {:?})",
        t.dtype()
    );
    t
}

/// [`contiguous_f32`] of an op's three inputs.
fn contiguous3(t: [(&FlexTensor, &str); 3]) -> (FlexTensor, FlexTensor, FlexTensor) {
    let [a, b, c] = t.map(|(t, what)| contiguous_f32(t, what));
    (a, b, c)
}

fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().unwrap_or(&[])
}

fn tensor(data: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, shape))
}

/// `dx` in the input's shape, or an empty `[0]` tensor when it was not requested.
fn dx_tensor(dx: Option<Vec<f32>>, x: &FlexTensor) -> FlexTensor {
    match dx {
        Some(dx) => tensor(dx, x.shape().to_vec()),
        None => tensor(Vec::new(), vec![0]),
    }
}

fn spatial_shape(x: &FlexTensor, w: &FlexTensor, stride: usize) -> SpatialShape {
    let (xs, ws) = (x.shape(), w.shape());
    assert!(
        xs.num_dims() == 5 && ws.num_dims() == 4,
        "spatial conv: x 5-D, weight 4-D"
    );
    assert_eq!(xs[1], ws[1], "spatial conv: input channels of x and weight");
    assert_eq!(ws[2], ws[3], "spatial conv: square kernel");
    SpatialShape {
        b: xs[0],
        ci: xs[1],
        f: xs[2],
        h: xs[3],
        w: xs[4],
        co: ws[0],
        k: ws[2],
        s: stride,
    }
}

/// The last dimension of `x` (a LayerNorm's row length).
fn last_dim(x: &FlexTensor) -> usize {
    let sh = x.shape();
    assert!(sh.num_dims() > 0, "layer norm: a 0-D input");
    sh[sh.num_dims() - 1]
}

fn temporal_shape(x: &FlexTensor, w: &FlexTensor) -> TemporalShape {
    let (xs, ws) = (x.shape(), w.shape());
    assert!(
        xs.num_dims() == 5 && ws.num_dims() == 3,
        "temporal conv: x 5-D, weight 3-D"
    );
    assert!(
        ws[0] == xs[1] && ws[1] == xs[1],
        "temporal conv: weight [C, C, kt]"
    );
    TemporalShape {
        b: xs[0],
        c: xs[1],
        f: xs[2],
        p: xs[3] * xs[4],
        kt: ws[2],
    }
}

impl FusedOps for Flex {
    fn spatial_conv(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        stride: usize,
    ) -> FlexTensor {
        let (x, w, b) = contiguous3([(&x, "x"), (&weight, "weight"), (&bias, "bias")]);
        let sh = spatial_shape(&x, &w, stride);
        let out = cpu::spatial_forward(&sh, slice(&x), slice(&w), slice(&b));
        tensor(out, vec![sh.b, sh.co, sh.f, sh.ho(), sh.wo()])
    }

    fn spatial_conv_backward(
        x: FlexTensor,
        weight: FlexTensor,
        grad: FlexTensor,
        stride: usize,
        need_dx: bool,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let (x, w, g) = contiguous3([(&x, "x"), (&weight, "weight"), (&grad, "grad")]);
        let sh = spatial_shape(&x, &w, stride);
        let (dx, dw, db) = cpu::spatial_backward(&sh, slice(&x), slice(&w), slice(&g), need_dx);
        (
            dx_tensor(dx, &x),
            tensor(dw, w.shape().to_vec()),
            tensor(db, vec![sh.co]),
        )
    }

    fn temporal_conv(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
        let (x, w, b) = contiguous3([(&x, "x"), (&weight, "weight"), (&bias, "bias")]);
        let sh = temporal_shape(&x, &w);
        let out = cpu::temporal_forward(&sh, slice(&x), slice(&w), slice(&b));
        tensor(out, x.shape().to_vec())
    }

    fn temporal_conv_backward(
        x: FlexTensor,
        weight: FlexTensor,
        grad: FlexTensor,
        need_dx: bool,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let (x, w, g) = contiguous3([(&x, "x"), (&weight, "weight"), (&grad, "grad")]);
        let sh = temporal_shape(&x, &w);
        let (dx, dw, db) = cpu::temporal_backward(&sh, slice(&x), slice(&w), slice(&g), need_dx);
        (
            dx_tensor(dx, &x),
            tensor(dw, w.shape().to_vec()),
            tensor(db, vec![sh.c]),
        )
    }

    fn silu(x: FlexTensor) -> FlexTensor {
        let x = contiguous_f32(&x, "x");
        tensor(act::silu_forward(slice(&x)), x.shape().to_vec())
    }

    fn silu_backward(x: FlexTensor, grad: FlexTensor) -> FlexTensor {
        let (x, g) = (contiguous_f32(&x, "x"), contiguous_f32(&grad, "grad"));
        tensor(act::silu_backward(slice(&x), slice(&g)), x.shape().to_vec())
    }

    fn softmax_last(x: FlexTensor) -> FlexTensor {
        // flex's own fused softmax (row-parallel), the one burn's `softmax` runs on untracked flex tensors.
        let last = x.shape().num_dims() - 1;
        burn_flex::ops::activation::softmax(x, last)
    }

    fn softmax_last_backward(y: FlexTensor, grad: FlexTensor) -> FlexTensor {
        let (y, g) = (contiguous_f32(&y, "y"), contiguous_f32(&grad, "grad"));
        let shape = y.shape().to_vec();
        let d = shape.last().copied().unwrap_or(1).max(1);
        tensor(act::softmax_backward(slice(&y), slice(&g), d), shape)
    }

    fn adam_step(
        param: FlexTensor,
        grad: FlexTensor,
        exp_avg: FlexTensor,
        exp_avg_sq: FlexTensor,
        consts: adam::StepConsts,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let n = grad.shape().num_elements();
        let [mut p, mut m, mut v] = [
            (param, "param"),
            (exp_avg, "exp_avg"),
            (exp_avg_sq, "exp_avg_sq"),
        ]
        .map(|(t, what)| {
            assert_eq!(t.shape().num_elements(), n, "adam step: {what} length");
            exclusive_f32(t, what)
        });
        let (ps, ms, vs) = (
            p.storage_mut::<f32>(),
            m.storage_mut::<f32>(),
            v.storage_mut::<f32>(),
        );
        // Linear and 1x1-conv weight gradients come out of matmul's backward transposed: read them
        // in place rather than copying them into order first.
        if let Some((gt, a, b)) = transposed_2d(&grad) {
            adam::step_transposed(ps, gt, ms, vs, (a, b), &consts);
        } else {
            let g = contiguous_f32(&grad, "grad");
            adam::step(ps, slice(&g), ms, vs, &consts);
        }
        (p, m, v)
    }

    fn norm(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        kind: Norm,
        eps: f64,
    ) -> FlexTensor {
        Self::norm_with_stats(x, weight, bias, kind, eps).0
    }

    fn norm_with_stats(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        kind: Norm,
        eps: f64,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let (x, w, b) = contiguous3([(&x, "x"), (&weight, "weight"), (&bias, "bias")]);
        let (xs, ws, bs) = (slice(&x), slice(&w), slice(&b));
        let (y, mean, rstd) = match kind {
            Norm::Group { groups } => norm::forward(&norm_shape(&x, groups), xs, ws, bs, eps),
            Norm::Layer => layer_norm::forward(last_dim(&x), xs, ws, Some(bs), eps),
        };
        let stats = vec![mean.len()];
        (
            tensor(y, x.shape().to_vec()),
            tensor(mean, stats.clone()),
            tensor(rstd, stats),
        )
    }

    fn norm_backward(
        x: FlexTensor,
        weight: FlexTensor,
        mean: FlexTensor,
        rstd: FlexTensor,
        grad: FlexTensor,
        kind: Norm,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let (x, w, g) = contiguous3([(&x, "x"), (&weight, "weight"), (&grad, "grad")]);
        let (mean, rstd) = (contiguous_f32(&mean, "mean"), contiguous_f32(&rstd, "rstd"));
        let (xs, ws, ms, rs, gs) = (slice(&x), slice(&w), slice(&mean), slice(&rstd), slice(&g));
        let (dx, dw, db) = match kind {
            Norm::Group { groups } => norm::backward(&norm_shape(&x, groups), xs, ws, ms, rs, gs),
            Norm::Layer => layer_norm::backward(last_dim(&x), xs, ws, ms, rs, gs),
        };
        let c = vec![dw.len()];
        (
            tensor(dx, x.shape().to_vec()),
            tensor(dw, c.clone()),
            tensor(db, c),
        )
    }

    fn l2_norm(x: FlexTensor) -> FlexTensor {
        // A norm does not depend on the order: a permuted view is read as stored.
        let norm = match dense_storage(&x) {
            Some(data) => adam::l2_norm(data),
            None => adam::l2_norm(slice(&contiguous_f32(&x, "x"))),
        };
        tensor(vec![norm], vec![1])
    }
}

fn norm_shape(x: &FlexTensor, groups: usize) -> NormShape {
    let dims = x.shape();
    assert!(dims.num_dims() >= 2, "group norm: x [N, C, ...]");
    NormShape {
        n: dims[0],
        c: dims[1],
        s: dims.iter().skip(2).product(),
        groups,
    }
}

/// The dimensions of `t` longer than one, as `(size, stride)`, if `t` is f32 at offset 0 with
/// storage of exactly its elements.
fn exact_dims(t: &FlexTensor) -> Option<Vec<(usize, isize)>> {
    let n = t.shape().num_elements();
    if t.layout().start_offset() != 0 || t.bytes().len() != n * 4 || t.dtype() != DType::F32 {
        return None;
    }
    Some(
        t.shape()
            .iter()
            .zip(t.layout().strides())
            .filter(|(size, _)| **size > 1)
            .map(|(size, stride)| (*size, *stride))
            .collect(),
    )
}

/// The storage of `t` when its elements are exactly the storage in some order (a permutation of
/// a contiguous tensor, e.g. a transposed one).
fn dense_storage(t: &FlexTensor) -> Option<&[f32]> {
    let mut dims = exact_dims(t)?;
    dims.sort_by_key(|&(_, stride)| stride);
    let mut expect = 1isize;
    for (size, stride) in dims {
        if stride != expect {
            return None;
        }
        expect *= size as isize;
    }
    Some(t.storage::<f32>())
}

/// `t` as a transposed matrix: logical `[a, b]` (dimensions of one dropped) stored as `[b, a]`
/// row-major. Returns the storage, `a` and `b`.
fn transposed_2d(t: &FlexTensor) -> Option<(&[f32], usize, usize)> {
    match exact_dims(t)?[..] {
        [(a, 1), (b, sb)] if sb == a as isize => Some((t.storage::<f32>(), a, b)),
        _ => None,
    }
}

/// `t` as a contiguous f32 tensor whose storage is exactly its elements, so that `storage_mut`
/// updates it in place (or copies it once, if it is shared).
fn exclusive_f32(t: FlexTensor, what: &str) -> FlexTensor {
    if t.is_contiguous() && exact_dims(&t).is_some() {
        t
    } else {
        let c = contiguous_f32(&t, what);
        tensor(slice(&c).to_vec(), c.shape().to_vec())
    }
}

/// Which of the op's gradients the backward step computes, and how.
#[derive(Debug, Clone, Copy)]
enum Kind {
    Spatial { stride: usize },
    Temporal,
}

#[derive(Debug)]
struct ConvBackward;

impl<B: Backend + FusedOps> Backward<B, 3> for ConvBackward {
    type State = (Kind, FloatTensor<B>, FloatTensor<B>);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (kind, x, w) = ops.state;
        let need_dx = node_x.is_some();
        let (dx, dw, db) = match kind {
            Kind::Spatial { stride } => B::spatial_conv_backward(x, w, grad, stride, need_dx),
            Kind::Temporal => B::temporal_conv_backward(x, w, grad, need_dx),
        };
        if let Some(node) = node_x {
            grads.register::<B>(node.id, dx);
        }
        if let Some(node) = node_w {
            grads.register::<B>(node.id, dw);
        }
        if let Some(node) = node_b {
            grads.register::<B>(node.id, db);
        }
    }
}

fn tracked<B: Backend + FusedOps, C: CheckpointStrategy>(
    kind: Kind,
    x: FloatTensor<Autodiff<B, C>>,
    weight: FloatTensor<Autodiff<B, C>>,
    bias: FloatTensor<Autodiff<B, C>>,
) -> FloatTensor<Autodiff<B, C>> {
    let nodes = [x.node(), weight.node(), bias.node()];
    let (x, w, b) = (
        x.into_primitive(),
        weight.into_primitive(),
        bias.into_primitive(),
    );
    let forward = |x, w, b| match kind {
        Kind::Spatial { stride } => B::spatial_conv(x, w, b, stride),
        Kind::Temporal => B::temporal_conv(x, w, b),
    };
    match ConvBackward.prepare::<C>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let out = forward(x.clone(), w.clone(), b);
            prep.finish((kind, x, w), out)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(x, w, b)),
    }
}

/// Three tensors of one backend: `(dx, dweight, dbias)`.
type Grads3<B> = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>);

/// The gradients of an autodiff tensor's inner values, as untracked autodiff tensors (these
/// backward ops are not themselves differentiable: no second-order gradients).
fn untracked<B: Backend, C: CheckpointStrategy>((dx, dw, db): Grads3<B>) -> Grads3<Autodiff<B, C>> {
    (
        Autodiff::<B, C>::from_inner(dx),
        Autodiff::<B, C>::from_inner(dw),
        Autodiff::<B, C>::from_inner(db),
    )
}

#[derive(Debug)]
struct SiluBackward;

impl<B: Backend + FusedOps> Backward<B, 1> for SiluBackward {
    type State = FloatTensor<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, B::silu_backward(ops.state, grad));
        }
    }
}

#[derive(Debug)]
struct SoftmaxBackward;

impl<B: Backend + FusedOps> Backward<B, 1> for SoftmaxBackward {
    /// The softmax's output.
    type State = FloatTensor<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, B::softmax_last_backward(ops.state, grad));
        }
    }
}

#[derive(Debug)]
struct NormBackward;

impl<B: Backend + FusedOps> Backward<B, 3> for NormBackward {
    /// `(x, weight, mean, rstd, kind)`.
    type State = (
        FloatTensor<B>,
        FloatTensor<B>,
        FloatTensor<B>,
        FloatTensor<B>,
        Norm,
    );

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x, w, mean, rstd, kind) = ops.state;
        let (dx, dw, db) = B::norm_backward(x, w, mean, rstd, grad, kind);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, dx);
        }
        if let Some(node) = node_w {
            grads.register::<B>(node.id, dw);
        }
        if let Some(node) = node_b {
            grads.register::<B>(node.id, db);
        }
    }
}

impl<B: Backend + FusedOps, C: CheckpointStrategy> FusedOps for Autodiff<B, C> {
    fn norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        kind: Norm,
        eps: f64,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), weight.node(), bias.node()];
        let (x, w, b) = (
            x.into_primitive(),
            weight.into_primitive(),
            bias.into_primitive(),
        );
        match NormBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (y, mean, rstd) = B::norm_with_stats(x.clone(), w.clone(), b, kind, eps);
                prep.finish((x, w, mean, rstd, kind), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::norm(x, w, b, kind, eps)),
        }
    }

    fn norm_with_stats(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        kind: Norm,
        eps: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        untracked::<B, C>(B::norm_with_stats(
            x.into_primitive(),
            weight.into_primitive(),
            bias.into_primitive(),
            kind,
            eps,
        ))
    }

    fn norm_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        rstd: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        kind: Norm,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        untracked::<B, C>(B::norm_backward(
            x.into_primitive(),
            weight.into_primitive(),
            mean.into_primitive(),
            rstd.into_primitive(),
            grad.into_primitive(),
            kind,
        ))
    }

    fn adam_step(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        exp_avg: FloatTensor<Self>,
        exp_avg_sq: FloatTensor<Self>,
        consts: adam::StepConsts,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        untracked::<B, C>(B::adam_step(
            param.into_primitive(),
            grad.into_primitive(),
            exp_avg.into_primitive(),
            exp_avg_sq.into_primitive(),
            consts,
        ))
    }

    fn l2_norm(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Autodiff::<B, C>::from_inner(B::l2_norm(x.into_primitive()))
    }

    fn silu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let nodes = [x.node()];
        let x = x.into_primitive();
        match SiluBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = B::silu(x.clone());
                prep.finish(x, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::silu(x)),
        }
    }

    fn silu_backward(x: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        Autodiff::<B, C>::from_inner(B::silu_backward(x.into_primitive(), grad.into_primitive()))
    }

    fn softmax_last(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let nodes = [x.node()];
        let x = x.into_primitive();
        match SoftmaxBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let out = B::softmax_last(x);
                prep.finish(out.clone(), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::softmax_last(x)),
        }
    }

    fn softmax_last_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        Autodiff::<B, C>::from_inner(B::softmax_last_backward(
            y.into_primitive(),
            grad.into_primitive(),
        ))
    }

    fn spatial_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
    ) -> FloatTensor<Self> {
        tracked::<B, C>(Kind::Spatial { stride }, x, weight, bias)
    }

    fn spatial_conv_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        stride: usize,
        need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        untracked::<B, C>(B::spatial_conv_backward(
            x.into_primitive(),
            weight.into_primitive(),
            grad.into_primitive(),
            stride,
            need_dx,
        ))
    }

    fn temporal_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        tracked::<B, C>(Kind::Temporal, x, weight, bias)
    }

    fn temporal_conv_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        untracked::<B, C>(B::temporal_conv_backward(
            x.into_primitive(),
            weight.into_primitive(),
            grad.into_primitive(),
            need_dx,
        ))
    }
}
