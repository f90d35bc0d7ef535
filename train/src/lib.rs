//! The AVDC video diffusion model in burn: UNet + Perceiver ([`model`]) and the Gaussian diffusion ([`diffusion`]).
#![deny(missing_docs)]

pub mod diffusion;
pub mod model;
