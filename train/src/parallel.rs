//! Batch parallelism on the CPU: a step's batch is split into contiguous slices, one per *replica*, and each
//! replica runs its whole forward (and backward) on a thread of its own, with every op inside single-threaded.
//!
//! Why this grain: parallelising op by op — gemm splitting each matrix over the rayon pool, burn-flex's
//! element-wise ops, GroupNorm over groups — made two threads *slower* than one on the tiny preset. A training
//! step is hundreds of ops of a few milliseconds; every one of them forks, joins and wakes the other thread,
//! and the idle thread spins and yields in between (`perf`: a fifth of the two-thread step in the scheduler
//! and `sched_yield`). Whole samples are independent until the gradients are summed, which is what two
//! single-threaded processes side by side already showed: each ran at full speed. So a replica shares nothing
//! with the others during its forward and backward; the only synchronisation is the sum of the gradients
//! at the end (and, for sampling, the concatenation of the predictions).
//!
//! How threads are budgeted: with `T` threads in the calling rayon pool (the global one: `RAYON_NUM_THREADS`
//! or `--threads`) and a batch of `B`, there are `R = min(B, T)` replicas, replica `i` running inside its own
//! rayon pool of `T/R` threads (the first `T mod R` get one more). Inside such a pool
//! `rayon::current_num_threads()` is its size, so gemm, burn-flex and the fused kernels parallelise only
//! within that budget, and never oversubscribe the cores. A batch of one on many threads (the Bridge step
//! at batch 1) is one replica with every thread: then the kernels' own parallelism is what there is. This is
//! the CPU's grain only: on a GPU the whole batch is one replica, since a GPU runs the batch in each kernel.
//!
//! What it changes numerically: nothing but the order of float sums. The loss of a batch is the mean over its
//! samples of each sample's mean, so with slices of `n_r` samples it is `Σ_r (n_r / B)·loss_r`, and the
//! gradient likewise; the random draws (CFG mask, timesteps, noise) are made for the whole batch on the
//! calling thread, in the same order as with one replica. With `R = 1` the step is exactly the unsplit one;
//! with `R > 1` the gradient is summed over replicas in replica order, so a fixed thread count gives the same
//! bits on every run (and an exact resume), and another thread count agrees within float rounding.
//!
//! Memory: each replica holds the activations of its own slice (together, those of the batch, as before) and
//! one set of gradients (`R` sets before the sum: `R × parameters × 4` bytes).

use std::collections::HashMap;
use std::ops::Range;
use std::sync::{Arc, Mutex, OnceLock};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Int, Tensor};

use crate::diffusion::Denoiser;

/// The replica pools for `(threads of the caller's pool, replicas)`, made once and kept for the process.
type PoolSet = Arc<Vec<rayon::ThreadPool>>;

fn pool_cache() -> &'static Mutex<HashMap<(usize, usize), PoolSet>> {
    static CACHE: OnceLock<Mutex<HashMap<(usize, usize), PoolSet>>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// Threads of replica `i` of `r` sharing `threads`.
fn threads_of(threads: usize, r: usize, i: usize) -> usize {
    threads / r + usize::from(i < threads % r)
}

/// Replicas for a batch of `batch` on `threads` threads: `min(batch, threads)`, at least one.
fn replicas_for(batch: usize, threads: usize) -> usize {
    batch.min(threads).max(1)
}

/// The contiguous slices of `0..batch` for `r` replicas: sizes differ by at most one, larger ones first.
fn slices(batch: usize, r: usize) -> Vec<Range<usize>> {
    let r = r.clamp(1, batch.max(1));
    let mut out = Vec::with_capacity(r);
    let mut start = 0;
    for i in 0..r {
        let n = batch / r + usize::from(i < batch % r);
        out.push(start..start + n);
        start += n;
    }
    out
}

/// The pools of `r` replicas sharing `threads` threads (each at least one), made once per process; none for
/// one replica (it runs in the calling pool).
fn replica_pools(threads: usize, r: usize) -> Option<PoolSet> {
    if r <= 1 {
        return None;
    }
    let mut cache = pool_cache().lock().unwrap_or_else(|e| e.into_inner());
    let pools = cache.entry((threads, r)).or_insert_with(|| {
        Arc::new(
            (0..r)
                .map(|i| {
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(threads_of(threads, r, i).max(1))
                        .thread_name(move |k| format!("avdc-replica-{i}.{k}"))
                        .build()
                        .expect("a replica's thread pool (out of threads?)")
                })
                .collect(),
        )
    });
    Some(pools.clone())
}

