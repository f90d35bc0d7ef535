//! Writing and reading avdc shards, and a [`Dataset`] view over a whole folder.
//!
//! # API (for the dataloader and the tools)
//!
//! ```text
//! let ds = Dataset::open(dir)?;            // reads manifest.json, memory-maps every shard, reads row metadata
//! ds.len();                                // number of videos (rows) over all shards
//! let m: &VideoMeta = ds.meta(i)?;         // task, camera, num_frames, width, height, ... (frames never touched)
//! let (shard, row) = ds.locate(i)?;        // global index -> (shard index, row in shard)
//! let f: FrameBytes = ds.frame_bytes(i, t)?;   // stored bytes of frame t (PNG/JPEG, or raw RGB8), zero-copy
//! let img: image::RgbImage = ds.decode_frame(i, t)?;  // RGB8 pixels of frame t, whatever the codec
//! let row: RowView = ds.row(i)?;           // one decoded row: meta, frames as &[u8], actions, states
//! ds.codec_of(i)?;                         // codec of the shard holding video i
//! ```
//!
//! [`ShardReader`] is the same for one file: `open(path)`, `len()`, `codec()`, `row(i)`, `meta(i)`.
//! All readers are `Send + Sync`; a [`RowView`] and a [`FrameBytes`] keep their memory map alive, so they can be
//! moved to worker threads.
//!
//! # Layout and why
//!
//! A shard is an Arrow IPC **file**: its footer lists every record batch's offset, so row `i` is found in O(1)
//! (binary search over batch row starts read once at open) and decoded straight from the memory map; with the
//! writer's 64-byte alignment, Arrow arrays point into the map, so a `raw` shard is read with zero copies and zero
//! decode. The writer puts one record batch per video (or per small group it is given), rolls over to a new shard
//! when the target size (default 256 MiB) would be exceeded or when the codec changes (a shard is homogeneous:
//! its schema metadata states its codec), writes `<name>.arrow.tmp`, fsyncs and renames, so a kill at any moment
//! never leaves a file under a shard name that is not complete.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use arrow_ipc::MetadataVersion;
use arrow_ipc::writer::{FileWriter, IpcWriteOptions};
use arrow_schema::ArrowError;
use sha2::{Digest, Sha256};

use crate::codec::CodecError;
use crate::manifest::{ManifestError, ShardEntry, sync_dir};
use crate::record::VideoRecord;
use crate::schema::{self, Codec, SchemaError};

pub use crate::dataset::{Dataset, stats_of};

/// Default target shard size: 256 MiB.
pub const DEFAULT_SHARD_BYTES: u64 = 256 << 20;
/// Suffix of complete shard files.
pub const SHARD_SUFFIX: &str = ".arrow";
/// Suffix of shards being written (never read).
pub const TMP_SUFFIX: &str = ".arrow.tmp";

/// Errors of shard writing and reading.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Arrow failed on a shard.
    #[error("{path}: arrow: {source}")]
    Arrow {
        /// The shard.
        path: PathBuf,
        /// The Arrow error.
        source: ArrowError,
    },
    /// A shard's schema or a row's contents do not fit the avdc schema.
    #[error("{path}: {source}")]
    Schema {
        /// The shard.
        path: PathBuf,
        /// The schema error.
        source: SchemaError,
    },
    /// A shard file is not a well-formed Arrow IPC file.
    #[error("{path}: corrupt shard: {reason}")]
    Corrupt {
        /// The shard.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A row or frame index is out of range.
    #[error("{what} {index} out of range (len {len})")]
    OutOfRange {
        /// `video`, `row` or `frame`.
        what: &'static str,
        /// The index asked for.
        index: u64,
        /// The length.
        len: u64,
    },
    /// The manifest is missing or invalid.
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    /// The manifest and a shard disagree.
    #[error("{path}: {reason}")]
    Mismatch {
        /// The shard.
        path: PathBuf,
        /// What disagrees.
        reason: String,
    },
    /// A frame failed to decode.
    #[error("{path} video {video} frame {frame}: {source}")]
    Frame {
        /// The shard.
        path: PathBuf,
        /// Global video index (or row in shard for [`ShardReader`]).
        video: u64,
        /// Frame index.
        frame: usize,
        /// The codec error.
        source: CodecError,
    },
}

