//! End-to-end: every bad input the AVDC readers and the pipeline handle gets a reject naming the file, the rest
//! of the input is ingested, and the exit code says so; `--strict`, usage errors, locks and escaping names.

use crate::ingest_support;

use std::path::{Path, PathBuf};

use avdc_datasets::Manifest;
use ingest_support::*;

/// CRC-32 (IEEE), for re-sealing a PNG chunk the test edits.
fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// Two Meta-World tasks (12 videos) copied into a temporary input tree.
fn small_metaworld(tmp: &Path) -> PathBuf {
    let src = shared_data("metaworld-avdc").join("metaworld_dataset");
    let root = tmp.join("in");
    for task in ["door-open", "hammer"] {
        copy_tree(&src.join(task), &root.join("metaworld_dataset").join(task));
    }
    root
}

fn manifest(dir: &Path) -> Manifest {
    Manifest::read(dir).unwrap()
}

#[test]
fn bad_frames_and_folders_are_rejected_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let root = small_metaworld(tmp.path());
    let videos = seq_count(&root);
    let mw = root.join("metaworld_dataset");
    // Corrupt: garbage in the middle of the compressed data, same length.
    let corrupt = mw.join("door-open/corner/000/02.png");
    let mut b = std::fs::read(&corrupt).unwrap();
    let n = b.len();
    b[n / 2..n / 2 + 64].fill(0xA5);
    std::fs::write(&corrupt, &b).unwrap();
    // Truncated.
    let truncated = mw.join("door-open/corner2/000/01.png");
    let b = std::fs::read(&truncated).unwrap();
    std::fs::write(&truncated, &b[..b.len() / 2]).unwrap();
    // Mixed sizes: a 64x64 iTHOR frame among the 320x240 ones.
    let thor = shared_data("avdc-sample").join("thor/thor_dataset/Bread/000/frames/00.png");
    std::fs::copy(&thor, mw.join("door-open/corner3/000/03.png")).unwrap();
    // Absurd size: a header claiming a 100000-pixel width (re-sealed with a valid CRC).
    let absurd = mw.join("hammer/corner/000/00.png");
    let mut b = std::fs::read(&absurd).unwrap();
    b[16..20].copy_from_slice(&100_000u32.to_be_bytes());
    let crc = crc32(&b[12..29]);
    b[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(&absurd, &b).unwrap();
    // Hostile pickle: not a pickle at all.
    std::fs::write(
        mw.join("hammer/corner2/000/action.pkl"),
        b"\x80\x04\x95garbage",
    )
    .unwrap();
    // Empty trajectory: a sequence folder with no frames.
    std::fs::create_dir_all(mw.join("hammer/corner3/007")).unwrap();
    std::fs::write(mw.join("hammer/corner3/007/notes.txt"), b"no frames here").unwrap();
    // Unreadable folder: a sequence folder that is a symbolic link whose target is gone (tests run as root in
    // CI, where no permission bits make a folder unreadable; a dangling link does, for every user).
    std::os::unix::fs::symlink(tmp.path().join("gone"), mw.join("hammer/corner3/008")).unwrap();
    // Hidden entries are not part of the dataset (AVDC's glob `*` skips them): an editor's dangling lock link
    // and a notebook checkpoint folder with frames in it are neither rejects nor videos.
    std::os::unix::fs::symlink("nowhere", mw.join("hammer/corner3/.#007")).unwrap();
    let hidden = mw.join("hammer/corner3/.ipynb_checkpoints");
    std::fs::create_dir_all(&hidden).unwrap();
    std::fs::copy(mw.join("hammer/corner3/000/00.png"), hidden.join("00.png")).unwrap();

    let out = tmp.path().join("ds");
    let r = ingest(&root, &out, &[]);
    assert_eq!(r.code, 4, "rejects must give exit code 4: {}", r.stderr);
    let m = manifest(&out);
    assert_eq!(m.videos, videos - 5, "{:?}", m.rejects);
    let find = |suffix: &str, words: &str| {
        let hit = m.rejects.iter().find(|x| x.path.ends_with(suffix));
        let hit = hit.unwrap_or_else(|| panic!("no reject for {suffix}: {:?}", m.rejects));
        assert!(
            hit.reason.contains(words),
            "{suffix}: `{}` lacks `{words}`",
            hit.reason
        );
    };
    find("door-open/corner/000/02.png", "decode");
    find("door-open/corner2/000/01.png", "decode");
    find("door-open/corner3/000/03.png", "different sizes");
    find("hammer/corner/000/00.png", "absurd image size");
    find("hammer/corner2/000/action.pkl", "pickle truncated");
    find("hammer/corner3/007", "empty trajectory");
    find("hammer/corner3/008", "unreadable folder");
    assert_eq!(m.rejects.len(), 7);
    assert!(
        r.stderr
            .contains("rejected: metaworld_dataset/door-open/corner/000/02.png"),
        "{}",
        r.stderr
    );
    // The kept videos verify.
    assert_eq!(run(DATA, &[&"verify", &out], &[]).code, 0);
    let card = std::fs::read_to_string(out.join("README.md")).unwrap();
    assert!(card.contains("rejected inputs: 7"), "{card}");

    // --strict: stops at the first reject, exit 1, no manifest.
    let strict = tmp.path().join("strict");
    let r = ingest(&root, &strict, &["--strict"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("--strict"), "{}", r.stderr);
    assert!(!strict.join("manifest.json").exists());
}

#[test]
fn usage_errors_and_locks_have_their_exit_codes() {
    let input = shared_data("avdc-sample");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    let r = ingest(&input, &out, &["--resize", "100000x10"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("absurd"), "{}", r.stderr);
    assert_eq!(ingest(&input, &out, &["--format", "nope"]).code, 2);
    assert_eq!(ingest(&input, &out, &["--shard-of", "3/3"]).code, 2);
    assert_eq!(ingest(&tmp.path().join("missing"), &out, &[]).code, 2);
    assert_eq!(run(INGEST, &[&"--bogus-flag"], &[]).code, 2);
    let help = run(INGEST, &[&"--help"], &[]);
    assert_eq!(help.code, 0);
    assert!(help.stdout.contains("Exit codes"), "{}", help.stdout);

    // Another run holds the folder: exit 3.
    std::fs::create_dir_all(&out).unwrap();
    let lock = std::fs::File::create(out.join(".avdc.lock")).unwrap();
    lock.lock().unwrap();
    let r = ingest(&input, &out, &[]);
    assert_eq!(r.code, 3, "{}", r.stderr);
    drop(lock);
    assert_eq!(ingest(&input, &out, &[]).code, 0);
    // A complete dataset is never overwritten.
    let r = ingest(&input, &out, &[]);
    assert_eq!(r.code, 1);
    assert!(r.stderr.contains("complete dataset"), "{}", r.stderr);
}

#[test]
fn names_that_escape_the_folder_are_refused() {
    let input = shared_data("avdc-sample");
    let tmp = tempfile::tempdir().unwrap();
    let part = tmp.path().join("part");
    assert_eq!(ingest(&input, &part, &[]).code, 0);
    let text = std::fs::read_to_string(part.join("manifest.json")).unwrap();
    std::fs::write(
        part.join("manifest.json"),
        text.replace("\"shard-00000.arrow\"", "\"../../evil.arrow\""),
    )
    .unwrap();
    let r = run(
        DATA,
        &[&"merge", &part, &"--out", &tmp.path().join("merged")],
        &[],
    );
    assert_eq!(r.code, 1);
    assert!(r.stderr.contains("not a plain file name"), "{}", r.stderr);
    let r = run(DATA, &[&"verify", &part], &[]);
    assert_eq!(r.code, 1, "{}", r.stdout);
}

#[test]
fn leftover_temporary_shards_are_never_read() {
    let input = shared_data("avdc-sample");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    assert_eq!(ingest(&input, &out, &[]).code, 0);
    // Simulate a kill during a rewrite: the manifest gone, a complete-looking shard only under a .tmp name.
    std::fs::rename(
        out.join("shard-00000.arrow"),
        out.join("shard-00000.arrow.tmp"),
    )
    .unwrap();
    std::fs::remove_file(out.join("manifest.json")).unwrap();
    let r = run(DATA, &[&"list", &out], &[]);
    assert_eq!(r.code, 1);
    assert!(r.stderr.contains("manifest.json"), "{}", r.stderr);
    assert_eq!(run(DATA, &[&"verify", &out], &[]).code, 1);
}

/// The reject whose path ends with `suffix`; panics listing them all when there is none.
fn reject_for<'a>(m: &'a [avdc_datasets::manifest::Reject], suffix: &str) -> &'a str {
    m.iter()
        .find(|x| x.path.ends_with(suffix))
        .map(|x| x.reason.as_str())
        .unwrap_or_else(|| panic!("no reject for {suffix}: {m:?}"))
}

