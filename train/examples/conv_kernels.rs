//! Benchmark (not a test): the fused factorized-conv kernels of `avdc_train::kernels::cpu` at the
//! tiny preset's shapes (batch 2, 8 frames) or, with `-- bridge`, the bridge preset's (batch 1,
//! 6 frames), in ms and GFLOP/s, next to one plain gemm of the forward's size over a whole batch
//! item's im2col matrix (which the blocked kernels beat where that matrix outgrows the cache).
//!
//! `RAYON_NUM_THREADS=1 cargo run -p avdc-train --example conv_kernels [-- bridge]` (dev profile:
//! dependencies at opt-level 2, as the workspace builds everything).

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

/// `(ci, co, h, w, stride)` of one spatial conv.
type ConvShape = (usize, usize, usize, usize, usize);

fn main() {
    println!("rayon threads: {}", rayon::current_num_threads());
    let bridge = std::env::args().nth(1).as_deref() == Some("bridge");
    // (ci, co, h, w, stride): the tiny preset's convs (batch 2, 8 frames), or with `bridge` the
    // bridge preset's (160 channels, 48×64, batch 1, 6 frames).
    let (b, f, shapes): (usize, usize, &[ConvShape]) = if bridge {
        (
            1,
            6,
            &[
                (160, 160, 48, 64, 1),
                (320, 160, 48, 64, 1),
                (160, 160, 48, 64, 2),
                (320, 320, 24, 32, 1),
                (640, 640, 12, 16, 1),
            ],
        )
    } else {
        (
            2,
            8,
            &[
                (32, 32, 32, 32, 1),
                (64, 32, 32, 32, 1),
                (32, 32, 32, 32, 2),
                (64, 64, 16, 16, 1),
                (128, 128, 8, 8, 1),
                (256, 128, 8, 8, 1),
            ],
        )
    };
    for &(ci, co, h, wd, s) in shapes {
        let sh = SpatialShape {
            b,
            ci,
            f,
            h,
            w: wd,
            co,
            k: 3,
            s,
        };
        let x = vec![0.5f32; sh.x_len()];
        let w = vec![0.01f32; co * ci * 9];
        let bias = vec![0.0f32; co];
        let dy = vec![0.1f32; sh.out_len()];
        let flop = 2.0 * (sh.out_len() * ci * 9) as f64;
        println!("spatial 3x3 {ci}->{co} at {h}x{wd}, stride {s}");
        let n = sh.out_len() / co / b;
        report(
            "one whole gemm (fwd)",
            flop,
            b as f64 * gemm_ceiling(co, n, ci * 9),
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
        // The two algorithms side by side (the entry points above take Winograd for wide 3x3 stride-1 convs);
        // GFLOP/s counts the direct conv's products, so they compare as speed.
        if cpu::winograd::choose(&sh).is_some() {
            let bl = cpu::Blocking::DEFAULT;
            report(
                "forward, im2col",
                flop,
                time(|| {
                    black_box(cpu::spatial_forward_with(&sh, &x, &w, &bias, bl));
                }),
            );
            report(
                "backward, im2col",
                2.0 * flop,
                time(|| {
                    black_box(cpu::spatial_backward_with(&sh, &x, &w, &dy, true, bl));
                }),
            );
        }
        if sh.s == 1 {
            let sweep: Vec<usize> = std::env::var("WINO_BYTES")
                .ok()
                .map(|v| {
                    v.split(',')
                        .map(|b| b.parse::<usize>().expect("WINO_BYTES") << 10)
                        .collect()
                })
                .unwrap_or_else(|| vec![cpu::winograd::DEFAULT_BYTES]);
            for tf in [&cpu::winograd::F2, &cpu::winograd::F4] {
                for &bytes in &sweep {
                    println!("  block {} KiB", bytes >> 10);
                    report(
                        &format!("forward, Winograd F({0}x{0},3x3)", tf.m),
                        flop,
                        time(|| {
                            black_box(cpu::winograd::forward(tf, &sh, &x, &w, Some(&bias), bytes));
                        }),
                    );
                    report(
                        &format!("backward (dx, dw), Winograd F({0}x{0},3x3)", tf.m),
                        2.0 * flop,
                        time(|| {
                            black_box(cpu::winograd::backward(tf, &sh, &x, &w, &dy, true, bytes));
                        }),
                    );
                }
            }
        }
        let ts = TemporalShape {
            b,
            c: co,
            f,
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
