//! Read-only SQL over the store and the formats its results are written in.

use crate::error::StoreError;
use crate::memory::SHARED_EXHAUSTED;
use crate::session::{QueryLimits, SharedMemory};
use deltalake::arrow::array::{Array, ArrayData, ArrayRef, StringArray};
use deltalake::arrow::datatypes::{DataType, Field, Schema};
use deltalake::arrow::error::ArrowError;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::arrow::util::display::{ArrayFormatter, FormatOptions};
use deltalake::datafusion::error::DataFusionError;
use deltalake::datafusion::execution::context::SQLOptions;
use deltalake::datafusion::execution::memory_pool::{MemoryConsumer, MemoryReservation};
use deltalake::datafusion::prelude::{DataFrame, SessionContext};
use deltalake::parquet::arrow::ArrowWriter;
use futures::StreamExt;
use std::collections::HashSet;
use std::fmt;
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

/// Runs `query` refusing anything that writes (DDL, DML such as INSERT or COPY, and
/// session statements), and collects the result, within the session's
/// [`QueryLimits`]: the collected batches count against its memory pool, and the
/// whole call against its timeout. A result with no rows is one empty batch that
/// carries the schema.
pub async fn query_read_only(
    ctx: &SessionContext,
    query: &str,
) -> Result<Vec<RecordBatch>, StoreError> {
    let held = within_limits(ctx, async {
        let df = plan_read_only(ctx, query).await?;
        collect_bounded(ctx, df).await
    })
    .await?;
    Ok(held.batches)
}

/// Runs a plan from [`plan_read_only`] and collects its result, within the session's
/// [`QueryLimits`] as [`query_read_only`] does. For callers that need the plan's
/// schema before the rows (a Flight SQL endpoint announces it first).
pub async fn collect_read_only(
    ctx: &SessionContext,
    df: DataFrame,
) -> Result<Vec<RecordBatch>, StoreError> {
    Ok(collect_read_only_held(ctx, df).await?.batches)
}

/// A collected result, still counted in the memory pool of the session that
/// collected it (and in its [`SharedMemory`]) until it is dropped.
#[derive(Debug)]
pub struct HeldResult {
    /// The batches; a result with no rows is one empty batch that carries the schema.
    pub batches: Vec<RecordBatch>,
    /// The result's memory in the pool, freed when this is dropped.
    pub reservation: MemoryReservation,
}

/// [`collect_read_only`], the result kept counted against the session's memory
/// until the caller drops it: a server that streams the result on holds it that
/// long.
pub async fn collect_read_only_held(
    ctx: &SessionContext,
    df: DataFrame,
) -> Result<HeldResult, StoreError> {
    within_limits(ctx, collect_bounded(ctx, df)).await
}

/// Runs `run` under the session's timeout, and names a refused memory reservation
/// as the memory limit it hit.
async fn within_limits<T>(
    ctx: &SessionContext,
    run: impl std::future::Future<Output = Result<T, StoreError>>,
) -> Result<T, StoreError> {
    let limits = QueryLimits::of(ctx);
    let result = match limits.timeout {
        Some(t) => tokio::time::timeout(t, run)
            .await
            .map_err(|_| StoreError::Timeout(t))?,
        None => run.await,
    };
    let shared = SharedMemory::of(ctx);
    result.map_err(|e| match e {
        StoreError::Sql(df) => match memory_error(&df, limits, shared.as_ref()) {
            Some(e) => {
                tracing::debug!(detail = %df, "query stopped at a memory limit");
                e
            }
            None => StoreError::Sql(df),
        },
        other => other,
    })
}

/// The limit `e` is the refusal of, if it is one: the memory all queries share,
/// or the query's own (its memory, or its spill files).
fn memory_error(
    e: &DataFusionError,
    limits: QueryLimits,
    shared: Option<&SharedMemory>,
) -> Option<StoreError> {
    if let Some(shared) = shared {
        if e.to_string().contains(SHARED_EXHAUSTED) {
            return Some(StoreError::TotalMemory {
                limit: shared.limit(),
            });
        }
    }
    let limit = limits.memory?;
    let spilled = limit_reached(e)?;
    Some(StoreError::MemoryLimit { limit, spilled })
}

/// Whether `e` is the memory pool refusing a reservation (`Some(false)`) or the spill
/// directory reaching its bound (`Some(true)`; DataFusion passes that one up as text
/// inside an Arrow I/O error, so only its wording tells).
fn limit_reached(e: &DataFusionError) -> Option<bool> {
    if e.to_string().contains("max_temp_directory_size") {
        return Some(true);
    }
    matches!(e.find_root(), DataFusionError::ResourcesExhausted(_)).then_some(false)
}

