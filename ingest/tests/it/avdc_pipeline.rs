//! Library-level tests of the AVDC readers and of the pipeline's frame verification, codec choice and ingest.

use std::path::Path;

use avdc_datasets::codec::{decode_rgb8, encode_jpeg, encode_png};
use avdc_datasets::{Codec, Dataset, Frame, TextSource, VideoRecord};
use avdc_ingest::avdc_layout::numbered_pngs;
use avdc_ingest::ithor::IthorReader;
use avdc_ingest::metaworld::MetaworldReader;
use avdc_ingest::pipeline::{
    self, CodecChoice, FrameOptions, IngestConfig, IngestError, process_video,
};
use avdc_ingest::source::{SourceReader, Unit};
use image::RgbImage;

use crate::bridge_common;
use bridge_common::copy_tree;

use avdc_testdata::data as shared_data;

fn img(w: u32, h: u32, seed: u8) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8 ^ seed, y as u8, seed]))
}

fn video(frames: Vec<Frame>) -> VideoRecord {
    VideoRecord {
        video_id: "v".into(),
        episode_id: "e".into(),
        source: "frames".into(),
        source_path: "task/000".into(),
        task: "task".into(),
        text_source: TextSource::FolderName,
        camera: "c".into(),
        fps: None,
        frames,
        actions: None,
        states: None,
        extra: Some(serde_json::json!({"frame_files": ["a.jpg", "b.jpg", "c.jpg"]})),
    }
}

#[test]
fn jpeg_passthrough_keeps_bytes_and_bad_jpegs_are_rejected_by_file() {
    let jpegs: Vec<Vec<u8>> = (0..3)
        .map(|s| encode_jpeg(&img(32, 24, s * 40), 85).unwrap())
        .collect();
    let ok = process_video(
        video(jpegs.iter().cloned().map(Frame::Encoded).collect()),
        &FrameOptions::default(),
    )
    .unwrap();
    assert_eq!(ok.codec, Codec::Jpeg { quality: 0 });
    assert_eq!(
        ok.record.frames,
        jpegs
            .iter()
            .cloned()
            .map(Frame::Encoded)
            .collect::<Vec<_>>()
    );

    let mut truncated = jpegs.clone();
    let keep = truncated[1].len() / 3;
    truncated[1].truncate(keep);
    let err = process_video(
        video(truncated.into_iter().map(Frame::Encoded).collect()),
        &FrameOptions::default(),
    )
    .unwrap_err();
    assert_eq!(err.path, "task/000/b.jpg");

    let mut corrupt = jpegs.clone();
    let n = corrupt[2].len();
    corrupt[2][2..n - 2].fill(0x00);
    let err = process_video(
        video(corrupt.into_iter().map(Frame::Encoded).collect()),
        &FrameOptions::default(),
    )
    .unwrap_err();
    assert_eq!(err.path, "task/000/c.jpg", "{}", err.reason);
}

#[test]
fn codec_choice_and_transforms() {
    let png = encode_png(&img(40, 30, 1)).unwrap();
    let jpg = encode_jpeg(&img(40, 30, 2), 90).unwrap();
    // Mixed PNG + JPEG in one video: lossless PNG of the decoded pixels, with a warning.
    let mixed = process_video(
        video(vec![
            Frame::Encoded(png.clone()),
            Frame::Encoded(jpg.clone()),
        ]),
        &FrameOptions::default(),
    )
    .unwrap();
    assert_eq!(mixed.codec, Codec::Png);
    assert_eq!(mixed.warnings.len(), 1);
    let Frame::Encoded(second) = &mixed.record.frames[1] else {
        panic!("encoded")
    };
    assert_eq!(decode_rgb8(second).unwrap(), decode_rgb8(&jpg).unwrap());
    // Decoded sources default to PNG; raw keeps them as they are.
    let rgb = Frame::Rgb8 {
        width: 40,
        height: 30,
        data: img(40, 30, 3).into_raw(),
    };
    let p = process_video(video(vec![rgb.clone()]), &FrameOptions::default()).unwrap();
    assert_eq!(p.codec, Codec::Png);
    let raw = FrameOptions {
        codec: Some(CodecChoice::Raw),
        ..FrameOptions::default()
    };
    assert_eq!(
        process_video(video(vec![rgb.clone()]), &raw)
            .unwrap()
            .record
            .frames,
        vec![rgb]
    );
    // Center crop then resize.
    let opts = FrameOptions {
        center_crop: Some((20, 20)),
        resize: Some((8, 8)),
        codec: Some(CodecChoice::Raw),
        ..FrameOptions::default()
    };
    let out = process_video(video(vec![Frame::Encoded(png.clone())]), &opts).unwrap();
    let Frame::Rgb8 {
        width,
        height,
        data,
    } = &out.record.frames[0]
    else {
        panic!("raw")
    };
    assert_eq!((*width, *height, data.len()), (8, 8, 8 * 8 * 3));
    // A crop larger than the frame rejects the video.
    let too_big = FrameOptions {
        center_crop: Some((64, 64)),
        ..FrameOptions::default()
    };
    assert!(
        process_video(video(vec![Frame::Encoded(png)]), &too_big)
            .unwrap_err()
            .reason
            .contains("larger")
    );
}

