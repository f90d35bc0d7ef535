//! Runs a kernel's loop compiled for the widest vector unit of the CPU it runs on, chosen at run time, and
//! f64 sums in an order that vectorises.
//!
//! Why: the workspace is built for baseline x86-64, so one binary runs on every x86-64 machine. gemm and
//! burn-flex pick AVX2 or AVX-512 code at run time themselves; our own kernels' loops did not, and ran four
//! lanes wide (SSE2) on a machine with sixteen. [`wide`] calls its closure from a function compiled with
//! AVX-512 (or AVX2 and FMA) enabled, so what is inlined into it is vectorised for that unit. LLVM inlines by
//! size, and a kernel's loop is too large for it, so the closure is marked `#[inline(always)]`
//! (`wide(#[inline(always)] || …)`), as is every function of the loop it calls; a function left out runs at
//! the baseline. It pays where a loop computes much per byte it moves (SiLU's polynomial `exp` and division);
//! loops that stream memory (GroupNorm's passes, the Winograd transforms) ran no faster wide, and stay
//! at the baseline.
//!
//! What it changes numerically: nothing. Rust never fuses `a·b + c` into one FMA nor reorders a float sum on
//! its own, so the wider code does every element's operations in the same order, with the same IEEE rounding,
//! as the baseline code; only the number of elements per instruction differs.

/// The vector units [`wide`] chooses between, narrowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// The baseline the crate is compiled for.
    Baseline,
    /// AVX2 with FMA.
    Avx2,
    /// AVX-512 (F, BW, DQ, VL) with AVX2 and FMA.
    Avx512,
}

/// The unit [`wide`] uses: the widest this CPU has, capped by the environment variable `AVDC_SIMD`
/// (`avx512`, `avx2` or `baseline`: to compare the kernels' speed across units on one machine, or to keep
/// them off AVX-512 where it lowers the clock). Read once per process.
pub fn level() -> Level {
    static LEVEL: std::sync::OnceLock<Level> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| {
        let cap = match std::env::var("AVDC_SIMD").as_deref() {
            Ok("baseline") => Level::Baseline,
            Ok("avx2") => Level::Avx2,
            _ => Level::Avx512,
        };
        detected().min(cap)
    })
}

/// The widest unit this CPU has.
fn detected() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            return Level::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// `f()`, compiled for [`level`]'s unit.
#[inline(always)]
pub fn wide<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    match level() {
        // SAFETY: the CPU has every feature these functions are compiled with (checked by `level`).
        Level::Avx512 => return unsafe { avx512(f) },
        Level::Avx2 => return unsafe { avx2(f) },
        Level::Baseline => {}
    }
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,fma")]
unsafe fn avx512<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// `Σ x` in f64, as eight interleaved partial sums (element `j` into lane `j mod 8`) added in lane order,
/// then the tail: a loop that vectorises, where one running sum is a chain of dependent adds. Fixed order,
/// so the same bits at any thread count and on any CPU.
#[inline(always)]
pub fn sum_f64(x: &[f32]) -> f64 {
    lanes(x.len(), |j| [f64::from(x[j])])[0]
}

/// `Σ (x − c)²` in f64, in [`sum_f64`]'s order.
#[inline(always)]
pub fn centred_squares_f64(x: &[f32], c: f64) -> f64 {
    lanes(x.len(), |j| {
        let d = f64::from(x[j]) - c;
        [d * d]
    })[0]
}

/// `(Σ a·b, Σ b)` in f64, each in [`sum_f64`]'s order.
#[inline(always)]
pub fn dot_and_sum_f64(a: &[f32], b: &[f32]) -> (f64, f64) {
    let n = a.len().min(b.len());
    let [dot, sum] = lanes(n, |j| {
        let bj = f64::from(b[j]);
        [bj * f64::from(a[j]), bj]
    });
    (dot, sum)
}

/// `K` sums of `term(j)` over `j < n`, each in [`sum_f64`]'s order.
#[inline(always)]
pub(crate) fn lanes<const K: usize>(n: usize, term: impl Fn(usize) -> [f64; K]) -> [f64; K] {
    let mut acc = [[0.0f64; K]; 8];
    let full = n / 8 * 8;
    let mut j = 0;
    while j < full {
        for (l, a) in acc.iter_mut().enumerate() {
            let t = term(j + l);
            for k in 0..K {
                a[k] += t[k];
            }
        }
        j += 8;
    }
    let mut s = [0.0f64; K];
    for (k, sk) in s.iter_mut().enumerate() {
        let l = |i: usize| acc[i][k];
        *sk = ((l(0) + l(1)) + (l(2) + l(3))) + ((l(4) + l(5)) + (l(6) + l(7)));
    }
    for j in full..n {
        let t = term(j);
        for k in 0..K {
            s[k] += t[k];
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_agree_with_a_plain_f64_sum_and_do_not_depend_on_the_unit() {
        for n in [0usize, 1, 7, 8, 9, 63, 1000, 4099] {
            let x = crate::kernels::test_values(n, 3 + n as u64);
            let y = crate::kernels::test_values(n, 5 + n as u64);
            let plain: f64 = x.iter().map(|v| f64::from(*v)).sum();
            let s = sum_f64(&x);
            assert!(
                (s - plain).abs() <= 1e-12 * (1.0 + plain.abs()),
                "{n}: {s} {plain}"
            );
            let sq: f64 = x.iter().map(|v| (f64::from(*v) - 0.25).powi(2)).sum();
            let q = centred_squares_f64(&x, 0.25);
            assert!((q - sq).abs() <= 1e-12 * (1.0 + sq), "{n}: {q} {sq}");
            let (d, b) = dot_and_sum_f64(&x, &y);
            let pd: f64 = x
                .iter()
                .zip(&y)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
            let pb: f64 = y.iter().map(|v| f64::from(*v)).sum();
            assert!((d - pd).abs() <= 1e-12 * (1.0 + pd.abs()), "{n}: {d} {pd}");
            assert!((b - pb).abs() <= 1e-12 * (1.0 + pb.abs()), "{n}: {b} {pb}");
            // The same bits whether the loops run wide or at the baseline.
            assert_eq!(
                wide(
                    #[inline(always)]
                    || sum_f64(&x)
                )
                .to_bits(),
                s.to_bits()
            );
            assert_eq!(
                wide(
                    #[inline(always)]
                    || centred_squares_f64(&x, 0.25)
                )
                .to_bits(),
                q.to_bits()
            );
            let w = wide(
                #[inline(always)]
                || dot_and_sum_f64(&x, &y),
            );
            assert_eq!((w.0.to_bits(), w.1.to_bits()), (d.to_bits(), b.to_bits()));
        }
    }
}
