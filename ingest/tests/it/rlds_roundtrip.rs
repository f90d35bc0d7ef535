//! RLDS: the real `bridge_dataset` 1.0.0 sample (`testdata/data/bridge-rlds-sample`) read by the `rlds` reader and
//! checked against values extracted without it; folders derived from its records (several shards per split,
//! train and val); our writer checked against the real records; and episodes built from real Bridge JPEGs
//! written with our writer and read back.

use crate::rlds_common;

use std::collections::BTreeSet;

use avdc_datasets::{Frame, TextSource};
use avdc_ingest::rlds::writer::write_bridge_dataset;
use avdc_ingest::rlds::{BRIDGE_FPS, RldsReader};
use avdc_ingest::source::SourceReader;
use rlds_common::{
    REAL, REAL_SHARD, REAL_STEPS, check_real_video, derived_folder, load_all, real_framed_records,
    real_info, real_sample_dir, real_sample_root, record_offsets, sample_episodes, three_episodes,
};

/// The real cameras of every real episode: `image_0..2` (bridge-sample's episodes.csv says `n_views` 3 for
/// each of these trajectories); `image_3` is the builder's zero padding.
const REAL_VIEWS: usize = 3;

#[test]
fn real_bridge_sample_reads_every_real_view() {
    let root = real_sample_root();
    let reader = RldsReader::new();
    assert!(reader.detect(&root));
    let (units, loaded) = load_all(&reader, &root);
    let keys: Vec<&str> = units.iter().map(|u| u.key.as_str()).collect();
    assert_eq!(keys, [format!("bridge_dataset/1.0.0/{REAL_SHARD}")]);
    assert!(loaded.rejects.is_empty(), "{:?}", loaded.rejects);

    // Counts from the fixture: the records its framing holds, and the train split's shardLengths.
    let bytes = std::fs::read(real_sample_dir().join(REAL_SHARD)).unwrap();
    let records = record_offsets(&bytes).len();
    let info = real_info();
    let listed: usize = info["splits"][0]["shardLengths"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap().parse::<usize>().unwrap())
        .sum();
    assert_eq!(
        (info["splits"][0]["name"].as_str(), listed),
        (Some("train"), records)
    );
    assert_eq!(records, REAL.len());

    assert_eq!(loaded.videos.len(), records * REAL_VIEWS);
    for (i, v) in loaded.videos.iter().enumerate() {
        let (r, k) = (i / REAL_VIEWS, i % REAL_VIEWS);
        let episode = format!("{}#{r}", units[0].key);
        assert_eq!(v.episode_id, episode);
        assert_eq!(v.video_id, format!("{episode}/image_{k}"));
        assert_eq!(v.source_path, v.video_id);
        assert_eq!((v.source.as_str(), v.fps), ("rlds", Some(BRIDGE_FPS)));
        check_real_video(v, r, k);
        let extra = v.extra.as_ref().unwrap();
        assert_eq!(extra["encoding_format"], "jpeg");
        assert_eq!(extra["dataset"], "bridge_dataset");
        assert!(
            extra["file_path"]
                .as_str()
                .unwrap()
                .starts_with("/nfs/kun2/users/homer/datasets/bridge_data_all/numpy_256/bridge_data_v1/berkeley/toysink2_bww/"),
            "{extra}"
        );
    }
    // The frames really are camera images and image_3 really is padding: decoded here with the image crate,
    // frame 0 of image_0 is a lit 64×64 picture (features.json declares 64×64×3), every image_3 frame black.
    let first = match &loaded.videos[0].frames[0] {
        Frame::Encoded(b) => image::load_from_memory(b).unwrap().to_rgb8(),
        _ => unreachable!(),
    };
    assert_eq!(first.dimensions(), (64, 64));
    assert!(first.as_raw().iter().any(|&p| p > 32));
    for record in real_framed_records() {
        let e = avdc_ingest::rlds::example::Example::decode(&record[12..record.len() - 4]).unwrap();
        let Some(avdc_ingest::rlds::example::Feature::Bytes(pad)) =
            e.get("steps/observation/image_3")
        else {
            panic!("no image_3");
        };
        assert_eq!(pad.len(), REAL_STEPS);
        for f in pad {
            assert!(
                image::load_from_memory(f)
                    .unwrap()
                    .to_rgb8()
                    .iter()
                    .all(|&p| p <= 2)
            );
        }
    }

    // Notes: the val split is listed but absent, and every episode flags every view as padding.
    let notes: Vec<(&str, &str)> = loaded
        .warnings
        .iter()
        .map(|w| (w.path.as_str(), w.message.as_str()))
        .collect();
    assert_eq!(notes.len(), 2, "{notes:?}");
    assert_eq!(notes[0].0, "bridge_dataset/1.0.0/dataset_info.json");
    assert!(
        notes[0].1.starts_with(
            "split val is listed (1 shard, 12 episodes) but none of its files is here"
        ),
        "{notes:?}"
    );
    assert_eq!(notes[1].0, units[0].key);
    assert!(
        notes[1]
            .1
            .starts_with("12 of 12 episodes flag every view as padding"),
        "{notes:?}"
    );
}

