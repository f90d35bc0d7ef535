//! The original's optimizer: `torch.optim.Adam(lr=1e-4, betas=(0.9, 0.99), eps=1e-8)` after global
//! grad-norm clipping at 1.0 (`accelerator.clip_grad_norm_` → `torch.nn.utils.clip_grad_norm_`).
//!
//! Why not burn's optimizer: (1) burn 0.22's `GradientClipping::Norm` clips every parameter by its
//! *own* norm (`ModuleOptimizer` calls `clip_gradient` per tensor), while torch scales all gradients
//! by one coefficient from the *total* norm; (2) its Adam folds the bias corrections differently
//! (`m·√bc2/bc1 / (√v + ε·√bc2)`) and defaults to ε = 1e-5; (3) its state is keyed by `ParamId`,
//! while checkpoints — and the import of the original's Adam moments — need it by parameter name.
//! So this file implements torch 2.x's single-tensor Adam step operation for operation in f32:
//! `m = fma(1−β1, g − m, m)` (`lerp_`, see [`torch_lerp`]), `v = β2·v + ((1−β2)·g)·g` (`addcmul_`),
//! `p = p + (−lr/bc1 · m) / (√v / √bc2 + ε)` (`addcdiv_`), with Python-double scalars cast to f32.
//!
//! Parameters are named by their module path (`input_blocks.1.0.in_layers.2.temporal_conv.weight`;
//! enum variant names are skipped, the same keys as `model::load`), so the state can be saved,
//! loaded and matched to the original's state dict by name.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{DType, Device, FloatDType, Tensor, TensorData};

use crate::kernels::adam::StepConsts;
use crate::model::HostTensor;
use crate::model::load::KeyPath;

/// The optimizer settings; defaults are the original's (`docs/reference.md#optimizer`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    /// Learning rate (constant; `1e-4`).
    pub lr: f64,
    /// β1 (`0.9`).
    pub beta1: f64,
    /// β2 (`0.99`).
    pub beta2: f64,
    /// ε (`1e-8`; burn's default would be 1e-5).
    pub eps: f64,
    /// Global grad-norm clip (`1.0`); `None` disables clipping.
    pub max_grad_norm: Option<f64>,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.99,
            eps: 1e-8,
            max_grad_norm: Some(1.0),
        }
    }
}

/// Why an optimizer operation failed.
#[derive(Debug, thiserror::Error)]
pub enum OptimError {
    /// Imported state names a parameter the model does not have.
    #[error("optimizer state for `{name}`: the model has no parameter of that name")]
    UnknownParam {
        /// The state's parameter name.
        name: String,
    },
    /// Imported state has another shape than the parameter.
    #[error("optimizer state `{name}.{field}`: shape {found:?}, the parameter has {expected:?}")]
    Shape {
        /// Parameter name.
        name: String,
        /// `exp_avg` or `exp_avg_sq`.
        field: &'static str,
        /// Stored shape.
        found: Vec<usize>,
        /// Parameter shape.
        expected: Vec<usize>,
    },
    /// A tensor's data could not be read back to the host.
    #[error("reading tensor `{name}` back to the host: {reason}")]
    Data {
        /// Which tensor.
        name: String,
        /// The backend's message.
        reason: String,
    },
    /// The total gradient norm is NaN or infinite.
    #[error("gradient norm is {0} (non-finite)")]
    NonFiniteNorm(f32),
}

/// torch's `start.lerp_(end, w)` for f32 tensors with a scalar weight, as its vectorised CPU kernel
/// computes it: one fused multiply-add, `fma(w, end − start, start)` when `|w| < 0.5`, else
/// `fma(w − 1, end − start, end)`. The fused step is reproduced exactly by computing it in f64
/// (the product of two f32 is exact there) and rounding once to f32; on a device without f64 it
/// falls back to separate f32 operations (one extra rounding, ≤ 1 ulp per update).
pub fn torch_lerp(start: Tensor<1>, end: Tensor<1>, weight: f32) -> Tensor<1> {
    let diff = end.clone() - start.clone();
    let (coef, base) = if weight.abs() < 0.5 {
        (weight, start)
    } else {
        (weight - 1.0, end)
    };
    if base.device().supports_dtype(DType::F64) {
        let fused =
            base.cast(FloatDType::F64) + diff.cast(FloatDType::F64).mul_scalar(f64::from(coef));
        fused.cast(FloatDType::F32)
    } else {
        base + diff.mul_scalar(coef)
    }
}

