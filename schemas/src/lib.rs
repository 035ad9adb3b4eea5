//! Shared vocabulary of raidstore: Arrow schemas, column names, id types, the store
//! layout and the error types every stage agrees on.
#![warn(missing_docs)]

pub mod alignment;
pub mod bank;
pub mod columns;
pub mod error;
pub mod eval;
pub mod ids;
pub mod layout;
pub mod rebuild;
pub mod run;
pub mod schema;
pub mod shard;
pub mod tasks;

pub use alignment::Alignment;
pub use bank::{BankManifest, Protocol};
pub use deltalake::arrow;
pub use error::SchemaError;
pub use eval::EvalManifest;
pub use ids::{short_id, BankId, EncoderId, EpisodeId, RunId};
pub use rebuild::{BankChange, KnownFile, LeaseRecord, RebuildRecord};
pub use run::RunManifest;
pub use shard::{Shard, ShardError};
