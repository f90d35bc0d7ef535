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

use crate::diffusion::{DiffusionRng, GaussianDiffusion};
use crate::ema::Ema;
use crate::model::AvdcUnet;
use crate::optim::Adam;
use crate::trainer::TrainError;
use crate::trainer::config::RunConfig;
use crate::trainer::state;

/// What the benchmark measured.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct BenchReport {
    /// The device and its adapter ([`crate::device::DeviceInfo`]); set by the caller, which opened it.
    #[serde(default)]
    pub device: String,
    /// Threads of the pool the benchmark ran in (`--threads`, `RAYON_NUM_THREADS`, or one per core).
    pub threads: usize,
    /// Replicas the training batch was split over ([`crate::parallel`]).
    pub train_replicas: usize,
    /// Replicas the sampling batch was split over.
    pub sample_replicas: usize,
    /// Parameters of the model.
    pub params: usize,
    /// Batch size of the training steps.
    pub batch: usize,
    /// Batch size of the DDIM sample.
    pub sample_batch: usize,
    /// Seconds of each timed training step (after one warm-up step).
    pub train_step_s: Vec<f64>,
    /// Median of `train_step_s`.
    pub train_step_median_s: f64,
    /// CPU seconds (user + system, all threads) of the timed training steps together.
    pub train_cpu_s: f64,
    /// Medians of the parts of a timed training step.
    pub train_phases_s: TrainPhases,
    /// CPU seconds other processes used meanwhile ([`machine_seconds`]): near 0 on a quiet machine.
    pub train_others_cpu_s: f64,
    /// CPU seconds the hypervisor took from this VM meanwhile ([`machine_seconds`]): near 0 on a quiet
    /// host.
    #[serde(default)]
    pub train_steal_s: f64,
    /// DDIM sampling steps.
    pub sample_steps: usize,
    /// Seconds of one DDIM sample of `batch` videos (median of `sample_runs_s`).
    pub sample_s: f64,
    /// Seconds of each timed sample.
    pub sample_runs_s: Vec<f64>,
    /// CPU seconds (user + system, all threads) of the timed samples together.
    pub sample_cpu_s: f64,
    /// CPU seconds other processes used meanwhile.
    pub sample_others_cpu_s: f64,
    /// CPU seconds the hypervisor took from this VM meanwhile.
    #[serde(default)]
    pub sample_steal_s: f64,
    /// Process peak resident memory (VmHWM), MiB.
    pub peak_rss_mb: f64,
    /// The most device memory burn's allocator held after any timed step or sample (reserved pages, the
    /// figure a GPU's own tools show), MiB; `None` on a backend that does not report it (the CPU).
    #[serde(default)]
    pub device_memory_mb: Option<f64>,
    /// Bytes of one checkpoint (model + EMA + Adam).
    pub checkpoint_bytes: u64,
    /// Checkpoint save throughput (serialise + write + fsync + rename), MB/s.
    pub checkpoint_save_mb_s: f64,
    /// Checkpoint load throughput (read + sha256 verify + deserialise into the model), MB/s.
    pub checkpoint_load_mb_s: f64,
}

