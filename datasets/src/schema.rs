//! The one Arrow schema of an avdc shard, and the conversions between [`VideoRecord`]s and record batches.
//!
//! Why one place: the writer (`avdc-ingest`), the reader ([`crate::shard`]), `avdc-data` and the dataloader must
//! agree on every column name, type and nullability, and a shard written by one tool version must be recognisable
//! by the next. The schema is therefore built by [`shard_schema`] only, versioned by [`SCHEMA_VERSION`] and
//! identified by [`schema_fingerprint`] (a hash of the fields, not of the metadata, so shards with different codecs
//! still share a fingerprint).
//!
//! Columns (one row per video = one camera view of one episode):
//!
//! | column | type | notes |
//! |---|---|---|
//! | `video_id`, `episode_id`, `source`, `source_path`, `task`, `text_source`, `camera` | Utf8 | non-null |
//! | `num_frames`, `height`, `width` | UInt32 | non-null |
//! | `fps` | Float32 | nullable |
//! | `frames` | List<LargeBinary> | one entry per frame: PNG/JPEG bytes, or raw RGB8 `height*width*3` bytes |
//! | `actions`, `states` | List<List<Float32>> | nullable: one vector per step |
//! | `extra` | Utf8 | nullable JSON |
//!
//! Schema metadata: `avdc.schema_version`, `avdc.codec` (`png` | `jpeg` | `raw`) and, for JPEG,
//! `avdc.jpeg_quality`. The codec is a property of a shard: every frame of a shard is in that codec.

use std::collections::HashMap;
use std::sync::Arc;

use arrow_array::builder::{
    Float32Builder, LargeBinaryBuilder, ListBuilder, StringBuilder, UInt32Builder,
};
use arrow_array::{
    Array, ArrayRef, Float32Array, LargeBinaryArray, ListArray, RecordBatch, StringArray,
    UInt32Array,
};
use arrow_schema::{ArrowError, DataType, Field, Schema, SchemaRef};
use sha2::{Digest, Sha256};

use crate::record::{Frame, TextSource, VideoRecord};

/// Version of the shard schema; bumped on any change of columns or of their meaning.
pub const SCHEMA_VERSION: u32 = 1;
/// Schema metadata key holding [`SCHEMA_VERSION`].
pub const META_SCHEMA_VERSION: &str = "avdc.schema_version";
/// Schema metadata key holding the codec name (`png`, `jpeg`, `raw`).
pub const META_CODEC: &str = "avdc.codec";
/// Schema metadata key holding the JPEG quality (only for `jpeg`).
pub const META_JPEG_QUALITY: &str = "avdc.jpeg_quality";

/// Column indices, in schema order.
pub mod col {
    /// `video_id`
    pub const VIDEO_ID: usize = 0;
    /// `episode_id`
    pub const EPISODE_ID: usize = 1;
    /// `source`
    pub const SOURCE: usize = 2;
    /// `source_path`
    pub const SOURCE_PATH: usize = 3;
    /// `task`
    pub const TASK: usize = 4;
    /// `text_source`
    pub const TEXT_SOURCE: usize = 5;
    /// `camera`
    pub const CAMERA: usize = 6;
    /// `num_frames`
    pub const NUM_FRAMES: usize = 7;
    /// `height`
    pub const HEIGHT: usize = 8;
    /// `width`
    pub const WIDTH: usize = 9;
    /// `fps`
    pub const FPS: usize = 10;
    /// `frames`
    pub const FRAMES: usize = 11;
    /// `actions`
    pub const ACTIONS: usize = 12;
    /// `states`
    pub const STATES: usize = 13;
    /// `extra`
    pub const EXTRA: usize = 14;
    /// Every column except `frames`: what a metadata-only read decodes (frames are never touched).
    pub const METADATA: [usize; 14] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 12, 13, 14];
}

/// How the `frames` of a shard are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "codec", rename_all = "snake_case")]
pub enum Codec {
    /// Lossless PNG files (8-bit RGB when re-encoded by us; source PNGs are stored as they were).
    Png,
    /// JPEG files; `quality` is the encoder setting when we encoded them, 0 when the source bytes were kept.
    Jpeg {
        /// JPEG quality 1..=100 (0: source bytes kept as they were).
        quality: u8,
    },
    /// Raw RGB8, `height * width * 3` bytes per frame, row-major: zero decode.
    Raw,
}