fn host(name: &str, t: Tensor<1>, shape: Vec<usize>) -> Result<HostTensor, OptimError> {
    let data = t
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| OptimError::Data {
            name: name.to_string(),
            reason: format!("{e:?}"),
        })?;
    Ok(HostTensor { shape, data })
}

/// What global clipping did ([`clip_grad_norm`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClipReport {
    /// The total L2 norm of all gradients before clipping (what the trainer logs).
    pub total_norm: f32,
    /// `min(1, max_norm/(total_norm + 1e-6))`, the factor every gradient was multiplied by.
    pub clip_coef: f32,
}

struct NormVisitor<'a> {
    grads: &'a GradientsParams,
    norms: Vec<Tensor<1>>,
}

impl ModuleVisitor for NormVisitor<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.norms.push(norm(g));
        }
    }
}

/// `[‖t‖₂]`: one pass in f64 on flex ([`crate::kernels::adam::l2_norm`]), tensor ops elsewhere.
fn norm<const D: usize>(t: Tensor<D>) -> Tensor<1> {
    if crate::kernels::is_supported(&t.device(), t.dtype()) {
        crate::kernels::l2_norm(t)
    } else {
        t.square().sum().sqrt()
    }
}

/// The total L2 norm over all gradients of `module` in `grads`, as torch computes it: the norm of
/// the vector of per-parameter norms (f32). Zero when there is no gradient.
pub fn grad_norm<M: Module>(module: &M, grads: &GradientsParams) -> Result<f32, OptimError> {
    let mut v = NormVisitor {
        grads,
        norms: Vec::new(),
    };
    module.visit(&mut v);
    if v.norms.is_empty() {
        return Ok(0.0);
    }
    let total = norm(Tensor::cat(v.norms, 0));
    let data = total.into_data().convert::<f32>();
    let vals = data.try_to_vec::<f32>().map_err(|e| OptimError::Data {
        name: "grad_norm".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(vals[0])
}

struct ScaleVisitor<'a> {
    grads: &'a mut GradientsParams,
    coef: f32,
}

impl ModuleVisitor for ScaleVisitor<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register::<D>(param.id, g.mul_scalar(self.coef));
        }
    }
}

/// `torch.nn.utils.clip_grad_norm_(params, max_norm)`: one coefficient
/// `min(1, max_norm/(total_norm + 1e-6))` (f32) for every gradient. Returns the norm before
/// clipping. A non-finite norm is an error (torch would scale by NaN).
pub fn clip_grad_norm<M: Module>(
    module: &M,
    grads: &mut GradientsParams,
    max_norm: f64,
) -> Result<ClipReport, OptimError> {
    let ClipReport {
        total_norm,
        clip_coef,
    } = clip_report(module, grads, max_norm)?;
    if clip_coef < 1.0 {
        module.visit(&mut ScaleVisitor {
            grads,
            coef: clip_coef,
        });
    }
    Ok(ClipReport {
        total_norm,
        clip_coef,
    })
}

/// The norm and the coefficient of [`clip_grad_norm`], without scaling anything.
fn clip_report<M: Module>(
    module: &M,
    grads: &GradientsParams,
    max_norm: f64,
) -> Result<ClipReport, OptimError> {
    let total_norm = grad_norm(module, grads)?;
    if !total_norm.is_finite() {
        return Err(OptimError::NonFiniteNorm(total_norm));
    }
    let clip_coef = ((max_norm as f32) / (total_norm + 1e-6f32)).min(1.0);
    Ok(ClipReport {
        total_norm,
        clip_coef,
    })
}

struct GradCollector<'a> {
    path: KeyPath,
    grads: &'a GradientsParams,
    out: Vec<(String, Tensor<1>, Vec<usize>)>,
}

impl ModuleVisitor for GradCollector<'_> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.enter(name, container_type);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let shape = g.dims().to_vec();
            self.out
                .push((self.path.key(), g.flatten::<1>(0, D - 1), shape));
        }
    }
}

