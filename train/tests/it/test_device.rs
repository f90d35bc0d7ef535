//! The device the golden tests run on, and how much GPU arithmetic may differ from the CPU's.
//!
//! `AVDC_TEST_DEVICE` names it as `--device` does (`cpu` when unset; `vulkan` in CI's stage on lavapipe,
//! Mesa's software Vulkan device). A name this build or machine cannot open fails every test that asks, with
//! the reason: a device stage never turns into a skip.
//!
//! Why GPU tolerances are wider: the same f32 formulas, evaluated in another order and with other
//! instructions. Reductions (matmul, conv, GroupNorm's mean and variance, the loss) are summed in the
//! kernel's tile order rather than the CPU's; multiply-adds may be fused (one rounding instead of two); and
//! Vulkan lets `exp`, `sin`, `cos` and division be a few ulp off (SPIR-V's `GLSL.std.450` precision table),
//! where the CPU backend uses correctly rounded or 1-ulp routines. Each of those is ~1e-7 relative per
//! operation; through the UNet's ~60 layers they add up like the f32 rounding the CPU tolerances were
//! sized for, so [`GPU_SLACK`] scales those tolerances rather than replacing them.
//!
//! Measured on lavapipe (Mesa 25.0.7, CI's device): all 19 golden tests pass at the CPU tolerances, the worst
//! at 0.17 of its bound (the per-sample loss, relative 1.7e-7 against 1e-6); the UNet output is 3.7e-6 off
//! against a bound of 2e-4. So the slack is 1. A GPU whose matmuls round to TF32 or f16 inside would fail these
//! tests, and should: they check f32 parity with the original.

use burn::tensor::Device;

/// Factor on every absolute or relative tolerance when the test device is a GPU.
pub const GPU_SLACK: f32 = 1.0;

/// The test device (the flex CPU backend unless `AVDC_TEST_DEVICE` says otherwise).
pub fn device() -> Device {
    if !is_gpu() {
        return Device::flex();
    }
    let name = avdc_testdata::test_device();
    let (device, info) =
        avdc_train::device::open(&name).unwrap_or_else(|e| panic!("AVDC_TEST_DEVICE={name}: {e}"));
    eprintln!("test device {info}");
    device
}

/// Whether the test device is a GPU (anything but the CPU backend).
pub fn is_gpu() -> bool {
    avdc_testdata::test_device_is_gpu()
}

/// The CPU tolerance `cpu`, widened by [`GPU_SLACK`] on a GPU.
pub fn tol(cpu: f32) -> f32 {
    if is_gpu() { cpu * GPU_SLACK } else { cpu }
}
