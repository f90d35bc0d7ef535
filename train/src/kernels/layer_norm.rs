//! LayerNorm over the last dimension, forward and backward, on plain `f32` slices (CPU).
//!
//! Why: burn has no fused LayerNorm under autodiff; its generic `layer_norm` is seven tensor ops (mean,
//! centre, square, mean, add, sqrt, divide, then the scale and the shift), each a pass over the data with
//! its own allocation and its own backward step, which keep the centred and the normalised tensor alive
//! until the backward pass. The Perceiver of the text path runs eleven LayerNorms per forward pass on
//! `[B, 68–145, 512–2048]` tensors, and with them it took a sixth of a tiny training step. Fused, each
//! row is read from memory once per pass (its statistics and its output while it is in the L1 cache), and
//! the backward needs only the input and two numbers per row, as in [`super::norm`] (GroupNorm).
//!
//! Arithmetic: torch's CPU LayerNorm (`aten/src/ATen/native/cpu/layer_norm_kernel.cpp`) in form,
//! `y = (x·rstd − mean·rstd)·γ + β` with the biased variance; the sums run in f64 (eight partial sums a
//! row, [`super::simd`]) and are rounded once. The loops run on the widest vector unit
//! ([`super::simd::wide`], the same bits as the baseline loops). Every row is computed by one thread, and
//! `dγ`, `dβ` sum the rows in row order, so the results are the same bits at any thread count.
//!
//! Layout: `x [rows, d]` contiguous (every dimension before the last is a row).

use rayon::prelude::*;

use super::simd::{centred_squares_f64, lanes, sum_f64, wide};

/// Elements below which the rows run on the calling thread.
const PAR_MIN: usize = 1 << 15;

/// `(y, mean, rstd)` of LayerNorm over rows of `d` values: `y` like `x`, the per-row mean and
/// `1/√(var + eps)` (biased variance), one per row. `bias` may be absent (imagen's bias-free norm).
pub fn forward(
    d: usize,
    x: &[f32],
    weight: &[f32],
    bias: Option<&[f32]>,
    eps: f64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    assert!(
        d > 0 && x.len().is_multiple_of(d),
        "layer norm: {} values in rows of {d}",
        x.len()
    );
    assert_eq!(weight.len(), d, "layer norm: weight length");
    if let Some(b) = bias {
        assert_eq!(b.len(), d, "layer norm: bias length");
    }
    let rows = x.len() / d;
    // Row by row, statistics then output, while the row is in the L1 cache: x is read from memory once.
    let row = |xr: &[f32], yr: &mut [f32], stat: &mut (f32, f32)| {
        wide(
            #[inline(always)]
            || {
                let m = sum_f64(xr) / d as f64;
                let var = centred_squares_f64(xr, m) / d as f64;
                let (mean, rstd) = (m as f32, (1.0 / (var + eps).sqrt()) as f32);
                *stat = (mean, rstd);
                let shift = -mean * rstd;
                match bias {
                    Some(b) => {
                        for (((o, v), g), b) in yr.iter_mut().zip(xr).zip(weight).zip(b) {
                            *o = (v * rstd + shift) * g + b;
                        }
                    }
                    None => {
                        for ((o, v), g) in yr.iter_mut().zip(xr).zip(weight) {
                            *o = (v * rstd + shift) * g;
                        }
                    }
                }
            },
        )
    };
    let mut y = super::zeroed(x.len());
    let mut stats = vec![(0.0f32, 0.0f32); rows];
    if x.len() >= PAR_MIN && rayon::current_num_threads() > 1 {
        y.par_chunks_mut(d)
            .zip(x.par_chunks(d))
            .zip(stats.par_iter_mut())
            .for_each(|((yr, xr), st)| row(xr, yr, st));
    } else {
        for ((yr, xr), st) in y.chunks_mut(d).zip(x.chunks(d)).zip(stats.iter_mut()) {
            row(xr, yr, st);
        }
    }
    let (mean, rstd) = stats.into_iter().unzip();
    (y, mean, rstd)
}

/// Gradients `(dx, dweight, dbias)` of [`forward`] for the output gradient `dy`, from the input and the
/// saved statistics (`dbias` is computed whether or not the norm has a bias).
pub fn backward(
    d: usize,
    x: &[f32],
    weight: &[f32],
    mean: &[f32],
    rstd: &[f32],
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    assert!(
        d > 0 && x.len().is_multiple_of(d) && dy.len() == x.len(),
        "layer norm backward: lengths"
    );
    let rows = x.len() / d;
    assert!(
        weight.len() == d && mean.len() == rows && rstd.len() == rows,
        "layer norm backward: weight or statistics length"
    );
    // dγ and dβ sum the rows in row order ([`column_sums`]); each row of dx is one thread's ([`dx_row`]).
    let rows_of = |r: usize| (&x[r * d..][..d], &dy[r * d..][..d], mean[r], rstd[r]);
    let (mut dw, mut db) = (vec![0.0f64; d], vec![0.0f64; d]);
    let mut dx = super::zeroed(x.len());
    if x.len() >= PAR_MIN && rayon::current_num_threads() > 1 {
        wide(
            #[inline(always)]
            || (0..rows).for_each(|r| column_sums(rows_of(r), &mut dw, &mut db)),
        );
        dx.par_chunks_mut(d).enumerate().for_each(|(r, dxr)| {
            wide(
                #[inline(always)]
                || dx_row(rows_of(r), weight, dxr),
            )
        });
    } else {
        // One thread: both per row, while the row is in the L1 cache (the same arithmetic, so the same bits).
        wide(
            #[inline(always)]
            || {
                for (r, dxr) in dx.chunks_mut(d).enumerate() {
                    column_sums(rows_of(r), &mut dw, &mut db);
                    dx_row(rows_of(r), weight, dxr);
                }
            },
        );
    }
    let round = |v: Vec<f64>| v.into_iter().map(|v| v as f32).collect();
    (dx, round(dw), round(db))
}

