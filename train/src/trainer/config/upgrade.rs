//! Reading configs saved by older code: each version's keys rewritten, step by step, into the next one's, with
//! the values that code used. Works on the TOML table, before it is typed, so an old file never has to fit
//! today's structs.
//!
//! - **0 → 1**: `data.last_batch` did not exist; the loader gave each epoch's last batch only the clips left,
//!   so version 0 reads as `last_batch = "short"` (new runs default to `carry`, full batches).
//! - **1 → 2**: one key per fact.
//!   - `model.task_token_channels` is gone: the token width is the text encoder's; so is `model.text_len`,
//!     which nothing read (the text length is the tokenizer's).
//!   - `diffusion.sampling_timesteps` is gone: a missing `sample.steps` takes its value (default 100).
//!   - `data.sampler.frames` is gone (it was `model.sample_per_seq`), and so is `data.preprocess.resize` (it
//!     was `model.image_size`).
//!   - `[text]`: `encoder` became `kind`, the random encoder's `random_width`, `random_layers`,
//!     `random_heads` and `random_seed` became `width`, `layers`, `heads` and `seed`, and each kind keeps
//!     only its own keys.
//!   - `train.lr`, `train.betas`, `train.eps` and `train.grad_clip` moved into `[train.optimizer]` as `lr`,
//!     `beta1`/`beta2`, `eps` and `max_grad_norm`.

use std::path::Path;

use avdc_datasets::loader::LastBatch;
use toml::{Table, Value};

use super::table::ConfigError;
use super::{RunConfig, RunConfigError};

/// Brings `table` to [`RunConfig::VERSION`] in place. `missing` is the version of a table without `version`
/// (0 for a saved config, the current one for a preset); `what` names the file in errors.
pub(super) fn to_current(
    table: &mut Table,
    missing: u32,
    what: &Path,
) -> Result<(), RunConfigError> {
    let version = version_of(table, missing, what)?;
    if version < 1
        && let Some(data) = section(table, "data")
    {
        data.insert(
            "last_batch".into(),
            Value::String(LastBatch::Short.as_str().into()),
        );
    }
    if version < 2 {
        one_to_two(table);
    }
    table.insert(
        "version".into(),
        Value::Integer(i64::from(RunConfig::VERSION)),
    );
    Ok(())
}

fn one_to_two(table: &mut Table) {
    if let Some(model) = section(table, "model") {
        model.remove("task_token_channels");
        model.remove("text_len");
    }
    let sampling = section(table, "diffusion")
        .and_then(|d| d.remove("sampling_timesteps"))
        .unwrap_or(Value::Integer(100));
    if let Some(sample) = section(table, "sample") {
        sample.entry("steps").or_insert(sampling);
    }
    if let Some(data) = section(table, "data") {
        if let Some(Value::Table(sampler)) = data.get_mut("sampler") {
            sampler.remove("frames");
        }
        if let Some(Value::Table(preprocess)) = data.get_mut("preprocess") {
            preprocess.remove("resize");
        }
    }
    if let Some(text) = section(table, "text")
        && let Some(kind) = text.remove("encoder")
    {
        let random = kind.as_str() == Some("random_clip");
        for (old, new) in [
            ("random_width", "width"),
            ("random_layers", "layers"),
            ("random_heads", "heads"),
            ("random_seed", "seed"),
        ] {
            if let Some(v) = text.remove(old)
                && random
            {
                text.insert(new.into(), v);
            }
        }
        if random {
            text.remove("weights");
            text.remove("config");
        }
        text.insert("kind".into(), kind);
    }
    if let Some(train) = section(table, "train") {
        let mut optimizer = Table::new();
        if let Some(lr) = train.remove("lr") {
            optimizer.insert("lr".into(), lr);
        }
        if let Some(Value::Array(betas)) = train.remove("betas") {
            for (key, beta) in ["beta1", "beta2"].into_iter().zip(betas) {
                optimizer.insert(key.into(), beta);
            }
        }
        if let Some(eps) = train.remove("eps") {
            optimizer.insert("eps".into(), eps);
        }
        if let Some(clip) = train.remove("grad_clip") {
            optimizer.insert("max_grad_norm".into(), clip);
        }
        if !optimizer.is_empty() {
            train.insert("optimizer".into(), Value::Table(optimizer));
        }
    }
}

/// The sub-table `key` of `table`, created when absent; `None` when it is not a table (deserialisation names
/// that error).
fn section<'a>(table: &'a mut Table, key: &str) -> Option<&'a mut Table> {
    table
        .entry(key)
        .or_insert_with(|| Value::Table(Table::new()))
        .as_table_mut()
}

/// The `version` of a config table (`missing` when it has none); a newer one than this code's is an error.
fn version_of(table: &Table, missing: u32, what: &Path) -> Result<u32, RunConfigError> {
    let invalid = |message: String| {
        RunConfigError::Load(ConfigError::Invalid {
            what: what.display().to_string(),
            message,
        })
    };
    let version = match table.get("version") {
        None => missing,
        Some(Value::Integer(v)) => u32::try_from(*v)
            .map_err(|_| invalid(format!("`version` = {v} is not a version number")))?,
        Some(other) => {
            return Err(invalid(format!(
                "`version` must be an integer, not {other}"
            )));
        }
    };
    if version > RunConfig::VERSION {
        return Err(RunConfigError::FutureVersion {
            path: what.to_path_buf(),
            found: version,
            supported: RunConfig::VERSION,
        });
    }
    Ok(version)
}
