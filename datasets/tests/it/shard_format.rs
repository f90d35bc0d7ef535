//! Round trips through the shard writer, the shard reader and the dataset view, on synthetic frames.

use std::path::Path;

use avdc_datasets::codec::{decode_rgb8, encode_png};
use avdc_datasets::manifest::Manifest;
use avdc_datasets::schema::{self, Codec};
use avdc_datasets::shard::{Dataset, ShardReader, ShardWriter, ShardWriterOptions};
use avdc_datasets::{Frame, ShardEntry, TextSource, VideoRecord};
use image::RgbImage;

fn pixels(seed: u32, w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x * 7 + seed) as u8,
            (y * 3 + seed * 11) as u8,
            ((x ^ y) + seed) as u8,
        ])
    })
}

fn record(i: u32, frames: usize, codec: Codec) -> VideoRecord {
    let frames = (0..frames)
        .map(|t| {
            let img = pixels(i * 31 + t as u32, 12, 8);
            match codec {
                Codec::Raw => Frame::Rgb8 {
                    width: 12,
                    height: 8,
                    data: img.into_raw(),
                },
                _ => Frame::Encoded(encode_png(&img).unwrap()),
            }
        })
        .collect();
    VideoRecord {
        video_id: format!("vid-{i}"),
        episode_id: format!("ep-{}", i / 2),
        source: "metaworld".into(),
        source_path: format!("metaworld_dataset/task/corner/{i:03}"),
        task: format!("task {}", i % 3),
        text_source: TextSource::FolderName,
        camera: if i.is_multiple_of(2) {
            "corner".into()
        } else {
            "corner2".into()
        },
        fps: if i.is_multiple_of(2) {
            Some(10.0)
        } else {
            None
        },
        frames,
        actions: i
            .is_multiple_of(2)
            .then(|| vec![vec![0.5, -1.0, i as f32, 2.0]; 3]),
        states: None,
        extra: (i == 1).then(|| serde_json::json!({"k": i})),
    }
}

fn write_dataset(dir: &Path, records: &[(VideoRecord, Codec)], target: u64) -> Vec<ShardEntry> {
    let mut w = ShardWriter::new(
        dir,
        ShardWriterOptions {
            target_bytes: target,
            ..Default::default()
        },
    );
    let mut shards = Vec::new();
    for (r, c) in records {
        shards.extend(w.write(std::slice::from_ref(r), *c).unwrap());
    }
    shards.extend(w.finish().unwrap());
    Manifest::new("test", "0", serde_json::json!({}), shards.clone())
        .write(dir)
        .unwrap();
    shards
}

#[test]
fn png_round_trip_is_byte_and_pixel_exact() {
    let dir = tempfile::tempdir().unwrap();
    let recs: Vec<_> = (0..5)
        .map(|i| (record(i, 3 + i as usize, Codec::Png), Codec::Png))
        .collect();
    let shards = write_dataset(dir.path(), &recs, 1 << 30);
    assert_eq!(shards.len(), 1);
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.len(), 5);
    for (i, (r, _)) in recs.iter().enumerate() {
        let m = ds.meta(i).unwrap();
        assert_eq!(
            (m.video_id.as_str(), m.task.as_str(), m.camera.as_str()),
            (r.video_id.as_str(), r.task.as_str(), r.camera.as_str())
        );
        assert_eq!(
            (m.num_frames as usize, m.width, m.height),
            (r.frames.len(), 12, 8)
        );
        assert_eq!(m.fps, r.fps);
        assert_eq!(m.has_actions, r.actions.is_some());
        let row = ds.row(i).unwrap();
        assert_eq!(
            row.to_record().unwrap(),
            *r,
            "row {i} differs after the round trip"
        );
        for (t, f) in r.frames.iter().enumerate() {
            let Frame::Encoded(bytes) = f else {
                unreachable!()
            };
            assert_eq!(&*ds.frame_bytes(i, t).unwrap(), bytes.as_slice());
            assert_eq!(ds.decode_frame(i, t).unwrap(), decode_rgb8(bytes).unwrap());
        }
        assert!(ds.frame_bytes(i, r.frames.len()).is_err());
    }
    assert!(ds.meta(5).is_err());
    assert!(ds.verify_checksums().is_empty());
    assert!(ds.verify_frames().is_empty());
}

