//! SiLU, `x·σ(x)`, and its derivative in one pass over a slice.
//!
//! Why: burn's generic `silu` runs `exp` through libm one element at a time, with a temporary
//! tensor per step (sigmoid, then the product) and the same again in the backward pass, a sizeable
//! share of a sampling step on the tiny preset (measurements:
//! docs/benchmarks.md#history-the-model-on-the-cpu). Here `exp` is a branch-free polynomial the
//! compiler vectorises, accurate to about 1 ulp (test against `f32::exp` below), far inside
//! the golden tolerance of 1e-4.

/// `e^x` for f32, branch-free: `x = n·ln2 + r`, `|r| ≤ ln2/2`, `e^r` by its degree-7 Taylor
/// polynomial (truncation < 3e-9 relative), `2^n` built in the exponent bits. Clamped to the
/// finite f32 range (below it the result flushes towards 0, as `expf` does).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75; // ln 2 split so that n·LN2_HI is exact for |n| < 2^8
    const LN2_LO: f32 = 1.428_606_8e-6;
    const ROUND: f32 = 12_582_912.0; // 1.5·2^23: adding it rounds to an integer
    let x = x.clamp(-87.336_54, 88.722_83);
    let t = x * LOG2E + ROUND;
    let n = t - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // 2^n: n ∈ [-126, 128]; for n = 128 split the scale to stay finite. Wrapping integer ops: the clamp
    // bounds n, and an overflow check's branch would keep the loops over this function from vectorising
    // in the dev profile (checks on), where tests and the demo run (measurements:
    // docs/benchmarks.md#history-the-model-on-the-cpu).
    // n read from t's mantissa (t = 1.5·2^23 + n lies in [2^23, 2^24), one unit per integer), not by
    // a float-to-int cast, whose saturation fix-ups also kept the loop scalar.
    let ni = (t.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let half = ni >> 1;
    let s1 = f32::from_bits((half.wrapping_add(127) as u32) << 23);
    let s2 = f32::from_bits((ni.wrapping_sub(half).wrapping_add(127) as u32) << 23);
    p * s1 * s2
}

use super::simd::wide;

/// Elements per parallel task: below twice this a slice is done on the calling thread. Element-wise, so
/// the split changes no bit.
const PAR_CHUNK: usize = 1 << 15;

/// `y = x·σ(x)`, `σ(x) = 1/(1 + e^−x)`.
pub fn silu_forward(x: &[f32]) -> Vec<f32> {
    let mut out = super::zeroed(x.len());
    let run = |out: &mut [f32], x: &[f32]| {
        wide(
            #[inline(always)]
            || {
                for (o, &v) in out.iter_mut().zip(x) {
                    *o = v / (1.0 + exp(-v));
                }
            },
        )
    };
    if rayon::current_num_threads() > 1 && x.len() >= 2 * PAR_CHUNK {
        use rayon::prelude::*;
        out.par_chunks_mut(PAR_CHUNK)
            .zip(x.par_chunks(PAR_CHUNK))
            .for_each(|(o, x)| run(o, x));
    } else {
        run(&mut out, x);
    }
    out
}

/// `dx = dy·σ(x)·(1 + x·(1 − σ(x)))`.
pub fn silu_backward(x: &[f32], dy: &[f32]) -> Vec<f32> {
    assert_eq!(x.len(), dy.len(), "silu backward: gradient length");
    let mut out = super::zeroed(x.len());
    let run = |out: &mut [f32], x: &[f32], dy: &[f32]| {
        wide(
            #[inline(always)]
            || {
                for ((o, &v), &g) in out.iter_mut().zip(x).zip(dy) {
                    let s = 1.0 / (1.0 + exp(-v));
                    *o = g * (s * (1.0 + v * (1.0 - s)));
                }
            },
        )
    };
    if rayon::current_num_threads() > 1 && x.len() >= 2 * PAR_CHUNK {
        use rayon::prelude::*;
        out.par_chunks_mut(PAR_CHUNK)
            .zip(x.par_chunks(PAR_CHUNK).zip(dy.par_chunks(PAR_CHUNK)))
            .for_each(|(o, (x, g))| run(o, x, g));
    } else {
        run(&mut out, x, dy);
    }
    out
}

