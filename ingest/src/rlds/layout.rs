//! Which keys of a parsed features.json the reader uses: image views, instruction, file path, episode id,
//! states and actions.
//!
//! Why a separate step: the choice is made once per dataset from features.json alone, with generic rules that
//! cover rail `bridge_dataset` 1.0.0 (`steps/observation/image_{0..3}`, `steps/language_instruction`,
//! `steps/action` (7,)) and the OXE legacy layout (`steps/observation/image`,
//! `steps/observation/natural_language_instruction`, an `action` dict) without naming either schema:
//! - views: every per-step `Image` feature; camera = key below `steps/observation/` (else below `steps/`);
//!   its padding flag is `episode_metadata/has_<leaf>` when features.json declares it;
//! - instruction: the per-step text feature whose leaf is `language_instruction`, else
//!   `natural_language_instruction`, else the first whose leaf contains `instruction`; else an episode-level one;
//! - states: `steps/observation/state`, else the numeric leaves under `steps/observation/state/` (sorted);
//! - actions: `steps/action`, else the numeric leaves under `steps/action/` (sorted by key, concatenated:
//!   for the legacy layout that is open_gripper(1), rotation_delta(3), terminate_episode(1), world_vector(3));
//! - `file_path` / `episode_id`: the episode-level leaves with those names.

use super::features::{FeatureKind, FeatureSpec, FeaturesSpec};

/// One camera view of the dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewKey {
    /// Flattened key of the per-step image feature.
    pub key: String,
    /// Camera name stored in the shard (`image_0`, `image`, `wrist/image`).
    pub camera: String,
    /// Episode-level bool marking the view as real (`episode_metadata/has_image_0`), when declared.
    pub has_flag: Option<String>,
    /// `jpeg`/`png` when features.json says so.
    pub encoding_format: Option<String>,
    /// Declared `[height, width, channels]`.
    pub shape: Vec<Option<u64>>,
}

/// A numeric per-step vector assembled from one or more keys.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorKeys {
    /// The keys, in concatenation order, with their values per step (`None`: infer from the list length).
    pub parts: Vec<(String, Option<u64>)>,
}

/// The keys the reader uses, chosen from features.json.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeLayout {
    /// Image views, sorted by key.
    pub views: Vec<ViewKey>,
    /// Task instruction key and whether it is per step.
    pub instruction: Option<(String, bool)>,
    /// Episode-level source path (`episode_metadata/file_path`).
    pub file_path: Option<String>,
    /// Episode-level id (`episode_metadata/episode_id`, or `episode_id` in the legacy layout).
    pub episode_id: Option<String>,
    /// Per-step state vector.
    pub states: Option<VectorKeys>,
    /// Per-step action vector.
    pub actions: Option<VectorKeys>,
    /// Keys that looked relevant but could not be used (encoded tensors, ...), in words.
    pub notes: Vec<String>,
}

impl EpisodeLayout {
    /// Chooses the keys from a parsed features.json.
    pub fn from_spec(spec: &FeaturesSpec) -> EpisodeLayout {
        let mut notes = Vec::new();
        let views = spec
            .features
            .values()
            .filter(|f| f.per_step && matches!(f.kind, FeatureKind::Image { .. }))
            .map(|f| {
                let FeatureKind::Image {
                    shape,
                    encoding_format,
                    ..
                } = &f.kind
                else {
                    unreachable!()
                };
                let camera = f
                    .key
                    .strip_prefix("steps/observation/")
                    .or_else(|| f.key.strip_prefix("steps/"))
                    .unwrap_or(&f.key)
                    .to_owned();
                let flag = format!("episode_metadata/has_{}", f.leaf());
                let has_flag = spec
                    .get(&flag)
                    .filter(|g| !g.per_step && g.is_numeric())
                    .map(|_| flag);
                ViewKey {
                    key: f.key.clone(),
                    camera,
                    has_flag,
                    encoding_format: encoding_format.clone(),
                    shape: shape.clone(),
                }
            })
            .collect();
        let text = |per_step: bool| {
            spec.features
                .values()
                .filter(move |f| f.per_step == per_step && f.is_text())
        };
        let pick = |per_step: bool| {
            let by_leaf = |leaf: &str| text(per_step).find(|f| f.leaf() == leaf);
            by_leaf("language_instruction")
                .or_else(|| by_leaf("natural_language_instruction"))
                .or_else(|| text(per_step).find(|f| f.leaf().contains("instruction")))
                .map(|f| (f.key.clone(), per_step))
        };
        let instruction = pick(true).or_else(|| pick(false));
        let episode_leaf = |leaf: &str, want_text: bool| {
            spec.features
                .values()
                .filter(|f| {
                    !f.per_step
                        && f.leaf() == leaf
                        && (f.is_text() || (!want_text && f.is_numeric()))
                })
                .min_by_key(|f| (!f.key.starts_with("episode_metadata/"), f.key.len()))
                .map(|f| f.key.clone())
        };
        let file_path = episode_leaf("file_path", true);
        let episode_id = episode_leaf("episode_id", false);
        let states = vector(spec, "steps/observation/state", &mut notes);
        let actions = vector(spec, "steps/action", &mut notes);
        EpisodeLayout {
            views,
            instruction,
            file_path,
            episode_id,
            states,
            actions,
            notes,
        }
    }
}