// ---------------------------------------------------------------------------------------------------------------
// Writing

/// Options of a [`ShardWriter`].
#[derive(Debug, Clone)]
pub struct ShardWriterOptions {
    /// Roll over to a new shard before a write would take the current one past this many bytes.
    pub target_bytes: u64,
    /// Shard file names are `<prefix>-<index:05>.arrow`.
    pub prefix: String,
    /// Index of the first shard this writer creates (for resume).
    pub first_shard: usize,
    /// Global index of the first row this writer writes (for resume).
    pub first_global_index: u64,
}

impl Default for ShardWriterOptions {
    fn default() -> Self {
        ShardWriterOptions {
            target_bytes: DEFAULT_SHARD_BYTES,
            prefix: "shard".into(),
            first_shard: 0,
            first_global_index: 0,
        }
    }
}

/// The byte sink under a shard's Arrow writer: hashes and counts everything written through it, and keeps the
/// disk close behind (see [`ShardSink::request_sync`]).
struct ShardSink {
    inner: BufWriter<File>,
    hasher: Sha256,
    bytes: u64,
    /// Bytes handed to the kernel when the last background flush was asked for.
    flushed_to: u64,
    /// Flushes the file to disk while it is written; started at the first step.
    syncer: Option<BackgroundSync>,
}

/// Ask for a background flush of a shard every this many bytes handed to the kernel; also the largest piece a
/// write hands over at once, and the capacity of the buffer that gathers the Arrow writer's small writes.
const SYNC_STEP: u64 = 256 << 10;

impl Write for ShardSink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let piece = &buf[..buf.len().min(SYNC_STEP as usize)];
        let n = self.inner.write(piece)?;
        self.hasher.update(&piece[..n]);
        self.bytes += n as u64;
        self.request_sync();
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl ShardSink {
    fn new(file: File) -> ShardSink {
        ShardSink {
            inner: BufWriter::with_capacity(SYNC_STEP as usize, file),
            hasher: Sha256::new(),
            bytes: 0,
            flushed_to: 0,
            syncer: None,
        }
    }

    /// Every [`SYNC_STEP`] bytes handed to the kernel, asks the background thread to flush the file to disk
    /// (`fdatasync`), so the fsync at close only has the last piece left to wait for. Why: a flush costs time in
    /// proportion to the bytes written since the previous flush, however long ago the kernel wrote the pages (on
    /// a VM the host's cache is what gets flushed; `sync_file_range` did not shorten it), so a single flush at
    /// close was a serial wait with both CPUs idle.
    /// Why pieces of a write: the Arrow writer hands over a whole record batch (a video of Meta-World frames) in
    /// one write; asked for only after it, the flush at close still covered the last video. With pieces the
    /// last background flush ends just after the last write and the fsync at close has little left
    /// (measurements: docs/benchmarks.md#history-ingest).
    fn request_sync(&mut self) {
        let handed = self.bytes - self.inner.buffer().len() as u64;
        if handed < self.flushed_to + SYNC_STEP {
            return;
        }
        self.flushed_to = handed;
        if self.syncer.is_none() {
            // Without a clone of the handle or a thread, the fsync at close does all the flushing.
            self.syncer = self
                .inner
                .get_ref()
                .try_clone()
                .ok()
                .and_then(BackgroundSync::start);
        }
        if let Some(s) = &self.syncer {
            s.request();
        }
    }
}

struct OpenShard {
    file: String,
    tmp: PathBuf,
    path: PathBuf,
    codec: Codec,
    writer: FileWriter<ShardSink>,
    rows: u64,
    frames: u64,
    first_global_index: u64,
}

/// A thread that runs `fdatasync` on a shard file whenever asked, one at a time, coalescing requests.
///
/// The clone shares the writer's open file description, so an error that a background flush sees would not
/// be seen again by the fsync at close (Linux reports a write-back error once per description): the first
/// error is kept and [`BackgroundSync::finish`] returns it.
struct BackgroundSync {
    shared: std::sync::Arc<(std::sync::Mutex<SyncState>, std::sync::Condvar)>,
    thread: Option<std::thread::JoinHandle<()>>,
}

