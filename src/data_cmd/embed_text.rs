//! `avdc-data embed-text DIR (--config PRESET | --encoder clip|t5|random-clip --tokenizer FILE [--weights FILE
//! --model-config FILE])`: encodes every distinct task text of a dataset once with a frozen text encoder and
//! stores the token embeddings in `DIR/text-cache-<encoder>-<id>.arrow`, keyed by the encoder's identity (hash of
//! weights, tokenizer and padding rule). Training runs whose text encoder has the same identity read it instead
//! of encoding; a cache of another encoder is never used (and refused when opened explicitly).

use std::collections::BTreeSet;
use std::path::PathBuf;

use anyhow::{Context, anyhow};
use avdc_datasets::Dataset;
use avdc_text::TextCache;
use avdc_train::trainer::RunConfig;
use avdc_train::trainer::config::{EncoderChoice, TextConfig};
use avdc_train::trainer::text::build_encoder;

use crate::exit;

/// Arguments of `avdc-data embed-text`.
#[derive(Debug, clap::Args)]
pub struct EmbedTextArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Take the encoder from a preset's / run's `[text]` section (configs/*.toml or RUN/config.toml).
    #[arg(long, conflicts_with_all = ["encoder"])]
    pub config: Option<PathBuf>,
    /// `clip`, `t5` or `random-clip`.
    #[arg(long)]
    pub encoder: Option<String>,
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
        let cfg = RunConfig::load(p, &[]).with_context(|| format!("reading {}", p.display()))?;
        return Ok(cfg.text);
    }
    let encoder = match a.encoder.as_deref() {
        Some("clip") => EncoderChoice::Clip,
        Some("t5") => EncoderChoice::T5,
        Some("random-clip") => EncoderChoice::RandomClip,
        Some(other) => {
            return Err(anyhow!(
                "--encoder must be clip, t5 or random-clip, not {other:?}"
            ));
        }
        None => {
            return Err(anyhow!(
                "give --config PRESET or --encoder clip|t5|random-clip"
            ));
        }
    };
    let tokenizer = a
        .tokenizer
        .clone()
        .ok_or_else(|| anyhow!("--tokenizer FILE (tokenizer.json) is required with --encoder"))?;
    let defaults: TextConfig = toml::from_str(&format!(
        "encoder = \"random_clip\"\ntokenizer = {:?}\n",
        tokenizer.display().to_string()
    ))?;
    Ok(TextConfig {
        encoder,
        tokenizer,
        weights: a.weights.clone(),
        config: a.model_config.clone(),
        ..defaults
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