/// The logical plan of `query`, refused ([`StoreError::ReadOnly`]) if the statement
/// would write: DDL, DML and session statements are all off.
pub async fn plan_read_only(ctx: &SessionContext, query: &str) -> Result<DataFrame, StoreError> {
    let opts = SQLOptions::new()
        .with_allow_ddl(false)
        .with_allow_dml(false)
        .with_allow_statements(false);
    ctx.sql_with_options(query, opts)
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
        })
}

/// Runs `df`, reserving the memory of each batch it yields in the session's pool, so
/// that a huge result stops at the limit instead of exhausting the machine.
async fn collect_bounded(ctx: &SessionContext, df: DataFrame) -> Result<HeldResult, StoreError> {
    let reservation = MemoryConsumer::new("query result").register(&ctx.runtime_env().memory_pool);
    let mut stream = df.execute_stream().await?;
    let mut seen = HashSet::new();
    let mut batches = Vec::new();
    while let Some(batch) = stream.next().await {
        let batch = batch?;
        reservation.try_grow(new_bytes(&batch, &mut seen))?;
        batches.push(batch);
    }
    if batches.is_empty() {
        batches.push(RecordBatch::new_empty(stream.schema()));
    }
    Ok(HeldResult {
        batches,
        reservation,
    })
}

