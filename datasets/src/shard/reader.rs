//! Reading one shard: memory map, footer, O(1) row lookup, zero-copy row views. See [`crate::shard`] for the API.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::Arc;

use arrow_array::{Array, LargeBinaryArray, RecordBatch};
use arrow_buffer::Buffer;
use arrow_ipc::Block;
use arrow_ipc::reader::FileDecoder;
use image::RgbImage;
use memmap2::Mmap;

use super::ShardError;
use crate::codec::{self, CodecError};
use crate::record::{TextSource, VideoRecord};
use crate::schema::{self, Codec, Columns, SchemaError, col};

/// Per-video metadata (everything but the frames).
#[derive(Debug, Clone, PartialEq)]
pub struct VideoMeta {
    /// Stable video id.
    pub video_id: String,
    /// Episode id.
    pub episode_id: String,
    /// Reader name.
    pub source: String,
    /// Folder or file the frames came from.
    pub source_path: String,
    /// Task text.
    pub task: String,
    /// Where the text came from.
    pub text_source: TextSource,
    /// Camera / view name.
    pub camera: String,
    /// Number of frames.
    pub num_frames: u32,
    /// Frame height.
    pub height: u32,
    /// Frame width.
    pub width: u32,
    /// Frames per second, when known.
    pub fps: Option<f32>,
    /// Whether the row has actions.
    pub has_actions: bool,
    /// Whether the row has states.
    pub has_states: bool,
    /// The `extra` JSON text, when present.
    pub extra: Option<String>,
}

fn meta_at(
    cols: &Columns<'_>,
    batch: &RecordBatch,
    actions: usize,
    states: usize,
    row: usize,
) -> Result<VideoMeta, SchemaError> {
    let t = |i: usize| cols.strings[i].value(row).to_string();
    let ts = cols.strings[col::TEXT_SOURCE].value(row);
    Ok(VideoMeta {
        video_id: t(col::VIDEO_ID),
        episode_id: t(col::EPISODE_ID),
        source: t(col::SOURCE),
        source_path: t(col::SOURCE_PATH),
        task: t(col::TASK),
        text_source: TextSource::parse(ts).ok_or_else(|| SchemaError::Column {
            column: "text_source",
            row,
            reason: format!("unknown text source `{ts}`"),
        })?,
        camera: t(col::CAMERA),
        num_frames: cols.nums[0].value(row),
        height: cols.nums[1].value(row),
        width: cols.nums[2].value(row),
        fps: (!cols.fps.is_null(row)).then(|| cols.fps.value(row)),
        has_actions: !batch.column(actions).is_null(row),
        has_states: !batch.column(states).is_null(row),
        extra: (!cols.extra.is_null(row)).then(|| cols.extra.value(row).to_string()),
    })
}

/// One memory-mapped shard file.
pub struct ShardReader {
    path: PathBuf,
    buffer: Buffer,
    decoder: FileDecoder,
    meta_decoder: FileDecoder,
    blocks: Vec<Block>,
    /// `row_starts[b]` = first row of batch `b`; last entry = number of rows.
    row_starts: Vec<u64>,
    codec: Codec,
}

impl std::fmt::Debug for ShardReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShardReader")
            .field("path", &self.path)
            .field("rows", &self.len())
            .field("codec", &self.codec)
            .finish()
    }
}