/// The `<task>/<camera>/<seq>` folders of a Meta-World tree (one video each).
fn seq_count(root: &Path) -> u64 {
    let dirs = |p: &Path| -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(p)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        v.sort();
        v
    };
    let mut n = 0;
    for task in dirs(&root.join("metaworld_dataset")) {
        for cam in dirs(&task) {
            n += dirs(&cam).len() as u64;
        }
    }
    n
}

const BRIDGE_TRAJ: &str = "bridge_data_v1/berkeley/toysink2_bww/turn_lever_vertical_to-front/2021-08-06_11-05-39/raw/traj_group0/traj0";

#[test]
fn an_ingest_that_finds_nothing_fails_and_leaves_the_folder_reusable() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    // An empty folder: exit 1, says what was looked for and that the folder is empty.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let r = ingest(&empty, &out, &[]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(
        r.stderr.contains("no videos were written") && r.stderr.contains("an empty folder"),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains("metaworld"), "{}", r.stderr);
    assert_eq!(leftovers(&out), (vec![], false));

    // The wrong --format: exit 1, names the layout looked for and that nothing in it was found.
    let root = small_metaworld(tmp.path());
    let r = ingest(&root, &out, &["--format", "bridge_raw"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(
        r.stderr.contains("looked for Bridge raw trajectories")
            && r.stderr.contains("found 0 units"),
        "{}",
        r.stderr
    );
    assert_eq!(leftovers(&out), (vec![], false));

    // Every unit rejected: exit 4, each reject named, and still no dataset.
    let one = tmp.path().join("one");
    copy_tree(
        &root.join("metaworld_dataset/door-open/corner/000"),
        &one.join("metaworld_dataset/door-open/corner/000"),
    );
    let c = Corpus::at(&one).truncate("metaworld_dataset/door-open/corner/000/02.png", 0.5);
    let r = ingest(&c.root, &out, &[]);
    assert_eq!(r.code, 4, "{}", r.stderr);
    assert!(
        r.stderr
            .contains("rejected: metaworld_dataset/door-open/corner/000/02.png")
            && r.stderr.contains("every input was rejected"),
        "{}",
        r.stderr
    );
    assert_eq!(leftovers(&out), (vec![], false));
    // Each failed run took back the --out folder it made (no lock, nothing to clean up by hand).
    assert!(!out.exists(), "{} was left behind", out.display());

    // A 0-byte tfrecord as the only input: a reject naming the file, exit 4, no dataset.
    let rlds = tmp.path().join("rlds/bridge_dataset/1.0.0");
    copy_tree(
        &shared_data("bridge-rlds-sample").join("bridge_dataset/1.0.0"),
        &rlds,
    );
    let shard = rlds.join("bridge_dataset-train.tfrecord-00000-of-00001");
    std::fs::write(&shard, b"").unwrap();
    let r = ingest(&rlds, &out, &[]);
    assert_eq!(r.code, 4, "{}", r.stderr);
    assert!(
        r.stderr
            .contains("bridge_dataset-train.tfrecord-00000-of-00001")
            && r.stderr.contains("no videos were written"),
        "{}",
        r.stderr
    );
    assert!(!out.exists(), "{} was left behind", out.display());

    // A folder that holds something avdc-ingest did not write is refused, and no lock is created in it.
    let foreign = tmp.path().join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), b"mine").unwrap();
    let r = ingest(&root, &foreign, &[]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(
        r.stderr.contains("notes.txt") && r.stderr.contains("did not write"),
        "{}",
        r.stderr
    );
    let names: Vec<_> = std::fs::read_dir(&foreign)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["notes.txt"], "only the user's file is there");

    // An empty folder the user made stays, empty, after a failed run, and is reusable as it is: the right
    // input into the same --out succeeds.
    std::fs::create_dir_all(&out).unwrap();
    let r = ingest(&root, &out, &["--format", "bridge_raw"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0);
    let r = ingest(&root, &out, &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(manifest(&out).videos, seq_count(&root));
}

#[test]
fn resume_of_a_finished_dataset_says_it_is_complete() {
    let tmp = tempfile::tempdir().unwrap();
    let input = shared_data("avdc-sample");
    let out = tmp.path().join("ds");
    assert_eq!(ingest(&input, &out, &[]).code, 0);
    let before = files(&out);
    let r = ingest(&input, &out, &["--resume"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stderr.contains("already complete"), "{}", r.stderr);
    assert_eq!(files(&out), before, "a finished dataset is left as it is");
    // With other options it is not the dataset asked for.
    let r = ingest(&input, &out, &["--resume", "--shard-size", "1M"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("other inputs or options"), "{}", r.stderr);
}

#[test]
fn broken_lerobot_metadata_is_an_error_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let c = Corpus::of("lerobot-v21-sample", "", tmp.path());
    let out = tmp.path().join("ds");
    // Cut in half: not JSON. Detection stops at the marker file, it does not fall back to reading the mp4s.
    let c = c.truncate("meta/info.json", 0.5);
    for extra in [&[][..], &["--format", "lerobot"][..]] {
        let r = ingest(&c.root, &out, extra);
        assert_eq!(r.code, 1, "{extra:?}: {}", r.stderr);
        assert!(
            r.stderr.contains("meta/info.json: not valid JSON") && r.stderr.contains("EOF"),
            "{extra:?}: {}",
            r.stderr
        );
        assert!(!r.stderr.contains("`videos`"), "{}", r.stderr);
        assert_eq!(leftovers(&out), (vec![], false));
    }
}

/// Values that parse but cannot be right: the dataset is a reject naming the file and the key, and since it was
/// the only input, exit 4 with nothing written. The LeRobot reader needs ffmpeg before it reads any metadata
/// (without it the run stops at once with exit 1, `without_ffmpeg_a_video_input_says_ffmpeg_is_needed`), so
/// this test is compiled only with the `ffmpeg` feature, which `.ci/run` turns on after installing ffmpeg.
#[cfg(feature = "ffmpeg")]
#[test]
fn lerobot_metadata_values_that_cannot_be_right_reject_the_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let c = Corpus::of("lerobot-v21-sample", "", tmp.path());
    let out = tmp.path().join("ds");
    let info: serde_json::Value = serde_json::from_slice(
        &std::fs::read(shared_data("lerobot-v21-sample").join("meta/info.json")).unwrap(),
    )
    .unwrap();
    for (key, bad) in [
        ("fps", serde_json::json!("abc")),
        ("fps", serde_json::json!(0)),
        ("fps", serde_json::json!(-30)),
        ("chunks_size", serde_json::json!(0)),
    ] {
        let mut v = info.clone();
        v[key] = bad.clone();
        let c = Corpus::at(&c.root).write("meta/info.json", v.to_string().as_bytes());
        let r = ingest(&c.root, &out, &[]);
        assert_eq!(r.code, 4, "{key}={bad}: {}", r.stderr);
        assert!(
            r.stderr.contains("meta/info.json") && r.stderr.contains(key),
            "{key}={bad}: {}",
            r.stderr
        );
        assert!(!out.exists(), "{key}={bad}: {} left behind", out.display());
    }
}

#[test]
fn without_ffmpeg_a_video_input_says_ffmpeg_is_needed() {
    let tmp = tempfile::tempdir().unwrap();
    let lerobot = shared_data("lerobot-v21-sample");
    let videos = tmp.path().join("videos/pick_up_cup");
    std::fs::create_dir_all(&videos).unwrap();
    std::fs::copy(
        lerobot.join("videos/chunk-000/observation.images.cam_high/episode_000029.mp4"),
        videos.join("clip.mp4"),
    )
    .unwrap();
    let out = tmp.path().join("ds");
    let no_ffmpeg = [
        ("AVDC_FFMPEG", "/nonexistent/ffmpeg"),
        ("AVDC_FFPROBE", "/nonexistent/ffprobe"),
    ];
    let vids = tmp.path().join("videos");
    for (input, extra) in [
        (lerobot.as_path(), &[][..]),
        (vids.as_path(), &[][..]),
        (vids.as_path(), &["--format", "videos"][..]),
    ] {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&input, &"--out", &out, &"-q"];
        for e in extra {
            args.push(e);
        }
        let r = run(INGEST, &args, &no_ffmpeg);
        assert_eq!(r.code, 1, "{}: {}", input.display(), r.stderr);
        assert!(
            r.stderr
                .contains("ffmpeg is needed for this input (apt-get install ffmpeg)"),
            "{}: {}",
            input.display(),
            r.stderr
        );
        assert!(!r.stderr.contains("no reader recognises"), "{}", r.stderr);
        assert_eq!(leftovers(&out), (vec![], false));
    }
}

