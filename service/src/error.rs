//! Why a rebuild stopped.

use crate::lease::LeaseError;

/// A setting that is refused: the field as the user wrote it (`source[0].mapping`,
/// `--schedule`, `lease.ttl_seconds`, a source path) and why.
#[derive(Debug, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct FieldError {
    /// The setting, as its file or flag names it.
    pub field: String,
    /// What is wrong with it: the parser's or checker's own error where one said
    /// so (a `url::ParseError`, a `RegistryError`, ...), else a sentence.
    pub problem: Box<dyn std::error::Error + Send + Sync>,
}

impl FieldError {
    /// The error of `field`.
    pub fn new(
        field: impl Into<String>,
        problem: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        FieldError {
            field: field.into(),
            problem: problem.into(),
        }
    }
}

/// Why a pipeline file cannot be used; each names the file. (The wrapped errors
/// are kept typed in a field named `error` and printed in the message, not as
/// `source()`, so a printed chain says them once.)
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {error}")]
    Read {
        /// The pipeline file.
        file: String,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// The file is not UTF-8 text.
    #[error("{file}: not UTF-8: {error}")]
    NotUtf8 {
        /// The pipeline file.
        file: String,
        /// Where the text stops being UTF-8.
        error: std::str::Utf8Error,
    },
    /// The file is not valid TOML, or has a key or value serde refuses.
    #[error("{file}: {error}")]
    Toml {
        /// The pipeline file.
        file: String,
        /// The TOML parser's error, with the line.
        error: toml::de::Error,
    },
    /// A field fails a check serde cannot make.
    #[error("{file}: {error}")]
    Invalid {
        /// The pipeline file.
        file: String,
        /// The field and why.
        error: FieldError,
    },
}

/// What the endpoint or the cluster was doing when it failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ServeStep {
    /// Binding the listening address.
    Bind(String),
    /// Serving (the transport failed).
    Serving,
    /// Connecting to the Ballista scheduler at this URL.
    Cluster(String),
}

impl std::fmt::Display for ServeStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ServeStep::Bind(addr) => write!(f, "binding {addr}: "),
            ServeStep::Serving => Ok(()),
            ServeStep::Cluster(url) => write!(f, "cluster {url}: "),
        }
    }
}

impl ServiceError {
    /// An error of the endpoint or cluster while at `step`.
    pub fn serve(
        step: ServeStep,
        error: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        ServiceError::Serve {
            step,
            error: error.into(),
        }
    }
}

/// A rebuild that could not run or finish. Every stage it ran before the failure
/// committed whole units only (sources, feature batches, snapshots), so the store
/// is never left half-written.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The pipeline file is unreadable or invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A flag or setting outside a pipeline file is refused (`--schedule`, a token
    /// file, a source path, the lease's ttl).
    #[error(transparent)]
    Setting(#[from] FieldError),
    /// A source's reader cannot be made (its format's settings, or its mapping).
    #[error("source[{index}]: {error}")]
    Reader {
        /// The source's place in the pipeline file.
        index: usize,
        /// What the registry or the reader said.
        error: raid_ingest::registry::RegistryError,
    },
    /// A local file or folder the service needs cannot be made or read.
    #[error("{what}: {error}")]
    Io {
        /// What it was for.
        what: String,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// The lease is held by another rebuild, or was lost.
    #[error(transparent)]
    Lease(#[from] LeaseError),
    /// The rebuild was asked to stop (a shutting-down `serve`); it was abandoned
    /// with every commit so far whole, and its lease released.
    #[error("rebuild cancelled (the service is shutting down); every commit it made is whole")]
    Cancelled,
    /// The endpoint or the cluster could not be served or reached.
    #[error("serve: {step}{error}")]
    Serve {
        /// What it was doing.
        step: ServeStep,
        /// The transport's, Ballista's or the socket's error.
        error: Box<dyn std::error::Error + Send + Sync>,
    },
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
    /// A bank's encoder cannot be resolved (its spec file, name or id).
    #[error("bank `{name}`: features: {error}")]
    BankEncoder {
        /// The bank of the config.
        name: String,
        /// What the encoder registry said (boxed: it is large, and rare).
        error: Box<raid_features::FeatureError>,
    },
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
            error: raid_bank::BankError::Ref {
                reference: "spatial@nightly".into(),
                reason: why.into(),
            },
        };
        let stats = ServiceError::from(raid_stats::StatsError::from(
            raid_store::StoreError::ReadOnly(why.into()),
        ));
        for e in [bank, stats] {
            let printed = chain(&e);
            assert_eq!(printed.matches(why).count(), 1, "{printed}");
        }
    }
}
