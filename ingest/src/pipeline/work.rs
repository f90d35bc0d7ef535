//! The worker side of the pipeline: load and process units, park the results in the reorder buffer.
//!
//! Why the per-unit loops run by [`rayon::ThreadPool::broadcast`]: a unit's frames are decoded, verified and
//! compressed in parallel (rayon), and a rayon thread that waits for its parallel work runs *other* queued rayon
//! jobs meanwhile. Were the per-unit loops ordinary rayon jobs, a thread could pick up a second loop while
//! waiting, and that loop could block on the reorder window, which only opens once the first loop's unit —
//! suspended under it on the same stack — is written: a deadlock. A broadcast job sits in its own thread's
//! broadcast queue, which no other thread steals from, so each pool thread runs exactly one loop, at the bottom
//! of its stack; all it can steal while waiting are other units' frame jobs, which never block and always finish.
//! "At the bottom" needs one more rule: a thread looks for its broadcast job before it steals, but may have
//! looked just before the broadcast arrived, then steal a frame job of a loop already running and, waiting inside
//! that job, find its own loop there. So the loops start units only once all of them run (a barrier).
//! The loops are therefore the only place that blocks on the window, and only between units. (The loops used
//! to run on `jobs` threads of their own that handed each unit to the pool with `install`: every unit then
//! cost two thread wake-ups and left each pool thread idle between units; the figures are in
//! `docs/benchmarks.md#history-ingest`.)
//!
//! Why there is no writer thread: the pool thread that parks a unit writes every parked unit that is next in
//! order, unless another thread is writing (a `try_lock`, never a wait). A writer thread of its own was a third
//! runnable thread on two CPUs each time a unit arrived; the kernel then time-sliced two threads on one CPU
//! while the other sat idle before it moved one (seen in `perf` timelines of `--jobs 2`; figures in
//! `docs/benchmarks.md#history-ingest`). Now exactly `jobs` threads run.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, TryLockError};

use super::write::Sink;
use super::{FrameOptions, IngestError, Processed, process_loaded};
use crate::source::{FrameOrigin, Reject, SourceReader, Unit, Warning};

/// The result of loading and processing one unit.
pub(super) struct UnitResult {
    pub(super) videos: Vec<Processed>,
    pub(super) rejects: Vec<Reject>,
    pub(super) warnings: Vec<Warning>,
}

fn run_unit(reader: &dyn SourceReader, unit: &Unit, frames: &FrameOptions) -> UnitResult {
    let loaded = reader.load(unit);
    let mut res = UnitResult {
        videos: Vec::new(),
        rejects: loaded.rejects,
        warnings: loaded.warnings,
    };
    let origins = loaded.origins;
    for (i, rec) in loaded.videos.into_iter().enumerate() {
        let origin = origins.get(i).unwrap_or(&FrameOrigin::Source);
        match process_loaded(rec, origin, frames) {
            Ok(p) => {
                res.warnings.extend(p.warnings.iter().cloned());
                res.videos.push(p);
            }
            Err(r) => res.rejects.push(r),
        }
    }
    res
}

/// Reorder buffer shared by the workers and whoever writes.
pub(super) struct Reorder {
    pub(super) slots: Mutex<BTreeMap<usize, UnitResult>>,
    /// Index of the next unit to be written (workers wait while `i >= taken + window`).
    pub(super) taken: Mutex<usize>,
    pub(super) room: Condvar,
    pub(super) abort: AtomicBool,
    /// The first error writing met; set together with `abort`.
    pub(super) failed: Mutex<Option<IngestError>>,
}

/// Stops every loop when the loop holding it unwinds (a bug of ours while writing): the others would otherwise
/// wait on the reorder window for a unit that will never be written, and the broadcast that re-raises the panic
/// would never return.
struct AbortOnPanic<'w, 'a>(&'w Work<'a>);

impl Drop for AbortOnPanic<'_, '_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.abort();
        }
    }
}

/// What the workers share.
pub(super) struct Work<'a> {
    pub(super) units: &'a [(&'a dyn SourceReader, Unit)],
    pub(super) frames: &'a FrameOptions,
    pub(super) next: AtomicUsize,
    /// Units at most this far ahead of the writer are worked on.
    pub(super) window: usize,
    pub(super) reorder: Reorder,
    pub(super) pool: rayon::ThreadPool,
    /// Every loop waits here until all `jobs` loops have started ([`Work::worker`]).
    pub(super) started: std::sync::Barrier,
}