#[test]
fn a_damaged_jpeg_frame_rejects_its_video_by_file_and_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let frame = format!("{BRIDGE_TRAJ}/images0/im_3.jpg");
    let c = Corpus::of("bridge-sample", "raw", tmp.path()).truncate(&frame, 0.5);
    let out = tmp.path().join("ds");
    let r = ingest(&c.root, &out, &[]);
    assert_eq!(r.code, 4, "{}", r.stderr);
    let m = manifest(&out);
    let why = reject_for(&m.rejects, &frame);
    assert!(why.contains("Jpeg decode failed"), "{why}");
    assert!(
        r.stderr.contains(&format!("rejected: {frame}")),
        "{}",
        r.stderr
    );
    assert!(
        list(&out)
            .iter()
            .all(|v| v["video_id"].as_str() != Some(&format!("{BRIDGE_TRAJ}/images0"))),
        "the damaged view is not stored"
    );
    assert_eq!(run(DATA, &[&"verify", &out], &[]).code, 0);
}

#[test]
fn verify_reports_a_stored_jpeg_that_does_not_decode_whole() {
    let tmp = tempfile::tempdir().unwrap();
    let c = Corpus::of("bridge-sample", "raw", tmp.path());
    let out = tmp.path().join("ds");
    assert_eq!(ingest(&c.root, &out, &[]).code, 0);
    // Damage one stored frame in place (same length, so the shard's offsets stay valid) and re-seal the
    // shard's sha256 in the manifest, as a dataset written by a verifier that accepted it would look.
    let frame = std::fs::read(c.path(&format!("{BRIDGE_TRAJ}/images0/im_3.jpg"))).unwrap();
    let shard = out.join("shard-00000.arrow");
    let mut bytes = std::fs::read(&shard).unwrap();
    let at = bytes
        .windows(frame.len())
        .position(|w| w == frame.as_slice())
        .expect("the frame's bytes are stored as they are");
    // A start-of-frame marker in the middle of the entropy-coded scan: the rest of the picture is garbage.
    let mid = at + frame.len() / 2;
    bytes[mid..mid + 2].copy_from_slice(&[0xFF, 0xC0]);
    std::fs::write(&shard, &bytes).unwrap();
    let sha = {
        use sha2::Digest;
        hex::encode(sha2::Sha256::digest(&bytes))
    };
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    m["shards"][0]["sha256"] = sha.into();
    std::fs::write(out.join("manifest.json"), m.to_string()).unwrap();
    let r = run(DATA, &[&"verify", &out], &[]);
    assert_eq!(r.code, 4, "{}", r.stdout);
    assert!(
        r.stdout.contains("shard-00000.arrow row") && r.stdout.contains("frame 3"),
        "{}",
        r.stdout
    );
    assert!(r.stdout.contains("Jpeg decode failed"), "{}", r.stdout);
}

