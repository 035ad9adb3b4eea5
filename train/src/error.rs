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
