//! Errors of the training stage.

use raid_bank::BankError;
use raid_store::StoreError;
use thiserror::Error;

/// What can go wrong in training, sweeps and checkpoints.
#[derive(Debug, Error)]
pub enum TrainError {
    /// The bank could not be resolved, read or verified.
    #[error(transparent)]
    Bank(#[from] BankError),
    /// The store could not be read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A training configuration a run cannot start with.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// libtorch refused an operation.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A sweep spec with an empty list of demos, seeds, models or protocols.
    #[error("a sweep needs at least one of each: --demos, --seeds, --models, --protocol")]
    EmptySweep,
    /// A sweep's record of a finished cell that does not parse.
    #[error("{path}: {error}")]
    Cell {
        /// Where the cell record was read from.
        path: String,
        /// Why it does not parse (in the message, not the `source()`, so that
        /// printing the chain does not print it twice).
        error: serde_json::Error,
    },
    /// The bank serves no transition to retrieve from.
    #[error("the bank serves no transitions, so nothing can be retrieved")]
    EmptyIndex,
    /// The bank has no training transition.
    #[error("the bank has no training transitions")]
    NoTrainTransitions,
    /// The bank has no validation transition.
    #[error("the bank has no validation transitions (build it with --val-fraction > 0)")]
    NoValTransitions,
    /// A camera with no frame column.
    #[error("unknown camera `{0}`")]
    UnknownCamera(String),
    /// `--device cuda` where libtorch sees no CUDA device.
    #[error("--device cuda: libtorch sees no CUDA device on this machine (tch::Cuda::is_available() is false)")]
    NoCuda,
    /// The loss stopped being a finite number.
    #[error("training diverged at epoch {epoch} (loss {loss}); lower --lr")]
    Diverged {
        /// The epoch (from 1) whose training loss was not finite.
        epoch: usize,
        /// That loss.
        loss: f64,
    },
    /// Inputs to `predict` whose lengths do not describe whole transitions.
    #[error(
        "predict: {f_t} + {f_next} feature values, {actions} neighbour actions, {sims} \
         similarities and {flags} flags do not describe {n} transitions (feat_dim {feat_dim}, k {k})"
    )]
    PredictShape {
        /// Length of the flat `f_t` given (n × feat_dim when whole).
        f_t: usize,
        /// Length of the flat `f_next` given (same as `f_t` when whole).
        f_next: usize,
        /// Values of the neighbours' actions.
        actions: usize,
        /// Neighbour similarities.
        sims: usize,
        /// Neighbour validity flags.
        flags: usize,
        /// Transitions `f_t` describes.
        n: usize,
        /// The checkpoint's feature width.
        feat_dim: usize,
        /// The checkpoint's neighbours per transition.
        k: usize,
    },
    /// A run folder that already holds the file a run would write.
    #[error("{0} already exists")]
    RunExists(String),
    /// A checkpoint that cannot be read.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// Where it was read from.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint whose safetensors header does not parse.
    #[error("checkpoint {path}: not a safetensors file: {error:?}")]
    CheckpointHeader {
        /// Where it was read from.
        path: String,
        /// Why the header does not parse.
        error: Box<safetensors::SafeTensorError>,
    },
    /// A checkpoint whose tensors cannot be read past its header.
    #[error("checkpoint {path}: {error:?}")]
    CheckpointTensors {
        /// Where it was read from.
        path: String,
        /// Why the tensors cannot be read.
        error: Box<safetensors::SafeTensorError>,
    },
    /// A checkpoint whose metadata entry is not the JSON its kind writes.
    #[error("checkpoint {path}: {error}")]
    CheckpointMeta {
        /// Where it was read from.
        path: String,
        /// Why the metadata does not parse.
        error: serde_json::Error,
    },
    /// A plot could not be drawn on its bitmap.
    #[error("plot {file}: {error:?}")]
    PlotDraw {
        /// The PNG being drawn.
        file: String,
        /// What the drawing backend refused.
        error: Box<DrawError>,
    },
    /// A drawn bitmap that does not have the size it was drawn at.
    #[error("plot {file}: buffer size")]
    PlotBuffer {
        /// The PNG being drawn.
        file: String,
    },
    /// A drawn plot could not be encoded as PNG.
    #[error("plot {file}: {error}")]
    PlotEncode {
        /// The PNG being drawn.
        file: String,
        /// Why encoding failed.
        error: Box<image::ImageError>,
    },
}

/// Why drawing on a bitmap failed (plotters' error of its bitmap backend).
pub type DrawError = plotters::drawing::DrawingAreaErrorKind<
    <plotters::backend::BitMapBackend<'static> as plotters::backend::DrawingBackend>::ErrorType,
>;

/// A training configuration (or a model name) that cannot be trained with.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// `--model` names no model.
    #[error("unknown model `{0}` (expected raid, raid-sa, direct or knn)")]
    UnknownModel(String),
    /// A trained model with 0 epochs.
    #[error("--epochs must be at least 1")]
    NoEpochs,
    /// Batches of 0 transitions.
    #[error("--batch must be at least 1")]
    NoBatch,
    /// 0 neighbours per transition.
    #[error("k must be at least 1")]
    NoNeighbours,
    /// A learning rate that is not a positive number.
    #[error("--lr must be positive, got {0}")]
    LearningRate(f64),
    /// A weight decay that is not a non-negative number.
    #[error("--weight-decay must be non-negative, got {0}")]
    WeightDecay(f64),
    /// A dropout probability outside [0, 1).
    #[error("{name} must be in [0, 1), got {value}")]
    Dropout {
        /// Which dropout (`trunk dropout`, `prior dropout`).
        name: &'static str,
        /// The probability given, outside [0, 1).
        value: f64,
    },
    /// A device other than `cpu` and `cuda`.
    #[error("--device must be cpu or cuda, got `{0}`")]
    Device(String),
}
