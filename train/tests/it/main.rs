//! The integration tests of `avdc-train` as one test binary: each module below was a binary of its own, and
//! one binary links the crate and its dependencies once instead of once per file (the cold test build).

mod config_versions;
mod diffusion_fixtures;
mod eval_metrics;
mod golden_diffusion_sampling;
mod golden_diffusion_schedule;
mod golden_ema;
mod golden_unet_ddim;
mod golden_unet_forward;
mod golden_unet_train_step;
mod run_config;
mod test_device;
mod threads;
mod unet_fixture;
mod unet_presets;
