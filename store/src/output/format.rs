//! The formats query results are written in ([`OutputFormat`]): CSV, JSON and
//! Parquet through Arrow's writers, the table format through [`super::table`].

use super::table::{is_binary, write_table};
use crate::error::StoreError;
use deltalake::arrow::array::{Array, ArrayRef, StringArray};
use deltalake::arrow::datatypes::{DataType, Field, Schema};
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::arrow::util::display::{ArrayFormatter, FormatOptions};
use deltalake::parquet::arrow::ArrowWriter;
use std::io::Write;
use std::str::FromStr;
use std::sync::Arc;

/// How query results are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutputFormat {
    /// An aligned text table; frames shown as `<N bytes>`, values longer than
    /// [`TABLE_CELL_MAX`] characters cut there with `…`.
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
    type Err = StoreError;
    fn from_str(s: &str) -> Result<Self, StoreError> {
        match s {
            "table" => Ok(Self::Table),
            "csv" => Ok(Self::Csv),
            "json" => Ok(Self::Json),
            "parquet" => Ok(Self::Parquet),
            o => Err(StoreError::UnknownFormat(o.to_string())),
        }
    }
}

/// Writes `batches` in `format` to `out`. A failure to write to `out` is
/// [`StoreError::Write`], with the I/O error (so a closed pipe can be told apart).
pub fn write_batches(
    batches: &[RecordBatch],
    format: OutputFormat,
    out: &mut dyn Write,
) -> Result<(), StoreError> {
    let mut watched = Watched { out, error: None };
    match (write_format(batches, format, &mut watched), watched.error) {
        (Err(_), Some(io)) => Err(StoreError::Write(io)),
        (result, _) => result,
    }
}

/// [`write_batches`] without telling a failed write to `out` apart.
fn write_format(
    batches: &[RecordBatch],
    format: OutputFormat,
    out: &mut dyn Write,
) -> Result<(), StoreError> {
    match format {
        OutputFormat::Table => write_table(batches, out)?,
        OutputFormat::Csv => {
            let mut w = deltalake::arrow::csv::WriterBuilder::new()
                .with_header(true)
                .build(out);
            for b in batches {
                w.write(&stringify(b, Shown::Faithful)?)
                    .map_err(StoreError::Output)?;
            }
        }
        OutputFormat::Json => {
            let mut w = deltalake::arrow::json::ArrayWriter::new(out);
            for b in batches {
                w.write(&stringify(b, Shown::BinaryOnly)?)
                    .map_err(StoreError::Output)?;
            }
            w.finish().map_err(StoreError::Output)?;
        }
        OutputFormat::Parquet => {
            let schema = batches
                .first()
                .map(|b| b.schema())
                .unwrap_or_else(|| Arc::new(Schema::empty()));
            let mut buf = Vec::new();
            let parquet = StoreError::OutputParquet;
            let mut w = ArrowWriter::try_new(&mut buf, schema, None).map_err(parquet)?;
            for b in batches {
                w.write(b).map_err(parquet)?;
            }
            w.close().map_err(parquet)?;
            out.write_all(&buf).map_err(StoreError::Write)?;
        }
    }
    Ok(())
}

/// The writer under [`write_batches`], keeping the first I/O error it met: Arrow's
/// CSV writer reports one as text only.
struct Watched<'a> {
    out: &'a mut dyn Write,
    error: Option<std::io::Error>,
}

impl Watched<'_> {
    fn keep(&mut self, e: std::io::Error) -> std::io::Error {
        let copy = std::io::Error::new(e.kind(), e.to_string());
        if e.kind() != std::io::ErrorKind::Interrupted {
            self.error.get_or_insert(e);
        }
        copy
    }
}

impl Write for Watched<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.out.write(buf).map_err(|e| self.keep(e))
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush().map_err(|e| self.keep(e))
    }
}

/// Which columns a text format rewrites before Arrow's writer sees them.
#[derive(Clone, Copy, PartialEq)]
enum Shown {
    /// CSV: every non-scalar column as full text, binary as hex.
    Faithful,
    /// JSON: only binary needs rewriting (as hex); lists stay arrays.
    BinaryOnly,
}

/// `batch` with the columns `how` rewrites as text.
fn stringify(batch: &RecordBatch, how: Shown) -> Result<RecordBatch, StoreError> {
    let mut fields = Vec::new();
    let mut cols: Vec<ArrayRef> = Vec::new();
    for (f, col) in batch.schema().fields().iter().zip(batch.columns()) {
        let rewrite = match how {
            Shown::Faithful => is_binary(f.data_type()) || f.data_type().is_nested(),
            Shown::BinaryOnly => is_binary(f.data_type()),
        };
        if !rewrite {
            fields.push(f.as_ref().clone());
            cols.push(col.clone());
            continue;
        }
        let fmt = ArrayFormatter::try_new(col.as_ref(), &FormatOptions::default())
            .map_err(StoreError::Output)?;
        let values: StringArray = (0..col.len())
            .map(|i| (!col.is_null(i)).then(|| fmt.value(i).to_string()))
            .collect();
        fields.push(Field::new(f.name(), DataType::Utf8, true));
        cols.push(Arc::new(values));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).map_err(StoreError::Output)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use deltalake::arrow::array::{BinaryArray, Int64Array};

    pub(crate) fn batch() -> RecordBatch {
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
    fn a_closed_pipe_is_reported_as_one() {
        struct Closed;
        impl Write for Closed {
            fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
                Err(std::io::ErrorKind::BrokenPipe.into())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        for format in [OutputFormat::Table, OutputFormat::Csv, OutputFormat::Json] {
            let e = write_batches(&[batch()], format, &mut Closed).unwrap_err();
            assert!(e.is_broken_pipe(), "{format:?}: {e}");
        }
    }
}