/// One row `(x, dy, mean, rstd)` of [`backward`]'s input.
type Row<'a> = (&'a [f32], &'a [f32], f32, f32);

/// Adds a row's terms of `dγ[c] = Σ_r dy·(x − mean)·rstd` and `dβ[c] = Σ_r dy` (f64 accumulators per column).
#[inline(always)]
fn column_sums((xr, gr, m, s): Row, dw: &mut [f64], db: &mut [f64]) {
    for (((w, b), v), g) in dw.iter_mut().zip(db.iter_mut()).zip(xr).zip(gr) {
        *w += f64::from(*g) * f64::from((v - m) * s);
        *b += f64::from(*g);
    }
}

/// A row of `dx = rstd·γ·dy + c2·x + c3` with `s1 = Σ γ·dy·x`, `s2 = Σ γ·dy`,
/// `c2 = (s2·mean − s1)·rstd³/d`, `c3 = −c2·mean − s2·rstd/d` (torch's backward in these terms).
#[inline(always)]
fn dx_row((xr, gr, mean, rstd): Row, weight: &[f32], dxr: &mut [f32]) {
    let d = xr.len();
    let [s1, s2] = lanes(d, |j| {
        let gw = f64::from(gr[j]) * f64::from(weight[j]);
        [gw * f64::from(xr[j]), gw]
    });
    let (m, s) = (f64::from(mean), f64::from(rstd));
    let c2 = (s2 * m - s1) * s * s * s / d as f64;
    let c3 = -c2 * m - s2 * s / d as f64;
    let (c2, c3) = (c2 as f32, c3 as f32);
    for (((o, v), g), w) in dxr.iter_mut().zip(xr).zip(gr).zip(weight) {
        *o = rstd * w * g + c2 * v + c3;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::kernels::uncentred_test_values as values;

    /// The definition in f64: `(x − mean)/√(var + eps)·γ + β` per row.
    fn reference(d: usize, x: &[f32], w: &[f32], b: Option<&[f32]>, eps: f64) -> Vec<f64> {
        let mut y = Vec::with_capacity(x.len());
        for xr in x.chunks(d) {
            let mean = xr.iter().map(|v| *v as f64).sum::<f64>() / d as f64;
            let var = xr.iter().map(|v| (*v as f64 - mean).powi(2)).sum::<f64>() / d as f64;
            for (c, v) in xr.iter().enumerate() {
                let shift = b.map_or(0.0, |b| b[c] as f64);
                y.push((*v as f64 - mean) / (var + eps).sqrt() * w[c] as f64 + shift);
            }
        }
        y
    }

    #[test]
    fn forward_matches_the_definition_with_and_without_bias() {
        for (rows, d) in [(3, 5), (1, 7), (4, 1), (2, 64)] {
            let x = values(rows * d, 3 + d as u64);
            let (w, b) = (values(d, 5), values(d, 7));
            for bias in [Some(&b[..]), None] {
                let (y, mean, rstd) = forward(d, &x, &w, bias, 1e-5);
                assert_eq!((mean.len(), rstd.len()), (rows, rows));
                for (a, e) in y.iter().zip(reference(d, &x, &w, bias, 1e-5)) {
                    assert!(
                        (*a as f64 - e).abs() < 1e-5 * (1.0 + e.abs()),
                        "rows {rows}, d {d}: {a} vs {e}"
                    );
                }
            }
        }
    }

    /// Each gradient against central differences of ⟨dy, y(x, γ, β)⟩ in f64.
    #[test]
    fn backward_matches_finite_differences() {
        for (rows, d) in [(3, 5), (2, 8), (4, 1)] {
            let x = values(rows * d, 11 + d as u64);
            let (w, b) = (values(d, 13), values(d, 17));
            let dy = values(rows * d, 19 + d as u64);
            let (_, mean, rstd) = forward(d, &x, &w, Some(&b), 1e-5);
            let (dx, dw, db) = backward(d, &x, &w, &mean, &rstd, &dy);
            crate::kernels::check_norm_gradients(
                &format!("rows {rows}, d {d}"),
                |x, w, b| reference(d, x, w, Some(b), 1e-5),
                &dy,
                [&x, &w, &b],
                [&dx, &dw, &db],
                1e-3,
            );
        }
    }

    /// The rows are independent and the column sums run in row order: 1, 2 and 3 threads give the same bits
    /// (a shape above the parallel threshold).
    #[test]
    fn layer_norm_is_the_same_bits_at_any_thread_count() {
        let d = 512;
        let x = values(80 * d, 3);
        assert!(x.len() >= PAR_MIN, "the test must reach the parallel path");
        let dy = values(x.len(), 4);
        let (w, b) = (values(d, 5), values(d, 6));
        let run = |threads: usize| {
            crate::kernels::on_threads(threads, || {
                let (y, mean, rstd) = forward(d, &x, &w, Some(&b), 1e-5);
                let grads = backward(d, &x, &w, &mean, &rstd, &dy);
                (y, mean, rstd, grads)
            })
        };
        let one = run(1);
        assert_eq!(run(2), one);
        assert_eq!(run(3), one);
    }
}
