//! The OXE / RT-X legacy "bridge" layout (tensorflow/datasets `robotics/dummy_data/bridge/1.0.0`,
//! `docs/formats.md#oxe-legacy-bridge-schema`) read through the same generic code: one `steps/observation/image`
//! view, `natural_language_instruction`, a nested action dict, a string `episode_id` at the top level and no
//! `has_image` flags.

use crate::rlds_common;

use avdc_datasets::{Frame, TextSource};
use avdc_ingest::rlds::RldsReader;
use avdc_ingest::rlds::example::{Example, Feature};
use avdc_ingest::rlds::writer::{TfdsSplit, black_jpeg, write_tfds_dataset};
use avdc_ingest::source::SourceReader;
use rlds_common::{sample_episodes, value, view_jpegs};
use serde_json::{Value, json};

fn tensor(dims: &[&str], dtype: &str) -> Value {
    json!({"pythonClassName": "tensorflow_datasets.core.features.tensor_feature.Tensor",
           "tensor": {"shape": if dims.is_empty() { json!({}) } else { json!({"dimensions": dims}) },
                      "dtype": dtype, "encoding": "none"}})
}

fn dict(features: Value) -> Value {
    json!({"pythonClassName": "tensorflow_datasets.core.features.features_dict.FeaturesDict",
           "featuresDict": {"features": features}})
}

/// The structure of the legacy features.json (image size set to the sample's 64×64 instead of 480×640).
fn legacy_features() -> Value {
    dict(json!({
        "steps": {"pythonClassName": "tensorflow_datasets.core.features.dataset_feature.Dataset",
            "sequence": {"feature": dict(json!({
                "reward": tensor(&[], "float32"),
                "action": dict(json!({
                    "terminate_episode": tensor(&[], "float32"),
                    "world_vector": tensor(&["3"], "float32"),
                    "open_gripper": tensor(&[], "bool"),
                    "rotation_delta": tensor(&["3"], "float32")})),
                "is_last": tensor(&[], "bool"),
                "is_first": tensor(&[], "bool"),
                "observation": dict(json!({
                    "image": {"pythonClassName": "tensorflow_datasets.core.features.image_feature.Image",
                              "image": {"shape": {"dimensions": ["64", "64", "3"]}, "dtype": "uint8"}},
                    "natural_language_embedding": tensor(&["512"], "float32"),
                    "state": tensor(&["7"], "float32"),
                    "natural_language_instruction": tensor(&[], "string")})),
                "is_terminal": tensor(&[], "bool")})),
            "length": "-1"}},
        "episode_id": tensor(&[], "string"),
    }))
}

fn legacy_example(e: usize, frames: Vec<Vec<u8>>, instruction: &str) -> Example {
    let t = frames.len();
    let mut ex = Example::default();
    let mut put = |k: &str, f| ex.features.insert(k.to_owned(), f);
    put("steps/observation/image", Feature::Bytes(frames));
    put(
        "steps/observation/natural_language_instruction",
        Feature::Bytes(vec![instruction.as_bytes().to_vec(); t]),
    );
    put(
        "steps/observation/natural_language_embedding",
        Feature::Floats(vec![0.0; t * 512]),
    );
    put(
        "steps/observation/state",
        Feature::Floats(
            (0..t)
                .flat_map(|s| (0..7).map(move |j| value(e, s, j, 0.0)))
                .collect(),
        ),
    );
    put(
        "steps/action/world_vector",
        Feature::Floats(
            (0..t)
                .flat_map(|s| (0..3).map(move |j| value(e, s, j, 1.0)))
                .collect(),
        ),
    );
    put(
        "steps/action/rotation_delta",
        Feature::Floats(
            (0..t)
                .flat_map(|s| (0..3).map(move |j| value(e, s, j, 2.0)))
                .collect(),
        ),
    );
    put(
        "steps/action/open_gripper",
        Feature::Int64s((0..t).map(|s| (s % 2) as i64).collect()),
    );
    put(
        "steps/action/terminate_episode",
        Feature::Floats((0..t).map(|s| if s + 1 == t { 1.0 } else { 0.0 }).collect()),
    );
    put("steps/reward", Feature::Floats(vec![0.0; t]));
    for k in ["is_first", "is_last", "is_terminal"] {
        put(&format!("steps/{k}"), Feature::Int64s(vec![0; t]));
    }
    put(
        "episode_id",
        Feature::Bytes(vec![format!("legacy-{e}").into_bytes()]),
    );
    ex
}

