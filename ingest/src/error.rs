//! Errors of the ingest stage. Every message names the file, the demo (or topic)
//! and the field, and says what was expected and what was found.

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
    /// The commit of the batch the source was staged in failed; nothing of the
    /// batch is visible, and the next run commits it anew.
    #[error("{file}: commit failed: {message}")]
    Commit {
        /// The source file.
        file: String,
        /// The store's error.
        message: String,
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
