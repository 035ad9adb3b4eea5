//! Where things live inside a store root.

/// Name of the episodes table.
pub const EPISODES: &str = "episodes";
/// Name of the steps table.
pub const STEPS: &str = "steps";
/// Name of the features table.
pub const FEATURES: &str = "features";
/// Name of the per-episode normalisation statistics table.
pub const EPISODE_STATS: &str = "episode_stats";
/// Name of the transitions view.
pub const TRANSITIONS: &str = "transitions";

/// Every Delta table of the store, in dependency order.
pub const TABLES: &[&str] = &[EPISODES, STEPS, FEATURES, EPISODE_STATS];

/// Path of a Delta table relative to the store root.
pub fn table_path(name: &str) -> String {
    format!("tables/{name}")
}

/// Folder of encoder descriptions (`encoders/<encoder_id>.json`).
pub const ENCODERS_DIR: &str = "encoders";

/// Path of an encoder description relative to the store root.
pub fn encoder_path(encoder_id: &str) -> String {
    format!("{ENCODERS_DIR}/{encoder_id}.json")
}
