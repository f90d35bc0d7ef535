//! Bad RLDS input: every failure is a reject naming the file and record (or view), and the rest is kept.

mod rlds_common;

use std::path::{Path, PathBuf};

use avdc_ingest::rlds::RldsReader;
use avdc_ingest::rlds::example::Feature;
use avdc_ingest::rlds::tfrecord::{TfRecordError, TfRecordReader, masked_crc32c};
use avdc_ingest::rlds::writer::{
    TfdsSplit, bridge_example, bridge_features_json, write_bridge_dataset, write_tfds_dataset,
};
use avdc_ingest::source::{Loaded, SourceReader};
use rlds_common::{record_offsets, three_episodes};

const SHARD: &str = "bridge_dataset-train.tfrecord-00000-of-00001";

/// One shard holding the three test episodes (6 real views in all).
fn one_shard(dir: &Path) -> PathBuf {
    let episodes = three_episodes();
    let shards = write_bridge_dataset(dir, &[("train", &episodes)], 3).unwrap();
    assert_eq!(shards.len(), 1);
    shards[0].clone()
}

fn load(dir: &Path) -> Loaded {
    load_with(&RldsReader::new(), dir)
}

fn load_with(reader: &RldsReader, dir: &Path) -> Loaded {
    let (units, rejects) = reader.discover(dir);
    assert!(rejects.is_empty(), "{rejects:?}");
    assert_eq!(units.len(), 1, "{units:?}");
    reader.load(&units[0])
}

fn edit(path: &Path, f: impl FnOnce(&mut Vec<u8>)) {
    let mut bytes = std::fs::read(path).unwrap();
    f(&mut bytes);
    std::fs::write(path, bytes).unwrap();
}

/// A framed record with a correct length CRC and `data` as payload (data CRC correct too).
fn framed(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = len.to_vec();
    out.extend(masked_crc32c(&len).to_le_bytes());
    out.extend(data);
    out.extend(masked_crc32c(data).to_le_bytes());
    out
}

fn episodes_of(loaded: &Loaded) -> Vec<String> {
    let mut e: Vec<String> = loaded.videos.iter().map(|v| v.episode_id.clone()).collect();
    e.dedup();
    e
}

#[test]
fn length_crc_mismatch_stops_the_shard_and_names_the_record() {
    let tmp = tempfile::tempdir().unwrap();
    let shard = one_shard(tmp.path());
    // Flip a byte of record 1's length field: its length CRC no longer matches.
    edit(&shard, |b| {
        let o = record_offsets(b)[1];
        b[o] ^= 0x01;
    });
    let loaded = load(tmp.path());
    assert_eq!(episodes_of(&loaded), [format!("{SHARD}#0")]);
    assert_eq!(loaded.videos.len(), 2);
    assert_eq!(loaded.rejects.len(), 1, "{:?}", loaded.rejects);
    assert_eq!(loaded.rejects[0].path, format!("{SHARD}#1"));
    let reason = &loaded.rejects[0].reason;
    assert!(
        reason.contains("record 1")
            && reason.contains("length CRC mismatch")
            && reason.contains(SHARD),
        "{reason}"
    );
}

#[test]
fn data_crc_mismatch_skips_only_that_record() {
    let tmp = tempfile::tempdir().unwrap();
    let shard = one_shard(tmp.path());
    let offset = {
        let b = std::fs::read(&shard).unwrap();
        record_offsets(&b)[1]
    };
    edit(&shard, |b| b[offset + 12 + 100] ^= 0x40);
    let loaded = load(tmp.path());
    assert_eq!(
        episodes_of(&loaded),
        [format!("{SHARD}#0"), format!("{SHARD}#2")]
    );
    assert_eq!(loaded.rejects.len(), 1, "{:?}", loaded.rejects);
    assert_eq!(loaded.rejects[0].path, format!("{SHARD}#1"));
    let reason = &loaded.rejects[0].reason;
    assert!(
        reason.contains("data CRC mismatch") && reason.contains(&format!("at byte {offset}")),
        "{reason}"
    );
}

