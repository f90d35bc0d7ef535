//! `avdc-data merge PARTS... --out DIR`: join the parts of a job-array ingest into one dataset.
//!
//! Parts written with `--shard-of i/n` are ordered by `i` (all of `0..n` must be present, each once), so the
//! merged dataset lists the videos in the order one single ingest would have; other datasets are joined in the
//! order given. Every shard is checked against its part's sha256 while it is copied (to `*.arrow.tmp`, fsync,
//! rename), renamed `shard-NNNNN.arrow` in global order, and the manifest is written last, as ingest does.

use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use avdc_datasets::ShardEntry;
use avdc_datasets::manifest::{MANIFEST_FILE, Manifest, sync_dir};
use avdc_datasets::schema::{SCHEMA_VERSION, expected_fingerprint};
use avdc_datasets::shard::{ShardReader, TMP_SUFFIX, shard_file_name, stats_of};
use sha2::{Digest, Sha256};

use crate::exit;
use crate::exit::Locked;

/// Arguments of `avdc-data merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Part dataset folders.
    #[arg(required = true)]
    pub parts: Vec<PathBuf>,
    /// Output dataset folder (created; must be empty).
    #[arg(long)]
    pub out: PathBuf,
}

/// Copies `src` to `dst` through `dst.tmp`, returning its sha256 and size.
fn copy_checked(src: &Path, dst: &Path) -> anyhow::Result<(String, u64)> {
    let tmp = dst.with_file_name(format!(
        "{}{TMP_SUFFIX}",
        dst.file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("shard")
            .trim_end_matches(".arrow")
    ));
    let mut input = File::open(src).with_context(|| format!("open {}", src.display()))?;
    let mut output = File::create(&tmp).with_context(|| format!("create {}", tmp.display()))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = input
            .read(&mut buf)
            .with_context(|| format!("read {}", src.display()))?;
        if k == 0 {
            break;
        }
        hasher.update(&buf[..k]);
        output
            .write_all(&buf[..k])
            .with_context(|| format!("write {}", tmp.display()))?;
        n += k as u64;
    }
    output
        .sync_all()
        .with_context(|| format!("fsync {}", tmp.display()))?;
    drop(output);
    std::fs::rename(&tmp, dst)
        .with_context(|| format!("rename {} to {}", tmp.display(), dst.display()))?;
    Ok((hex::encode(hasher.finalize()), n))
}

/// Orders the parts: by `part.index` when every part has one (checking completeness), else as given.
fn order_parts(parts: &[PathBuf]) -> anyhow::Result<Vec<(PathBuf, Manifest)>> {
    let mut loaded = Vec::with_capacity(parts.len());
    for p in parts {
        let m = Manifest::read(p)
            .with_context(|| format!("part {} (is it a finished ingest?)", p.display()))?;
        if m.schema_version != SCHEMA_VERSION || m.schema_fingerprint != expected_fingerprint() {
            bail!(
                "part {}: shard schema v{} / {} differs from this tool's v{SCHEMA_VERSION} / {}",
                p.display(),
                m.schema_version,
                m.schema_fingerprint,
                expected_fingerprint()
            );
        }
        loaded.push((p.clone(), m));
    }
    if loaded.iter().all(|(_, m)| m.part.is_some()) {
        let count = loaded[0].1.part.map_or(0, |p| p.count);
        let mut seen = vec![None; count as usize];
        for (path, m) in &loaded {
            let part = m
                .part
                .unwrap_or(avdc_datasets::manifest::PartInfo { index: 0, count: 0 });
            if part.count != count {
                bail!(
                    "part {} is {}/{}, others are of {count}",
                    path.display(),
                    part.index,
                    part.count
                );
            }
            if let Some(prev) = seen[part.index as usize].replace(path.clone()) {
                bail!(
                    "parts {} and {} are both part {}/{count}",
                    prev.display(),
                    path.display(),
                    part.index
                );
            }
        }
        if let Some(missing) = seen.iter().position(Option::is_none) {
            bail!("part {missing}/{count} is missing");
        }
        loaded.sort_by_key(|(_, m)| m.part.map_or(0, |p| p.index));
    }
    Ok(loaded)
}

/// Runs the subcommand.
pub fn run(args: &MergeArgs) -> anyhow::Result<i32> {
    let parts = order_parts(&args.parts)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("create {}", args.out.display()))?;
    let lock_path = args.out.join(avdc_ingest::pipeline::LOCK_FILE);
    let lock = File::options()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)?;
    if lock.try_lock().is_err() {
        return Err(Locked(args.out.display().to_string()).into());
    }
    if let Some(e) = std::fs::read_dir(&args.out)?
        .flatten()
        .find(|e| e.file_name() != avdc_ingest::pipeline::LOCK_FILE)
    {
        bail!(
            "{} is not empty (holds `{}`); merge into an empty folder",
            args.out.display(),
            e.file_name().to_string_lossy()
        );
    }
    let mut shards = Vec::new();
    let mut metas = Vec::new();
    let mut ids: HashMap<String, String> = HashMap::new();
    let (mut rejects, mut warnings, mut configs) = (Vec::new(), Vec::new(), Vec::new());
    let mut global = 0u64;
    for (dir, m) in &parts {
        for entry in &m.shards {
            let src = dir.join(&entry.file);
            let file = shard_file_name("shard", shards.len());
            let dst = args.out.join(&file);
            let (sha, bytes) = copy_checked(&src, &dst)?;
            if sha != entry.sha256 || bytes != entry.bytes {
                bail!(
                    "{}: sha256 {sha} / {bytes} bytes, its manifest says {} / {}",
                    src.display(),
                    entry.sha256,
                    entry.bytes
                );
            }
            let reader = ShardReader::open(&dst)?;
            for meta in reader.all_meta()? {
                if let Some(prev) = ids.insert(meta.video_id.clone(), dir.display().to_string()) {
                    bail!(
                        "video_id `{}` is in {} and in {}",
                        meta.video_id,
                        prev,
                        dir.display()
                    );
                }
                metas.push(meta);
            }
            shards.push(ShardEntry {
                file,
                first_global_index: global,
                ..entry.clone()
            });
            global += entry.rows;
        }
        rejects.extend(m.rejects.iter().cloned());
        warnings.extend(m.warnings.iter().cloned());
        configs.push(serde_json::json!({"part": dir.display().to_string(), "config": m.config}));
    }
    sync_dir(&args.out)?;
    let manifest = Manifest {
        rejects,
        warnings,
        ..Manifest::new(
            "avdc-data merge",
            env!("CARGO_PKG_VERSION"),
            serde_json::json!({ "merged_from": configs }),
            shards,
        )
    };
    let stats = stats_of(&metas, &manifest);
    stats.write(&args.out)?;
    stats.write_card(&manifest, &args.out)?;
    manifest.write(&args.out)?;
    eprintln!(
        "avdc-data: merged {} parts: {} videos, {} frames in {} shards into {} ({})",
        parts.len(),
        manifest.videos,
        manifest.frames,
        manifest.shards.len(),
        args.out.display(),
        MANIFEST_FILE
    );
    Ok(if manifest.rejects.is_empty() {
        exit::OK
    } else {
        exit::REJECTS
    })
}