/// The writer-made tests take their instructions, `file_path`s and episode ids from bridge-sample's
/// episodes.csv: those are the real records' (the same episodes, RLDS index 0..11 of the same shard).
#[test]
fn bridge_sample_csv_matches_the_real_records() {
    let (_, loaded) = load_all(&RldsReader::new(), &real_sample_root());
    let samples = sample_episodes(REAL.len());
    for (r, s) in samples.iter().enumerate() {
        let v = &loaded.videos[r * REAL_VIEWS];
        assert_eq!(v.task, s.instruction, "record {r}");
        let extra = v.extra.as_ref().unwrap();
        assert_eq!(extra["rlds_episode_id"], s.episode_id, "record {r}");
        assert_eq!(extra["file_path"], s.file_path.as_str(), "record {r}");
        assert_eq!(v.frames.len(), s.frames, "record {r}");
        // The raw trajectory's states are the record's (bridge-sample: "every state and action value" real).
        assert_eq!(v.states.as_ref().unwrap().len(), s.frames, "record {r}");
    }
}

/// The real records split into several shards per split, with both train and val present: every episode is
/// read once, from its shard, with the same content as in the original shard.
#[test]
fn real_records_in_several_shards_and_splits() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bridge_dataset/1.0.0");
    let train: Vec<Vec<usize>> = vec![vec![0, 1, 2], vec![3, 4, 5], vec![6, 7]];
    let val: Vec<Vec<usize>> = vec![vec![8, 9], vec![10, 11]];
    let shards = derived_folder(&dir, &[("train", train.clone()), ("val", val.clone())]);
    assert_eq!(shards.len(), 5);
    let (units, loaded) = load_all(&RldsReader::new(), tmp.path());
    assert!(loaded.rejects.is_empty(), "{:?}", loaded.rejects);
    let names: Vec<String> = units
        .iter()
        .map(|u| u.key.rsplit('/').next().unwrap().to_owned())
        .collect();
    assert_eq!(
        names,
        [
            "bridge_dataset-train.tfrecord-00000-of-00003",
            "bridge_dataset-train.tfrecord-00001-of-00003",
            "bridge_dataset-train.tfrecord-00002-of-00003",
            "bridge_dataset-val.tfrecord-00000-of-00002",
            "bridge_dataset-val.tfrecord-00001-of-00002",
        ]
    );
    let records: Vec<(usize, &Vec<usize>)> = train.iter().chain(&val).enumerate().collect();
    let mut i = 0;
    for (shard, recs) in records {
        for (j, &r) in recs.iter().enumerate() {
            for k in 0..REAL_VIEWS {
                let v = &loaded.videos[i];
                assert_eq!(v.video_id, format!("{}#{j}/image_{k}", units[shard].key));
                check_real_video(v, r, k);
                i += 1;
            }
        }
    }
    assert_eq!(i, loaded.videos.len());
    assert_eq!(loaded.videos.len(), REAL.len() * REAL_VIEWS);
    // Only the per-shard note on the has_image flags: no split or shard is missing.
    assert_eq!(loaded.warnings.len(), 5, "{:?}", loaded.warnings);
    assert!(
        loaded
            .warnings
            .iter()
            .all(|w| w.message.contains("flag every view as padding")),
        "{:?}",
        loaded.warnings
    );
}

