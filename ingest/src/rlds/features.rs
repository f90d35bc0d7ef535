//! `features.json` (the TFDS FeaturesDict description) and `dataset_info.json` (splits and shard lengths).
//!
//! Why: a tfrecord Example is a flat bag of lists; only features.json says which key is an encoded image, which
//! is text and how many values one step of a tensor has. Every RLDS dataset has its own schema (rail
//! `bridge_dataset` 1.0.0 and the OXE legacy "bridge" already differ, `docs/formats.md#rail-bridge-schema`
//! and `#oxe-legacy-bridge-schema`), so the reader is driven by this file and assumes no fixed key set.
//!
//! TFDS flattens nested dicts with `/`, and a `Dataset`/`Sequence` (the RLDS `steps`) concatenates every step's
//! value into one list, so `steps/observation/state` of shape (7,) arrives as `T*7` floats. Nodes are recognised
//! by their content key (`featuresDict`, `sequence`, `image`, `text`, `tensor`, `classLabel`), which every TFDS
//! version writes; `pythonClassName` is kept for messages only. Integer fields TFDS writes as JSON strings
//! (`"256"`, `"-1"`) are accepted as strings or numbers.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

/// Errors reading `features.json` or `dataset_info.json`.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not JSON.
    #[error("{path}: not valid JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse error.
        source: serde_json::Error,
    },
    /// The JSON does not have the expected structure at `key`.
    #[error("{path}: feature {key:?}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Flattened key (or JSON field) at fault.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

/// What one leaf feature is.
#[derive(Debug, Clone, PartialEq)]
pub enum FeatureKind {
    /// `Image`: one encoded image (BytesList entry) per item.
    Image {
        /// `[height, width, channels]`, `None` for an unknown (`-1`) dimension.
        shape: Vec<Option<u64>>,
        /// Pixel dtype (`uint8`, `uint16`).
        dtype: String,
        /// `jpeg` or `png` when features.json says so.
        encoding_format: Option<String>,
    },
    /// `Text`: one UTF-8 string (BytesList entry) per item.
    Text,
    /// `Tensor` / `Scalar`: `product(shape)` values per item.
    Tensor {
        /// Dimensions, `None` for unknown; empty for a scalar.
        shape: Vec<Option<u64>>,
        /// `float32`, `float64`, `int32`, `int64`, `bool`, `uint8`, `string`, ...
        dtype: String,
        /// `none` (values stored directly) or `bytes`/`zlib` (serialized tensor bytes).
        encoding: String,
    },
    /// `ClassLabel`: one int64 per item.
    ClassLabel,
    /// Anything else (Video, nested sequences, ...): kept so that the key is known, but not interpreted.
    Unsupported {
        /// The node's `pythonClassName`, or what made it unsupported.
        what: String,
    },
}

/// One leaf of the flattened schema.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureSpec {
    /// Flattened key as it appears in the Example (`steps/observation/image_0`).
    pub key: String,
    /// Whether the feature sits inside the `steps` sequence (one item per step) or is per episode.
    pub per_step: bool,
    /// What it is.
    pub kind: FeatureKind,
}

impl FeatureSpec {
    /// Values per item (per step for step features): 1 for images/text/labels, `product(shape)` for tensors;
    /// `None` when a dimension is unknown or the feature is unsupported.
    pub fn values_per_item(&self) -> Option<u64> {
        match &self.kind {
            FeatureKind::Image { .. } | FeatureKind::Text | FeatureKind::ClassLabel => Some(1),
            FeatureKind::Tensor {
                shape, encoding, ..
            } if encoding == "none" => shape
                .iter()
                .try_fold(1u64, |acc, d| d.and_then(|d| acc.checked_mul(d))),
            _ => None,
        }
    }

    /// Whether the feature holds text: `Text`, or a `string` tensor stored directly.
    pub fn is_text(&self) -> bool {
        match &self.kind {
            FeatureKind::Text => true,
            FeatureKind::Tensor {
                dtype, encoding, ..
            } => dtype == "string" && encoding == "none",
            _ => false,
        }
    }

    /// Whether the feature holds numbers stored directly (a FloatList or Int64List).
    pub fn is_numeric(&self) -> bool {
        match &self.kind {
            FeatureKind::Tensor {
                dtype, encoding, ..
            } => dtype != "string" && encoding == "none",
            FeatureKind::ClassLabel => true,
            _ => false,
        }
    }

    /// The last path component of the key (`image_0` for `steps/observation/image_0`).
    pub fn leaf(&self) -> &str {
        self.key.rsplit('/').next().unwrap_or(&self.key)
    }
}

