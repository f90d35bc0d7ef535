//! `avdc-train bench`: the numbers performance targets are stated in (`docs/benchmarks.md#targets`) — one training step
//! (forward + backward + clip + Adam + EMA), a DDIM sample, the process's peak RSS, and checkpoint save/load
//! throughput — on random data of a preset's shapes, so no dataset or text encoder is involved.
//!
//! Run one preset per process (`peak_rss_mb` is the process's high-water mark).

use std::time::Instant;

use avdc_checkpoints::CheckpointStore;
use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use serde::Serialize;

use super::TrainError;
use super::config::RunConfig;
use super::state;
use crate::diffusion::{DiffusionRng, GaussianDiffusion};
use crate::ema::Ema;
use crate::model::AvdcUnet;
use crate::optim::{Adam, AdamConfig, backward};

/// What the benchmark measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Parameters of the model.
    pub params: usize,
    /// Batch size.
    pub batch: usize,
    /// Seconds of each timed training step (after one warm-up step).
    pub train_step_s: Vec<f64>,
    /// Median of `train_step_s`.
    pub train_step_median_s: f64,
    /// DDIM sampling steps.
    pub sample_steps: usize,
    /// Seconds of one DDIM sample of `batch` videos (median of `sample_runs_s`).
    pub sample_s: f64,
    /// Seconds of each timed sample.
    pub sample_runs_s: Vec<f64>,
    /// Process peak resident memory (VmHWM), MiB.
    pub peak_rss_mb: f64,
    /// Bytes of one checkpoint (model + EMA + Adam).
    pub checkpoint_bytes: u64,
    /// Checkpoint save throughput (serialise + write + fsync + rename), MB/s.
    pub checkpoint_save_mb_s: f64,
    /// Checkpoint load throughput (read + sha256 verify + deserialise into the model), MB/s.
    pub checkpoint_load_mb_s: f64,
}

/// Peak resident set size of this process in MiB (Linux `VmHWM`), 0 where unknown.
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Runs the benchmark.
pub fn bench(
    cfg: &RunConfig,
    batch: usize,
    steps: usize,
    sample_steps: usize,
    sample_repeats: usize,
    checkpoint_io: bool,
    device: &Device,
) -> Result<BenchReport, TrainError> {
    let ad = device.clone().autodiff();
    let m = &cfg.model;
    let (h, w) = (m.image_size[0], m.image_size[1]);
    let f = m.sample_per_seq - 1;
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let mut model = AvdcUnet::new(m, &ad, cfg.train.seed)?;
    let params = model
        .param_infos()
        .iter()
        .map(|p| p.shape.iter().product::<usize>())
        .sum();
    let mut adam = Adam::new(AdamConfig {
        lr: cfg.train.lr,
        ..AdamConfig::default()
    });
    let mut rng = DiffusionRng::new(0);
    let data = |shape: [usize; 4], dev: &Device| {
        Tensor::<4>::random(shape, Distribution::Uniform(0.0, 1.0), dev)
    };
    let mut ema = None;
    let mut times = Vec::new();
    for i in 0..=steps {
        let x = data([batch, 3 * f, h, w], &ad);
        let xc = data([batch, 3, h, w], &ad);
        let tokens = Tensor::<3>::random(
            [batch, m.text_len.min(77), m.task_token_channels],
            Distribution::Normal(0.0, 1.0),
            &ad,
        );
        let t0 = Instant::now();
        let loss = diffusion
            .training_loss(&model, x, xc, tokens, &mut rng)?
            .loss;
        let grads = backward(&loss, &model);
        let (updated, _) = adam.clip_and_step(model, grads)?;
        model = updated;
        let e = ema.get_or_insert_with(|| Ema::new(&model, cfg.train.ema.clone()));
        e.update(&model)?;
        let _ = loss.into_data();
        if i > 0 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);

    let eval_model = model.valid();
    let xc = data([batch, 3, h, w], device);
    let tokens = Tensor::<3>::random(
        [batch, m.text_len.min(77), m.task_token_channels],
        Distribution::Normal(0.0, 1.0),
        device,
    );
    let mut sample_runs_s = Vec::with_capacity(sample_repeats);
    for _ in 0..sample_repeats.max(1) {
        let t0 = Instant::now();
        let cached = super::CachedText::new(&eval_model);
        let out = diffusion.ddim_sample(
            &cached,
            [batch, 3 * f, h, w],
            xc.clone(),
            tokens.clone(),
            0.0,
            sample_steps,
            0.0,
            &mut rng,
            false,
        )?;
        let _ = out.out.into_data();
        sample_runs_s.push(t0.elapsed().as_secs_f64());
    }
    let mut sorted_runs = sample_runs_s.clone();
    sorted_runs.sort_by(f64::total_cmp);
    let sample_s = sorted_runs[sorted_runs.len() / 2];

    let (mut bytes, mut save_rate, mut load_rate) = (0u64, 0.0, 0.0);
    if checkpoint_io {
        let dir = std::env::temp_dir().join(format!("avdc-bench-{}", std::process::id()));
        let io = |source| TrainError::Io {
            path: dir.clone(),
            source,
        };
        let t0 = Instant::now();
        let files = [
            (state::MODEL_FILE, state::model_bytes(&model)?),
            (state::EMA_FILE, state::model_bytes(&eval_model)?),
            (state::OPTIMIZER_FILE, state::optimizer_bytes(&adam)?),
        ];
        let refs: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
        bytes = files.iter().map(|(_, b)| b.len() as u64).sum();
        let store = CheckpointStore::open(&dir)?;
        store.save(1, &refs, &serde_json::json!({}))?;
        save_rate = bytes as f64 / 1e6 / t0.elapsed().as_secs_f64();
        drop(files);
        let t0 = Instant::now();
        let ck = store.load_latest()?.ok_or_else(|| TrainError::BadState {
            path: dir.clone(),
            reason: "benchmark checkpoint vanished".into(),
        })?;
        let fresh = AvdcUnet::new(m, device, 1)?;
        let _loaded = state::load_model(fresh, &ck.files[state::MODEL_FILE], "bench model")?;
        let mut adam2 = Adam::new(AdamConfig::default());
        state::load_optimizer(
            &mut adam2,
            &eval_model,
            &ck.files[state::OPTIMIZER_FILE],
            "bench optimizer",
            device,
        )?;
        load_rate = bytes as f64 / 1e6 / t0.elapsed().as_secs_f64();
        std::fs::remove_dir_all(&dir).map_err(io)?;
    }
    Ok(BenchReport {
        params,
        batch,
        train_step_median_s: median,
        train_step_s: times,
        sample_steps,
        sample_s,
        sample_runs_s,
        peak_rss_mb: peak_rss_mb(),
        checkpoint_bytes: bytes,
        checkpoint_save_mb_s: save_rate,
        checkpoint_load_mb_s: load_rate,
    })
}