/// How a batch of `batch` samples is spread over the threads of the calling pool.
#[derive(Debug, Clone)]
pub struct Split {
    /// One slice of the batch per replica.
    pub slices: Vec<Range<usize>>,
    pools: Option<PoolSet>,
}

/// The threads a batch on `device` is split over: the calling pool's on the CPU, one on a GPU. A GPU runs the
/// whole batch in each kernel; replicas there would only shrink every kernel, enqueue from several threads at
/// once and compile each kernel again for the smaller shape.
fn threads_for(device: &Device) -> usize {
    if crate::device::is_cpu(device) {
        rayon::current_num_threads()
    } else {
        1
    }
}

impl Split {
    /// The split of a batch of `batch` on `device`: at the calling pool's thread count on the CPU, one
    /// replica on a GPU.
    pub fn for_batch(batch: usize, device: &Device) -> Split {
        Self::with_threads(batch, threads_for(device))
    }

    /// The split of a batch of `batch` over `threads` threads (`R = min(batch, threads)` replicas).
    pub fn with_threads(batch: usize, threads: usize) -> Split {
        let threads = threads.max(1);
        let r = replicas_for(batch, threads);
        Split {
            slices: slices(batch, r),
            pools: replica_pools(threads, r),
        }
    }

    /// The split of a batch of `batch` over `n` devices (data parallel): `n` equal slices, replica `i` for
    /// device `i`, each in a pool of its share of the calling pool's threads (at least one). `batch` must be a
    /// multiple of `n` (the trainer checks it first, naming both numbers).
    pub fn over_devices(batch: usize, n: usize) -> Split {
        let threads = rayon::current_num_threads().max(1);
        let n = n.max(1);
        Split {
            slices: slices(batch, n),
            pools: replica_pools(threads, n),
        }
    }

    /// Number of replicas.
    pub fn replicas(&self) -> usize {
        self.slices.len()
    }

    /// Runs `job(i, slice_i)` for every replica, each inside its own pool, and returns the results in replica
    /// order. With one replica the job runs on the calling thread, in the calling pool.
    pub fn run<T: Send>(&self, job: impl Fn(usize, Range<usize>) -> T + Sync) -> Vec<T> {
        let Some(pools) = &self.pools else {
            return vec![job(0, self.slices[0].clone())];
        };
        let job = &job;
        std::thread::scope(|s| {
            let handles: Vec<_> = pools
                .iter()
                .zip(&self.slices)
                .enumerate()
                .map(|(i, (pool, slice))| {
                    let slice = slice.clone();
                    s.spawn(move || pool.install(|| job(i, slice)))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect()
        })
    }
}

/// `module` with every trainable parameter a new autodiff leaf over the same values (same ids, no copy of
/// the data), so that replicas build separate autodiff graphs: burn merges the graphs of ops that share a
/// tracked tensor, and one replica's backward must not walk (or clean up) another's.
pub fn fresh_leaves<M: Module>(module: M) -> M {
    struct Fresh;
    impl ModuleMapper for Fresh {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (id, tensor, mapper) = param.consume();
            if !(tensor.is_autodiff() && tensor.is_require_grad()) {
                return Param::from_mapped_value(id, tensor, mapper);
            }
            let checkpointing = tensor.gradient_checkpointing_strategy();
            let mut fresh = Tensor::from_inner(tensor.inner());
            if let Some(s) = checkpointing {
                fresh = fresh.with_gradient_checkpointing_strategy(s);
            }
            Param::from_mapped_value(id, fresh.require_grad(), mapper)
        }
    }
    module.map(&mut Fresh)
}

/// The element-wise sum of the replicas' gradients, parameter by parameter, added in replica order on the
/// device of the first replica's gradient (data parallel: each other replica's gradient is moved there first).
pub fn sum_grads<M: Module>(module: &M, parts: Vec<GradientsParams>) -> GradientsParams {
    struct Sum {
        parts: Vec<GradientsParams>,
        out: GradientsParams,
    }
    impl ModuleVisitor for Sum {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let mut acc: Option<Tensor<D>> = None;
            for p in self.parts.iter_mut() {
                if let Some(g) = p.remove::<D>(param.id) {
                    acc = Some(match acc {
                        None => g,
                        Some(a) => {
                            let device = a.device();
                            a + g.to_device(&device)
                        }
                    });
                }
            }
            if let Some(a) = acc {
                self.out.register(param.id, a);
            }
        }
    }
    let mut parts = parts;
    if parts.len() == 1 {
        return parts.pop().expect("one part");
    }
    let mut sum = Sum {
        parts,
        out: GradientsParams::new(),
    };
    module.visit(&mut sum);
    sum.out
}

