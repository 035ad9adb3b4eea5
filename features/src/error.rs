//! Errors of the features stage.

use raid_store::StoreError;
use std::path::PathBuf;
use thiserror::Error;

/// Errors loading an encoder or featurising frames.
#[derive(Debug, Error)]
pub enum FeatureError {
    /// The encoder spec file is missing, unreadable or invalid.
    #[error("encoder spec {path}: {reason}")]
    Spec {
        /// The spec file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The model file is missing, unreadable or disagrees with its spec.
    #[error("model {path}: {reason}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// ONNX Runtime could not be loaded or failed.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    /// A frame or an encoder output was not what the encoder promised.
    #[error("episode {episode_id} step {step}, {field}: {reason}")]
    Frame {
        /// Episode of the offending step.
        episode_id: String,
        /// The step.
        step: i64,
        /// Column or output involved.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A batch-level problem with an encoder's input or output.
    #[error("encoder {encoder}: {reason}")]
    Encoder {
        /// Encoder name or id.
        encoder: String,
        /// What is wrong.
        reason: String,
    },
    /// No encoder matches the given name, id or spec path.
    #[error("unknown encoder `{0}` (use `builtin`, a spec file, or a name/id from `encoders/`)")]
    UnknownEncoder(String),
    /// A user-supplied argument is invalid.
    #[error("{0}")]
    Invalid(String),
    /// A store operation failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl From<deltalake::datafusion::error::DataFusionError> for FeatureError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        FeatureError::Store(StoreError::from(e))
    }
}

impl From<deltalake::arrow::error::ArrowError> for FeatureError {
    fn from(e: deltalake::arrow::error::ArrowError) -> Self {
        FeatureError::Store(StoreError::from(
            deltalake::datafusion::error::DataFusionError::ArrowError(Box::new(e), None),
        ))
    }
}
