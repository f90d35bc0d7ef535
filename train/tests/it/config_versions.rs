//! Config versions: a run folder written before `version` existed (`testdata/runs/v0-tiny`, made by that
//! code) reads as the current version with the short last batch its loader had and its keys moved to where
//! each fact now lives, presets read as the current version with full batches, a newer version is refused,
//! and the old run's loader continues from its saved cursor with the batch sizes the old code gave.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_datasets::loader::{Cursor, LastBatch};
use avdc_datasets::sampler::SamplerKind;
use avdc_train::trainer::config::Override;
use avdc_train::trainer::config::{SamplingSteps, TextConfig, table};
use avdc_train::trainer::{RunConfig, RunConfigError, data};

fn fixture(rel: &str) -> PathBuf {
    let p = avdc_testdata::repo_root()
        .join("testdata/runs/v0-tiny")
        .join(rel);
    assert!(p.exists(), "fixture missing: {}", p.display());
    p
}

/// Parsed `--set` overrides.
fn sets(texts: &[&str]) -> Vec<Override> {
    table::overrides(texts).expect("overrides")
}

fn preset(name: &str) -> PathBuf {
    avdc_testdata::repo_root()
        .join("configs")
        .join(format!("{name}.toml"))
}

const RUN_CONFIG: &str = "run/config.toml";
const CHECKPOINT: &str = "run/checkpoints/0000000004";

/// The checkpoint's `state.json` `state` object.
fn saved_state() -> serde_json::Value {
    let text = std::fs::read_to_string(fixture(&format!("{CHECKPOINT}/state.json"))).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["state"].clone()
}

#[test]
fn a_saved_config_without_version_is_version_0_upgraded_to_todays_keys() {
    for rel in [RUN_CONFIG, &format!("{CHECKPOINT}/config.toml")] {
        let text = std::fs::read_to_string(fixture(rel)).unwrap();
        assert!(!text.contains("version"), "{rel} is the old code's file");
        let c = RunConfig::load_saved(&fixture(rel), &[]).unwrap();
        assert_eq!(c.version, RunConfig::VERSION, "{rel}");
        assert_eq!(RunConfig::VERSION, 2);
        // 0 -> 1: the old loader's short last batch.
        assert_eq!(c.data.last_batch, LastBatch::Short, "{rel}");
        // 1 -> 2: each fact where it lives now, with the file's values.
        assert_eq!(c.data.sampler, SamplerKind::Adaptive {});
        assert_eq!(c.sampler().unwrap().frames(), 8, "model.sample_per_seq");
        assert_eq!(c.preprocess().resize.unwrap().width, 32, "model.image_size");
        assert_eq!(
            c.sample.steps,
            SamplingSteps::Steps(10),
            "diffusion.sampling_timesteps"
        );
        assert_eq!(c.train.optimizer.lr, 3e-4);
        assert_eq!(c.train.optimizer.max_grad_norm, Some(1.0));
        match &c.text {
            TextConfig::RandomClip {
                width,
                layers,
                heads,
                seed,
                ..
            } => assert_eq!((*width, *layers, *heads, *seed), (32, 1, 2, 0)),
            other => panic!("{rel}: {other:?}"),
        }
        assert_eq!(
            c.text.token_width().unwrap(),
            32,
            "was model.task_token_channels"
        );
        // Everything else is what the file says.
        assert_eq!(c.train.batch_size, 2);
        assert_eq!(c.data.holdout_every, 4);
        assert_eq!(c.data.path, Path::new("/tmp/legacy/data"));
        // The same text read from memory (a checkpoint's files) upgrades the same way.
        assert_eq!(RunConfig::parse_saved(&text, &fixture(rel)).unwrap(), c);
        // Saved again, it says its version first and keeps the short last batch.
        let out = c.to_toml().unwrap();
        assert!(out.starts_with("version = 2\n"), "{out}");
        assert!(out.contains("last_batch = \"short\""), "{out}");
        let tmp = tempfile::tempdir().unwrap();
        let again = tmp.path().join("config.toml");
        std::fs::write(&again, &out).unwrap();
        assert_eq!(RunConfig::load_saved(&again, &[]).unwrap(), c);
        assert_eq!(RunConfig::load(&again, &[]).unwrap(), c);
    }
    // Overrides apply after the upgrade: a resume that asks for full batches is a change to a key that is not
    // resumable, and is refused naming it.
    let run = fixture("run");
    let base = RunConfig::load_saved(&fixture(RUN_CONFIG), &[]).unwrap();
    let carry =
        RunConfig::load_saved(&fixture(RUN_CONFIG), &sets(&["data.last_batch=carry"])).unwrap();
    assert_eq!(carry.data.last_batch, LastBatch::Carry);
    let e = base.check_resume(&carry, &run).unwrap_err().to_string();
    assert!(e.contains("data.last_batch"), "{e}");
    let longer = RunConfig::load_saved(&fixture(RUN_CONFIG), &sets(&["train.steps=16"])).unwrap();
    base.check_resume(&longer, &run).unwrap();
}

