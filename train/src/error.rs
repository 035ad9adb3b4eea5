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
    /// A configuration or input that cannot be trained on.
    #[error("{0}")]
    Invalid(String),
    /// A checkpoint that cannot be read.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// Where it was read from.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A plot could not be drawn.
    #[error("plot {file}: {reason}")]
    Plot {
        /// The PNG being drawn.
        file: String,
        /// Why it failed.
        reason: String,
    },
}

/// A training configuration (or a model name) that cannot be trained with.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// `--model` names no model.
    #[error("unknown model `{0}` (expected raid, direct or knn)")]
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
        /// The value given.
        value: f64,
    },
    /// A device other than `cpu` and `cuda`.
    #[error("--device must be cpu or cuda, got `{0}`")]
    Device(String),
}