/// A parsed `features.json`: every leaf, by flattened key.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeaturesSpec {
    /// Leaves by key (sorted, so iteration order is stable).
    pub features: BTreeMap<String, FeatureSpec>,
}

impl FeaturesSpec {
    /// Reads and parses a `features.json` file.
    pub fn read(path: &Path) -> Result<FeaturesSpec, SpecError> {
        let json = read_json(path)?;
        FeaturesSpec::from_json(&json, path)
    }

    /// Parses the JSON of a features.json; `path` is used in error messages.
    pub fn from_json(json: &Value, path: &Path) -> Result<FeaturesSpec, SpecError> {
        let mut spec = FeaturesSpec::default();
        walk(json, "", false, path, &mut spec.features)?;
        if spec.features.is_empty() {
            return Err(invalid(path, "", "no features described"));
        }
        Ok(spec)
    }

    /// Looks a leaf up by its flattened key.
    pub fn get(&self, key: &str) -> Option<&FeatureSpec> {
        self.features.get(key)
    }
}

fn invalid(path: &Path, key: &str, reason: impl Into<String>) -> SpecError {
    SpecError::Invalid {
        path: path.to_path_buf(),
        key: key.to_owned(),
        reason: reason.into(),
    }
}

fn read_json(path: &Path) -> Result<Value, SpecError> {
    let text = std::fs::read(path).map_err(|source| SpecError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_slice(&text).map_err(|source| SpecError::Json {
        path: path.to_path_buf(),
        source,
    })
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_owned()
    } else {
        format!("{prefix}/{key}")
    }
}

fn walk(
    node: &Value,
    key: &str,
    per_step: bool,
    path: &Path,
    out: &mut BTreeMap<String, FeatureSpec>,
) -> Result<(), SpecError> {
    let obj = node
        .as_object()
        .ok_or_else(|| invalid(path, key, "feature node is not a JSON object"))?;
    let class = obj
        .get("pythonClassName")
        .and_then(Value::as_str)
        .unwrap_or("");
    let mut leaf = |kind| {
        out.insert(
            key.to_owned(),
            FeatureSpec {
                key: key.to_owned(),
                per_step,
                kind,
            },
        );
        Ok(())
    };
    if let Some(dict) = obj.get("featuresDict") {
        let features = dict
            .get("features")
            .and_then(Value::as_object)
            .ok_or_else(|| invalid(path, key, "featuresDict has no \"features\" object"))?;
        for (name, child) in features {
            if name.is_empty() || name.contains('/') {
                return Err(invalid(path, key, format!("invalid feature name {name:?}")));
            }
            walk(child, &join(key, name), per_step, path, out)?;
        }
        Ok(())
    } else if let Some(seq) = obj.get("sequence") {
        if per_step {
            return leaf(FeatureKind::Unsupported {
                what: "sequence nested in a sequence".into(),
            });
        }
        let feature = seq
            .get("feature")
            .ok_or_else(|| invalid(path, key, "sequence has no \"feature\""))?;
        walk(feature, key, true, path, out)
    } else if let Some(image) = obj.get("image") {
        leaf(FeatureKind::Image {
            shape: shape(image, key, path)?,
            dtype: image
                .get("dtype")
                .and_then(Value::as_str)
                .unwrap_or("uint8")
                .to_owned(),
            encoding_format: image
                .get("encodingFormat")
                .and_then(Value::as_str)
                .map(str::to_owned),
        })
    } else if obj.contains_key("text") {
        leaf(FeatureKind::Text)
    } else if let Some(tensor) = obj.get("tensor") {
        let dtype = tensor
            .get("dtype")
            .and_then(Value::as_str)
            .ok_or_else(|| invalid(path, key, "tensor has no dtype"))?
            .to_owned();
        let encoding = tensor
            .get("encoding")
            .and_then(Value::as_str)
            .unwrap_or("none")
            .to_owned();
        leaf(FeatureKind::Tensor {
            shape: shape(tensor, key, path)?,
            dtype,
            encoding,
        })
    } else if obj.contains_key("classLabel") {
        leaf(FeatureKind::ClassLabel)
    } else {
        let what = if class.is_empty() {
            "a node without a known content key".to_owned()
        } else {
            class.to_owned()
        };
        leaf(FeatureKind::Unsupported { what })
    }
}

