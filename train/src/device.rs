//! `--device` and `--devices`: which burn backend runs the model, chosen at run time (burn 0.22's `Device`).
//!
//! `cpu` (alias `flex`) is burn's pure-Rust `flex` CPU backend, the default: much faster per training step
//! than `ndarray` on this model's building blocks (`docs/benchmarks.md#history-the-model-on-the-cpu`). GPU backends
//! exist only when the crate was built with the matching cargo feature (`vulkan`, `wgpu`, `cuda`); asking for one
//! that was not compiled in is an error that says which feature to build with. `vulkan:N`, `wgpu:N` and `cuda:N`
//! pick the N-th GPU (`vulkan` alone: the best one burn finds).
//!
//! A `--devices` list is the replicas of data-parallel training ([`crate::parallel`]): each GPU at most once,
//! while `cpu` may repeat (`cpu,cpu` is two replicas on the CPU backend, sharing its threads).

use burn::tensor::Device;

/// A `--device` or `--devices` value that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// Unknown name.
    #[error("unknown device {0:?} (expected cpu, flex, vulkan[:N], wgpu[:N], cuda or cuda:N)")]
    Unknown(String),
    /// Known, but this binary was built without it.
    #[error(
        "device {name}: this build has no {backend} backend; rebuild with `--features {backend}`"
    )]
    NotBuilt {
        /// The device asked for.
        name: String,
        /// The backend and the cargo feature that adds it.
        backend: &'static str,
    },
    /// A GPU named twice in a `--devices` list.
    #[error("--devices names {0} twice: each GPU can hold one replica (only cpu may repeat)")]
    Duplicate(String),
    /// An empty `--devices` list or entry.
    #[error("--devices {0:?}: an empty device name")]
    Empty(String),
    /// A GPU device that this build has but this machine cannot open.
    #[error("device {name}: {reason}. {remedy}")]
    Unavailable {
        /// The device asked for.
        name: String,
        /// What failed, as the graphics stack says it.
        reason: String,
        /// What to install or do, naming the package.
        remedy: &'static str,
    },
}

impl DeviceError {
    /// Whether the error is in the device's name (a usage error) rather than in this machine.
    pub fn is_usage(&self) -> bool {
        !matches!(self, DeviceError::Unavailable { .. })
    }
}

/// What a device turned out to be once opened, for the logs and the benchmark report:
/// `vulkan: llvmpipe (LLVM 15.0.6, 256 bits), Cpu, driver llvmpipe (Mesa 22.3.6 (LLVM 15.0.6))`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    /// The name it was asked for (`vulkan:1`).
    pub requested: String,
    /// The adapter's own name, its kind and driver (the CPU backend: `burn flex, N threads`).
    pub description: String,
}

impl std::fmt::Display for DeviceInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.requested, self.description)
    }
}

/// Parses `name` and opens the device: a GPU is initialised here, so that a machine without a Vulkan
/// loader or driver gets an error naming the package to install ([`DeviceError::Unavailable`]) instead of a
/// panic deep inside the first tensor operation, and the adapter that was picked can be logged.
pub fn open(name: &str) -> Result<(Device, DeviceInfo), DeviceError> {
    let device = parse_device(name)?;
    let requested = name.trim().to_ascii_lowercase();
    let description = match device.as_dispatch() {
        #[cfg(any(feature = "vulkan", feature = "wgpu"))]
        burn::backend::DispatchDevice::Cube(burn::backend::cubecl::Device::Wgpu(wgpu_device)) => {
            wgpu_open(&requested, wgpu_device)?
        }
        #[cfg(any(feature = "vulkan", feature = "wgpu", feature = "cuda"))]
        dispatch @ burn::backend::DispatchDevice::Cube(_) => dispatch
            .identity()
            .map_or_else(|| "no adapter report".to_string(), |id| id.name),
        _ => format!(
            "burn flex CPU backend, {} threads",
            rayon::current_num_threads()
        ),
    };
    Ok((
        device,
        DeviceInfo {
            requested,
            description,
        },
    ))
}

/// Whether `device` is the CPU backend (flex, with or without autodiff). Only there is a batch split into
/// per-thread replicas ([`crate::parallel`]); a GPU takes the whole batch in every kernel.
pub fn is_cpu(device: &Device) -> bool {
    match device.as_dispatch() {
        burn::backend::DispatchDevice::Flex(_) => true,
        burn::backend::DispatchDevice::Autodiff(inner) => {
            matches!(**inner, burn::backend::DispatchDevice::Flex(_))
        }
        #[allow(unreachable_patterns)]
        _ => false,
    }
}

/// [`open`] for each device of a `--devices` list (checked with [`check_device_list`]).
pub fn open_list(names: &[String]) -> Result<Vec<(Device, DeviceInfo)>, DeviceError> {
    check_device_list(names)?;
    names.iter().map(|n| open(n)).collect()
}

