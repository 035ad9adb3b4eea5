//! Errors of the ingest stage. Every message names the file, the demo (or topic)
//! and the field, and says what was expected and what was found. A variant that
//! wraps another error keeps it typed in a field named `error` and prints it in
//! its own message (not as `source()`), so a printed chain says it once.

use raid_store::StoreError;
use thiserror::Error;

/// Errors reading, validating or committing a source.
#[derive(Debug, Error)]
pub enum IngestError {
    /// The file could not be opened or read at all.
    #[error("{file}: {message}")]
    Unreadable {
        /// The source file.
        file: String,
        /// What went wrong.
        message: String,
    },
    /// A field of the source is missing or malformed.
    #[error("{file}: {location}: {message}")]
    Invalid {
        /// The source file.
        file: String,
        /// Where inside the file, e.g. `data/demo_3/actions`.
        location: String,
        /// Expected vs found.
        message: String,
    },
    /// A directory or file could not be listed or read.
    #[error("{file}: {error}")]
    Io {
        /// The path.
        file: String,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// Arrow refused to build the source's rows into batches.
    #[error("{file}: cannot build Arrow batches: {error}")]
    Arrow {
        /// The source file.
        file: String,
        /// Arrow's error.
        error: deltalake::arrow::error::ArrowError,
    },
    /// The commit of the batch the source was staged in failed; nothing of the
    /// batch is visible, and the next run commits it anew.
    #[error("{file}: commit failed: {error}")]
    Commit {
        /// The source file.
        file: String,
        /// The batch's error, shared by every source of the batch.
        error: std::sync::Arc<IngestError>,
    },
    /// The store refused a read or a commit.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl IngestError {
    /// An [`IngestError::Invalid`] for `location` in `file`.
    pub fn invalid(file: &str, location: impl Into<String>, message: impl Into<String>) -> Self {
        IngestError::Invalid {
            file: file.to_string(),
            location: location.into(),
            message: message.into(),
        }
    }
}

/// The error of a batch that Arrow refused to build from `file`'s rows.
pub(crate) fn arrow_error(file: &str, e: deltalake::arrow::error::ArrowError) -> IngestError {
    IngestError::Arrow {
        file: file.to_string(),
        error: e,
    }
}
