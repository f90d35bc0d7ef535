//! `avdc-data bench`: loader throughput (not a test) — samples/s for the Meta-World and Bridge presets, `png` and
//! `raw` shards, 1 and 2 decode threads, next to the decode-only limit and a plain memcpy of the bytes delivered.
//!
//! ```text
//! avdc-data bench                                   # shards built from $AVDC_SHARED_DATA (default testdata/data)
//! avdc-data bench --dataset DIR --preset metaworld|bridge
//! options: --scale K (K times more batches per measurement), --only TEXT (only the runs whose label has TEXT)
//! ```
//!
//! Without `--dataset`, the shards are written to a temporary folder with `ShardWriter`, the way `avdc-ingest` writes
//! them: Meta-World from the 320×240 PNGs of `metaworld-avdc-dense` (`png`: the source bytes as they are; `raw`:
//! decoded RGB8); Bridge from the 64×64 JPEGs of `bridge-sample/raw` (decoded; `png` re-encoded), and a 128×128
//! variant of them (AVDC's Bridge numpy resolution, upscaled with the PIL-exact resize) to exercise the 48×64
//! downscale. The last line is every figure as JSON.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, anyhow};
use avdc_datasets::codec::{decode_rgb8, encode_png};
use avdc_datasets::loader::LoaderConfig;
use avdc_datasets::loader::bench::{
    BenchResult, time_decode_limit, time_loader, time_memcpy, time_memcpy_fresh,
};
use avdc_datasets::manifest::Manifest;
use avdc_datasets::schema::Codec;
use avdc_datasets::shard::{ShardWriter, ShardWriterOptions};
use avdc_datasets::transform::{CropChoice, Preprocess, RgbView, Scratch, Size};
use avdc_datasets::{Dataset, Frame, TextSource, VideoRecord};

use crate::exit;

type AnyResult<T> = anyhow::Result<T>;
/// `(id, task, encoded frames)` of one source video.
type SourceVideo = (String, String, Vec<Vec<u8>>);

/// The loader settings `avdc-data bench --dataset` measures with: those of a preset in `--configs`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LoaderPreset {
    /// `metaworld.toml`'s (batch 16).
    Metaworld,
    /// `bridge.toml`'s (batch 32).
    Bridge,
}

impl LoaderPreset {
    /// The loader config of the preset file `dir/<name>.toml` (sampler, preprocessing, batch, clip cache).
    fn loader(self, dir: &Path) -> AnyResult<LoaderConfig> {
        let name = match self {
            LoaderPreset::Metaworld => "metaworld",
            LoaderPreset::Bridge => "bridge",
        };
        let path = dir.join(format!("{name}.toml"));
        let cfg = avdc_train::trainer::RunConfig::load(&path, &[])?;
        Ok(avdc_train::trainer::data::loader_config(&cfg)?)
    }
}

/// Arguments of `avdc-data bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Benchmark this dataset instead of shards built from the shared sample data.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Loader preset for `--dataset`.
    #[arg(long, value_enum, default_value_t = LoaderPreset::Metaworld)]
    pub preset: LoaderPreset,
    /// The folder of the preset files whose loader settings are measured.
    #[arg(long, default_value = "configs")]
    pub configs: PathBuf,
    /// K times more batches per measurement.
    #[arg(long, default_value_t = 1)]
    pub scale: usize,
    /// Only the runs whose label contains this text.
    #[arg(long)]
    pub only: Option<String>,
    /// The shared data folder (default: $AVDC_SHARED_DATA, else testdata/data in the workspace).
    #[arg(long)]
    pub shared_data: Option<PathBuf>,
}

fn numbered(dir: &Path, prefix: &str, ext: &str) -> AnyResult<Vec<PathBuf>> {
    let mut files: Vec<(u64, PathBuf)> = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let p = e?.path();
        let name = p
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        if let Some(n) = name
            .strip_prefix(prefix)
            .and_then(|s| s.strip_suffix(ext))
            .and_then(|s| s.parse().ok())
        {
            files.push((n, p));
        }
    }
    files.sort();
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

fn subdirs(dir: &Path) -> AnyResult<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    v.sort();
    Ok(v)
}

fn record(id: String, task: String, frames: Vec<Frame>) -> VideoRecord {
    VideoRecord {
        video_id: id.clone(),
        episode_id: id.clone(),
        source: "bench".into(),
        source_path: id,
        task,
        text_source: TextSource::FolderName,
        camera: "bench".into(),
        fps: None,
        frames,
        actions: None,
        states: None,
        extra: None,
    }
}

