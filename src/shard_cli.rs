//! `--shard I/N` and `--shards N`: which part of a sharded job this process runs.

use anyhow::Result;
use clap::Args;
use raid_schemas::shard::COMPLETION_INDEX_ENV;
use raid_schemas::Shard;

/// The shard flags of `ingest`, `features` and `sim collect`.
#[derive(Args, Debug, Clone, Default)]
pub struct ShardArgs {
    /// Run only shard I of N of the work (sources by sha256, steps by episode,
    /// simulator tasks by position); N processes, one per shard, do it all.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Run shard $JOB_COMPLETION_INDEX of N (a Kubernetes Indexed Job's pods).
    #[arg(long, value_name = "N", conflicts_with = "shard")]
    pub shards: Option<u32>,
}

impl ShardArgs {
    /// The shard this process runs (the whole job when neither flag is given).
    pub fn resolve(&self) -> Result<Shard> {
        let index = std::env::var(COMPLETION_INDEX_ENV).ok();
        Ok(Shard::resolve(self.shard, self.shards, index.as_deref())?)
    }
}
