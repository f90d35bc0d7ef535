//! [`Dataset`]: a complete dataset folder (manifest + shards) with global indexing; the view the dataloader and
//! `avdc-data` read through. See the API summary in [`crate::shard`].
//!
//! Why metadata is read eagerly at open: the sampler needs every video's length, task and size before it draws a
//! single frame, and the metadata columns are a few hundred bytes per video, read from the memory map without
//! touching the frames; frames are decoded lazily, per request.

use std::path::{Path, PathBuf};

use image::RgbImage;
use sha2::{Digest, Sha256};

use crate::manifest::{Manifest, ShardEntry};
use crate::schema::Codec;
use crate::shard::{FrameBytes, RowView, ShardError, ShardReader, VideoMeta, file_sha256};

/// A complete dataset folder: manifest + shards, with global indexing.
#[derive(Debug)]
pub struct Dataset {
    dir: PathBuf,
    manifest: Manifest,
    shards: Vec<ShardReader>,
    metas: Vec<VideoMeta>,
    /// Global index of each shard's first row, plus the total at the end.
    starts: Vec<u64>,
}

impl Dataset {
    /// Opens `dir`: reads `manifest.json` (a folder without it is unfinished and refused), memory-maps every
    /// listed shard, checks row counts and sizes against the manifest and reads every row's metadata.
    /// Checksums are not recomputed here (see [`Dataset::verify_checksums`]).
    pub fn open(dir: &Path) -> Result<Dataset, ShardError> {
        let manifest = Manifest::read(dir)?;
        let mut parts = Vec::with_capacity(manifest.shards.len());
        for entry in &manifest.shards {
            parts.push(open_shard(dir, entry)?);
        }
        Ok(Dataset::from_parts(dir, manifest, parts))
    }

    /// Like [`Dataset::open`], but a shard that cannot be opened (missing, truncated, corrupt footer, rows or
    /// codec that disagree with the manifest, unreadable metadata) is left out of the view and reported instead
    /// of stopping at the first one: one message per such shard, naming its file. The view then holds only the
    /// shards that opened (global indices of the shards after a left-out one shift down); `avdc-data verify`
    /// uses it to check everything it can. Fails only when the manifest itself cannot be read.
    pub fn open_lenient(dir: &Path) -> Result<(Dataset, Vec<String>), ShardError> {
        let manifest = Manifest::read(dir)?;
        let mut parts = Vec::with_capacity(manifest.shards.len());
        let mut problems = Vec::new();
        for entry in &manifest.shards {
            match open_shard(dir, entry) {
                Ok(p) => parts.push(p),
                Err(e) => problems.push(e.to_string()),
            }
        }
        Ok((Dataset::from_parts(dir, manifest, parts), problems))
    }

    fn from_parts(
        dir: &Path,
        manifest: Manifest,
        parts: Vec<(ShardReader, Vec<VideoMeta>)>,
    ) -> Dataset {
        let mut shards = Vec::with_capacity(parts.len());
        let mut metas = Vec::with_capacity(manifest.videos as usize);
        let mut starts = Vec::with_capacity(parts.len() + 1);
        for (reader, m) in parts {
            starts.push(metas.len() as u64);
            metas.extend(m);
            shards.push(reader);
        }
        starts.push(metas.len() as u64);
        Dataset {
            dir: dir.to_path_buf(),
            manifest,
            shards,
            metas,
            starts,
        }
    }

    /// The dataset folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The shards, in global order.
    pub fn shards(&self) -> &[ShardReader] {
        &self.shards
    }

    /// Number of videos.
    pub fn len(&self) -> usize {
        self.metas.len()
    }

    /// Whether the dataset has no videos.
    pub fn is_empty(&self) -> bool {
        self.metas.is_empty()
    }

    /// Metadata of every video, in global order.
    pub fn metas(&self) -> &[VideoMeta] {
        &self.metas
    }

    /// sha256 (hex) over every video's `video_id`, frame count, size and task, in global order: what a loader
    /// position (epoch, index) refers to. Why not the shards' checksums: a moved copy, or the same videos
    /// sharded or compressed differently, is the same data for a training run; another dataset is not. The
    /// trainer records it in every checkpoint and refuses a `--resume` whose `data.path` has another.
    pub fn videos_digest(&self) -> String {
        let mut h = Sha256::new();
        for m in &self.metas {
            for part in [
                m.video_id.as_bytes(),
                &m.num_frames.to_le_bytes(),
                &m.width.to_le_bytes(),
                &m.height.to_le_bytes(),
                m.task.as_bytes(),
            ] {
                h.update((part.len() as u64).to_le_bytes());
                h.update(part);
            }
        }
        hex::encode(h.finalize())
    }

    /// Metadata of video `i`.
    pub fn meta(&self, i: usize) -> Result<&VideoMeta, ShardError> {
        self.metas.get(i).ok_or(ShardError::OutOfRange {
            what: "video",
            index: i as u64,
            len: self.len() as u64,
        })
    }

    /// Global index → (shard index, row in shard).
    pub fn locate(&self, i: usize) -> Result<(usize, usize), ShardError> {
        if i >= self.len() {
            return Err(ShardError::OutOfRange {
                what: "video",
                index: i as u64,
                len: self.len() as u64,
            });
        }
        let s = self.starts.partition_point(|&st| st <= i as u64) - 1;
        Ok((s, i - self.starts[s] as usize))
    }

    /// Where video `i` lies, for messages: `<shard file> row <r>, video <i> (`<video_id>`)`.
    pub fn location(&self, i: usize) -> String {
        match (self.locate(i), self.metas.get(i)) {
            (Ok((s, r)), Some(m)) => format!(
                "{} row {r}, video {i} (`{}`)",
                self.shards[s].path().display(),
                m.video_id
            ),
            _ => format!("video {i}"),
        }
    }

