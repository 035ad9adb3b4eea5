//! Errors of the statistics stage.

use raid_store::StoreError;
use thiserror::Error;

/// Errors computing, reading or merging normalisation statistics.
#[derive(Debug, Error)]
pub enum StatsError {
    /// Stored statistics or a user-supplied selection are unusable.
    #[error("{0}")]
    Invalid(String),
    /// A store operation failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl From<deltalake::datafusion::error::DataFusionError> for StatsError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        StatsError::Store(StoreError::from(e))
    }
}

impl From<deltalake::arrow::error::ArrowError> for StatsError {
    fn from(e: deltalake::arrow::error::ArrowError) -> Self {
        StatsError::Store(StoreError::from(
            deltalake::datafusion::error::DataFusionError::ArrowError(Box::new(e), None),
        ))
    }
}
