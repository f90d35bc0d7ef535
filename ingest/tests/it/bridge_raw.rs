//! Reader `bridge_raw` on the bridge-sample raw trajectories, and its bad-input handling.

use crate::bridge_common;

use std::collections::{BTreeMap, BTreeSet};

use avdc_datasets::{Frame, TextSource};
use avdc_ingest::bridge_raw::BridgeRawReader;
use avdc_ingest::source::SourceReader;
use bridge_common::{copy_traj, f32_rows, load_all, rows, sample};

#[test]
fn sample_counts_texts_frames_states_actions() {
    let root = sample();
    let reader = BridgeRawReader;
    assert!(reader.detect(&root));
    assert!(
        !reader.detect(&root.join("numpy")),
        "numpy/ holds no raw trajectories"
    );
    let (units, loaded) = load_all(&reader, &root);
    let rows = rows();
    // README: 15 raw trajectories x 3 views.
    assert_eq!(units.len(), 15);
    assert_eq!(rows.len(), 15);
    let by_traj: BTreeMap<&str, &bridge_common::Row> =
        rows.iter().map(|r| (r.raw_traj.as_str(), r)).collect();
    let mut videos = 0;
    let mut ids = BTreeSet::new();
    for (u, l) in units.iter().zip(&loaded) {
        assert!(
            l.rejects.is_empty() && l.warnings.is_empty(),
            "{}: {:?} {:?}",
            u.key,
            l.rejects,
            l.warnings
        );
        let row = by_traj[u.key.as_str()];
        assert_eq!(l.videos.len(), row.n_views);
        let obs = avdc_pickle::load_file(u.path.join("obs_dict.pkl")).unwrap();
        let full_state = f32_rows(obs.get("full_state").unwrap());
        let pol = avdc_pickle::load_file(u.path.join("policy_out.pkl")).unwrap();
        let acts: Vec<Vec<f32>> = pol
            .as_seq()
            .unwrap()
            .iter()
            .map(|s| {
                s.get("actions")
                    .unwrap()
                    .as_ndarray()
                    .unwrap()
                    .to_f64_vec()
                    .unwrap()
                    .iter()
                    .map(|&x| x as f32)
                    .collect()
            })
            .collect();
        for (k, v) in l.videos.iter().enumerate() {
            let cam = format!("images{k}");
            assert_eq!(v.camera, cam);
            assert_eq!(v.source, "bridge_raw");
            assert_eq!(v.episode_id, u.key, "views share the episode");
            assert_eq!(v.video_id, format!("{}/{cam}", u.key));
            assert_eq!(v.source_path, v.video_id);
            assert!(
                ids.insert(v.video_id.clone()),
                "duplicate id {}",
                v.video_id
            );
            assert_eq!(v.task, row.instruction);
            assert_eq!(v.text_source, TextSource::LangTxt);
            assert_eq!(v.frames.len(), row.n_frames);
            // Numeric frame order and untouched JPEG bytes.
            for (t, f) in v.frames.iter().enumerate() {
                let file = u.path.join(&cam).join(format!("im_{t}.jpg"));
                let Frame::Encoded(bytes) = f else {
                    panic!("raw frames are passed through encoded")
                };
                assert_eq!(bytes, &std::fs::read(&file).unwrap(), "{}", file.display());
            }
            let Frame::Encoded(first) = &v.frames[0] else {
                unreachable!()
            };
            let img = image::load_from_memory(first).unwrap();
            assert_eq!((img.width(), img.height()), (64, 64));
            // States: full_state f64 -> f32, T+1 rows; actions: T rows (raw, no latency shift applied).
            assert_eq!(v.states.as_ref().unwrap(), &full_state);
            assert_eq!(v.states.as_ref().unwrap().len(), row.n_frames);
            assert_eq!(v.actions.as_ref().unwrap(), &acts);
            assert_eq!(v.actions.as_ref().unwrap().len(), row.n_actions);
            let extra = v.extra.as_ref().unwrap();
            assert_eq!(extra["latency_shift"], row.latency_shift, "{}", u.key);
            assert_eq!(extra["dated_folder"], row.dated_folder.as_str());
            videos += 1;
        }
    }
    assert_eq!(videos, 45);
    // Spot value (Python: struct.unpack('<70d', obs_dict['full_state'] bytes)[0] of put_carrot traj0).
    let carrot = units
        .iter()
        .position(|u| {
            u.key
                .ends_with("put_carrot_on_plate/2021-07-21_16-20-11/raw/traj_group0/traj0")
        })
        .unwrap();
    assert_eq!(
        loaded[carrot].videos[0].states.as_ref().unwrap()[0][0],
        0.23804910480976105f64 as f32
    );
    // The hyphen quirk: lang.txt holds the real instruction, the folder name keeps its hyphen.
    let lever: Vec<_> = loaded
        .iter()
        .flat_map(|l| &l.videos)
        .filter(|v| v.episode_id.contains("turn_lever_vertical_to-front"))
        .collect();
    assert_eq!(lever.len(), 6);
    assert!(
        lever
            .iter()
            .all(|v| v.task == "turn lever vertical to front")
    );
}

