//! Errors of the store layer.

use crate::session::ByteSize;
use std::path::PathBuf;
use std::time::Duration;
use thiserror::Error;

/// Errors opening, reading or committing to the store.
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
        /// The table.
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
    /// A size (`--memory-limit`) that does not parse.
    #[error("invalid size `{0}` (expected e.g. 4GiB, 512MB, 1048576)")]
    InvalidSize(String),
    /// A size below one byte.
    #[error("invalid size `{0}`: must be at least one byte")]
    SizeTooSmall(String),
    /// A duration (`--timeout`) that does not parse.
    #[error("invalid duration `{0}` (expected e.g. 300, 30s, 5m, 1h30m)")]
    InvalidDuration(String),
    /// A duration that is not more than zero.
    #[error("invalid duration `{0}`: must be more than zero")]
    DurationNotPositive(String),
    /// A size above the largest one accepted.
    #[error("invalid size `{given}`: too large (at most {max})")]
    SizeTooLarge {
        /// What the user passed.
        given: String,
        /// The largest size accepted.
        max: ByteSize,
    },
    /// A duration above the longest one accepted.
    #[error("invalid duration `{given}`: too long (at most {max})")]
    DurationTooLong {
        /// What the user passed.
        given: String,
        /// The longest duration accepted, as it would be written (`1000000h`).
        max: String,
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
    #[error("writing {}: {source}", path.display())]
    OutputFile {
        /// The output path as given.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A statement that would write was refused.
    #[error("`raidstore sql` is read-only, statement refused ({0}); use the raidstore subcommands to change the store")]
    ReadOnly(String),
    /// Reading or writing a named object failed.
    #[error("object store: {0}")]
    Object(String),
    /// A query result lacks a column or holds one of an unusable type.
    #[error("{0}")]
    Column(String),
    /// Writing query output failed.
    #[error("writing output: {0}")]
    Output(String),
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

impl From<deltalake::datafusion::error::DataFusionError> for StoreError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        tracing::debug!(error = ?e, "DataFusion error in full");
        StoreError::Sql(Box::new(e))
    }
}

impl From<deltalake::arrow::error::ArrowError> for StoreError {
    fn from(e: deltalake::arrow::error::ArrowError) -> Self {
        // As DataFusion reports it, so the message is the same whichever layer failed.
        StoreError::from(deltalake::datafusion::error::DataFusionError::ArrowError(
            Box::new(e),
            None,
        ))
    }
}