impl Codec {
    /// The name stored in `avdc.codec`.
    pub fn name(self) -> &'static str {
        match self {
            Codec::Png => "png",
            Codec::Jpeg { .. } => "jpeg",
            Codec::Raw => "raw",
        }
    }

    /// Whether two codecs store frames the same way (JPEG of any quality counts as one codec).
    pub fn same_kind(self, other: Codec) -> bool {
        self.name() == other.name()
    }
}

/// Errors of schema handling and of the record ↔ batch conversions.
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    /// Arrow refused to build or read a batch.
    #[error("arrow: {0}")]
    Arrow(#[from] ArrowError),
    /// A schema metadata key is missing or has an unknown value.
    #[error("schema metadata key `{key}`: {reason}")]
    Metadata {
        /// The key.
        key: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The schema's fields are not the avdc shard schema.
    #[error("schema mismatch: expected fingerprint {expected}, found {found}")]
    Fingerprint {
        /// Fingerprint of [`shard_schema`].
        expected: String,
        /// Fingerprint of the schema found.
        found: String,
    },
    /// A column has an unexpected type or a null where none is allowed.
    #[error("column `{column}` row {row}: {reason}")]
    Column {
        /// Column name.
        column: &'static str,
        /// Row within the batch.
        row: usize,
        /// What is wrong.
        reason: String,
    },
    /// A record's frames are not in the shard codec (the pipeline converts frames before writing).
    #[error("video `{video_id}` frame {frame}: {reason}")]
    Frame {
        /// The video.
        video_id: String,
        /// Frame index.
        frame: usize,
        /// What is wrong.
        reason: String,
    },
}

const FRAME_ITEM: &str = "frame";
const STEP_ITEM: &str = "step";
const VALUE_ITEM: &str = "value";

fn frames_type() -> DataType {
    DataType::List(Arc::new(Field::new(
        FRAME_ITEM,
        DataType::LargeBinary,
        false,
    )))
}

fn step_field() -> Field {
    Field::new(
        STEP_ITEM,
        DataType::List(Arc::new(Field::new(VALUE_ITEM, DataType::Float32, false))),
        false,
    )
}

fn vectors_type() -> DataType {
    DataType::List(Arc::new(step_field()))
}

/// The shard schema's fields, without metadata.
pub fn shard_fields() -> Vec<Field> {
    let s = |n: &str| Field::new(n, DataType::Utf8, false);
    let u = |n: &str| Field::new(n, DataType::UInt32, false);
    vec![
        s("video_id"),
        s("episode_id"),
        s("source"),
        s("source_path"),
        s("task"),
        s("text_source"),
        s("camera"),
        u("num_frames"),
        u("height"),
        u("width"),
        Field::new("fps", DataType::Float32, true),
        Field::new("frames", frames_type(), false),
        Field::new("actions", vectors_type(), true),
        Field::new("states", vectors_type(), true),
        Field::new("extra", DataType::Utf8, true),
    ]
}

/// The shard schema for a codec, with its metadata.
pub fn shard_schema(codec: Codec) -> SchemaRef {
    let mut meta = HashMap::new();
    meta.insert(META_SCHEMA_VERSION.to_string(), SCHEMA_VERSION.to_string());
    meta.insert(META_CODEC.to_string(), codec.name().to_string());
    if let Codec::Jpeg { quality } = codec {
        meta.insert(META_JPEG_QUALITY.to_string(), quality.to_string());
    }
    Arc::new(Schema::new_with_metadata(shard_fields(), meta))
}

fn describe_fields(fields: &[impl AsRef<Field>]) -> String {
    fn walk(f: &Field, out: &mut String) {
        out.push_str(f.name());
        out.push(':');
        out.push_str(if f.is_nullable() { "?" } else { "!" });
        match f.data_type() {
            DataType::List(inner) | DataType::LargeList(inner) => {
                out.push_str(if matches!(f.data_type(), DataType::List(_)) {
                    "list<"
                } else {
                    "largelist<"
                });
                walk(inner, out);
                out.push('>');
            }
            other => out.push_str(&format!("{other:?}")),
        }
        out.push(';');
    }
    let mut out = format!("avdc-shard-v{SCHEMA_VERSION};");
    for f in fields {
        walk(f.as_ref(), &mut out);
    }
    out
}

/// A short hex fingerprint of a schema's fields (names, types, nullability; not the metadata).
pub fn schema_fingerprint(schema: &Schema) -> String {
    let fields: Vec<&Field> = schema.fields().iter().map(|f| f.as_ref()).collect();
    let digest = Sha256::digest(describe_fields(&fields).as_bytes());
    hex::encode(&digest[..8])
}

/// The fingerprint of [`shard_schema`].
pub fn expected_fingerprint() -> String {
    schema_fingerprint(&shard_schema(Codec::Png))
}

/// Checks a schema read from a shard and returns its codec.
pub fn check_schema(schema: &Schema) -> Result<Codec, SchemaError> {
    let found = schema_fingerprint(schema);
    let expected = expected_fingerprint();
    if found != expected {
        return Err(SchemaError::Fingerprint { expected, found });
    }
    let md = schema.metadata();
    let version = md.get(META_SCHEMA_VERSION).ok_or(SchemaError::Metadata {
        key: META_SCHEMA_VERSION,
        reason: "missing".into(),
    })?;
    if version != &SCHEMA_VERSION.to_string() {
        return Err(SchemaError::Metadata {
            key: META_SCHEMA_VERSION,
            reason: format!(
                "version {version} is not supported (this build reads {SCHEMA_VERSION})"
            ),
        });
    }
    codec_from_metadata(md)
}

/// Reads the codec from schema metadata.
pub fn codec_from_metadata(md: &arrow_schema::Metadata) -> Result<Codec, SchemaError> {
    let name = md.get(META_CODEC).ok_or(SchemaError::Metadata {
        key: META_CODEC,
        reason: "missing".into(),
    })?;
    Ok(match name.as_str() {
        "png" => Codec::Png,
        "raw" => Codec::Raw,
        "jpeg" => {
            let q = md.get(META_JPEG_QUALITY).map(String::as_str).unwrap_or("0");
            let quality = q.parse::<u8>().map_err(|_| SchemaError::Metadata {
                key: META_JPEG_QUALITY,
                reason: format!("`{q}` is not a quality 0..=100"),
            })?;
            Codec::Jpeg { quality }
        }
        other => {
            return Err(SchemaError::Metadata {
                key: META_CODEC,
                reason: format!("unknown codec `{other}` (expected png, jpeg or raw)"),
            });
        }
    })
}

/// Size of a record's frames, checked to be the same for every frame, as `(width, height)`.
///
/// `Encoded` frames are sized from their header only (cheap); returns the reason on a mismatch or a bad header.
pub fn record_frame_size(rec: &VideoRecord) -> Result<(u32, u32), SchemaError> {
    let mut size = None;
    for (i, f) in rec.frames.iter().enumerate() {
        let s = match f {
            Frame::Rgb8 { width, height, .. } => (*width, *height),
            Frame::Encoded(bytes) => {
                crate::codec::encoded_dimensions(bytes).map_err(|e| SchemaError::Frame {
                    video_id: rec.video_id.clone(),
                    frame: i,
                    reason: e.to_string(),
                })?
            }
        };
        match size {
            None => size = Some(s),
            Some(prev) if prev != s => {
                return Err(SchemaError::Frame {
                    video_id: rec.video_id.clone(),
                    frame: i,
                    reason: format!(
                        "size {}x{} differs from frame 0's {}x{}",
                        s.0, s.1, prev.0, prev.1
                    ),
                });
            }
            Some(_) => {}
        }
    }
    size.ok_or_else(|| SchemaError::Frame {
        video_id: rec.video_id.clone(),
        frame: 0,
        reason: "video has no frames".into(),
    })
}

fn append_vectors(b: &mut ListBuilder<ListBuilder<Float32Builder>>, v: &Option<Vec<Vec<f32>>>) {
    match v {
        None => b.append_null(),
        Some(steps) => {
            for step in steps {
                b.values().values().append_slice(step);
                b.values().append(true);
            }
            b.append(true);
        }
    }
}

/// Builds one record batch from records whose frames are already in `codec`
/// (`Encoded` bytes for png/jpeg, `Rgb8` for raw).
pub fn records_to_batch(records: &[VideoRecord], codec: Codec) -> Result<RecordBatch, SchemaError> {
    let n = records.len();
    let mut strings: Vec<StringBuilder> = (0..7)
        .map(|_| StringBuilder::with_capacity(n, n * 32))
        .collect();
    let mut nums: Vec<UInt32Builder> = (0..3).map(|_| UInt32Builder::with_capacity(n)).collect();
    let mut fps = Float32Builder::with_capacity(n);
    let total: usize = records
        .iter()
        .flat_map(|r| r.frames.iter())
        .map(|f| match f {
            Frame::Encoded(b) => b.len(),
            Frame::Rgb8 { data, .. } => data.len(),
        })
        .sum();
    let frame_count: usize = records.iter().map(|r| r.frames.len()).sum();
    let mut frames =
        ListBuilder::new(LargeBinaryBuilder::with_capacity(frame_count, total)).with_field(
            Arc::new(Field::new(FRAME_ITEM, DataType::LargeBinary, false)),
        );
    let new_vec_builder = || {
        ListBuilder::new(
            ListBuilder::new(Float32Builder::new()).with_field(Arc::new(Field::new(
                VALUE_ITEM,
                DataType::Float32,
                false,
            ))),
        )
        .with_field(Arc::new(step_field()))
    };
    let mut actions = new_vec_builder();
    let mut states = new_vec_builder();
    let mut extra = StringBuilder::new();

    for rec in records {
        let (width, height) = record_frame_size(rec)?;
        for (i, f) in rec.frames.iter().enumerate() {
            match (f, codec) {
                (
                    Frame::Rgb8 {
                        data,
                        width,
                        height,
                    },
                    Codec::Raw,
                ) => {
                    if data.len() != *width as usize * *height as usize * 3 {
                        return Err(SchemaError::Frame {
                            video_id: rec.video_id.clone(),
                            frame: i,
                            reason: format!("{} bytes is not {width}x{height}x3", data.len()),
                        });
                    }
                    frames.values().append_value(data);
                }
                (Frame::Encoded(bytes), Codec::Png | Codec::Jpeg { .. }) => {
                    frames.values().append_value(bytes)
                }
                _ => {
                    return Err(SchemaError::Frame {
                        video_id: rec.video_id.clone(),
                        frame: i,
                        reason: format!(
                            "frame is not stored as the shard codec `{}`",
                            codec.name()
                        ),
                    });
                }
            }
        }
        frames.append(true);
        let texts = [
            rec.video_id.as_str(),
            rec.episode_id.as_str(),
            rec.source.as_str(),
            rec.source_path.as_str(),
            rec.task.as_str(),
            rec.text_source.as_str(),
            rec.camera.as_str(),
        ];
        for (b, t) in strings.iter_mut().zip(texts) {
            b.append_value(t);
        }
        let frame_n = u32::try_from(rec.frames.len()).map_err(|_| SchemaError::Frame {
            video_id: rec.video_id.clone(),
            frame: 0,
            reason: "more than 2^32 frames".into(),
        })?;
        nums[0].append_value(frame_n);
        nums[1].append_value(height);
        nums[2].append_value(width);
        fps.append_option(rec.fps);
        append_vectors(&mut actions, &rec.actions);
        append_vectors(&mut states, &rec.states);
        extra.append_option(rec.extra.as_ref().map(|v| v.to_string()));
    }

    let mut columns: Vec<ArrayRef> = Vec::with_capacity(15);
    for mut b in strings {
        columns.push(Arc::new(b.finish()));
    }
    for mut b in nums {
        columns.push(Arc::new(b.finish()));
    }
    columns.push(Arc::new(fps.finish()));
    columns.push(Arc::new(frames.finish()));
    columns.push(Arc::new(actions.finish()));
    columns.push(Arc::new(states.finish()));
    columns.push(Arc::new(extra.finish()));
    Ok(RecordBatch::try_new(shard_schema(codec), columns)?)
}

fn column<'a, T: 'static>(
    batch: &'a RecordBatch,
    idx: usize,
    name: &'static str,
) -> Result<&'a T, SchemaError> {
    batch
        .column(idx)
        .as_any()
        .downcast_ref::<T>()
        .ok_or(SchemaError::Column {
            column: name,
            row: 0,
            reason: "unexpected array type".into(),
        })
}

