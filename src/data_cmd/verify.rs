//! `avdc-data verify DIR`: manifest, schema, sha256 of every shard, every frame decodes at the stored size.
//! Prints every problem; exit code 4 when any was found (1 when the dataset cannot be opened at all).

use std::path::PathBuf;

use anyhow::Context;
use avdc_datasets::Dataset;

use crate::exit;

/// Arguments of `avdc-data verify`.
#[derive(Debug, clap::Args)]
pub struct VerifyArgs {
    /// Dataset folder.
    pub dir: PathBuf,
}

/// Every problem found in the dataset at `dir` (empty: it verifies).
pub fn problems(ds: &Dataset) -> Vec<String> {
    let mut p = ds.verify_checksums();
    p.extend(ds.verify_frames());
    let m = ds.manifest();
    let frames: u64 = ds.metas().iter().map(|v| v.num_frames as u64).sum();
    if frames != m.frames {
        p.push(format!(
            "manifest says {} frames, rows hold {frames}",
            m.frames
        ));
    }
    p
}

/// Runs the subcommand.
pub fn run(args: &VerifyArgs) -> anyhow::Result<i32> {
    let ds =
        Dataset::open(&args.dir).with_context(|| format!("open dataset {}", args.dir.display()))?;
    let found = problems(&ds);
    for p in &found {
        println!("problem: {p}");
    }
    if found.is_empty() {
        println!(
            "ok: {} videos, {} frames in {} shards verified ({})",
            ds.len(),
            ds.manifest().frames,
            ds.manifest().shards.len(),
            args.dir.display()
        );
        Ok(exit::OK)
    } else {
        let n = found.len();
        let noun = if n == 1 { "problem" } else { "problems" };
        println!("{n} {noun} in {}", args.dir.display());
        Ok(exit::REJECTS)
    }
}