#[test]
fn structural_rejects() {
    let opts = FrameOptions::default();
    assert!(
        process_video(video(vec![]), &opts)
            .unwrap_err()
            .reason
            .contains("empty trajectory")
    );
    let mut escaping = video(vec![Frame::Encoded(encode_png(&img(4, 4, 0)).unwrap())]);
    escaping.video_id = "../../outside".into();
    assert!(
        process_video(escaping, &opts)
            .unwrap_err()
            .reason
            .contains("escape")
    );
    let short = Frame::Rgb8 {
        width: 4,
        height: 4,
        data: vec![0; 10],
    };
    assert!(
        process_video(video(vec![short]), &opts)
            .unwrap_err()
            .reason
            .contains("bytes")
    );
    let huge = Frame::Rgb8 {
        width: 100_000,
        height: 2,
        data: vec![],
    };
    assert!(
        process_video(video(vec![huge]), &opts)
            .unwrap_err()
            .reason
            .contains("absurd")
    );
    let not_image = Frame::Encoded(b"GIF89a....".to_vec());
    assert!(
        process_video(video(vec![not_image]), &opts)
            .unwrap_err()
            .reason
            .contains("not a PNG or JPEG")
    );
}

#[test]
fn metaworld_reader_orders_numerically_and_reads_actions() {
    let root = shared_data("avdc-sample");
    let (units, rejects) = MetaworldReader.discover(&root);
    assert!(rejects.is_empty(), "{rejects:?}");
    assert_eq!(units.len(), 1);
    let loaded = MetaworldReader.load(&units[0]);
    assert!(loaded.rejects.is_empty(), "{:?}", loaded.rejects);
    let v = &loaded.videos[0];
    assert_eq!(
        (v.task.as_str(), v.camera.as_str(), v.frames.len()),
        ("assembly", "corner", 133)
    );
    let names = v.extra.as_ref().unwrap()["frame_files"].as_array().unwrap();
    assert_eq!(
        (names[99].as_str(), names[100].as_str(), names[132].as_str()),
        (Some("99.png"), Some("100.png"), Some("132.png"))
    );
    let Frame::Encoded(f100) = &v.frames[100] else {
        panic!("encoded")
    };
    assert_eq!(f100, &std::fs::read(units[0].path.join("100.png")).unwrap());
    assert_eq!(v.actions.as_ref().map(Vec::len), Some(132));

    let (units, _) = IthorReader.discover(&root);
    let v = &IthorReader.load(&units[0]).videos[0];
    assert_eq!(
        (v.task.as_str(), v.frames.len(), v.text_source),
        ("Bread", 23, TextSource::FolderName)
    );
}

#[test]
fn frame_files_without_numbers_are_skipped_with_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let png = encode_png(&img(4, 4, 0)).unwrap();
    for name in ["10.png", "9.png", "100.png", "cover.png", "notes.txt"] {
        std::fs::write(tmp.path().join(name), &png).unwrap();
    }
    let mut warnings = Vec::new();
    let files = numbered_pngs(tmp.path(), "k", &mut warnings).unwrap();
    assert_eq!(
        files.iter().map(|(n, _)| *n).collect::<Vec<_>>(),
        vec![9, 10, 100]
    );
    assert_eq!(warnings.len(), 1);
    assert!(warnings[0].path.ends_with("cover.png"));
}

