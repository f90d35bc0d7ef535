//! The worker side of the pipeline: load and process units, park the results in the reorder buffer.
//!
//! Why workers are plain threads and the per-frame work runs on a separate rayon pool: a unit's frames are
//! decoded, verified and compressed in parallel (rayon), and a rayon thread that waits for its parallel work
//! may run *other* queued rayon jobs meanwhile. If the per-unit loops were rayon jobs themselves, a worker could
//! pick up a second worker's loop while waiting, and that loop could then block on the reorder window, which only
//! opens once the first worker's unit — suspended under it on the same stack — is written: a deadlock. So the
//! `jobs` loops run on their own threads (the only place that blocks on the window) and each hands its unit to
//! the pool with [`rayon::ThreadPool::install`]; a job stolen there is a whole unit, which never blocks on the
//! window and always finishes.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};

use super::{FrameOptions, Processed, process_loaded};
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

/// Reorder buffer shared by the workers and the writer.
pub(super) struct Reorder {
    pub(super) slots: Mutex<BTreeMap<usize, UnitResult>>,
    pub(super) ready: Condvar,
    /// Index of the next unit the writer will take (workers wait while `i >= taken + window`).
    pub(super) taken: Mutex<usize>,
    pub(super) room: Condvar,
    pub(super) abort: AtomicBool,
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
}

impl Work<'_> {
    /// Loads and processes unit `i` on the pool; a reader's panic becomes a reject of the unit.
    pub(super) fn run(&self, i: usize) -> UnitResult {
        let (reader, unit) = &self.units[i];
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.pool.install(|| run_unit(*reader, unit, self.frames))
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

    /// One worker: takes units from the shared counter until none are left or the writer aborts.
    pub(super) fn worker(&self) {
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
                let mut taken = reorder.taken.lock().unwrap_or_else(|p| p.into_inner());
                while i >= *taken + self.window && !reorder.abort.load(Ordering::Relaxed) {
                    taken = reorder.room.wait(taken).unwrap_or_else(|p| p.into_inner());
                }
            }
            let res = self.run(i);
            reorder
                .slots
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .insert(i, res);
            reorder.ready.notify_all();
        }
    }
}
