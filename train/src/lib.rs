//! The AVDC video diffusion model in burn: UNet + Perceiver ([`model`]) and the Gaussian diffusion ([`diffusion`]).
#![deny(missing_docs)]

pub mod diffusion;
pub mod ema;
pub mod kernels;
pub mod model;
pub mod optim;
pub mod parallel;
pub mod quality;
pub mod report;
pub mod trainer;
