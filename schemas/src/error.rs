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
        /// The value as given, not one of `expected`.
        found: String,
        /// The accepted values.
        expected: String,
    },
    /// A protocol name that is neither `honest` nor `paper`.
    #[error("unknown protocol `{0}` (expected honest or paper)")]
    UnknownProtocol(String),
    /// A bank or tag name with characters or a length not allowed.
    #[error("{kind} name `{name}`: use 1-64 letters, digits, `_`, `-` or `.` (not first)")]
    BadName {
        /// What the name names (`bank`, `tag`).
        kind: String,
        /// The name as given, refused.
        name: String,
    },
    /// The reserved name `tags`.
    #[error("{kind} name `tags` is reserved")]
    ReservedName {
        /// What the name names (`bank`, `tag`).
        kind: String,
    },
    /// A tag name that reads as a snapshot id or id prefix and would shadow it.
    #[error(
        "tag name `{tag}` looks like a snapshot id or id prefix (hex, {min}+ characters) and would shadow it; choose another",
        min = crate::ids::MIN_ID_PREFIX
    )]
    TagLooksLikeId {
        /// The tag name as given, refused.
        tag: String,
    },
}