/// `metaworld_dataset/<task>/<camera>/<seq>/<n>.png`, frames in numeric order, as encoded bytes.
fn metaworld_videos(root: &Path) -> AnyResult<Vec<SourceVideo>> {
    let mut out = Vec::new();
    for task in subdirs(&root.join("metaworld_dataset"))? {
        for cam in subdirs(&task)? {
            for seq in subdirs(&cam)? {
                let frames = numbered(&seq, "", ".png")?
                    .iter()
                    .map(std::fs::read)
                    .collect::<Result<Vec<_>, _>>()?;
                let name = task
                    .file_name()
                    .and_then(|n| n.to_str())
                    .unwrap_or_default()
                    .replace('-', " ");
                out.push((seq.display().to_string(), name, frames));
            }
        }
    }
    Ok(out)
}

/// Every `images<k>/im_<t>.jpg` folder below `root`, frames in numeric order, as encoded bytes.
fn bridge_videos(root: &Path, out: &mut Vec<SourceVideo>) -> AnyResult<()> {
    for d in subdirs(root)? {
        let name = d
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        if name.starts_with("images") {
            let frames = numbered(&d, "im_", ".jpg")?
                .iter()
                .map(std::fs::read)
                .collect::<Result<Vec<_>, _>>()?;
            if !frames.is_empty() {
                out.push((d.display().to_string(), "bridge task".into(), frames));
            }
        } else {
            bridge_videos(&d, out)?;
        }
    }
    Ok(())
}

/// Writes the videos as one dataset in `codec`; `keep_png` stores PNG source bytes untouched, `upscale`
/// resizes decoded frames first (PIL bilinear).
fn write(
    dir: &Path,
    videos: &[SourceVideo],
    codec: Codec,
    keep_png: bool,
    upscale: Option<Size>,
) -> AnyResult<()> {
    std::fs::create_dir_all(dir)?;
    let mut w = ShardWriter::new(dir, ShardWriterOptions::default());
    let mut shards = Vec::new();
    let mut scratch = Scratch::default();
    for (id, task, frames) in videos {
        let mut out = Vec::with_capacity(frames.len());
        for bytes in frames {
            if keep_png && codec == Codec::Png {
                out.push(Frame::Encoded(bytes.clone()));
                continue;
            }
            let mut img = decode_rgb8(bytes)?;
            if let Some(s) = upscale {
                let pre = Preprocess {
                    resize: Some(s),
                    ..Preprocess::default()
                };
                let g = pre.geometry(img.width(), img.height(), CropChoice::Center)?;
                let px = g.frame_to_rgb8(RgbView::of_image(&img), &mut scratch)?;
                img = image::RgbImage::from_raw(s.width, s.height, px)
                    .ok_or_else(|| anyhow!("resized size"))?;
            }
            out.push(match codec {
                Codec::Raw => Frame::Rgb8 {
                    width: img.width(),
                    height: img.height(),
                    data: img.into_raw(),
                },
                _ => Frame::Encoded(encode_png(&img)?),
            });
        }
        shards.extend(w.write(&[record(id.clone(), task.clone(), out)], codec)?);
    }
    shards.extend(w.finish()?);
    Manifest::new(
        "avdc-data bench",
        env!("CARGO_PKG_VERSION"),
        serde_json::json!({"codec": codec.name()}),
        shards,
    )
    .write(dir)?;
    Ok(())
}

fn print(r: &BenchResult) {
    println!(
        "{:<46} threads {}  {:>8.1} samples/s  ({} samples in {:.2} s, {:.2} MB/s delivered)",
        r.label,
        r.threads,
        r.samples_per_s,
        r.samples,
        r.seconds,
        r.samples_per_s * r.bytes_per_sample as f64 / 1e6
    );
}

fn bench_set(
    only: Option<&str>,
    label: &str,
    ds: &Arc<Dataset>,
    cfg: &LoaderConfig,
    batches: usize,
    results: &mut Vec<BenchResult>,
) -> AnyResult<()> {
    if only.is_some_and(|o| !label.contains(o)) {
        return Ok(());
    }
    for threads in [1, 2] {
        let c = LoaderConfig {
            threads,
            ..cfg.clone()
        };
        let r = time_loader(label, ds, &c, 2, batches)?;
        print(&r);
        results.push(r);
    }
    let r = time_decode_limit(
        &format!("  decode only (same frames): {label}"),
        ds,
        cfg,
        batches,
    )?;
    print(&r);
    results.push(r);
    Ok(())
}

