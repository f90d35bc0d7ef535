//! Reader `bridge_numpy` on the bridge-sample `out.npy` files (made by the real converter), cross-checked against
//! the raw trajectories they were converted from (`episodes.csv`), and its bad-input handling.

use crate::bridge_common;

use std::collections::BTreeMap;

use avdc_datasets::{Frame, TextSource};
use avdc_ingest::bridge_numpy::BridgeNumpyReader;
use avdc_ingest::source::SourceReader;
use bridge_common::{copy_tree, f32_rows, load_all, rows, sample};

#[test]
fn sample_counts_texts_frames_and_latency_shift() {
    let root = sample();
    let reader = BridgeNumpyReader;
    assert!(reader.detect(&root));
    assert!(!reader.detect(&root.join("raw")));
    let (units, loaded) = load_all(&reader, &root.join("numpy"));
    let rows = rows();
    // One unit per <task>/{train,val}/out.npy: 4 tasks x 2 splits.
    assert_eq!(units.len(), 8);
    // Trajectories per file, as episodes.csv assigns them (put_cup 3+2, flip_pot 3+1, turn_lever 1+1, put_carrot 3+1).
    let mut per_file: BTreeMap<String, Vec<&bridge_common::Row>> = BTreeMap::new();
    for r in &rows {
        per_file
            .entry(r.numpy_file.trim_start_matches("numpy/").to_string())
            .or_default()
            .push(r);
    }
    let mut total = 0;
    for (u, l) in units.iter().zip(&loaded) {
        assert!(
            l.rejects.is_empty() && l.warnings.is_empty(),
            "{}: {:?} {:?}",
            u.key,
            l.rejects,
            l.warnings
        );
        let expect = &per_file[&u.key];
        assert_eq!(l.videos.len(), expect.len() * 3, "{}", u.key);
        for r in expect.iter() {
            let ep = format!("{}#{}", u.key, r.numpy_index);
            let views: Vec<_> = l.videos.iter().filter(|v| v.episode_id == ep).collect();
            assert_eq!(views.len(), 3, "{ep}");
            // The raw trajectory this one was converted from.
            let traj = sample().join(&r.raw_traj);
            let full = f32_rows(
                avdc_pickle::load_file(traj.join("obs_dict.pkl"))
                    .unwrap()
                    .get("full_state")
                    .unwrap(),
            );
            let pol = avdc_pickle::load_file(traj.join("policy_out.pkl")).unwrap();
            let acts: Vec<Vec<f32>> = pol
                .as_seq()
                .unwrap()
                .iter()
                .map(|s| {
                    s.get("actions")
                        .unwrap()
                        .as_ndarray()
                        .unwrap()
                        .to_f32_vec()
                        .unwrap()
                })
                .collect();
            // Latency shift (dated before 2021-07-23): observations[1:] and actions[:-1].
            let shift = usize::from(r.latency_shift);
            let n = r.numpy_transitions;
            assert_eq!(n, if r.latency_shift { 8 } else { 9 });
            for (k, v) in views.iter().enumerate() {
                assert_eq!(v.camera, format!("images{k}"));
                assert_eq!(v.video_id, format!("{ep}/images{k}"));
                assert_eq!(v.source, "bridge_numpy");
                assert_eq!(v.source_path, u.key);
                assert_eq!(v.task, r.instruction);
                assert_eq!(v.text_source, TextSource::Instruction);
                assert_eq!(v.frames.len(), n);
                for f in &v.frames {
                    let Frame::Rgb8 {
                        width,
                        height,
                        data,
                    } = f
                    else {
                        panic!("numpy frames are decoded pixels")
                    };
                    assert_eq!((*width, *height, data.len()), (48, 48, 48 * 48 * 3));
                }
                assert_eq!(
                    v.states.as_ref().unwrap().as_slice(),
                    &full[shift..shift + n],
                    "{ep} states"
                );
                assert_eq!(
                    v.actions.as_ref().unwrap().as_slice(),
                    &acts[..n],
                    "{ep} actions"
                );
            }
            total += 1;
        }
    }
    assert_eq!(total, 15);
}

#[test]
fn registry_knows_bridge_numpy() {
    let entry = avdc_ingest::registry::find("bridge_numpy").expect("registered");
    let reader = (entry.construct)(&Default::default()).unwrap();
    assert_eq!(reader.name(), "bridge_numpy");
    assert!(reader.detect(&sample().join("numpy")));
}

/// Copies `numpy/.../<task>/<split>/out.npy` into `tmp/<task>/<split>/out.npy` and returns the copy.
fn copy_npy(task: &str, split: &str, tmp: &std::path::Path) -> std::path::PathBuf {
    let src = sample().join(format!(
        "numpy/bridge_data_v1/berkeley/toysink2_bww/{task}/{split}"
    ));
    let dst = tmp.join(task).join(split);
    copy_tree(&src, &dst);
    dst.join("out.npy")
}

#[test]
fn blank_language_falls_back_to_folder_name() {
    let tmp = tempfile::tempdir().unwrap();
    let p = copy_npy("turn_lever_vertical_to-front", "val", tmp.path());
    let mut b = std::fs::read(&p).unwrap();
    // Blank the instruction in place (same length keeps the pickle valid): language = ['    ...'].
    let needle = b"turn lever vertical to front";
    let at = b
        .windows(needle.len())
        .position(|w| w == needle)
        .expect("instruction in the pickle");
    b[at..at + needle.len()].fill(b' ');
    std::fs::write(&p, b).unwrap();
    let (_, loaded) = load_all(&BridgeNumpyReader, tmp.path());
    let l = &loaded[0];
    assert_eq!(l.videos.len(), 3);
    // AVDC's task = split('/')[-3].replace('_', ' ') keeps the hyphen.
    assert!(l.videos.iter().all(
        |v| v.task == "turn lever vertical to-front" && v.text_source == TextSource::FolderName
    ));
    assert_eq!(l.warnings.len(), 1);
    assert!(
        l.warnings[0].message.contains("language"),
        "{:?}",
        l.warnings
    );
}

#[test]
fn truncated_or_garbled_npy_is_rejected_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let p = copy_npy("put_carrot_on_plate", "val", tmp.path());
    let good = std::fs::read(&p).unwrap();
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (good[..60].to_vec(), "header truncated"),
        (good[..good.len() / 2].to_vec(), "pickle truncated"),
        (
            b"\x93NUMPY\x01\x00\x10\x00{'descr': '|O'".to_vec(),
            "header",
        ),
        (
            [&good[..128], &[0xffu8][..], &good[129..]].concat(),
            "unknown pickle opcode 0xff at byte 0",
        ),
        (b"not an npy at all".to_vec(), "no \\x93NUMPY magic"),
    ];
    for (bytes, expect) in cases {
        std::fs::write(&p, &bytes).unwrap();
        let (units, loaded) = load_all(&BridgeNumpyReader, tmp.path());
        assert_eq!(units.len(), 1);
        let l = &loaded[0];
        assert!(l.videos.is_empty());
        assert_eq!(l.rejects.len(), 1);
        let r = &l.rejects[0];
        assert_eq!(r.path, "put_carrot_on_plate/val/out.npy");
        assert!(
            r.reason.contains("out.npy") && r.reason.contains(expect),
            "{expect}: {}",
            r.reason
        );
    }
}