    /// Codec of the shard holding video `i`.
    pub fn codec_of(&self, i: usize) -> Result<Codec, ShardError> {
        Ok(self.shards[self.locate(i)?.0].codec())
    }

    /// Decodes video `i`'s row.
    pub fn row(&self, i: usize) -> Result<RowView, ShardError> {
        let (s, r) = self.locate(i)?;
        self.shards[s].row(r)
    }

    /// Stored bytes of frame `t` of video `i` (zero-copy).
    pub fn frame_bytes(&self, i: usize, t: usize) -> Result<FrameBytes, ShardError> {
        self.row(i)?.frame_bytes(t)
    }

    /// Frame `t` of video `i` as RGB8 pixels.
    pub fn decode_frame(&self, i: usize, t: usize) -> Result<RgbImage, ShardError> {
        let (s, _) = self.locate(i)?;
        let row = self.row(i)?;
        if t >= row.num_frames() {
            return Err(ShardError::OutOfRange {
                what: "frame",
                index: t as u64,
                len: row.num_frames() as u64,
            });
        }
        row.decode_frame(t).map_err(|source| ShardError::Frame {
            path: self.shards[s].path().to_path_buf(),
            video: i as u64,
            frame: t,
            source,
        })
    }

    /// Recomputes every shard's sha256 and size and compares with the manifest; returns one message per problem.
    pub fn verify_checksums(&self) -> Vec<String> {
        let mut problems = Vec::new();
        for entry in &self.manifest.shards {
            let path = self.dir.join(&entry.file);
            match file_sha256(&path) {
                Ok((sha, bytes)) => {
                    if sha != entry.sha256 || bytes != entry.bytes {
                        problems.push(format!(
                            "{}: sha256 {sha} / {bytes} bytes, manifest says {} / {} bytes",
                            path.display(),
                            entry.sha256,
                            entry.bytes
                        ));
                    }
                }
                Err(e) => problems.push(e.to_string()),
            }
        }
        problems
    }

    /// Decodes every frame of every video and checks its size against the row; returns one message per problem.
    pub fn verify_frames(&self) -> Vec<String> {
        let mut problems = Vec::new();
        for i in 0..self.len() {
            let row = match self.row(i) {
                Ok(r) => r,
                Err(e) => {
                    problems.push(e.to_string());
                    continue;
                }
            };
            let m = row.meta();
            // The shard file and the row in it, so that a message names the file to look at.
            let at = match self.locate(i) {
                Ok((s, r)) => format!("{} row {r}", self.shards[s].path().display()),
                Err(e) => e.to_string(),
            };
            for t in 0..row.num_frames() {
                match row.decode_frame(t) {
                    Ok(img) if (img.width(), img.height()) == (m.width, m.height) => {}
                    Ok(img) => problems.push(format!(
                        "{at}: video {i} (`{}`) frame {t}: decoded {}x{}, row says {}x{}",
                        m.video_id,
                        img.width(),
                        img.height(),
                        m.width,
                        m.height
                    )),
                    Err(e) => {
                        problems.push(format!("{at}: video {i} (`{}`) frame {t}: {e}", m.video_id))
                    }
                }
            }
        }
        problems
    }

    /// Counts over the dataset (what `stats.json` holds).
    pub fn stats(&self) -> crate::manifest::Stats {
        stats_of(&self.metas, &self.manifest)
    }
}

/// Opens one shard listed in the manifest and reads its metadata, checking rows, size and codec against the
/// manifest entry.
fn open_shard(dir: &Path, entry: &ShardEntry) -> Result<(ShardReader, Vec<VideoMeta>), ShardError> {
    let path = dir.join(&entry.file);
    let reader = ShardReader::open(&path)?;
    let size = reader.mapped().len() as u64;
    if reader.len() as u64 != entry.rows || size != entry.bytes {
        return Err(ShardError::Mismatch {
            path,
            reason: format!(
                "manifest says {} rows / {} bytes, file has {} rows / {size} bytes",
                entry.rows,
                entry.bytes,
                reader.len()
            ),
        });
    }
    if !reader.codec().same_kind(entry.codec) {
        return Err(ShardError::Mismatch {
            path,
            reason: format!(
                "manifest says codec {}, file says {}",
                entry.codec.name(),
                reader.codec().name()
            ),
        });
    }
    let metas = reader.all_meta()?;
    Ok((reader, metas))
}

/// Counts over row metadata and a manifest.
pub fn stats_of(metas: &[VideoMeta], manifest: &Manifest) -> crate::manifest::Stats {
    let mut st = crate::manifest::Stats {
        videos: metas.len() as u64,
        ..Default::default()
    };
    let mut episodes = std::collections::BTreeSet::new();
    for m in metas {
        episodes.insert(m.episode_id.as_str());
        st.frames += m.num_frames as u64;
        *st.tasks.entry(m.task.clone()).or_default() += 1;
        *st.sources.entry(m.source.clone()).or_default() += 1;
        *st.cameras.entry(m.camera.clone()).or_default() += 1;
        *st.resolutions
            .entry(format!("{}x{}", m.width, m.height))
            .or_default() += 1;
        st.with_actions += m.has_actions as u64;
        st.with_states += m.has_states as u64;
    }
    st.episodes = episodes.len() as u64;
    st.min_frames = metas.iter().map(|m| m.num_frames as u64).min().unwrap_or(0);
    st.max_frames = metas.iter().map(|m| m.num_frames as u64).max().unwrap_or(0);
    for s in &manifest.shards {
        *st.codecs.entry(s.codec.name().to_string()).or_default() += s.frames;
        st.bytes += s.bytes;
    }
    st.rejects = manifest.rejects.len() as u64;
    st
}
