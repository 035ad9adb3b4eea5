//! Where things live inside a store root.

/// Name of the episodes table.
pub const EPISODES: &str = "episodes";
/// Name of the steps table.
pub const STEPS: &str = "steps";
/// Name of the transitions view.
pub const TRANSITIONS: &str = "transitions";

/// Every Delta table of the store, in dependency order.
pub const TABLES: &[&str] = &[EPISODES, STEPS];

/// Path of a Delta table relative to the store root.
pub fn table_path(name: &str) -> String {
    format!("tables/{name}")
}