/// The gradient of a softmax over rows of length `d` from its output `y`:
/// `dx = y ⊙ (dy − Σ_row dy ⊙ y)`.
///
/// Why here: under autodiff, burn differentiates softmax as its five tensor ops (max, subtract, `exp`,
/// sum, divide), each a pass of its own, and flex runs their `exp` on one thread: at two threads the
/// attention's softmax was the largest serial part of the Bridge training step after the page faults.
/// Rows are independent and each is done by one thread (the row sum in f64, in order), so the result is
/// the same at any thread count.
pub fn softmax_backward(y: &[f32], dy: &[f32], d: usize) -> Vec<f32> {
    assert_eq!(y.len(), dy.len(), "softmax backward: gradient length");
    assert!(
        d > 0 && y.len().is_multiple_of(d),
        "softmax backward: rows of {d}"
    );
    let mut out = super::zeroed(y.len());
    let run = |out: &mut [f32], y: &[f32], dy: &[f32]| {
        for ((o, y), g) in out
            .chunks_exact_mut(d)
            .zip(y.chunks_exact(d))
            .zip(dy.chunks_exact(d))
        {
            let s = y
                .iter()
                .zip(g)
                .map(|(&a, &b)| f64::from(a * b))
                .sum::<f64>() as f32;
            for ((o, &a), &b) in o.iter_mut().zip(y).zip(g) {
                *o = a * (b - s);
            }
        }
    };
    // Whole rows per task, about PAR_CHUNK elements each.
    let rows = (PAR_CHUNK / d).max(1) * d;
    if rayon::current_num_threads() > 1 && y.len() >= 2 * rows {
        use rayon::prelude::*;
        out.par_chunks_mut(rows)
            .zip(y.par_chunks(rows).zip(dy.par_chunks(rows)))
            .for_each(|(o, (y, g))| run(o, y, g));
    } else {
        run(&mut out, y, dy);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` inputs over [-10, 10) and output gradients over [-1.8, 1.8].
    fn inputs(n: usize) -> (Vec<f32>, Vec<f32>) {
        let x = (0..n).map(|i| (i % 2001) as f32 * 0.01 - 10.0).collect();
        let dy = (0..n).map(|i| (i % 37) as f32 * 0.1 - 1.8).collect();
        (x, dy)
    }

    #[test]
    fn silu_is_the_same_bits_at_any_thread_count() {
        let (x, dy) = inputs(100_003);
        let run = |threads: usize| {
            crate::kernels::on_threads(threads, || (silu_forward(&x), silu_backward(&x, &dy)))
        };
        let one = run(1);
        assert_eq!(run(2), one);
        assert_eq!(run(3), one);
    }

    /// The kernels run their loops on the CPU's widest unit ([`wide`]); this test's own loop runs at the
    /// baseline. Element for element they must agree bit for bit.
    #[test]
    fn silu_gives_the_baseline_loops_bits_on_the_widest_unit() {
        let (x, dy) = inputs(10_007);
        let bits = |v: Vec<f32>| v.into_iter().map(f32::to_bits).collect::<Vec<_>>();
        let fwd: Vec<f32> = x.iter().map(|&v| v / (1.0 + exp(-v))).collect();
        let bwd: Vec<f32> = x
            .iter()
            .zip(&dy)
            .map(|(&v, &g)| {
                let s = 1.0 / (1.0 + exp(-v));
                g * (s * (1.0 + v * (1.0 - s)))
            })
            .collect();
        assert_eq!(bits(silu_forward(&x)), bits(fwd));
        assert_eq!(bits(silu_backward(&x, &dy)), bits(bwd));
    }

    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    #[test]
    fn exp_is_within_two_ulp_of_libm_over_the_finite_range() {
        let mut worst = 0;
        let mut x = -87.0f32;
        while x < 88.5 {
            worst = worst.max(ulps(exp(x), x.exp()));
            x += 0.0137;
        }
        for x in [0.0f32, 1e-8, -1e-8, 0.5, -0.5, 1.0, 10.0, -10.0, 88.0] {
            worst = worst.max(ulps(exp(x), x.exp()));
        }
        assert!(worst <= 2, "worst {worst} ulp");
        assert_eq!(exp(-200.0), (-87.336_54f32).exp());
        assert!(exp(200.0).is_finite());
    }

    #[test]
    fn silu_and_its_derivative_match_the_definitions() {
        let xs: Vec<f32> = (-400..400).map(|i| i as f32 * 0.05).collect();
        let y = silu_forward(&xs);
        let dy: Vec<f32> = xs.iter().map(|v| 0.3 + v * 0.01).collect();
        let dx = silu_backward(&xs, &dy);
        for ((&x, &y), (&g, &d)) in xs.iter().zip(&y).zip(dy.iter().zip(&dx)) {
            let (x64, g64) = (x as f64, g as f64);
            let s = 1.0 / (1.0 + (-x64).exp());
            assert!(
                (y as f64 - x64 * s).abs() <= 1e-6 * (1.0 + (x64 * s).abs()),
                "silu({x})"
            );
            let want = g64 * (s + x64 * s * (1.0 - s));
            assert!(
                (d as f64 - want).abs() <= 1e-6 * (1.0 + want.abs()),
                "silu'({x})"
            );
        }
    }
}
