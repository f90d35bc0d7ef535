//! `avdc-data export DIR --video INDEX --out OUTDIR`: a video's frames as `00000.png`, `00001.png`, ... in frame
//! order. PNG-coded frames are written byte for byte as stored, after checking that they decode whole at the
//! row's size; JPEG and raw frames are decoded and written as lossless PNG of the decoded pixels. Each file is
//! written atomically, and nothing is written unless every frame of the video is good.

use std::path::PathBuf;

use anyhow::Context;
use avdc_datasets::manifest::write_atomic;
use avdc_datasets::{Codec, codec};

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
    let ds = super::open(&args.dir)?;
    let row = ds
        .row(args.video)
        .with_context(|| format!("video {}", args.video))?;
    let (shard, r) = ds.locate(args.video)?;
    let at = format!(
        "{} row {r} (video {}, `{}`)",
        ds.shards()[shard].path().display(),
        args.video,
        row.meta().video_id
    );
    let (w, h) = (row.meta().width, row.meta().height);
    // Every frame is checked (and re-encoded where needed) before the first file is written: a video with an
    // undecodable frame leaves no partial export behind.
    let mut pngs = Vec::with_capacity(row.num_frames());
    for t in 0..row.num_frames() {
        let stored = row
            .frame(t)
            .with_context(|| format!("{at}: frame {t} is missing"))?;
        let png = if row.codec() == Codec::Png
            && codec::sniff(stored).ok() == Some(codec::EncodedKind::Png)
        {
            // Written byte for byte, so it must be a PNG that decodes whole at the row's size.
            codec::verify_decodes(stored)
                .with_context(|| format!("{at}: frame {t} does not decode"))?;
            let size = codec::encoded_dimensions(stored)
                .with_context(|| format!("{at}: frame {t} does not decode"))?;
            if size != (w, h) {
                anyhow::bail!(
                    "{at}: frame {t} is {}x{}, the row says {w}x{h}",
                    size.0,
                    size.1
                );
            }
            stored.to_vec()
        } else {
            let img = row
                .decode_frame(t)
                .with_context(|| format!("{at}: frame {t} does not decode"))?;
            codec::encode_png(&img).with_context(|| format!("{at}: frame {t}"))?
        };
        pngs.push(png);
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("create {}", args.out.display()))?;
    for (t, png) in pngs.iter().enumerate() {
        let path = args.out.join(format!("{t:05}.png"));
        write_atomic(&path, png).with_context(|| format!("write {}", path.display()))?;
    }
    eprintln!(
        "avdc-data: wrote {} frames of video {} to {}",
        row.num_frames(),
        args.video,
        args.out.display()
    );
    Ok(exit::OK)
}