#[test]
fn gaps_fifos_devices_and_empty_frames_are_rejected_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let root = small_metaworld(tmp.path());
    let mw = "metaworld_dataset/door-open";
    let c = Corpus::at(&root)
        .delete(&format!("{mw}/corner/000/03.png"))
        .fifo(&format!("{mw}/corner2/000/02.png"))
        .symlink(&format!("{mw}/corner3/000/01.png"), "/dev/zero")
        .truncate("metaworld_dataset/hammer/corner/000/00.png", 0.0)
        .fifo("metaworld_dataset/hammer/corner2/000/action.pkl");
    let bridge = Corpus::of("bridge-sample", "raw", &tmp.path().join("b"))
        .fifo(&format!("{BRIDGE_TRAJ}/images1/im_2.jpg"))
        .delete(&format!("{BRIDGE_TRAJ}/images2/im_4.jpg"));
    let out = tmp.path().join("ds");
    let r = ingest(&c.root, &out, &[]);
    assert_eq!(r.code, 4, "{}", r.stderr);
    let m = manifest(&out);
    let has = |suffix: &str, words: &str| {
        let why = reject_for(&m.rejects, suffix);
        assert!(why.contains(words), "{suffix}: `{why}` lacks `{words}`");
    };
    has(
        &format!("{mw}/corner/000"),
        "frame 3 is missing (between 02.png and 04.png)",
    );
    has(&format!("{mw}/corner2/000/02.png"), "a FIFO");
    has(
        &format!("{mw}/corner3/000/01.png"),
        "outside the input folder (to /dev/zero)",
    );
    has("metaworld_dataset/hammer/corner/000/00.png", "empty file");
    has("metaworld_dataset/hammer/corner2/000/action.pkl", "a FIFO");
    assert_eq!(m.videos, seq_count(&root) - 5, "{:?}", m.rejects);

    let out = tmp.path().join("bridge-ds");
    let r = ingest(&bridge.root, &out, &[]);
    assert_eq!(r.code, 4, "{}", r.stderr);
    let m = manifest(&out);
    let why = reject_for(&m.rejects, &format!("{BRIDGE_TRAJ}/images1/im_2.jpg"));
    assert!(why.contains("a FIFO"), "{why}");
    let why = reject_for(&m.rejects, &format!("{BRIDGE_TRAJ}/images2"));
    assert!(why.contains("frame 4 is missing"), "{why}");
}

