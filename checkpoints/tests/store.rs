//! Checkpoint store: atomic saves, verification, fallback to the previous valid checkpoint, retention, locks,
//! determinism and crash safety (a real child process aborted in the middle of a save).

use std::process::Command;

use avdc_checkpoints::{CheckpointStore, LockError, Retention, RunLock, TensorFile};
use serde_json::json;

fn files(step: u64) -> Vec<(String, Vec<u8>)> {
    let mut t = TensorFile::default();
    t.insert_f32("w", vec![2, 2], vec![step as f32, 1.0, 2.0, 3.0])
        .unwrap();
    vec![
        ("model.safetensors".into(), t.to_bytes()),
        ("ema.safetensors".into(), t.to_bytes()),
    ]
}

fn save(store: &CheckpointStore, step: u64) {
    let f = files(step);
    let refs: Vec<(&str, &[u8])> = f.iter().map(|(n, b)| (n.as_str(), b.as_slice())).collect();
    store
        .save(step, &refs, &json!({"step": step, "rng": [1, 2, 3]}))
        .unwrap();
}

#[test]
fn save_then_load_latest_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::open(dir.path()).unwrap();
    assert!(store.load_latest().unwrap().is_none());
    save(&store, 10);
    save(&store, 20);
    let l = store.load_latest().unwrap().unwrap();
    assert_eq!(l.info.step, 20);
    assert_eq!(l.state["step"], 20);
    assert!(l.skipped.is_empty());
    let t = TensorFile::from_bytes(&l.files["model.safetensors"], "model").unwrap();
    assert_eq!(t.tensors["w"].as_f32().unwrap(), &[20.0, 1.0, 2.0, 3.0]);
    assert_eq!(
        std::fs::read_to_string(store.dir().join("latest")).unwrap(),
        "0000000020\n"
    );
    assert!(store.dir().join("0000000020/state.json").is_file());
}

#[test]
fn same_state_gives_byte_identical_files() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    for d in [&a, &b] {
        save(&CheckpointStore::open(d.path()).unwrap(), 7);
    }
    for name in ["model.safetensors", "ema.safetensors", "state.json"] {
        let pa = a.path().join("checkpoints/0000000007").join(name);
        let pb = b.path().join("checkpoints/0000000007").join(name);
        assert_eq!(
            std::fs::read(pa).unwrap(),
            std::fs::read(pb).unwrap(),
            "{name}"
        );
    }
}

#[test]
fn damaged_newest_falls_back_to_previous_valid() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::open(dir.path()).unwrap();
    save(&store, 1);
    save(&store, 2);
    let victim = store.dir().join("0000000002/model.safetensors");
    let mut bytes = std::fs::read(&victim).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0xff;
    std::fs::write(&victim, bytes).unwrap();
    let l = store.load_latest().unwrap().unwrap();
    assert_eq!(l.info.step, 1);
    assert_eq!(l.skipped.len(), 1);
    assert!(l.skipped[0].1.contains("sha256"), "{}", l.skipped[0].1);
    // Retention never deletes the newest valid checkpoint, even with keep_last = 1.
    let deleted = store
        .retain(Retention {
            keep_last: 1,
            keep_every: 0,
        })
        .unwrap();
    assert!(deleted.is_empty(), "{deleted:?}");
    // Saving the damaged step again replaces it with a valid one.
    save(&store, 2);
    assert_eq!(store.load_latest().unwrap().unwrap().info.step, 2);
}

/// A safetensors file whose header is broken but whose checksum in `state.json` was made to match (written
/// broken, or a hand-edited state.json) is damage like any other: the store falls back and says why.
#[test]
fn broken_safetensors_header_with_matching_checksum_falls_back() {
    use sha2::{Digest, Sha256};

    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::open(dir.path()).unwrap();
    save(&store, 1);
    save(&store, 2);
    let ck = store.dir().join("0000000002");
    let victim = ck.join("ema.safetensors");
    let mut bytes = std::fs::read(&victim).unwrap();
    // The header length now runs past the end of the file.
    let too_long = bytes.len() as u64 * 2;
    bytes[..8].copy_from_slice(&too_long.to_le_bytes());
    std::fs::write(&victim, &bytes).unwrap();
    let sp = ck.join("state.json");
    let mut state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&sp).unwrap()).unwrap();
    state["files"]["ema.safetensors"]["sha256"] = hex::encode(Sha256::digest(&bytes)).into();
    std::fs::write(&sp, serde_json::to_vec_pretty(&state).unwrap()).unwrap();

    let l = store.load_latest().unwrap().unwrap();
    assert_eq!(l.info.step, 1);
    assert_eq!(l.skipped.len(), 1, "{:?}", l.skipped);
    assert_eq!(l.skipped[0].0, ck);
    assert!(
        l.skipped[0].1.contains("ema.safetensors")
            && l.skipped[0].1.contains("not a valid safetensors"),
        "{}",
        l.skipped[0].1
    );
    assert!(avdc_checkpoints::store::verify_folder(&ck).is_err());
}