/// The trainer compares the checkpoint's own `config.toml`, upgraded the same way, with the run's: the two
/// mean the same run and the resume goes on. The old checkpoint's `config_hash` is the old code's hash of the
/// file as it is; the upgraded config (what new checkpoints of the run record) hashes differently, which is why
/// nothing compares hashes across a resume.
#[test]
fn an_old_checkpoints_config_matches_the_upgraded_run_config() {
    let path = fixture(&format!("{CHECKPOINT}/config.toml"));
    let text = std::fs::read_to_string(&path).unwrap();
    let saved = RunConfig::parse_saved(&text, &path).unwrap();
    let run = fixture("run");
    let cfg = RunConfig::load_saved(&fixture(RUN_CONFIG), &[]).unwrap();
    saved.check_resume(&cfg, &run).unwrap();
    let raw = table::parse_table(&text, "checkpoint").unwrap();
    let old_hash = table::hash(&raw);
    assert_eq!(
        saved_state()["config_hash"].as_str(),
        Some(old_hash.as_str())
    );
    assert_ne!(cfg.hash(), old_hash);
}

#[test]
fn presets_without_version_are_the_current_version_with_full_batches() {
    for name in ["tiny-cpu", "metaworld", "ithor", "bridge", "human-finetune"] {
        let p = preset(name);
        assert!(!std::fs::read_to_string(&p).unwrap().contains("version"));
        let c = RunConfig::load(&p, &[]).unwrap();
        assert_eq!(c.version, RunConfig::VERSION, "{name}");
        assert_eq!(c.data.last_batch, LastBatch::Carry, "{name}");
        assert_eq!(
            data::loader_config(&c).unwrap().last_batch,
            LastBatch::Carry
        );
    }
    let short = RunConfig::load(&preset("tiny-cpu"), &sets(&["data.last_batch=short"])).unwrap();
    assert_eq!(
        data::loader_config(&short).unwrap().last_batch,
        LastBatch::Short
    );
    let e = RunConfig::load(&preset("tiny-cpu"), &sets(&["data.last_batch=partial"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("partial"), "{e}");
    // A preset that says version 0 is read as old code's file: upgraded like a saved one.
    let tmp = tempfile::tempdir().unwrap();
    let v0 = tmp.path().join("v0.toml");
    let text = std::fs::read_to_string(preset("tiny-cpu")).unwrap();
    std::fs::write(&v0, format!("version = 0\n{text}")).unwrap();
    let c = RunConfig::load(&v0, &[]).unwrap();
    assert_eq!((c.version, c.data.last_batch), (2, LastBatch::Short));
}

#[test]
fn a_newer_version_is_refused_naming_the_file_and_both_versions() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(fixture(RUN_CONFIG)).unwrap();
    let future = tmp.path().join("config.toml");
    std::fs::write(&future, format!("version = 7\n{text}")).unwrap();
    for r in [
        RunConfig::load_saved(&future, &[]),
        RunConfig::load(&future, &[]),
    ] {
        let e = r.unwrap_err();
        assert!(
            matches!(
                e,
                RunConfigError::FutureVersion {
                    found: 7,
                    supported: 2,
                    ..
                }
            ),
            "{e}"
        );
        let msg = e.to_string();
        assert!(msg.contains(&future.display().to_string()), "{msg}");
        assert!(
            msg.contains("config version 7") && msg.contains("this avdc's (2)"),
            "{msg}"
        );
    }
    let e = RunConfig::load_saved(&future, &sets(&["version=2"])).unwrap_err();
    assert!(matches!(e, RunConfigError::FutureVersion { .. }), "{e}");
    // `--set version=...` cannot make a config claim another version.
    let e = RunConfig::load(&preset("tiny-cpu"), &sets(&["version=0"])).unwrap_err();
    assert!(e.to_string().contains("version"), "{e}");
}

/// The old run's loader, rebuilt from its upgraded config over an ingest of the same videos, continues from
/// the checkpoint's cursor with the old code's batches: the epoch's last clip alone (step 5), then epoch 1.
#[test]
fn the_old_runs_loader_resumes_with_the_short_last_batch() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("data");
    let ingest = avdc_ingest::pipeline::IngestConfig::new(
        vec![avdc_testdata::data("metaworld-avdc-dense")],
        out.clone(),
    );
    avdc_ingest::pipeline::ingest(&ingest).unwrap();
    let ds = Arc::new(Dataset::open(&out).unwrap());
    let state = saved_state();
    // The same videos the old run trained on.
    assert_eq!(state["dataset"].as_str(), Some(ds.videos_digest().as_str()));
    let cursor: Cursor = serde_json::from_value(state["cursor"].clone()).unwrap();
    assert_eq!(cursor, Cursor::new(0, 8));
    let sizes = |cfg: &RunConfig| -> Vec<usize> {
        let loader = data::train_loader(Arc::clone(&ds), cfg, cursor).unwrap();
        loader.take(4).map(|b| b.unwrap().len()).collect()
    };
    let cfg = RunConfig::load_saved(&fixture(RUN_CONFIG), &[]).unwrap();
    assert_eq!(sizes(&cfg), [1, 2, 2, 2]);
    // With today's default, the same cursor gives full batches: the upgrade is what keeps the old run's batches.
    let mut today = cfg.clone();
    today.data.last_batch = LastBatch::Carry;
    assert_eq!(sizes(&today), [2, 2, 2, 2]);
}
