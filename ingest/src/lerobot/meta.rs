//! LeRobot metadata: `meta/info.json`, the task table and the episode list of v2.1 and v3.0, resolved into
//! one [`EpisodeMeta`] per episode with the file paths formatted from the info.json templates.
//!
//! Why resolve everything up front: discovery must know which episodes have their files (absent ones are
//! rejects, as in the v2.1 sample that describes 100 episodes but ships one), and v3.0 needs a file's first
//! global row to turn `dataset_from_index` into a row offset inside that file.

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};

use serde_json::Value;

use super::LerobotError;
use super::table::{column, floats, ints, opt_ints, read_columns, string_lists, strings};
use crate::video::decode::Window;

/// A value substituted into an info.json path template.
#[derive(Debug, Clone, Copy)]
pub enum TemplateValue<'a> {
    /// An integer (`{episode_index:06d}`).
    Int(i64),
    /// A string (`{video_key}`).
    Str(&'a str),
}

/// Formats a Python `str.format` template of the subset LeRobot uses: `{name}`, `{name:d}`, `{name:0Nd}`,
/// `{{` and `}}`.
pub fn format_template(tpl: &str, values: &[(&str, TemplateValue)]) -> Result<String, String> {
    let mut out = String::new();
    let mut rest = tpl;
    while let Some(i) = rest.find(['{', '}']) {
        out.push_str(&rest[..i]);
        let c = rest.as_bytes()[i];
        if rest[i + 1..].starts_with(c as char) {
            out.push(c as char);
            rest = &rest[i + 2..];
            continue;
        }
        if c == b'}' {
            return Err(format!("template `{tpl}`: unmatched `}}`"));
        }
        let end = rest[i..]
            .find('}')
            .ok_or_else(|| format!("template `{tpl}`: unclosed `{{`"))?
            + i;
        let field = &rest[i + 1..end];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let value = values
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| *v)
            .ok_or_else(|| format!("template `{tpl}`: unknown field `{name}`"))?;
        match (value, spec) {
            (TemplateValue::Str(s), "" | "s") => out.push_str(s),
            (TemplateValue::Int(v), "" | "d") => out.push_str(&v.to_string()),
            (TemplateValue::Int(v), s) if s.ends_with('d') => {
                let width: usize = s[..s.len() - 1]
                    .trim_start_matches('0')
                    .parse()
                    .map_err(|_| format!("template `{tpl}`: unsupported format `{s}`"))?;
                if s.starts_with('0') {
                    out.push_str(&format!("{v:0width$}"));
                } else {
                    out.push_str(&format!("{v:width$}"));
                }
            }
            (_, s) => {
                return Err(format!(
                    "template `{tpl}`: unsupported format `{s}` for `{name}`"
                ));
            }
        }
        rest = &rest[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// A formatted path that stays inside the dataset folder (no absolute path, no `..`).
pub fn safe_relative(p: &str) -> Result<PathBuf, String> {
    let path = PathBuf::from(p);
    if path
        .components()
        .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
        && !p.is_empty()
    {
        Ok(path)
    } else {
        Err(format!("path `{p}` would leave the dataset folder"))
    }
}

/// Per-camera columns of an episodes table: key, chunk, file, from, to.
type CameraColumns = (
    String,
    Vec<Option<i64>>,
    Vec<Option<i64>>,
    Vec<Option<f64>>,
    Vec<Option<f64>>,
);

/// One camera clip of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraClip {
    /// Feature key (`observation.images.cam_high`).
    pub key: String,
    /// The mp4, relative to the dataset root.
    pub file: PathBuf,
    /// Timestamp window inside the mp4 (v3.0); `None` for v2.1 (one mp4 per episode, starting at 0).
    pub window: Option<Window>,
}

/// Everything needed to load one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// `episode_index`.
    pub index: i64,
    /// Task texts listed for the episode (may be empty: then `task_index` of the data rows is used).
    pub tasks: Vec<String>,
    /// Number of frames, when listed.
    pub length: Option<u64>,
    /// The data parquet, relative to the dataset root.
    pub data_file: PathBuf,
    /// Rows `[offset, offset+len)` of `data_file` (v3.0) and the global `dataset_from_index`; `None` = whole file.
    pub rows: Option<(usize, usize, i64)>,
    /// One entry per camera with footage.
    pub cameras: Vec<CameraClip>,
    /// Cameras whose metadata is malformed, with the reason (become rejects).
    pub bad_cameras: Vec<(String, String)>,
}