/// Runs the subcommand.
pub fn run(args: &BenchArgs) -> AnyResult<i32> {
    let scale = args.scale.max(1);
    let only = args.only.as_deref();
    let mut results = Vec::new();
    let mw = LoaderPreset::Metaworld.loader(&args.configs)?;
    let bridge = LoaderPreset::Bridge.loader(&args.configs)?;
    if let Some(dir) = &args.dataset {
        let ds = Arc::new(
            Dataset::open(dir).with_context(|| format!("open dataset {}", dir.display()))?,
        );
        let cfg = match args.preset {
            LoaderPreset::Bridge => bridge,
            LoaderPreset::Metaworld => mw,
        };
        bench_set(
            only,
            &format!("{} ({})", dir.display(), cfg.sampler.name()),
            &ds,
            &cfg,
            20 * scale,
            &mut results,
        )?;
    } else {
        let shared = args
            .shared_data
            .clone()
            .or_else(|| std::env::var_os("AVDC_SHARED_DATA").map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from("testdata/data"));
        let tmp_dir = tempfile::tempdir().context("creating a temporary folder")?;
        let tmp = tmp_dir.path();
        let mwv = metaworld_videos(&shared.join("metaworld-avdc-dense"))?;
        let mut brv = Vec::new();
        bridge_videos(&shared.join("bridge-sample/raw"), &mut brv)?;
        println!(
            "Meta-World: {} videos; Bridge: {} videos (temp shards in {})",
            mwv.len(),
            brv.len(),
            tmp.display()
        );
        for (name, codec, keep) in [("png", Codec::Png, true), ("raw", Codec::Raw, false)] {
            write(&tmp.join(format!("mw-{name}")), &mwv, codec, keep, None)?;
            write(&tmp.join(format!("br64-{name}")), &brv, codec, false, None)?;
            write(
                &tmp.join(format!("br128-{name}")),
                &brv,
                codec,
                false,
                Some(Size::new(128, 128)),
            )?;
        }
        for name in ["png", "raw"] {
            let mb = if name == "raw" { 60 } else { 8 };
            let ds = Arc::new(Dataset::open(&tmp.join(format!("mw-{name}")))?);
            bench_set(
                only,
                &format!("Meta-World 320x240 {name} -> 128x128, T=8, B=16"),
                &ds,
                &mw,
                mb * scale,
                &mut results,
            )?;
        }
        for (src, size) in [("br64", "64x64"), ("br128", "128x128")] {
            for name in ["png", "raw"] {
                let ds = Arc::new(Dataset::open(&tmp.join(format!("{src}-{name}")))?);
                let label = format!("Bridge {size} {name} -> 48x64, T=7, B=32, no cache");
                let uncached = LoaderConfig {
                    cache_bytes: 0,
                    ..bridge.clone()
                };
                bench_set(only, &label, &ds, &uncached, 40 * scale, &mut results)?;
                // The preset's clip cache (steady state: 45 clips are cached during the warm-up batches).
                let label = format!("Bridge {size} {name} -> 48x64, T=7, B=32, cached");
                bench_set(only, &label, &ds, &bridge, 40 * scale, &mut results)?;
            }
        }
        drop(tmp_dir);
    }
    // The memcpy baseline of the delivered f32 bytes, per distinct sample size measured.
    let mut sizes: Vec<u64> = results
        .iter()
        .map(|r| r.bytes_per_sample)
        .filter(|&b| b > 0)
        .collect();
    sizes.sort();
    sizes.dedup();
    for bytes in sizes {
        let batch = if bytes > 400_000 { 16 } else { 32 };
        let r = time_memcpy(
            &format!("memcpy of {bytes} B/sample"),
            bytes,
            batch,
            20_000 * scale as u64,
        );
        print(&r);
        results.push(r);
        let r = time_memcpy_fresh(
            &format!("memcpy of {bytes} B/sample, fresh f32 Vec"),
            bytes,
            batch,
            20_000 * scale as u64,
        );
        print(&r);
        results.push(r);
    }
    println!("{}", serde_json::to_string(&results)?);
    Ok(exit::OK)
}
