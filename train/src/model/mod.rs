//! The text-conditioned video UNet of AVDC (guided-diffusion `UNetModel` with `dims=3`) and its
//! Perceiver text path, in burn, with the original's module structure and parameter names.
//!
//! Why this shape: parity with the released PyTorch checkpoints is the point of the port, so the
//! burn module tree mirrors the original state dict exactly (`input_blocks.1.0.in_layers.2.
//! temporal_conv.weight` is `unet.input_blocks[1][0].in_layers.2.temporal_conv.weight` here), every
//! tensor keeps PyTorch's layout, and loading/exporting weights is a strict name lookup ([`load`]).
//! The code is backend-agnostic (burn 0.22 chooses the backend at run time through `Device`).
//!
//! Reading order: [`config`] (presets) → [`init`] → [`layers`] → [`conv`] (factorized conv) →
//! [`resblock`] → [`attention`] → [`perceiver`] → [`unet`] → [`wrapper`] (the video-in/video-out
//! network the diffusion calls) → [`load`] / [`describe`](mod@describe).

pub mod attention;
pub mod config;
pub mod conv;
pub mod describe;
pub mod init;
pub mod layers;
pub mod load;
pub mod perceiver;
pub mod resblock;
pub mod unet;
pub mod wrapper;

pub use config::{Conditioning, ConfigError, PerceiverConfig, UnetConfig};
pub use describe::{ModelDescription, ModuleNode, describe, describe_model};
pub use load::{
    HostTensor, ParamInfo, WeightsError, export_grads, export_tensors, load_safetensors,
    load_tensors, param_infos, save_safetensors,
};
pub use unet::{Trace, UNetModel};
pub use wrapper::{AvdcUnet, ShapeError};

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

impl AvdcUnet {
    /// Loads the UNet's weights from `tensors[prefix + key]` (strict; see [`load::load_tensors`]).
    /// `prefix` is `""` for a bare state dict, `"model.unet."` / `"ema_model.model.unet."` for
    /// AVDC checkpoint dictionaries.
    pub fn load_tensors(
        mut self,
        tensors: HashMap<String, HostTensor>,
        prefix: &str,
    ) -> Result<Self, WeightsError> {
        self.unet = load::load_tensors(self.unet, tensors, prefix)?;
        Ok(self)
    }

    /// Loads the UNet's weights from a safetensors file (strict; see [`load::load_safetensors`]).
    pub fn load_safetensors(mut self, path: &Path, prefix: &str) -> Result<Self, WeightsError> {
        self.unet = load::load_safetensors(self.unet, path, prefix)?;
        Ok(self)
    }

    /// The UNet's parameters by state-dict key (no prefix), as f32 host tensors.
    pub fn export_tensors(&self) -> Result<BTreeMap<String, HostTensor>, WeightsError> {
        load::export_tensors(&self.unet)
    }

    /// Writes the UNet's parameters to a safetensors file atomically, keys prefixed by `prefix`.
    pub fn save_safetensors(&self, path: &Path, prefix: &str) -> Result<(), WeightsError> {
        save_safetensors(&self.export_tensors()?, prefix, path)
    }

    /// The UNet's parameter keys and shapes, in module order (initialises nothing).
    pub fn param_infos(&self) -> Vec<ParamInfo> {
        param_infos(&self.unet)
    }
}