/// A [`Denoiser`] that splits every call's batch over replicas ([`Split`]), replica `i` calling its own
/// denoiser `parts[i]` (each may keep per-replica state, such as a text cache), and concatenates the results.
pub struct BatchSplit<D> {
    parts: Vec<Mutex<D>>,
    threads: usize,
}

impl<D: Denoiser + Send> BatchSplit<D> {
    /// Up to `min(batch, threads)` denoisers made by `make`, at the calling pool's thread count on the CPU
    /// (one on a GPU: [`Split::for_batch`]).
    pub fn new(batch: usize, device: &Device, make: impl Fn() -> D) -> Self {
        let threads = threads_for(device);
        Self {
            parts: (0..replicas_for(batch, threads))
                .map(|_| Mutex::new(make()))
                .collect(),
            threads,
        }
    }

    /// Replicas a call with the batch given to [`BatchSplit::new`] runs on.
    pub fn replicas(&self) -> usize {
        self.parts.len()
    }
}

impl<D: Denoiser + Send> Denoiser for BatchSplit<D> {
    type Error = D::Error;

    fn predict_v(
        &self,
        x_t: Tensor<4>,
        t: Tensor<1, Int>,
        x_cond: Tensor<4>,
        tokens: Tensor<3>,
    ) -> Result<Tensor<4>, D::Error> {
        let b = x_t.dims()[0];
        let split = Split::with_threads(b, self.threads);
        let lock = |i: usize| self.parts[i].lock().unwrap_or_else(|e| e.into_inner());
        if split.replicas() == 1 || split.replicas() > self.parts.len() {
            return lock(0).predict_v(x_t, t, x_cond, tokens);
        }
        let outs = split.run(|i, r| {
            let n = r.len();
            lock(i).predict_v(
                x_t.clone().narrow(0, r.start, n),
                t.clone().narrow(0, r.start, n),
                x_cond.clone().narrow(0, r.start, n),
                tokens.clone().narrow(0, r.start, n),
            )
        });
        Ok(Tensor::cat(
            outs.into_iter().collect::<Result<Vec<_>, _>>()?,
            0,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_cover_the_batch_in_order_and_differ_by_at_most_one() {
        for batch in 1..20 {
            for r in 1..8 {
                let s = slices(batch, r);
                assert_eq!(s.len(), r.min(batch));
                assert_eq!(s[0].start, 0);
                assert_eq!(s.last().unwrap().end, batch);
                for w in s.windows(2) {
                    assert_eq!(w[0].end, w[1].start);
                    assert!(w[0].len() >= w[1].len() && w[0].len() - w[1].len() <= 1);
                }
            }
        }
    }

    #[test]
    fn threads_are_shared_out_without_loss() {
        for threads in 1..20 {
            for r in 1..=threads {
                let total: usize = (0..r).map(|i| threads_of(threads, r, i)).sum();
                assert_eq!(total, threads);
                assert!((0..r).all(|i| threads_of(threads, r, i) >= 1));
            }
        }
    }

    #[test]
    fn each_replica_runs_in_a_pool_of_its_share() {
        let split = Split::with_threads(5, 3);
        assert_eq!(split.replicas(), 3);
        let seen = split.run(|i, r| (i, r, rayon::current_num_threads()));
        assert_eq!(seen, vec![(0, 0..2, 1), (1, 2..4, 1), (2, 4..5, 1)]);
        let split = Split::with_threads(2, 5);
        let seen = split.run(|_, _| rayon::current_num_threads());
        assert_eq!(seen, vec![3, 2]);
    }
}
