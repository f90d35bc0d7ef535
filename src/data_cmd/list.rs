//! `avdc-data list DIR [--json]`: one line (or one JSON object, JSON Lines) per video, from the metadata only.
//!
//! Names come from the sources (folder names, caption files, LeRobot metadata) and may hold any character: in
//! the text table, backslash and control characters are escaped (`\\`, `\t`, `\n`, `\r`, `\u{1b}`), so a
//! record is always one line of tab-separated fields; JSON escapes them itself.

use std::io::Write;
use std::path::PathBuf;

use avdc_datasets::Dataset;

use crate::exit;

/// Arguments of `avdc-data list`.
#[derive(Debug, clap::Args)]
pub struct ListArgs {
    /// Dataset folder.
    pub dir: PathBuf,
    /// Print one JSON object per line instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The listing of video `index` as a JSON object.
pub fn entry(ds: &Dataset, index: usize) -> anyhow::Result<serde_json::Value> {
    let m = ds.meta(index)?;
    Ok(serde_json::json!({
        "index": index,
        "video_id": m.video_id,
        "task": m.task,
        "frames": m.num_frames,
        "width": m.width,
        "height": m.height,
        "source_path": m.source_path,
        "camera": m.camera,
        "source": m.source,
        "episode_id": m.episode_id,
    }))
}

/// `s` with backslash and every control character escaped, for one field of the text table.
pub fn escape_field(s: &str) -> std::borrow::Cow<'_, str> {
    if !s.chars().any(|c| c == '\\' || c.is_control()) {
        return s.into();
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '\t' => out.push_str("\\t"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => out.push_str(&format!("\\u{{{:x}}}", c as u32)),
            c => out.push(c),
        }
    }
    out.into()
}

/// Runs the subcommand.
pub fn run(args: &ListArgs) -> anyhow::Result<i32> {
    let ds = super::open(&args.dir)?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    if !args.json {
        writeln!(
            out,
            "index\tvideo_id\ttask\tframes\twidth\theight\tcamera\tsource_path"
        )?;
    }
    for i in 0..ds.len() {
        if args.json {
            writeln!(out, "{}", entry(&ds, i)?)?;
        } else {
            let m = ds.meta(i)?;
            writeln!(
                out,
                "{i}\t{}\t{}\t{}\t{}\t{}\t{}\t{}",
                escape_field(&m.video_id),
                escape_field(&m.task),
                m.num_frames,
                m.width,
                m.height,
                escape_field(&m.camera),
                escape_field(&m.source_path)
            )?;
        }
    }
    out.flush()?;
    Ok(exit::OK)
}