#[test]
fn registry_knows_bridge_raw() {
    let entry = avdc_ingest::registry::find("bridge_raw").expect("registered");
    let reader = (entry.construct)(&Default::default()).unwrap();
    assert_eq!(reader.name(), "bridge_raw");
    assert!(reader.detect(&sample().join("raw")));
}

#[test]
fn missing_lang_txt_falls_back_to_folder_name_with_warning() {
    let rows = rows();
    let lever = rows
        .iter()
        .find(|r| r.raw_traj.contains("turn_lever"))
        .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let traj = copy_traj(lever, tmp.path());
    std::fs::remove_file(traj.join("lang.txt")).unwrap();
    let (units, loaded) = load_all(&BridgeRawReader, tmp.path());
    assert_eq!(units.len(), 1);
    let l = &loaded[0];
    assert_eq!(l.videos.len(), 3);
    // AVDC's rule on the folder name keeps the hyphen: "turn lever vertical to-front".
    assert!(l.videos.iter().all(
        |v| v.task == "turn lever vertical to-front" && v.text_source == TextSource::FolderName
    ));
    assert_eq!(l.warnings.len(), 1, "{:?}", l.warnings);
    assert!(l.warnings[0].path.ends_with("traj0/lang.txt"));
    assert!(
        l.warnings[0].message.contains("missing lang.txt"),
        "{}",
        l.warnings[0].message
    );
    // A lang.txt holding only the confidence line falls back too.
    std::fs::write(traj.join("lang.txt"), "confidence: 1\n").unwrap();
    let l = BridgeRawReader.load(&units[0]);
    assert!(
        l.videos
            .iter()
            .all(|v| v.text_source == TextSource::FolderName)
    );
    assert!(l.warnings[0].message.contains("no instruction line"));
}

