//! Read-only SQL over the store and the formats its results are written in.

use crate::error::StoreError;
use deltalake::arrow::array::{Array, ArrayRef, StringArray};
use deltalake::arrow::datatypes::{DataType, Field, Schema};
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::arrow::util::display::{ArrayFormatter, FormatOptions};
use deltalake::datafusion::error::DataFusionError;
use deltalake::datafusion::execution::context::SQLOptions;
use deltalake::datafusion::prelude::SessionContext;
use deltalake::parquet::arrow::ArrowWriter;
use std::io::Write;
use std::str::FromStr;
use std::sync::Arc;

/// How query results are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutputFormat {
    /// An aligned text table; frames shown as `<N bytes>`, long values shortened.
    #[default]
    Table,
    /// CSV with a header; nested values as text, binary as hex.
    Csv,
    /// A JSON array of row objects.
    Json,
    /// A Parquet file (needs an output path).
    Parquet,
}

impl FromStr for OutputFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "table" => Ok(Self::Table),
            "csv" => Ok(Self::Csv),
            "json" => Ok(Self::Json),
            "parquet" => Ok(Self::Parquet),
            o => Err(format!(
                "unknown format `{o}` (expected table, csv, json, parquet)"
            )),
        }
    }
}

/// Runs `query` refusing anything that writes (DDL, DML such as INSERT or COPY, and
/// session statements), and collects the result.
pub async fn query_read_only(
    ctx: &SessionContext,
    query: &str,
) -> Result<Vec<RecordBatch>, StoreError> {
    let opts = SQLOptions::new()
        .with_allow_ddl(false)
        .with_allow_dml(false)
        .with_allow_statements(false);
    let df = ctx
        .sql_with_options(query, opts)
        .await
        .map_err(|e| match e {
            DataFusionError::Plan(msg)
                if [
                    "DDL not supported",
                    "DML not supported",
                    "Statement not supported",
                ]
                .iter()
                .any(|p| msg.starts_with(p)) =>
            {
                StoreError::ReadOnly(msg)
            }
            other => StoreError::from(other),
        })?;
    Ok(df.collect().await?)
}

/// Writes `batches` in `format` to `out`.
pub fn write_batches(
    batches: &[RecordBatch],
    format: OutputFormat,
    out: &mut dyn Write,
) -> Result<(), StoreError> {
    let err = |e: &dyn std::fmt::Display| StoreError::Output(e.to_string());
    match format {
        OutputFormat::Table => {
            let shown: Vec<RecordBatch> = batches
                .iter()
                .map(|b| stringify(b, Shown::Table))
                .collect::<Result<_, _>>()?;
            let text = deltalake::arrow::util::pretty::pretty_format_batches(&shown)
                .map_err(|e| err(&e))?;
            let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
            writeln!(
                out,
                "{text}\n({rows} row{})",
                if rows == 1 { "" } else { "s" }
            )
            .map_err(|e| err(&e))?;
        }
        OutputFormat::Csv => {
            let mut w = deltalake::arrow::csv::WriterBuilder::new()
                .with_header(true)
                .build(out);
            for b in batches {
                w.write(&stringify(b, Shown::Faithful)?)
                    .map_err(|e| err(&e))?;
            }
        }
        OutputFormat::Json => {
            let mut w = deltalake::arrow::json::ArrayWriter::new(out);
            for b in batches {
                w.write(&stringify(b, Shown::BinaryOnly)?)
                    .map_err(|e| err(&e))?;
            }
            w.finish().map_err(|e| err(&e))?;
        }
        OutputFormat::Parquet => {
            let schema = batches
                .first()
                .map(|b| b.schema())
                .unwrap_or_else(|| Arc::new(Schema::empty()));
            let mut buf = Vec::new();
            let mut w = ArrowWriter::try_new(&mut buf, schema, None).map_err(|e| err(&e))?;
            for b in batches {
                w.write(b).map_err(|e| err(&e))?;
            }
            w.close().map_err(|e| err(&e))?;
            out.write_all(&buf).map_err(|e| err(&e))?;
        }
    }
    Ok(())
}

#[derive(Clone, Copy, PartialEq)]
enum Shown {
    /// Human table: binary as a size, long text shortened.
    Table,
    /// CSV: every non-scalar column as full text, binary as hex.
    Faithful,
    /// JSON: only binary needs rewriting (as hex); lists stay arrays.
    BinaryOnly,
}

