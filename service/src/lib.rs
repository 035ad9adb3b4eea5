//! The service around the stages: `raidstore rebuild`, which runs ingest →
//! features → stats → bank builds → tags incrementally from a pipeline file, under
//! a lease so that two rebuilds of one store never run at once.
#![warn(missing_docs)]

pub mod config;
pub mod error;
pub mod lease;
pub mod rebuild;

pub use config::PipelineConfig;
pub use error::ServiceError;
pub use lease::{Lease, LeaseError};
pub use rebuild::{rebuild, summary, RebuildOptions};