/// A parsed LeRobot dataset's metadata.
#[derive(Debug, Clone)]
pub struct Meta {
    /// The dataset folder.
    pub root: PathBuf,
    /// `codebase_version` (`v2.1`, `v3.0`, ...).
    pub version: String,
    /// The whole info.json.
    pub info: Value,
    /// Frames per second.
    pub fps: Option<f64>,
    /// Video feature keys, in info.json order.
    pub video_keys: Vec<String>,
    /// `task_index` → text.
    pub tasks: BTreeMap<i64, String>,
    /// Episodes in index order.
    pub episodes: Vec<EpisodeMeta>,
}

fn read_json(path: &Path) -> Result<Value, LerobotError> {
    let text = std::fs::read_to_string(path).map_err(|e| LerobotError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| LerobotError::meta(path, e.to_string()))
}

fn read_jsonl(path: &Path) -> Result<Vec<Value>, LerobotError> {
    let text = std::fs::read_to_string(path).map_err(|e| LerobotError::io(path, e))?;
    let mut rows = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        rows.push(
            serde_json::from_str(line)
                .map_err(|e| LerobotError::meta(path, format!("line {}: {e}", i + 1)))?,
        );
    }
    Ok(rows)
}

fn template<'a>(info: &'a Value, key: &str, path: &Path) -> Result<&'a str, LerobotError> {
    info.get(key)
        .and_then(Value::as_str)
        .ok_or_else(|| LerobotError::meta(path, format!("no `{key}` template")))
}

impl Meta {
    /// Reads the metadata of the dataset at `root` (v2.x or v3.x).
    pub fn load(root: &Path) -> Result<Meta, LerobotError> {
        let info_path = root.join("meta/info.json");
        let info = read_json(&info_path)?;
        let version = info
            .get("codebase_version")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string();
        // A value that is there must make sense: a string, zero or a negative rate would be recorded as the
        // videos' rate (or silently dropped) and break every consumer that divides by it.
        let fps = match info.get("fps") {
            None | Some(Value::Null) => None,
            Some(v) => match v.as_f64() {
                Some(f) if f.is_finite() && f > 0.0 => Some(f),
                _ => {
                    return Err(LerobotError::meta(
                        &info_path,
                        format!("`fps` is {v}, not a positive number of frames per second"),
                    ));
                }
            },
        };
        if let Some(v) = info.get("chunks_size")
            && v.as_i64().is_none_or(|n| n < 1)
        {
            return Err(LerobotError::meta(
                &info_path,
                format!("`chunks_size` is {v}, not a whole number of at least 1"),
            ));
        }
        let video_keys: Vec<String> = info
            .get("features")
            .and_then(Value::as_object)
            .map(|f| {
                f.iter()
                    .filter(|(_, v)| v.get("dtype").and_then(Value::as_str) == Some("video"))
                    .map(|(k, _)| k.clone())
                    .collect()
            })
            .unwrap_or_default();
        let mut meta = Meta {
            root: root.to_path_buf(),
            version,
            info,
            fps,
            video_keys,
            tasks: BTreeMap::new(),
            episodes: Vec::new(),
        };
        if meta.version.starts_with("v3") {
            meta.load_v3()?;
        } else if meta.version.starts_with("v2") {
            meta.load_v2()?;
        } else {
            return Err(LerobotError::meta(
                &info_path,
                format!(
                    "unsupported codebase_version `{}` (v2.x and v3.x are read)",
                    meta.version
                ),
            ));
        }
        meta.episodes.sort_by_key(|e| e.index);
        Ok(meta)
    }