/// Typed access to the columns of a shard batch (any projection that keeps the metadata columns).
pub(crate) struct Columns<'a> {
    pub strings: [&'a StringArray; 7],
    pub nums: [&'a UInt32Array; 3],
    pub fps: &'a Float32Array,
    pub extra: &'a StringArray,
}

/// Column names in schema order.
pub const COLUMN_NAMES: [&str; 15] = [
    "video_id",
    "episode_id",
    "source",
    "source_path",
    "task",
    "text_source",
    "camera",
    "num_frames",
    "height",
    "width",
    "fps",
    "frames",
    "actions",
    "states",
    "extra",
];

impl<'a> Columns<'a> {
    /// Resolves the metadata columns of a batch; `extra_idx` is where `extra` sits (14 in the full schema,
    /// 13 in the [`col::METADATA`] projection).
    pub fn new(batch: &'a RecordBatch, extra_idx: usize) -> Result<Self, SchemaError> {
        let s = |i: usize| column::<StringArray>(batch, i, COLUMN_NAMES[i]);
        let u = |i: usize| column::<UInt32Array>(batch, i, COLUMN_NAMES[i]);
        Ok(Columns {
            strings: [s(0)?, s(1)?, s(2)?, s(3)?, s(4)?, s(5)?, s(6)?],
            nums: [u(7)?, u(8)?, u(9)?],
            fps: column::<Float32Array>(batch, col::FPS, "fps")?,
            extra: column::<StringArray>(batch, extra_idx, "extra")?,
        })
    }
}

/// The frames column of a full-schema batch.
pub(crate) fn frames_column(
    batch: &RecordBatch,
) -> Result<(&ListArray, &LargeBinaryArray), SchemaError> {
    let list = column::<ListArray>(batch, col::FRAMES, "frames")?;
    let values = list
        .values()
        .as_any()
        .downcast_ref::<LargeBinaryArray>()
        .ok_or(SchemaError::Column {
            column: "frames",
            row: 0,
            reason: "items are not LargeBinary".into(),
        })?;
    Ok((list, values))
}

/// Reads a nullable `List<List<Float32>>` cell.
pub(crate) fn vectors_at(
    batch: &RecordBatch,
    idx: usize,
    row: usize,
) -> Result<Option<Vec<Vec<f32>>>, SchemaError> {
    let name = COLUMN_NAMES[idx];
    let outer = column::<ListArray>(batch, idx, name)?;
    if outer.is_null(row) {
        return Ok(None);
    }
    let steps = outer.value(row);
    let steps = steps
        .as_any()
        .downcast_ref::<ListArray>()
        .ok_or(SchemaError::Column {
            column: name,
            row,
            reason: "steps are not lists".into(),
        })?;
    let mut out = Vec::with_capacity(steps.len());
    for s in 0..steps.len() {
        let v = steps.value(s);
        let v = v
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or(SchemaError::Column {
                column: name,
                row,
                reason: "values are not Float32".into(),
            })?;
        out.push(v.values().to_vec());
    }
    Ok(Some(out))
}

/// Converts a full-schema batch back into records (frames as `Encoded` for png/jpeg, `Rgb8` for raw).
pub fn batch_to_records(batch: &RecordBatch) -> Result<Vec<VideoRecord>, SchemaError> {
    let codec = check_schema(batch.schema_ref())?;
    let cols = Columns::new(batch, col::EXTRA)?;
    let (frames_list, _) = frames_column(batch)?;
    let mut out = Vec::with_capacity(batch.num_rows());
    for row in 0..batch.num_rows() {
        let text = |i: usize| cols.strings[i].value(row).to_string();
        let ts = cols.strings[col::TEXT_SOURCE].value(row);
        let text_source = TextSource::parse(ts).ok_or_else(|| SchemaError::Column {
            column: "text_source",
            row,
            reason: format!("unknown text source `{ts}`"),
        })?;
        let (width, height) = (cols.nums[2].value(row), cols.nums[1].value(row));
        let cell = frames_list.value(row);
        let bins = cell
            .as_any()
            .downcast_ref::<LargeBinaryArray>()
            .ok_or(SchemaError::Column {
                column: "frames",
                row,
                reason: "items are not LargeBinary".into(),
            })?;
        let frames = (0..bins.len())
            .map(|i| {
                let b = bins.value(i).to_vec();
                if codec == Codec::Raw {
                    Frame::Rgb8 {
                        width,
                        height,
                        data: b,
                    }
                } else {
                    Frame::Encoded(b)
                }
            })
            .collect();
        let extra = if cols.extra.is_null(row) {
            None
        } else {
            let s = cols.extra.value(row);
            Some(serde_json::from_str(s).map_err(|e| SchemaError::Column {
                column: "extra",
                row,
                reason: format!("not JSON: {e}"),
            })?)
        };
        out.push(VideoRecord {
            video_id: text(col::VIDEO_ID),
            episode_id: text(col::EPISODE_ID),
            source: text(col::SOURCE),
            source_path: text(col::SOURCE_PATH),
            task: text(col::TASK),
            text_source,
            camera: text(col::CAMERA),
            fps: (!cols.fps.is_null(row)).then(|| cols.fps.value(row)),
            frames,
            actions: vectors_at(batch, col::ACTIONS, row)?,
            states: vectors_at(batch, col::STATES, row)?,
            extra,
        });
    }
    Ok(out)
}