const TABLE_CELL_MAX: usize = 60;

fn stringify(batch: &RecordBatch, how: Shown) -> Result<RecordBatch, StoreError> {
    let mut fields = Vec::new();
    let mut cols: Vec<ArrayRef> = Vec::new();
    for (f, col) in batch.schema().fields().iter().zip(batch.columns()) {
        let is_binary = matches!(
            f.data_type(),
            DataType::Binary | DataType::LargeBinary | DataType::BinaryView
        );
        let is_nested = f.data_type().is_nested();
        let rewrite = match how {
            Shown::Table => {
                is_binary
                    || is_nested
                    || matches!(f.data_type(), DataType::Utf8 | DataType::LargeUtf8)
            }
            Shown::Faithful => is_binary || is_nested,
            Shown::BinaryOnly => is_binary,
        };
        if !rewrite {
            fields.push(f.as_ref().clone());
            cols.push(col.clone());
            continue;
        }
        let fmt = ArrayFormatter::try_new(col.as_ref(), &FormatOptions::default())
            .map_err(|e| StoreError::Output(e.to_string()))?;
        let values: StringArray = (0..col.len())
            .map(|i| {
                if col.is_null(i) {
                    return None;
                }
                if how == Shown::Table && is_binary {
                    let n = binary_len(col.as_ref(), i);
                    return Some(format!("<{n} bytes>"));
                }
                let s = fmt.value(i).to_string();
                Some(if how == Shown::Table { shorten(s) } else { s })
            })
            .collect();
        fields.push(Field::new(f.name(), DataType::Utf8, true));
        cols.push(Arc::new(values));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), cols)
        .map_err(|e| StoreError::Output(e.to_string()))
}

fn binary_len(col: &dyn Array, i: usize) -> usize {
    use deltalake::arrow::array::AsArray;
    match col.data_type() {
        DataType::Binary => col.as_binary::<i32>().value(i).len(),
        DataType::LargeBinary => col.as_binary::<i64>().value(i).len(),
        DataType::BinaryView => col.as_binary_view().value(i).len(),
        _ => 0,
    }
}

fn shorten(s: String) -> String {
    if s.chars().count() <= TABLE_CELL_MAX {
        return s;
    }
    let mut t: String = s.chars().take(TABLE_CELL_MAX - 1).collect();
    t.push('…');
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use deltalake::arrow::array::{BinaryArray, Int64Array};

    fn batch() -> RecordBatch {
        let schema = Arc::new(Schema::new(vec![
            Field::new("n", DataType::Int64, false),
            Field::new("img", DataType::Binary, false),
        ]));
        RecordBatch::try_new(
            schema,
            vec![
                Arc::new(Int64Array::from(vec![1, 2])),
                Arc::new(BinaryArray::from(vec![&[1u8, 2, 3][..], &[0u8; 10][..]])),
            ],
        )
        .unwrap()
    }

    #[test]
    fn table_shows_frame_sizes_not_bytes() {
        let mut out = Vec::new();
        write_batches(&[batch()], OutputFormat::Table, &mut out).unwrap();
        let s = String::from_utf8(out).unwrap();
        assert!(
            s.contains("<3 bytes>") && s.contains("<10 bytes>") && s.contains("(2 rows)"),
            "{s}"
        );
    }

    #[test]
    fn csv_and_json_keep_all_rows() {
        let mut csv = Vec::new();
        write_batches(&[batch()], OutputFormat::Csv, &mut csv).unwrap();
        let csv = String::from_utf8(csv).unwrap();
        assert_eq!(csv.lines().count(), 3, "{csv}");
        assert!(csv.starts_with("n,img"));
        let mut json = Vec::new();
        write_batches(&[batch()], OutputFormat::Json, &mut json).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&json).unwrap();
        assert_eq!(v.as_array().unwrap().len(), 2);
        assert_eq!(v[0]["n"], 1);
    }

    #[test]
    fn shorten_keeps_short_text() {
        assert_eq!(shorten("abc".into()), "abc");
        assert_eq!(shorten("x".repeat(100)).chars().count(), TABLE_CELL_MAX);
    }
}
