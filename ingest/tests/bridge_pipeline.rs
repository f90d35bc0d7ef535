//! End to end: the bridge-sample folder through the ingest pipeline (auto-detected `bridge_raw` + `bridge_numpy`).

mod bridge_common;

use avdc_ingest::pipeline::{IngestConfig, ingest};
use bridge_common::{rows, sample};

#[test]
fn bridge_sample_ingests_raw_and_numpy() {
    let tmp = tempfile::tempdir().unwrap();
    let mut shas = Vec::new();
    for jobs in [1, 2] {
        let out = tmp.path().join(format!("jobs{jobs}"));
        let mut cfg = IngestConfig::new(vec![sample()], out.clone());
        cfg.jobs = jobs;
        let report = ingest(&cfg).unwrap();
        let formats = &report.formats[0].1;
        assert!(
            formats.contains(&"bridge_raw".to_string())
                && formats.contains(&"bridge_numpy".to_string()),
            "{formats:?}"
        );
        let m = &report.manifest;
        assert!(m.rejects.is_empty(), "{:?}", m.rejects);
        let rows = rows();
        // raw: every trajectory x 3 views, all frames; numpy: every trajectory x 3 views, its transitions.
        let raw_videos: usize = rows.iter().map(|r| r.n_views).sum();
        let raw_frames: usize = rows.iter().map(|r| r.n_views * r.n_frames).sum();
        let np_frames: usize = rows.iter().map(|r| r.n_views * r.numpy_transitions).sum();
        assert_eq!(m.videos as usize, 2 * raw_videos);
        assert_eq!(m.frames as usize, raw_frames + np_frames);
        assert_eq!((raw_videos, raw_frames + np_frames), (45, 450 + 393));
        shas.push(
            m.shards
                .iter()
                .map(|s| format!("{s:?}"))
                .collect::<Vec<_>>(),
        );
    }
    assert_eq!(shas[0], shas[1], "identical output for --jobs 1 and 2");
}
