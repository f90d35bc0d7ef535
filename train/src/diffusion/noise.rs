//! Where the diffusion's randomness comes from: a seeded, serialisable generator, or stored draws.
//!
//! Why not the backend's RNG: AVDC draws with `torch.randn` on the device, which no port can
//! reproduce. What matters for us is (1) that the golden tests can feed the exact draws the
//! original made (they are stored next to each fixture), and (2) that a training run is exactly
//! reproducible and resumable on any backend. So every draw goes through [`NoiseSource`]: the
//! fixtures' [`StoredNoise`], or [`DiffusionRng`], a ChaCha8 stream generated on the host whose whole
//! state is `(seed, word position)` ([`RngState`]), so a checkpoint can save and restore it.

use burn::tensor::{Device, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};

/// A source of standard-normal tensors for the sampling loops.
pub trait NoiseSource {
    /// The next draw of N(0, 1) values with `shape`, on `device`.
    fn normal(&mut self, shape: [usize; 4], device: &Device) -> Result<Tensor<4>, NoiseError>;
}

/// A stored draw could not be served.
#[derive(Debug, thiserror::Error)]
pub enum NoiseError {
    /// More draws were requested than were stored.
    #[error("stored noise exhausted: draw #{index} requested, only {available} stored")]
    Exhausted {
        /// Zero-based index of the draw that was requested.
        index: usize,
        /// How many draws the source holds.
        available: usize,
    },
    /// The CFG keep mask has a different length than the batch.
    #[error("CFG keep mask has {found} flags for a batch of {batch}")]
    MaskLength {
        /// Flags given.
        found: usize,
        /// Batch size of the tokens.
        batch: usize,
    },
    /// A stored draw has a different shape than the one requested.
    #[error("stored noise draw #{index} has shape {found:?}, the sampler needs {expected:?}")]
    Shape {
        /// Zero-based index of the draw.
        index: usize,
        /// The stored shape.
        found: Vec<usize>,
        /// The requested shape.
        expected: Vec<usize>,
    },
}

/// Pre-recorded draws, served in order (the golden fixtures' `init_noise`, `step_noise[i]`, …).
#[derive(Debug, Clone)]
pub struct StoredNoise {
    draws: Vec<Tensor<4>>,
    next: usize,
}

impl StoredNoise {
    /// Serves `draws` in order; asking for more is an error.
    pub fn new(draws: Vec<Tensor<4>>) -> Self {
        Self { draws, next: 0 }
    }

    /// How many draws have been served.
    pub fn used(&self) -> usize {
        self.next
    }
}

impl NoiseSource for StoredNoise {
    fn normal(&mut self, shape: [usize; 4], device: &Device) -> Result<Tensor<4>, NoiseError> {
        let index = self.next;
        let draw = self.draws.get(index).ok_or(NoiseError::Exhausted {
            index,
            available: self.draws.len(),
        })?;
        if draw.dims() != shape {
            return Err(NoiseError::Shape {
                index,
                found: draw.dims().to_vec(),
                expected: shape.to_vec(),
            });
        }
        self.next += 1;
        Ok(draw.clone().to_device(device))
    }
}

/// The full state of a [`DiffusionRng`]: restoring it continues the exact same stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RngState {
    /// The seed it was created from.
    pub seed: u64,
    /// How many 32-bit words of the ChaCha8 stream have been consumed.
    pub word_pos: u128,
}

/// The training and sampling RNG: timesteps, Gaussian noise and CFG-drop masks from one seeded
/// ChaCha8 stream, generated on the host (identical on every backend).
#[derive(Debug, Clone)]
pub struct DiffusionRng {
    seed: u64,
    rng: ChaCha8Rng,
}

impl DiffusionRng {
    /// A fresh stream from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Continues the stream saved by [`Self::state`].
    pub fn from_state(state: RngState) -> Self {
        let mut rng = Self::new(state.seed);
        rng.rng.set_word_pos(state.word_pos);
        rng
    }

    /// The state to save in a checkpoint.
    pub fn state(&self) -> RngState {
        RngState {
            seed: self.seed,
            word_pos: self.rng.get_word_pos(),
        }
    }

    /// A uniform value in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// `n` N(0, 1) values (Box–Muller on pairs of 53-bit uniforms; an odd `n` discards the spare, so
    /// the stream position alone is the state).
    pub fn normal_vec(&mut self, n: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(n + 1);
        while out.len() < n {
            let u1 = 1.0 - self.uniform(); // (0, 1]: ln is finite
            let u2 = self.uniform();
            let r = (-2.0 * u1.ln()).sqrt();
            let (s, c) = (2.0 * std::f64::consts::PI * u2).sin_cos();
            out.push((r * c) as f32);
            out.push((r * s) as f32);
        }
        out.truncate(n);
        out
    }

