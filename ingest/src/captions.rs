//! Caption files for human-hand videos: JSONL, JSON or CSV rows `{path, caption, start?, end?}`.
//!
//! Why a file of rows rather than one caption per video: datasets such as Something-Something or Ego4D describe
//! several actions inside one recording, so one video may yield several clips, each with its own text and time
//! window (seconds from the start of the video). Accepted field names: `path` (or `video`, `file`), `caption`
//! (or `text`, `label`), `start` (or `start_sec`), `end` (or `end_sec`). Relative paths are relative to the
//! input folder; a bare file name matches a video of that name anywhere under it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Errors reading a captions file.
#[derive(Debug, thiserror::Error)]
pub enum CaptionError {
    /// The file could not be read.
    #[error("reading captions file {path}: {source}")]
    Io {
        /// The captions file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A row is malformed.
    #[error("captions file {path} line {line}: {reason}")]
    Row {
        /// The captions file.
        path: PathBuf,
        /// 1-based line (for JSON arrays: 1-based element).
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

/// One caption row: a clip of a video with its text.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct Caption {
    /// The video, as written in the file.
    #[serde(alias = "video", alias = "file")]
    pub path: String,
    /// The text.
    #[serde(alias = "text", alias = "label")]
    pub caption: String,
    /// Clip start in seconds (default: the start of the video).
    #[serde(default, alias = "start_sec")]
    pub start: Option<f64>,
    /// Clip end in seconds (default: the end of the video).
    #[serde(default, alias = "end_sec")]
    pub end: Option<f64>,
    /// 1-based line of the row in its file (set by the parser).
    #[serde(skip)]
    pub line: usize,
}

/// The rows of a captions file, grouped by video.
#[derive(Debug, Clone)]
pub struct Captions {
    /// The file they came from.
    pub file: PathBuf,
    rows: BTreeMap<String, Vec<Caption>>,
}

fn normalise(p: &str) -> String {
    let p = p.trim().replace('\\', "/");
    let mut p = p.as_str();
    while let Some(rest) = p.strip_prefix("./") {
        p = rest;
    }
    p.to_string()
}

impl Captions {
    /// Reads a captions file (format from the extension: `.csv`, `.json`, anything else JSONL).
    pub fn load(file: &Path) -> Result<Captions, CaptionError> {
        let text = std::fs::read_to_string(file).map_err(|source| CaptionError::Io {
            path: file.to_path_buf(),
            source,
        })?;
        let ext = file
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let rows = match ext.as_str() {
            "csv" => parse_csv(&text),
            "json" if text.trim_start().starts_with('[') => parse_json_array(&text),
            _ => parse_jsonl(&text),
        }
        .map_err(|(line, reason)| CaptionError::Row {
            path: file.to_path_buf(),
            line,
            reason,
        })?;
        let mut by = BTreeMap::<String, Vec<Caption>>::new();
        for r in rows {
            validate(&r).map_err(|reason| CaptionError::Row {
                path: file.to_path_buf(),
                line: r.line,
                reason,
            })?;
            by.entry(normalise(&r.path)).or_default().push(r);
        }
        Ok(Captions {
            file: file.to_path_buf(),
            rows: by,
        })
    }

    /// The clips of the video at `video` (found under `root`), in file order; `None` when it is not listed.
    pub fn lookup(&self, video: &Path, root: &Path) -> Option<&[Caption]> {
        let mut keys = Vec::new();
        if let Ok(rel) = video.strip_prefix(root) {
            keys.push(normalise(&rel.to_string_lossy()));
        }
        if let Some(dir) = self.file.parent()
            && let Ok(rel) = video.strip_prefix(dir)
        {
            keys.push(normalise(&rel.to_string_lossy()));
        }
        keys.push(normalise(&video.to_string_lossy()));
        if let Some(name) = video.file_name() {
            keys.push(normalise(&name.to_string_lossy()));
        }
        keys.iter()
            .find_map(|k| self.rows.get(k))
            .map(Vec::as_slice)
    }

    /// Every listed path with its first row's line, for reporting entries that matched no video.
    pub fn entries(&self) -> impl Iterator<Item = (&str, usize)> {
        self.rows
            .iter()
            .map(|(k, v)| (k.as_str(), v.first().map_or(0, |c| c.line)))
    }

    /// Whether listed entry `key` (as from [`Self::entries`]) names `video` found under `root`.
    pub fn entry_matches(&self, key: &str, video: &Path, root: &Path) -> bool {
        self.lookup(video, root)
            .is_some_and(|rows| rows.first().is_some_and(|r| normalise(&r.path) == key))
    }
}

fn validate(r: &Caption) -> Result<(), String> {
    if r.path.trim().is_empty() {
        return Err("empty `path`".into());
    }
    if r.caption.trim().is_empty() {
        return Err(format!("empty `caption` for `{}`", r.path));
    }
    if let Some(s) = r.start
        && !(s.is_finite() && s >= 0.0)
    {
        return Err(format!(
            "`start` {s} must be a non-negative number of seconds"
        ));
    }
    if let Some(e) = r.end {
        if !e.is_finite() {
            return Err(format!("`end` {e} is not a number of seconds"));
        }
        if e <= r.start.unwrap_or(0.0) {
            return Err(format!(
                "`end` {e} is not after `start` {}",
                r.start.unwrap_or(0.0)
            ));
        }
    }
    Ok(())
}

fn parse_jsonl(text: &str) -> Result<Vec<Caption>, (usize, String)> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let mut c: Caption = serde_json::from_str(line).map_err(|e| (i + 1, e.to_string()))?;
        c.line = i + 1;
        rows.push(c);
    }
    Ok(rows)
}

