//! Small Parquet helpers: read named columns of a LeRobot table into plain Rust vectors.
//!
//! Why a helper layer: LeRobot tables mix `fixed_size_list<float>` and `list<double>` vectors, `int64` and
//! `int32` indices, and `task` vs `__index_level_0__` text columns depending on the writer (lerobot, pandas,
//! community converters). These functions accept every such variant and name the file and column when not.

use std::fs::File;
use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReaderBuilder, RowSelection, RowSelector};

/// A Parquet read failed; `reason` names the column when one is at fault.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct TableError {
    /// The Parquet file.
    pub path: String,
    /// What went wrong.
    pub reason: String,
}

/// Reads the root columns named in `columns` (absent names are skipped) of `path`, optionally only rows
/// `[offset, offset + len)`, as one batch per row group.
pub fn read_columns(
    path: &Path,
    columns: &dyn Fn(&str) -> bool,
    rows: Option<(usize, usize)>,
) -> Result<Vec<RecordBatch>, TableError> {
    let err = |reason: String| TableError {
        path: path.display().to_string(),
        reason,
    };
    let file = File::open(path).map_err(|e| err(e.to_string()))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| err(e.to_string()))?;
    let roots: Vec<usize> = builder
        .schema()
        .fields()
        .iter()
        .enumerate()
        .filter(|(_, f)| columns(f.name()))
        .map(|(i, _)| i)
        .collect();
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let mut builder = builder.with_projection(mask).with_batch_size(8192);
    if let Some((offset, len)) = rows {
        let total = builder.metadata().file_metadata().num_rows().max(0) as usize;
        if offset + len > total {
            return Err(err(format!(
                "rows {offset}..{} requested but the file has {total}",
                offset + len
            )));
        }
        builder = builder.with_row_selection(RowSelection::from(vec![
            RowSelector::skip(offset),
            RowSelector::select(len),
            RowSelector::skip(total - offset - len),
        ]));
    }
    let reader = builder.build().map_err(|e| err(e.to_string()))?;
    reader
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| err(e.to_string()))
}

/// The column `name` of every batch, concatenated logically (batches kept separate).
pub fn column<'a>(batches: &'a [RecordBatch], name: &str) -> Option<Vec<&'a ArrayRef>> {
    let cols: Vec<&ArrayRef> = batches
        .iter()
        .filter_map(|b| b.column_by_name(name))
        .collect();
    (cols.len() == batches.len() && !batches.is_empty()).then_some(cols)
}

/// Integer column values (int64 or int32; no nulls).
pub fn ints(cols: &[&ArrayRef], name: &str) -> Result<Vec<i64>, String> {
    let mut out = Vec::new();
    for c in cols {
        if c.null_count() > 0 {
            return Err(format!("column `{name}` has nulls"));
        }
        match c.data_type() {
            DataType::Int64 => out.extend(c.as_primitive::<Int64Type>().values().iter().copied()),
            DataType::Int32 => out.extend(
                c.as_primitive::<Int32Type>()
                    .values()
                    .iter()
                    .map(|v| *v as i64),
            ),
            t => return Err(format!("column `{name}` is {t}, expected int64")),
        }
    }
    Ok(out)
}

/// Float column values (float64 or float32), `None` for nulls.
pub fn floats(cols: &[&ArrayRef], name: &str) -> Result<Vec<Option<f64>>, String> {
    let mut out = Vec::new();
    for c in cols {
        match c.data_type() {
            DataType::Float64 => out.extend(c.as_primitive::<Float64Type>().iter()),
            DataType::Float32 => out.extend(
                c.as_primitive::<Float32Type>()
                    .iter()
                    .map(|v| v.map(f64::from)),
            ),
            t => return Err(format!("column `{name}` is {t}, expected float64")),
        }
    }
    Ok(out)
}

/// Optional integer column values (nulls kept).
pub fn opt_ints(cols: &[&ArrayRef], name: &str) -> Result<Vec<Option<i64>>, String> {
    let mut out = Vec::new();
    for c in cols {
        match c.data_type() {
            DataType::Int64 => out.extend(c.as_primitive::<Int64Type>().iter()),
            DataType::Int32 => out.extend(
                c.as_primitive::<Int32Type>()
                    .iter()
                    .map(|v| v.map(i64::from)),
            ),
            t => return Err(format!("column `{name}` is {t}, expected int64")),
        }
    }
    Ok(out)
}

