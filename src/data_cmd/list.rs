//! `avdc-data list DIR [--json]`: one line (or one JSON object, JSON Lines) per video, from the metadata only.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use avdc_datasets::Dataset;

use crate::exit;

/// Arguments of `avdc-data list`.
#[derive(Debug, clap::Args)]
pub struct ListArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Print one JSON object per line instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The listing of video `index` as a JSON object.
pub fn entry(ds: &Dataset, index: usize) -> anyhow::Result<serde_json::Value> {
    let m = ds.meta(index)?;
    Ok(serde_json::json!({
        "index": index,
        "video_id": m.video_id,
        "task": m.task,
        "frames": m.num_frames,
        "width": m.width,
        "height": m.height,
        "source_path": m.source_path,
        "camera": m.camera,
        "source": m.source,
        "episode_id": m.episode_id,
    }))
}

/// Runs the subcommand.
pub fn run(args: &ListArgs) -> anyhow::Result<i32> {
    let ds =
        Dataset::open(&args.dir).with_context(|| format!("open dataset {}", args.dir.display()))?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    if !args.json {
        writeln!(
            out,
            "index\tvideo_id\ttask\tframes\twidth\theight\tcamera\tsource_path"
        )?;
    }
    for i in 0..ds.len() {
        if args.json {
            writeln!(out, "{}", entry(&ds, i)?)?;
        } else {
            let m = ds.meta(i)?;
            writeln!(
                out,
                "{i}\t{}\t{}\t{}\t{}\t{}\t{}\t{}",
                m.video_id, m.task, m.num_frames, m.width, m.height, m.camera, m.source_path
            )?;
        }
    }
    out.flush()?;
    Ok(exit::OK)
}