fn parse_json_array(text: &str) -> Result<Vec<Caption>, (usize, String)> {
    let mut rows: Vec<Caption> =
        serde_json::from_str(text).map_err(|e| (e.line(), e.to_string()))?;
    for (i, r) in rows.iter_mut().enumerate() {
        r.line = i + 1;
    }
    Ok(rows)
}

// Quoted fields, `""` escapes and newlines inside quotes are handled.
/// A CSV record: its 1-based starting line and its fields.
pub type CsvRecord = (usize, Vec<String>);

/// Splits CSV text into records (RFC 4180); errors carry the 1-based line.
pub fn csv_records(text: &str) -> Result<Vec<CsvRecord>, (usize, String)> {
    let mut out = Vec::new();
    let (mut rec, mut field) = (Vec::new(), String::new());
    let (mut line, mut rec_line) = (1usize, 1usize);
    let (mut quoted, mut after_quote) = (false, false);
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if quoted {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    field.push('"');
                }
                '"' => {
                    quoted = false;
                    after_quote = true;
                }
                '\n' => {
                    line += 1;
                    field.push(c);
                }
                _ => field.push(c),
            }
            continue;
        }
        match c {
            '"' if field.is_empty() && !after_quote => quoted = true,
            ',' => {
                rec.push(std::mem::take(&mut field));
                after_quote = false;
            }
            '\r' => {}
            '\n' => {
                rec.push(std::mem::take(&mut field));
                if !(rec.len() == 1 && rec[0].is_empty()) {
                    out.push((rec_line, std::mem::take(&mut rec)));
                }
                rec.clear();
                after_quote = false;
                line += 1;
                rec_line = line;
            }
            _ if after_quote => return Err((line, format!("text after a closing quote: `{c}`"))),
            _ => field.push(c),
        }
    }
    if quoted {
        return Err((rec_line, "unterminated quoted field".into()));
    }
    if !field.is_empty() || !rec.is_empty() {
        rec.push(field);
        out.push((rec_line, rec));
    }
    Ok(out)
}

fn parse_csv(text: &str) -> Result<Vec<Caption>, (usize, String)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut records = csv_records(text)?.into_iter();
    let Some((_, header)) = records.next() else {
        return Ok(Vec::new());
    };
    let find = |names: &[&str]| {
        header
            .iter()
            .position(|h| names.iter().any(|n| h.trim().eq_ignore_ascii_case(n)))
    };
    let path_col = find(&["path", "video", "file"])
        .ok_or((1, "no `path` column in the header".to_string()))?;
    let cap_col = find(&["caption", "text", "label"])
        .ok_or((1, "no `caption` column in the header".to_string()))?;
    let (start_col, end_col) = (find(&["start", "start_sec"]), find(&["end", "end_sec"]));
    let mut rows = Vec::new();
    for (line, rec) in records {
        let get = |c: usize| rec.get(c).map(|s| s.trim().to_string()).unwrap_or_default();
        let time = |c: Option<usize>, name: &str| -> Result<Option<f64>, (usize, String)> {
            match c.map(get).filter(|s| !s.is_empty()) {
                None => Ok(None),
                Some(s) => s
                    .parse::<f64>()
                    .map(Some)
                    .map_err(|_| (line, format!("`{name}` = `{s}` is not a number"))),
            }
        };
        rows.push(Caption {
            path: get(path_col),
            caption: get(cap_col),
            start: time(start_col, "start")?,
            end: time(end_col, "end")?,
            line,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_with_quotes_and_commas() {
        let recs = csv_records(
            "path,caption\na.mp4,\"put the apple, then \"\"the pear\"\"\"\r\n\nb.mp4,x\n",
        )
        .unwrap();
        assert_eq!(recs.len(), 3);
        assert_eq!(
            recs[1].1,
            vec![
                "a.mp4".to_string(),
                "put the apple, then \"the pear\"".to_string()
            ]
        );
        assert_eq!(recs[2].0, 4);
    }

    #[test]
    fn rows_are_validated() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("c.jsonl");
        std::fs::write(
            &f,
            "{\"path\":\"a.mp4\",\"caption\":\"x\",\"start\":2,\"end\":1}\n",
        )
        .unwrap();
        let e = Captions::load(&f).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("not after"), "{e}");
        std::fs::write(
            &f,
            "{\"video\":\"./d/a.mp4\",\"text\":\"pick\",\"start_sec\":0.5}\n",
        )
        .unwrap();
        let c = Captions::load(&f).unwrap();
        let rows = c.lookup(&dir.path().join("d/a.mp4"), dir.path()).unwrap();
        assert_eq!(
            (rows[0].caption.as_str(), rows[0].start),
            ("pick", Some(0.5))
        );
    }
}
