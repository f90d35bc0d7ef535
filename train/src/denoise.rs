//! The UNet as the diffusion's [`Denoiser`], plain and with the text conditioning cached.
//!
//! Why a cache: a sampler calls the network 10–100 times with the same tokens (and, with
//! classifier-free guidance, the same zeroed tokens). The Perceiver + projection + mean part of
//! the forward pass depends on the tokens only, and on the tiny preset it is a sizeable part of a
//! forward pass (measurements: docs/benchmarks.md#history-the-model-on-the-cpu). [`CachingDenoiser`]
//! computes it once per distinct token tensor and reuses it — the
//! same operations on the same inputs, so the samples are bit-identical to the uncached ones.

use std::cell::RefCell;

use burn::tensor::{Int, Tensor};

use crate::diffusion::Denoiser;
use crate::model::{AvdcUnet, ShapeError};

impl Denoiser for AvdcUnet {
    type Error = ShapeError;

    fn predict_v(
        &self,
        x_t: Tensor<4>,
        t: Tensor<1, Int>,
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
    ) -> Result<Tensor<4>, ShapeError> {
        self.forward(x_t, x_cond, t, tokens)
    }
}

/// [`AvdcUnet`] as a [`Denoiser`] that remembers the text conditioning of the last token tensors
/// it saw (two entries: the conditional and the guidance-free tokens).
pub struct CachingDenoiser<'a> {
    model: &'a AvdcUnet,
    cache: RefCell<Vec<(Tensor<3>, Tensor<2>)>>,
}

impl<'a> CachingDenoiser<'a> {
    /// Entries kept: the conditional tokens and their zeroed copy.
    const ENTRIES: usize = 2;

    /// Wraps `model` with an empty cache.
    pub fn new(model: &'a AvdcUnet) -> Self {
        Self {
            model,
            cache: RefCell::new(Vec::new()),
        }
    }

    fn task(&self, tokens: Tensor<3>) -> Result<Tensor<2>, ShapeError> {
        let mut cache = self.cache.borrow_mut();
        for (seen, task) in cache.iter() {
            if seen.dims() == tokens.dims()
                && seen
                    .clone()
                    .equal(tokens.clone())
                    .all()
                    .into_scalar::<bool>()
            {
                return Ok(task.clone());
            }
        }
        let task = self.model.task_embedding(tokens.clone())?;
        if cache.len() == Self::ENTRIES {
            cache.remove(0);
        }
        cache.push((tokens, task.clone()));
        Ok(task)
    }
}

impl Denoiser for CachingDenoiser<'_> {
    type Error = ShapeError;

    fn predict_v(
        &self,
        x_t: Tensor<4>,
        t: Tensor<1, Int>,
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
    ) -> Result<Tensor<4>, ShapeError> {
        let [b, _, _] = tokens.dims();
        if b != x_t.dims()[0] {
            // Let the model's own check produce the error that names the tensor.
            return self.model.forward(x_t, x_cond, t, tokens);
        }
        let task = self.task(tokens)?;
        self.model.forward_with_task(x_t, x_cond, t, task)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, Distribution, TensorData};

    #[test]
    fn cached_text_gives_the_same_v_and_reuses_the_conditioning() {
        let preset =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/tiny-cpu.toml");
        let cfg = crate::trainer::RunConfig::load(&preset, &[]).expect("preset");
        let cfg = cfg.unet(cfg.text.token_width().expect("random encoder width"));
        let device = Device::flex();
        device.seed(4);
        let model = AvdcUnet::new(&cfg, &device, 1).expect("model");
        let [h, w] = cfg.image_size;
        let f = cfg.future_frames();
        let n = Distribution::Normal(0.0, 1.0);
        let x = Tensor::<4>::random([1, 3 * f, h, w], n, &device);
        let c = Tensor::<4>::random([1, 3, h, w], Distribution::Uniform(0.0, 1.0), &device);
        let tok = Tensor::<3>::random([1, 5, cfg.task_token_channels], n, &device);
        let t = Tensor::<1, Int>::from_data(TensorData::new(vec![40i64], [1]), &device);
        let cached = CachingDenoiser::new(&model);
        let plain = model
            .predict_v(x.clone(), t.clone(), c.clone(), tok.clone())
            .expect("v");
        for tokens in [tok.clone(), tok.clone().mul_scalar(0.0), tok.clone()] {
            let v = cached
                .predict_v(x.clone(), t.clone(), c.clone(), tokens.clone())
                .expect("v");
            let want = model
                .predict_v(x.clone(), t.clone(), c.clone(), tokens)
                .expect("v");
            assert_eq!(
                v.to_data(),
                want.to_data(),
                "bit-identical to the uncached forward"
            );
        }
        assert_eq!(
            cached.cache.borrow().len(),
            2,
            "conditional + zeroed tokens"
        );
        let v = cached.predict_v(x, t, c, tok).expect("v");
        assert_eq!(v.to_data(), plain.to_data());
        // A token tensor of the wrong width is refused by name.
        let bad = Tensor::<3>::zeros([1, 5, 7], &device);
        let err = cached.task(bad).expect_err("wrong width");
        assert!(err.to_string().contains("tokens"), "{err}");
    }
}
