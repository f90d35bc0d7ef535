//! Progress for long jobs: an indicatif bar on a terminal, plain periodic log lines otherwise (cron, CI, logs).

use std::io::IsTerminal;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

/// Progress of a job counted in steps.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
    what: String,
    total: u64,
    every: u64,
    start: Instant,
    start_pos: u64,
}

impl Progress {
    /// A bar (terminal) or a line printer every `every` steps (otherwise), from `pos` to `total`.
    pub fn new(what: &str, pos: u64, total: u64, every: u64) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = ProgressBar::new(total);
            b.set_style(
                ProgressStyle::with_template(
                    "{prefix} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b.set_prefix(what.to_string());
            b.set_position(pos);
            b
        });
        Progress {
            bar,
            what: what.to_string(),
            total,
            every: every.max(1),
            start: Instant::now(),
            start_pos: pos,
        }
    }

    /// Sets the position and the message (e.g. `loss 0.123`).
    pub fn update(&self, pos: u64, msg: &str) {
        match &self.bar {
            Some(b) => {
                b.set_position(pos);
                b.set_message(msg.to_string());
            }
            None if pos.is_multiple_of(self.every) || pos == self.total => {
                let el = self.start.elapsed().as_secs_f64();
                let done = pos.saturating_sub(self.start_pos) as f64;
                let rate = if el > 0.0 { done / el } else { 0.0 };
                let eta = if rate > 0.0 {
                    (self.total.saturating_sub(pos)) as f64 / rate
                } else {
                    0.0
                };
                eprintln!(
                    "{} {pos}/{} {msg} ({rate:.2} it/s, eta {eta:.0}s)",
                    self.what, self.total
                );
            }
            None => {}
        }
    }

    /// Prints a line without breaking the bar.
    pub fn println(&self, line: &str) {
        match &self.bar {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }

    /// Finishes the bar.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
