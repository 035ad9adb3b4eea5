//! The raidstore store: one root URL (local folder or `s3://bucket/prefix`) holding
//! versioned Delta tables, and a DataFusion session over all of them.
#![warn(missing_docs)]

pub mod catalog;
mod catalog_table;
pub mod cleanup;
pub mod columns;
pub mod error;
pub mod fault;
pub mod limits;
pub mod listing;
pub mod location;
mod memory;
pub mod objects;
pub mod output;
pub mod physical;
pub mod remote;
pub mod session;
pub mod sql;
pub mod tables;
pub mod units;
pub mod user_dir;
pub mod user_file;
pub mod views;

pub use error::StoreError;
pub use location::Store;
pub use session::SessionOptions;
pub use tables::{Appended, Claim, StagedFiles, TableFileWriter, TableInfo};

pub use deltalake;
pub use deltalake::datafusion;