#[test]
fn raw_shards_are_read_zero_copy() {
    let dir = tempfile::tempdir().unwrap();
    let recs: Vec<_> = (0..3)
        .map(|i| (record(i, 4, Codec::Raw), Codec::Raw))
        .collect();
    write_dataset(dir.path(), &recs, 1 << 30);
    let ds = Dataset::open(dir.path()).unwrap();
    let map = ds.shards()[0].mapped();
    let range = map.as_ptr() as usize..map.as_ptr() as usize + map.len();
    for i in 0..3 {
        let row = ds.row(i).unwrap();
        let f = row.frame(2).unwrap();
        assert!(
            range.contains(&(f.as_ptr() as usize)),
            "frame slice is a copy, not a view of the map"
        );
        assert_eq!(
            ds.decode_frame(i, 2).unwrap(),
            pixels(i as u32 * 31 + 2, 12, 8)
        );
    }
}

/// A record batch far larger than the writer's 256 KiB pieces (the sink hands big writes to the kernel in pieces
/// and asks for background flushes between them, `shard.rs`): the manifest's sha256 and size are the file's,
/// and every byte reads back.
#[test]
fn batches_larger_than_the_write_pieces_hash_and_read_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let big = |i: u32| {
        let mut r = record(i, 0, Codec::Raw);
        r.frames = (0..9)
            .map(|t| Frame::Rgb8 {
                width: 320,
                height: 240,
                data: pixels(i * 31 + t, 320, 240).into_raw(),
            })
            .collect();
        (r, Codec::Raw)
    };
    let recs = vec![big(0), (record(1, 3, Codec::Raw), Codec::Raw), big(2)];
    let shards = write_dataset(dir.path(), &recs, 1 << 30);
    assert_eq!(shards.len(), 1);
    let (sha, bytes) =
        avdc_datasets::shard::file_sha256(&dir.path().join(&shards[0].file)).unwrap();
    assert!(bytes > 4_000_000, "{bytes} bytes");
    assert_eq!(
        (sha.as_str(), bytes),
        (shards[0].sha256.as_str(), shards[0].bytes)
    );
    let ds = Dataset::open(dir.path()).unwrap();
    for (i, t) in [(0usize, 0u32), (0, 8), (2, 4), (2, 8)] {
        assert_eq!(
            ds.decode_frame(i, t as usize).unwrap(),
            pixels(i as u32 * 31 + t, 320, 240)
        );
    }
    assert_eq!(ds.decode_frame(1, 2).unwrap(), pixels(31 + 2, 12, 8));
}

#[test]
fn rolls_over_on_size_and_on_codec_and_indexes_globally() {
    let dir = tempfile::tempdir().unwrap();
    let mut recs: Vec<_> = (0..6)
        .map(|i| (record(i, 4, Codec::Png), Codec::Png))
        .collect();
    recs.push((record(6, 4, Codec::Raw), Codec::Raw));
    // A target smaller than one video: every video gets its own shard.
    let shards = write_dataset(dir.path(), &recs, 10);
    assert_eq!(shards.len(), 7);
    assert_eq!(
        shards
            .iter()
            .map(|s| s.first_global_index)
            .collect::<Vec<_>>(),
        (0..7).collect::<Vec<u64>>()
    );
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.locate(4).unwrap(), (4, 0));
    assert_eq!(ds.codec_of(6).unwrap(), Codec::Raw);
    assert_eq!(ds.meta(6).unwrap().video_id, "vid-6");

    // A large target: the codec change alone splits the PNG videos from the raw one.
    let dir2 = tempfile::tempdir().unwrap();
    let shards = write_dataset(dir2.path(), &recs, 1 << 30);
    assert_eq!(
        shards.iter().map(|s| s.rows).collect::<Vec<_>>(),
        vec![6, 1]
    );
    let ds = Dataset::open(dir2.path()).unwrap();
    assert_eq!(ds.locate(5).unwrap(), (0, 5));
    assert_eq!(ds.locate(6).unwrap(), (1, 0));
    let reader = ShardReader::open(&dir2.path().join(&shards[0].file)).unwrap();
    assert_eq!(reader.meta(3).unwrap(), *ds.meta(3).unwrap());
}

#[test]
fn unfinished_or_damaged_folders_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let recs: Vec<_> = (0..2)
        .map(|i| (record(i, 2, Codec::Png), Codec::Png))
        .collect();
    let shards = write_dataset(dir.path(), &recs, 1 << 30);
    let shard = dir.path().join(&shards[0].file);

    // No manifest: unfinished.
    std::fs::rename(dir.path().join("manifest.json"), dir.path().join("m.json")).unwrap();
    let err = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(err.contains("manifest.json"), "{err}");
    std::fs::rename(dir.path().join("m.json"), dir.path().join("manifest.json")).unwrap();

    // One flipped byte in a frame: same size, checksum differs.
    let mut bytes = std::fs::read(&shard).unwrap();
    let good = bytes.clone();
    let idat = bytes.windows(4).position(|w| w == b"IDAT").unwrap();
    bytes[idat + 8] ^= 0xFF;
    std::fs::write(&shard, &bytes).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let problems = ds.verify_checksums();
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].contains("shard-00000.arrow"), "{}", problems[0]);
    let frame_problems = ds.verify_frames();
    assert_eq!(frame_problems.len(), 1, "{frame_problems:?}");
    assert!(
        frame_problems[0].contains("vid-0") && frame_problems[0].contains("frame 0"),
        "{}",
        frame_problems[0]
    );

    // Truncated: the footer is gone, the reader names the file.
    std::fs::write(&shard, &good[..good.len() - 100]).unwrap();
    let err = ShardReader::open(&shard).unwrap_err().to_string();
    assert!(err.contains("shard-00000.arrow"), "{err}");
    assert!(Dataset::open(dir.path()).is_err());
}