/// `{"shape": {"dimensions": ["256", "256", "3"]}}` → `[Some(256), Some(256), Some(3)]`; `-1` → `None`.
fn shape(node: &Value, key: &str, path: &Path) -> Result<Vec<Option<u64>>, SpecError> {
    let Some(dims) = node.get("shape").and_then(|s| s.get("dimensions")) else {
        return Ok(Vec::new());
    };
    let dims = dims
        .as_array()
        .ok_or_else(|| invalid(path, key, "shape.dimensions is not a list"))?;
    dims.iter()
        .map(|d| match int_of(d) {
            Some(-1) => Ok(None),
            Some(n) if n >= 0 => Ok(Some(n as u64)),
            _ => Err(invalid(path, key, format!("bad dimension {d}"))),
        })
        .collect()
}

/// An integer written as a JSON number or as a decimal string (protobuf's JSON form of int64).
fn int_of(v: &Value) -> Option<i64> {
    match v {
        Value::Number(n) => n.as_i64(),
        Value::String(s) => s.trim().parse().ok(),
        _ => None,
    }
}

/// The default TFDS file name template.
pub const DEFAULT_FILEPATH_TEMPLATE: &str = "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}";

/// One split of `dataset_info.json`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitInfo {
    /// `train`, `val`, `test`, ...
    pub name: String,
    /// File name template (TFDS default when absent).
    pub filepath_template: String,
    /// Sum of the Example payload sizes, without framing.
    pub num_bytes: Option<u64>,
    /// Examples (episodes) per shard, in shard order.
    pub shard_lengths: Vec<u64>,
}

/// The parts of `dataset_info.json` the reader uses.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DatasetInfo {
    /// Dataset name (`bridge_dataset`).
    pub name: Option<String>,
    /// Version (`1.0.0`).
    pub version: Option<String>,
    /// `tfrecord`.
    pub file_format: Option<String>,
    /// The splits.
    pub splits: Vec<SplitInfo>,
}

impl DatasetInfo {
    /// Reads and parses a `dataset_info.json` file.
    pub fn read(path: &Path) -> Result<DatasetInfo, SpecError> {
        let json = read_json(path)?;
        DatasetInfo::from_json(&json, path)
    }

    /// Parses the JSON of a dataset_info.json; `path` is used in error messages.
    pub fn from_json(json: &Value, path: &Path) -> Result<DatasetInfo, SpecError> {
        let obj = json
            .as_object()
            .ok_or_else(|| invalid(path, "", "dataset_info is not a JSON object"))?;
        let text = |k: &str| obj.get(k).and_then(Value::as_str).map(str::to_owned);
        let mut info = DatasetInfo {
            name: text("name"),
            version: text("version"),
            file_format: text("fileFormat"),
            splits: vec![],
        };
        for (i, split) in obj
            .get("splits")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .enumerate()
        {
            let field = format!("splits[{i}]");
            let name = split
                .get("name")
                .and_then(Value::as_str)
                .ok_or_else(|| invalid(path, &field, "split has no name"))?
                .to_owned();
            let shard_lengths = match split.get("shardLengths") {
                None => Vec::new(),
                Some(v) => v
                    .as_array()
                    .ok_or_else(|| invalid(path, &field, "shardLengths is not a list"))?
                    .iter()
                    .map(|n| int_of(n).and_then(|n| u64::try_from(n).ok()))
                    .collect::<Option<Vec<u64>>>()
                    .ok_or_else(|| invalid(path, &field, "shardLengths holds a non-integer"))?,
            };
            info.splits.push(SplitInfo {
                name,
                filepath_template: split
                    .get("filepathTemplate")
                    .and_then(Value::as_str)
                    .unwrap_or(DEFAULT_FILEPATH_TEMPLATE)
                    .to_owned(),
                num_bytes: split
                    .get("numBytes")
                    .and_then(int_of)
                    .and_then(|n| u64::try_from(n).ok()),
                shard_lengths,
            });
        }
        Ok(info)
    }

    /// The file names of a split's shards, in shard order, by expanding its template (`{DATASET}`, `{SPLIT}`,
    /// `{FILEFORMAT}`, `{SHARD_X_OF_Y}` = `00001-of-00004`, `{SHARD_INDEX}`, `{NUM_SHARDS}`); empty when the
    /// dataset has no name.
    pub fn shard_names(&self, split: &SplitInfo) -> Vec<String> {
        let Some(dataset) = self.name.as_deref() else {
            return Vec::new();
        };
        let format = self.file_format.as_deref().unwrap_or("tfrecord");
        let n = split.shard_lengths.len();
        (0..n)
            .map(|i| {
                split
                    .filepath_template
                    .replace("{DATASET}", dataset)
                    .replace("{SPLIT}", &split.name)
                    .replace("{FILEFORMAT}", format)
                    .replace("{SHARD_X_OF_Y}", &format!("{i:05}-of-{n:05}"))
                    .replace("{SHARD_INDEX}", &format!("{i:05}"))
                    .replace("{NUM_SHARDS}", &format!("{n:05}"))
            })
            .collect()
    }