#[test]
fn unreadable_and_empty_folders_are_rejects() {
    let tmp = tempfile::tempdir().unwrap();
    let gone = tmp.path().join("metaworld_dataset/t/corner/000");
    let unit = Unit {
        key: "metaworld_dataset/t/corner/000".into(),
        path: gone.clone(),
        root: tmp.path().to_path_buf(),
    };
    let loaded = MetaworldReader.load(&unit);
    assert!(loaded.videos.is_empty());
    assert!(
        loaded.rejects[0].reason.contains("unreadable folder"),
        "{:?}",
        loaded.rejects
    );
    std::fs::create_dir_all(&gone).unwrap();
    let loaded = MetaworldReader.load(&unit);
    assert!(
        loaded.rejects[0].reason.contains("empty trajectory"),
        "{:?}",
        loaded.rejects
    );
    // iTHOR: a sequence without frames/ is an empty trajectory found at discovery.
    std::fs::create_dir_all(tmp.path().join("thor_dataset/Apple/000")).unwrap();
    let (units, rejects) = IthorReader.discover(tmp.path());
    assert!(units.is_empty());
    assert_eq!(rejects[0].path, "thor_dataset/Apple/000");
}

#[test]
fn library_ingest_matches_the_source_and_refuses_bad_configs() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = IngestConfig::new(
        vec![shared_data("metaworld-avdc-dense")],
        tmp.path().join("ds"),
    );
    cfg.jobs = 2;
    let report = pipeline::ingest(&cfg).unwrap();
    assert_eq!((report.manifest.videos, report.manifest.frames), (11, 290));
    assert!(!report.has_rejects());
    let ds = Dataset::open(&tmp.path().join("ds")).unwrap();
    let tasks: Vec<&str> = ds.metas().iter().map(|m| m.task.as_str()).collect();
    assert_eq!(tasks[0], "assembly");
    assert!(tasks.contains(&"button press topdown"));
    assert!(
        ds.metas()
            .iter()
            .all(|m| m.has_actions && m.camera == "corner")
    );

    let mut bad = IngestConfig::new(
        vec![shared_data("metaworld-avdc-dense")],
        tmp.path().join("x"),
    );
    bad.frames.resize = Some((0, 10));
    assert!(matches!(pipeline::ingest(&bad), Err(IngestError::Usage(_))));
    // An unknown --format cannot be constructed: `Format` is an enum whose parse names the value and the choices.
    let e = "nope".parse::<avdc_ingest::registry::Format>().unwrap_err();
    assert!(
        e.to_string().contains("nope") && e.to_string().contains("metaworld"),
        "{e}"
    );
    let undetected = IngestConfig::new(vec![tmp.path().join("ds")], tmp.path().join("y"));
    assert!(matches!(
        pipeline::ingest(&undetected),
        Err(IngestError::Undetected(_))
    ));
}

/// The shard files of a finished or unfinished ingest, by name.
fn shard_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "arrow"))
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    v.sort();
    v
}

