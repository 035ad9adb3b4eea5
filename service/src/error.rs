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
    // The stage and bank errors below carry their error's message and do not make
    // it their `source()`, so that printing the chain does not print it twice.
    /// The ingest stage failed as a whole (single bad files are reported, not fatal).
    #[error("ingest: {0}")]
    Ingest(raid_ingest::IngestError),
    /// The features stage failed.
    #[error("features: {0}")]
    Features(raid_features::FeatureError),
    /// The statistics stage failed.
    #[error("stats: {0}")]
    Stats(raid_stats::StatsError),
    /// A bank build or tag move failed.
    #[error("bank `{name}`: {error}")]
    Bank {
        /// The bank of the config.
        name: String,
        /// What went wrong.
        error: raid_bank::BankError,
    },
}

impl From<raid_ingest::IngestError> for ServiceError {
    fn from(e: raid_ingest::IngestError) -> Self {
        ServiceError::Ingest(e)
    }
}

impl From<raid_features::FeatureError> for ServiceError {
    fn from(e: raid_features::FeatureError) -> Self {
        ServiceError::Features(e)
    }
}

impl From<raid_stats::StatsError> for ServiceError {
    fn from(e: raid_stats::StatsError) -> Self {
        ServiceError::Stats(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The chain as the CLI prints it (`{:#}` of an `anyhow::Error`): each
    /// error's message, then its source's, and so on.
    fn chain(e: &dyn std::error::Error) -> String {
        let mut out = e.to_string();
        let mut next = e.source();
        while let Some(s) = next {
            out.push_str(&format!(": {s}"));
            next = s.source();
        }
        out
    }

    #[test]
    fn a_stage_error_prints_its_text_once() {
        let why = "task 3 has no episodes";
        let bank = ServiceError::Bank {
            name: "spatial".into(),
            error: raid_bank::BankError::Selection(why.into()),
        };
        let stats = ServiceError::from(raid_stats::StatsError::from(
            raid_store::StoreError::Object(why.into()),
        ));
        for e in [bank, stats] {
            let printed = chain(&e);
            assert_eq!(printed.matches(why).count(), 1, "{printed}");
        }
    }
}