/// Our writer against the real records: features.json flattens to the same schema, and the Example it writes
/// for a real episode's content equals the real record in every feature it writes (all but the language
/// embedding, which it fills with zeros); written and read back, the videos are the real ones.
#[test]
fn writer_output_equals_the_real_records() {
    use avdc_ingest::rlds::example::{Example, Feature};
    use avdc_ingest::rlds::features::FeaturesSpec;
    use avdc_ingest::rlds::writer::{BridgeEpisode, bridge_example, bridge_features_json};

    let real_spec = FeaturesSpec::read(&real_sample_dir().join("features.json")).unwrap();
    let ours = FeaturesSpec::from_json(
        &bridge_features_json(64, 64),
        std::path::Path::new("features.json"),
    )
    .unwrap();
    assert_eq!(ours, real_spec);

    let bytes = |e: &Example, k: &str| match e.get(k) {
        Some(Feature::Bytes(v)) => v.clone(),
        other => panic!("{k}: {other:?}"),
    };
    let floats = |e: &Example, k: &str| match e.get(k) {
        Some(Feature::Floats(v)) => v.clone(),
        other => panic!("{k}: {other:?}"),
    };
    let int = |e: &Example, k: &str| match e.get(k) {
        Some(Feature::Int64s(v)) if v.len() == 1 => v[0],
        other => panic!("{k}: {other:?}"),
    };
    let mut episodes = Vec::new();
    for (r, record) in real_framed_records().iter().enumerate() {
        let real = Example::decode(&record[12..record.len() - 4]).unwrap();
        let rows = |v: Vec<f32>| -> Vec<[f32; 7]> {
            v.chunks_exact(7).map(|c| c.try_into().unwrap()).collect()
        };
        let ep = BridgeEpisode {
            views: std::array::from_fn(|k| bytes(&real, &format!("steps/observation/image_{k}"))),
            has_image: std::array::from_fn(|k| {
                int(&real, &format!("episode_metadata/has_image_{k}")) != 0
            }),
            states: rows(floats(&real, "steps/observation/state")),
            actions: rows(floats(&real, "steps/action")),
            instruction: String::from_utf8(bytes(&real, "steps/language_instruction")[0].clone())
                .unwrap(),
            file_path: String::from_utf8(bytes(&real, "episode_metadata/file_path")[0].clone())
                .unwrap(),
            episode_id: int(&real, "episode_metadata/episode_id") as i32,
        };
        let mut written = bridge_example(r, &ep).unwrap();
        let keys = |e: &Example| e.features.keys().cloned().collect::<Vec<_>>();
        assert_eq!(keys(&written), keys(&real), "record {r}");
        // Features our writer cannot reproduce: the language embedding (it writes zeros), and the final-step
        // markers: octo's debug shard cut every episode to its first 10 steps (bridge-sample's README), so the
        // real is_last / is_terminal / reward are 0 at every step, where our writer marks step 9 final.
        let mut real = real;
        let last = |i: usize| i64::from(i + 1 == REAL_STEPS);
        for (key, real_value, ours) in [
            (
                "steps/is_last",
                Feature::Int64s(vec![0; REAL_STEPS]),
                Feature::Int64s((0..REAL_STEPS).map(last).collect()),
            ),
            (
                "steps/is_terminal",
                Feature::Int64s(vec![0; REAL_STEPS]),
                Feature::Int64s((0..REAL_STEPS).map(last).collect()),
            ),
            (
                "steps/reward",
                Feature::Floats(vec![0.0; REAL_STEPS]),
                Feature::Floats((0..REAL_STEPS).map(|i| last(i) as f32).collect()),
            ),
        ] {
            assert_eq!(
                real.features.remove(key),
                Some(real_value),
                "record {r}: {key}"
            );
            assert_eq!(
                written.features.remove(key),
                Some(ours),
                "record {r}: {key}"
            );
        }
        for e in [&mut written, &mut real] {
            e.features.remove("steps/language_embedding");
        }
        let differ: Vec<&String> = real
            .features
            .iter()
            .filter(|(k, v)| written.get(k) != Some(v))
            .map(|(k, _)| k)
            .collect();
        assert!(differ.is_empty(), "record {r}: {differ:?} differ");
        episodes.push(ep);
    }

    let tmp = tempfile::tempdir().unwrap();
    write_bridge_dataset(
        &tmp.path().join("bridge_dataset/1.0.0"),
        &[("train", &episodes)],
        12,
    )
    .unwrap();
    // (The flags are the real ones, all false: the writer takes the image size from the frames anyway.)
    assert_eq!(
        FeaturesSpec::read(&tmp.path().join("bridge_dataset/1.0.0/features.json")).unwrap(),
        real_spec
    );
    let (_, ours) = load_all(&RldsReader::new(), tmp.path());
    let (_, real) = load_all(&RldsReader::new(), &real_sample_root());
    assert!(ours.rejects.is_empty(), "{:?}", ours.rejects);
    assert_eq!(ours.videos.len(), REAL.len() * REAL_VIEWS);
    assert_eq!(ours.videos, real.videos);
}

