//! The UNet as the diffusion's [`Denoiser`].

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
