//! Benchmark (not a test): the fused factorized-conv kernels of `avdc_train::kernels::cpu` at the
//! tiny preset's shapes (batch 2, 8 frames), in ms and GFLOP/s, next to a plain gemm of the same
//! size (the ceiling these kernels are built on).
//!
//! `RAYON_NUM_THREADS=1 cargo run -p avdc-train --example conv_kernels` (dev profile: dependencies
//! at opt-level 2, as the workspace builds everything).

use std::hint::black_box;
use std::time::Instant;

use avdc_train::kernels::cpu::{self, SpatialShape, TemporalShape};

fn time<F: FnMut()>(mut f: F) -> f64 {
    f();
    let reps = 5;
    let start = Instant::now();
    for _ in 0..reps {
        f();
    }
    start.elapsed().as_secs_f64() / reps as f64
}

fn report(what: &str, flop: f64, secs: f64) {
    println!(
        "  {what:<22} {:>8.2} ms {:>7.1} GFLOP/s",
        secs * 1e3,
        flop / secs / 1e9
    );
}

fn gemm_ceiling(m: usize, n: usize, k: usize) -> f64 {
    let a = vec![0.5f32; m * k];
    let b = vec![0.25f32; k * n];
    let mut c = vec![0.0f32; m * n];
    time(|| unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
        black_box(&c);
    })
}

fn main() {
    println!("rayon threads: {}", rayon::current_num_threads());
    for (ci, co, hw, s) in [
        (32usize, 32usize, 32usize, 1usize),
        (64, 32, 32, 1),
        (32, 32, 32, 2),
        (64, 64, 16, 1),
        (128, 128, 8, 1),
        (256, 128, 8, 1),
    ] {
        let sh = SpatialShape {
            b: 2,
            ci,
            f: 8,
            h: hw,
            w: hw,
            co,
            k: 3,
            s,
        };
        let x = vec![0.5f32; sh.x_len()];
        let w = vec![0.01f32; co * ci * 9];
        let bias = vec![0.0f32; co];
        let dy = vec![0.1f32; sh.out_len()];
        let flop = 2.0 * (sh.out_len() * ci * 9) as f64;
        println!("spatial 3x3 {ci}->{co} at {hw}x{hw}, stride {s}");
        let n = sh.out_len() / co / 2;
        report(
            "gemm ceiling (fwd)",
            flop,
            2.0 * gemm_ceiling(co, n, ci * 9),
        );
        report(
            "forward",
            flop,
            time(|| {
                black_box(cpu::spatial_forward(&sh, &x, &w, &bias));
            }),
        );
        report(
            "backward (dx, dw, db)",
            2.0 * flop,
            time(|| {
                black_box(cpu::spatial_backward(&sh, &x, &w, &dy, true));
            }),
        );
        let ts = TemporalShape {
            b: 2,
            c: co,
            f: 8,
            p: sh.ho() * sh.wo(),
            kt: 3,
        };
        let xt = vec![0.5f32; ts.len()];
        let wt = vec![0.01f32; co * co * 3];
        let tflop = 2.0 * (ts.len() * co * 3) as f64;
        report(
            "temporal forward",
            tflop,
            time(|| {
                black_box(cpu::temporal_forward(&ts, &xt, &wt, &bias));
            }),
        );
        report(
            "temporal backward",
            2.0 * tflop,
            time(|| {
                black_box(cpu::temporal_backward(&ts, &xt, &wt, &xt, true));
            }),
        );
    }
}