/// Locks `m`, taking the data of a poisoned lock as it is (a panic while holding it is reported on its own).
pub(super) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Work<'_> {
    /// Loads and processes unit `i` on the current thread; a reader's panic becomes a reject of the unit.
    fn run_caught(&self, i: usize) -> UnitResult {
        let (reader, unit) = &self.units[i];
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run_unit(*reader, unit, self.frames)
        }))
        .unwrap_or_else(|panic| {
            let msg = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            UnitResult {
                videos: vec![],
                rejects: vec![Reject {
                    path: unit.key.clone(),
                    reason: format!("reader `{}` panicked: {msg}", reader.name()),
                }],
                warnings: vec![],
            }
        })
    }

    /// One job: loads, processes and writes every unit from `start` in order on the calling thread (its frames
    /// on the one-thread pool, so a reader's rayon calls stay on it too).
    pub(super) fn run_inline(&self, start: usize, sink: &mut Sink) -> Result<(), IngestError> {
        for i in start..self.units.len() {
            let res = self.pool.install(|| self.run_caught(i));
            sink.write_unit(i, res)?;
        }
        Ok(())
    }

    /// Records that writing failed: the first error is kept, and every worker stops taking units.
    fn fail(&self, e: IngestError) {
        lock(&self.reorder.failed).get_or_insert(e);
        self.abort();
    }

    /// Stops the workers (they finish the unit in hand, then leave).
    fn abort(&self) {
        self.reorder.abort.store(true, Ordering::SeqCst);
        // Taking the lock the window waiters check the flag under: a loop that read the flag false is then
        // either already waiting (and woken below) or will read it true, never asleep with the wake-up missed.
        drop(lock(&self.reorder.taken));
        self.reorder.room.notify_all();
    }

    /// Writes the parked units that are next in order, if no other thread is writing. Called by the pool
    /// thread that just parked a unit, so writing takes a CPU of the pool's instead of being a thread of its own.
    fn drain(&self, sink: &Mutex<Sink>) {
        let reorder = &self.reorder;
        loop {
            let mut s = match sink.try_lock() {
                Ok(s) => s,
                // Another thread is writing; it looks again for this unit after it lets go (below).
                Err(TryLockError::WouldBlock) => return,
                Err(TryLockError::Poisoned(_)) => {
                    self.fail(IngestError::Internal("the shard writer panicked".into()));
                    return;
                }
            };
            loop {
                if reorder.abort.load(Ordering::SeqCst) {
                    return;
                }
                let next = *lock(&reorder.taken);
                let Some(res) = lock(&reorder.slots).remove(&next) else {
                    break;
                };
                *lock(&reorder.taken) = next + 1;
                reorder.room.notify_all();
                if let Err(e) = s.write_unit(next, res) {
                    self.fail(e);
                    return;
                }
            }
            drop(s);
            // A unit parked while this thread held the writer found it busy and left it to this thread.
            let next = *lock(&reorder.taken);
            if !lock(&reorder.slots).contains_key(&next) {
                return;
            }
        }
    }

    /// One worker loop, run once on every pool thread by [`rayon::ThreadPool::broadcast`]: takes units from
    /// the shared counter until none are left or writing failed, runs each on this thread (its frames spread
    /// over the pool) and, once parked, writes it by [`Work::drain`].
    pub(super) fn worker(&self, sink: &Mutex<Sink>) {
        let _stop_all = AbortOnPanic(self);
        // No unit (hence no frame job) before every pool thread runs its loop: a thread that had not yet taken
        // its broadcast job could otherwise steal a frame job first, then find its loop while waiting inside
        // that job's join, and run it on top of another loop's unflushed unit (module docs).
        self.started.wait();
        let reorder = &self.reorder;
        loop {
            if reorder.abort.load(Ordering::Relaxed) {
                break;
            }
            let i = self.next.fetch_add(1, Ordering::SeqCst);
            if i >= self.units.len() {
                break;
            }
            {
                let mut taken = lock(&reorder.taken);
                while i >= *taken + self.window && !reorder.abort.load(Ordering::Relaxed) {
                    taken = reorder.room.wait(taken).unwrap_or_else(|p| p.into_inner());
                }
            }
            if reorder.abort.load(Ordering::Relaxed) {
                break;
            }
            let res = self.run_caught(i);
            lock(&reorder.slots).insert(i, res);
            self.drain(sink);
        }
    }
}