/// Bytes of the buffers `batch` holds that no earlier batch of the result (recorded
/// in `seen`) holds already. Counting buffers, not rows, is what memory is: the
/// batches of a cross join share their frames, a slice holds its whole buffer, and
/// a view array's values live in data buffers that its rows only point into.
fn new_bytes(batch: &RecordBatch, seen: &mut HashSet<(usize, usize)>) -> usize {
    fn walk(data: &ArrayData, seen: &mut HashSet<(usize, usize)>) -> usize {
        let nulls = data.nulls().map(|n| n.buffer());
        let own: usize = data
            .buffers()
            .iter()
            .chain(nulls)
            .filter(|b| seen.insert((b.as_ptr() as usize, b.len())))
            .map(|b| b.len())
            .sum();
        own + data
            .child_data()
            .iter()
            .map(|c| walk(c, seen))
            .sum::<usize>()
    }
    batch
        .columns()
        .iter()
        .map(|c| walk(&c.to_data(), seen))
        .sum()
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

fn write_format(
    batches: &[RecordBatch],
    format: OutputFormat,
    out: &mut dyn Write,
) -> Result<(), StoreError> {
    let err = |e: ArrowError| StoreError::Output(e.to_string());
    match format {
        OutputFormat::Table => write_table(batches, out)?,
        OutputFormat::Csv => {
            let mut w = deltalake::arrow::csv::WriterBuilder::new()
                .with_header(true)
                .build(out);
            for b in batches {
                w.write(&stringify(b, Shown::Faithful)?).map_err(err)?;
            }
        }
        OutputFormat::Json => {
            let mut w = deltalake::arrow::json::ArrayWriter::new(out);
            for b in batches {
                w.write(&stringify(b, Shown::BinaryOnly)?).map_err(err)?;
            }
            w.finish().map_err(err)?;
        }
        OutputFormat::Parquet => {
            let schema = batches
                .first()
                .map(|b| b.schema())
                .unwrap_or_else(|| Arc::new(Schema::empty()));
            let mut buf = Vec::new();
            let parquet =
                |e: deltalake::parquet::errors::ParquetError| StoreError::Output(e.to_string());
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

/// Most characters a cell of the table format shows; longer values end in `…`.
pub const TABLE_CELL_MAX: usize = 60;

/// The table format, in time linear in what it prints: each cell is formatted only
/// up to [`TABLE_CELL_MAX`] characters, then the columns are padded to their widths.
fn write_table(batches: &[RecordBatch], out: &mut dyn Write) -> Result<(), StoreError> {
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    let Some(schema) = batches.first().map(|b| b.schema()) else {
        writeln!(out, "(0 rows)").map_err(StoreError::Write)?;
        return Ok(());
    };
    let header: Vec<String> = schema
        .fields()
        .iter()
        .map(|f| cell(|w| fmt::Write::write_str(w, f.name())))
        .collect();
    let mut body: Vec<Vec<String>> = Vec::with_capacity(rows);
    for b in batches {
        let columns = b
            .columns()
            .iter()
            .map(|c| ArrayFormatter::try_new(c.as_ref(), &FormatOptions::default()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| StoreError::Output(e.to_string()))?;
        for i in 0..b.num_rows() {
            body.push(
                b.columns()
                    .iter()
                    .zip(&columns)
                    .map(|(col, fmt)| table_cell(col.as_ref(), fmt, i))
                    .collect(),
            );
        }
    }
    let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
    for row in &body {
        for (w, c) in widths.iter_mut().zip(row) {
            *w = (*w).max(c.chars().count());
        }
    }
    let rule = widths
        .iter()
        .fold(String::from("+"), |s, w| s + &"-".repeat(w + 2) + "+")
        + "\n";
    let mut text = rule.clone();
    push_row(&mut text, &header, &widths);
    text.push_str(&rule);
    for row in &body {
        push_row(&mut text, row, &widths);
    }
    if !body.is_empty() {
        text.push_str(&rule);
    }
    text.push_str(&format!(
        "({rows} row{})\n",
        if rows == 1 { "" } else { "s" }
    ));
    out.write_all(text.as_bytes()).map_err(StoreError::Write)
}

/// One line of the table: `| a | b |`, each cell padded to its column's width.
fn push_row(text: &mut String, cells: &[String], widths: &[usize]) {
    text.push('|');
    for (c, w) in cells.iter().zip(widths) {
        text.push(' ');
        text.push_str(c);
        text.extend(std::iter::repeat_n(' ', w - c.chars().count() + 1));
        text.push('|');
    }
    text.push('\n');
}

/// A cell of the table format: empty for null, binary as its size, anything else
/// as text of at most [`TABLE_CELL_MAX`] characters.
fn table_cell(col: &dyn Array, formatter: &ArrayFormatter, i: usize) -> String {
    if col.is_null(i) {
        String::new()
    } else if is_binary(col.data_type()) {
        format!("<{} bytes>", binary_len(col, i))
    } else {
        cell(|w| fmt::Write::write_fmt(w, format_args!("{}", formatter.value(i))))
    }
}

/// What `write` writes, control characters escaped so a row stays one line, cut to
/// [`TABLE_CELL_MAX`] characters. Formatting stops once the cut is certain, so a
/// megabyte value costs no more than a short one.
fn cell(write: impl FnOnce(&mut BoundedText) -> fmt::Result) -> String {
    let mut text = BoundedText::default();
    // An error here is the bound being reached: what is written so far is the cell.
    let _ = write(&mut text);
    text.finish()
}

/// A `fmt::Write` that refuses more than one character past [`TABLE_CELL_MAX`].
#[derive(Default)]
struct BoundedText {
    text: String,
    chars: usize,
}

impl fmt::Write for BoundedText {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for c in s.chars() {
            if self.chars > TABLE_CELL_MAX {
                return Err(fmt::Error);
            }
            if c.is_control() {
                for e in c.escape_default() {
                    self.text.push(e);
                    self.chars += 1;
                }
            } else {
                self.text.push(c);
                self.chars += 1;
            }
        }
        Ok(())
    }
}

impl BoundedText {
    fn finish(mut self) -> String {
        if self.chars > TABLE_CELL_MAX {
            let cut = self
                .text
                .char_indices()
                .nth(TABLE_CELL_MAX - 1)
                .map_or(self.text.len(), |(i, _)| i);
            self.text.truncate(cut);
            self.text.push('…');
        }
        self.text
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Shown {
    /// CSV: every non-scalar column as full text, binary as hex.
    Faithful,
    /// JSON: only binary needs rewriting (as hex); lists stay arrays.
    BinaryOnly,
}

fn is_binary(t: &DataType) -> bool {
    matches!(
        t,
        DataType::Binary | DataType::LargeBinary | DataType::BinaryView
    )
}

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
            .map_err(|e| StoreError::Output(e.to_string()))?;
        let values: StringArray = (0..col.len())
            .map(|i| (!col.is_null(i)).then(|| fmt.value(i).to_string()))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::location::Store;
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

    fn text_batch(values: Vec<Option<String>>) -> RecordBatch {
        let schema = Arc::new(Schema::new(vec![Field::new("s", DataType::Utf8, true)]));
        RecordBatch::try_new(schema, vec![Arc::new(StringArray::from(values))]).unwrap()
    }

    fn table(batches: &[RecordBatch]) -> String {
        let mut out = Vec::new();
        write_batches(batches, OutputFormat::Table, &mut out).unwrap();
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn table_keeps_short_text_and_cuts_long_text() {
        let s = table(&[text_batch(vec![
            Some("abc".into()),
            Some("x".repeat(TABLE_CELL_MAX)),
            Some("y".repeat(TABLE_CELL_MAX + 1)),
        ])]);
        assert!(s.contains("| abc "), "{s}");
        assert!(
            s.contains(&format!("| {} |", "x".repeat(TABLE_CELL_MAX))),
            "{s}"
        );
        let cut = format!("| {}… |", "y".repeat(TABLE_CELL_MAX - 1));
        assert!(s.contains(&cut), "{s}");
        assert!(s.ends_with("(3 rows)\n"), "{s}");
    }

    #[test]
    fn table_output_of_a_megabyte_cell_is_bounded_by_the_cell_limit() {
        // Cost linear in what is printed: the megabyte is never formatted in full, and
        // what is printed does not grow with it.
        // A view array, as the store's strings are.
        let big = "é".repeat(1 << 20);
        let schema = Arc::new(Schema::new(vec![Field::new("s", DataType::Utf8View, true)]));
        let values = deltalake::arrow::array::StringViewArray::from(vec![Some(big), None]);
        let s = table(&[RecordBatch::try_new(schema, vec![Arc::new(values)]).unwrap()]);
        let line = s.lines().nth(3).unwrap();
        assert_eq!(line.chars().count(), TABLE_CELL_MAX + 4, "{line}");
        assert!(line.ends_with("… |"), "{line}");
        assert!(s.len() < 10 * TABLE_CELL_MAX * 4, "{} bytes", s.len());
    }

    #[test]
    fn table_keeps_each_row_on_one_line() {
        let s = table(&[text_batch(vec![Some("a\nb\tc".into())])]);
        assert!(s.contains("| a\\nb\\tc |"), "{s}");
        assert_eq!(s.lines().count(), 6, "{s}");
    }

    #[test]
    fn table_cuts_long_lists_too() {
        use deltalake::arrow::array::{Float64Builder, ListBuilder};
        let mut b = ListBuilder::new(Float64Builder::new());
        b.values().append_slice(&vec![1.5; 100_000]);
        b.append(true);
        let list = b.finish();
        let schema = Arc::new(Schema::new(vec![Field::new(
            "v",
            list.data_type().clone(),
            true,
        )]));
        let batch = RecordBatch::try_new(schema, vec![Arc::new(list)]).unwrap();
        let s = table(&[batch]);
        assert!(s.contains("[1.5, 1.5,") && s.contains("… |"), "{s}");
        assert!(s.len() < 1000, "{s}");
    }

    #[test]
    fn table_of_no_rows_shows_the_columns() {
        let s = table(&[RecordBatch::new_empty(batch().schema())]);
        assert!(
            s.contains("| n | img |") && s.ends_with("(0 rows)\n"),
            "{s}"
        );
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

    async fn session(limits: QueryLimits) -> (tempfile::TempDir, SessionContext) {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().display().to_string()).unwrap();
        let (ctx, _) = store
            .session_with_limits(Default::default(), limits)
            .await
            .unwrap();
        (dir, ctx)
    }

    #[tokio::test]
    async fn an_endless_query_stops_at_the_timeout() {
        let (_dir, ctx) = session(QueryLimits {
            memory: None,
            timeout: Some(std::time::Duration::from_millis(500)),
        })
        .await;
        for q in [
            "SELECT count(*) FROM generate_series(1, 100000000000)",
            "WITH RECURSIVE r(n) AS (SELECT 1 UNION ALL SELECT n + 1 FROM r) SELECT count(*) FROM r",
        ] {
            let e = query_read_only(&ctx, q).await.unwrap_err();
            assert!(matches!(e, StoreError::Timeout(_)), "{q}: {e}");
            assert_eq!(e.to_string(), "query timed out after 0.5 s");
        }
    }

    #[tokio::test]
    async fn a_query_over_the_memory_limit_is_refused() {
        let limit = crate::session::ByteSize(16 << 20);
        let (_dir, ctx) = session(QueryLimits {
            memory: Some(limit),
            timeout: Some(std::time::Duration::from_secs(120)),
        })
        .await;
        // An operator's state (a hash aggregate's groups), a collected result, and one
        // whose values live in the data buffers of a view array.
        for q in [
            "SELECT DISTINCT repeat('x', 100) || CAST(value AS VARCHAR) FROM generate_series(1, 2000000)",
            "SELECT repeat('x', 100) AS s FROM generate_series(1, 1000000)",
            "SELECT arrow_cast(repeat('x', 100000) || CAST(value AS VARCHAR), 'Utf8View') \
             FROM generate_series(1, 1000)",
        ] {
            let e = query_read_only(&ctx, q).await.unwrap_err();
            assert!(matches!(e, StoreError::MemoryLimit { .. }), "{q}: {e}");
            assert!(
                e.to_string().starts_with("query exceeded the memory limit of 16 MiB"),
                "{e}"
            );
        }
        // Within the limit the same session still answers.
        let b = query_read_only(&ctx, "SELECT count(*) FROM generate_series(1, 1000)")
            .await
            .unwrap();
        assert_eq!(b[0].num_rows(), 1);
    }

    #[tokio::test]
    async fn an_empty_result_keeps_its_schema() {
        let (_dir, ctx) = session(QueryLimits::default()).await;
        let b = query_read_only(&ctx, "SELECT 1 AS one WHERE false")
            .await
            .unwrap();
        assert_eq!(b.len(), 1);
        assert_eq!(b[0].schema().field(0).name(), "one");
    }
}
