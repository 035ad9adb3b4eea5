//! Errors of the statistics stage.

use raid_store::StoreError;
use thiserror::Error;

/// Errors computing, reading or merging normalisation statistics.
#[derive(Debug, Error)]
pub enum StatsError {
    /// Stored statistics whose histogram uses other bin edges than this version's
    /// (written by an older raidstore): they cannot merge with the others.
    #[error(
        "episode {episode}: histogram scheme `{found}` is not `{expected}`; run `raidstore stats --recompute`"
    )]
    OtherScheme {
        /// The episode whose statistics are stale.
        episode: String,
        /// The scheme they were written with.
        found: String,
        /// The scheme this version merges.
        expected: &'static str,
    },
    /// A row read from `episode_stats` lacks a column the statistics need.
    #[error("{table}: the rows read have no column `{column}`")]
    MissingColumn {
        /// The table read.
        table: String,
        /// The column expected.
        column: String,
    },
    /// A store operation failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

// DataFusion and Arrow errors convert as the store converts them (one place).
impl From<deltalake::datafusion::error::DataFusionError> for StatsError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        StatsError::Store(e.into())
    }
}

impl From<deltalake::arrow::error::ArrowError> for StatsError {
    fn from(e: deltalake::arrow::error::ArrowError) -> Self {
        StatsError::Store(e.into())
    }
}
