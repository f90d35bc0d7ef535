//! Writes TFDS/RLDS datasets: `features.json`, `dataset_info.json` and tfrecord shards, byte-exact to the
//! framing of `docs/formats.md#tfrecord-framing`, with the rail `bridge_dataset` 1.0.0 schema
//! (`docs/formats.md#rail-bridge-schema`) or any features.json.
//!
//! Why: the one real RLDS sample the project ships (`testdata/data/bridge-rlds-sample`) has a single shape and
//! TensorFlow is not a dependency, so tests build every other shape with this writer (checked against the real
//! records in `ingest/tests/rlds_roundtrip.rs`); it is public so users can build small fixtures too. Every file is written under a hidden
//! temporary name in the target folder, fsynced and renamed, so a crash never leaves a half-written file under
//! its final name (and discovery skips hidden names).

use std::fs::File;
use std::io::{self, BufWriter, Cursor, Write};
use std::path::{Path, PathBuf};

use image::codecs::jpeg::JpegEncoder;
use image::{ExtendedColorType, ImageEncoder, ImageReader};
use serde_json::{Value, json};

use super::example::{Example, Feature};
use super::features::DEFAULT_FILEPATH_TEMPLATE;
use super::tfrecord::write_record;

/// Errors of the writer.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// Writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// An episode given to the Bridge writer is inconsistent.
    #[error("episode {index}: {reason}")]
    Episode {
        /// Index of the episode in the input.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// Encoding or sizing an image failed.
    #[error("image: {0}")]
    Image(String),
}

/// One split to write: its name and its shards, each a list of Examples.
#[derive(Debug, Clone)]
pub struct TfdsSplit {
    /// `train`, `val`, ...
    pub name: String,
    /// Examples per shard, in shard order.
    pub shards: Vec<Vec<Example>>,
}

/// Writes `dir/{features.json, dataset_info.json}` and one tfrecord file per shard, named by the TFDS default
/// template (`{dataset}-{split}.tfrecord-{i:05}-of-{n:05}`). Returns the shard paths in order.
pub fn write_tfds_dataset(
    dir: &Path,
    dataset: &str,
    version: &str,
    features: &Value,
    splits: &[TfdsSplit],
) -> Result<Vec<PathBuf>, WriteError> {
    std::fs::create_dir_all(dir).map_err(|source| WriteError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut paths = Vec::new();
    let mut split_infos = Vec::new();
    for split in splits {
        let n = split.shards.len();
        let mut num_bytes = 0u64;
        for (i, shard) in split.shards.iter().enumerate() {
            let path = dir.join(format!(
                "{dataset}-{}.tfrecord-{i:05}-of-{n:05}",
                split.name
            ));
            write_atomic(&path, |w| {
                for example in shard {
                    let bytes = example.encode();
                    num_bytes += bytes.len() as u64;
                    write_record(w, &bytes)?;
                }
                Ok(())
            })?;
            paths.push(path);
        }
        split_infos.push(json!({
            "filepathTemplate": DEFAULT_FILEPATH_TEMPLATE,
            "name": split.name,
            // TFDS writes int64 fields as JSON strings (protobuf JSON mapping).
            "numBytes": num_bytes.to_string(),
            "shardLengths": split.shards.iter().map(|s| s.len().to_string()).collect::<Vec<_>>(),
        }));
    }
    let info = json!({
        "fileFormat": "tfrecord",
        "moduleName": format!("{dataset}.{dataset}_dataset_builder"),
        "name": dataset,
        "version": version,
        "splits": split_infos,
    });
    for (name, value) in [("dataset_info.json", &info), ("features.json", features)] {
        let text = serde_json::to_vec_pretty(value).map_err(|e| WriteError::Io {
            path: dir.join(name),
            source: e.into(),
        })?;
        write_atomic(&dir.join(name), |w| w.write_all(&text))?;
    }
    Ok(paths)
}

/// Writes a file through a hidden temporary in the same folder: write, fsync, rename, fsync the folder.
fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> Result<(), WriteError> {
    let err = |source| WriteError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        fill(&mut w)?;
        let file = w.into_inner().map_err(io::IntoInnerError::into_error)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(e));
    }
    // Make the rename durable; not every platform can open a folder, so this is best effort.
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// One episode in the rail `bridge_dataset` 1.0.0 schema.
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeEpisode {
    /// `image_0..image_3`: T encoded JPEG frames each. A missing camera is T black frames ([`black_jpeg`]),
    /// as the builder writes zero images.
    pub views: [Vec<Vec<u8>>; 4],
    /// `episode_metadata/has_image_k`.
    pub has_image: [bool; 4],
    /// `steps/observation/state`: T × [x, y, z, roll, pitch, yaw, gripper].
    pub states: Vec<[f32; 7]>,
    /// `steps/action`: T × [dx, dy, dz, droll, dpitch, dyaw, gripper].
    pub actions: Vec<[f32; 7]>,
    /// `steps/language_instruction` (repeated at every step; `""` when none).
    pub instruction: String,
    /// `episode_metadata/file_path`.
    pub file_path: String,
    /// `episode_metadata/episode_id`.
    pub episode_id: i32,
}

