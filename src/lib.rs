//! raidstore's command line. The binary `raidstore` runs every command that needs
//! no libtorch and hands the others to `raidstore-torch` (src/bin/raidstore-torch),
//! which shares this library's helpers.
#![warn(missing_docs)]

pub mod bank_cli;
pub mod cli;
pub mod cluster_cli;
pub mod export_cli;
pub mod features_cli;
pub mod flags;
pub mod forward;
pub mod ingest_cli;
pub mod limits_cli;
pub mod out;
pub mod process;
pub mod service_cli;
pub mod shard_cli;
