//! Read-only SQL over the store ([`query`]) and the formats its results are
//! written in ([`format`], with the table format in [`table`]).

mod format;
mod query;
mod table;

pub use format::{write_batches, OutputFormat};
pub use query::{
    collect_read_only, collect_read_only_held, plan_read_only, query_read_only, HeldResult,
};
pub use table::TABLE_CELL_MAX;
