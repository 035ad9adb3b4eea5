//! raidstore's normalisation statistics: per-episode mergeable moments and
//! fixed-edge histograms (`episode_stats`), merged exactly for any selection of
//! episodes. Written at ingest (or by `raidstore stats`), read by `raidstore stats`
//! and by bank builds (train split only).
#![warn(missing_docs)]

pub mod episodes;
pub mod error;
pub mod histogram;
pub mod moments;
pub mod report;
pub mod summary;

pub use episodes::fill_missing;
pub use error::StatsError;
pub use report::{dataset_stats, merged_stats, StatsReport};
pub use summary::{DimStats, DimSummary, QUANTILES, STD_FLOOR};