#[test]
fn truncated_final_record() {
    let tmp = tempfile::tempdir().unwrap();
    let shard = one_shard(tmp.path());
    edit(&shard, |b| {
        let o = record_offsets(b)[2];
        b.truncate(o + 12 + 100);
    });
    let loaded = load(tmp.path());
    assert_eq!(loaded.videos.len(), 4);
    assert_eq!(loaded.rejects.len(), 1, "{:?}", loaded.rejects);
    assert_eq!(loaded.rejects[0].path, format!("{SHARD}#2"));
    assert!(
        loaded.rejects[0].reason.contains("truncated in the data"),
        "{}",
        loaded.rejects[0].reason
    );
    // The same cut inside the 8 length bytes.
    edit(&shard, |b| {
        let o = record_offsets(b)[2];
        b.truncate(o + 5);
    });
    let loaded = load(tmp.path());
    assert_eq!(loaded.videos.len(), 4);
    assert!(
        loaded.rejects[0].reason.contains("truncated in the length"),
        "{}",
        loaded.rejects[0].reason
    );
}

#[test]
fn absurd_length_header_is_refused_without_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    let shard = one_shard(tmp.path());
    // A header claiming 10^9 bytes, with a valid length CRC, in a file of a few hundred KB.
    edit(&shard, |b| {
        let len = 1_000_000_000u64.to_le_bytes();
        b.extend(len);
        b.extend(masked_crc32c(&len).to_le_bytes());
        b.extend([0u8; 64]);
    });
    let loaded = load(tmp.path());
    assert_eq!(loaded.videos.len(), 6);
    assert_eq!(loaded.rejects.len(), 1, "{:?}", loaded.rejects);
    assert_eq!(loaded.rejects[0].path, format!("{SHARD}#3"));
    let reason = &loaded.rejects[0].reason;
    assert!(
        reason.contains("absurd record length 1000000000") && reason.contains("the whole file is"),
        "{reason}"
    );

    // A configurable cap below a real record's size refuses record 0 and stops there.
    let loaded = load_with(&RldsReader::new().with_max_record_bytes(1000), tmp.path());
    assert!(loaded.videos.is_empty());
    assert_eq!(loaded.rejects.len(), 1);
    assert!(
        loaded.rejects[0]
            .reason
            .contains("above the cap of 1000 bytes"),
        "{}",
        loaded.rejects[0].reason
    );
}

#[test]
fn garbage_protobuf_rejects_that_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let shard = one_shard(tmp.path());
    // Validly framed records whose payloads are not tf.train.Example: an overlong varint, a length past the end.
    edit(&shard, |b| {
        b.extend(framed(&[
            0x0a, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01,
        ]));
        b.extend(framed(b"\x0a\x7fnot a protobuf"));
        b.extend(framed(b""));
    });
    let loaded = load(tmp.path());
    assert_eq!(loaded.videos.len(), 6);
    let paths: Vec<&str> = loaded.rejects.iter().map(|r| r.path.as_str()).collect();
    // (record 5, an empty payload, is a valid empty Example: no image feature, so no episode.)
    assert_eq!(
        paths,
        [
            format!("{SHARD}#3"),
            format!("{SHARD}#4"),
            format!("{SHARD}#5")
        ]
    );
    assert!(
        loaded.rejects[0]
            .reason
            .contains("malformed tf.train.Example: varint longer than 64 bits"),
        "{:?}",
        loaded.rejects
    );
    assert!(
        loaded.rejects[1].reason.contains("needs 127 bytes"),
        "{:?}",
        loaded.rejects
    );
    assert!(
        loaded.rejects[2]
            .reason
            .contains("no image feature present"),
        "{:?}",
        loaded.rejects
    );
}

#[test]
fn features_json_missing_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    one_shard(tmp.path());
    std::fs::remove_file(tmp.path().join("features.json")).unwrap();
    // dataset_info.json still marks the folder, so the shard is found, and loading says what is missing.
    let loaded = load(tmp.path());
    assert!(loaded.videos.is_empty());
    assert_eq!(loaded.rejects.len(), 1);
    assert_eq!(loaded.rejects[0].path, SHARD);
    assert!(
        loaded.rejects[0].reason.contains("features.json missing"),
        "{}",
        loaded.rejects[0].reason
    );
    // Without any metadata the file is listed as a reject by discovery instead.
    std::fs::remove_file(tmp.path().join("dataset_info.json")).unwrap();
    let reader = RldsReader::new();
    assert!(!reader.detect(tmp.path()));
    let (units, rejects) = reader.discover(tmp.path());
    assert!(units.is_empty());
    assert_eq!(rejects.len(), 1);
    assert!(
        rejects[0]
            .reason
            .contains("without features.json or dataset_info.json"),
        "{rejects:?}"
    );
}

#[test]
fn malformed_features_json_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    one_shard(tmp.path());
    std::fs::write(tmp.path().join("features.json"), b"{\"featuresDict\": ").unwrap();
    let loaded = load(tmp.path());
    assert_eq!(loaded.rejects.len(), 1);
    let reason = &loaded.rejects[0].reason;
    assert!(
        reason.contains("features.json") && reason.contains("not valid JSON"),
        "{reason}"
    );
}

