//! What one ingest run is asked to do: its dataset, URIs, batching and shard.

use raid_schemas::Shard;
use std::collections::HashMap;
use std::path::PathBuf;

/// Options of one ingest run.
#[derive(Debug, Clone, Default)]
pub struct IngestOptions {
    /// Dataset name for every source (inferred from each source when `None`).
    pub dataset: Option<String>,
    /// Draw a progress bar (only shown on a terminal).
    pub progress: bool,
    /// The URI to record for a file read from a local copy (an object fetched from
    /// a bucket): its `source_uri`. Other files record their canonical path.
    pub uris: HashMap<PathBuf, String>,
    /// How many sources one batch of commits carries.
    pub batch: CommitLimits,
    /// The part of the sources this run ingests: those whose sha256 it owns.
    pub shard: Shard,
    /// Let a source whose bytes changed since it was ingested at its URI supersede
    /// the old version (its episodes and all that derives from them are removed in
    /// the commit that adds the new ones); without it such a source is refused.
    pub replace: bool,
}

/// When a batch of staged sources is committed: once it holds `bytes` of staged data
/// or `files` sources, whichever comes first (and at the end of the run).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommitLimits {
    /// Bytes of the staged sources' data (their step files as written, and their
    /// other rows) that close a batch.
    pub bytes: u64,
    /// Staged sources that close a batch.
    pub files: usize,
}

/// Default [`CommitLimits::bytes`]: 64 MiB of data per commit. Per-commit overhead
/// is tens of milliseconds, so larger batches save nothing on files this size and
/// only delay the first commit, leaving a core idle while it fills.
pub const DEFAULT_COMMIT_BYTES: u64 = 64 << 20;
/// Default [`CommitLimits::files`].
pub const DEFAULT_COMMIT_FILES: usize = 64;

impl Default for CommitLimits {
    fn default() -> Self {
        CommitLimits {
            bytes: DEFAULT_COMMIT_BYTES,
            files: DEFAULT_COMMIT_FILES,
        }
    }
}