#[derive(Default)]
struct SyncState {
    requested: u64,
    stop: bool,
    error: Option<std::io::Error>,
}

impl BackgroundSync {
    fn start(file: File) -> Option<BackgroundSync> {
        let shared = std::sync::Arc::new((
            std::sync::Mutex::new(SyncState::default()),
            std::sync::Condvar::new(),
        ));
        let theirs = shared.clone();
        let thread = std::thread::Builder::new()
            .name("avdc-shard-sync".into())
            .spawn(move || {
                let (state, wake) = &*theirs;
                let mut served = 0u64;
                loop {
                    let Ok(mut st) = state.lock() else { return };
                    while st.requested == served && !st.stop {
                        st = match wake.wait(st) {
                            Ok(g) => g,
                            Err(_) => return,
                        };
                    }
                    if st.stop {
                        return; // the fsync at close flushes whatever is left
                    }
                    served = st.requested;
                    drop(st);
                    let result = file.sync_data();
                    if let (Err(e), Ok(mut st)) = (result, state.lock()) {
                        st.error.get_or_insert(e);
                    }
                }
            })
            .ok()?;
        Some(BackgroundSync {
            shared,
            thread: Some(thread),
        })
    }

    fn request(&self) {
        if let Ok(mut st) = self.shared.0.lock() {
            st.requested += 1;
        }
        self.shared.1.notify_one();
    }

    /// Waits for the flush in progress, if any, and returns the first error a flush saw.
    fn finish(mut self) -> std::io::Result<()> {
        self.stop();
        match self.shared.0.lock() {
            Ok(mut st) => st.error.take().map_or(Ok(()), Err),
            Err(_) => Err(std::io::Error::other("background flush thread panicked")),
        }
    }