/// String column values (utf8 or large utf8), `None` for nulls.
pub fn strings(cols: &[&ArrayRef], name: &str) -> Result<Vec<Option<String>>, String> {
    let mut out = Vec::new();
    for c in cols {
        match c.data_type() {
            DataType::Utf8 => {
                out.extend(c.as_string::<i32>().iter().map(|s| s.map(str::to_string)))
            }
            DataType::LargeUtf8 => {
                out.extend(c.as_string::<i64>().iter().map(|s| s.map(str::to_string)))
            }
            DataType::Utf8View => {
                out.extend(c.as_string_view().iter().map(|s| s.map(str::to_string)))
            }
            t => return Err(format!("column `{name}` is {t}, expected string")),
        }
    }
    Ok(out)
}

/// `list<string>` column values (empty for nulls).
pub fn string_lists(cols: &[&ArrayRef], name: &str) -> Result<Vec<Vec<String>>, String> {
    let mut out = Vec::new();
    for c in cols {
        let (values, offsets): (ArrayRef, Vec<usize>) = match c.data_type() {
            DataType::List(_) => {
                let l = c.as_list::<i32>();
                (
                    l.values().clone(),
                    l.offsets().iter().map(|o| *o as usize).collect(),
                )
            }
            DataType::LargeList(_) => {
                let l = c.as_list::<i64>();
                (
                    l.values().clone(),
                    l.offsets().iter().map(|o| *o as usize).collect(),
                )
            }
            t => return Err(format!("column `{name}` is {t}, expected list<string>")),
        };
        let vals = strings(&[&values], name)?;
        for (i, w) in offsets.windows(2).enumerate() {
            if c.is_null(i) {
                out.push(Vec::new());
            } else {
                out.push(vals[w[0]..w[1]].iter().flatten().cloned().collect());
            }
        }
    }
    Ok(out)
}

fn float_values(values: &ArrayRef, name: &str) -> Result<Vec<f32>, String> {
    if values.null_count() > 0 {
        return Err(format!("column `{name}` has null vector elements"));
    }
    match values.data_type() {
        DataType::Float32 => Ok(values.as_primitive::<Float32Type>().values().to_vec()),
        DataType::Float64 => Ok(values
            .as_primitive::<Float64Type>()
            .values()
            .iter()
            .map(|v| *v as f32)
            .collect()),
        t => Err(format!(
            "column `{name}` holds {t}, expected float32 vectors"
        )),
    }
}

/// Vector column values (`fixed_size_list<float>` or `list<float|double>`), one vector per row, no nulls.
pub fn vectors(cols: &[&ArrayRef], name: &str) -> Result<Vec<Vec<f32>>, String> {
    let mut out = Vec::new();
    for c in cols {
        if c.null_count() > 0 {
            return Err(format!("column `{name}` has null rows"));
        }
        match c.data_type() {
            DataType::FixedSizeList(_, n) => {
                let l = c.as_fixed_size_list();
                let n = *n as usize;
                let vals = float_values(l.values(), name)?;
                let base = l.offset() * n;
                out.extend((0..l.len()).map(|i| vals[base + i * n..base + (i + 1) * n].to_vec()));
            }
            DataType::List(_) => {
                let l = c.as_list::<i32>();
                let vals = float_values(l.values(), name)?;
                out.extend(
                    l.offsets()
                        .windows(2)
                        .map(|w| vals[w[0] as usize..w[1] as usize].to_vec()),
                );
            }
            DataType::LargeList(_) => {
                let l = c.as_list::<i64>();
                let vals = float_values(l.values(), name)?;
                out.extend(
                    l.offsets()
                        .windows(2)
                        .map(|w| vals[w[0] as usize..w[1] as usize].to_vec()),
                );
            }
            DataType::Float32 | DataType::Float64 => {
                out.extend(float_values(c, name)?.into_iter().map(|v| vec![v]));
            }
            t => return Err(format!("column `{name}` is {t}, expected a float vector")),
        }
    }
    Ok(out)
}