/// The gradients of `module`'s parameters by name, as host tensors (for tests and diagnostics).
pub fn named_grads<M: Module>(
    module: &M,
    grads: &GradientsParams,
) -> Result<BTreeMap<String, HostTensor>, OptimError> {
    let mut c = GradCollector {
        path: KeyPath::default(),
        grads,
        out: Vec::new(),
    };
    module.visit(&mut c);
    c.out
        .into_iter()
        .map(|(k, t, s)| host(&k, t, s).map(|h| (k, h)))
        .collect()
}

/// `loss.backward()` and the gradients of `module`'s parameters (burn's `GradientsParams`).
/// `loss` must be a scalar `[1]` computed from `module` on an autodiff device.
pub fn backward<M: Module>(loss: &Tensor<1>, module: &M) -> GradientsParams {
    GradientsParams::from_grads(loss.backward(), module)
}

/// The Adam state of one parameter, in torch's terms.
#[derive(Debug, Clone)]
struct AdamParamState {
    /// torch's per-parameter `step`.
    pub step: u64,
    /// First moment, flattened, `[n]`.
    exp_avg: Tensor<1>,
    /// Second moment, flattened, `[n]`.
    exp_avg_sq: Tensor<1>,
    /// The parameter's shape.
    shape: Vec<usize>,
}

/// One parameter's state on the host, for checkpoints and imports.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamParamRecord {
    /// torch's per-parameter `step` (number of updates applied).
    pub step: u64,
    /// First moment `exp_avg`, same shape as the parameter.
    pub exp_avg: HostTensor,
    /// Second moment `exp_avg_sq`, same shape as the parameter.
    pub exp_avg_sq: HostTensor,
}

/// Adam with torch's arithmetic and state by parameter name.
#[derive(Debug, Clone)]
pub struct Adam {
    config: AdamConfig,
    state: BTreeMap<String, AdamParamState>,
}

struct AdamMapper<'a> {
    path: KeyPath,
    grads: &'a GradientsParams,
    /// Applied to every gradient first (the clip coefficient).
    grad_scale: f32,
    config: &'a AdamConfig,
    state: &'a mut BTreeMap<String, AdamParamState>,
}

impl ModuleMapper for AdamMapper<'_> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.enter(name, container_type);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.exit();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(grad) = self.grads.get::<D>(param.id) else {
            return param;
        };
        let key = self.path.key();
        let (id, tensor, mapper) = param.consume();
        let require_grad = tensor.is_require_grad();
        let autodiff = tensor.is_autodiff();
        let checkpointing = tensor.gradient_checkpointing_strategy();
        let p = tensor.inner();
        let shape = p.dims();
        let device = p.device();
        let n: usize = shape.iter().product();
        // The gradient keeps its layout for the flex step (which reads a transposed one in place).
        let g = grad.inner().to_device(&device);
        let c = self.config;
        let st = self.state.entry(key).or_insert_with(|| AdamParamState {
            step: 0,
            exp_avg: Tensor::zeros([n], &device),
            exp_avg_sq: Tensor::zeros([n], &device),
            shape: shape.to_vec(),
        });
        st.step += 1;
        let step = st.step as f64;
        let bias_correction1 = 1.0 - c.beta1.powf(step);
        let bias_correction2 = 1.0 - c.beta2.powf(step);
        let step_size = c.lr / bias_correction1;
        let bc2_sqrt = bias_correction2.sqrt();
        let consts = StepConsts {
            grad_scale: self.grad_scale,
            lerp_w: (1.0 - c.beta1) as f32,
            beta2: c.beta2 as f32,
            one_minus_beta2: (1.0 - c.beta2) as f32,
            bc2_sqrt: bc2_sqrt as f32,
            eps: c.eps as f32,
            neg_step_size: -step_size as f32,
        };
        let flat = p.reshape([n]);
        let updated = if crate::kernels::is_supported(&device, flat.dtype()) {
            host_step(flat, g, st, &consts)
        } else {
            tensor_step(flat, g.reshape([n]), st, &consts)
        };
        let mut updated: Tensor<D> = updated.reshape(shape);
        if autodiff {
            updated = Tensor::from_inner(updated);
            if let Some(s) = checkpointing {
                updated = updated.with_gradient_checkpointing_strategy(s);
            }
            if require_grad {
                updated = updated.require_grad();
            }
        }
        Param::from_mapped_value(id, updated, mapper)
    }
}

