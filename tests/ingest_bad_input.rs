//! End-to-end: every bad input the AVDC readers and the pipeline handle gets a reject naming the file, the rest
//! of the input is ingested, and the exit code says so; `--strict`, usage errors, locks and escaping names.

mod ingest_support;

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
    assert_eq!(m.videos, 12 - 5, "{:?}", m.rejects);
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
