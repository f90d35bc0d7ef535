//! SIGTERM / SIGINT: a flag checked at each step boundary, so a preempted or interrupted run checkpoints at the
//! next step and exits 0 instead of dying mid-write.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set when SIGTERM or SIGINT arrived.
#[derive(Debug, Clone)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// Installs the handlers (idempotent per process; a failure to install leaves a flag that never fires).
    pub fn install() -> StopFlag {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            let _ = signal_hook::flag::register(sig, Arc::clone(&flag));
        }
        StopFlag(flag)
    }

    /// A flag no signal sets (library use, tests).
    pub fn never() -> StopFlag {
        StopFlag(Arc::new(AtomicBool::new(false)))
    }

    /// Whether a stop was requested.
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}