/// `check_shards` hashes every shard against the manifest on several threads and records each result by size
/// and modification time: a second check takes all of them from the cache, a shard rewritten since (same size,
/// one byte flipped) is hashed again and named, a deleted one is named without hashing. `open_lenient` leaves a
/// shard that does not open out of the view and names it, instead of stopping at it.
#[test]
fn shard_checks_are_cached_by_size_and_mtime_and_lenient_open_names_each_bad_shard() {
    use avdc_datasets::integrity::check_shards;

    let dir = tempfile::tempdir().unwrap();
    let recs: Vec<_> = (0..4)
        .map(|i| (record(i, 2, Codec::Png), Codec::Png))
        .collect();
    let shards = write_dataset(dir.path(), &recs, 10);
    assert_eq!(shards.len(), 4);
    let m = Manifest::read(dir.path()).unwrap();
    let cache = dir.path().join("checks.json");

    let r = check_shards(dir.path(), &m, Some(&cache), 3);
    assert_eq!((r.hashed, r.cached, r.damaged.len()), (4, 0, 0), "{r:?}");
    let r = check_shards(dir.path(), &m, Some(&cache), 3);
    assert_eq!((r.hashed, r.cached, r.damaged.len()), (0, 4, 0), "{r:?}");

    let victim = dir.path().join(&shards[2].file);
    let mut bytes = std::fs::read(&victim).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xFF;
    std::thread::sleep(std::time::Duration::from_millis(20));
    std::fs::write(&victim, &bytes).unwrap();
    std::fs::remove_file(dir.path().join(&shards[3].file)).unwrap();
    let r = check_shards(dir.path(), &m, Some(&cache), 3);
    assert_eq!((r.hashed, r.cached), (1, 2), "{r:?}");
    assert_eq!(r.damaged.len(), 2, "{r:?}");
    assert!(r.damaged[0].path.ends_with(&shards[2].file), "{r:?}");
    assert!(r.damaged[0].what.contains("sha256"), "{r:?}");
    assert!(r.damaged[1].path.ends_with(&shards[3].file), "{r:?}");
    // Without the cache the same damage is found by hashing everything that is there.
    let r = check_shards(dir.path(), &m, None, 1);
    assert_eq!((r.hashed, r.cached, r.damaged.len()), (3, 0, 2), "{r:?}");

    // Shard 0 truncated, shard 3 missing: both named, the two others still open.
    let first = dir.path().join(&shards[0].file);
    let len = std::fs::metadata(&first).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&first)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    assert!(Dataset::open(dir.path()).is_err());
    let (ds, problems) = Dataset::open_lenient(dir.path()).unwrap();
    assert_eq!(problems.len(), 2, "{problems:?}");
    assert!(problems[0].contains(&shards[0].file), "{problems:?}");
    assert!(problems[1].contains(&shards[3].file), "{problems:?}");
    assert_eq!(ds.len(), 2);
    assert_eq!(ds.meta(0).unwrap().video_id, "vid-1");
    assert!(
        ds.location(1).contains(&shards[2].file),
        "{}",
        ds.location(1)
    );
}

#[test]
fn schema_fingerprint_is_stable_and_checked() {
    let png = schema::shard_schema(Codec::Png);
    let jpeg = schema::shard_schema(Codec::Jpeg { quality: 90 });
    assert_eq!(
        schema::schema_fingerprint(&png),
        schema::schema_fingerprint(&jpeg)
    );
    assert_eq!(
        schema::check_schema(&jpeg).unwrap(),
        Codec::Jpeg { quality: 90 }
    );
    let other = arrow_schema::Schema::new(vec![arrow_schema::Field::new(
        "video_id",
        arrow_schema::DataType::Utf8,
        false,
    )]);
    assert!(matches!(
        schema::check_schema(&other),
        Err(schema::SchemaError::Fingerprint { .. })
    ));
    // Frames not in the shard codec are refused by the conversion.
    let r = record(0, 1, Codec::Raw);
    assert!(schema::records_to_batch(&[r], Codec::Png).is_err());
}
