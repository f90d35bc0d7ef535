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
    let csv = std::fs::read_to_string(&csv_path)
        .unwrap_or_else(|e| panic!("fixture missing: {} ({e})", csv_path.display()));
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

/// `testdata/data/bridge-rlds-sample`: a real `bridge_dataset` 1.0.0 TFDS folder (12 episodes, records byte for
/// byte from octo's debug shard; see its README).
pub fn real_sample_root() -> PathBuf {
    shared_data().join("bridge-rlds-sample")
}

/// The TFDS folder of the real sample.
pub fn real_sample_dir() -> PathBuf {
    real_sample_root().join("bridge_dataset/1.0.0")
}

/// The real sample's only shard file name.
pub const REAL_SHARD: &str = "bridge_dataset-train.tfrecord-00000-of-00001";

/// Steps per episode of the real sample (its README: "10 steps each"; the Python walk below finds 10 items in
/// every `steps/*` list of every record).
pub const REAL_STEPS: usize = 10;

/// What the 12 real records hold, extracted independently of our reader by a stdlib-only Python script that
/// walks the framing (`u64 len, u32, data, u32`) and the protobuf wire format by hand (no protobuf library):
/// per record, in order:
/// `(steps/language_instruction (the same at all 10 steps), episode_metadata/episode_id,
///   sha256[..16] of the 10 JPEGs of image_0 / image_1 / image_2 concatenated,
///   sha256[..16] of steps/action and of steps/observation/state as stored: 70 packed little-endian f32)`.
/// The same walk finds, in every record: `episode_metadata/has_image_0..3` all `[0]` and `has_language` `[1]`;
/// `image_3` is 10 copies of one 691-byte JPEG (the builder's zero image), the same in all 12 records.
pub const REAL: [(&str, i64, [&str; 3], &str, &str); 12] = [
    (
        "put cup from counter or drying rack into sink",
        5,
        ["c5b86d4fc38c7ab2", "eea73901a94fa461", "f7f6354f52b59191"],
        "c267b43238caa542",
        "d5f2bf45761b16cb",
    ),
    (
        "flip pot upright which is in sink",
        0,
        ["e2c7b84504dd9d92", "db54cc23fa89fe12", "378c1b7ada5e08df"],
        "d3ddb85bc5c79b02",
        "bfc9463603b550e9",
    ),
    (
        "flip pot upright which is in sink",
        1,
        ["e291dbb2a333bd69", "96f8ee0a54024642", "c9e31c0d11f1f763"],
        "d7b9e4a49e7421af",
        "62cab593ced22922",
    ),
    (
        "turn lever vertical to front",
        3,
        ["a21d292f430c11ca", "31aeaf74cf0777eb", "fdc58d9f9917e20b"],
        "7ae2dddb302eb78d",
        "5b7c7213da0c25c7",
    ),
    (
        "put carrot on plate",
        2,
        ["389e65a36f161287", "2990a6fcc8560708", "f063f6944c3ce892"],
        "fa0229cffd1a7e87",
        "df965be20a7ce55f",
    ),
    (
        "put carrot on plate",
        3,
        ["5d37394a8502b5ca", "ac08d5eb7444b017", "24408ba817a8611f"],
        "fb40b248d8a9cf0f",
        "00aa8092b6be4da9",
    ),
    (
        "flip pot upright which is in sink",
        3,
        ["e8558759f7219a1f", "9a9a148ca6400108", "d4fe073ff30cd46e"],
        "e8a94ce5bec8b3b0",
        "0f54045d63f31fdc",
    ),
    (
        "flip pot upright which is in sink",
        2,
        ["03c2fa15ecf036e2", "9dd6a1fab0c550d5", "ceb908c403805d68"],
        "65e34215d76a471b",
        "f448531633c6d2b0",
    ),
    (
        "turn lever vertical to front",
        5,
        ["0c617349cf305c22", "e4c04dbdcc419e3c", "36560c2bc2466c51"],
        "4b3e527158cf14e2",
        "d10bf660308b19f9",
    ),
    (
        "put carrot on plate",
        4,
        ["32dec65bd22ffe68", "b6a4a50e64918950", "1e5c8cb3f3dd6d04"],
        "6921b842c773b70d",
        "4bfb377126485daf",
    ),
    (
        "put cup from counter or drying rack into sink",
        0,
        ["91bcf4dc5124d7da", "8466aaeae6976616", "49a5a82deb28e485"],
        "515f2f2b0fcf286c",
        "be4522681112f8ad",
    ),
    (
        "put carrot on plate",
        5,
        ["6f70d4291c2006ed", "875ac668d297f43b", "5ddfd4e39e62dae2"],
        "475bbc974bad89c3",
        "bcaf826416291c8e",
    ),
];

/// `sha256(bytes)[..16]`, as `REAL` lists it.
pub fn sha16(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))[..16].to_owned()
}

/// The real dataset_info.json, parsed.
pub fn real_info() -> serde_json::Value {
    let p = real_sample_dir().join("dataset_info.json");
    let bytes =
        std::fs::read(&p).unwrap_or_else(|e| panic!("fixture missing: {} ({e})", p.display()));
    serde_json::from_slice(&bytes).unwrap()
}

