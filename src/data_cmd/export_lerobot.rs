//! `avdc-data export-lerobot DIR --out OUT`: the dataset as a LeRobot v3.0 dataset (info.json, tasks and
//! episodes parquet, data parquet, one mp4 per camera encoded with ffmpeg), so LeRobot's tools can read it.

use std::path::PathBuf;

use anyhow::Context;

use crate::exit;

/// Arguments of `avdc-data export-lerobot`.
#[derive(Debug, clap::Args)]
pub struct ExportLerobotArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Output folder (written as OUT.partial, then renamed).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the subcommand.
pub fn run(a: &ExportLerobotArgs) -> anyhow::Result<i32> {
    let report =
        avdc_ingest::lerobot::export::export_lerobot(&a.dir, &a.out).with_context(|| {
            format!(
                "exporting {} to LeRobot v3.0 at {}",
                a.dir.display(),
                a.out.display()
            )
        })?;
    println!("{}: {report:?}", a.out.display());
    Ok(exit::OK)
}
