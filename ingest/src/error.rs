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
    /// A source at a URI the store knows, whose bytes changed since it was
    /// ingested: added beside its old version, each episode would be in the store
    /// twice (and a bank could put one copy in training, the other in validation).
    #[error("{file}: changed since it was ingested (sha256 {} then, {} now; dataset `{dataset}`): a changed source is not added beside its old version; ingest it with --replace to supersede the old version's episodes with the new ones", raid_schemas::short_id(old), raid_schemas::short_id(new))]
    Changed {
        /// The source.
        file: String,
        /// sha256 of the version in the store.
        old: String,
        /// sha256 of the bytes found now.
        new: String,
        /// The dataset of the version in the store.
        dataset: String,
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
