//! Errors of the store layer.

use crate::units::ByteSize;
use deltalake::arrow::error::ArrowError;
use std::path::PathBuf;
use std::time::Duration;
use thiserror::Error;

/// Errors opening, reading or committing to the store.
///
/// A variant that wraps another error shows its message and keeps it typed in a
/// field named `error`, which is not the variant's `source()`: the CLI prints an
/// error's chain, and would print that message twice.
#[derive(Debug, Error)]
pub enum StoreError {
    /// The store URL could not be understood.
    #[error("invalid store location `{location}`: {reason}")]
    Location {
        /// What the user passed.
        location: String,
        /// Why it is not usable.
        reason: String,
    },
    /// A store or object URL that does not parse.
    #[error("invalid store location `{location}`: {error}")]
    LocationUrl {
        /// What the user passed (a store or object URL).
        location: String,
        /// Why it does not parse.
        error: url::ParseError,
    },
    /// A local store folder that cannot be made absolute, created or resolved.
    #[error("invalid store location `{location}`: {error}")]
    LocationPath {
        /// What the user passed.
        location: String,
        /// Why the folder is not usable.
        error: std::io::Error,
    },
    /// A local store path that is not UTF-8 (the table layer addresses it by URL).
    #[error("invalid store location `{location}`: the path is not valid UTF-8")]
    PathNotUtf8 {
        /// What the user passed.
        location: String,
    },
    /// A table whose files do not hold its rows as they are (deletion vectors,
    /// column mapping), so it cannot be served as a plain listing of Parquet files.
    #[error(
        "table `{table}` at version {version} cannot be read as plain Parquet files: {reason}"
    )]
    NotListable {
        /// The table refused.
        table: String,
        /// Its Delta version.
        version: u64,
        /// What stands in the way.
        reason: String,
    },
    /// A local store path with a `%`, which the table layer would read as an escape.
    #[error(
        "invalid store location `{location}`: `%` in a local store path is not supported \
         (the table layer would read `{path}` as a different, percent-decoded path); \
         choose a path without `%`"
    )]
    PercentInPath {
        /// What the user passed.
        location: String,
        /// The absolute path that holds the `%`.
        path: String,
    },
    /// An output format other than table, csv, json and parquet.
    #[error("unknown format `{0}` (expected table, csv, json, parquet)")]
    UnknownFormat(String),
    /// A Delta Lake operation failed. Shown as one line: the chain of a Delta error
    /// repeats itself and a kernel error carries a backtrace (logged at debug level).
    #[error("table `{table}`: {}", one_line(error))]
    Delta {
        /// The table involved.
        table: String,
        /// The underlying error (not named `source`, so that it is not the error's
        /// `source()`: printing the chain would print its message again).
        error: Box<deltalake::DeltaTableError>,
    },
    /// A schema that the table layer cannot take as a Delta table's columns.
    #[error("table `{table}`: schema: {error}")]
    TableSchema {
        /// The table being created.
        table: String,
        /// Why the schema does not convert.
        error: Box<ArrowError>,
    },
    /// A SQL query failed to plan or run.
    #[error("{}", without_backtrace(&.0.to_string()))]
    Sql(Box<deltalake::datafusion::error::DataFusionError>),
    /// A query needed more memory (or spill space) than its session allows.
    #[error("query exceeded the memory limit of {limit}{}", if *.spilled { ", and its spill files the same size on disk" } else { "" })]
    MemoryLimit {
        /// The session's limit.
        limit: ByteSize,
        /// Whether the spill files reached the same bound after memory did.
        spilled: bool,
    },
    /// A query's memory reservation was refused because the queries running
    /// together hold the whole memory shared by all of them.
    #[error("the running queries together reached the total memory of {limit}; this query was stopped (retry it when fewer run)")]
    TotalMemory {
        /// The memory all queries share.
        limit: ByteSize,
    },
    /// A query ran longer than its session allows.
    #[error("query timed out after {}", seconds(.0))]
    Timeout(Duration),
    /// An output path lies inside the store, where writing could destroy a table.
    #[error("refusing to write output to {}: it is inside the store {store}; choose a path outside it", path.display())]
    OutputInStore {
        /// The output path as given.
        path: PathBuf,
        /// The store root.
        store: String,
    },
    /// A user-named output file could not be written (nothing was replaced).
    #[error("writing {}: {error}", path.display())]
    OutputFile {
        /// The output path as given.
        path: PathBuf,
        /// Why (not the error's `source()`, so the printed chain says it once).
        error: std::io::Error,
    },
    /// A user-named output folder that already holds something.
    #[error("{}: exists and is not empty; an export writes a new folder", path.display())]
    OutputNotEmpty {
        /// The output path as given.
        path: PathBuf,
    },
    /// A user-named output folder that is a file.
    #[error("{}: is a file, not a folder; an export writes a new folder", path.display())]
    OutputNotAFolder {
        /// The output path as given.
        path: PathBuf,
    },
    /// A statement that would write was refused.
    #[error("`raidstore sql` is read-only, statement refused ({0}); use the raidstore subcommands to change the store")]
    ReadOnly(String),
    /// The object store refused or failed an operation on an object of the store.
    #[error("object store: {0}")]
    ObjectStore(Box<object_store::Error>),
    /// A stored JSON object (a manifest, a tag, a report) that does not parse.
    #[error("object store: {path}: {error}")]
    StoredJson {
        /// The object's path relative to the store root.
        path: String,
        /// Why it does not parse.
        error: serde_json::Error,
    },
    /// An object listed a moment ago that was gone when read.
    #[error("object store: {path}: vanished while listing")]
    Vanished {
        /// The object's path relative to the store root.
        path: String,
    },
    /// Listing the objects under a remote prefix failed.
    #[error("object store: listing {url}: {error}")]
    RemoteList {
        /// The prefix listed.
        url: String,
        /// Why the listing failed.
        error: Box<object_store::Error>,
    },
    /// Reading a remote object failed.
    #[error("object store: fetching {url}: {error}")]
    RemoteFetch {
        /// The object read.
        url: String,
        /// Why the read failed.
        error: Box<object_store::Error>,
    },
    /// Writing a fetched remote object to its local file failed.
    #[error("object store: fetching {url}: {}: {error}", path.display())]
    RemoteFile {
        /// The object read.
        url: String,
        /// The local file written.
        path: PathBuf,
        /// Why the write failed.
        error: std::io::Error,
    },
    /// A remote object that arrived shorter or longer than it was listed.
    #[error("object store: fetching {url}: {written} bytes arrived of the {listed} listed")]
    RemoteSize {
        /// The object read.
        url: String,
        /// Bytes that arrived.
        written: u64,
        /// Bytes the listing announced.
        listed: u64,
    },
    /// A query result lacks a column the caller reads.
    #[error("query result has no column `{column}`")]
    NoColumn {
        /// The column asked for.
        column: String,
    },
    /// A query result's column that does not cast to the type the caller reads.
    #[error("column `{column}`: {error}")]
    ColumnType {
        /// The column read.
        column: String,
        /// Why the cast failed.
        error: Box<ArrowError>,
    },
    /// A row of a list column read as a fixed-width matrix with another length.
    #[error("column `{column}`, row {row}: {found} values, expected {expected}")]
    ColumnWidth {
        /// The column read.
        column: String,
        /// The row (0-based, within its batch).
        row: usize,
        /// Values the row holds.
        found: usize,
        /// The width asked for.
        expected: usize,
    },
    /// The rows of a catalog table (`banks`, `runs`, ...) do not make a batch of its
    /// schema.
    #[error("{table} table: {error}")]
    CatalogBatch {
        /// The catalog table.
        table: &'static str,
        /// Why the batch was refused.
        error: Box<ArrowError>,
    },
    /// A query that always returns one row returned none.
    #[error("{what}: no row")]
    NoRow {
        /// What the query asked for (`step counts`).
        what: &'static str,
    },
    /// Encoding query output (CSV, JSON, the table format) failed.
    #[error("writing output: {0}")]
    Output(ArrowError),
    /// Encoding query output as Parquet failed.
    #[error("writing output: {0}")]
    OutputParquet(deltalake::parquet::errors::ParquetError),
    /// Writing query output to its file or stream failed.
    #[error("writing output: {0}")]
    Write(std::io::Error),
}

