//! The text-conditioned video UNet of AVDC (guided-diffusion `UNetModel` with `dims=3`) and its Perceiver.
