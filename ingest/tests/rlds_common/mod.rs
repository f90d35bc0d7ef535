//! Shared helpers of the RLDS tests: real Bridge JPEGs from the `bridge-sample` fixture and episodes built from
//! them.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use avdc_ingest::rlds::writer::{BridgeEpisode, black_jpeg};

/// The demonstrations folder (`testdata/data` unless `AVDC_SHARED_DATA` is set).
pub use avdc_testdata::data_dir as shared_data;

/// One row of `bridge-sample/episodes.csv`.
pub struct SampleEpisode {
    /// The raw trajectory folder (absolute).
    pub traj: PathBuf,
    /// The real instruction.
    pub instruction: String,
    /// Frames per view.
    pub frames: usize,
    /// The real RLDS `file_path`.
    pub file_path: String,
    /// The real RLDS `episode_id`.
    pub episode_id: i32,
}

/// The first `n` episodes listed in `bridge-sample/episodes.csv`; panics naming the path when missing.
pub fn sample_episodes(n: usize) -> Vec<SampleEpisode> {
    let root = shared_data().join("bridge-sample");
    let csv_path = root.join("episodes.csv");
    let csv = std::fs::read_to_string(&csv_path).unwrap_or_else(|e| {
        panic!(
            "fixture missing: {} ({e})",
            csv_path.display()
        )
    });
    let mut lines = csv.lines();
    let header: Vec<&str> = lines
        .next()
        .expect("episodes.csv is empty")
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("episodes.csv has no column {name}"))
    };
    let (c_traj, c_instr, c_frames, c_id, c_fp) = (
        col("raw_traj"),
        col("instruction"),
        col("n_frames"),
        col("rlds_episode_id"),
        col("rlds_file_path"),
    );
    let rows: Vec<SampleEpisode> = lines
        .take(n)
        .map(|line| {
            // No field of this file contains a comma.
            let f: Vec<&str> = line.split(',').collect();
            SampleEpisode {
                traj: root.join(f[c_traj]),
                instruction: f[c_instr].to_owned(),
                frames: f[c_frames].parse().unwrap(),
                file_path: f[c_fp].to_owned(),
                episode_id: f[c_id].parse().unwrap(),
            }
        })
        .collect();
    assert_eq!(
        rows.len(),
        n,
        "{} lists fewer than {n} episodes",
        csv_path.display()
    );
    rows
}

/// `images<k>/im_0.jpg .. im_<n-1>.jpg` of a trajectory, in numeric order.
pub fn view_jpegs(traj: &Path, k: usize, n: usize) -> Vec<Vec<u8>> {
    (0..n)
        .map(|t| {
            let p = traj.join(format!("images{k}/im_{t}.jpg"));
            std::fs::read(&p).unwrap_or_else(|e| panic!("fixture missing: {} ({e})", p.display()))
        })
        .collect()
}

/// Deterministic, distinct test values for step `t`, component `j` of episode `e`.
pub fn value(e: usize, t: usize, j: usize, base: f32) -> f32 {
    base + e as f32 * 10.0 + t as f32 * 0.5 + j as f32 * 0.03125
}

/// Episode `e` from a sample trajectory: views `image_0`/`image_1` real (Bridge `images0`/`images1`),
/// `image_2`/`image_3` all-black padding with `has_image` false (unless `flag_padding_2` says it is true,
/// which leaves detection to the decode check).
pub fn bridge_episode(
    e: usize,
    s: &SampleEpisode,
    instruction: &str,
    flag_padding_2: bool,
) -> BridgeEpisode {
    let n = s.frames;
    let first = view_jpegs(&s.traj, 0, n);
    let (w, h) = image::load_from_memory(&first[0])
        .map(|i| (i.width(), i.height()))
        .unwrap();
    let black = black_jpeg(w, h).unwrap();
    BridgeEpisode {
        views: [
            first,
            view_jpegs(&s.traj, 1, n),
            vec![black.clone(); n],
            vec![black; n],
        ],
        has_image: [true, true, flag_padding_2, false],
        states: (0..n)
            .map(|t| std::array::from_fn(|j| value(e, t, j, 0.0)))
            .collect(),
        actions: (0..n)
            .map(|t| std::array::from_fn(|j| value(e, t, j, -1.0)))
            .collect(),
        instruction: instruction.to_owned(),
        file_path: s.file_path.clone(),
        episode_id: s.episode_id,
    }
}

/// Three episodes from the first three sample trajectories; episode 2 has no instruction (folder-name
/// fallback) and episode 1 flags its black `image_2` as present (detected by decoding).
pub fn three_episodes() -> Vec<BridgeEpisode> {
    let s = sample_episodes(3);
    vec![
        bridge_episode(0, &s[0], &s[0].instruction, false),
        bridge_episode(1, &s[1], &s[1].instruction, true),
        bridge_episode(2, &s[2], "", false),
    ]
}

/// Byte offsets of every record in a tfrecord file, by walking the framing.
pub fn record_offsets(bytes: &[u8]) -> Vec<usize> {
    let mut offsets = Vec::new();
    let mut pos = 0;
    while pos + 8 <= bytes.len() {
        offsets.push(pos);
        let len = u64::from_le_bytes(bytes[pos..pos + 8].try_into().unwrap()) as usize;
        pos += 16 + len;
    }
    offsets
}