    fn load_v2(&mut self) -> Result<(), LerobotError> {
        let info_path = self.root.join("meta/info.json");
        let chunks_size = self
            .info
            .get("chunks_size")
            .and_then(Value::as_i64)
            .unwrap_or(1000);
        let data_tpl = template(&self.info, "data_path", &info_path)?.to_string();
        let video_tpl = self
            .info
            .get("video_path")
            .and_then(Value::as_str)
            .map(str::to_string);
        let tasks_path = self.root.join("meta/tasks.jsonl");
        if tasks_path.is_file() {
            for r in read_jsonl(&tasks_path)? {
                if let (Some(i), Some(t)) = (
                    r.get("task_index").and_then(Value::as_i64),
                    r.get("task").and_then(Value::as_str),
                ) {
                    self.tasks.insert(i, t.to_string());
                }
            }
        }
        let eps_path = self.root.join("meta/episodes.jsonl");
        for (n, r) in read_jsonl(&eps_path)?.into_iter().enumerate() {
            let bad = |m: String| LerobotError::meta(&eps_path, format!("line {}: {m}", n + 1));
            let index = r
                .get("episode_index")
                .and_then(Value::as_i64)
                .ok_or_else(|| bad("no `episode_index`".into()))?;
            let tasks = r
                .get("tasks")
                .and_then(Value::as_array)
                .map(|a| {
                    a.iter()
                        .filter_map(Value::as_str)
                        .map(str::to_string)
                        .collect()
                })
                .unwrap_or_default();
            let chunk = index / chunks_size;
            let vals = [
                ("episode_chunk", TemplateValue::Int(chunk)),
                ("episode_index", TemplateValue::Int(index)),
            ];
            let data = format_template(&data_tpl, &vals)
                .and_then(|p| safe_relative(&p))
                .map_err(bad)?;
            let mut cameras = Vec::new();
            let mut bad_cameras = Vec::new();
            for key in &self.video_keys {
                let Some(tpl) = &video_tpl else {
                    bad_cameras.push((
                        key.clone(),
                        "info.json has no `video_path` template".to_string(),
                    ));
                    continue;
                };
                let v = [vals[0], vals[1], ("video_key", TemplateValue::Str(key))];
                match format_template(tpl, &v).and_then(|p| safe_relative(&p)) {
                    Ok(file) => cameras.push(CameraClip {
                        key: key.clone(),
                        file,
                        window: None,
                    }),
                    Err(e) => bad_cameras.push((key.clone(), e)),
                }
            }
            self.episodes.push(EpisodeMeta {
                index,
                tasks,
                length: r.get("length").and_then(Value::as_u64),
                data_file: data,
                rows: None,
                cameras,
                bad_cameras,
            });
        }
        Ok(())
    }

