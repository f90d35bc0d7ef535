//! Bad RLDS input: every failure is a reject naming the file and record (or view), and the rest is kept.

use crate::rlds_common;

use std::path::{Path, PathBuf};

use avdc_ingest::rlds::RldsReader;
use avdc_ingest::rlds::example::Feature;
use avdc_ingest::rlds::tfrecord::{TfRecordError, TfRecordReader, masked_crc32c};
use avdc_ingest::rlds::writer::{
    TfdsSplit, bridge_example, bridge_features_json, write_bridge_dataset, write_tfds_dataset,
};
use avdc_ingest::source::{Loaded, SourceReader};
use rlds_common::{
    derived_folder, edit_info, load_all, real_sample_root, record_offsets, three_episodes,
};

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
    // The shard now holds 6 records: say so in dataset_info.json (else the count mismatch is a reject too).
    edit_info(tmp.path(), |info| {
        info["splits"][0]["shardLengths"] = serde_json::json!(["6"]);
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
fn shard_length_mismatch_with_dataset_info_is_a_reject_naming_the_shard() {
    let tmp = tempfile::tempdir().unwrap();
    one_shard(tmp.path());
    edit_info(tmp.path(), |info| {
        info["splits"][0]["shardLengths"] = serde_json::json!(["5"]);
    });
    let loaded = load(tmp.path());
    // The records that are there are read (their CRCs hold); the shard itself is the reject.
    assert_eq!(loaded.videos.len(), 6);
    let rejects: Vec<(&str, &str)> = loaded
        .rejects
        .iter()
        .map(|r| (r.path.as_str(), r.reason.as_str()))
        .collect();
    assert_eq!(rejects.len(), 1, "{rejects:?}");
    assert_eq!(rejects[0].0, SHARD);
    assert!(
        rejects[0].1.ends_with(&format!(
            "{SHARD}: 3 records, but dataset_info.json lists 5 for shard 0 of split train (records that were \
             read are kept)"
        )),
        "{rejects:?}"
    );
}

/// Notes about a derived folder other than the per-shard one on the real records' all-false has_image flags.
fn folder_notes(loaded: &Loaded) -> Vec<(String, String)> {
    loaded
        .warnings
        .iter()
        .filter(|w| !w.message.contains("flag every view as padding"))
        .map(|w| (w.path.clone(), w.message.clone()))
        .collect()
}

/// Real records, 3 per shard: train in 4 shards (records 0..12).
fn four_train_shards(dir: &Path) -> Vec<PathBuf> {
    let shards: Vec<Vec<usize>> = (0..4).map(|s| (3 * s..3 * s + 3).collect()).collect();
    derived_folder(dir, &[("train", shards)])
}

#[test]
fn listed_but_absent_split_or_shard_is_a_warning() {
    // The real sample itself lists a val split whose file is absent: a note, not a reject.
    let (_, loaded) = load_all(&RldsReader::new(), &real_sample_root());
    assert!(loaded.rejects.is_empty(), "{:?}", loaded.rejects);
    assert_eq!(loaded.videos.len(), 36);
    assert_eq!(
        folder_notes(&loaded),
        [(
            "bridge_dataset/1.0.0/dataset_info.json".to_owned(),
            "split val is listed (1 shard, 12 episodes) but none of its files is here (e.g. \
             bridge_dataset-val.tfrecord-00000-of-00001)"
                .to_owned()
        )]
    );

    // One shard of four missing: what is there is ingested, the missing shard is named in a note.
    let tmp = tempfile::tempdir().unwrap();
    let shards = four_train_shards(tmp.path());
    std::fs::remove_file(&shards[2]).unwrap();
    let (units, loaded) = load_all(&RldsReader::new(), tmp.path());
    assert_eq!(units.len(), 3);
    assert!(loaded.rejects.is_empty(), "{:?}", loaded.rejects);
    assert_eq!(loaded.videos.len(), 9 * 3);
    assert_eq!(
        folder_notes(&loaded),
        [(
            "dataset_info.json".to_owned(),
            "split train: shard 2 (bridge_dataset-train.tfrecord-00002-of-00004, 3 episodes) is listed but \
             absent"
                .to_owned()
        )]
    );
    // The note is made once, by the folder's first shard, even when that is not shard 0.
    std::fs::remove_file(&shards[0]).unwrap();
    let (_, loaded) = load_all(&RldsReader::new(), tmp.path());
    assert_eq!(loaded.videos.len(), 6 * 3);
    assert_eq!(
        folder_notes(&loaded).len(),
        2,
        "{:?}",
        folder_notes(&loaded)
    );
}

#[test]
fn shard_lengths_disagreeing_with_the_files_reject_the_shard() {
    let tmp = tempfile::tempdir().unwrap();
    four_train_shards(tmp.path());
    // Shards 1 and 3 hold 3 records each; dataset_info.json claims 4 and 2.
    edit_info(tmp.path(), |info| {
        info["splits"][0]["shardLengths"] = serde_json::json!(["3", "4", "3", "2"]);
    });
    let (_, loaded) = load_all(&RldsReader::new(), tmp.path());
    assert_eq!(loaded.videos.len(), 36);
    let rejects: Vec<(&str, &str)> = loaded
        .rejects
        .iter()
        .map(|r| (r.path.as_str(), r.reason.as_str()))
        .collect();
    assert_eq!(rejects.len(), 2, "{rejects:?}");
    for ((path, reason), (shard, listed)) in rejects.iter().zip([(1, 4), (3, 2)]) {
        let name = format!("bridge_dataset-train.tfrecord-{shard:05}-of-00004");
        assert_eq!(*path, name);
        assert!(
            reason.contains(&format!(
                "{name}: 3 records, but dataset_info.json lists {listed} for shard {shard} of split train"
            )),
            "{reason}"
        );
    }
    assert!(
        folder_notes(&loaded).is_empty(),
        "{:?}",
        folder_notes(&loaded)
    );

    // A shard whose last record was cut off at a record boundary: no CRC can tell, the count does.
    let tmp = tempfile::tempdir().unwrap();
    let shards = four_train_shards(tmp.path());
    edit(&shards[0], |b| {
        let o = record_offsets(b)[2];
        b.truncate(o);
    });
    let (_, loaded) = load_all(&RldsReader::new(), tmp.path());
    assert_eq!(loaded.videos.len(), 11 * 3);
    assert_eq!(loaded.rejects.len(), 1, "{:?}", loaded.rejects);
    assert_eq!(
        loaded.rejects[0].path,
        "bridge_dataset-train.tfrecord-00000-of-00004"
    );
    assert!(
        loaded.rejects[0]
            .reason
            .contains("2 records, but dataset_info.json lists 3"),
        "{:?}",
        loaded.rejects
    );

    // dataset_info.json lists 2 shards where the files are 4: no file is a listed shard, so no count can be
    // checked (a note per file), and none of the split's 2 listed files is here (a note); every record is read.
    let tmp = tempfile::tempdir().unwrap();
    four_train_shards(tmp.path());
    edit_info(tmp.path(), |info| {
        info["splits"][0]["shardLengths"] = serde_json::json!(["6", "6"]);
    });
    let (_, loaded) = load_all(&RldsReader::new(), tmp.path());
    assert_eq!(loaded.videos.len(), 36);
    assert!(loaded.rejects.is_empty(), "{:?}", loaded.rejects);
    let notes = folder_notes(&loaded);
    assert_eq!(notes.len(), 1 + 4, "{notes:?}");
    assert_eq!(
        notes[0].1,
        "split train is listed (2 shards, 12 episodes) but none of its files is here (e.g. \
         bridge_dataset-train.tfrecord-00000-of-00002)"
    );
    for (i, (path, message)) in notes[1..].iter().enumerate() {
        let name = format!("bridge_dataset-train.tfrecord-{i:05}-of-00004");
        assert_eq!(*path, name);
        assert_eq!(
            *message,
            format!(
                "{name} is not a shard that dataset_info.json lists (train: 2 shards): its record count is not \
                 checked"
            )
        );
    }
}

#[test]
fn zero_byte_tfrecord_is_a_reject_naming_the_file() {
    // A listed shard emptied (a failed copy): a reject naming it, saying what it should hold; the others load.
    let tmp = tempfile::tempdir().unwrap();
    let shards = four_train_shards(tmp.path());
    std::fs::write(&shards[1], b"").unwrap();
    let (_, loaded) = load_all(&RldsReader::new(), tmp.path());
    assert_eq!(loaded.videos.len(), 9 * 3);
    assert_eq!(loaded.rejects.len(), 1, "{:?}", loaded.rejects);
    let name = "bridge_dataset-train.tfrecord-00001-of-00004";
    assert_eq!(loaded.rejects[0].path, name);
    assert_eq!(
        loaded.rejects[0].reason,
        format!(
            "{}: empty tfrecord file (0 bytes, no records) (dataset_info.json lists 3 episodes for shard 1 of \
             split train)",
            shards[1].display()
        )
    );

    // An empty file that no split lists, and the only file of a folder: still a reject, not "0 videos".
    let tmp = tempfile::tempdir().unwrap();
    one_shard(tmp.path());
    std::fs::write(tmp.path().join(SHARD), b"").unwrap();
    let loaded = load(tmp.path());
    assert!(loaded.videos.is_empty());
    assert_eq!(loaded.rejects.len(), 1, "{:?}", loaded.rejects);
    assert_eq!(loaded.rejects[0].path, SHARD);
    assert!(
        loaded.rejects[0].reason.ends_with("empty tfrecord file (0 bytes, no records) (dataset_info.json lists 3 episodes for shard 0 of split train)"),
        "{:?}",
        loaded.rejects
    );
    let extra = tmp.path().join("extra.tfrecord");
    std::fs::write(&extra, b"").unwrap();
    let (_, all) = load_all(&RldsReader::new(), tmp.path());
    let r: Vec<&str> = all.rejects.iter().map(|r| r.path.as_str()).collect();
    assert_eq!(r, [SHARD, "extra.tfrecord"]);
    assert_eq!(
        all.rejects[1].reason,
        format!(
            "{}: empty tfrecord file (0 bytes, no records)",
            extra.display()
        )
    );
}