    fn stop(&mut self) {
        if let Ok(mut st) = self.shared.0.lock() {
            st.stop = true;
        }
        self.shared.1.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for BackgroundSync {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Writes records into size-bounded shards in a folder. See the module docs.
pub struct ShardWriter {
    dir: PathBuf,
    opts: ShardWriterOptions,
    next_shard: usize,
    next_global: u64,
    open: Option<OpenShard>,
}

/// The file name of shard `index` with `prefix`.
pub fn shard_file_name(prefix: &str, index: usize) -> String {
    format!("{prefix}-{index:05}{SHARD_SUFFIX}")
}

fn frame_bytes_len(rec: &VideoRecord) -> u64 {
    rec.frames
        .iter()
        .map(|f| match f {
            crate::Frame::Encoded(b) => b.len() as u64,
            crate::Frame::Rgb8 { data, .. } => data.len() as u64,
        })
        .sum()
}

impl ShardWriter {
    /// A writer into `dir` (which must exist).
    pub fn new(dir: &Path, opts: ShardWriterOptions) -> ShardWriter {
        ShardWriter {
            dir: dir.to_path_buf(),
            next_shard: opts.first_shard,
            next_global: opts.first_global_index,
            opts,
            open: None,
        }
    }

    /// Global index the next written row will get.
    pub fn next_global_index(&self) -> u64 {
        self.next_global
    }

    /// Index of the next shard file that will be opened (the open one, if any, has a smaller index).
    pub fn next_shard_index(&self) -> usize {
        self.next_shard
    }

    /// Writes `records` (frames already in `codec`) as one record batch. Returns the shards completed by this call
    /// (the previous shard when this batch rolled over, and this one when it reached the target size).
    pub fn write(
        &mut self,
        records: &[VideoRecord],
        codec: Codec,
    ) -> Result<Vec<ShardEntry>, ShardError> {
        let mut done = Vec::new();
        if records.is_empty() {
            return Ok(done);
        }
        let estimate: u64 =
            records.iter().map(frame_bytes_len).sum::<u64>() + 1024 * records.len() as u64;
        if let Some(open) = &self.open {
            let roll = open.codec != codec
                || open.writer.get_ref().bytes + estimate > self.opts.target_bytes;
            if roll && open.rows > 0 {
                done.extend(self.close_open()?);
            }
        }
        if self.open.is_none() {
            self.open = Some(self.open_new(codec)?);
        }
        let open = self.open.as_mut().ok_or_else(|| ShardError::Corrupt {
            path: self.dir.clone(),
            reason: "no open shard".into(),
        })?;
        let batch =
            schema::records_to_batch(records, codec).map_err(|source| ShardError::Schema {
                path: open.tmp.clone(),
                source,
            })?;
        open.writer
            .write(&batch)
            .map_err(|source| ShardError::Arrow {
                path: open.tmp.clone(),
                source,
            })?;
        open.rows += records.len() as u64;
        open.frames += records.iter().map(|r| r.frames.len() as u64).sum::<u64>();
        self.next_global += records.len() as u64;
        if open.writer.get_ref().bytes >= self.opts.target_bytes {
            done.extend(self.close_open()?);
        }
        Ok(done)
    }

    /// Closes the open shard, if any, and returns it.
    pub fn finish(mut self) -> Result<Option<ShardEntry>, ShardError> {
        self.close_open()
    }

    fn open_new(&mut self, codec: Codec) -> Result<OpenShard, ShardError> {
        let file = shard_file_name(&self.opts.prefix, self.next_shard);
        self.next_shard += 1;
        let path = self.dir.join(&file);
        let tmp = self.dir.join(format!(
            "{}{}",
            file.trim_end_matches(SHARD_SUFFIX),
            TMP_SUFFIX
        ));
        let f = File::create(&tmp).map_err(|source| ShardError::Io {
            path: tmp.clone(),
            source,
        })?;
        let sink = ShardSink::new(f);
        let options =
            IpcWriteOptions::try_new(64, false, MetadataVersion::V5).map_err(|source| {
                ShardError::Arrow {
                    path: tmp.clone(),
                    source,
                }
            })?;
        let writer = FileWriter::try_new_with_options(sink, &schema::shard_schema(codec), options)
            .map_err(|source| ShardError::Arrow {
                path: tmp.clone(),
                source,
            })?;
        Ok(OpenShard {
            file,
            tmp,
            path,
            codec,
            writer,
            rows: 0,
            frames: 0,
            first_global_index: self.next_global,
        })
    }

    fn close_open(&mut self) -> Result<Option<ShardEntry>, ShardError> {
        let Some(open) = self.open.take() else {
            return Ok(None);
        };
        let OpenShard {
            file,
            tmp,
            path,
            codec,
            writer,
            rows,
            frames,
            first_global_index,
        } = open;
        let sink = writer.into_inner().map_err(|source| ShardError::Arrow {
            path: tmp.clone(),
            source,
        })?;
        let ShardSink {
            inner,
            hasher,
            bytes,
            flushed_to: _,
            syncer,
        } = sink;
        let f = inner.into_inner().map_err(|e| ShardError::Io {
            path: tmp.clone(),
            source: e.into_error(),
        })?;
        syncer
            .map_or(Ok(()), BackgroundSync::finish)
            .and_then(|()| f.sync_all())
            .map_err(|source| ShardError::Io {
                path: tmp.clone(),
                source,
            })?;
        drop(f);
        fs::rename(&tmp, &path).map_err(|source| ShardError::Io {
            path: path.clone(),
            source,
        })?;
        sync_dir(&self.dir).map_err(|source| ShardError::Io {
            path: self.dir.clone(),
            source,
        })?;
        Ok(Some(ShardEntry {
            file,
            rows,
            bytes,
            sha256: hex::encode(hasher.finalize()),
            first_global_index,
            frames,
            codec,
        }))
    }
}

/// sha256 (lower-case hex) and size of a file, streamed.
pub fn file_sha256(path: &Path) -> Result<(String, u64), ShardError> {
    let io = |source| ShardError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = File::open(path).map_err(io)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = std::io::Read::read(&mut f, &mut buf).map_err(io)?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
        n += k as u64;
    }
    Ok((hex::encode(h.finalize()), n))
}

mod reader;

pub use reader::{FrameBytes, RowView, ShardReader, VideoMeta, decode_stored};