#[test]
fn retention_keeps_last_k_and_every_mth() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::open(dir.path()).unwrap();
    for s in (100..=1000).step_by(100) {
        save(&store, s);
    }
    store
        .retain(Retention {
            keep_last: 2,
            keep_every: 500,
        })
        .unwrap();
    let left: Vec<u64> = store.list().unwrap().iter().map(|c| c.step).collect();
    assert_eq!(left, vec![500, 900, 1000]);
}

#[test]
fn bad_file_names_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::open(dir.path()).unwrap();
    for bad in ["../x", "state.json", "", ".hidden"] {
        assert!(store.save(1, &[(bad, b"x")], &json!({})).is_err(), "{bad}");
    }
    assert!(store.list().unwrap().is_empty());
}

#[test]
fn second_lock_on_same_run_is_refused_and_released_on_drop() {
    let dir = tempfile::tempdir().unwrap();
    let first = RunLock::acquire(dir.path(), "test first").unwrap();
    // flock locks belong to the open file description, so a second open in the same process conflicts too.
    match RunLock::acquire(dir.path(), "test second") {
        Err(LockError::Held { holder, .. }) => {
            assert!(holder.contains(&std::process::id().to_string()), "{holder}");
            assert!(holder.contains("test first"), "{holder}");
        }
        other => panic!("expected Held, got {other:?}"),
    }
    drop(first);
    RunLock::acquire(dir.path(), "test third").unwrap();
}

/// Child mode of the crash test: when `AVDC_CKPT_CHILD_DIR` is set this "test" saves a checkpoint at step 2,
/// and the fault hook aborts the process after the first file. It does nothing in a normal test run.
/// A lock is created only in a folder the tool owns: a non-empty folder without a run's files is refused and
/// left exactly as it was; a new, an empty and an existing run folder are taken.
#[test]
fn a_lock_is_never_created_in_a_foreign_folder() {
    let dir = tempfile::tempdir().unwrap();
    let foreign = dir.path().join("photos");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("holiday.jpg"), b"not ours").unwrap();
    match RunLock::acquire(&foreign, "test") {
        Err(e @ LockError::NotOwned { .. }) => {
            assert!(e.to_string().contains("photos"), "{e}");
            assert!(e.to_string().contains("not a run folder"), "{e}");
        }
        other => panic!("expected NotOwned, got {other:?}"),
    }
    let names: Vec<_> = std::fs::read_dir(&foreign)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("holiday.jpg")]);

    drop(RunLock::acquire(&dir.path().join("new"), "test").unwrap());
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    drop(RunLock::acquire(&empty, "test").unwrap());
    // `empty` now holds a lock file: it is a run folder of ours.
    std::fs::write(empty.join("metrics.csv"), b"step\n").unwrap();
    drop(RunLock::acquire(&empty, "test").unwrap());
}

#[test]
fn crash_child() {
    if let Ok(d) = std::env::var("AVDC_CKPT_CHILD_DIR") {
        let _lock = RunLock::acquire(std::path::Path::new(&d), "crash child").unwrap();
        let store = CheckpointStore::open(std::path::Path::new(&d)).unwrap();
        save(&store, 2);
        unreachable!("the fault hook should have aborted the process");
    }
}

#[test]
fn abort_in_the_middle_of_a_save_leaves_the_previous_checkpoint_and_a_stale_lock_is_taken_over() {
    let dir = tempfile::tempdir().unwrap();
    {
        let store = CheckpointStore::open(dir.path()).unwrap();
        save(&store, 1);
    }
    let status = Command::new(std::env::current_exe().unwrap())
        .args(["crash_child", "--exact", "--nocapture", "--test-threads=1"])
        .env("AVDC_CKPT_CHILD_DIR", dir.path())
        .env("AVDC_FAULT_CHECKPOINT_AFTER_FILES", "1")
        .status()
        .unwrap();
    assert!(!status.success(), "the child must have aborted");
    // The dead child's lock is released by the kernel: a new run takes it over.
    let _lock = RunLock::acquire(dir.path(), "after crash").unwrap();
    let store = CheckpointStore::open(dir.path()).unwrap();
    let stale = store.clean_stale().unwrap();
    assert_eq!(stale.len(), 1, "the half-written .tmp folder: {stale:?}");
    let l = store.load_latest().unwrap().unwrap();
    assert_eq!(l.info.step, 1);
    assert_eq!(store.list().unwrap().len(), 1);
}

#[test]
fn tensor_file_rejects_wrong_element_count_and_garbage() {
    let mut t = TensorFile::default();
    let e = t.insert_f32("a.b", vec![2, 3], vec![0.0; 5]).unwrap_err();
    assert!(e.to_string().contains("a.b"), "{e}");
    let e = TensorFile::from_bytes(b"garbage!", "x.safetensors").unwrap_err();
    assert!(e.to_string().contains("x.safetensors"), "{e}");
}