fn corrupt(path: &Path, reason: impl Into<String>) -> ShardError {
    ShardError::Corrupt {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Length of a batch message's rows, read from its flatbuffer header without touching the body.
fn batch_rows(path: &Path, buf: &[u8], block: &Block) -> Result<u64, ShardError> {
    let start =
        usize::try_from(block.offset()).map_err(|_| corrupt(path, "negative block offset"))?;
    let meta_len = usize::try_from(block.metaDataLength())
        .map_err(|_| corrupt(path, "negative metadata length"))?;
    let body_len =
        usize::try_from(block.bodyLength()).map_err(|_| corrupt(path, "negative body length"))?;
    let end = start
        .checked_add(meta_len)
        .and_then(|e| e.checked_add(body_len));
    if end.is_none_or(|e| e > buf.len()) || meta_len < 8 {
        return Err(corrupt(
            path,
            format!("record batch block at {start} runs past the end of the file"),
        ));
    }
    let meta = &buf[start..start + meta_len];
    let fb = if meta[..4] == [0xFF; 4] {
        &meta[8..]
    } else {
        &meta[4..]
    };
    let msg = arrow_ipc::root_as_message(fb)
        .map_err(|e| corrupt(path, format!("bad message header: {e}")))?;
    let rb = msg
        .header_as_record_batch()
        .ok_or_else(|| corrupt(path, "block is not a record batch"))?;
    u64::try_from(rb.length()).map_err(|_| corrupt(path, "negative row count"))
}

impl ShardReader {
    /// Memory-maps and opens a shard, checking its schema.
    pub fn open(path: &Path) -> Result<ShardReader, ShardError> {
        let file = File::open(path).map_err(|source| ShardError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        // SAFETY: shards are immutable once renamed into place; the map is read-only and kept alive by the
        // Buffer's owner for as long as any array points into it.
        let mmap = unsafe { Mmap::map(&file) }.map_err(|source| ShardError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let len = mmap.len();
        if len < 16 || &mmap[..6] != b"ARROW1" {
            return Err(corrupt(
                path,
                "not an Arrow IPC file (missing ARROW1 magic)",
            ));
        }
        let mut trailer = [0u8; 10];
        trailer.copy_from_slice(&mmap[len - 10..]);
        let footer_len = arrow_ipc::reader::read_footer_length(trailer)
            .map_err(|e| corrupt(path, e.to_string()))?;
        if footer_len + 10 + 8 > len {
            return Err(corrupt(
                path,
                format!("footer length {footer_len} exceeds the file"),
            ));
        }
        let ptr =
            NonNull::new(mmap.as_ptr() as *mut u8).ok_or_else(|| corrupt(path, "empty map"))?;
        let mmap = Arc::new(mmap);
        // SAFETY: `ptr..ptr+len` is the mapped region, owned by `mmap`, which the Buffer keeps alive.
        let buffer = unsafe { Buffer::from_custom_allocation(ptr, len, mmap) };
        let footer_bytes = &buffer.as_slice()[len - 10 - footer_len..len - 10];
        let footer = arrow_ipc::root_as_footer(footer_bytes)
            .map_err(|e| corrupt(path, format!("bad footer: {e}")))?;
        let fb_schema = footer
            .schema()
            .ok_or_else(|| corrupt(path, "footer has no schema"))?;
        let arrow_schema = Arc::new(
            arrow_ipc::convert::try_fb_to_schema(fb_schema)
                .map_err(|e| corrupt(path, format!("bad schema: {e}")))?,
        );
        let codec = schema::check_schema(&arrow_schema).map_err(|source| ShardError::Schema {
            path: path.to_path_buf(),
            source,
        })?;
        if footer.dictionaries().is_some_and(|d| !d.is_empty()) {
            return Err(corrupt(path, "avdc shards have no dictionaries"));
        }
        let blocks: Vec<Block> = footer
            .recordBatches()
            .map(|b| b.iter().copied().collect())
            .unwrap_or_default();
        let mut row_starts = Vec::with_capacity(blocks.len() + 1);
        let mut rows = 0u64;
        for b in &blocks {
            row_starts.push(rows);
            rows += batch_rows(path, buffer.as_slice(), b)?;
        }
        row_starts.push(rows);
        let version = footer.version();
        let decoder = FileDecoder::new(arrow_schema.clone(), version).with_require_alignment(false);
        let meta_decoder =
            FileDecoder::new(arrow_schema, version).with_projection(col::METADATA.to_vec());
        Ok(ShardReader {
            path: path.to_path_buf(),
            buffer,
            decoder,
            meta_decoder,
            blocks,
            row_starts,
            codec,
        })
    }

    /// The shard's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.row_starts.last().copied().unwrap_or(0) as usize
    }

    /// Whether the shard has no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Codec of every frame in the shard.
    pub fn codec(&self) -> Codec {
        self.codec
    }

    /// The whole mapped file (for checks that a frame slice points into the map).
    pub fn mapped(&self) -> &[u8] {
        self.buffer.as_slice()
    }

    fn locate(&self, row: usize) -> Result<(usize, usize), ShardError> {
        if row >= self.len() {
            return Err(ShardError::OutOfRange {
                what: "row",
                index: row as u64,
                len: self.len() as u64,
            });
        }
        let b = self.row_starts.partition_point(|&s| s <= row as u64) - 1;
        Ok((b, row - self.row_starts[b] as usize))
    }

    fn decode_batch(&self, decoder: &FileDecoder, b: usize) -> Result<RecordBatch, ShardError> {
        let block = &self.blocks[b];
        let len = block.metaDataLength() as usize + block.bodyLength() as usize;
        let data = self.buffer.slice_with_length(block.offset() as usize, len);
        decoder
            .read_record_batch(block, &data)
            .map_err(|source| ShardError::Arrow {
                path: self.path.clone(),
                source,
            })?
            .ok_or_else(|| corrupt(&self.path, format!("block {b} holds no record batch")))
    }

    /// Decodes row `row` (zero-copy: frame slices point into the map).
    pub fn row(&self, row: usize) -> Result<RowView, ShardError> {
        let (b, r) = self.locate(row)?;
        let batch = self.decode_batch(&self.decoder, b)?;
        RowView::new(batch, r, self.codec, &self.path)
    }

    /// Metadata of row `row` (the frames column is not decoded).
    pub fn meta(&self, row: usize) -> Result<VideoMeta, ShardError> {
        let (b, r) = self.locate(row)?;
        let batch = self.decode_batch(&self.meta_decoder, b)?;
        let schema_err = |source| ShardError::Schema {
            path: self.path.clone(),
            source,
        };
        let cols = Columns::new(&batch, 13).map_err(schema_err)?;
        meta_at(&cols, &batch, 11, 12, r).map_err(schema_err)
    }

    /// Metadata of every row, in order (the frames column is not decoded).
    pub fn all_meta(&self) -> Result<Vec<VideoMeta>, ShardError> {
        let schema_err = |source| ShardError::Schema {
            path: self.path.clone(),
            source,
        };
        let mut out = Vec::with_capacity(self.len());
        for b in 0..self.blocks.len() {
            let batch = self.decode_batch(&self.meta_decoder, b)?;
            let cols = Columns::new(&batch, 13).map_err(schema_err)?;
            for r in 0..batch.num_rows() {
                out.push(meta_at(&cols, &batch, 11, 12, r).map_err(schema_err)?);
            }
        }
        Ok(out)
    }
}

/// The stored bytes of one frame; derefs to `&[u8]` pointing into the shard's memory map.
#[derive(Debug, Clone)]
pub struct FrameBytes {
    values: LargeBinaryArray,
    index: usize,
}

impl std::ops::Deref for FrameBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.values.value(self.index)
    }
}

impl AsRef<[u8]> for FrameBytes {
    fn as_ref(&self) -> &[u8] {
        self
    }
}

/// One decoded row: metadata plus borrowed frame bytes.
#[derive(Debug, Clone)]
pub struct RowView {
    batch: RecordBatch,
    row: usize,
    codec: Codec,
    values: LargeBinaryArray,
    first_frame: usize,
    num_frames: usize,
    meta: VideoMeta,
}

impl RowView {
    fn new(
        batch: RecordBatch,
        row: usize,
        codec: Codec,
        path: &Path,
    ) -> Result<RowView, ShardError> {
        let schema_err = |source| ShardError::Schema {
            path: path.to_path_buf(),
            source,
        };
        let cols = Columns::new(&batch, col::EXTRA).map_err(schema_err)?;
        let meta = meta_at(&cols, &batch, col::ACTIONS, col::STATES, row).map_err(schema_err)?;
        let (list, values) = schema::frames_column(&batch).map_err(schema_err)?;
        let offsets = list.value_offsets();
        let (first_frame, end) = (offsets[row] as usize, offsets[row + 1] as usize);
        let values = values.clone();
        if end - first_frame != meta.num_frames as usize {
            return Err(ShardError::Mismatch {
                path: path.to_path_buf(),
                reason: format!(
                    "video `{}` has {} frames, num_frames says {}",
                    meta.video_id,
                    end - first_frame,
                    meta.num_frames
                ),
            });
        }
        Ok(RowView {
            batch,
            row,
            codec,
            values,
            first_frame,
            num_frames: end - first_frame,
            meta,
        })
    }

    /// The row's metadata.
    pub fn meta(&self) -> &VideoMeta {
        &self.meta
    }

    /// The shard codec of the frames.
    pub fn codec(&self) -> Codec {
        self.codec
    }

    /// Number of frames.
    pub fn num_frames(&self) -> usize {
        self.num_frames
    }

    /// Stored bytes of frame `t`, borrowed from the map.
    pub fn frame(&self, t: usize) -> Option<&[u8]> {
        (t < self.num_frames).then(|| self.values.value(self.first_frame + t))
    }

    /// Stored bytes of frame `t` as an owned handle that keeps the map alive.
    pub fn frame_bytes(&self, t: usize) -> Result<FrameBytes, ShardError> {
        if t >= self.num_frames {
            return Err(ShardError::OutOfRange {
                what: "frame",
                index: t as u64,
                len: self.num_frames as u64,
            });
        }
        Ok(FrameBytes {
            values: self.values.clone(),
            index: self.first_frame + t,
        })
    }

    /// Frame `t` as RGB8 pixels.
    pub fn decode_frame(&self, t: usize) -> Result<RgbImage, CodecError> {
        let bytes = self.frame(t).ok_or(CodecError::RawLength {
            len: 0,
            width: 0,
            height: 0,
            expected: 0,
        })?;
        decode_stored(bytes, self.codec, self.meta.width, self.meta.height)
    }

    /// The row's actions, when present.
    pub fn actions(&self) -> Result<Option<Vec<Vec<f32>>>, SchemaError> {
        schema::vectors_at(&self.batch, col::ACTIONS, self.row)
    }

    /// The row's states, when present.
    pub fn states(&self) -> Result<Option<Vec<Vec<f32>>>, SchemaError> {
        schema::vectors_at(&self.batch, col::STATES, self.row)
    }

    /// The row as an owned [`VideoRecord`] (frames copied).
    pub fn to_record(&self) -> Result<VideoRecord, SchemaError> {
        let recs = schema::batch_to_records(&self.batch.slice(self.row, 1))?;
        recs.into_iter().next().ok_or(SchemaError::Column {
            column: "video_id",
            row: self.row,
            reason: "row vanished".into(),
        })
    }
}

/// Decodes stored frame bytes of a shard with `codec` to RGB8.
pub fn decode_stored(
    bytes: &[u8],
    codec: Codec,
    width: u32,
    height: u32,
) -> Result<RgbImage, CodecError> {
    match codec {
        Codec::Raw => codec::raw_rgb8(bytes, width, height),
        Codec::Png | Codec::Jpeg { .. } => codec::decode_rgb8(bytes),
    }
}