/// The real shard's records, each whole (framing and both CRCs included), so that copies keep their real CRCs.
pub fn real_framed_records() -> Vec<Vec<u8>> {
    let p = real_sample_dir().join(REAL_SHARD);
    let bytes =
        std::fs::read(&p).unwrap_or_else(|e| panic!("fixture missing: {} ({e})", p.display()));
    let offsets = record_offsets(&bytes);
    let mut ends: Vec<usize> = offsets[1..].to_vec();
    ends.push(bytes.len());
    offsets
        .iter()
        .zip(ends)
        .map(|(&s, e)| bytes[s..e].to_vec())
        .collect()
}

/// A TFDS folder derived from the real sample in `dir`: the real features.json, and for each split its shards,
/// each a list of real record indices written as whole framed records under the TFDS names
/// (`bridge_dataset-<split>.tfrecord-<i>-of-<n>`); dataset_info.json is the real one with `splits` replaced
/// by these (shardLengths and numBytes = payload bytes, as TFDS counts them). Returns the shard paths in order.
pub fn derived_folder(dir: &Path, splits: &[(&str, Vec<Vec<usize>>)]) -> Vec<PathBuf> {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::copy(
        real_sample_dir().join("features.json"),
        dir.join("features.json"),
    )
    .unwrap();
    let records = real_framed_records();
    let mut info = real_info();
    let mut split_infos = Vec::new();
    let mut paths = Vec::new();
    for (name, shards) in splits {
        let n = shards.len();
        let mut num_bytes = 0;
        for (i, shard) in shards.iter().enumerate() {
            let path = dir.join(format!("bridge_dataset-{name}.tfrecord-{i:05}-of-{n:05}"));
            let mut bytes = Vec::new();
            for &r in shard {
                bytes.extend_from_slice(&records[r]);
                num_bytes += records[r].len() - 16;
            }
            std::fs::write(&path, bytes).unwrap();
            paths.push(path);
        }
        split_infos.push(serde_json::json!({
            "filepathTemplate": "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}",
            "name": name,
            "numBytes": num_bytes.to_string(),
            "shardLengths": shards.iter().map(|s| s.len().to_string()).collect::<Vec<_>>(),
        }));
    }
    info["splits"] = serde_json::Value::Array(split_infos);
    std::fs::write(
        dir.join("dataset_info.json"),
        serde_json::to_vec_pretty(&info).unwrap(),
    )
    .unwrap();
    paths
}

/// Edits a folder's dataset_info.json in place.
pub fn edit_info(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("dataset_info.json");
    let mut info: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    f(&mut info);
    std::fs::write(&p, serde_json::to_vec_pretty(&info).unwrap()).unwrap();
}

/// Everything every unit under `root` yields, in unit order; asserts that discovery rejects nothing.
pub fn load_all(
    reader: &avdc_ingest::rlds::RldsReader,
    root: &Path,
) -> (Vec<avdc_ingest::source::Unit>, avdc_ingest::source::Loaded) {
    use avdc_ingest::source::SourceReader;
    let (units, rejects) = reader.discover(root);
    assert!(rejects.is_empty(), "{rejects:?}");
    let mut all = avdc_ingest::source::Loaded::default();
    for u in &units {
        let l = reader.load(u);
        all.videos.extend(l.videos);
        all.rejects.extend(l.rejects);
        all.warnings.extend(l.warnings);
    }
    (units, all)
}

/// Asserts that `v` is view `image_<k>` of real record `r`, as [`REAL`] lists it: 10 frames, the stored JPEG
/// bytes untouched, the instruction, and 10 × 7 actions and states whose stored bytes hash as listed.
pub fn check_real_video(v: &avdc_datasets::VideoRecord, r: usize, k: usize) {
    use avdc_datasets::{Frame, TextSource};
    let (instruction, episode_id, views, actions, states) = REAL[r];
    let id = &v.video_id;
    assert_eq!(v.camera, format!("image_{k}"), "{id}");
    assert_eq!(v.frames.len(), REAL_STEPS, "{id}");
    let mut jpegs = Vec::new();
    for f in &v.frames {
        match f {
            Frame::Encoded(b) => jpegs.extend_from_slice(b),
            other => panic!("{id}: frame is not passed through: {other:?}"),
        }
    }
    assert_eq!(sha16(&jpegs), views[k], "{id}: frame bytes");
    assert_eq!(
        (v.task.as_str(), v.text_source),
        (instruction, TextSource::Instruction),
        "{id}"
    );
    let le = |rows: &Vec<Vec<f32>>| -> Vec<u8> {
        assert_eq!(rows.len(), REAL_STEPS, "{id}");
        assert!(rows.iter().all(|r| r.len() == 7), "{id}: 7-dim");
        rows.iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect()
    };
    assert_eq!(
        sha16(&le(v.actions.as_ref().unwrap())),
        actions,
        "{id}: actions"
    );
    assert_eq!(
        sha16(&le(v.states.as_ref().unwrap())),
        states,
        "{id}: states"
    );
    let extra = v.extra.as_ref().unwrap();
    assert_eq!(extra["rlds_episode_id"], episode_id, "{id}");
    assert_eq!(extra["has_flag"], false, "{id}");
}
