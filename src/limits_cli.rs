//! The flags that bound one query, shared by `sql` and `serve`.

use clap::Args;
use raid_store::session::{ByteSize, QueryLimits};

/// `--memory-limit` and `--timeout`.
#[derive(Args)]
pub struct QueryLimitArgs {
    /// Most memory one query may hold (its operators, and its result until it is
    /// written or sent), and separately the most it may spill to disk: e.g. 512MB,
    /// 2GiB. A query that would pass it fails (over Flight SQL: RESOURCE_EXHAUSTED).
    #[arg(long, default_value = "4GiB")]
    memory_limit: ByteSize,
    /// Longest one query may run: seconds, or e.g. 30s, 5m, 1h.
    #[arg(long, default_value = "300s", value_parser = raid_store::session::parse_duration)]
    timeout: std::time::Duration,
}

impl QueryLimitArgs {
    /// The limits these flags give.
    pub fn limits(&self) -> QueryLimits {
        QueryLimits {
            memory: Some(self.memory_limit),
            timeout: Some(self.timeout),
        }
    }
}
