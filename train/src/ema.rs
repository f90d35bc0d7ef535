//! The exponential moving average of the weights, exactly as `ema_pytorch` 0.2.3's `EMA` with AVDC's
//! settings (`EMA(diffusion_model, beta=0.999, update_every=10)`: update_after_step 100, inv_gamma 1,
//! power 2/3, min_value 0; `docs/reference.md#ema`).
//!
//! Why exact: inference and the milestone samples use the EMA weights, and AVDC's warm-up is long
//! (the decay reaches 0.999 only at step 31,731, half of a Meta-World run), so a port that used a
//! plain constant-decay EMA would sample from different weights for most of training. The rules:
//!
//! - the EMA keeps its own counter `n`, incremented by every `update()`; work happens only when the
//!   counter *before* the increment is a multiple of `update_every`;
//! - while `n ≤ update_after_step` it copies the online weights;
//! - the first update after that copies once more (`initted`), then lerps (`copy_then_lerp`);
//! - the lerp weight is `1 − decay` with `decay = clamp(1 − (1 + e/inv_gamma)^−power, min_value,
//!   beta)`, `e = n_after − update_after_step − 1`, and `decay = 0` when `e ≤ 0`;
//! - `ema.lerp_(online, w)` runs with `w` cast to f32: `ema + w·(online − ema)` when `|w| < 0.5`,
//!   else `online − (online − ema)·(1 − w)`, each as one fused multiply-add like torch's
//!   vectorised lerp kernel ([`torch_lerp`]; without the fusion the golden EMA drifts by 1 ulp
//!   per update, 9.5e-7 after 250 steps; with it the match is bit-exact).
//!
//! It works on any burn [`Module`] (the UNet, or a test module): parameters are paired by their
//! module path, so the online and EMA copies must be the same module type.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

use crate::optim::{param_shapes, torch_lerp};

/// The `ema_pytorch.EMA` settings (AVDC's are the defaults).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmaConfig {
    /// Maximum decay `beta` (0.999).
    pub beta: f64,
    /// Work only every this many `update()` calls (10).
    pub update_every: u64,
    /// Copy instead of averaging while the counter is at most this (100).
    pub update_after_step: u64,
    /// `inv_gamma` of the warm-up (1).
    pub inv_gamma: f64,
    /// `power` of the warm-up (2/3).
    pub power: f64,
    /// Minimum decay (0).
    pub min_value: f64,
}

impl Default for EmaConfig {
    fn default() -> Self {
        Self {
            beta: 0.999,
            update_every: 10,
            update_after_step: 100,
            inv_gamma: 1.0,
            power: 2.0 / 3.0,
            min_value: 0.0,
        }
    }
}

/// What one `update()` call did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EmaAction {
    /// Counter not a multiple of `update_every`: nothing.
    Skip,
    /// Warm-up: EMA := online.
    Copy,
    /// First update after warm-up: copy, then lerp (the result equals online).
    CopyThenLerp,
    /// EMA := lerp(EMA, online, 1 − decay).
    Lerp,
}

/// The schedule of one `update()` call ([`EmaConfig::plan`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmaUpdate {
    /// The counter before the call.
    pub counter_before: u64,
    /// What the call does.
    pub action: EmaAction,
    /// `get_current_decay()` at the counter after the increment (meaningful for lerps).
    pub decay: f64,
    /// The f32 lerp weight `1 − decay` torch uses.
    pub lerp_weight: f32,
}

/// The EMA's own state (what `ema_pytorch` keeps as the buffers `step` and `initted`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct EmaState {
    /// The update counter (`step`).
    pub step: u64,
    /// Whether the post-warm-up initial copy happened (`initted`).
    pub initted: bool,
}

impl EmaConfig {
    /// `get_current_decay()` once the counter is `step_after` (after its increment).
    pub fn decay_at(&self, step_after: u64) -> f64 {
        let epoch = step_after as f64 - self.update_after_step as f64 - 1.0;
        if epoch <= 0.0 {
            return 0.0;
        }
        let value = 1.0 - (1.0 + epoch / self.inv_gamma).powf(-self.power);
        value.clamp(self.min_value, self.beta)
    }

    /// What `update()` does from `state` (pure; [`Ema::update`] applies it).
    pub fn plan(&self, state: EmaState) -> EmaUpdate {
        let n = state.step;
        let decay = self.decay_at(n + 1);
        let action = if self.update_every == 0 || !n.is_multiple_of(self.update_every) {
            EmaAction::Skip
        } else if n <= self.update_after_step {
            EmaAction::Copy
        } else if !state.initted {
            EmaAction::CopyThenLerp
        } else {
            EmaAction::Lerp
        };
        EmaUpdate {
            counter_before: n,
            action,
            decay,
            lerp_weight: (1.0 - decay) as f32,
        }
    }
}

/// The online and EMA modules do not have the same parameters.
#[derive(Debug, thiserror::Error)]
pub enum EmaError {
    /// A parameter exists in one module only, or has another shape.
    #[error("EMA and online models differ at parameter `{name}`: EMA {ema:?}, online {online:?}")]
    Mismatch {
        /// Parameter name.
        name: String,
        /// Its shape in the EMA copy (`None`: absent).
        ema: Option<Vec<usize>>,
        /// Its shape in the online model (`None`: absent).
        online: Option<Vec<usize>>,
    },
}

