//! End to end: the bridge-sample folder through the ingest pipeline (auto-detected `bridge_raw` + `bridge_numpy`).

use crate::bridge_common;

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

    // --format picks one reader where detection would take both.
    for (format, videos, frames) in [("bridge_raw", 45, 450), ("bridge_numpy", 45, 393)] {
        let mut cfg = IngestConfig::new(vec![sample()], tmp.path().join(format));
        cfg.format = Some(format.parse().unwrap());
        let report = ingest(&cfg).unwrap();
        assert_eq!(report.formats[0].1, [format]);
        assert_eq!(
            (report.manifest.videos, report.manifest.frames),
            (videos, frames),
            "{format}"
        );
    }
}

/// What the shards hold is what the readers read: every stored video of bridge-sample, looked up by `video_id`
/// among the videos that `bridge_raw` and `bridge_numpy` load, has the same task, camera, states and actions;
/// raw frames are the source JPEG files' bytes (passthrough) and numpy frames, lossless pixel arrays of the
/// `.npy` files, decode from the stored PNGs to exactly the arrays' pixels.
#[test]
fn stored_frames_states_and_actions_are_the_readers_exactly() {
    use std::collections::HashMap;

    use avdc_datasets::{Dataset, Frame, VideoRecord};
    use avdc_ingest::bridge_numpy::BridgeNumpyReader;
    use avdc_ingest::bridge_raw::BridgeRawReader;
    use avdc_ingest::source::SourceReader;

    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    ingest(&IngestConfig::new(vec![sample()], out.clone())).unwrap();
    let mut loaded: HashMap<String, VideoRecord> = HashMap::new();
    let readers: [&dyn SourceReader; 2] = [&BridgeRawReader, &BridgeNumpyReader];
    for reader in readers {
        for l in bridge_common::load_all(reader, &sample()).1 {
            loaded.extend(l.videos.into_iter().map(|v| (v.video_id.clone(), v)));
        }
    }
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.len(), loaded.len());
    let (mut jpeg_frames, mut pixel_frames) = (0, 0);
    for i in 0..ds.len() {
        let row = ds.row(i).unwrap();
        let stored = row.to_record().unwrap();
        let src = &loaded[&stored.video_id];
        assert_eq!(
            (&stored.task, &stored.camera, &stored.source_path),
            (&src.task, &src.camera, &src.source_path),
            "{}",
            stored.video_id
        );
        assert_eq!(stored.actions, src.actions, "{} actions", stored.video_id);
        assert_eq!(stored.states, src.states, "{} states", stored.video_id);
        assert_eq!(stored.frames.len(), src.frames.len(), "{}", stored.video_id);
        for (t, f) in src.frames.iter().enumerate() {
            match f {
                Frame::Encoded(bytes) => {
                    assert_eq!(
                        row.frame(t).unwrap(),
                        &bytes[..],
                        "{} frame {t}",
                        stored.video_id
                    );
                    jpeg_frames += 1;
                }
                Frame::Rgb8 {
                    width,
                    height,
                    data,
                } => {
                    let img = ds.decode_frame(i, t).unwrap();
                    assert_eq!(img.dimensions(), (*width, *height));
                    assert!(
                        img.as_raw() == data,
                        "{} frame {t} pixels differ",
                        stored.video_id
                    );
                    pixel_frames += 1;
                }
            }
        }
    }
    // Both kinds were compared: 450 raw JPEG frames and 393 numpy frames (bridge-sample's episodes.csv).
    assert_eq!((jpeg_frames, pixel_frames), (450, 393));
    assert!(
        loaded
            .values()
            .all(|v| v.actions.is_some() && v.states.is_some())
    );
}
