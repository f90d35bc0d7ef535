//! RLDS round trip: episodes built from real Bridge JPEGs are written with our `bridge_dataset` 1.0.0 writer and
//! read back by the `rlds` reader.

mod rlds_common;

use std::collections::BTreeSet;

use avdc_datasets::{Frame, TextSource};
use avdc_ingest::rlds::writer::write_bridge_dataset;
use avdc_ingest::rlds::{BRIDGE_FPS, RldsReader};
use avdc_ingest::source::SourceReader;
use rlds_common::{record_offsets, sample_episodes, three_episodes};

#[test]
fn bridge_dataset_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("data/bridge_dataset/1.0.0");
    let episodes = three_episodes();
    let samples = sample_episodes(3);
    // train: episodes 0 and 1, one per shard; val: episode 2.
    let shards = write_bridge_dataset(
        &dir,
        &[("train", &episodes[..2]), ("val", &episodes[2..])],
        1,
    )
    .unwrap();
    assert_eq!(shards.len(), 3);

    let reader = RldsReader::new();
    assert!(reader.detect(tmp.path()));
    let (units, rejects) = reader.discover(tmp.path());
    assert!(rejects.is_empty(), "{rejects:?}");
    let keys: Vec<&str> = units.iter().map(|u| u.key.as_str()).collect();
    assert_eq!(
        keys,
        [
            "data/bridge_dataset/1.0.0/bridge_dataset-train.tfrecord-00000-of-00002",
            "data/bridge_dataset/1.0.0/bridge_dataset-train.tfrecord-00001-of-00002",
            "data/bridge_dataset/1.0.0/bridge_dataset-val.tfrecord-00000-of-00001",
        ]
    );

    let mut videos = Vec::new();
    let mut warnings = Vec::new();
    for unit in &units {
        let loaded = reader.load(unit);
        assert!(loaded.rejects.is_empty(), "{:?}", loaded.rejects);
        videos.extend(loaded.videos);
        warnings.extend(loaded.warnings);
    }
    // 3 episodes × 2 real views; image_2 (black; flagged present in episode 1) and image_3 are padding.
    assert_eq!(videos.len(), 6);
    let episodes_seen: BTreeSet<&str> = videos.iter().map(|v| v.episode_id.as_str()).collect();
    assert_eq!(episodes_seen.len(), 3);
    for (i, v) in videos.iter().enumerate() {
        let e = i / 2;
        let k = i % 2;
        let ep = &episodes[e];
        assert_eq!(v.camera, format!("image_{k}"));
        assert_eq!(v.source, "rlds");
        assert_eq!(v.episode_id, format!("{}#0", units[e].key));
        assert_eq!(v.video_id, format!("{}#0/image_{k}", units[e].key));
        assert_eq!(v.source_path, v.video_id);
        assert_eq!(v.fps, Some(BRIDGE_FPS));
        // Frames are the original JPEG bytes, untouched.
        let want: Vec<Frame> = ep.views[k].iter().cloned().map(Frame::Encoded).collect();
        assert_eq!(v.frames, want, "frames of {}", v.video_id);
        assert_eq!(v.frames.len(), samples[e].frames);
        let states: Vec<Vec<f32>> = ep.states.iter().map(|s| s.to_vec()).collect();
        let actions: Vec<Vec<f32>> = ep.actions.iter().map(|a| a.to_vec()).collect();
        assert_eq!(v.states.as_ref(), Some(&states));
        assert_eq!(v.actions.as_ref(), Some(&actions));
        let extra = v.extra.as_ref().unwrap();
        assert_eq!(extra["rlds_episode_id"], samples[e].episode_id);
        assert_eq!(extra["file_path"], samples[e].file_path.as_str());
        assert_eq!(extra["encoding_format"], "jpeg");
    }
    // Texts: the real instructions at step 0; episode 2 has none and falls back to its file_path folder.
    assert_eq!(
        (videos[0].task.as_str(), videos[0].text_source),
        (samples[0].instruction.as_str(), TextSource::Instruction)
    );
    assert_eq!(
        (videos[2].task.as_str(), videos[2].text_source),
        (samples[1].instruction.as_str(), TextSource::Instruction)
    );
    assert_eq!(videos[4].text_source, TextSource::FolderName);
    // rlds_file_path of sample 2 is .../flip_pot_upright_which_is_in_sink/val/out.npy
    assert_eq!(videos[4].task, "flip pot upright which is in sink");
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].message.contains("file_path folder"),
        "{warnings:?}"
    );
}

/// The files are byte-exact to the framing spec, checked independently of the reader's code:
/// `u64 LE len; u32 LE masked_crc32c(len); data; u32 LE masked_crc32c(data)`, and `numBytes` in
/// dataset_info.json is the sum of payload sizes (file size − 16 × records).
#[test]
fn written_framing_is_byte_exact() {
    let tmp = tempfile::tempdir().unwrap();
    let episodes = three_episodes();
    let shards = write_bridge_dataset(tmp.path(), &[("train", &episodes)], 3).unwrap();
    assert_eq!(shards.len(), 1);
    assert!(shards[0].ends_with("bridge_dataset-train.tfrecord-00000-of-00001"));
    let bytes = std::fs::read(&shards[0]).unwrap();
    // masked(c) = ((c >> 15) | (c << 17)) + 0xa282ead8, written out here rather than calling the library.
    #[allow(clippy::manual_rotate)] // the spec's formula, spelled as the spec spells it
    let masked = |data: &[u8]| {
        let c = crc32c::crc32c(data);
        ((c >> 15) | (c << 17)).wrapping_add(0xa282_ead8)
    };
    let offsets = record_offsets(&bytes);
    assert_eq!(offsets.len(), 3);
    let mut payload_bytes = 0;
    for &o in &offsets {
        let len = u64::from_le_bytes(bytes[o..o + 8].try_into().unwrap()) as usize;
        assert_eq!(
            u32::from_le_bytes(bytes[o + 8..o + 12].try_into().unwrap()),
            masked(&bytes[o..o + 8])
        );
        let data = &bytes[o + 12..o + 12 + len];
        assert_eq!(
            u32::from_le_bytes(bytes[o + 12 + len..o + 16 + len].try_into().unwrap()),
            masked(data)
        );
        payload_bytes += len;
    }
    assert_eq!(payload_bytes + 16 * 3, bytes.len());
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("dataset_info.json")).unwrap())
            .unwrap();
    assert_eq!(info["splits"][0]["numBytes"], payload_bytes.to_string());
    assert_eq!(info["splits"][0]["shardLengths"], serde_json::json!(["3"]));
    assert_eq!(info["name"], "bridge_dataset");
    // features.json declares the image size of the real frames (the bridge-sample JPEGs are 64×64).
    let features: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("features.json")).unwrap()).unwrap();
    let img = &features["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]
        ["features"]["observation"]["featuresDict"]["features"]["image_0"]["image"];
    assert_eq!(
        img["shape"]["dimensions"],
        serde_json::json!(["64", "64", "3"])
    );
    assert_eq!(img["encodingFormat"], "jpeg");
    // No temporary files are left behind.
    let names: BTreeSet<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "bridge_dataset-train.tfrecord-00000-of-00001",
            "dataset_info.json",
            "features.json"
        ]
        .map(String::from)
        .into()
    );
}
