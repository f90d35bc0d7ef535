//! The AVDC video diffusion model in burn: UNet + Perceiver ([`model`]) and the Gaussian diffusion ([`diffusion`]).
#![deny(missing_docs)]

pub mod ablate;
pub mod bench;
pub mod checkpoint;
pub mod denoise;
pub mod device;
pub mod diffusion;
pub mod ema;
pub mod eval;
pub mod generate;
pub mod import;
pub mod kernels;
pub mod model;
pub mod optim;
pub mod parallel;
pub mod quality;
pub mod report;
pub mod sample;
pub mod trainer;
