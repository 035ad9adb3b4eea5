//! Stage sequences that more than one front end runs, in one copy: the CLI, the
//! rebuild and the tests call these rather than chaining the stages themselves.

use crate::error::ServiceError;
use raid_ingest::{ingest_paths, IngestOptions, IngestReport, SourceReader};
use raid_store::Store;
use std::path::PathBuf;
use std::sync::Arc;

/// What [`ingest_with_stats`] did.
#[derive(Debug)]
pub struct Ingested {
    /// Each source's outcome.
    pub report: IngestReport,
    /// Episodes that got their normalisation statistics: the new ones, and any an
    /// earlier run left without.
    pub stats_added: usize,
}

/// `raidstore ingest`: ingests `paths` with `reader`, then gives every episode
/// without statistics its `episode_stats` row. A crash between the two is repaired
/// by the next ingest or `raidstore stats`, which fill in what is missing. The
/// statistics are filled even when some files failed (their episodes are not in
/// the store; the others' are).
pub async fn ingest_with_stats(
    store: &Store,
    reader: Arc<dyn SourceReader>,
    paths: &[PathBuf],
    opts: &IngestOptions,
) -> Result<Ingested, ServiceError> {
    let report = ingest_paths(store, reader, paths, opts).await?;
    let stats_added = raid_stats::fill_missing(store).await?;
    Ok(Ingested {
        report,
        stats_added,
    })
}