#[test]
fn links_that_lead_outside_the_input_are_not_followed() {
    let tmp = tempfile::tempdir().unwrap();
    let root = small_metaworld(tmp.path());
    let videos = seq_count(&root);
    // A whole valid task outside the input: followed, it would add its videos.
    let elsewhere = tmp.path().join("elsewhere");
    copy_tree(
        &shared_data("metaworld-avdc").join("metaworld_dataset/assembly"),
        &elsewhere,
    );
    let c = Corpus::at(&root)
        .symlink("metaworld_dataset/assembly", &elsewhere)
        .symlink("metaworld_dataset/door-open/etc", "/etc")
        .symlink(
            "metaworld_dataset/hammer/corner/001",
            elsewhere.join("corner/000"),
        )
        // A link inside the input is fine.
        .symlink("metaworld_dataset/hammer/corner/002", "000");
    let out = tmp.path().join("ds");
    let r = ingest(&c.root, &out, &[]);
    assert_eq!(r.code, 4, "{}", r.stderr);
    let m = manifest(&out);
    for link in [
        "metaworld_dataset/assembly",
        "metaworld_dataset/door-open/etc",
        "metaworld_dataset/hammer/corner/001",
    ] {
        let why = reject_for(&m.rejects, link);
        assert!(why.contains("outside the input folder"), "{link}: {why}");
    }
    assert_eq!(m.videos, videos + 1, "{:?}", m.rejects);
    assert!(
        list(&out)
            .iter()
            .all(|v| v["task"].as_str() != Some("assembly"))
    );
}