/// The step with burn tensor ops (any backend).
fn tensor_step(
    flat: Tensor<1>,
    g: Tensor<1>,
    st: &mut AdamParamState,
    c: &StepConsts,
) -> Tensor<1> {
    // grad.mul_(clip_coef) (clip_grad_norm_), exact for 1.
    let g = if c.grad_scale == 1.0 {
        g
    } else {
        g.mul_scalar(c.grad_scale)
    };
    // exp_avg.lerp_(grad, 1 - beta1): weight < 0.5 → self + weight·(end − self).
    st.exp_avg = torch_lerp(st.exp_avg.clone(), g.clone(), c.lerp_w);
    // exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2).
    st.exp_avg_sq =
        st.exp_avg_sq.clone().mul_scalar(c.beta2) + g.clone().mul_scalar(c.one_minus_beta2) * g;
    let denom = st
        .exp_avg_sq
        .clone()
        .sqrt()
        .div_scalar(c.bc2_sqrt)
        .add_scalar(c.eps);
    // param.addcdiv_(exp_avg, denom, value=-step_size): self + (value·t1)/t2.
    flat + st.exp_avg.clone().mul_scalar(c.neg_step_size) / denom
}

/// The whole step for one parameter in one pass over host memory, the parameter and the moments
/// updated in place (flex: [`crate::kernels::adam`]).
fn host_step<const D: usize>(
    flat: Tensor<1>,
    g: Tensor<D>,
    st: &mut AdamParamState,
    c: &StepConsts,
) -> Tensor<1> {
    let device = flat.device();
    let m = std::mem::replace(&mut st.exp_avg, Tensor::empty([0], &device));
    let v = std::mem::replace(&mut st.exp_avg_sq, Tensor::empty([0], &device));
    let (p, m, v) = crate::kernels::adam_step(flat, g, m, v, *c);
    st.exp_avg = m;
    st.exp_avg_sq = v;
    p
}

/// Every float parameter of `module` by name with its shape (initialises nothing).
pub fn param_shapes<M: Module>(module: &M) -> BTreeMap<String, Vec<usize>> {
    crate::model::load::param_infos(module)
        .into_iter()
        .map(|p| (p.name, p.shape))
        .collect()
}

