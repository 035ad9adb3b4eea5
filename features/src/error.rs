//! Errors of the features stage.

use raid_store::StoreError;
use std::path::PathBuf;
use std::sync::Arc;
use thiserror::Error;

/// Errors loading an encoder or featurising frames.
#[derive(Debug, Error)]
pub enum FeatureError {
    /// The encoder spec file is missing, unreadable or invalid.
    #[error("encoder spec {path}: {source}")]
    Spec {
        /// The spec file.
        path: PathBuf,
        /// Why it cannot be read or used.
        source: SpecError,
    },
    /// The model file disagrees with its spec.
    #[error("model {path}: {reason}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What disagrees, and how.
        reason: String,
    },
    /// A file the spec names (the model or the projection) cannot be read.
    #[error("model {path}: {source}")]
    ModelFile {
        /// The file.
        path: PathBuf,
        /// Why it cannot be read.
        source: std::io::Error,
    },
    /// ONNX Runtime refuses the model file.
    #[error("model {path}: {source}")]
    Session {
        /// The model file.
        path: PathBuf,
        /// What ONNX Runtime says.
        source: ort::Error,
    },
    /// The projection file is no 2-D f32 `.npy`.
    #[error("model {path}: reading a 2-D f32 .npy: {source}")]
    Projection {
        /// The projection file.
        path: PathBuf,
        /// What `ndarray-npy` says (boxed: it is large).
        source: Box<ndarray_npy::ReadNpyError>,
    },
    /// ONNX Runtime could not be loaded or failed.
    #[error("ONNX Runtime: {0}")]
    Runtime(#[from] RuntimeError),
    /// The CUDA execution provider does not register.
    #[error("ONNX Runtime: CUDA execution provider: {0}")]
    Cuda(#[source] ort::Error),
    /// A frame or an encoder output was not what the encoder promised.
    #[error("episode {episode_id} step {step}, {field}: {reason}")]
    Frame {
        /// Episode of the offending step.
        episode_id: String,
        /// Index of the offending step in its episode.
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
    /// ONNX Runtime failed running the model on a batch.
    #[error("encoder {encoder}: {source}")]
    Inference {
        /// Name of the encoder that ran (its registry `name`).
        encoder: String,
        /// What ONNX Runtime says.
        source: ort::Error,
    },
    /// The model's output is no f32 tensor.
    #[error("encoder {encoder}: output `{output}`: {source}")]
    Output {
        /// Name of the encoder that ran (its registry `name`).
        encoder: String,
        /// The output's name in the model.
        output: String,
        /// What ONNX Runtime says.
        source: ort::Error,
    },
    /// The model's output does not pool to one vector per frame.
    #[error("encoder {encoder}: {source}")]
    Pool {
        /// Name of the encoder that ran (its registry `name`).
        encoder: String,
        /// How the output's shape disagrees.
        source: PoolError,
    },
    /// No encoder matches the given name, id or spec path.
    #[error("unknown encoder `{0}` (use `builtin`, a spec file, or a name/id from `encoders/`)")]
    UnknownEncoder(String),
    /// A pretrained encoder's name (`effnet-lite0`) before setup installed its model.
    #[error("encoder `{name}` is not installed: no spec at {searched} (run `{setup}`)")]
    NotInstalled {
        /// The pretrained encoder's name.
        name: String,
        /// Every place its spec was looked for, comma-separated.
        searched: String,
        /// The command that installs it.
        setup: &'static str,
    },
    /// A registry entry of a kind no [`crate::encoder::EncoderKind`] has.
    #[error("{id}: unknown encoder kind `{kind}` (known: {known})")]
    UnknownKind {
        /// The entry's encoder id.
        id: String,
        /// The kind it records.
        kind: String,
        /// The kinds there are, comma-separated.
        known: String,
    },
    /// An ONNX registry entry that lacks the spec to load it again.
    #[error("{0}: registered without a spec")]
    NoSpec(String),
    /// A registry entry does not parse.
    #[error("{path}: {source}")]
    Registry {
        /// The entry's path in the store (`encoders/<id>.json`).
        path: String,
        /// What serde says.
        source: serde_json::Error,
    },
    /// Several registered encoders share the name for the camera.
    #[error("encoder name `{name}` is ambiguous for camera {camera}: ids {}; pass an id", .ids.join(", "))]
    AmbiguousName {
        /// The `--encoder` name that matched several entries.
        name: String,
        /// The camera it was looked up for.
        camera: String,
        /// Every id registered under that name for the camera.
        ids: Vec<String>,
    },
    /// A camera that has no frame column in `steps`.
    #[error("unknown camera `{0}` (expected {known})", known = camera_names())]
    UnknownCamera(String),
    /// A store operation failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// The cameras with a frame column, comma-separated.
fn camera_names() -> String {
    raid_schemas::columns::CAMERAS
        .iter()
        .map(|(c, _)| *c)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Why a model output does not pool to one vector per frame.
#[derive(Debug, Error)]
pub enum PoolError {
    /// The output's first dimension is not the batch size.
    #[error("output has shape {dims:?} for a batch of {n}")]
    Batch {
        /// The output's shape.
        dims: Vec<usize>,
        /// Frames in the batch.
        n: usize,
    },
    /// The output's rank does not fit the pooling.
    #[error("output shape {dims:?} does not fit pooling `{pooling}`")]
    Shape {
        /// The output's shape.
        dims: Vec<usize>,
        /// The spec's pooling, as the spec names it (`none`, `mean`, `cls`).
        pooling: &'static str,
    },
}

/// Why an encoder spec file cannot be read or used.
#[derive(Debug, Error)]
pub enum SpecError {
    /// The file cannot be read.
    #[error(transparent)]
    Read(std::io::Error),
    /// A `.toml` spec does not parse.
    #[error(transparent)]
    Toml(toml::de::Error),
    /// A `.json` spec does not parse.
    #[error(transparent)]
    Json(serde_json::Error),
    /// A value parses but cannot work.
    #[error("`dim` must be positive")]
    Dim,
    /// A zero resize size.
    #[error("`resize.size` must be positive")]
    Size,
    /// A zero or non-finite normalisation std, by channel.
    #[error("`std[{0}]` must be a non-zero number")]
    Std(usize),
}

/// Why ONNX Runtime cannot be used. Cloneable: the process keeps the first failure
/// to load the library and returns it to every later caller.
#[derive(Debug, Clone, Error)]
pub enum RuntimeError {
    /// No library was found where it is looked up (see [`crate::runtime::locate`]).
    #[error(
        "libonnxruntime not found: run `make setup` (installs onnxruntime 1.32.0 into .venv) \
         or set ORT_DYLIB_PATH to a libonnxruntime.so"
    )]
    NotFound,
    /// The library was found but does not load.
    #[error("loading {}: {source}", path.display())]
    Load {
        /// The library.
        path: PathBuf,
        /// ort's error (shared: ort's errors are not `Clone`).
        source: Arc<ort::LoadDynamicError>,
    },
    /// The library loaded but its environment does not start.
    #[error("starting ONNX Runtime from {}: {source}", path.display())]
    Start {
        /// The library.
        path: PathBuf,
        /// ort's error (shared: ort's errors are not `Clone`).
        source: Arc<ort::Error>,
    },
    /// `--device cuda` with a library that has no CUDA execution provider.
    #[error(
        "--device cuda: this ONNX Runtime has no CUDA execution provider \
         (install onnxruntime-gpu and point ORT_DYLIB_PATH at its library)"
    )]
    NoCuda,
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
