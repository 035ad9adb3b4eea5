//! Normalisation statistics: per-episode mergeable moments and fixed-edge
//! histograms (`episode_stats`), merged for any selection of episodes.

pub mod episodes;
pub mod histogram;
pub mod moments;
pub mod report;
pub mod summary;

pub use episodes::fill_missing;
pub use report::{dataset_stats, merged_stats, StatsReport};
pub use summary::{DimStats, DimSummary, STD_FLOOR};