    /// Finds which split and shard a tfrecord file name is, by expanding each split's template:
    /// `(split, shard index, expected examples)`.
    pub fn shard_of(&self, file_name: &str) -> Option<(&SplitInfo, usize, u64)> {
        self.splits.iter().find_map(|split| {
            self.shard_names(split)
                .iter()
                .position(|name| name == file_name)
                .map(|i| (split, i, split.shard_lengths[i]))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn flattens_nested_dicts_and_steps() {
        let j = json!({"pythonClassName": "tensorflow_datasets.core.features.features_dict.FeaturesDict",
            "featuresDict": {"features": {
                "steps": {"sequence": {"feature": {"featuresDict": {"features": {
                    "observation": {"featuresDict": {"features": {
                        "image": {"image": {"shape": {"dimensions": ["480", "640", "3"]}, "dtype": "uint8"}},
                        "state": {"tensor": {"shape": {"dimensions": ["7"]}, "dtype": "float32", "encoding": "none"}}}}},
                    "is_first": {"tensor": {"shape": {}, "dtype": "bool", "encoding": "none"}},
                    "emb": {"tensor": {"shape": {"dimensions": [-1]}, "dtype": "float32"}},
                    "language_instruction": {"text": {}}}}}, "length": "-1"}},
                "episode_id": {"tensor": {"shape": {}, "dtype": "string", "encoding": "none"}}}}});
        let s = FeaturesSpec::from_json(&j, Path::new("features.json")).unwrap();
        let keys: Vec<&str> = s.features.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            [
                "episode_id",
                "steps/emb",
                "steps/is_first",
                "steps/language_instruction",
                "steps/observation/image",
                "steps/observation/state"
            ]
        );
        let img = s.get("steps/observation/image").unwrap();
        assert!(img.per_step);
        assert_eq!(
            img.kind,
            FeatureKind::Image {
                shape: vec![Some(480), Some(640), Some(3)],
                dtype: "uint8".into(),
                encoding_format: None
            }
        );
        assert_eq!(
            s.get("steps/observation/state").unwrap().values_per_item(),
            Some(7)
        );
        assert_eq!(s.get("steps/is_first").unwrap().values_per_item(), Some(1));
        assert_eq!(s.get("steps/emb").unwrap().values_per_item(), None);
        let id = s.get("episode_id").unwrap();
        assert!(!id.per_step && id.is_text() && !id.is_numeric());
    }

    #[test]
    fn bad_structure_names_the_key() {
        let j = json!({"featuresDict": {"features": {"steps": {"sequence": {"feature": {"featuresDict": {"features": {
            "action": {"tensor": {"shape": {"dimensions": ["x"]}, "dtype": "float32"}}}}}}}}}});
        let err = FeaturesSpec::from_json(&j, Path::new("f.json"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("steps/action") && err.contains("bad dimension"),
            "{err}"
        );
        let err = FeaturesSpec::from_json(&json!([1]), Path::new("f.json"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a JSON object"), "{err}");
    }

    #[test]
    fn dataset_info_and_shard_lookup() {
        // The shape of tensorflow/datasets robotics/dummy_data/bridge/1.0.0/dataset_info.json (int64s as strings).
        let j = json!({"fileFormat": "tfrecord", "name": "bridge", "version": "0.0.1", "splits": [
            {"filepathTemplate": "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}", "name": "train",
             "numBytes": "9712", "shardLengths": ["1", "2"]},
            {"name": "val", "numBytes": 5, "shardLengths": [3]}]});
        let info = DatasetInfo::from_json(&j, Path::new("dataset_info.json")).unwrap();
        assert_eq!(info.splits[0].num_bytes, Some(9712));
        assert_eq!(info.splits[1].filepath_template, DEFAULT_FILEPATH_TEMPLATE);
        let (split, i, n) = info
            .shard_of("bridge-train.tfrecord-00001-of-00002")
            .unwrap();
        assert_eq!((split.name.as_str(), i, n), ("train", 1, 2));
        let (split, i, n) = info.shard_of("bridge-val.tfrecord-00000-of-00001").unwrap();
        assert_eq!((split.name.as_str(), i, n), ("val", 0, 3));
        assert!(
            info.shard_of("bridge-train.tfrecord-00002-of-00002")
                .is_none()
        );
    }
}
