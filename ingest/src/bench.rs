//! Helpers the ingest benchmarks share (`avdc-ingest-bench` and `examples/bench_video.rs`).
//!
//! Why here: both benchmarks time this crate, and on a noisy machine both report medians over interleaved
//! rounds; one definition keeps their figures computed the same way.

/// The median of `v` (sorted in place; the mean of the middle two for an even length; NaN when empty).
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(super::median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(super::median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(super::median(&mut []).is_nan());
    }
}
