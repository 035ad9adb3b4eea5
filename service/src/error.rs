//! Why a rebuild stopped.

use crate::lease::LeaseError;

/// A rebuild that could not run or finish. Every stage it ran before the failure
/// committed whole units only (sources, feature batches, snapshots), so the store
/// is never left half-written.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The pipeline file is unreadable or invalid; the message names the file and field.
    #[error("{0}")]
    Config(String),
    /// The lease is held by another rebuild, or was lost.
    #[error(transparent)]
    Lease(#[from] LeaseError),
    /// The rebuild was asked to stop (a shutting-down `serve`); it was abandoned
    /// with every commit so far whole, and its lease released.
    #[error("rebuild cancelled (the service is shutting down); every commit it made is whole")]
    Cancelled,
    /// The endpoint could not be served.
    #[error("serve: {0}")]
    Serve(String),
    /// A store operation failed.
    #[error(transparent)]
    Store(#[from] raid_store::StoreError),
    /// The ingest stage failed as a whole (single bad files are reported, not fatal).
    #[error("ingest: {0}")]
    Ingest(#[from] raid_ingest::IngestError),
    /// The features stage failed.
    #[error("features: {0}")]
    Features(#[from] raid_features::FeatureError),
    /// The statistics stage failed.
    #[error("stats: {0}")]
    Stats(#[from] raid_stats::StatsError),
    /// A bank build or tag move failed.
    #[error("bank `{name}`: {source}")]
    Bank {
        /// The bank of the config.
        name: String,
        /// What went wrong.
        source: raid_bank::BankError,
    },
}