/// Size of `steps/language_embedding` (Universal Sentence Encoder large/5); the writer stores zeros.
pub const LANGUAGE_EMBEDDING_DIM: usize = 512;

/// The `tf.train.Example` of one Bridge episode, as the rail builder flattens it.
pub fn bridge_example(index: usize, ep: &BridgeEpisode) -> Result<Example, WriteError> {
    let t = ep.states.len();
    let bad = |reason: String| WriteError::Episode { index, reason };
    if t == 0 {
        return Err(bad("no steps".into()));
    }
    if ep.actions.len() != t {
        return Err(bad(format!("{} actions for {t} states", ep.actions.len())));
    }
    for (k, v) in ep.views.iter().enumerate() {
        if v.len() != t {
            return Err(bad(format!(
                "image_{k} has {} frames for {t} steps",
                v.len()
            )));
        }
    }
    let flag = |b: bool| Feature::Int64s(vec![i64::from(b)]);
    let step_flags =
        |f: &dyn Fn(usize) -> bool| Feature::Int64s((0..t).map(|i| i64::from(f(i))).collect());
    let mut e = Example::default();
    let mut put = |k: &str, f: Feature| e.features.insert(k.to_owned(), f);
    for (k, v) in ep.views.iter().enumerate() {
        put(
            &format!("steps/observation/image_{k}"),
            Feature::Bytes(v.clone()),
        );
        put(
            &format!("episode_metadata/has_image_{k}"),
            flag(ep.has_image[k]),
        );
    }
    put(
        "steps/observation/state",
        Feature::Floats(ep.states.iter().flatten().copied().collect()),
    );
    put(
        "steps/action",
        Feature::Floats(ep.actions.iter().flatten().copied().collect()),
    );
    put(
        "steps/language_instruction",
        Feature::Bytes(vec![ep.instruction.as_bytes().to_vec(); t]),
    );
    put(
        "steps/language_embedding",
        Feature::Floats(vec![0.0; t * LANGUAGE_EMBEDDING_DIM]),
    );
    put("steps/is_first", step_flags(&|i| i == 0));
    put("steps/is_last", step_flags(&|i| i + 1 == t));
    put("steps/is_terminal", step_flags(&|i| i + 1 == t));
    put(
        "steps/reward",
        Feature::Floats((0..t).map(|i| if i + 1 == t { 1.0 } else { 0.0 }).collect()),
    );
    put("steps/discount", Feature::Floats(vec![1.0; t]));
    put(
        "episode_metadata/file_path",
        Feature::Bytes(vec![ep.file_path.as_bytes().to_vec()]),
    );
    put(
        "episode_metadata/episode_id",
        Feature::Int64s(vec![i64::from(ep.episode_id)]),
    );
    put(
        "episode_metadata/has_language",
        flag(!ep.instruction.is_empty()),
    );
    Ok(e)
}

const DICT: &str = "tensorflow_datasets.core.features.features_dict.FeaturesDict";

fn tensor(dims: &[usize], dtype: &str, doc: &str) -> Value {
    let class = if dims.is_empty() {
        "scalar.Scalar"
    } else {
        "tensor_feature.Tensor"
    };
    let shape = if dims.is_empty() {
        json!({})
    } else {
        json!({"dimensions": dims.iter().map(|d| d.to_string()).collect::<Vec<_>>()})
    };
    json!({"pythonClassName": format!("tensorflow_datasets.core.features.{class}"),
           "tensor": {"shape": shape, "dtype": dtype, "encoding": "none"}, "description": doc})
}

fn text(doc: &str) -> Value {
    json!({"pythonClassName": "tensorflow_datasets.core.features.text_feature.Text", "text": {}, "description": doc})
}

fn dict(features: serde_json::Map<String, Value>) -> Value {
    json!({"pythonClassName": DICT, "featuresDict": {"features": features}})
}

