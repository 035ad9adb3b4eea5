//! Errors of the store layer.

use thiserror::Error;

/// Errors opening, reading or committing to the store.
#[derive(Debug, Error)]
pub enum StoreError {
    /// The store URL could not be understood.
    #[error("invalid store location `{location}`: {reason}")]
    Location {
        /// What the user passed.
        location: String,
        /// Why it is not usable.
        reason: String,
    },
    /// A Delta Lake operation failed.
    #[error("table `{table}`: {source}")]
    Delta {
        /// The table involved.
        table: String,
        /// The underlying error.
        #[source]
        source: Box<deltalake::DeltaTableError>,
    },
    /// A SQL query failed to plan or run.
    #[error("{0}")]
    Sql(Box<deltalake::datafusion::error::DataFusionError>),
    /// A statement that would write was refused.
    #[error("`raidstore sql` is read-only, statement refused ({0}); use the raidstore subcommands to change the store")]
    ReadOnly(String),
    /// Reading or writing a named object failed.
    #[error("object store: {0}")]
    Object(String),
    /// A query result lacks a column or holds one of an unusable type.
    #[error("{0}")]
    Column(String),
    /// Writing query output failed.
    #[error("writing output: {0}")]
    Output(String),
}

impl StoreError {
    /// Wraps a Delta error with the table it concerns.
    pub fn delta(table: &str, source: deltalake::DeltaTableError) -> Self {
        StoreError::Delta {
            table: table.to_string(),
            source: Box::new(source),
        }
    }
}

impl From<deltalake::datafusion::error::DataFusionError> for StoreError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        StoreError::Sql(Box::new(e))
    }
}