/// With several jobs the pool thread that parks the next unit writes it (`pipeline/work.rs`); an error while
/// writing (here the `AVDC_FAULT_STOP_AFTER_SHARDS` test hook and `--strict`) must stop every worker, surface as the run's error and
/// leave a folder that `--resume` completes to the bytes of an uninterrupted run.
#[test]
fn errors_while_writing_stop_every_job_count_the_same_way() {
    let tmp = tempfile::tempdir().unwrap();
    let input = shared_data("metaworld-avdc-dense");
    let cfg_for = |out: &str, jobs: usize| {
        let mut c = IngestConfig::new(vec![input.clone()], tmp.path().join(out));
        c.jobs = jobs;
        c.shard_bytes = 2 << 20;
        c
    };
    pipeline::ingest(&cfg_for("whole", 1)).unwrap();
    let whole = shard_files(&tmp.path().join("whole"));
    assert!(whole.len() > 4, "{} shards", whole.len());

    for jobs in [2, 3] {
        let name = format!("stopped{jobs}");
        let mut c = cfg_for(&name, jobs);
        c.stop_after_shards = Some(2);
        match pipeline::ingest(&c) {
            Err(IngestError::Stopped(2)) => {}
            other => panic!("--jobs {jobs}: {:?}", other.map(|r| r.manifest.frames)),
        }
        assert!(!tmp.path().join(&name).join("manifest.json").exists());
        assert_eq!(shard_files(&tmp.path().join(&name)), whole[..2].to_vec());
        let mut again = cfg_for(&name, jobs);
        again.resume = true;
        let report = pipeline::ingest(&again).unwrap();
        assert_eq!(report.resumed_shards, 2);
        assert!(
            shard_files(&tmp.path().join(&name)) == whole,
            "--jobs {jobs}: resumed bytes differ"
        );
    }

    // A corrupt frame in the middle of the input: --strict stops there with that file's name, whatever --jobs.
    let bad = tmp.path().join("bad-input");
    copy_tree(&input, &bad);
    let frame = bad.join("metaworld_dataset/button-press-topdown/corner/000/05.png");
    let bytes = std::fs::read(&frame).unwrap();
    std::fs::write(&frame, &bytes[..bytes.len() / 2]).unwrap();
    for jobs in [1, 2, 3] {
        let mut c = IngestConfig::new(vec![bad.clone()], tmp.path().join(format!("strict{jobs}")));
        c.jobs = jobs;
        c.strict = true;
        match pipeline::ingest(&c) {
            Err(IngestError::Strict(r)) => {
                assert!(
                    r.path.contains("button-press-topdown"),
                    "--jobs {jobs}: {r:?}"
                )
            }
            other => panic!("--jobs {jobs}: {:?}", other.map(|r| r.manifest.frames)),
        }
        assert!(
            !tmp.path()
                .join(format!("strict{jobs}/manifest.json"))
                .exists()
        );
    }
}

/// Many small units and more jobs than CPUs: the per-unit loops (one rayon broadcast job per pool thread,
/// `pipeline/work.rs`) run far ahead of the writer and block on the reorder window (`4 × jobs` units) between
/// units, while their frames are stolen across the pool. The bytes, the rejects and their order must be those of
/// one job, and the run must finish (a loop blocking on the window while holding a frame job would hang here).
#[test]
fn many_units_and_more_jobs_than_cpus_write_the_bytes_of_one_job() {
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("in");
    for u in 0..60u32 {
        let seq = input.join(format!(
            "metaworld_dataset/task-{}/corner/{:03}",
            u % 7,
            u / 7
        ));
        std::fs::create_dir_all(&seq).unwrap();
        for t in 0..(2 + u % 3) {
            let png = encode_png(&img(8 + u % 2, 6, (u * 5 + t) as u8)).unwrap();
            let png = if u == 23 && t == 1 {
                png[..png.len() / 2].to_vec() // one truncated frame: that video is a reject
            } else {
                png
            };
            std::fs::write(seq.join(format!("{t}.png")), png).unwrap();
        }
    }
    let run = |jobs: usize| {
        let out = tmp.path().join(format!("out{jobs}"));
        let mut c = IngestConfig::new(vec![input.clone()], out.clone());
        c.jobs = jobs;
        c.shard_bytes = 4096;
        let report = pipeline::ingest(&c).unwrap();
        let rejects: Vec<String> = report
            .manifest
            .rejects
            .iter()
            .map(|r| r.path.clone())
            .collect();
        (report.manifest.videos, rejects, shard_files(&out))
    };
    let one = run(1);
    assert_eq!(one.0, 59);
    assert_eq!(one.1.len(), 1, "{:?}", one.1);
    assert!(one.1[0].contains("task-2/corner/003"), "{:?}", one.1);
    assert!(one.2.len() > 5, "{} shards", one.2.len());
    for jobs in [3, 8] {
        let many = run(jobs);
        assert_eq!((many.0, &many.1), (one.0, &one.1), "--jobs {jobs}");
        assert!(many.2 == one.2, "--jobs {jobs}: shard bytes differ");
    }
}