#[test]
fn legacy_bridge_layout() {
    let samples = sample_episodes(2);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bridge/1.0.0");
    let frames0 = view_jpegs(&samples[0].traj, 2, samples[0].frames);
    let black = black_jpeg(64, 64).unwrap();
    let examples = vec![
        legacy_example(0, frames0.clone(), &samples[0].instruction),
        // No has_image flag in this layout: an all-black episode is found by decoding, and dropped.
        legacy_example(1, vec![black; 4], &samples[1].instruction),
    ];
    write_tfds_dataset(
        &dir,
        "bridge",
        "0.0.1",
        &legacy_features(),
        &[TfdsSplit {
            name: "train".into(),
            shards: vec![examples],
        }],
    )
    .unwrap();
    let reader = RldsReader::new();
    let (units, rejects) = reader.discover(tmp.path());
    assert!(rejects.is_empty(), "{rejects:?}");
    assert_eq!(units.len(), 1);
    let loaded = reader.load(&units[0]);
    assert!(loaded.rejects.is_empty(), "{:?}", loaded.rejects);
    // The dropped episode is noted, so that an episode without any video is never silent.
    let notes: Vec<(&str, &str)> = loaded
        .warnings
        .iter()
        .map(|w| (w.path.as_str(), w.message.as_str()))
        .collect();
    assert_eq!(
        notes,
        [(
            "bridge/1.0.0/bridge-train.tfrecord-00000-of-00001#1",
            "no video: every view of the episode is padding"
        )]
    );
    assert_eq!(loaded.videos.len(), 1);
    let v = &loaded.videos[0];
    assert_eq!(v.camera, "image");
    assert_eq!(
        v.video_id,
        "bridge/1.0.0/bridge-train.tfrecord-00000-of-00001#0/image"
    );
    assert_eq!(
        (v.task.as_str(), v.text_source),
        (samples[0].instruction.as_str(), TextSource::Instruction)
    );
    assert_eq!(v.fps, Some(5.0), "the legacy dataset is named \"bridge\"");
    assert_eq!(
        v.frames,
        frames0.into_iter().map(Frame::Encoded).collect::<Vec<_>>()
    );
    let t = samples[0].frames;
    // Actions: the action dict's leaves sorted by key and concatenated:
    // open_gripper(1), rotation_delta(3), terminate_episode(1), world_vector(3).
    let actions = v.actions.as_ref().unwrap();
    assert_eq!(actions.len(), t);
    for (s, a) in actions.iter().enumerate() {
        let mut want = vec![(s % 2) as f32];
        want.extend((0..3).map(|j| value(0, s, j, 2.0)));
        want.push(if s + 1 == t { 1.0 } else { 0.0 });
        want.extend((0..3).map(|j| value(0, s, j, 1.0)));
        assert_eq!(a, &want, "action {s}");
    }
    let states = v.states.as_ref().unwrap();
    assert_eq!(
        states[3],
        (0..7).map(|j| value(0, 3, j, 0.0)).collect::<Vec<_>>()
    );
    let extra = v.extra.as_ref().unwrap();
    assert_eq!(extra["rlds_episode_id"], "legacy-0");
    assert_eq!(extra["encoding_format"], Value::Null);
}

#[test]
fn unknown_dataset_has_no_fps_and_nested_discovery() {
    let samples = sample_episodes(1);
    let tmp = tempfile::tempdir().unwrap();
    // Two datasets at different depths; discovery finds both, sorted by relative path.
    let frames = view_jpegs(&samples[0].traj, 0, samples[0].frames);
    for (dir, instruction) in [
        ("a/deep/er/my_robot/1.0.0", ""),
        ("b/my_robot/1.0.0", "stack the cups"),
    ] {
        let ex = legacy_example(0, frames.clone(), instruction);
        write_tfds_dataset(
            &tmp.path().join(dir),
            "my_robot",
            "1.0.0",
            &legacy_features(),
            &[TfdsSplit {
                name: "train".into(),
                shards: vec![vec![ex]],
            }],
        )
        .unwrap();
    }
    let reader = RldsReader::new();
    assert!(reader.detect(tmp.path()));
    let (units, _) = reader.discover(tmp.path());
    let keys: Vec<&str> = units.iter().map(|u| u.key.as_str()).collect();
    assert_eq!(
        keys,
        [
            "a/deep/er/my_robot/1.0.0/my_robot-train.tfrecord-00000-of-00001",
            "b/my_robot/1.0.0/my_robot-train.tfrecord-00000-of-00001"
        ]
    );
    // An empty instruction and no file_path: no text to use, so the episode is rejected with the reason.
    let loaded = reader.load(&units[0]);
    assert!(loaded.videos.is_empty());
    assert_eq!(loaded.rejects.len(), 1);
    assert!(
        loaded.rejects[0]
            .reason
            .contains("natural_language_instruction is empty at step 0"),
        "{:?}",
        loaded.rejects
    );
    let loaded = reader.load(&units[1]);
    assert_eq!(loaded.videos.len(), 1, "{:?}", loaded.rejects);
    assert_eq!(loaded.videos[0].task, "stack the cups");
    assert_eq!(
        loaded.videos[0].fps, None,
        "no frame rate is known for my_robot"
    );
    // A single tfrecord file given as the root is one unit too.
    let file = units[1].path.clone();
    assert!(reader.detect(&file));
    let (units, _) = reader.discover(&file);
    assert_eq!(units.len(), 1);
    assert_eq!(units[0].key, "my_robot-train.tfrecord-00000-of-00001");
}
