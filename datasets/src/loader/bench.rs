//! Throughput measurement of the loader, and the memcpy baseline it is compared with.
//!
//! Why in the library: the measurement behind `avdc-data bench` lives next to the loader it times, so the
//! figures in reports come from one piece of code. It is not a test: it only times things.

use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;

use super::{BatchBuilder, Cursor, Loader, LoaderConfig, LoaderError};
use crate::shard::Dataset;

/// One timed run.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    /// What was measured.
    pub label: String,
    /// Decode threads.
    pub threads: usize,
    /// Samples delivered in the timed part.
    pub samples: u64,
    /// Seconds of the timed part.
    pub seconds: f64,
    /// `samples / seconds`.
    pub samples_per_s: f64,
    /// Bytes of `f32` delivered per sample (`x` + `x_cond`).
    pub bytes_per_sample: u64,
}

/// Consumes `warmup` batches, then times `batches` more from a fresh [`Loader`] over `dataset`.
pub fn time_loader(
    label: &str,
    dataset: &Arc<Dataset>,
    config: &LoaderConfig,
    warmup: usize,
    batches: usize,
) -> Result<BenchResult, LoaderError> {
    let cfg = LoaderConfig {
        epochs: None,
        ..config.clone()
    };
    let mut loader = Loader::new(dataset.clone(), &cfg, Cursor::default())?;
    let mut bytes_per_sample = 0u64;
    for _ in 0..warmup {
        loader.next().ok_or(LoaderError::ProducerGone)??;
    }
    let t0 = Instant::now();
    let mut samples = 0u64;
    let mut checksum = 0f32;
    for _ in 0..batches {
        let b = loader.next().ok_or(LoaderError::ProducerGone)??;
        samples += b.len() as u64;
        bytes_per_sample = ((b.x.len() + b.x_cond.len()) * 4 / b.len().max(1)) as u64;
        // Touch the data so the work cannot be skipped.
        checksum += b.x[b.x.len() / 2] + b.x_cond[0];
    }
    let seconds = t0.elapsed().as_secs_f64();
    std::hint::black_box(checksum);
    Ok(BenchResult {
        label: label.to_string(),
        threads: config.threads,
        samples,
        seconds,
        samples_per_s: samples as f64 / seconds.max(1e-9),
        bytes_per_sample,
    })
}

/// Times only the decoding of the stored frames the loader would read for `batches` batches of `config`
/// (distinct frame indices of each clip, single thread, no preprocessing, no output): the ceiling that PNG/JPEG
/// decoding alone puts on one thread. For `raw` shards this is the cost of borrowing the bytes.
pub fn time_decode_limit(
    label: &str,
    dataset: &Arc<Dataset>,
    config: &LoaderConfig,
    batches: usize,
) -> Result<BenchResult, LoaderError> {
    let mut builder = BatchBuilder::new(dataset.clone(), config)?;
    let mut cursor = Cursor::default();
    let mut work: Vec<(usize, Vec<usize>)> = Vec::new();
    for _ in 0..batches {
        let Some((step, specs)) = builder.specs(cursor)? else {
            break;
        };
        cursor = step.next;
        for s in specs {
            let mut idx = s.indices.clone();
            idx.sort_unstable();
            idx.dedup();
            work.push((s.video, idx));
        }
    }
    let t0 = Instant::now();
    let mut checksum = 0u64;
    for (video, idx) in &work {
        let row = dataset.row(*video).map_err(|source| LoaderError::Shard {
            video: *video,
            source,
        })?;
        for &t in idx {
            let img = row.decode_frame(t).map_err(|source| LoaderError::Decode {
                video: *video,
                at: dataset.location(*video),
                frame: t,
                source,
            })?;
            checksum += u64::from(img.as_raw()[img.as_raw().len() / 2]);
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    std::hint::black_box(checksum);
    let samples = work.len() as u64;
    Ok(BenchResult {
        label: label.to_string(),
        threads: 1,
        samples,
        seconds,
        samples_per_s: samples as f64 / seconds.max(1e-9),
        bytes_per_sample: 0,
    })
}

/// Times a plain single-threaded memcpy of `bytes_per_sample` bytes per sample, `batch` samples per copy into
/// a preallocated buffer: the ceiling a loader that only moved its output bytes would reach.
pub fn time_memcpy(label: &str, bytes_per_sample: u64, batch: usize, samples: u64) -> BenchResult {
    let n = bytes_per_sample as usize * batch;
    let src: Vec<u8> = (0..n).map(|i| (i * 31 % 251) as u8).collect();
    let mut dst = vec![0u8; n];
    dst.copy_from_slice(&src); // warm both buffers
    let copies = (samples as usize).div_ceil(batch.max(1)).max(1);
    let t0 = Instant::now();
    for _ in 0..copies {
        dst.copy_from_slice(std::hint::black_box(&src));
        std::hint::black_box(&mut dst);
    }
    let seconds = t0.elapsed().as_secs_f64();
    let samples = (copies * batch) as u64;
    BenchResult {
        label: label.to_string(),
        threads: 1,
        samples,
        seconds,
        samples_per_s: samples as f64 / seconds.max(1e-9),
        bytes_per_sample,
    }
}

/// Like [`time_memcpy`], but each copy goes into a freshly allocated, never-touched `Vec` of `f32` (as the loader
/// hands out a new batch every step, whose pages the kernel must fault in): the fair baseline for the loader,
/// which also allocates and first-touches its output every batch.
pub fn time_memcpy_fresh(
    label: &str,
    bytes_per_sample: u64,
    batch: usize,
    samples: u64,
) -> BenchResult {
    let n = (bytes_per_sample as usize / 4) * batch;
    let src: Vec<f32> = (0..n).map(|i| (i * 31 % 251) as f32 / 255.0).collect();
    let copies = (samples as usize).div_ceil(batch.max(1)).max(1);
    let t0 = Instant::now();
    let mut checksum = 0f32;
    for _ in 0..copies {
        let mut dst: Vec<f32> = Vec::with_capacity(n);
        dst.extend_from_slice(std::hint::black_box(&src));
        checksum += dst[n / 2];
        std::hint::black_box(dst);
    }
    let seconds = t0.elapsed().as_secs_f64();
    std::hint::black_box(checksum);
    let samples = (copies * batch) as u64;
    BenchResult {
        label: label.to_string(),
        threads: 1,
        samples,
        seconds,
        samples_per_s: samples as f64 / seconds.max(1e-9),
        bytes_per_sample,
    }
}
