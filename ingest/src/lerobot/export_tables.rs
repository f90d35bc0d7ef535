//! The Parquet tables of a LeRobot v3.0 export: data files (one row per frame), `meta/tasks.parquet` and
//! `meta/episodes/chunk-000/file-000.parquet`.
//!
//! Why separate from [`super::export`]: that module decides *what* is exported (episodes, cameras, which
//! vector features); this one only lays the chosen rows out in LeRobot's column names and types.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{
    FixedSizeListBuilder, Float32Builder, Float64Builder, Int64Builder, ListBuilder, StringBuilder,
};
use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::json;

use super::export::{
    Episode, ExportError, ExportOptions, next_loc, sync_file, werr, write_parquet,
};

/// Where an episode's rows went: `(chunk, file, dataset_from_index, dataset_to_index)`.
pub(super) type DataLoc = (u64, u64, i64, i64);

/// Where an episode's camera clip went: `(chunk, file, from_timestamp, to_timestamp)`.
pub(super) type VideoLoc = (u64, u64, f64, f64);

/// Vector features chosen for export: name → per episode → per frame vector.
pub(super) type Vectors = BTreeMap<&'static str, Vec<Vec<Vec<f32>>>>;

/// What [`write_data`] wrote.
pub(super) struct DataOut {
    /// One location per episode.
    pub(super) loc: Vec<DataLoc>,
    /// Total rows.
    pub(super) frames: i64,
    /// Every row's value of each numeric feature (for `stats.json`).
    pub(super) stats: BTreeMap<&'static str, Vec<Vec<f64>>>,
}

/// Writes the data parquet files, rolled over at `data_files_size_in_mb`.
pub(super) fn write_data(
    partial: &Path,
    episodes: &[&Episode],
    tasks: &[String],
    vecs: &Vectors,
    fps: f64,
    opts: &ExportOptions,
) -> Result<DataOut, ExportError> {
    // Data parquet files.
    let mut fields = Vec::new();
    for (name, v) in vecs {
        let dim = v.first().and_then(|e| e.first()).map_or(0, Vec::len) as i32;
        fields.push(Field::new(
            *name,
            DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, true)), dim),
            false,
        ));
    }
    fields.push(Field::new("timestamp", DataType::Float32, false));
    for n in ["frame_index", "episode_index", "index", "task_index"] {
        fields.push(Field::new(n, DataType::Int64, false));
    }
    let mut hf = serde_json::Map::new();
    for (name, v) in vecs {
        let dim = v.first().and_then(|e| e.first()).map_or(0, Vec::len);
        hf.insert((*name).into(), json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": dim, "_type": "Sequence"}));
    }
    hf.insert(
        "timestamp".into(),
        json!({"dtype": "float32", "_type": "Value"}),
    );
    for n in ["frame_index", "episode_index", "index", "task_index"] {
        hf.insert(n.into(), json!({"dtype": "int64", "_type": "Value"}));
    }
    let mut md = std::collections::HashMap::new();
    md.insert(
        "huggingface".to_string(),
        json!({"info": {"features": hf}}).to_string(),
    );
    let schema = Arc::new(Schema::new(fields).with_metadata(md));
    let mut data_loc: Vec<(u64, u64, i64, i64)> = Vec::new();
    let mut loc = (0u64, 0u64);
    let mut writer: Option<(ArrowWriter<File>, PathBuf)> = None;
    let mut global: i64 = 0;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut scalar_stats: BTreeMap<&str, Vec<Vec<f64>>> = BTreeMap::new();
    for (n, e) in episodes.iter().enumerate() {
        if writer.is_none() {
            let path = partial.join(format!("data/chunk-{:03}/file-{:03}.parquet", loc.0, loc.1));
            if let Some(d) = path.parent() {
                std::fs::create_dir_all(d).map_err(|er| werr(d, er))?;
            }
            let f = File::create(&path).map_err(|er| werr(&path, er))?;
            writer = Some((
                ArrowWriter::try_new(f, schema.clone(), Some(props.clone()))
                    .map_err(|er| werr(&path, er))?,
                path,
            ));
        }
        let Some((w, path)) = writer.as_mut() else {
            continue;
        };
        let task_index = tasks.iter().position(|t| *t == e.task).unwrap_or(0) as i64;
        let mut cols: Vec<ArrayRef> = Vec::new();
        for (name, v) in vecs {
            let ev = &v[n];
            let dim = ev.first().map_or(0, Vec::len) as i32;
            let mut b = FixedSizeListBuilder::new(Float32Builder::new(), dim)
                .with_field(Arc::new(Field::new("item", DataType::Float32, true)));
            let st = scalar_stats.entry(name).or_default();
            for x in ev {
                b.values().append_slice(x);
                b.append(true);
                st.push(x.iter().map(|v| *v as f64).collect());
            }
            cols.push(Arc::new(b.finish()));
        }
        let len = e.length as i64;
        let mut ts = Float32Builder::new();
        let (mut fi, mut ei, mut gi, mut ti) = (
            Int64Builder::new(),
            Int64Builder::new(),
            Int64Builder::new(),
            Int64Builder::new(),
        );
        for t in 0..len {
            ts.append_value((t as f64 / fps) as f32);
            fi.append_value(t);
            ei.append_value(n as i64);
            gi.append_value(global + t);
            ti.append_value(task_index);
            for (k, v) in [
                ("timestamp", t as f64 / fps),
                ("frame_index", t as f64),
                ("episode_index", n as f64),
                ("index", (global + t) as f64),
                ("task_index", task_index as f64),
            ] {
                scalar_stats.entry(k).or_default().push(vec![v]);
            }
        }
        cols.push(Arc::new(ts.finish()));
        for b in [&mut fi, &mut ei, &mut gi, &mut ti] {
            cols.push(Arc::new(b.finish()));
        }
        let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|er| werr(path, er))?;
        w.write(&batch).map_err(|er| werr(path, er))?;
        data_loc.push((loc.0, loc.1, global, global + len));
        global += len;
        if (w.bytes_written() + w.in_progress_size()) as u64
            >= opts.data_files_size_in_mb * 1_000_000
        {
            if let Some((w, path)) = writer.take() {
                w.close().map_err(|er| werr(&path, er))?;
                sync_file(&path)?;
            }
            loc = next_loc(loc, opts.chunks_size);
        }
    }
    if let Some((w, path)) = writer.take() {
        w.close().map_err(|er| werr(&path, er))?;
        sync_file(&path)?;
    }
    Ok(DataOut {
        loc: data_loc,
        frames: global,
        stats: scalar_stats,
    })
}