#[test]
fn inconsistent_features_reject_the_episode_or_view() {
    let tmp = tempfile::tempdir().unwrap();
    let episodes = three_episodes();
    let mut examples: Vec<_> = episodes
        .iter()
        .enumerate()
        .map(|(i, e)| bridge_example(i, e).unwrap())
        .collect();
    // Episode 0: one action value short.
    if let Some(Feature::Floats(v)) = examples[0].features.get_mut("steps/action") {
        v.pop();
    }
    // Episode 1: frame 0 of image_1 is not an image.
    if let Some(Feature::Bytes(v)) = examples[1].features.get_mut("steps/observation/image_1") {
        v[0] = b"definitely not a jpeg".to_vec();
    }
    // Episode 2: image_0 is stored as a float list.
    examples[2].features.insert(
        "steps/observation/image_0".into(),
        Feature::Floats(vec![0.0; 10]),
    );
    write_tfds_dataset(
        tmp.path(),
        "bridge_dataset",
        "1.0.0",
        &bridge_features_json(64, 64),
        &[TfdsSplit {
            name: "train".into(),
            shards: vec![examples],
        }],
    )
    .unwrap();
    let loaded = load(tmp.path());
    // Only episode 1's image_0 survives.
    let ids: Vec<&str> = loaded.videos.iter().map(|v| v.video_id.as_str()).collect();
    assert_eq!(ids, [format!("{SHARD}#1/image_0")]);
    let rejects: Vec<(&str, &str)> = loaded
        .rejects
        .iter()
        .map(|r| (r.path.as_str(), r.reason.as_str()))
        .collect();
    assert_eq!(rejects.len(), 3, "{rejects:?}");
    assert_eq!(rejects[0].0, format!("{SHARD}#0"));
    assert!(
        rejects[0]
            .1
            .contains("feature steps/action: 69 values, expected 10 steps × 7 = 70"),
        "{rejects:?}"
    );
    assert_eq!(rejects[1].0, format!("{SHARD}#1/image_1"));
    assert!(
        rejects[1].1.contains("frame 0 does not decode"),
        "{rejects:?}"
    );
    assert_eq!(rejects[2].0, format!("{SHARD}#2"));
    assert!(
        rejects[2].1.contains("image feature is a float_list"),
        "{rejects:?}"
    );
}

#[test]
fn streaming_reader_reports_offsets() {
    let tmp = tempfile::tempdir().unwrap();
    let shard = one_shard(tmp.path());
    let bytes = std::fs::read(&shard).unwrap();
    let offsets = record_offsets(&bytes);
    let mut n = 0;
    for r in TfRecordReader::open(&shard, 1 << 30).unwrap() {
        let data = r.unwrap();
        let o = offsets[n];
        assert_eq!(data, bytes[o + 12..o + 12 + data.len()]);
        n += 1;
    }
    assert_eq!(n, 3);
    // A flipped length-CRC byte of record 2 → an error carrying its index and offset.
    edit(&shard, |b| b[offsets[2] + 9] ^= 0xff);
    let errors: Vec<TfRecordError> = TfRecordReader::open(&shard, 1 << 30)
        .unwrap()
        .filter_map(Result::err)
        .collect();
    assert_eq!(errors.len(), 1);
    assert!(
        matches!(errors[0], TfRecordError::LengthCrc { record: 2, offset, .. } if offset == offsets[2] as u64),
        "{}",
        errors[0]
    );
}

#[test]
fn shard_length_mismatch_with_dataset_info_is_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    one_shard(tmp.path());
    let info_path = tmp.path().join("dataset_info.json");
    let mut info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&info_path).unwrap()).unwrap();
    info["splits"][0]["shardLengths"] = serde_json::json!(["5"]);
    std::fs::write(&info_path, serde_json::to_vec(&info).unwrap()).unwrap();
    let loaded = load(tmp.path());
    assert_eq!(loaded.videos.len(), 6);
    // Episode 2's folder-name fallback warns too; the count mismatch is the unit-level warning.
    let unit_level: Vec<&str> = loaded
        .warnings
        .iter()
        .filter(|w| w.path == SHARD)
        .map(|w| w.message.as_str())
        .collect();
    assert_eq!(
        unit_level,
        ["3 records, but dataset_info.json lists 5 for shard 0 of split train"]
    );
}
