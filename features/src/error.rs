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
    Runtime(#[from] RuntimeError),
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

/// Why ONNX Runtime cannot be used. Cloneable: the process keeps the first failure
/// to load the library and returns it to every later caller.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum RuntimeError {
    /// No library was found where it is looked up (see [`crate::runtime::locate`]).
    #[error(
        "libonnxruntime not found: run `make setup` (installs onnxruntime 1.32.0 into .venv) \
         or set ORT_DYLIB_PATH to a libonnxruntime.so"
    )]
    NotFound,
    /// The library was found but does not load.
    #[error("loading {}: {reason}", path.display())]
    Load {
        /// The library.
        path: PathBuf,
        /// ort's error, as text (ort's errors are not `Clone`).
        reason: String,
    },
    /// The library loaded but its environment does not start.
    #[error("starting ONNX Runtime from {}: {reason}", path.display())]
    Start {
        /// The library.
        path: PathBuf,
        /// ort's error, as text.
        reason: String,
    },
    /// `--device cuda` with a library that has no CUDA execution provider.
    #[error(
        "--device cuda: this ONNX Runtime has no CUDA execution provider \
         (install onnxruntime-gpu and point ORT_DYLIB_PATH at its library)"
    )]
    NoCuda,
    /// The CUDA execution provider does not register.
    #[error("CUDA execution provider: {0}")]
    Cuda(String),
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
