//! The service around the stages: `raidstore rebuild`, which runs ingest →
//! features → stats → bank builds → tags incrementally from a pipeline file, under
//! a lease so that two rebuilds of one store never run at once; and `raidstore
//! serve`, a read-only Arrow Flight SQL endpoint with an in-process rebuild schedule.
#![warn(missing_docs)]

pub mod auth;
pub mod cluster;
pub mod config;
pub mod error;
pub mod flight;
pub mod health;
pub mod lease;
pub mod live;
mod messages;
pub mod rebuild;
mod remote_datasets;
pub mod schedule;
pub mod serve;
mod sources;
pub mod workflows;

pub use config::PipelineConfig;
pub use error::ServiceError;
pub use lease::{Lease, LeaseError};
pub use rebuild::{rebuild, summary, RebuildOptions};
pub use schedule::{Schedule, SystemClock};
pub use serve::{serve, terminated, ScheduledRebuild, ServeOptions};