    fn load_v3(&mut self) -> Result<(), LerobotError> {
        let info_path = self.root.join("meta/info.json");
        let data_tpl = template(&self.info, "data_path", &info_path)?.to_string();
        let video_tpl = self
            .info
            .get("video_path")
            .and_then(Value::as_str)
            .map(str::to_string);
        let tasks_path = self.root.join("meta/tasks.parquet");
        let tb = read_columns(&tasks_path, &|_| true, None).map_err(LerobotError::Table)?;
        let terr = |m: String| LerobotError::meta(&tasks_path, m);
        let idx = ints(
            &column(&tb, "task_index").ok_or_else(|| terr("no `task_index` column".into()))?,
            "task_index",
        )
        .map_err(terr)?;
        let text_col = ["task", "__index_level_0__"]
            .into_iter()
            .find(|c| column(&tb, c).is_some());
        let text_col =
            text_col.ok_or_else(|| terr("no `task` or `__index_level_0__` column".into()))?;
        let texts = strings(&column(&tb, text_col).unwrap_or_default(), text_col).map_err(terr)?;
        for (i, t) in idx.into_iter().zip(texts) {
            self.tasks.insert(i, t.unwrap_or_default());
        }
        let eps_dir = self.root.join("meta/episodes");
        let (mut files, _) = crate::videos::find_files(&eps_dir, &|p: &Path| {
            p.extension().is_some_and(|e| e == "parquet")
        });
        files.sort();
        if files.is_empty() {
            return Err(LerobotError::meta(
                &eps_dir,
                "no episodes parquet files".into(),
            ));
        }
        let keys = self.video_keys.clone();
        let wanted = |n: &str| {
            matches!(
                n,
                "episode_index"
                    | "tasks"
                    | "length"
                    | "data/chunk_index"
                    | "data/file_index"
                    | "dataset_from_index"
                    | "dataset_to_index"
            ) || n
                .strip_prefix("videos/")
                .is_some_and(|r| keys.iter().any(|k| r.starts_with(&format!("{k}/"))))
        };
        // (chunk, file) of each data file → smallest dataset_from_index: the global index of its row 0.
        let mut file_start: BTreeMap<PathBuf, i64> = BTreeMap::new();
        for f in files {
            let b = read_columns(&f, &wanted, None).map_err(LerobotError::Table)?;
            let bad = |m: String| LerobotError::meta(&f, m);
            let need =
                |name: &str| column(&b, name).ok_or_else(|| bad(format!("no `{name}` column")));
            let ep = ints(&need("episode_index")?, "episode_index").map_err(bad)?;
            let n = ep.len();
            let tasks = match column(&b, "tasks") {
                Some(c) => string_lists(&c, "tasks").map_err(bad)?,
                None => vec![Vec::new(); n],
            };
            let length = match column(&b, "length") {
                Some(c) => opt_ints(&c, "length").map_err(bad)?,
                None => vec![None; n],
            };
            let dchunk = ints(&need("data/chunk_index")?, "data/chunk_index").map_err(bad)?;
            let dfile = ints(&need("data/file_index")?, "data/file_index").map_err(bad)?;
            let from = ints(&need("dataset_from_index")?, "dataset_from_index").map_err(bad)?;
            let to = ints(&need("dataset_to_index")?, "dataset_to_index").map_err(bad)?;
            let mut cams: Vec<CameraColumns> = Vec::new();
            for k in &self.video_keys {
                let col = |s: &str| column(&b, &format!("videos/{k}/{s}"));
                let (Some(c), Some(fi), Some(ft), Some(tt)) = (
                    col("chunk_index"),
                    col("file_index"),
                    col("from_timestamp"),
                    col("to_timestamp"),
                ) else {
                    cams.push((
                        k.clone(),
                        vec![None; n],
                        vec![None; n],
                        vec![None; n],
                        vec![None; n],
                    ));
                    continue;
                };
                cams.push((
                    k.clone(),
                    opt_ints(&c, "chunk_index").map_err(bad)?,
                    opt_ints(&fi, "file_index").map_err(bad)?,
                    floats(&ft, "from_timestamp").map_err(bad)?,
                    floats(&tt, "to_timestamp").map_err(bad)?,
                ));
            }
            for i in 0..n {
                let ebad = |m: String| bad(format!("episode {}: {m}", ep[i]));
                let vals = [
                    ("chunk_index", TemplateValue::Int(dchunk[i])),
                    ("file_index", TemplateValue::Int(dfile[i])),
                ];
                let data = format_template(&data_tpl, &vals)
                    .and_then(|p| safe_relative(&p))
                    .map_err(ebad)?;
                if to[i] < from[i] {
                    return Err(ebad(format!(
                        "dataset_to_index {} < dataset_from_index {}",
                        to[i], from[i]
                    )));
                }
                let s = file_start.entry(data.clone()).or_insert(from[i]);
                *s = (*s).min(from[i]);
                let (mut cameras, mut bad_cameras) = (Vec::new(), Vec::new());
                for (k, c, fi, ft, tt) in &cams {
                    match (c[i], fi[i], ft[i], tt[i]) {
                        (None, None, None, None) => {} // no footage for this camera
                        (Some(c), Some(fi), Some(ft), Some(tt)) if tt > ft => {
                            let Some(tpl) = &video_tpl else {
                                bad_cameras.push((
                                    k.clone(),
                                    "info.json has no `video_path` template".into(),
                                ));
                                continue;
                            };
                            let v = [
                                ("video_key", TemplateValue::Str(k)),
                                ("chunk_index", TemplateValue::Int(c)),
                                ("file_index", TemplateValue::Int(fi)),
                            ];
                            match format_template(tpl, &v).and_then(|p| safe_relative(&p)) {
                                Ok(file) => cameras.push(CameraClip {
                                    key: k.clone(),
                                    file,
                                    window: Some(Window {
                                        start: ft,
                                        end: Some(tt),
                                    }),
                                }),
                                Err(e) => bad_cameras.push((k.clone(), e)),
                            }
                        }
                        g => bad_cameras
                            .push((k.clone(), format!("malformed videos/{k}/* group {g:?}"))),
                    }
                }
                self.episodes.push(EpisodeMeta {
                    index: ep[i],
                    tasks: tasks[i].clone(),
                    length: length[i].map(|l| l.max(0) as u64),
                    data_file: data,
                    rows: Some((0, (to[i] - from[i]) as usize, from[i])),
                    cameras,
                    bad_cameras,
                });
            }
        }
        for e in &mut self.episodes {
            if let (Some((off, _, from)), Some(start)) =
                (e.rows.as_mut(), file_start.get(&e.data_file))
            {
                *off = (*from - start) as usize;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates() {
        let v = [
            ("episode_chunk", TemplateValue::Int(0)),
            ("episode_index", TemplateValue::Int(29)),
            ("video_key", TemplateValue::Str("cam")),
        ];
        assert_eq!(
            format_template(
                "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
                &v
            )
            .unwrap(),
            "videos/chunk-000/cam/episode_000029.mp4"
        );
        assert!(format_template("{nope}", &v).unwrap_err().contains("nope"));
        assert_eq!(
            format_template("{{x}}{episode_index}", &v).unwrap(),
            "{x}29"
        );
        assert!(safe_relative("../x").is_err());
        assert!(safe_relative("/etc/x").is_err());
    }

    /// `fps` must be a positive number and `chunks_size` a whole number ≥ 1; each bad value is an error naming
    /// meta/info.json and the key (a string fps is not dropped, chunks_size 0 is not taken as 1).
    #[test]
    fn fps_and_chunks_size_are_validated() {
        let src = avdc_testdata::data("lerobot-v21-sample").join("meta");
        let tmp = tempfile::tempdir().unwrap();
        let meta = tmp.path().join("meta");
        std::fs::create_dir_all(&meta).unwrap();
        for e in std::fs::read_dir(&src).unwrap().flatten() {
            std::fs::copy(e.path(), meta.join(e.file_name())).unwrap();
        }
        let info: Value =
            serde_json::from_str(&std::fs::read_to_string(src.join("info.json")).unwrap()).unwrap();
        assert!(Meta::load(tmp.path()).is_ok());
        let cases = [
            ("fps", serde_json::json!("abc")),
            ("fps", serde_json::json!(0)),
            ("fps", serde_json::json!(-30)),
            ("chunks_size", serde_json::json!(0)),
            ("chunks_size", serde_json::json!(-30)),
            ("chunks_size", serde_json::json!("abc")),
            ("chunks_size", serde_json::json!(2.5)),
        ];
        for (key, value) in cases {
            let mut bad = info.clone();
            bad[key] = value.clone();
            std::fs::write(meta.join("info.json"), bad.to_string()).unwrap();
            let err = Meta::load(tmp.path()).unwrap_err().to_string();
            assert!(
                err.contains("meta/info.json") && err.contains(&format!("`{key}` is {value}")),
                "{key} = {value}: {err}"
            );
        }
    }
}
