//! RLDS through the whole ingest pipeline (auto-detection, parallel load, shards, manifest): written with our
//! writer, ingested with `--jobs 1` and `--jobs 2`, and a corrupt record listed in the manifest's rejects.

use crate::rlds_common;

use avdc_ingest::pipeline::{IngestConfig, ingest};
use avdc_ingest::rlds::writer::write_bridge_dataset;
use rlds_common::{record_offsets, three_episodes};

#[test]
fn rlds_ingest_is_deterministic_and_lists_rejects() {
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("in");
    let episodes = three_episodes();
    let shards = write_bridge_dataset(
        &input.join("bridge_dataset/1.0.0"),
        &[("train", &episodes)],
        3,
    )
    .unwrap();

    let mut sums = Vec::new();
    for jobs in [1, 2] {
        let mut cfg = IngestConfig::new(vec![input.clone()], tmp.path().join(format!("out{jobs}")));
        cfg.jobs = jobs;
        let report = ingest(&cfg).unwrap();
        assert_eq!(report.formats[0].1, ["rlds"]);
        let m = &report.manifest;
        // 3 episodes × 2 real views × 10 frames; the padding views are not videos.
        assert_eq!((m.videos, m.frames), (6, 60));
        assert!(m.rejects.is_empty(), "{:?}", m.rejects);
        assert!(
            m.warnings
                .iter()
                .any(|w| w.message.contains("file_path folder")),
            "{:?}",
            m.warnings
        );
        sums.push(
            m.shards
                .iter()
                .map(|s| s.sha256.clone())
                .collect::<Vec<_>>(),
        );
    }
    assert_eq!(
        sums[0], sums[1],
        "--jobs 1 and --jobs 2 wrote different shards"
    );

    // What the shards hold is what the reader reads: the same frame bytes (passthrough), states and actions.
    let reader = avdc_ingest::rlds::RldsReader::new();
    let (units, _) = avdc_ingest::source::SourceReader::discover(&reader, &input);
    let mut loaded = std::collections::HashMap::new();
    for u in &units {
        for v in avdc_ingest::source::SourceReader::load(&reader, u).videos {
            loaded.insert(v.video_id.clone(), v);
        }
    }
    let ds = avdc_datasets::Dataset::open(&tmp.path().join("out1")).unwrap();
    assert_eq!(ds.len(), loaded.len());
    for i in 0..ds.len() {
        let stored = ds.row(i).unwrap().to_record().unwrap();
        let src = &loaded[&stored.video_id];
        assert!(stored.states.is_some() && stored.actions.is_some());
        assert_eq!(
            (&stored.task, &stored.states, &stored.actions),
            (&src.task, &src.states, &src.actions),
            "{}",
            stored.video_id
        );
        assert!(stored.frames == src.frames, "{} frames", stored.video_id);
    }

    // Corrupt record 1's payload: its two videos are rejects naming the record; the other four are kept.
    let mut bytes = std::fs::read(&shards[0]).unwrap();
    let o = record_offsets(&bytes)[1];
    bytes[o + 200] ^= 0x10;
    std::fs::write(&shards[0], bytes).unwrap();
    let report = ingest(&IngestConfig::new(vec![input], tmp.path().join("out_bad"))).unwrap();
    assert_eq!(report.manifest.videos, 4);
    assert!(report.has_rejects());
    let r = &report.manifest.rejects[0];
    assert!(
        r.path
            .ends_with("bridge_dataset-train.tfrecord-00000-of-00001#1"),
        "{r:?}"
    );
    assert!(r.reason.contains("data CRC mismatch"), "{r:?}");
}