#[test]
fn a_bridge_frame_linked_outside_the_input_is_not_followed() {
    let tmp = tempfile::tempdir().unwrap();
    let frame = format!("{BRIDGE_TRAJ}/images0/im_3.jpg");
    // A valid JPEG outside the input: followed, the view would be stored with a frame from elsewhere.
    let outside = tmp.path().join("outside.jpg");
    std::fs::copy(
        shared_data("bridge-sample").join("raw").join(&frame),
        &outside,
    )
    .unwrap();
    let c = Corpus::of("bridge-sample", "raw", tmp.path()).symlink(&frame, &outside);
    let out = tmp.path().join("ds");
    let r = ingest(&c.root, &out, &[]);
    assert_eq!(r.code, 4, "{}", r.stderr);
    let m = manifest(&out);
    let why = reject_for(&m.rejects, &frame);
    assert!(why.contains("outside the input folder"), "{why}");
    assert!(
        list(&out)
            .iter()
            .all(|v| v["video_id"].as_str() != Some(&format!("{BRIDGE_TRAJ}/images0"))),
        "the view with the linked frame is not stored"
    );
}

#[test]
fn non_utf8_folder_names_are_rejected_by_name_and_never_collide() {
    use std::os::unix::ffi::OsStrExt;
    let tmp = tempfile::tempdir().unwrap();
    let root = small_metaworld(tmp.path());
    let videos = seq_count(&root);
    let cam = root.join("metaworld_dataset/hammer/corner");
    for b in [0xFFu8, 0xFE] {
        let bytes = [b'0', b'0', b];
        copy_tree(
            &cam.join("000"),
            &cam.join(std::ffi::OsStr::from_bytes(&bytes)),
        );
    }
    let out = tmp.path().join("ds");
    let r = ingest(&root, &out, &[]);
    assert_eq!(r.code, 4, "{}", r.stderr);
    let m = manifest(&out);
    let bad: Vec<_> = m
        .rejects
        .iter()
        .filter(|x| x.reason.contains("not valid UTF-8"))
        .collect();
    assert_eq!(bad.len(), 2, "{:?}", m.rejects);
    assert!(
        bad[0].reason.contains("\\xFF") || bad[1].reason.contains("\\xFF"),
        "{bad:?}"
    );
    assert_ne!(bad[0].reason, bad[1].reason, "the two names are told apart");
    assert_eq!(m.videos, videos);
}

#[test]
fn a_failed_shard_write_leaves_no_temporary_file() {
    let tmp = tempfile::tempdir().unwrap();
    let root = small_metaworld(tmp.path());
    let out = tmp.path().join("ds");
    // A real write error: the file-size limit (as a full disk, the write fails with EFBIG at 256 KiB). SIGXFSZ
    // is ignored, so the write returns the error instead of killing the process.
    let script = "trap '' XFSZ; ulimit -f 256; exec \"$0\" \"$1\" --out \"$2\" -q --jobs 1";
    let r = run("bash", &[&"-c", &script, &INGEST, &root, &out], &[]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(
        r.stderr.contains("shard-00000.arrow") || r.stderr.contains("File too large"),
        "{}",
        r.stderr
    );
    assert_eq!(leftovers(&out), (vec![], false));
    // The folder is usable again.
    let r = ingest(&root, &out, &["--resume"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
}
