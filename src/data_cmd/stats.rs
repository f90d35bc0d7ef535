//! `avdc-data stats DIR [--json]`: dataset counts over the row metadata (frames are never read).
//!
//! One implementation of the counts: `avdc_datasets::stats_of`, the same code `avdc-ingest` uses to write
//! `stats.json`, so the file and this command can never disagree. (An earlier polars-based second path
//! computed the same numbers and cost the cold build ~40 crates.)

use std::path::PathBuf;

use avdc_datasets::Dataset;

use crate::exit;

/// Arguments of `avdc-data stats`.
#[derive(Debug, clap::Args)]
pub struct StatsArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The statistics of an open dataset as JSON: the fields of `avdc_datasets::manifest::Stats`
/// (`videos`, `episodes`, `frames`, `tasks`, `sources`, `cameras`, `resolutions`, `codecs`, `min_frames`,
/// `max_frames`, `with_actions`, `with_states`, `rejects`, `bytes`) plus `mean_frames` and `shards`.
pub fn compute(ds: &Dataset) -> anyhow::Result<serde_json::Value> {
    let st = ds.stats();
    let mean = if st.videos == 0 {
        0.0
    } else {
        st.frames as f64 / st.videos as f64
    };
    let mut v = serde_json::to_value(&st)?;
    v["mean_frames"] = serde_json::json!(mean);
    v["shards"] = serde_json::json!(ds.manifest().shards.len());
    Ok(v)
}

/// Runs the subcommand.
pub fn run(args: &StatsArgs) -> anyhow::Result<i32> {
    let ds = super::open(&args.dir)?;
    let st = compute(&ds)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&st)?);
        return Ok(exit::OK);
    }
    for key in [
        "videos",
        "episodes",
        "frames",
        "min_frames",
        "max_frames",
        "mean_frames",
        "shards",
        "bytes",
        "rejects",
    ] {
        println!("{key:<12} {}", st[key]);
    }
    for key in ["tasks", "sources", "cameras", "resolutions"] {
        println!("{key}:");
        if let Some(map) = st[key].as_object() {
            for (k, v) in map {
                println!("  {v:>8}  {}", super::list::escape_field(k));
            }
        }
    }
    Ok(exit::OK)
}
