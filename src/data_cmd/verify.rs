//! `avdc-data verify DIR`: manifest, schema, sha256 of every shard, every frame decodes at the stored size.
//! Checks every shard (a damaged one does not stop the others), prints one line per problem naming the shard
//! (and the row, for a frame); exit code 4 when any was found, including missing, truncated and footer-corrupt
//! shards (1 only when the manifest cannot be read).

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
    p.extend(frame_count_problem(ds));
    p
}

fn frame_count_problem(ds: &Dataset) -> Option<String> {
    let m = ds.manifest();
    let frames: u64 = ds.metas().iter().map(|v| v.num_frames as u64).sum();
    (frames != m.frames).then(|| format!("manifest says {} frames, rows hold {frames}", m.frames))
}

/// Every problem in the dataset folder `dir`, checking every shard whatever the others hold: each shard's size
/// and sha256 against the manifest (hashed on a few threads, never from a cache), each shard that opens is
/// read and its frames decoded; a shard that does not open (missing, truncated, corrupt footer) is one problem
/// naming it. Fails only when the manifest cannot be read.
pub fn problems_in(dir: &std::path::Path) -> anyhow::Result<(Dataset, Vec<String>)> {
    let (ds, unopened) =
        Dataset::open_lenient(dir).with_context(|| format!("open dataset {}", dir.display()))?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get().min(4));
    let sums = avdc_datasets::integrity::check_shards(dir, ds.manifest(), None, threads);
    let mut p: Vec<String> = sums.damaged.iter().map(|d| d.to_string()).collect();
    // A shard that cannot be read at all is said once (by the checksum pass).
    let unreadable: Vec<String> = sums
        .damaged
        .iter()
        .filter(|d| d.what.starts_with("cannot be read"))
        .map(|d| format!("{}:", d.path.display()))
        .collect();
    p.extend(
        unopened
            .iter()
            .filter(|u| !unreadable.iter().any(|r| u.starts_with(r.as_str())))
            .cloned(),
    );
    p.extend(ds.verify_frames());
    if unopened.is_empty() {
        p.extend(frame_count_problem(&ds));
    }
    Ok((ds, p))
}

/// Runs the subcommand.
pub fn run(args: &VerifyArgs) -> anyhow::Result<i32> {
    let (ds, found) = problems_in(&args.dir)?;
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
