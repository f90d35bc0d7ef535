//! Parameter initialisation: PyTorch's default distributions, drawn from a per-tensor stream.
//!
//! Why a stream per tensor name: burn parameters are initialised lazily (on first use), so drawing
//! from one device-wide RNG would make the weights depend on the order in which the parameters are
//! first touched (a forward pass, an export, an optimiser). Seeding every tensor from
//! `(seed, state-dict name)` makes the init a pure function of the seed, identical on every backend
//! (CPU and GPU draw the same numbers on the host), and leaves untouched parameters unallocated: a
//! model built only to count parameters or to be overwritten by a checkpoint costs nothing.
//!
//! The distributions are PyTorch's defaults for the layers AVDC uses (the original keeps them; there
//! is no zero-init anywhere):
//! - `nn.Conv1d/2d` and `nn.Linear` weights: `kaiming_uniform_(a=√5)` = U(±1/√fan_in), bias
//!   U(±1/√fan_in) with fan_in = c_in·k…;
//! - `nn.GroupNorm` / `nn.LayerNorm`: weight 1, bias 0; imagen's `LayerNorm.g`: 1;
//! - Perceiver `latents` (`torch.randn`) and `pos_emb` (`nn.Embedding`): N(0, 1);
//!   `q_scale`/`k_scale`: 1;
//! - the factorized conv's temporal Conv1d: dirac (identity) weight and zero bias (nn.py:30-87).
//!
//! The random *values* cannot equal PyTorch's (different generator); the distributions do.

use burn::module::{Param, ParamId};
use burn::tensor::{Device, Tensor, TensorData};

/// How one tensor is filled.
#[derive(Debug, Clone, Copy)]
enum Fill {
    /// U(−bound, bound).
    Uniform(f32),
    /// N(0, 1).
    Normal,
    /// Every element equal to the value.
    Constant(f32),
    /// Conv1d dirac `[c, c, k]`: weight[i, i, k/2] = 1, everything else 0.
    Dirac,
}

/// Creates the model's parameters: lazily, on one device, from one seed.
#[derive(Debug, Clone)]
pub struct ParamInit {
    device: Device,
    seed: u64,
}

impl ParamInit {
    /// Parameters will live on `device`; their values derive from `seed` and their names.
    pub fn new(device: &Device, seed: u64) -> Self {
        Self {
            device: device.clone(),
            seed,
        }
    }

    /// The device the parameters are created on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// U(±1/√fan_in): PyTorch's default for Conv/Linear weights and biases.
    pub(crate) fn fan_in_uniform<const D: usize>(
        &self,
        name: &str,
        shape: [usize; D],
        fan_in: usize,
    ) -> Param<Tensor<D>> {
        let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
        self.param(name, shape, Fill::Uniform(bound as f32))
    }

    /// N(0, 1) (`torch.randn`, `nn.Embedding`).
    pub(crate) fn normal<const D: usize>(&self, name: &str, shape: [usize; D]) -> Param<Tensor<D>> {
        self.param(name, shape, Fill::Normal)
    }

    /// A constant tensor (norm gains 1, biases 0).
    pub(crate) fn constant<const D: usize>(
        &self,
        name: &str,
        shape: [usize; D],
        value: f32,
    ) -> Param<Tensor<D>> {
        self.param(name, shape, Fill::Constant(value))
    }

    /// The identity Conv1d weight `[c, c, k]` (`nn.init.dirac_`).
    pub(crate) fn dirac(&self, name: &str, channels: usize, kernel: usize) -> Param<Tensor<3>> {
        self.param(name, [channels, channels, kernel], Fill::Dirac)
    }

    fn param<const D: usize>(&self, name: &str, shape: [usize; D], fill: Fill) -> Param<Tensor<D>> {
        let stream = self.seed ^ fnv1a(name.as_bytes());
        Param::uninitialized(
            ParamId::new(),
            move |device: &Device, require_grad: bool| {
                // Weights live for the whole run: let GPU backends place them outside the
                // transient memory pool (as burn-nn's initializers do).
                device.memory_persistent_allocations((), |_| {
                    let values = fill_values(&shape, fill, stream);
                    let tensor = Tensor::<D>::from_data(TensorData::new(values, shape), device);
                    if require_grad {
                        tensor.require_grad()
                    } else {
                        tensor
                    }
                })
            },
            self.device.clone(),
            true,
            shape.into(),
        )
    }
}

fn fill_values(shape: &[usize], fill: Fill, stream: u64) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let mut rng = SplitMix64(stream);
    match fill {
        Fill::Uniform(bound) => (0..n).map(|_| (2.0 * rng.unit() - 1.0) * bound).collect(),
        Fill::Normal => {
            let mut out = Vec::with_capacity(n);
            while out.len() < n {
                // Box-Muller: two independent N(0,1) from two uniforms in (0, 1].
                let u1 = 1.0 - rng.unit_f64();
                let u2 = rng.unit_f64();
                let r = (-2.0 * u1.ln()).sqrt();
                let theta = std::f64::consts::TAU * u2;
                out.push((r * theta.cos()) as f32);
                if out.len() < n {
                    out.push((r * theta.sin()) as f32);
                }
            }
            out
        }
        Fill::Constant(v) => vec![v; n],
        Fill::Dirac => {
            let mut out = vec![0.0; n];
            if let [c_out, c_in, k] = *shape {
                for i in 0..c_out.min(c_in) {
                    out[(i * c_in + i) * k + k / 2] = 1.0;
                }
            }
            out
        }
    }
}

/// 64-bit FNV-1a: a stable (cross-platform, cross-version) hash of a tensor name.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, fast, statistically fine for weight init.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 24 random bits (exactly representable in f32).
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [0, 1) with 53 random bits.
    fn unit_f64(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dirac_is_identity_at_the_centre_tap() {
        let v = fill_values(&[2, 2, 3], Fill::Dirac, 0);
        assert_eq!(v, vec![0., 1., 0., 0., 0., 0., 0., 0., 0., 0., 1., 0.]);
    }

    #[test]
    fn uniform_stays_in_bounds_and_normal_has_unit_variance() {
        let u = fill_values(&[10_000], Fill::Uniform(0.25), 7);
        assert!(u.iter().all(|x| x.abs() <= 0.25));
        let mean_abs: f32 = u.iter().map(|x| x.abs()).sum::<f32>() / u.len() as f32;
        assert!(
            (mean_abs - 0.125).abs() < 0.005,
            "E|U(±b)| = b/2, got {mean_abs}"
        );
        let n = fill_values(&[10_001], Fill::Normal, 9);
        assert_eq!(n.len(), 10_001);
        let mean = n.iter().sum::<f32>() / n.len() as f32;
        let var = n.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n.len() as f32;
        assert!(
            mean.abs() < 0.05 && (var - 1.0).abs() < 0.05,
            "mean {mean} var {var}"
        );
    }

    #[test]
    fn streams_depend_on_the_name_not_on_the_order() {
        let a = fill_values(&[4], Fill::Normal, 1 ^ fnv1a(b"a.weight"));
        let b = fill_values(&[4], Fill::Normal, 1 ^ fnv1a(b"b.weight"));
        assert_ne!(a, b);
        assert_eq!(a, fill_values(&[4], Fill::Normal, 1 ^ fnv1a(b"a.weight")));
    }
}