/// Where a training step's time goes (medians over the timed steps, seconds).
#[derive(Debug, Clone, Copy, Serialize, serde::Deserialize)]
pub struct TrainPhases {
    /// Forward and backward of the batch (over the replicas), gradients summed.
    pub loss_and_grads: f64,
    /// Gradient norm, clip and Adam step.
    pub clip_and_adam: f64,
    /// EMA update (a skip on most steps).
    pub ema: f64,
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

/// CPU seconds (user + system) this process has used so far, all threads, those that ended included
/// (`/proc/self/stat`, in the kernel's 100 Hz clock ticks); 0 where unknown.
pub fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the command name (which may hold spaces, and ends at the last ')'): state is field 3,
    // utime and stime are fields 14 and 15.
    let Some(rest) = stat.rfind(')').map(|i| &stat[i + 1..]) else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

/// The machine's CPU seconds so far, from `/proc/stat` (100 Hz ticks, all CPUs): `(busy, steal)`; zeros where
/// unknown. `busy` is every process's time (all but idle, iowait and steal): its difference to
/// [`cpu_seconds`] over a timed part is what *other* processes took meanwhile. `steal` is the time the
/// hypervisor gave this VM's CPUs to something else while they had work (0 on bare metal): the host's other
/// guests, which the VM never sees as processes. A figure taken while either was large is not one of this
/// machine's speed.
pub fn machine_seconds() -> (f64, f64) {
    std::fs::read_to_string("/proc/stat").map_or((0.0, 0.0), |stat| stat_seconds(&stat))
}

/// [`machine_seconds`] of the text of `/proc/stat`.
fn stat_seconds(stat: &str) -> (f64, f64) {
    let Some(cpu) = stat.lines().find(|l| l.starts_with("cpu ")) else {
        return (0.0, 0.0);
    };
    let v: Vec<f64> = cpu
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal (guest time is already in user).
    let busy: f64 = v
        .iter()
        .take(7)
        .enumerate()
        .filter(|(i, _)| *i != 3 && *i != 4)
        .map(|(_, x)| x)
        .sum();
    let steal = v.get(7).copied().unwrap_or(0.0);
    (busy / 100.0, steal / 100.0)
}

/// Text tokens per sample of the benchmark's random conditioning: CLIP's padded length.
const BENCH_TEXT_LEN: usize = 77;

/// Runs the benchmark.
pub fn bench(
    cfg: &RunConfig,
    opts: BenchOptions,
    device: &Device,
) -> Result<BenchReport, TrainError> {
    let BenchOptions {
        batch,
        sample_batch,
        steps,
        sample_steps,
        sample_repeats,
        checkpoint_io,
    } = opts;
    let sample_repeats = sample_repeats.max(1);
    let ad = device.clone().autodiff();
    let unet = cfg.unet(cfg.text.token_width_or_documented());
    let m = &unet;
    let (h, w) = (m.image_size[0], m.image_size[1]);
    let f = m.sample_per_seq - 1;
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let mut model = AvdcUnet::new(m, &ad, cfg.train.seed)?;
    let params = model
        .param_infos()
        .iter()
        .map(|p| p.shape.iter().product::<usize>())
        .sum();
    let mut adam = Adam::new(cfg.train.optimizer.clone());
    let mut rng = DiffusionRng::new(0);
    let data = |shape: [usize; 4], dev: &Device| {
        Tensor::<4>::random(shape, Distribution::Uniform(0.0, 1.0), dev)
    };
    let mut ema = None;
    let mut times = Vec::new();
    let mut replicas = 1;
    let mut phases: [Vec<f64>; 3] = Default::default();
    let mut cpu0 = 0.0;
    let mut busy0 = 0.0;
    let mut steal0 = 0.0;
    // A GPU runs the queued work later: every timed part ends by waiting for it (a no-op on the CPU).
    let sync = || {
        device
            .sync()
            .map_err(|e| TrainError::Backend(format!("device sync: {e:?}")))
    };
    let mut device_memory: Option<u64> = None;
    let mut note_memory = || {
        if let Some(u) = device.memory_pool_usage() {
            device_memory = Some(device_memory.unwrap_or(0).max(u.bytes_reserved));
        }
    };
    for i in 0..=steps {
        let x = data([batch, 3 * f, h, w], &ad);
        let xc = data([batch, 3, h, w], &ad);
        let tokens = Tensor::<3>::random(
            [batch, BENCH_TEXT_LEN, m.task_token_channels],
            Distribution::Normal(0.0, 1.0),
            &ad,
        );
        if i == 1 {
            cpu0 = cpu_seconds();
            (busy0, steal0) = machine_seconds();
        }
        let t0 = Instant::now();
        let part = crate::trainer::step::loss_and_grads(
            &model,
            &diffusion,
            x,
            xc,
            tokens,
            &mut rng,
            1,
            &[],
        )?;
        replicas = part.replicas;
        let grads = part.grads;
        sync()?;
        let t1 = Instant::now();
        let (updated, _) = adam.clip_and_step(model, grads)?;
        model = updated;
        sync()?;
        let t2 = Instant::now();
        let e = ema.get_or_insert_with(|| Ema::new(&model, cfg.train.ema.clone()));
        e.update(&model)?;
        sync()?;
        note_memory();
        if i > 0 {
            times.push(t0.elapsed().as_secs_f64());
            phases[0].push((t1 - t0).as_secs_f64());
            phases[1].push((t2 - t1).as_secs_f64());
            phases[2].push(t2.elapsed().as_secs_f64());
        }
    }
    let train_cpu_s = cpu_seconds() - cpu0;
    let [p0, p1, p2] = phases;
    let train_phases_s = TrainPhases {
        loss_and_grads: median(p0),
        clip_and_adam: median(p1),
        ema: median(p2),
    };
    let (busy1, steal1) = machine_seconds();
    let train_others_cpu_s = (busy1 - busy0 - train_cpu_s).max(0.0);
    let train_steal_s = (steal1 - steal0).max(0.0);
    let train_step_median_s = median(times.clone());

    let eval_model = model.valid();
    let xc = data([sample_batch, 3, h, w], device);
    let tokens = Tensor::<3>::random(
        [sample_batch, BENCH_TEXT_LEN, m.task_token_channels],
        Distribution::Normal(0.0, 1.0),
        device,
    );
    let mut sample_runs_s = Vec::with_capacity(sample_repeats);
    let cpu0 = cpu_seconds();
    let (busy0, steal0) = machine_seconds();
    let mut sample_replicas = 1;
    for _ in 0..sample_repeats.max(1) {
        let t0 = Instant::now();
        let split = crate::parallel::BatchSplit::new(sample_batch, device, || {
            crate::denoise::CachingDenoiser::new(&eval_model)
        });
        sample_replicas = split.replicas();
        let out = diffusion.ddim_sample(
            &split,
            [sample_batch, 3 * f, h, w],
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
        note_memory();
    }
    let sample_cpu_s = cpu_seconds() - cpu0;
    let (busy1, steal1) = machine_seconds();
    let sample_others_cpu_s = (busy1 - busy0 - sample_cpu_s).max(0.0);
    let sample_steal_s = (steal1 - steal0).max(0.0);
    let sample_s = median(sample_runs_s.clone());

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
        let mut adam2 = Adam::new(cfg.train.optimizer.clone());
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
    let device_memory_mb = device_memory.map(|b| b as f64 / (1024.0 * 1024.0));
    Ok(BenchReport {
        device: String::new(),
        device_memory_mb,
        threads: rayon::current_num_threads(),
        train_replicas: replicas,
        sample_replicas,
        train_cpu_s,
        train_phases_s,
        train_others_cpu_s,
        train_steal_s,
        sample_cpu_s,
        sample_others_cpu_s,
        sample_steal_s,
        params,
        batch,
        sample_batch,
        train_step_median_s,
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

/// What one benchmark round measures (the arguments of [`bench`] but the config and the device).
#[derive(Debug, Clone, Copy)]
pub struct BenchOptions {
    /// Batch size of the training steps.
    pub batch: usize,
    /// Batch size of the DDIM sample.
    pub sample_batch: usize,
    /// Timed training steps per round (after one warm-up step).
    pub steps: usize,
    /// DDIM steps of the timed sample.
    pub sample_steps: usize,
    /// Timed samples per round.
    pub sample_repeats: usize,
    /// Also time a checkpoint save and load.
    pub checkpoint_io: bool,
}

/// The machine a series ran on.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    /// CPU model (`/proc/cpuinfo`), empty where unknown.
    pub cpu: String,
    /// Logical CPUs this process may run on.
    pub cpus: usize,
}

impl Machine {
    /// This machine.
    pub fn this() -> Machine {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_default();
        Machine {
            cpu,
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

/// One thread count's figures over all rounds of a series.
#[derive(Debug, Clone, Serialize)]
pub struct ThreadSummary {
    /// Threads.
    pub threads: usize,
    /// Median over every timed training step of every round, seconds.
    pub train_step_s: f64,
    /// CPU seconds per training step (all threads).
    pub train_cpu_s_per_step: f64,
    /// Training samples per second (`batch / train_step_s`).
    pub train_samples_per_s: f64,
    /// Median DDIM sample over every round, seconds.
    pub sample_s: f64,
    /// CPU seconds per DDIM sample.
    pub sample_cpu_s: f64,
    /// `train_step_s` of the series' first thread count divided by this one's (> 1: faster).
    pub train_speedup: f64,
    /// The same for the sample.
    pub sample_speedup: f64,
    /// CPU seconds other processes took while this thread count was timed (all rounds): a figure is only
    /// this machine's if this is small next to the timed seconds.
    pub others_cpu_s: f64,
    /// CPU seconds the hypervisor took from this VM meanwhile (all rounds): the same test for the host.
    pub steal_s: f64,
}

/// A benchmark series: rounds at each thread count, interleaved (round 1 at every count, then round 2, ...),
/// so that a change of the machine's load or clock during the series touches every count alike.
#[derive(Debug, Clone, Serialize)]
pub struct SeriesReport {
    /// The machine.
    pub machine: Machine,
    /// Batch size of the training steps.
    pub batch: usize,
    /// Batch size of the DDIM samples.
    pub sample_batch: usize,
    /// Rounds at each thread count.
    pub rounds: usize,
    /// Per thread count, in the order given.
    pub summary: Vec<ThreadSummary>,
    /// Every round: `(round, report)`, in the order run.
    pub runs: Vec<(usize, BenchReport)>,
}

/// The median (of an even count, the mean of the middle two: the upper one alone made two timed steps
/// report the slower).
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// Runs `rounds` rounds at each of `threads`, every run a fresh process: `exe` with `args` (a `bench`
/// command line that runs one configuration and prints its [`BenchReport`] as JSON) plus `--threads N`.
///
/// Why processes: a run leaves the allocator's heap behind, and in one process the configuration that ran
/// second was measured slower (bridge batch 1 at two threads: 25–29 s after a one-thread run, 22 s first);
/// a fresh process also makes `peak_rss_mb` the run's own.
pub fn series(
    exe: &std::path::Path,
    args: &[std::ffi::OsString],
    opts: BenchOptions,
    threads: &[usize],
    rounds: usize,
) -> Result<SeriesReport, TrainError> {
    let mut runs = Vec::new();
    for round in 0..rounds.max(1) {
        for &n in threads {
            let out = std::process::Command::new(exe)
                .args(args)
                .arg("--threads")
                .arg(n.max(1).to_string())
                .stderr(std::process::Stdio::inherit())
                .output()
                .map_err(|source| TrainError::Io {
                    path: exe.to_path_buf(),
                    source,
                })?;
            if !out.status.success() {
                return Err(TrainError::Backend(format!(
                    "benchmark run at {n} thread(s) failed ({})",
                    out.status
                )));
            }
            let r: BenchReport = serde_json::from_slice(&out.stdout).map_err(|e| {
                TrainError::Backend(format!(
                    "benchmark run at {n} thread(s) printed no report: {e}"
                ))
            })?;
            runs.push((round, r));
        }
    }
    Ok(summarize(opts, threads, rounds, runs))
}

/// The series' summary of `runs`.
pub fn summarize(
    opts: BenchOptions,
    threads: &[usize],
    rounds: usize,
    runs: Vec<(usize, BenchReport)>,
) -> SeriesReport {
    let mut summary: Vec<ThreadSummary> = threads
        .iter()
        .map(|&n| {
            let mine: Vec<&BenchReport> = runs
                .iter()
                .map(|(_, r)| r)
                .filter(|r| r.threads == n.max(1))
                .collect();
            let steps: usize = mine.iter().map(|r| r.train_step_s.len()).sum();
            let samples: usize = mine.iter().map(|r| r.sample_runs_s.len()).sum();
            let train_step_s = median(mine.iter().flat_map(|r| r.train_step_s.clone()).collect());
            ThreadSummary {
                threads: n.max(1),
                train_step_s,
                train_cpu_s_per_step: mine.iter().map(|r| r.train_cpu_s).sum::<f64>()
                    / steps.max(1) as f64,
                train_samples_per_s: opts.batch as f64 / train_step_s,
                sample_s: median(mine.iter().flat_map(|r| r.sample_runs_s.clone()).collect()),
                sample_cpu_s: mine.iter().map(|r| r.sample_cpu_s).sum::<f64>()
                    / samples.max(1) as f64,
                train_speedup: f64::NAN,
                sample_speedup: f64::NAN,
                others_cpu_s: mine
                    .iter()
                    .map(|r| r.train_others_cpu_s + r.sample_others_cpu_s)
                    .sum(),
                steal_s: mine
                    .iter()
                    .map(|r| r.train_steal_s + r.sample_steal_s)
                    .sum(),
            }
        })
        .collect();
    if let Some((t0, s0)) = summary.first().map(|s| (s.train_step_s, s.sample_s)) {
        for s in &mut summary {
            s.train_speedup = t0 / s.train_step_s;
            s.sample_speedup = s0 / s.sample_s;
        }
    }
    SeriesReport {
        machine: Machine::this(),
        batch: opts.batch,
        sample_batch: opts.sample_batch,
        rounds: rounds.max(1),
        summary,
        runs,
    }
}

impl SeriesReport {
    /// The summary as a plain-text table (one line per thread count).
    pub fn table(&self) -> String {
        let mut out = format!(
            "machine: {} ({} CPUs); train batch {}, DDIM batch {}; {} round(s) per thread count, interleaved\n\
             threads  train step s  cpu s/step  samples/s  speed-up    DDIM s  cpu s  speed-up  others' cpu s  steal s\n",
            if self.machine.cpu.is_empty() {
                "unknown CPU"
            } else {
                &self.machine.cpu
            },
            self.machine.cpus,
            self.batch,
            self.sample_batch,
            self.rounds
        );
        if let Some((_, first)) = self.runs.first() {
            let memory = self
                .runs
                .iter()
                .filter_map(|(_, r)| r.device_memory_mb)
                .reduce(f64::max);
            out.insert_str(
                0,
                &format!(
                    "device {}{}\n",
                    first.device,
                    memory.map_or(String::new(), |m| format!(
                        "; device memory held at most {m:.0} MiB"
                    ))
                ),
            );
        }
        for s in &self.summary {
            out += &format!(
                "{:>7}  {:>12.3}  {:>10.2}  {:>9.2}  {:>8.2}  {:>8.3}  {:>5.2}  {:>8.2}  {:>13.1}  {:>7.1}\n",
                s.threads,
                s.train_step_s,
                s.train_cpu_s_per_step,
                s.train_samples_per_s,
                s.train_speedup,
                s.sample_s,
                s.sample_cpu_s,
                s.sample_speedup,
                s.others_cpu_s,
                s.steal_s
            );
        }
        out
    }
}

/// One operation's time at each thread count of an [`ops_series`].
#[derive(Debug, Clone, Serialize)]
pub struct OpTimes {
    /// What was timed (and at which shape).
    pub op: String,
    /// Median seconds per call at each thread count, in the series' order.
    pub seconds: Vec<f64>,
    /// `seconds[0] / seconds[i]`: the speed-up over the first thread count.
    pub speedup: Vec<f64>,
    /// Parallel efficiency `speedup · threads[0] / threads[i]`: 1 is perfect scaling, 1/`threads` none.
    pub efficiency: Vec<f64>,
}

/// Per-operation parallel scaling of a preset at one batch: each operation timed at every thread count.
#[derive(Debug, Clone, Serialize)]
pub struct OpsReport {
    /// The machine.
    pub machine: Machine,
    /// Batch size.
    pub batch: usize,
    /// Thread counts.
    pub threads: Vec<usize>,
    /// Calls timed per operation, thread count and round (the median is reported).
    pub repeats: usize,
    /// Every operation.
    pub ops: Vec<OpTimes>,
}

impl OpsReport {
    /// The report as a plain-text table: seconds, speed-up and efficiency per thread count.
    pub fn table(&self) -> String {
        let mut out = format!(
            "machine: {} ({} CPUs); batch {}; median of {} call(s); efficiency = t(first) / (t(N) · N / first)\n{:<44}",
            if self.machine.cpu.is_empty() {
                "unknown CPU"
            } else {
                &self.machine.cpu
            },
            self.machine.cpus,
            self.batch,
            self.repeats,
            "op"
        );
        for t in &self.threads {
            out += &format!("  {:>9}", format!("{t} thr s"));
        }
        for t in self.threads.iter().skip(1) {
            out += &format!("  {:>10}", format!("x{t} / eff"));
        }
        out.push('\n');
        for o in &self.ops {
            out += &format!("{:<44}", o.op);
            for s in &o.seconds {
                out += &format!("  {s:>9.4}");
            }
            for i in 1..o.seconds.len() {
                out += &format!("  {:>5.2}/{:>4.2}", o.speedup[i], o.efficiency[i]);
            }
            out.push('\n');
        }
        out
    }
}

/// Times the parts of a training step — the UNet forward, forward + backward with the whole batch on every
/// thread (no replicas), the text conditioning (the Perceiver, forward + backward: the share of a step that no
/// conv kernel touches), the clipped Adam step, the fused kernels at the preset's top-level shape and the
/// spatial conv at its deepest level — at each of `threads`, `repeats` calls each (after one warm-up),
/// interleaving the thread counts.
///
/// Why: the whole-step figures of [`series`] show whether more threads pay; these show which operation
/// stops scaling, at a thread count a two-core CI machine cannot show (a 16-core machine's `--threads
/// 1,2,4,8,16`).
pub fn ops_series(
    cfg: &RunConfig,
    batch: usize,
    threads: &[usize],
    repeats: usize,
    device: &Device,
) -> Result<OpsReport, TrainError> {
    use crate::kernels::cpu::{self, SpatialShape, TemporalShape};
    use crate::kernels::norm::{self, NormShape};
    let pools = threads
        .iter()
        .map(|&n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n.max(1))
                .build()
                .map_err(|e| TrainError::Backend(format!("a pool of {n} threads: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let ad = device.clone().autodiff();
    let unet = cfg.unet(cfg.text.token_width_or_documented());
    let m = &unet;
    let (h, w) = (m.image_size[0], m.image_size[1]);
    let f = m.sample_per_seq - 1;
    let c = m.model_channels;
    let diffusion = GaussianDiffusion::new(cfg.diffusion.clone())?;
    let model = AvdcUnet::new(m, &ad, cfg.train.seed)?;
    let eval_model = model.valid();
    let rand = |shape: [usize; 4], dev: &Device| {
        Tensor::<4>::random(shape, Distribution::Uniform(0.0, 1.0), dev)
    };
    let tok = |dev: &Device| {
        Tensor::<3>::random(
            [batch, BENCH_TEXT_LEN, m.task_token_channels],
            Distribution::Normal(0.0, 1.0),
            dev,
        )
    };
    let host = |n: usize, seed: u64| -> Vec<f32> {
        let mut r = DiffusionRng::new(seed);
        r.normal_vec(n)
    };
    let spatial = SpatialShape {
        b: batch,
        ci: c,
        f,
        h,
        w,
        co: c,
        k: 3,
        s: 1,
    };
    let temporal = TemporalShape {
        b: batch,
        c,
        f,
        p: h * w,
        kt: 3,
    };
    // The deepest level's conv: many channels on a small image, one column block (gemm's own split).
    let deep_c = m.level_channels().last().copied().unwrap_or(c);
    let down = 1usize << m.channel_mult.len().saturating_sub(1);
    let deep = SpatialShape {
        ci: deep_c,
        co: deep_c,
        h: h / down,
        w: w / down,
        ..spatial
    };
    let (deep_x, deep_w, deep_b) = (
        host(deep.x_len(), 7),
        host(deep_c * deep_c * 9, 8),
        host(deep_c, 9),
    );
    let deep_dy = host(deep.out_len(), 10);
    let gn = NormShape {
        n: batch,
        c,
        s: f * h * w,
        groups: 32,
    };
    let (sx, sw, sb) = (host(spatial.x_len(), 1), host(c * c * 9, 2), host(c, 3));
    let sdy = host(spatial.out_len(), 4);
    let (tw, tb) = (host(c * c * 3, 5), host(c, 6));
    let (gw, gb) = (vec![1.0f32; c], vec![0.0f32; c]);
    let mut adam = Adam::new(cfg.train.optimizer.clone());
    let mut rng = DiffusionRng::new(0);
    // One set of gradients for the Adam timing (the step's cost does not depend on their values).
    let grads_src = {
        let loss = diffusion
            .training_loss(
                &model,
                rand([batch, 3 * f, h, w], &ad),
                rand([batch, 3, h, w], &ad),
                tok(&ad),
                &mut rng,
            )?
            .loss;
        crate::optim::backward(&loss, &model)
    };
    let mut adam_model = Some(model.clone());
    let mut grads_cell = Some(grads_src);
    let names = [
        format!("unet forward (b{batch})"),
        format!("unet forward + backward (b{batch}, no replicas)"),
        format!("text conditioning (Perceiver) fwd + bwd (b{batch})"),
        "clip + adam step (all parameters)".to_string(),
        format!("spatial conv 3x3 fwd {c}->{c} {f}x{h}x{w}"),
        format!("spatial conv 3x3 bwd {c}->{c} {f}x{h}x{w}"),
        format!("temporal conv k3 fwd {c} {f}x{h}x{w}"),
        format!("temporal conv k3 bwd {c} {f}x{h}x{w}"),
        format!("group norm fwd + bwd {c}/32 {f}x{h}x{w}"),
        format!(
            "spatial conv 3x3 fwd {deep_c}->{deep_c} {f}x{}x{}",
            deep.h, deep.w
        ),
        format!(
            "spatial conv 3x3 bwd {deep_c}->{deep_c} {f}x{}x{}",
            deep.h, deep.w
        ),
    ];
    let mut times = vec![vec![Vec::<f64>::new(); threads.len()]; names.len()];
    let mut err = None;
    for rep in 0..=repeats.max(1) {
        for (ti, pool) in pools.iter().enumerate() {
            pool.install(|| {
                let mut time = |op: usize, run: &mut dyn FnMut() -> Result<(), TrainError>| {
                    let t0 = Instant::now();
                    if let Err(e) = run() {
                        err.get_or_insert(e);
                    }
                    if rep > 0 {
                        times[op][ti].push(t0.elapsed().as_secs_f64());
                    }
                };
                time(0, &mut || {
                    let out = eval_model
                        .forward(
                            rand([batch, 3 * f, h, w], device),
                            rand([batch, 3, h, w], device),
                            Tensor::<1, burn::tensor::Int>::zeros([batch], device),
                            tok(device),
                        )
                        .map_err(|e| crate::diffusion::DiffusionError::Model(Box::new(e)))?;
                    let _ = out.into_data();
                    Ok(())
                });
                time(1, &mut || {
                    let loss = diffusion
                        .training_loss(
                            &model,
                            rand([batch, 3 * f, h, w], &ad),
                            rand([batch, 3, h, w], &ad),
                            tok(&ad),
                            &mut rng,
                        )?
                        .loss;
                    let g = crate::optim::backward(&loss, &model);
                    drop(g);
                    Ok(())
                });
                time(2, &mut || {
                    let task = model
                        .task_embedding(tok(&ad))
                        .map_err(|e| crate::diffusion::DiffusionError::Model(Box::new(e)))?;
                    let g = crate::optim::backward(&task.sum(), &model);
                    drop(g);
                    Ok(())
                });
                time(3, &mut || {
                    let (Some(mdl), Some(g)) = (adam_model.take(), grads_cell.take()) else {
                        return Ok(());
                    };
                    // The same gradients again next time: a clone shares their buffers.
                    let mut keep = burn::optim::GradientsParams::new();
                    struct Copy<'a>(
                        &'a burn::optim::GradientsParams,
                        &'a mut burn::optim::GradientsParams,
                    );
                    impl burn::module::ModuleVisitor for Copy<'_> {
                        fn visit_float<const D: usize>(
                            &mut self,
                            p: &burn::module::Param<Tensor<D>>,
                        ) {
                            if let Some(g) = self.0.get::<D>(p.id) {
                                self.1.register(p.id, g);
                            }
                        }
                    }
                    mdl.visit(&mut Copy(&g, &mut keep));
                    let (updated, _) = adam.clip_and_step(mdl, g)?;
                    adam_model = Some(updated);
                    grads_cell = Some(keep);
                    Ok(())
                });
                time(4, &mut || {
                    let _ = cpu::spatial_forward(&spatial, &sx, &sw, &sb);
                    Ok(())
                });
                time(5, &mut || {
                    let _ = cpu::spatial_backward(&spatial, &sx, &sw, &sdy, true);
                    Ok(())
                });
                time(6, &mut || {
                    let _ = cpu::temporal_forward(&temporal, &sx, &tw, &tb);
                    Ok(())
                });
                time(7, &mut || {
                    let _ = cpu::temporal_backward(&temporal, &sx, &tw, &sdy, true);
                    Ok(())
                });
                time(8, &mut || {
                    let (y, mean, rstd) = norm::forward(&gn, &sx, &gw, &gb, 1e-5);
                    let _ = norm::backward(&gn, &sx, &gw, &mean, &rstd, &y);
                    Ok(())
                });
                time(9, &mut || {
                    let _ = cpu::spatial_forward(&deep, &deep_x, &deep_w, &deep_b);
                    Ok(())
                });
                time(10, &mut || {
                    let _ = cpu::spatial_backward(&deep, &deep_x, &deep_w, &deep_dy, true);
                    Ok(())
                });
            });
            if let Some(e) = err.take() {
                return Err(e);
            }
        }
    }
    let ops = names
        .into_iter()
        .zip(times)
        .map(|(op, per_thread)| {
            let seconds: Vec<f64> = per_thread.into_iter().map(median).collect();
            let speedup: Vec<f64> = seconds.iter().map(|s| seconds[0] / s).collect();
            let efficiency = speedup
                .iter()
                .zip(threads)
                .map(|(s, &t)| s * threads[0].max(1) as f64 / t.max(1) as f64)
                .collect();
            OpTimes {
                op,
                seconds,
                speedup,
                efficiency,
            }
        })
        .collect();
    Ok(OpsReport {
        machine: Machine::this(),
        batch,
        threads: threads.iter().map(|t| (*t).max(1)).collect(),
        repeats: repeats.max(1),
        ops,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn proc_stat_busy_time_leaves_out_idle_iowait_and_steal_which_is_counted_apart() {
        // user nice system idle iowait irq softirq steal guest guest_nice, in 100 Hz ticks.
        let stat = "cpu  1000 20 300 5000 40 5 6 700 0 0\ncpu0 500 10 150 2500 20 2 3 350 0 0\n";
        let (busy, steal) = super::stat_seconds(stat);
        assert!(
            (busy - (1000.0 + 20.0 + 300.0 + 5.0 + 6.0) / 100.0).abs() < 1e-9,
            "{busy}"
        );
        assert!((steal - 7.0).abs() < 1e-9, "{steal}");
        assert_eq!(super::stat_seconds("intr 1 2 3\n"), (0.0, 0.0));
    }

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(super::median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(super::median(vec![4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(super::median(Vec::new()).is_nan());
    }
}
