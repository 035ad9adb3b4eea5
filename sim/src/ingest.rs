//! Simulator rollouts into the store: written as robomimic files (one per task,
//! into a folder kept for the user or a temporary one), ingested as a dataset
//! with `source_format = "sim"`, and given their episodes' normalisation
//! statistics. `raidstore sim collect` is [`collect_demos`]; `raidstore eval
//! --record` is [`record_evaluation`].

use crate::collect::{collect, write_rollouts, CollectError, CollectOptions, Collection};
use crate::eval::EvalReport;
use crate::rollout::Rollout;
use raid_ingest::SimRolloutReader;
use raid_ingest::{ingest_paths, CommitLimits, IngestError, IngestOptions, IngestReport};
use raid_stats::StatsError;
use raid_store::{Store, StoreError};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The `raidstore_source` attribute of the files `sim collect` writes.
pub const COLLECT_SOURCE: &str = "scripted expert (raidstore sim collect)";

/// What ingesting a set of rollouts did.
#[derive(Debug)]
pub struct Ingested {
    /// The robomimic files written (one per task) and what ingest made of each.
    pub report: IngestReport,
    /// Episodes that got their normalisation statistics (those new in the store).
    pub stats_added: usize,
}

/// A `sim collect` run: what the expert did and, when it kept any rollout, what
/// was ingested.
#[derive(Debug)]
pub struct Demos {
    /// Every attempt, task by task.
    pub collection: Collection,
    /// How many rollouts were kept (the solved ones, or all with `keep_failures`).
    pub kept: usize,
    /// The ingest of the kept rollouts (`None`: nothing was kept).
    pub ingested: Option<Ingested>,
}

/// Why rollouts could not reach the store.
#[derive(Debug, thiserror::Error)]
pub enum IngestRolloutsError {
    /// The expert's rollouts could not be collected.
    #[error("collecting")]
    Collect(#[source] CollectError),
    /// The store failed, or the kept files' folder is inside it.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// No temporary folder could be made for the files.
    #[error("creating a temporary folder")]
    TempDir(#[source] std::io::Error),
    /// The robomimic files could not be written.
    #[error(transparent)]
    Write(CollectError),
    /// Ingest failed as a whole (a file's own failure is in the report instead).
    #[error(transparent)]
    Ingest(#[from] IngestError),
    /// The new episodes' statistics could not be computed.
    #[error(transparent)]
    Stats(#[from] StatsError),
}

/// Runs the scripted expert as `opts` says and ingests the rollouts it keeps as
/// `dataset`, keeping their robomimic files in `hdf5_out` when given (a folder
/// outside the store).
pub async fn collect_demos(
    store: &Store,
    opts: &CollectOptions,
    dataset: &str,
    hdf5_out: Option<&Path>,
) -> Result<Demos, IngestRolloutsError> {
    if let Some(dir) = hdf5_out {
        raid_store::user_file::check_output_path(store, dir)?;
    }
    let collection =
        tokio::task::block_in_place(|| collect(opts)).map_err(IngestRolloutsError::Collect)?;
    let kept = collection.kept(opts.keep_failures);
    let provenance = [("raidstore_source".to_string(), COLLECT_SOURCE.to_string())];
    let ingested = ingest_rollouts(store, &kept, dataset, hdf5_out, &provenance).await?;
    Ok(Demos {
        kept: kept.len(),
        collection,
        ingested,
    })
}

/// Ingests the rollouts `report`'s evaluation recorded as the dataset its
/// manifest names; `None` when it recorded none.
pub async fn record_evaluation(
    store: &Store,
    report: &EvalReport,
) -> Result<Option<Ingested>, IngestRolloutsError> {
    let Some(dataset) = &report.manifest.recorded_dataset else {
        return Ok(None);
    };
    let rollouts: Vec<&Rollout> = report.rollouts.iter().collect();
    let source = format!(
        "closed-loop rollouts of run {}",
        report.manifest.subject.run_id
    );
    let provenance = [("raidstore_source".to_string(), source)];
    ingest_rollouts(store, &rollouts, dataset, None, &provenance).await
}

/// Writes `rollouts` as robomimic files (into `keep`, or a temporary folder) with
/// `provenance` as file attributes, ingests them as `dataset`, and computes the
/// new episodes' statistics; `None` when there is no rollout.
pub async fn ingest_rollouts(
    store: &Store,
    rollouts: &[&Rollout],
    dataset: &str,
    keep: Option<&Path>,
    provenance: &[(String, String)],
) -> Result<Option<Ingested>, IngestRolloutsError> {
    if rollouts.is_empty() {
        return Ok(None);
    }
    let tmp = tempfile::tempdir().map_err(IngestRolloutsError::TempDir)?;
    let dir: PathBuf = keep.map_or_else(|| tmp.path().to_path_buf(), Path::to_path_buf);
    let guard = raid_store::user_file::OutputGuard::of(store);
    let files =
        write_rollouts(&guard, &dir, rollouts, provenance).map_err(IngestRolloutsError::Write)?;
    let opts = IngestOptions {
        dataset: Some(dataset.to_string()),
        progress: true,
        batch: CommitLimits::default(),
        ..Default::default()
    };
    let report = ingest_paths(store, Arc::new(SimRolloutReader), &files, &opts).await?;
    // Statistics of the new episodes (a crash here is repaired by the next ingest
    // or `raidstore stats`: episodes without statistics get them then).
    let stats_added = raid_stats::fill_missing(store).await?;
    Ok(Some(Ingested {
        report,
        stats_added,
    }))
}