/// `base` itself when it is a numeric tensor, else the numeric leaves below `base/`.
fn vector(spec: &FeaturesSpec, base: &str, notes: &mut Vec<String>) -> Option<VectorKeys> {
    let usable = |f: &FeatureSpec, notes: &mut Vec<String>| {
        if f.is_numeric() {
            true
        } else {
            notes.push(format!(
                "{} is not a directly stored numeric tensor ({:?}); not used",
                f.key, f.kind
            ));
            false
        }
    };
    if let Some(f) = spec.get(base).filter(|f| f.per_step) {
        return usable(f, notes).then(|| VectorKeys {
            parts: vec![(f.key.clone(), f.values_per_item())],
        });
    }
    let prefix = format!("{base}/");
    let below: Vec<&FeatureSpec> = spec
        .features
        .values()
        .filter(|f| f.per_step && f.key.starts_with(&prefix))
        .collect();
    if below.is_empty() {
        return None;
    }
    let mut parts = Vec::new();
    for f in below {
        if !usable(f, notes) {
            // A vector with a missing part would be misleading: use all parts or none.
            return None;
        }
        parts.push((f.key.clone(), f.values_per_item()));
    }
    Some(VectorKeys { parts })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn legacy_layout_keys() {
        let t = |dims: &[&str], dtype: &str| serde_json::json!({"tensor": {"shape": {"dimensions": dims}, "dtype": dtype, "encoding": "none"}});
        let j = serde_json::json!({"featuresDict": {"features": {
            "episode_id": {"tensor": {"shape": {}, "dtype": "string", "encoding": "none"}},
            "steps": {"sequence": {"feature": {"featuresDict": {"features": {
                "action": {"featuresDict": {"features": {
                    "world_vector": t(&["3"], "float32"), "rotation_delta": t(&["3"], "float32"),
                    "open_gripper": t(&[], "bool"), "terminate_episode": t(&[], "float32")}}},
                "observation": {"featuresDict": {"features": {
                    "image": {"image": {"shape": {"dimensions": ["480", "640", "3"]}, "dtype": "uint8"}},
                    "state": t(&["7"], "float32"),
                    "natural_language_instruction": {"tensor": {"shape": {}, "dtype": "string", "encoding": "none"}}}}}}}}}}}}});
        let l = EpisodeLayout::from_spec(
            &FeaturesSpec::from_json(&j, Path::new("features.json")).unwrap(),
        );
        assert_eq!(l.views.len(), 1);
        assert_eq!(
            (l.views[0].camera.as_str(), l.views[0].has_flag.as_deref()),
            ("image", None)
        );
        assert_eq!(
            l.instruction,
            Some((
                "steps/observation/natural_language_instruction".into(),
                true
            ))
        );
        assert_eq!(l.episode_id.as_deref(), Some("episode_id"));
        assert_eq!(l.file_path, None);
        let parts: Vec<(&str, Option<u64>)> = l
            .actions
            .as_ref()
            .unwrap()
            .parts
            .iter()
            .map(|(k, n)| (k.as_str(), *n))
            .collect();
        assert_eq!(
            parts,
            [
                ("steps/action/open_gripper", Some(1)),
                ("steps/action/rotation_delta", Some(3)),
                ("steps/action/terminate_episode", Some(1)),
                ("steps/action/world_vector", Some(3))
            ]
        );
        assert_eq!(
            l.states.unwrap().parts,
            vec![("steps/observation/state".to_owned(), Some(7))]
        );
    }
}
