//! `avdc-data embed-text DIR (--config PRESET | --encoder clip|t5|random_clip --tokenizer FILE [--weights FILE
//! --model-config FILE])`: encodes every distinct task text of a dataset once with a frozen text encoder and
//! stores the token embeddings in `DIR/text-cache-<encoder>-<id>.arrow`, keyed by the encoder's identity (hash of
//! weights, tokenizer and padding rule). Training runs whose text encoder has the same identity read it instead
//! of encoding; a cache of another encoder is never used (and refused when opened explicitly).

use std::collections::BTreeSet;
use std::path::PathBuf;

use anyhow::Context;
use avdc_datasets::Dataset;
use avdc_text::TextCache;
use avdc_train::trainer::RunConfig;
use avdc_train::trainer::config::TextConfig;
use avdc_train::trainer::text::build_encoder;

use crate::exit;

/// The encoders `--encoder` names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EncoderArg {
    /// Pretrained CLIP text model (needs --weights and --model-config).
    Clip,
    /// Pretrained T5 encoder (needs --weights and --model-config).
    T5,
    /// A seeded random encoder of CLIP's architecture (a config's `kind = "random_clip"`, with its defaults).
    #[value(name = "random_clip", alias = "random-clip")]
    RandomClip,
}

/// Arguments of `avdc-data embed-text`.
#[derive(Debug, clap::Args)]
pub struct EmbedTextArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Take the encoder from a preset's / run's `[text]` section (configs/*.toml or RUN/config.toml).
    #[arg(long, conflicts_with_all = ["encoder"])]
    pub config: Option<PathBuf>,
    /// The encoder, when not from --config.
    #[arg(long, value_enum)]
    pub encoder: Option<EncoderArg>,
    /// `tokenizer.json`.
    #[arg(long)]
    pub tokenizer: Option<PathBuf>,
    /// Pretrained weights (`model.safetensors`) for clip / t5.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// The encoder's `config.json` for clip / t5.
    #[arg(long)]
    pub model_config: Option<PathBuf>,
    /// Texts encoded per forward pass.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
}

fn text_config(a: &EmbedTextArgs) -> anyhow::Result<TextConfig> {
    if let Some(p) = &a.config {
        let cfg =
            RunConfig::load_any(p, &[]).with_context(|| format!("reading {}", p.display()))?;
        return Ok(cfg.text);
    }
    let encoder = a
        .encoder
        .ok_or_else(|| exit::Usage("give --config PRESET or --encoder".into()))?;
    let tokenizer = a.tokenizer.clone().ok_or_else(|| {
        exit::Usage("--tokenizer FILE (tokenizer.json) is required with --encoder".into())
    })?;
    let files = || -> anyhow::Result<(PathBuf, PathBuf)> {
        match (&a.weights, &a.model_config) {
            (Some(w), Some(c)) => Ok((w.clone(), c.clone())),
            _ => Err(exit::Usage(
                "--encoder clip and t5 need --weights FILE and --model-config FILE".into(),
            )
            .into()),
        }
    };
    Ok(match encoder {
        EncoderArg::Clip => {
            let (weights, config) = files()?;
            TextConfig::Clip {
                tokenizer,
                weights,
                config,
            }
        }
        EncoderArg::T5 => {
            let (weights, config) = files()?;
            TextConfig::T5 {
                tokenizer,
                weights,
                config,
            }
        }
        EncoderArg::RandomClip => TextConfig::random_clip(tokenizer),
    })
}

/// Runs the subcommand.
pub fn run(a: &EmbedTextArgs) -> anyhow::Result<i32> {
    let cfg = text_config(a)?;
    let ds =
        Dataset::open(&a.dir).with_context(|| format!("opening dataset {}", a.dir.display()))?;
    let texts: Vec<String> = ds
        .metas()
        .iter()
        .map(|m| m.task.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let device = burn::tensor::Device::flex();
    let enc = build_encoder(&cfg, &device)?;
    let t0 = std::time::Instant::now();
    let path = TextCache::build_in_dir(&a.dir, &enc, &texts, a.batch.max(1))
        .with_context(|| format!("writing the text cache in {}", a.dir.display()))?;
    println!(
        "{}: {} distinct texts encoded in {:.1}s by {}",
        path.display(),
        texts.len(),
        t0.elapsed().as_secs_f64(),
        enc.identity()
    );
    Ok(exit::OK)
}