impl StoreError {
    /// Wraps a Delta error with the table it concerns.
    pub fn delta(table: &str, source: deltalake::DeltaTableError) -> Self {
        tracing::debug!(table, error = ?source, "Delta error in full");
        StoreError::Delta {
            table: table.to_string(),
            error: Box::new(source),
        }
    }

    /// Whether this is a write to a pipe whose reader has gone (`raidstore sql | head`),
    /// which is how such a pipeline ends, not a failure.
    pub fn is_broken_pipe(&self) -> bool {
        matches!(self, StoreError::Write(e) if e.kind() == std::io::ErrorKind::BrokenPipe)
    }
}

/// The first line of `e` without a backtrace.
fn one_line(e: &deltalake::DeltaTableError) -> String {
    let text = e.to_string();
    text.lines()
        .next()
        .unwrap_or_default()
        .trim_end()
        .to_string()
}

/// `text` up to the backtrace a kernel error appends (`\n   0: frame`), if any.
fn without_backtrace(text: &str) -> String {
    let mut kept = Vec::new();
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("0: ") || t == "stack backtrace:" || t.starts_with("backtrace:") {
            break;
        }
        kept.push(line);
    }
    kept.join("\n")
}

/// `d` in seconds, without trailing zeros: `300 s`, `1.5 s`.
fn seconds(d: &Duration) -> String {
    let s = format!("{:.3}", d.as_secs_f64());
    format!("{} s", s.trim_end_matches('0').trim_end_matches('.'))
}

impl From<object_store::Error> for StoreError {
    fn from(e: object_store::Error) -> Self {
        StoreError::ObjectStore(Box::new(e))
    }
}

impl From<deltalake::datafusion::error::DataFusionError> for StoreError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        tracing::debug!(error = ?e, "DataFusion error in full");
        StoreError::Sql(Box::new(e))
    }
}

impl From<ArrowError> for StoreError {
    fn from(e: ArrowError) -> Self {
        // As DataFusion reports it, so the message is the same whichever layer failed.
        StoreError::from(deltalake::datafusion::error::DataFusionError::ArrowError(
            Box::new(e),
            None,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_store_error_stays_small_enough_to_return_unboxed() {
        // Large errors are boxed, so that every `Result` of the store (and of the
        // stages' errors that wrap it) stays cheap to return.
        let size = std::mem::size_of::<StoreError>();
        assert!(size <= 64, "StoreError is {size} bytes");
    }
}
