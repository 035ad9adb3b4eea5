//! Error types shared by every stage.

use thiserror::Error;

/// Errors about the shared vocabulary (names, ids, layout).
#[derive(Debug, Error)]
pub enum SchemaError {
    /// A value that should be one of a fixed set was not.
    #[error("unknown {what} `{found}` (expected one of: {expected})")]
    Unknown {
        /// What kind of value it was.
        what: &'static str,
        /// The value found.
        found: String,
        /// The accepted values.
        expected: String,
    },
}