#[test]
fn numeric_frame_order_beyond_ten() {
    let tmp = tempfile::tempdir().unwrap();
    let traj = copy_traj(&rows()[0], tmp.path());
    // 12 frames: im_10 and im_11 must come after im_9, not after im_1.
    for view in ["images0", "images1", "images2"] {
        for (from, to) in [(0, 10), (1, 11)] {
            let d = traj.join(view);
            let mut b = std::fs::read(d.join(format!("im_{from}.jpg"))).unwrap();
            b.extend(format!("frame {to}").as_bytes()); // trailing bytes after EOI mark which file it is
            std::fs::write(d.join(format!("im_{to}.jpg")), b).unwrap();
        }
    }
    let (_, loaded) = load_all(&BridgeRawReader, tmp.path());
    let v = &loaded[0].videos[0];
    assert_eq!(v.frames.len(), 12);
    let names: Vec<&str> = v.extra.as_ref().unwrap()["frame_files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    let want: Vec<String> = (0..12).map(|t| format!("im_{t}.jpg")).collect();
    assert_eq!(names, want);
    let Frame::Encoded(b10) = &v.frames[10] else {
        panic!()
    };
    assert!(b10.ends_with(b"frame 10"));
}

#[test]
fn empty_trajectory_is_rejected() {
    let tmp = tempfile::tempdir().unwrap();
    let traj = tmp
        .path()
        .join("some_task/2022-01-01_00-00-00/raw/traj_group0/traj0");
    std::fs::create_dir_all(traj.join("images0")).unwrap();
    let (units, loaded) = load_all(&BridgeRawReader, tmp.path());
    assert_eq!(units.len(), 1);
    assert!(loaded[0].videos.is_empty());
    assert_eq!(loaded[0].rejects.len(), 1);
    assert!(
        loaded[0].rejects[0].reason.contains("empty trajectory"),
        "{:?}",
        loaded[0].rejects
    );
}

#[test]
fn view_with_different_frame_count_is_kept_with_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let traj = copy_traj(&rows()[1], tmp.path());
    std::fs::remove_file(traj.join("images2/im_9.jpg")).unwrap();
    let (_, loaded) = load_all(&BridgeRawReader, tmp.path());
    let l = &loaded[0];
    assert_eq!(l.videos.len(), 3);
    assert_eq!(l.videos[2].frames.len(), 9);
    assert_eq!(l.warnings.len(), 1);
    assert!(
        l.warnings[0].path.ends_with("traj0/images2") && l.warnings[0].message.contains("9 frames")
    );
}

/// Turns a fixture file's bytes into a broken version.
type Garble = Box<dyn Fn(Vec<u8>) -> Vec<u8>>;

#[test]
fn malformed_or_hostile_pickles_reject_the_trajectory_naming_the_file() {
    let row = rows()[2].clone();
    let cases: Vec<(&str, Garble, &str)> = vec![
        (
            "obs_dict.pkl",
            Box::new(|b: Vec<u8>| b[..b.len() / 2].to_vec()),
            "truncated",
        ),
        (
            "policy_out.pkl",
            Box::new(|mut b: Vec<u8>| {
                b[11] = 0xff; // the EMPTY_LIST after PROTO+FRAME becomes an unknown opcode
                b
            }),
            "unknown pickle opcode 0xff at byte 11",
        ),
        (
            "obs_dict.pkl",
            Box::new(|b: Vec<u8>| {
                // SHORT_BINUNICODE at byte 11+... replaced by a BINUNICODE8 claiming 10^9 bytes.
                let mut out = b[..11].to_vec();
                out.push(0x8d);
                out.extend(1_000_000_000u64.to_le_bytes());
                out.extend(&b[11..]);
                out
            }),
            "needs 1000000000 bytes",
        ),
    ];
    for (file, garble, expect) in cases {
        let tmp = tempfile::tempdir().unwrap();
        let traj = copy_traj(&row, tmp.path());
        let p = traj.join(file);
        std::fs::write(&p, garble(std::fs::read(&p).unwrap())).unwrap();
        let (_, loaded) = load_all(&BridgeRawReader, tmp.path());
        let l = &loaded[0];
        assert!(l.videos.is_empty(), "{file}");
        assert_eq!(l.rejects.len(), 1);
        assert!(
            l.rejects[0].path.ends_with(&format!("traj0/{file}")),
            "{:?}",
            l.rejects[0]
        );
        assert!(
            l.rejects[0].reason.contains(file) && l.rejects[0].reason.contains(expect),
            "{}",
            l.rejects[0].reason
        );
    }
}

#[test]
fn symlink_loops_and_lmdb_paths_are_not_walked_twice() {
    let tmp = tempfile::tempdir().unwrap();
    let traj = copy_traj(&rows()[0], tmp.path());
    // A link back to the root inside the tree, and an lmdb copy that must be skipped.
    std::os::unix::fs::symlink(tmp.path(), traj.parent().unwrap().join("loop")).unwrap();
    copy_traj(&rows()[0], &tmp.path().join("cache_lmdb"));
    let (units, _) = load_all(&BridgeRawReader, tmp.path());
    assert_eq!(units.len(), 1, "{units:?}");
}
