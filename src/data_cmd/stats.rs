//! `avdc-data stats DIR [--json]`: dataset counts, aggregated with polars over the row metadata.
//!
//! Why polars: the same eager group-by code scales from the 11-video demo to 10^5-video datasets and is the
//! base for richer reports (per-task frame histograms); frames are never read, only the metadata columns.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use avdc_datasets::Dataset;
use polars::prelude::*;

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

fn counts(df: &DataFrame, key: &str) -> anyhow::Result<BTreeMap<String, u64>> {
    let grouped = df.group_by([key])?.select(["video_id"]).count()?;
    let keys = grouped.column(key)?.str()?;
    let n = grouped.column("video_id_count")?.cast(&DataType::UInt64)?;
    let n = n.u64()?;
    let mut out = BTreeMap::new();
    for i in 0..grouped.height() {
        out.insert(
            keys.get(i).unwrap_or_default().to_string(),
            n.get(i).unwrap_or(0),
        );
    }
    Ok(out)
}

/// The statistics of an open dataset as JSON:
/// `{"videos","episodes","frames","tasks":{text: videos},"sources","cameras","resolutions","min_frames",
/// "max_frames","mean_frames","shards","bytes","rejects"}`.
pub fn compute(ds: &Dataset) -> anyhow::Result<serde_json::Value> {
    let m = ds.metas();
    let s = |name: &str, f: &dyn Fn(&avdc_datasets::VideoMeta) -> String| {
        Column::new(name.into(), m.iter().map(f).collect::<Vec<String>>())
    };
    let df = DataFrame::new_infer_height(vec![
        s("video_id", &|v| v.video_id.clone()),
        s("episode_id", &|v| v.episode_id.clone()),
        s("task", &|v| v.task.clone()),
        s("source", &|v| v.source.clone()),
        s("camera", &|v| v.camera.clone()),
        s("resolution", &|v| format!("{}x{}", v.width, v.height)),
        Column::new(
            "num_frames".into(),
            m.iter().map(|v| v.num_frames as u64).collect::<Vec<u64>>(),
        ),
    ])?;
    let frames_col = df.column("num_frames")?.as_materialized_series().clone();
    let frames: u64 = if df.height() == 0 {
        0
    } else {
        frames_col.sum::<u64>()?
    };
    let episodes = if df.height() == 0 {
        0
    } else {
        df.column("episode_id")?.n_unique()?
    };
    let min = frames_col.u64()?.min().unwrap_or(0);
    let max = frames_col.u64()?.max().unwrap_or(0);
    let manifest = ds.manifest();
    Ok(serde_json::json!({
        "videos": df.height(),
        "episodes": episodes,
        "frames": frames,
        "tasks": counts(&df, "task")?,
        "sources": counts(&df, "source")?,
        "cameras": counts(&df, "camera")?,
        "resolutions": counts(&df, "resolution")?,
        "min_frames": min,
        "max_frames": max,
        "mean_frames": if df.height() == 0 { 0.0 } else { frames as f64 / df.height() as f64 },
        "shards": manifest.shards.len(),
        "bytes": manifest.shards.iter().map(|s| s.bytes).sum::<u64>(),
        "rejects": manifest.rejects.len(),
    }))
}

/// Runs the subcommand.
pub fn run(args: &StatsArgs) -> anyhow::Result<i32> {
    let ds =
        Dataset::open(&args.dir).with_context(|| format!("open dataset {}", args.dir.display()))?;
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
