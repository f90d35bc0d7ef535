//! `RUN/metrics.csv`: one row per optimizer step, appended and flushed as training goes.
//!
//! Columns: `step,loss,grad_norm,lr,samples_per_s,seconds`. The first four are a pure function of the run's
//! seed and config, so an interrupted-and-resumed run has exactly the rows of an uninterrupted one (rows past
//! the checkpoint a resume starts from are dropped first); the last two are wall-clock measurements.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

/// The CSV header.
pub const HEADER: &str = "step,loss,grad_norm,lr,samples_per_s,seconds,samples";

/// The header before the `samples` column: a resumed run's older rows get an empty `samples` field.
const HEADER_V0: &str = "step,loss,grad_norm,lr,samples_per_s,seconds";

/// One row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Step after the update (1-based).
    pub step: u64,
    /// Training loss of the step.
    pub loss: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// Learning rate used.
    pub lr: f64,
    /// Throughput of the step.
    pub samples_per_s: f64,
    /// Wall-clock seconds of the step.
    pub seconds: f64,
    /// Samples the step trained on (all micro-batches of a gradient accumulation together).
    pub samples: usize,
}

/// An open metrics file.
#[derive(Debug)]
pub struct Metrics {
    path: PathBuf,
    file: File,
}

impl Metrics {
    /// Opens `path` for appending, first dropping rows with a step above `keep_up_to` (a resume from an older
    /// checkpoint) and writing the header if the file is new. The truncation is atomic. A file written before
    /// the `samples` column existed gets the current header, its rows an empty `samples` field.
    pub fn open(path: &Path, keep_up_to: u64) -> std::io::Result<Metrics> {
        if path.exists() {
            let reader = BufReader::new(File::open(path)?);
            let mut kept = String::new();
            let mut dropped = false;
            let mut old_rows = false;
            for (i, line) in reader.lines().enumerate() {
                let mut line = line?;
                if i == 0 && line.trim_end() == HEADER_V0 {
                    line = HEADER.to_string();
                    old_rows = true;
                    dropped = true;
                } else if old_rows && !line.trim().is_empty() {
                    line.push(',');
                }
                let step = line.split(',').next().and_then(|s| s.parse::<u64>().ok());
                match step {
                    Some(s) if s > keep_up_to => dropped = true,
                    _ if line.trim().is_empty() => dropped = true,
                    _ => {
                        kept.push_str(&line);
                        kept.push('\n');
                    }
                }
            }
            if dropped {
                avdc_checkpoints::atomic::write_atomic(path, kept.as_bytes())?;
            }
        } else {
            avdc_checkpoints::atomic::write_atomic(path, format!("{HEADER}\n").as_bytes())?;
        }
        let file = OpenOptions::new().append(true).open(path)?;
        Ok(Metrics {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends a row and flushes it.
    pub fn append(&mut self, r: &Row) -> std::io::Result<()> {
        writeln!(
            self.file,
            "{},{:e},{:e},{:e},{:.3},{:.4},{}",
            r.step, r.loss, r.grad_norm, r.lr, r.samples_per_s, r.seconds, r.samples
        )?;
        self.file.flush()
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Reads `(step, loss)` pairs from a metrics file (for loss plots and tests).
pub fn read_losses(path: &Path) -> std::io::Result<Vec<(u64, f32)>> {
    let text = std::fs::read_to_string(path)?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut it = l.split(',');
            Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64, samples: usize) -> Row {
        Row {
            step,
            loss: 0.5,
            grad_norm: 1.0,
            lr: 1e-4,
            samples_per_s: 2.0,
            seconds: 1.0,
            samples,
        }
    }

    /// A file written before the `samples` column (a resumed old run) gets today's header, its rows an empty
    /// `samples` field, rows past the checkpoint dropped; new rows carry the count.
    #[test]
    fn an_old_metrics_file_gains_the_samples_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        std::fs::write(
            &path,
            format!("{HEADER_V0}\n1,5e-1,1e0,1e-4,2.000,1.0000\n2,4e-1,1e0,1e-4,2.000,1.0000\n3,3e-1,1e0,1e-4,2.000,1.0000\n"),
        )
        .unwrap();
        let mut m = Metrics::open(&path, 2).unwrap();
        m.append(&row(3, 8)).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], HEADER);
        assert_eq!(lines[1], "1,5e-1,1e0,1e-4,2.000,1.0000,");
        assert_eq!(lines[2], "2,4e-1,1e0,1e-4,2.000,1.0000,");
        assert_eq!(lines[3].rsplit(',').next(), Some("8"), "{}", lines[3]);
        assert_eq!(lines.len(), 4, "{text}");
        assert_eq!(read_losses(&path).unwrap().len(), 3);
        // Opening a current file again changes nothing.
        drop(m);
        Metrics::open(&path, 3).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
    }
}