/// The rail `bridge_dataset` 1.0.0 features.json, with images of `height × width × 3` JPEG.
pub fn bridge_features_json(height: u32, width: u32) -> Value {
    let mut obs = serde_json::Map::new();
    for k in 0..4 {
        obs.insert(
            format!("image_{k}"),
            json!({"pythonClassName": "tensorflow_datasets.core.features.image_feature.Image",
                   "image": {"shape": {"dimensions": [height.to_string(), width.to_string(), "3"]},
                             "dtype": "uint8", "encodingFormat": "jpeg"},
                   "description": if k == 0 { "Main camera RGB observation (fixed position)." } else { "Additional camera RGB observation." }}),
        );
    }
    obs.insert("state".into(), tensor(&[7], "float32", "Robot end effector state, consists of [3x position, 3x orientation (roll, pitch, yaw), 1x gripper]."));
    let mut steps = serde_json::Map::new();
    steps.insert("observation".into(), dict(obs));
    steps.insert("action".into(), tensor(&[7], "float32", "Robot action, consists of [3x EEF position delta, 3x EEF orientation delta, 1x gripper absolute]."));
    steps.insert(
        "discount".into(),
        tensor(&[], "float32", "Discount if provided, default to 1."),
    );
    steps.insert(
        "reward".into(),
        tensor(
            &[],
            "float32",
            "Reward if provided, 1 on final step for demos.",
        ),
    );
    steps.insert(
        "is_first".into(),
        tensor(&[], "bool", "True on first step of the episode."),
    );
    steps.insert(
        "is_last".into(),
        tensor(&[], "bool", "True on last step of the episode."),
    );
    steps.insert(
        "is_terminal".into(),
        tensor(
            &[],
            "bool",
            "True on last step of the episode if it is a terminal step, True for demos.",
        ),
    );
    steps.insert("language_instruction".into(), text("Language Instruction."));
    steps.insert(
        "language_embedding".into(),
        tensor(&[LANGUAGE_EMBEDDING_DIM], "float32", "Kona language embedding. See https://tfhub.dev/google/universal-sentence-encoder-large/5"),
    );
    let mut meta = serde_json::Map::new();
    meta.insert("file_path".into(), text("Path to the original data file."));
    meta.insert(
        "episode_id".into(),
        tensor(&[], "int32", "ID of episode in file_path."),
    );
    for k in 0..4 {
        meta.insert(
            format!("has_image_{k}"),
            tensor(
                &[],
                "bool",
                &format!("True if image{k} exists in observation, otherwise dummy value."),
            ),
        );
    }
    meta.insert(
        "has_language".into(),
        tensor(
            &[],
            "bool",
            "True if language exists in observation, otherwise empty string.",
        ),
    );
    let mut root = serde_json::Map::new();
    root.insert(
        "steps".into(),
        json!({"pythonClassName": "tensorflow_datasets.core.features.dataset_feature.Dataset",
               "sequence": {"feature": dict(steps), "length": "-1"}}),
    );
    root.insert("episode_metadata".into(), dict(meta));
    dict(root)
}

/// Writes a `bridge_dataset` 1.0.0 folder: `dir/{features.json, dataset_info.json,
/// bridge_dataset-<split>.tfrecord-NNNNN-of-MMMMM}` with at most `episodes_per_shard` episodes per shard.
/// The image size in features.json is read from the first frame of a view flagged present, else (episodes whose
/// flags are all false, as the real rail shards have them) from the first frame of any view; 256×256 when there
/// is no frame at all.
pub fn write_bridge_dataset(
    dir: &Path,
    splits: &[(&str, &[BridgeEpisode])],
    episodes_per_shard: usize,
) -> Result<Vec<PathBuf>, WriteError> {
    let per_shard = episodes_per_shard.max(1);
    let first_frame = |flagged_only: bool| {
        splits
            .iter()
            .flat_map(|(_, eps)| eps.iter())
            .flat_map(|ep| {
                ep.views
                    .iter()
                    .zip(ep.has_image)
                    .filter(move |(_, has)| *has || !flagged_only)
                    .filter_map(|(v, _)| v.first())
            })
            .next()
    };
    let first = first_frame(true).or_else(|| first_frame(false));
    let (width, height) = match first {
        Some(bytes) => ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| WriteError::Image(e.to_string()))?
            .into_dimensions()
            .map_err(|e| WriteError::Image(e.to_string()))?,
        None => (256, 256),
    };
    let mut tfds_splits = Vec::new();
    let mut index = 0;
    for (name, episodes) in splits {
        let mut shards = Vec::new();
        for chunk in episodes.chunks(per_shard) {
            let mut shard = Vec::with_capacity(chunk.len());
            for ep in chunk {
                shard.push(bridge_example(index, ep)?);
                index += 1;
            }
            shards.push(shard);
        }
        tfds_splits.push(TfdsSplit {
            name: (*name).to_owned(),
            shards,
        });
    }
    write_tfds_dataset(
        dir,
        "bridge_dataset",
        "1.0.0",
        &bridge_features_json(height, width),
        &tfds_splits,
    )
}

/// An all-black RGB JPEG (the builder's zero image for a missing camera).
pub fn black_jpeg(width: u32, height: u32) -> Result<Vec<u8>, WriteError> {
    let mut out = Vec::new();
    let pixels = vec![0u8; width as usize * height as usize * 3];
    JpegEncoder::new_with_quality(&mut out, 95)
        .write_image(&pixels, width, height, ExtendedColorType::Rgb8)
        .map_err(|e| WriteError::Image(e.to_string()))?;
    Ok(out)
}
