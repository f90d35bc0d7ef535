//! End-to-end: `avdc-ingest` and `avdc-data` on the real sample data, run as binaries in temporary folders.

use crate::ingest_support;

use std::path::Path;

use avdc_datasets::Dataset;
use avdc_datasets::codec::decode_rgb8;
use ingest_support::*;

#[test]
fn avdc_sample_counts_texts_numeric_order_and_actions() {
    let input = shared_data("avdc-sample");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    let r = ingest(&input, &out, &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let videos = list(&out);
    assert_eq!(videos.len(), 2);
    let mw = &videos[0];
    assert_eq!(
        (
            mw["task"].as_str(),
            mw["camera"].as_str(),
            mw["frames"].as_u64()
        ),
        (Some("assembly"), Some("corner"), Some(133))
    );
    assert_eq!(
        (mw["width"].as_u64(), mw["height"].as_u64()),
        (Some(320), Some(240))
    );
    let thor = &videos[1];
    assert_eq!(
        (
            thor["task"].as_str(),
            thor["frames"].as_u64(),
            thor["width"].as_u64()
        ),
        (Some("Bread"), Some(23), Some(64))
    );

    // Export gives the frames in numeric order: file t is the source's `t.png` (`%02d`), byte for byte.
    let export = tmp.path().join("export");
    let r = run(
        DATA,
        &[&"export", &out, &"--video", &"0", &"--out", &export],
        &[],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    let src = input.join("metaworld/metaworld_dataset/assembly/corner/000");
    for t in 0..133 {
        let exported = std::fs::read(export.join(format!("{t:05}.png"))).unwrap();
        let source = std::fs::read(src.join(format!("{t:02}.png"))).unwrap();
        assert!(exported == source, "exported frame {t} is not {t:02}.png");
    }
    assert!(!export.join("00133.png").exists());

    // Actions: list 0 of action.pkl, 132 steps of 4 values, as the pickle reader gives them.
    let ds = Dataset::open(&out).unwrap();
    let actions = ds
        .row(0)
        .unwrap()
        .actions()
        .unwrap()
        .expect("assembly has actions");
    let expected = avdc_pickle::load_action_lists(src.join("action.pkl"))
        .unwrap()
        .remove(0);
    assert_eq!(actions.len(), 132);
    assert_eq!(actions, expected);
    assert!(ds.row(1).unwrap().actions().unwrap().is_none());

    let stats: serde_json::Value =
        serde_json::from_str(&run(DATA, &[&"stats", &out, &"--json"], &[]).stdout).unwrap();
    assert_eq!(
        (
            stats["videos"].as_u64(),
            stats["episodes"].as_u64(),
            stats["frames"].as_u64()
        ),
        (Some(2), Some(2), Some(156))
    );
    assert_eq!(
        stats["tasks"],
        serde_json::json!({"Bread": 1, "assembly": 1})
    );
    let r = run(DATA, &[&"verify", &out], &[]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
}

#[test]
fn metaworld_avdc_is_pixel_exact_and_counted() {
    let input = shared_data("metaworld-avdc");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    let r = ingest(&input, &out, &["--jobs", "2"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let stats: serde_json::Value =
        serde_json::from_str(&run(DATA, &[&"stats", &out, &"--json"], &[]).stdout).unwrap();
    // Expected counts from the fixture's own episodes.csv (one row per video): an episode is one (task, seed),
    // the task text is the folder name with '-' -> ' ' (AVDC's convention).
    let rows = csv_rows(&input.join("episodes.csv"));
    let count = |key: &dyn Fn(&std::collections::BTreeMap<String, String>) -> String| {
        let mut m = std::collections::BTreeMap::<String, usize>::new();
        for r in &rows {
            *m.entry(key(r)).or_default() += 1;
        }
        m
    };
    let episodes = count(&|r| format!("{}/{}", r["task"], r["seed"]));
    let frames: usize = rows
        .iter()
        .map(|r| r["frames"].parse::<usize>().unwrap())
        .sum();
    assert_eq!(stats["videos"], rows.len());
    assert_eq!(stats["episodes"], episodes.len());
    assert_eq!(stats["frames"], frames);
    assert_eq!(
        stats["tasks"],
        serde_json::json!(count(&|r| r["task"].replace('-', " ")))
    );
    assert_eq!(
        stats["cameras"],
        serde_json::json!(count(&|r| r["camera"].clone()))
    );
    // An unknown loader preset for `avdc-data bench` is a usage error (exit 2) naming the flag and the choices.
    let bad = run(
        DATA,
        &[&"bench", &"--dataset", &out, &"--preset", &"bridg"],
        &[],
    );
    assert_eq!(bad.code, 2, "{}", bad.stderr);
    assert!(
        bad.stderr.contains("--preset") && bad.stderr.contains("metaworld, bridge"),
        "{}",
        bad.stderr
    );
    // stats.json written by ingest agrees with what `avdc-data stats` prints.
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("stats.json")).unwrap()).unwrap();
    for k in [
        "videos",
        "episodes",
        "frames",
        "tasks",
        "cameras",
        "resolutions",
    ] {
        assert_eq!(written[k], stats[k], "stats.json `{k}`");
    }
    // Every frame decodes to exactly the source PNG's pixels.
    let ds = Dataset::open(&out).unwrap();
    for i in 0..ds.len() {
        let m = ds.meta(i).unwrap();
        let dir = input.join(&m.source_path);
        for t in 0..m.num_frames as usize {
            let src =
                decode_rgb8(&std::fs::read(dir.join(format!("{t:02}.png"))).unwrap()).unwrap();
            assert!(
                ds.decode_frame(i, t).unwrap() == src,
                "video {} frame {t} differs",
                m.video_id
            );
        }
    }
}

#[test]
fn output_bytes_do_not_depend_on_jobs() {
    let input = shared_data("metaworld-avdc-dense");
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("j1"), tmp.path().join("j2"));
    // A small shard size makes several shards, so the order across shards is exercised too.
    assert_eq!(
        ingest(&input, &a, &["--jobs", "1", "--shard-size", "2M"]).code,
        0
    );
    assert_eq!(
        ingest(&input, &b, &["--jobs", "2", "--shard-size", "2M"]).code,
        0
    );
    let (fa, fb) = (files(&a), files(&b));
    assert!(
        fa.keys().filter(|k| k.ends_with(".arrow")).count() > 1,
        "{:?}",
        fa.keys()
    );
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(v == &fb[k], "{k} differs between --jobs 1 and --jobs 2");
    }
    let stats: serde_json::Value = serde_json::from_slice(&fa["stats.json"]).unwrap();
    assert_eq!(
        (stats["videos"].as_u64(), stats["frames"].as_u64()),
        (Some(11), Some(290))
    );
}

#[test]
fn raw_codec_and_geometry_options() {
    let input = shared_data("avdc-sample");
    let tmp = tempfile::tempdir().unwrap();
    // raw: zero-decode frames, pixel-exact with the lossless source.
    let raw = tmp.path().join("raw");
    assert_eq!(ingest(&input, &raw, &["--codec", "raw"]).code, 0);
    let ds = Dataset::open(&raw).unwrap();
    assert_eq!(ds.codec_of(1).unwrap(), avdc_datasets::Codec::Raw);
    let src = input.join("thor/thor_dataset/Bread/000/frames");
    for t in 0..23 {
        let expected =
            decode_rgb8(&std::fs::read(src.join(format!("{t:02}.png"))).unwrap()).unwrap();
        assert!(ds.decode_frame(1, t).unwrap() == expected, "raw frame {t}");
        assert_eq!(ds.frame_bytes(1, t).unwrap().len(), 64 * 64 * 3);
    }
    // AVDC's Meta-World preprocessing: center crop then resize.
    // (The 64x64 iTHOR frames are smaller than the crop and would be rejected: Meta-World only.)
    let small = tmp.path().join("small");
    assert_eq!(
        ingest(
            &input.join("metaworld"),
            &small,
            &[
                "--center-crop",
                "160x160",
                "--resize",
                "128x128",
                "--codec",
                "jpeg"
            ]
        )
        .code,
        0
    );
    let v = list(&small);
    assert!(
        v.iter().all(|x| x["width"] == 128 && x["height"] == 128),
        "{v:?}"
    );
    let ds = Dataset::open(&small).unwrap();
    assert_eq!(
        ds.codec_of(0).unwrap(),
        avdc_datasets::Codec::Jpeg { quality: 90 }
    );
    assert_eq!(ds.decode_frame(0, 132).unwrap().dimensions(), (128, 128));
    let r = run(DATA, &[&"verify", &small], &[]);
    assert_eq!(r.code, 0, "{}", r.stdout);
}

fn records(dir: &Path) -> Vec<avdc_datasets::VideoRecord> {
    let ds = Dataset::open(dir).unwrap();
    (0..ds.len())
        .map(|i| ds.row(i).unwrap().to_record().unwrap())
        .collect()
}

#[test]
fn shard_of_parts_merge_into_the_whole() {
    let input = shared_data("metaworld-avdc");
    let tmp = tempfile::tempdir().unwrap();
    let whole = tmp.path().join("whole");
    assert_eq!(ingest(&input, &whole, &[]).code, 0);
    let mut parts = Vec::new();
    for i in 0..3 {
        let p = tmp.path().join(format!("part{i}"));
        let r = if i == 1 {
            // Part 1 comes from the SLURM array variables instead of the flag.
            run(
                INGEST,
                &[&input, &"--out", &p, &"-q"],
                &[
                    ("SLURM_ARRAY_TASK_ID", "1"),
                    ("SLURM_ARRAY_TASK_COUNT", "3"),
                ],
            )
        } else {
            ingest(&input, &p, &["--shard-of", &format!("{i}/3")])
        };
        assert_eq!(r.code, 0, "{}", r.stderr);
        parts.push(p);
    }
    // The parts share the fixture's videos (one per episodes.csv row) out evenly.
    let sizes: Vec<usize> = parts.iter().map(|p| list(p).len()).collect();
    let videos = csv_rows(&input.join("episodes.csv")).len();
    assert_eq!(sizes.iter().sum::<usize>(), videos, "{sizes:?}");
    assert!(
        sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1,
        "{sizes:?}"
    );
    // Parts given out of order are put back in part order.
    let merged = tmp.path().join("merged");
    let r = run(
        DATA,
        &[&"merge", &parts[2], &parts[0], &parts[1], &"--out", &merged],
        &[],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(list(&merged), list(&whole));
    assert!(
        records(&merged) == records(&whole),
        "merged rows differ from the single run"
    );
    assert_eq!(run(DATA, &[&"verify", &merged], &[]).code, 0);
    // A part missing: refused.
    let r = run(
        DATA,
        &[
            &"merge",
            &parts[0],
            &parts[2],
            &"--out",
            &tmp.path().join("m2"),
        ],
        &[],
    );
    assert_eq!(r.code, 1);
    assert!(r.stderr.contains("part 1/3 is missing"), "{}", r.stderr);
}

#[test]
fn resume_after_interruption_gives_the_same_bytes() {
    let input = shared_data("metaworld-avdc");
    let tmp = tempfile::tempdir().unwrap();
    let full = tmp.path().join("full");
    assert_eq!(ingest(&input, &full, &["--shard-size", "1M"]).code, 0);
    // Interrupt after half of the shards the whole run writes.
    let shards = files(&full)
        .keys()
        .filter(|k| k.ends_with(".arrow"))
        .count();
    assert!(shards >= 2, "{shards} shards: too few to interrupt between");
    let stop = (shards / 2).to_string();
    let part = tmp.path().join("part");
    // The test hook of avdc-ingest's `fault-injection` feature (on in test builds: the root's dev-dependencies).
    let r = run(
        INGEST,
        &[&input, &"--out", &part, &"-q", &"--shard-size", &"1M"],
        &[("AVDC_FAULT_STOP_AFTER_SHARDS", &stop)],
    );
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(
        r.stderr.contains(&format!("stopped after {stop} shards")),
        "the hook must have stopped the run: {}",
        r.stderr
    );
    assert!(!part.join("manifest.json").exists());
    assert!(part.join("progress.json").exists());
    assert!(
        Dataset::open(&part).is_err(),
        "an unfinished folder must not open"
    );
    // A half-written shard left by a kill: never taken for a shard, removed by --resume.
    std::fs::write(
        part.join(format!("shard-{stop:0>5}.arrow.tmp")),
        b"ARROW1 half",
    )
    .unwrap();
    // Without --resume the folder is refused.
    assert_eq!(ingest(&input, &part, &["--shard-size", "1M"]).code, 1);
    // A different configuration is refused.
    assert_eq!(
        ingest(&input, &part, &["--shard-size", "3M", "--resume"]).code,
        1
    );
    let r = ingest(
        &input,
        &part,
        &["--shard-size", "1M", "--resume", "--jobs", "2"],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    let (a, b) = (files(&full), files(&part));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(v == &b[k], "{k} differs after resume");
    }
}

#[test]
fn kill_9_never_leaves_a_shard_a_reader_would_take() {
    let input = shared_data("metaworld-avdc");
    let tmp = tempfile::tempdir().unwrap();
    let full = tmp.path().join("full");
    assert_eq!(
        ingest(&input, &full, &["--shard-size", "1M", "--jobs", "1"]).code,
        0
    );
    for delay_ms in [30u64, 120, 300] {
        let out = tmp.path().join(format!("killed{delay_ms}"));
        let mut child = std::process::Command::new(INGEST)
            .args([
                input.as_os_str(),
                "--out".as_ref(),
                out.as_os_str(),
                "-q".as_ref(),
                "--shard-size".as_ref(),
                "1M".as_ref(),
                "--jobs".as_ref(),
                "1".as_ref(),
            ])
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        if !out.exists() {
            // Killed before the folder was made: nothing to check but that a resume starts from scratch.
            let r = ingest(
                &input,
                &out,
                &["--shard-size", "1M", "--jobs", "1", "--resume"],
            );
            assert_eq!(r.code, 0, "{}", r.stderr);
        }
        // Whatever moment the kill hit: either the dataset is complete and verifies, or it has no manifest and
        // every file under a shard name is a complete shard listed (with its sha256) in progress.json.
        if out.join("manifest.json").exists() {
            assert_eq!(run(DATA, &[&"verify", &out], &[]).code, 0);
        } else {
            assert!(Dataset::open(&out).is_err());
            let progress: serde_json::Value = std::fs::read(out.join("progress.json"))
                .map(|b| serde_json::from_slice(&b).unwrap())
                .unwrap_or(serde_json::json!({"shards": []}));
            let listed: Vec<(String, String)> = progress["shards"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| {
                    (
                        s["entry"]["file"].as_str().unwrap().to_string(),
                        s["entry"]["sha256"].as_str().unwrap().to_string(),
                    )
                })
                .collect();
            for (name, _) in files(&out).iter().filter(|(n, _)| n.ends_with(".arrow")) {
                assert!(
                    avdc_datasets::ShardReader::open(&out.join(name)).is_ok(),
                    "{name} is not a complete shard"
                );
                let (sha, _) = avdc_datasets::shard::file_sha256(&out.join(name)).unwrap();
                // A shard renamed just before the kill may not be in progress.json yet; --resume redoes it.
                if let Some((_, listed_sha)) = listed.iter().find(|(n, _)| n == name) {
                    assert_eq!(&sha, listed_sha, "{name}");
                }
            }
            let r = ingest(
                &input,
                &out,
                &["--shard-size", "1M", "--jobs", "1", "--resume"],
            );
            assert_eq!(r.code, 0, "{}", r.stderr);
        }
        let (a, b) = (files(&full), files(&out));
        for (k, v) in &a {
            assert!(
                b.get(k) == Some(v),
                "{k} differs after kill at {delay_ms} ms and resume"
            );
        }
    }
}

/// The dataset folder a user gets, as a user reads it: progress lines on stderr when it is not a terminal, the
/// manifest (tool version, resolved config, every shard's rows, bytes and sha256 as the files have them), the
/// README.md card's tables, and the text (non-JSON) forms of `avdc-data list` and `stats`.
#[test]
fn dataset_folder_manifest_card_progress_and_text_views() {
    use sha2::{Digest, Sha256};

    let input = shared_data("metaworld-avdc-dense");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    // No -q, stderr a pipe: plain progress lines, the last one with the totals.
    let r = run(INGEST, &[&input, &"--out", &out], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stderr
            .contains("avdc-ingest: 11/11 units, 11 videos, 290 frames, 0 rejected"),
        "{}",
        r.stderr
    );

    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["tool"], "avdc-ingest");
    assert_eq!(m["tool_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(
        (m["videos"].as_u64(), m["frames"].as_u64()),
        (Some(11), Some(290))
    );
    let cfg = &m["config"];
    assert_eq!(
        cfg["inputs"][0]["formats"],
        serde_json::json!(["metaworld"])
    );
    assert_eq!(cfg["shard_bytes"], 256u64 << 20);
    assert!(cfg["frames"]["codec"].is_null() && cfg["frames"]["resize"].is_null());
    let shards = m["shards"].as_array().unwrap();
    let mut rows = 0;
    for s in shards {
        let file = out.join(s["file"].as_str().unwrap());
        let bytes = std::fs::read(&file).unwrap();
        assert_eq!(s["bytes"].as_u64(), Some(bytes.len() as u64), "{s}");
        assert_eq!(
            s["sha256"].as_str().unwrap(),
            hex::encode(Sha256::digest(&bytes)),
            "{s}"
        );
        let reader = avdc_datasets::shard::ShardReader::open(&file).unwrap();
        assert_eq!(s["rows"].as_u64(), Some(reader.len() as u64), "{s}");
        rows += reader.len();
    }
    assert_eq!(rows, 11);

    let card = std::fs::read_to_string(out.join("README.md")).unwrap();
    for line in [
        "- videos: 11",
        "- frames: 290 (per video 10..35)",
        "| button press topdown | 1 |",
        "| metaworld | 11 |",
        "| corner | 11 |",
        "| 320x240 | 11 |",
        "| png | 290 |",
    ] {
        assert!(card.contains(line), "card lacks `{line}`:\n{card}");
    }

    let list = run(DATA, &[&"list", &out], &[]);
    assert_eq!(list.code, 0, "{}", list.stderr);
    let lines: Vec<&str> = list.stdout.lines().collect();
    assert_eq!(lines.len(), 12, "{}", list.stdout);
    assert!(
        lines[0].starts_with("index\tvideo_id\ttask\tframes"),
        "{}",
        lines[0]
    );
    assert_eq!(
        lines[1].split('\t').collect::<Vec<_>>(),
        [
            "0",
            "metaworld_dataset/assembly/corner/000",
            "assembly",
            "35",
            "320",
            "240",
            "corner",
            "metaworld_dataset/assembly/corner/000"
        ]
    );
    let stats = run(DATA, &[&"stats", &out], &[]);
    assert_eq!(stats.code, 0, "{}", stats.stderr);
    for want in [
        "videos       11",
        "frames       290",
        "  1  door open",
        "  11  320x240",
    ] {
        assert!(
            stats.stdout.contains(want),
            "stats lacks `{want}`:\n{}",
            stats.stdout
        );
    }
}

/// `avdc-data verify` finds both kinds of damage and exits 4 naming them: a changed byte (the shard's sha256 no
/// longer matches the manifest) and, with the manifest's checksum made to match, a frame that no longer decodes.
#[test]
fn verify_names_a_damaged_shard_and_an_undecodable_frame() {
    use sha2::{Digest, Sha256};

    let input = shared_data("metaworld-avdc-dense");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    assert_eq!(ingest(&input, &out, &[]).code, 0);
    assert_eq!(run(DATA, &[&"verify", &out], &[]).code, 0);

    // Where frame 5 of video 3 lies in the shard file.
    let (file, start, len) = {
        let ds = Dataset::open(&out).unwrap();
        let map = ds.shards()[0].mapped().as_ptr() as usize;
        let f = ds.row(3).unwrap().frame(5).unwrap().to_vec();
        let at = ds.row(3).unwrap().frame(5).unwrap().as_ptr() as usize - map;
        (out.join(&ds.manifest().shards[0].file), at, f.len())
    };
    let mut bytes = std::fs::read(&file).unwrap();
    // Zero the middle of the frame's compressed data (its PNG header and trailer stay).
    bytes[start + 200..start + len - 200].fill(0);
    std::fs::write(&file, &bytes).unwrap();

    let r = run(DATA, &[&"verify", &out], &[]);
    assert_eq!(r.code, 4, "{}{}", r.stdout, r.stderr);
    assert!(
        r.stdout.contains("shard-00000.arrow") && r.stdout.contains("manifest says"),
        "{}",
        r.stdout
    );

    let mpath = out.join("manifest.json");
    let mut m: serde_json::Value = serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
    m["shards"][0]["sha256"] = hex::encode(Sha256::digest(&bytes)).into();
    std::fs::write(&mpath, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
    let r = run(DATA, &[&"verify", &out], &[]);
    assert_eq!(r.code, 4, "{}{}", r.stdout, r.stderr);
    assert!(!r.stdout.contains("manifest says"), "{}", r.stdout);
    assert!(
        r.stdout.contains(
            "shard-00000.arrow row 3: video 3 (`metaworld_dataset/button-press/corner/000`) frame 5:"
        ),
        "{}",
        r.stdout
    );
    assert!(r.stdout.contains("1 problem in"), "{}", r.stdout);
}

/// `--format` and `--codec` take one of a fixed set of values: `-h` and `--help` list the choices (the readers
/// with what each looks for), another value is a usage error (exit 2) naming the flag and the choices before
/// anything is written, and the spellings the README uses (and `jpg`, any case, for the codec) are accepted.
#[test]
fn choice_flags_list_their_values_and_refuse_others_as_usage_errors() {
    use avdc::ingest_cmd::{IngestArgs, config};
    use avdc_ingest::pipeline::CodecChoice;
    use avdc_ingest::registry::{Format, names};
    use clap::Parser;

    let short = run(INGEST, &[&"-h"], &[]);
    assert_eq!(short.code, 0, "{}", short.stderr);
    for choices in [names().join(", "), "png, jpeg, raw".into()] {
        let listed = format!("[possible values: {choices}]");
        assert!(
            short.stdout.contains(&listed),
            "-h lacks {listed}:\n{}",
            short.stdout
        );
    }
    // --help: a line per choice; a reader's says what it looks for.
    let long = run(INGEST, &[&"--help"], &[]);
    assert_eq!(long.code, 0, "{}", long.stderr);
    let lines: Vec<&str> = long.stdout.lines().map(str::trim).collect();
    for name in names().into_iter().chain(["png", "jpeg", "raw"]) {
        assert!(
            lines.iter().any(|l| l.starts_with(&format!("- {name}"))),
            "--help lacks the choice `{name}`:\n{}",
            long.stdout
        );
    }
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("- bridge_raw") && l.contains("Bridge raw trajectories")),
        "--help says what each reader looks for:\n{}",
        long.stdout
    );

    let input = shared_data("metaworld-avdc-dense");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    for (flag, bad, choice) in [
        ("--format", "nope", "bridge_numpy"),
        ("--codec", "webp", "jpeg"),
    ] {
        let r = ingest(&input, &out, &[flag, bad]);
        assert_eq!(r.code, 2, "{flag} {bad}: {}", r.stderr);
        assert!(
            r.stderr.contains(flag) && r.stderr.contains(bad) && r.stderr.contains(choice),
            "{flag} {bad}: {}",
            r.stderr
        );
        assert!(!out.exists(), "{flag} {bad}: nothing may be written");
    }
    // Dashes for underscores are not a format name.
    assert_eq!(ingest(&input, &out, &["--format", "bridge-raw"]).code, 2);

    let parse = |extra: &[&str]| {
        let argv = ["avdc-ingest", "in", "--out", "ds"].iter().chain(extra);
        config(&IngestArgs::try_parse_from(argv).unwrap()).unwrap()
    };
    for f in Format::ALL {
        assert_eq!(parse(&["--format", f.name()]).format, Some(f));
    }
    assert_eq!(parse(&[]).format, None);
    for (spelling, codec) in [
        ("png", CodecChoice::Png),
        ("jpeg", CodecChoice::Jpeg),
        ("jpg", CodecChoice::Jpeg),
        ("JPG", CodecChoice::Jpeg),
        ("raw", CodecChoice::Raw),
        ("RAW", CodecChoice::Raw),
    ] {
        let cfg = parse(&["--codec", spelling]);
        assert_eq!(cfg.frames.codec, Some(codec), "--codec {spelling}");
    }
    assert_eq!(parse(&[]).frames.codec, None);
}
