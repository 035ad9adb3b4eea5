//! Errors of the bank stage.

use raid_stats::StatsError;
use raid_store::StoreError;
use thiserror::Error;

/// Errors building, resolving, loading or querying a bank.
#[derive(Debug, Error)]
pub enum BankError {
    /// The selection asked for is impossible (unknown dataset, too few episodes...).
    #[error("bank selection: {0}")]
    Selection(String),
    /// The encoder's features do not cover the selection.
    #[error("features: {0}")]
    Features(String),
    /// A reference matches no snapshot, or several.
    #[error("bank reference `{reference}`: {reason}")]
    Ref {
        /// The reference as given.
        reference: String,
        /// Why it does not resolve.
        reason: String,
    },
    /// A stored snapshot fails verification (payload or manifest tampered with, truncated).
    #[error("bank {name}@{id}: {reason}")]
    Corrupt {
        /// Bank name.
        name: String,
        /// Snapshot id.
        id: String,
        /// What does not verify.
        reason: String,
    },
    /// A user-supplied argument is invalid.
    #[error("{0}")]
    Invalid(String),
    /// Statistics could not be merged.
    #[error(transparent)]
    Stats(#[from] StatsError),
    /// A store operation failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl From<deltalake::datafusion::error::DataFusionError> for BankError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        BankError::Store(StoreError::from(e))
    }
}

impl From<deltalake::arrow::error::ArrowError> for BankError {
    fn from(e: deltalake::arrow::error::ArrowError) -> Self {
        BankError::Store(StoreError::from(
            deltalake::datafusion::error::DataFusionError::ArrowError(Box::new(e), None),
        ))
    }
}
