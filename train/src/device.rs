//! `--device`: which burn backend runs the model, chosen at run time (burn 0.22's `Device`).
//!
//! `cpu` (alias `flex`) is burn's pure-Rust `flex` CPU backend, the default: much faster per training step
//! than `ndarray` on this model's building blocks (`docs/benchmarks.md#history-the-model-on-the-cpu`). GPU backends
//! exist only when the crate was built with
//! the matching cargo feature (`vulkan`, `wgpu`, `cuda`); asking for one that was not compiled in is an error
//! that says which feature to build with.

use burn::tensor::Device;

/// A `--device` value that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// Unknown name.
    #[error("unknown --device {0:?} (expected cpu, flex, vulkan, wgpu, cuda or cuda:N)")]
    Unknown(String),
    /// Known, but this binary was built without it.
    #[error(
        "--device {name}: this build has no {name} backend; rebuild with `--features {feature}`"
    )]
    NotBuilt {
        /// The device asked for.
        name: String,
        /// The cargo feature that adds it.
        feature: &'static str,
    },
}

/// Parses `--device` into a burn device (without autodiff; the trainer adds it).
pub fn parse_device(name: &str) -> Result<Device, DeviceError> {
    let lower = name.trim().to_ascii_lowercase();
    match lower.as_str() {
        "cpu" | "flex" => Ok(Device::flex()),
        "vulkan" => {
            #[cfg(feature = "vulkan")]
            {
                Ok(Device::vulkan(burn::tensor::DeviceKind::default()))
            }
            #[cfg(not(feature = "vulkan"))]
            {
                Err(DeviceError::NotBuilt {
                    name: lower,
                    feature: "vulkan",
                })
            }
        }
        "wgpu" => {
            #[cfg(feature = "wgpu")]
            {
                Ok(Device::wgpu(burn::tensor::DeviceKind::default()))
            }
            #[cfg(not(feature = "wgpu"))]
            {
                Err(DeviceError::NotBuilt {
                    name: lower,
                    feature: "wgpu",
                })
            }
        }
        s if s == "cuda" || s.starts_with("cuda:") => {
            #[cfg(feature = "cuda")]
            {
                let index: usize = s
                    .strip_prefix("cuda:")
                    .map(|i| {
                        i.parse()
                            .map_err(|_| DeviceError::Unknown(name.to_string()))
                    })
                    .transpose()?
                    .unwrap_or(0);
                Ok(Device::cuda(index))
            }
            #[cfg(not(feature = "cuda"))]
            {
                Err(DeviceError::NotBuilt {
                    name: lower,
                    feature: "cuda",
                })
            }
        }
        _ => Err(DeviceError::Unknown(name.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_parses_and_unknown_is_named() {
        assert!(parse_device("cpu").is_ok());
        assert!(parse_device("FLEX").is_ok());
        let e = parse_device("tpu").unwrap_err().to_string();
        assert!(e.contains("tpu"), "{e}");
        #[cfg(not(feature = "vulkan"))]
        assert!(
            parse_device("vulkan")
                .unwrap_err()
                .to_string()
                .contains("--features vulkan")
        );
    }
}