/// End to end, as `avdc-ingest testdata/data/bridge-rlds-sample --out X` runs it: auto-detected as `rlds`, every
/// real view written as a 10-frame video, no rejects (exit code 0), the notes in the manifest, and the stored
/// rows equal to what the reader loads.
#[test]
fn real_bridge_sample_through_the_pipeline() {
    use avdc_ingest::pipeline::{IngestConfig, ingest};

    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let report = ingest(&IngestConfig::new(vec![real_sample_root()], out.clone())).unwrap();
    assert_eq!(report.formats[0].1, ["rlds"]);
    assert!(!report.has_rejects(), "{:?}", report.manifest.rejects);
    let m = &report.manifest;
    assert_eq!(
        (m.videos as usize, m.frames as usize),
        (
            REAL.len() * REAL_VIEWS,
            REAL.len() * REAL_VIEWS * REAL_STEPS
        )
    );
    assert!(
        m.warnings
            .iter()
            .any(|w| w.message.contains("split val is listed")),
        "{:?}",
        m.warnings
    );

    let (_, loaded) = load_all(&RldsReader::new(), &real_sample_root());
    let by_id: std::collections::HashMap<&str, &avdc_datasets::VideoRecord> = loaded
        .videos
        .iter()
        .map(|v| (v.video_id.as_str(), v))
        .collect();
    let ds = avdc_datasets::Dataset::open(&out).unwrap();
    assert_eq!(ds.len(), loaded.videos.len());
    for i in 0..ds.len() {
        let stored = ds.row(i).unwrap().to_record().unwrap();
        let src = by_id[stored.video_id.as_str()];
        assert_eq!(
            (
                &stored.task,
                &stored.camera,
                &stored.states,
                &stored.actions
            ),
            (&src.task, &src.camera, &src.states, &src.actions),
            "{}",
            stored.video_id
        );
        assert!(stored.frames == src.frames, "{} frames", stored.video_id);
    }
}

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
