//! `avdc-data export DIR --video INDEX --out OUTDIR`: a video's frames as `00000.png`, `00001.png`, ... in frame
//! order. PNG-coded frames are written byte for byte as stored; JPEG and raw frames are decoded and written as
//! lossless PNG of the decoded pixels. Each file is written atomically.

use std::path::PathBuf;

use anyhow::Context;
use avdc_datasets::manifest::write_atomic;
use avdc_datasets::{Codec, Dataset, codec};

use crate::exit;

/// Arguments of `avdc-data export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Global index of the video (see `avdc-data list`).
    #[arg(long)]
    pub video: usize,
    /// Folder to write the PNG files into (created).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the subcommand.
pub fn run(args: &ExportArgs) -> anyhow::Result<i32> {
    let ds =
        Dataset::open(&args.dir).with_context(|| format!("open dataset {}", args.dir.display()))?;
    let row = ds
        .row(args.video)
        .with_context(|| format!("video {}", args.video))?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("create {}", args.out.display()))?;
    for t in 0..row.num_frames() {
        let path = args.out.join(format!("{t:05}.png"));
        let stored = row.frame(t).with_context(|| format!("frame {t}"))?;
        let png = if row.codec() == Codec::Png
            && codec::sniff(stored).ok() == Some(codec::EncodedKind::Png)
        {
            stored.to_vec()
        } else {
            let img = row
                .decode_frame(t)
                .with_context(|| format!("video {} frame {t}", args.video))?;
            codec::encode_png(&img)?
        };
        write_atomic(&path, &png).with_context(|| format!("write {}", path.display()))?;
    }
    eprintln!(
        "avdc-data: wrote {} frames of video {} to {}",
        row.num_frames(),
        args.video,
        args.out.display()
    );
    Ok(exit::OK)
}