    /// `batch` timesteps drawn uniformly from {0, …, timesteps−1} (`torch.randint(0, T, (b,))`).
    pub fn timesteps(&mut self, batch: usize, timesteps: usize) -> Vec<usize> {
        (0..batch)
            .map(|_| {
                ((self.uniform() * timesteps as f64) as usize).min(timesteps.saturating_sub(1))
            })
            .collect()
    }

    /// The classifier-free-guidance keep mask: per sample, `true` (keep the text) when a uniform
    /// draw exceeds `drop_prob` — the original's `torch.rand(b, 1, 1) > cond_drop_chance`.
    pub fn cfg_keep_mask(&mut self, batch: usize, drop_prob: f64) -> Vec<bool> {
        (0..batch).map(|_| self.uniform() > drop_prob).collect()
    }
}

impl NoiseSource for DiffusionRng {
    fn normal(&mut self, shape: [usize; 4], device: &Device) -> Result<Tensor<4>, NoiseError> {
        let n = shape.iter().product();
        Ok(Tensor::from_data(
            TensorData::new(self.normal_vec(n), shape),
            device,
        ))
    }
}

/// Zeroes the whole token embedding of every sample whose `keep` flag is false (the original
/// multiplies `[B, L, D]` by a `[B, 1, 1]` 0/1 mask, goal_diffusion.py:874-876).
/// `tokens`: `[B, L, D]`; `keep`: `B` flags. Returns `[B, L, D]`.
pub fn apply_cfg_drop(tokens: Tensor<3>, keep: &[bool]) -> Result<Tensor<3>, NoiseError> {
    let [b, _, _] = tokens.dims();
    if keep.len() != b {
        return Err(NoiseError::MaskLength {
            found: keep.len(),
            batch: b,
        });
    }
    let mask: Vec<f32> = keep.iter().map(|k| if *k { 1.0 } else { 0.0 }).collect();
    let mask = Tensor::<3>::from_data(TensorData::new(mask, [b, 1, 1]), &tokens.device());
    Ok(tokens * mask)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Restoring the saved state continues the stream exactly (exact resume).
    #[test]
    fn rng_state_resumes_exactly() {
        let mut a = DiffusionRng::new(7);
        let _ = a.normal_vec(5); // odd count: the spare is discarded
        let _ = a.timesteps(3, 100);
        let saved = a.state();
        let want = (
            a.normal_vec(9),
            a.timesteps(4, 100),
            a.cfg_keep_mask(6, 0.1),
        );
        let mut b = DiffusionRng::from_state(saved);
        assert_eq!(
            (
                b.normal_vec(9),
                b.timesteps(4, 100),
                b.cfg_keep_mask(6, 0.1)
            ),
            want
        );
        assert_eq!(a.state(), b.state());
    }

    /// Distribution sanity on a fixed seed: N(0, 1) moments, t in 0..T, drop rate ≈ 0.1.
    #[test]
    fn rng_distributions() {
        let mut r = DiffusionRng::new(1234);
        let n = 100_000;
        let z = r.normal_vec(n);
        let mean = z.iter().map(|v| f64::from(*v)).sum::<f64>() / n as f64;
        let var = z
            .iter()
            .map(|v| (f64::from(*v) - mean).powi(2))
            .sum::<f64>()
            / n as f64;
        assert!(
            mean.abs() < 0.02 && (var - 1.0).abs() < 0.02,
            "mean {mean}, var {var}"
        );
        let t = r.timesteps(n, 100);
        assert!(t.iter().all(|&v| v < 100));
        assert!(t.contains(&0) && t.contains(&99));
        let dropped = r.cfg_keep_mask(n, 0.1).iter().filter(|k| !**k).count();
        let rate = dropped as f64 / n as f64;
        assert!((rate - 0.1).abs() < 0.01, "drop rate {rate}");
    }

    #[test]
    fn stored_noise_and_mask_errors() {
        let dev = Device::flex();
        let mut s = StoredNoise::new(vec![Tensor::zeros([1, 3, 2, 2], &dev)]);
        assert!(matches!(
            s.normal([1, 3, 2, 3], &dev),
            Err(NoiseError::Shape { index: 0, .. })
        ));
        assert!(s.normal([1, 3, 2, 2], &dev).is_ok());
        assert!(matches!(
            s.normal([1, 3, 2, 2], &dev),
            Err(NoiseError::Exhausted {
                index: 1,
                available: 1
            })
        ));
        let tokens = Tensor::<3>::ones([2, 3, 4], &dev);
        assert!(apply_cfg_drop(tokens.clone(), &[true]).is_err());
        let out = apply_cfg_drop(tokens, &[true, false]).unwrap();
        let v = out.into_data().try_into_vec_as::<f32>().unwrap();
        assert!(v[..12].iter().all(|x| *x == 1.0) && v[12..].iter().all(|x| *x == 0.0));
    }
}