/// Writes `meta/tasks.parquet` (`task_index`, `task`).
pub(super) fn write_tasks(partial: &Path, tasks: &[String]) -> Result<(), ExportError> {
    // meta/tasks.parquet
    let mut ti = Int64Builder::new();
    let mut tt = StringBuilder::new();
    for (i, t) in tasks.iter().enumerate() {
        ti.append_value(i as i64);
        tt.append_value(t);
    }
    let tschema = Arc::new(Schema::new(vec![
        Field::new("task_index", DataType::Int64, false),
        Field::new("task", DataType::Utf8, false),
    ]));
    let tpath = partial.join("meta/tasks.parquet");
    write_parquet(
        &tpath,
        &RecordBatch::try_new(tschema, vec![Arc::new(ti.finish()), Arc::new(tt.finish())])
            .map_err(|e| werr(&tpath, e))?,
    )?;
    Ok(())
}

/// Writes `meta/episodes/chunk-000/file-000.parquet`.
pub(super) fn write_episodes(
    partial: &Path,
    episodes: &[&Episode],
    cameras: &[String],
    data_loc: &[DataLoc],
    video_loc: &BTreeMap<(String, usize), VideoLoc>,
) -> Result<(), ExportError> {
    // meta/episodes/chunk-000/file-000.parquet
    let n_ep = episodes.len();
    let mut efields = vec![
        Field::new("episode_index", DataType::Int64, false),
        Field::new(
            "tasks",
            DataType::List(Arc::new(Field::new("item", DataType::Utf8, true))),
            false,
        ),
        Field::new("length", DataType::Int64, false),
        Field::new("data/chunk_index", DataType::Int64, false),
        Field::new("data/file_index", DataType::Int64, false),
        Field::new("dataset_from_index", DataType::Int64, false),
        Field::new("dataset_to_index", DataType::Int64, false),
    ];
    let int_col = |f: &dyn Fn(usize) -> i64| -> ArrayRef {
        let mut b = Int64Builder::new();
        for i in 0..n_ep {
            b.append_value(f(i));
        }
        Arc::new(b.finish())
    };
    let mut tl = ListBuilder::new(StringBuilder::new());
    for e in episodes {
        tl.values().append_value(&e.task);
        tl.append(true);
    }
    let mut ecols: Vec<ArrayRef> = vec![
        int_col(&|i| i as i64),
        Arc::new(tl.finish()),
        int_col(&|i| episodes[i].length as i64),
        int_col(&|i| data_loc[i].0 as i64),
        int_col(&|i| data_loc[i].1 as i64),
        int_col(&|i| data_loc[i].2),
        int_col(&|i| data_loc[i].3),
    ];
    for key in cameras {
        for (suffix, is_int) in [
            ("chunk_index", true),
            ("file_index", true),
            ("from_timestamp", false),
            ("to_timestamp", false),
        ] {
            let name = format!("videos/{key}/{suffix}");
            if is_int {
                efields.push(Field::new(name, DataType::Int64, true));
                let mut b = Int64Builder::new();
                for i in 0..n_ep {
                    b.append_option(video_loc.get(&(key.clone(), i)).map(|l| {
                        if suffix == "chunk_index" {
                            l.0 as i64
                        } else {
                            l.1 as i64
                        }
                    }));
                }
                ecols.push(Arc::new(b.finish()));
            } else {
                efields.push(Field::new(name, DataType::Float64, true));
                let mut b = Float64Builder::new();
                for i in 0..n_ep {
                    b.append_option(
                        video_loc
                            .get(&(key.clone(), i))
                            .map(|l| if suffix == "from_timestamp" { l.2 } else { l.3 }),
                    );
                }
                ecols.push(Arc::new(b.finish()));
            }
        }
    }
    efields.push(Field::new(
        "meta/episodes/chunk_index",
        DataType::Int64,
        false,
    ));
    efields.push(Field::new(
        "meta/episodes/file_index",
        DataType::Int64,
        false,
    ));
    ecols.push(int_col(&|_| 0));
    ecols.push(int_col(&|_| 0));
    let epath = partial.join("meta/episodes/chunk-000/file-000.parquet");
    write_parquet(
        &epath,
        &RecordBatch::try_new(Arc::new(Schema::new(efields)), ecols)
            .map_err(|e| werr(&epath, e))?,
    )?;
    Ok(())
}
