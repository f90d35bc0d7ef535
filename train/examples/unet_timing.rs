//! Times the AVDC UNet on the flex CPU backend: forward at batch 1 and forward+backward at
//! batch 2 for a preset (default `configs/tiny-cpu.toml`).
//!
//! `cargo run -p avdc-train --example unet_timing [-- PRESET.toml [ITERS]]`
//! (dev profile: this crate at opt-level 1, dependencies at 2; see the root Cargo.toml).

use std::time::Instant;

use avdc_train::model::{AvdcUnet, UnetConfig};
use burn::tensor::{Device, Distribution, Int, Tensor};

fn inputs(
    cfg: &UnetConfig,
    b: usize,
    device: &Device,
) -> (Tensor<4>, Tensor<4>, Tensor<1, Int>, Tensor<3>) {
    let [h, w] = cfg.image_size;
    let f = cfg.future_frames();
    let normal = Distribution::Normal(0.0, 1.0);
    (
        Tensor::random([b, 3 * f, h, w], normal, device),
        Tensor::random([b, 3, h, w], Distribution::Uniform(0.0, 1.0), device),
        Tensor::from_ints([17i64, 63][..b.min(2)].to_vec().as_slice(), device),
        Tensor::random([b, 77, cfg.task_token_channels], normal, device),
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let preset = args
        .get(1)
        .map(String::as_str)
        .unwrap_or("configs/tiny-cpu.toml");
    let iters: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let run = avdc_train::trainer::RunConfig::load(std::path::Path::new(preset), &[])?;
    let cfg = run.unet(run.text.token_width_or_documented());
    let device = Device::flex();
    device.seed(0);

    let model = AvdcUnet::new(&cfg, &device, 0)?;
    let (x, c, t, tok) = inputs(&cfg, 1, &device);
    let start = Instant::now();
    let v = model.forward(x.clone(), c.clone(), t.clone(), tok.clone())?;
    let _ = v.into_data();
    println!(
        "{preset}: first forward (incl. lazy init) b=1: {:.3} s",
        start.elapsed().as_secs_f64()
    );
    let mut times = Vec::new();
    for _ in 0..iters {
        let start = Instant::now();
        let v = model.forward(x.clone(), c.clone(), t.clone(), tok.clone())?;
        let _ = v.into_data();
        times.push(start.elapsed().as_secs_f64());
    }
    report(&format!("{preset}: forward b=1"), &times);

    let ad = device.clone().autodiff();
    let model = AvdcUnet::new(&cfg, &ad, 0)?;
    let b = if cfg.image_size[0] <= 32 { 2 } else { 1 };
    let (x, c, t, tok) = inputs(&cfg, b, &ad);
    let mut times = Vec::new();
    for i in 0..=iters {
        let start = Instant::now();
        let v = model.forward(x.clone(), c.clone(), t.clone(), tok.clone())?;
        let loss = v.square().mean();
        let grads = loss.backward();
        let g = model.unet.out.2.spatial_conv.weight.val().grad(&grads);
        let _ = g.map(|g| g.into_data());
        if i > 0 {
            times.push(start.elapsed().as_secs_f64());
        }
    }
    report(&format!("{preset}: forward+backward b={b}"), &times);
    Ok(())
}

fn report(what: &str, times: &[f64]) {
    let mut sorted = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
    let min = sorted.first().copied().unwrap_or(f64::NAN);
    println!(
        "{what}: median {median:.3} s, min {min:.3} s over {} runs",
        times.len()
    );
}