/// An EMA copy of a module (`ema.ema_model`) with its counter.
#[derive(Debug, Clone)]
pub struct Ema<M: Module> {
    config: EmaConfig,
    state: EmaState,
    model: M,
}

struct Collect {
    out: Vec<Tensor<1>>,
}

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.out.push(param.val().inner().flatten::<1>(0, D - 1));
    }
}

struct LerpMapper {
    online: std::vec::IntoIter<Tensor<1>>,
    weight: f32,
}

impl ModuleMapper for LerpMapper {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        // Structure was checked by `Ema::check`; the iterators run in the same module order.
        let Some(online) = self.online.next() else {
            return param;
        };
        let w = self.weight;
        param.map(|ema| {
            let shape = ema.dims();
            let e = ema.inner().flatten::<1>(0, D - 1);
            torch_lerp(e, online, w).reshape(shape)
        })
    }
}

impl<M: Module> Ema<M> {
    /// `EMA(model)`: the EMA copy starts as the online weights (a copy without autodiff), counter 0.
    pub fn new(online: &M, config: EmaConfig) -> Self {
        Self {
            config,
            state: EmaState::default(),
            model: online.valid(),
        }
    }

    /// Rebuilds an EMA from saved parts (resume): the EMA weights and its state.
    pub fn from_parts(model: M, state: EmaState, config: EmaConfig) -> Self {
        Self {
            config,
            state,
            model,
        }
    }

    /// The settings.
    pub fn config(&self) -> &EmaConfig {
        &self.config
    }

    /// The counter and `initted` flag (to save with the EMA weights).
    pub fn state(&self) -> EmaState {
        self.state
    }

    /// The EMA weights (`ema.ema_model`), for sampling and saving.
    pub fn model(&self) -> &M {
        &self.model
    }

    /// The EMA weights by value.
    pub fn into_model(self) -> M {
        self.model
    }

    /// `get_current_decay()` at the present counter.
    pub fn current_decay(&self) -> f64 {
        self.config.decay_at(self.state.step)
    }

    fn check(&self, online: &M) -> Result<(), EmaError> {
        let a = param_shapes(&self.model);
        let b = param_shapes(online);
        for name in a.keys().chain(b.keys()) {
            let (ea, ob) = (a.get(name), b.get(name));
            if ea != ob {
                return Err(EmaError::Mismatch {
                    name: name.clone(),
                    ema: ea.cloned(),
                    online: ob.cloned(),
                });
            }
        }
        Ok(())
    }

    fn copy_from(&mut self, online: &M) {
        self.model = online.valid();
    }

    fn lerp_from(&mut self, online: &M, weight: f32) {
        let mut c = Collect { out: Vec::new() };
        online.visit(&mut c);
        let mut mapper = LerpMapper {
            online: c.out.into_iter(),
            weight,
        };
        self.model = self.model.clone().map(&mut mapper);
    }

    /// `ema.update()` after an optimizer step of `online` (same module type). Returns what it did.
    pub fn update(&mut self, online: &M) -> Result<EmaUpdate, EmaError> {
        let plan = self.config.plan(self.state);
        if plan.action != EmaAction::Skip {
            self.check(online)?;
        }
        self.state.step += 1;
        match plan.action {
            EmaAction::Skip => {}
            EmaAction::Copy => self.copy_from(online),
            EmaAction::CopyThenLerp => {
                self.copy_from(online);
                self.state.initted = true;
                self.lerp_from(online, plan.lerp_weight);
            }
            EmaAction::Lerp => self.lerp_from(online, plan.lerp_weight),
        }
        Ok(plan)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[derive(Module, Debug)]
    struct One {
        w: Param<Tensor<2>>,
    }

    /// Parameters that differ in shape are a typed error naming the parameter.
    #[test]
    fn mismatch_is_an_error() {
        let dev = Device::flex();
        let a = One {
            w: Param::from_tensor(Tensor::zeros([4, 5], &dev)),
        };
        let b = One {
            w: Param::from_tensor(Tensor::zeros([2, 2], &dev)),
        };
        let mut ema = Ema::new(&a, EmaConfig::default());
        let err = ema.update(&b).unwrap_err();
        assert!(err.to_string().contains("`w`"), "{err}");
    }

    /// Counter bookkeeping: skips do not touch the weights; copies track the online model.
    #[test]
    fn warm_up_copies_and_skips() {
        let dev = Device::flex();
        let mk = |v: f32| One {
            w: Param::from_tensor(Tensor::full([2, 2], v, &dev)),
        };
        let mut ema = Ema::new(&mk(0.0), EmaConfig::default());
        assert_eq!(ema.update(&mk(1.0)).unwrap().action, EmaAction::Copy);
        assert_eq!(ema.update(&mk(2.0)).unwrap().action, EmaAction::Skip);
        let v = ema
            .model()
            .w
            .val()
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        assert_eq!(v, vec![1.0; 4]);
        assert_eq!(
            ema.state(),
            EmaState {
                step: 2,
                initted: false
            }
        );
    }
}