/// Opens a wgpu device once per process (cubecl refuses to set one up twice) and describes its adapter.
#[cfg(any(feature = "vulkan", feature = "wgpu"))]
fn wgpu_open(name: &str, device: &burn::backend::WgpuDevice) -> Result<String, DeviceError> {
    use burn::backend::wgpu::{RuntimeOptions, graphics::AutoGraphicsApi, try_init_setup};
    use std::sync::Mutex;
    static OPENED: Mutex<Vec<(burn::backend::WgpuDevice, String)>> = Mutex::new(Vec::new());
    let mut opened = OPENED.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, description)) = opened.iter().find(|(d, _)| d == device) {
        return Ok(description.clone());
    }
    let unavailable = |reason: String, remedy| DeviceError::Unavailable {
        name: name.to_string(),
        reason,
        remedy,
    };
    // SAFETY: loads the system's Vulkan loader library only to see that it exists; nothing is called
    // through it, and wgpu loads its own.
    if let Err(e) = unsafe { ash::Entry::load() } {
        return Err(unavailable(
            format!("the Vulkan loader (libvulkan.so.1) cannot be loaded ({e})"),
            "Install it: package libvulkan1 on Debian and Ubuntu (vulkan-loader on Fedora and Arch), \
             then a Vulkan driver for the GPU",
        ));
    }
    let setup = try_init_setup::<AutoGraphicsApi>(device, RuntimeOptions::default()).map_err(|e| {
        unavailable(
            format!("no usable Vulkan adapter ({e})"),
            "Install a Vulkan driver (ICD): the GPU vendor's (NVIDIA: the driver's Vulkan ICD, package \
             libnvidia-gl-* or nvidia-vulkan-icd), or mesa-vulkan-drivers for lavapipe, the CPU software \
             device; `vulkaninfo --summary` (package vulkan-tools) lists what the loader finds. With several \
             GPUs, vulkan:N picks the N-th discrete one",
        )
    })?;
    let info = setup.adapter.get_info();
    let description = format!(
        "{} ({:?}, {:?}), driver {} ({})",
        info.name, info.device_type, info.backend, info.driver, info.driver_info
    );
    opened.push((device.clone(), description.clone()));
    Ok(description)
}

/// `name` split into its backend and GPU index (`vulkan:1` → `("vulkan", Some(1))`), lower-cased.
fn backend_and_index(name: &str) -> Result<(String, Option<usize>), DeviceError> {
    let lower = name.trim().to_ascii_lowercase();
    match lower.split_once(':') {
        None => Ok((lower, None)),
        Some((backend, index)) => {
            let index = index
                .parse()
                .map_err(|_| DeviceError::Unknown(name.to_string()))?;
            Ok((backend.to_string(), Some(index)))
        }
    }
}

/// Parses `--device` into a burn device (without autodiff; the trainer adds it), without opening it
/// (what the command-line parser checks; the tools then call [`open`]).
pub fn parse_device(name: &str) -> Result<Device, DeviceError> {
    let (backend, index) = backend_and_index(name)?;
    let not_built = |backend| DeviceError::NotBuilt {
        name: name.trim().to_string(),
        backend,
    };
    match (backend.as_str(), index) {
        ("cpu" | "flex", None) => Ok(Device::flex()),
        ("vulkan", _) => {
            #[cfg(feature = "vulkan")]
            {
                Ok(Device::vulkan(gpu_kind(index)))
            }
            #[cfg(not(feature = "vulkan"))]
            {
                Err(not_built("vulkan"))
            }
        }
        ("wgpu", _) => {
            #[cfg(feature = "wgpu")]
            {
                Ok(Device::wgpu(gpu_kind(index)))
            }
            #[cfg(not(feature = "wgpu"))]
            {
                Err(not_built("wgpu"))
            }
        }
        ("cuda", _) => {
            #[cfg(feature = "cuda")]
            {
                Ok(Device::cuda(index.unwrap_or(0)))
            }
            #[cfg(not(feature = "cuda"))]
            {
                Err(not_built("cuda"))
            }
        }
        _ => Err(DeviceError::Unknown(name.to_string())),
    }
}

/// The GPU of index `index` (the N-th discrete GPU), or the best one burn finds.
#[cfg(any(feature = "vulkan", feature = "wgpu"))]
fn gpu_kind(index: Option<usize>) -> burn::tensor::DeviceKind {
    index.map_or(burn::tensor::DeviceKind::default(), |i| {
        burn::tensor::DeviceKind::DiscreteGpu(i)
    })
}

/// Checks a `--devices` list's names: none empty, no GPU twice (`vulkan` and `vulkan:0` count as the same
/// only when written the same way; `cpu` may repeat).
pub fn check_device_list(names: &[String]) -> Result<(), DeviceError> {
    let mut seen: Vec<(String, Option<usize>)> = Vec::new();
    for name in names {
        if name.trim().is_empty() {
            return Err(DeviceError::Empty(names.join(",")));
        }
        let id = backend_and_index(name)?;
        if matches!(id.0.as_str(), "cpu" | "flex") {
            continue;
        }
        if seen.contains(&id) {
            return Err(DeviceError::Duplicate(name.trim().to_string()));
        }
        seen.push(id);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_parses_and_unknown_is_named() {
        assert!(parse_device("cpu").is_ok());
        assert!(parse_device("FLEX").is_ok());
        for bad in ["tpu", "cpu:1", "cuda:x"] {
            let e = parse_device(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
        #[cfg(not(feature = "vulkan"))]
        for name in ["vulkan", "vulkan:1"] {
            let e = parse_device(name).unwrap_err().to_string();
            assert!(e.contains("--features vulkan"), "{e}");
        }
    }

    #[test]
    fn device_lists_refuse_a_gpu_twice_but_not_the_cpu() {
        let list = |s: &str| s.split(',').map(String::from).collect::<Vec<_>>();
        check_device_list(&list("cpu,cpu")).unwrap();
        check_device_list(&list("cuda:0,cuda:1")).unwrap();
        check_device_list(&list("vulkan:0,vulkan:1")).unwrap();
        for bad in ["cuda:0,cuda:0", "vulkan:1,VULKAN:1", "wgpu,wgpu"] {
            let e = check_device_list(&list(bad)).unwrap_err();
            assert!(matches!(e, DeviceError::Duplicate(_)), "{bad}: {e}");
        }
        assert!(matches!(
            check_device_list(&list("cpu,")),
            Err(DeviceError::Empty(_))
        ));
        assert_eq!(open_list(&list("cpu,cpu")).unwrap().len(), 2);
    }
}