impl Adam {
    /// A fresh optimizer (no state; torch creates it lazily at the first step).
    pub fn new(config: AdamConfig) -> Self {
        Self {
            config,
            state: BTreeMap::new(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Changes the learning rate (fine-tuning); the moments are kept.
    pub fn set_lr(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    /// One `optimizer.step()` on `module` with `grads` (already clipped): every parameter with a
    /// gradient is updated; parameters without one are left alone, as in torch.
    pub fn step<M: Module>(&mut self, module: M, grads: &GradientsParams) -> M {
        self.step_scaled(module, grads, 1.0)
    }

    /// [`Self::step`] with every gradient multiplied by `grad_scale` first, as
    /// `clip_grad_norm_` scales them in place, but inside the step's one pass.
    fn step_scaled<M: Module>(&mut self, module: M, grads: &GradientsParams, grad_scale: f32) -> M {
        let mut mapper = AdamMapper {
            path: KeyPath::default(),
            grads,
            grad_scale,
            config: &self.config,
            state: &mut self.state,
        };
        module.map(&mut mapper)
    }

    /// The Trainer's sequence after backward: clip to `max_grad_norm` (if set), then
    /// [`Self::step`]. Returns the updated module and the clip report (norm before clipping).
    pub fn clip_and_step<M: Module>(
        &mut self,
        module: M,
        grads: GradientsParams,
    ) -> Result<(M, ClipReport), OptimError> {
        let report = match self.config.max_grad_norm {
            Some(max) => clip_report(&module, &grads, max)?,
            None => ClipReport {
                total_norm: grad_norm(&module, &grads)?,
                clip_coef: 1.0,
            },
        };
        Ok((self.step_scaled(module, &grads, report.clip_coef), report))
    }

    /// The state by parameter name, as host tensors (for checkpoints).
    pub fn export_state(&self) -> Result<BTreeMap<String, AdamParamRecord>, OptimError> {
        self.state
            .iter()
            .map(|(k, s)| {
                Ok((
                    k.clone(),
                    AdamParamRecord {
                        step: s.step,
                        exp_avg: host(k, s.exp_avg.clone(), s.shape.clone())?,
                        exp_avg_sq: host(k, s.exp_avg_sq.clone(), s.shape.clone())?,
                    },
                ))
            })
            .collect()
    }

    /// Replaces the state with `records` (saved by [`Self::export_state`], or the original's
    /// `opt` state mapped to names), checked against `module`'s parameter names and shapes, on
    /// `device`. Parameters without a record start fresh (torch has no state for a parameter
    /// that never had a gradient); a record for an unknown parameter or of another shape is an
    /// error naming it, and nothing is replaced.
    pub fn import_state<M: Module>(
        &mut self,
        module: &M,
        records: BTreeMap<String, AdamParamRecord>,
        device: &Device,
    ) -> Result<(), OptimError> {
        let shapes = param_shapes(module);
        let mut state = BTreeMap::new();
        for (name, r) in records {
            let Some(expected) = shapes.get(&name) else {
                return Err(OptimError::UnknownParam { name });
            };
            for (field, t) in [("exp_avg", &r.exp_avg), ("exp_avg_sq", &r.exp_avg_sq)] {
                if &t.shape != expected || t.data.len() != expected.iter().product::<usize>() {
                    return Err(OptimError::Shape {
                        name: name.clone(),
                        field,
                        found: t.shape.clone(),
                        expected: expected.clone(),
                    });
                }
            }
            let n = r.exp_avg.data.len();
            let load = |t: HostTensor| Tensor::<1>::from_data(TensorData::new(t.data, [n]), device);
            state.insert(
                name,
                AdamParamState {
                    step: r.step,
                    exp_avg: load(r.exp_avg),
                    exp_avg_sq: load(r.exp_avg_sq),
                    shape: expected.clone(),
                },
            );
        }
        self.state = state;
        Ok(())
    }

    /// The names that have state.
    pub fn state_names(&self) -> impl Iterator<Item = &str> {
        self.state.keys().map(String::as_str)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;

    #[derive(Module, Debug)]
    struct Two {
        a: Param<Tensor<1>>,
        b: Param<Tensor<2>>,
    }

    fn two(device: &Device) -> Two {
        Two {
            a: Param::from_tensor(Tensor::from_floats([1.0, -2.0, 0.5], device)),
            b: Param::from_tensor(Tensor::from_floats([[0.25, 4.0]], device)),
        }
    }

    fn grads_of(m: &Two, ga: [f32; 3], gb: [f32; 2]) -> GradientsParams {
        let inner = m.a.val().device().inner();
        let mut g = GradientsParams::new();
        g.register(m.a.id, Tensor::<1>::from_floats(ga, &inner));
        g.register(m.b.id, Tensor::<2>::from_floats([gb], &inner));
        g
    }

    fn values(m: &Two) -> Vec<f32> {
        let mut v = m.a.val().into_data().try_into_vec_as::<f32>().unwrap();
        v.extend(m.b.val().into_data().try_into_vec_as::<f32>().unwrap());
        v
    }

    /// torch clips by the norm of all gradients together: grads (3, 0, 0) and (0, 4) have total
    /// norm 5, so both are scaled by 1/(5 + 1e-6) — burn's per-parameter clip would leave the
    /// first at norm 1 and the second at norm 1 instead.
    #[test]
    fn clip_is_global() {
        let dev = Device::flex().autodiff();
        let m = two(&dev);
        let mut g = grads_of(&m, [3.0, 0.0, 0.0], [0.0, 4.0]);
        let r = clip_grad_norm(&m, &mut g, 1.0).unwrap();
        assert_eq!(r.total_norm, 5.0);
        let coef = 1.0f32 / (5.0 + 1e-6);
        assert_eq!(r.clip_coef, coef);
        let named = named_grads(&m, &g).unwrap();
        assert_eq!(named["a"].data, vec![3.0 * coef, 0.0, 0.0]);
        assert_eq!(named["b"].data, vec![0.0, 4.0 * coef]);
        assert_eq!(named["b"].shape, vec![1, 2]);
        // Below the threshold nothing changes.
        let mut g = grads_of(&m, [0.3, 0.0, 0.0], [0.0, 0.4]);
        let r = clip_grad_norm(&m, &mut g, 1.0).unwrap();
        assert_eq!(r.clip_coef, 1.0);
        assert_eq!(named_grads(&m, &g).unwrap()["a"].data, vec![0.3, 0.0, 0.0]);
    }

    /// Step 1 of Adam is ≈ −lr·sign(g); parameters keep requiring gradients.
    #[test]
    fn first_step_is_lr_sign() {
        let dev = Device::flex().autodiff();
        let m = two(&dev);
        let before = values(&m);
        let mut adam = Adam::new(AdamConfig::default());
        let g = grads_of(&m, [0.5, -0.25, 1e-3], [2.0, -1.0]);
        let m = adam.step(m, &g);
        assert!(m.a.val().is_require_grad());
        let after = values(&m);
        let signs = [1.0f32, -1.0, 1.0, 1.0, -1.0];
        for i in 0..5 {
            let d = after[i] - before[i];
            // f32 rounding of p + Δ: ulp(4.0) = 4.8e-7.
            assert!(
                (d + 1e-4 * signs[i]).abs() < 1e-6,
                "element {i}: update {d}"
            );
        }
    }

    /// Two steps in one optimizer equal one step, export, import into a fresh one, one step.
    #[test]
    fn state_round_trip_is_exact() {
        let dev = Device::flex().autodiff();
        let (g1, g2) = (
            ([0.5, -0.25, 1e-3], [2.0, -1.0]),
            ([0.1, 0.2, -0.3], [-0.5, 0.05]),
        );
        let mut a = Adam::new(AdamConfig::default());
        let m = two(&dev);
        let g = grads_of(&m, g1.0, g1.1);
        let m = a.step(m, &g);
        let mut b = Adam::new(AdamConfig::default());
        b.import_state(&m, a.export_state().unwrap(), &dev).unwrap();
        let g = grads_of(&m, g2.0, g2.1);
        let ma = a.step(m.clone(), &g);
        let g = grads_of(&m, g2.0, g2.1);
        let mb = b.step(m, &g);
        assert_eq!(values(&ma), values(&mb));
        let st = b.export_state().unwrap();
        assert_eq!(st["a"].step, 2);
        assert_eq!(st["b"].exp_avg.shape, vec![1, 2]);
    }

    #[test]
    fn import_rejects_unknown_and_misshaped() {
        let dev = Device::flex().autodiff();
        let m = two(&dev);
        let rec = |shape: Vec<usize>| {
            let n = shape.iter().product();
            AdamParamRecord {
                step: 1,
                exp_avg: HostTensor {
                    shape: shape.clone(),
                    data: vec![0.0; n],
                },
                exp_avg_sq: HostTensor {
                    shape,
                    data: vec![0.0; n],
                },
            }
        };
        let mut adam = Adam::new(AdamConfig::default());
        let err = adam
            .import_state(&m, BTreeMap::from([("c".to_string(), rec(vec![3]))]), &dev)
            .unwrap_err();
        assert!(err.to_string().contains("`c`"), "{err}");
        let err = adam
            .import_state(&m, BTreeMap::from([("b".to_string(), rec(vec![2]))]), &dev)
            .unwrap_err();
        assert!(err.to_string().contains("b.exp_avg"), "{err}");
        assert_eq!(adam.state_names().count(), 0, "nothing replaced on error");
    }

    /// The one-pass host step is bit-identical to the tensor-op step, over several steps, both
    /// lerp branches, with and without a clip coefficient, and for a shared parameter (copied, the
    /// other holder's values left alone).
    #[test]
    fn host_step_equals_tensor_step_bit_for_bit() {
        let device = Device::flex();
        device.seed(8);
        let n = 4099;
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        for (lerp_w, grad_scale) in [(0.1f32, 1.0f32), (0.7, 1.0), (0.1, 0.37)] {
            let mut p = Tensor::<1>::random([n], normal, &device);
            let mut a = AdamParamState {
                step: 0,
                exp_avg: Tensor::zeros([n], &device),
                exp_avg_sq: Tensor::zeros([n], &device),
                shape: vec![n],
            };
            let mut b = a.clone();
            let mut q = p.clone();
            for step in 1..=3 {
                let g = Tensor::<1>::random([n], normal, &device).mul_scalar(0.01 * step as f32);
                let c = StepConsts {
                    grad_scale,
                    lerp_w,
                    beta2: 0.99,
                    one_minus_beta2: (1.0f64 - 0.99) as f32,
                    bc2_sqrt: (1.0 - 0.99f64.powi(step)).sqrt() as f32,
                    eps: 1e-8,
                    neg_step_size: (-1e-4 / (1.0 - 0.9f64.powi(step))) as f32,
                };
                let before = p.to_data();
                let kept = p.clone();
                p = host_step(p, g.clone(), &mut a, &c);
                assert_eq!(kept.to_data(), before, "a shared parameter is not written");
                q = tensor_step(q, g, &mut b, &c);
                assert_eq!(p.to_data(), q.to_data(), "params, step {step}");
                assert_eq!(a.exp_avg.to_data(), b.exp_avg.to_data(), "exp_avg");
                assert_eq!(a.exp_avg_sq.to_data(), b.exp_avg_sq.to_data(), "exp_avg_sq");
            }
        }
    }

    /// A transposed gradient (as matmul's backward leaves a Linear weight's; the flex step reads it
    /// in place) gives the same step as its contiguous copy.
    #[test]
    fn host_step_with_a_transposed_gradient_equals_the_tensor_step() {
        let device = Device::flex();
        device.seed(5);
        let (a, b) = (45, 33);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        let p = Tensor::<1>::random([a * b], normal, &device);
        let g = Tensor::<2>::random([b, a], normal, &device).transpose(); // [a, b], strides [1, a]
        let fresh = || AdamParamState {
            step: 0,
            exp_avg: Tensor::zeros([a * b], &device),
            exp_avg_sq: Tensor::zeros([a * b], &device),
            shape: vec![a, b],
        };
        let (mut s1, mut s2) = (fresh(), fresh());
        let c = StepConsts {
            grad_scale: 0.5,
            lerp_w: 0.1,
            beta2: 0.99,
            one_minus_beta2: (1.0f64 - 0.99) as f32,
            bc2_sqrt: (1.0 - 0.99f64).sqrt() as f32,
            eps: 1e-8,
            neg_step_size: -1e-3,
        };
        let host = host_step(p.clone(), g.clone(), &mut s1, &c);
        let ops = tensor_step(p, g.reshape([a * b]), &mut s2, &c);
        assert_eq!(host.to_data(), ops.to_data());
        assert_eq!(s1.exp_avg.to_data(), s2.exp_avg.to_data());
        assert_eq!(s1.exp_avg_sq.to_data(), s2.exp_avg_sq.to_data());
    }

    /// The f64 norm on flex and the tensor-op norm agree to f32 rounding.
    #[test]
    fn host_norm_matches_tensor_ops() {
        let device = Device::flex();
        device.seed(3);
        let t = Tensor::<2>::random(
            [37, 53],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let host = norm(t.clone()).into_scalar::<f32>();
        let ops = t.clone().square().sum().sqrt().into_scalar::<f32>();
        assert!((host - ops).abs() <= 2e-6 * ops, "{host} vs {ops}");
        // A transposed (non-contiguous) view gives the same norm.
        assert_eq!(norm(t.transpose()).into_scalar::<f32>(), host);
    }

    /// The fused lerp equals an f64 multiply-add rounded once, on both branches.
    #[test]
    fn lerp_is_fused() {
        let dev = Device::flex();
        let s = Tensor::<1>::from_floats([1.0, -3.0, 0.1], &dev);
        let e = Tensor::<1>::from_floats([2.0, 5.0, 0.7], &dev);
        for w in [0.202_18_f32, 0.75] {
            let got = torch_lerp(s.clone(), e.clone(), w)
                .into_data()
                .try_into_vec_as::<f32>()
                .unwrap();
            for (i, (a, b)) in [1.0f32, -3.0, 0.1]
                .iter()
                .zip([2.0f32, 5.0, 0.7])
                .enumerate()
            {
                let d = b - a;
                let want = if w < 0.5 {
                    (f64::from(*a) + f64::from(w) * f64::from(d)) as f32
                } else {
                    (f64::from(b) + f64::from(w - 1.0) * f64::from(d)) as f32
                };
                assert_eq!(got[i].to_bits(), want.to_bits(), "w={w} [{i}]");
            }
        }
    }
}
