//! The batch committer: staged sources committed in batches, each source atomically.

use super::options::CommitLimits;
use super::report::FileOutcome;
use super::staged::{Batches, StagedSource};
use crate::error::{arrow_error, IngestError};
use crate::supersede::{self, Superseded};
use deltalake::arrow::array::RecordBatch;
use raid_schemas::columns::steps as s;
use raid_schemas::layout::{EPISODES, SOURCES, STEPS};
use raid_store::fault;
use raid_store::session::sql_in_list;
use raid_store::{Appended, Claim, Store};
use serde_json::{json, Value};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// The outcome of each source of one committed batch: its place in the run, its
/// sha256 and what happened.
type BatchOutcomes = Vec<(usize, String, FileOutcome)>;

/// Collects staged sources into batches and commits each batch on a task of its
/// own, so the next batch is read and staged meanwhile. One batch is in flight at
/// a time, so batches land in the order they were staged.
pub(super) struct BatchCommitter {
    store: Store,
    mode: BatchMode,
    staged: Vec<StagedSource>,
    staged_bytes: u64,
    in_flight: Option<(HashSet<String>, tokio::task::JoinHandle<BatchOutcomes>)>,
}

impl BatchCommitter {
    pub(super) fn new(store: &Store, orphans_possible: bool, replace: bool) -> Self {
        BatchCommitter {
            store: store.clone(),
            mode: BatchMode {
                orphans_possible,
                replace,
            },
            staged: Vec::new(),
            staged_bytes: 0,
            in_flight: None,
        }
    }

    /// Whether a source with these bytes is staged or being committed.
    pub(super) fn holds(&self, sha256: &str) -> bool {
        self.staged.iter().any(|s| s.sha256 == sha256)
            || self
                .in_flight
                .as_ref()
                .is_some_and(|(shas, _)| shas.contains(sha256))
    }

    pub(super) fn stage(&mut self, index: usize, path: &Path, sha256: String, batches: Batches) {
        self.staged_bytes += batches.staged_bytes();
        self.staged.push(StagedSource {
            index,
            path: path.to_path_buf(),
            sha256,
            batches,
        });
    }

    pub(super) fn is_full(&self, limits: &CommitLimits) -> bool {
        self.staged.len() >= limits.files.max(1) || self.staged_bytes >= limits.bytes
    }

    /// Waits for the batch in flight, then starts committing the staged one.
    pub(super) async fn send(
        &mut self,
        files: &mut [(PathBuf, Option<FileOutcome>)],
        known: &mut HashSet<String>,
    ) {
        self.wait(files, known).await;
        if self.staged.is_empty() {
            return;
        }
        let staged = std::mem::take(&mut self.staged);
        self.staged_bytes = 0;
        let shas = staged.iter().map(|s| s.sha256.clone()).collect();
        let store = self.store.clone();
        let mode = self.mode;
        let task = tokio::spawn(async move { commit_batch(&store, staged, mode).await });
        self.in_flight = Some((shas, task));
    }

    /// Commits everything staged and waits until it has landed (or failed).
    pub(super) async fn drain(
        &mut self,
        files: &mut [(PathBuf, Option<FileOutcome>)],
        known: &mut HashSet<String>,
    ) {
        self.send(files, known).await;
        self.wait(files, known).await;
    }

    /// Waits for the batch in flight and records its outcomes.
    async fn wait(
        &mut self,
        files: &mut [(PathBuf, Option<FileOutcome>)],
        known: &mut HashSet<String>,
    ) {
        let Some((_, task)) = self.in_flight.take() else {
            return;
        };
        let outcomes = task.await.expect("ingest commit task panicked");
        for (index, sha256, outcome) in outcomes {
            if !matches!(outcome, FileOutcome::Failed(_)) {
                known.insert(sha256);
            }
            files[index].1 = Some(outcome);
        }
    }
}

/// The claim every commit of one source carries, in `steps` and in `episodes`.
fn source_claim(sha256: &str) -> Claim {
    Claim::new(format!("raidstore.ingest.source.{sha256}"), None)
}

/// Commits one batch of sources: all their steps in one commit, their `sources`
/// rows in a second, then all their episodes rows, the commit point (the views
/// show steps and sources only of committed episodes), in a third. Each source's
/// rows carry the source's own claim in every commit, so of two writers of one
/// source exactly one lands each of its rows, while the other sources of either
/// batch land as usual; a run that finds a source's steps already claimed (by a
/// writer still running, or one that died between the commits) commits the rest
/// over them, rolling the source forward. A failed commit fails every source of the
/// batch, and the next run commits them anew.
async fn commit_batch(store: &Store, staged: Vec<StagedSource>, mode: BatchMode) -> BatchOutcomes {
    fault::pause_at(fault::INGEST_BEFORE_COMMIT);
    fault::abort_at(fault::INGEST_BEFORE_COMMIT);
    match commit_tables(store, &staged, mode).await {
        Ok(outcomes) => staged
            .into_iter()
            .zip(outcomes)
            .map(|(s, o)| (s.index, s.sha256, o))
            .collect(),
        Err(e) => {
            let e = std::sync::Arc::new(e);
            staged
                .into_iter()
                .map(|s| {
                    let err = IngestError::Commit {
                        file: s.path.display().to_string(),
                        error: e.clone(),
                    };
                    (s.index, s.sha256, FileOutcome::Failed(err))
                })
                .collect()
        }
    }
}

/// How a run commits its batches.
#[derive(Debug, Clone, Copy)]
struct BatchMode {
    /// Whether the store may hold steps of uncommitted episodes (an ingest that died).
    orphans_possible: bool,
    /// Whether a source supersedes every other version at its URI, not only the
    /// salvaged ones (`IngestOptions::replace`).
    replace: bool,
}

/// The three commits of [`commit_batch`]; the outcome of each source, in order. A
/// source at the URI of a salvaged source (or of any other version, when
/// replacing) supersedes it: its `episodes` commit removes the old version's
/// episodes, and the rest of it goes right after.
async fn commit_tables(
    store: &Store,
    staged: &[StagedSource],
    mode: BatchMode,
) -> Result<Vec<FileOutcome>, IngestError> {
    let shas: Vec<&str> = staged.iter().map(|s| s.sha256.as_str()).collect();
    let uris: Vec<&str> = staged.iter().map(|s| s.batches.uri.as_str()).collect();
    let mut meta = commit_meta(&shas, &uris);
    // Decided against the episodes committed now; the removal itself is decided
    // again against the version the `episodes` commit lands on.
    let salvaged = supersede::superseded_at(store, (&uris, &shas), mode.replace).await?;
    let old: Vec<&[Superseded]> = staged
        .iter()
        .map(|s| salvaged.get(&s.batches.uri).map_or(&[][..], Vec::as_slice))
        .collect();
    let (sources, episodes) = lineage_rows(staged, &old)?;
    if mode.orphans_possible {
        for s in staged {
            // Steps of this source left without a claim were written by a version
            // before claims and are an interrupted ingest's: remove them first.
            store
                .delete_unless_claimed(
                    STEPS,
                    &sql_in_list(s::EPISODE_ID, &s.batches.episode_ids),
                    Some(&source_claim(&s.sha256).app_id),
                )
                .await?;
        }
    }
    // Stale here means another writer's steps of that very source are in already
    // (its staged files are removed).
    let mut claims = source_claims(staged);
    let files = staged.iter().map(|s| s.batches.steps.clone()).collect();
    store
        .commit_staged_units(STEPS, &mut claims, files, meta.clone())
        .await?;
    fault::abort_at(fault::INGEST_BETWEEN_COMMITS);
    let mut claims = source_claims(staged);
    store
        .append_claimed_units(SOURCES, &mut claims, sources, meta.clone())
        .await?;
    let superseding: Vec<&str> = old
        .iter()
        .flat_map(|o| o.iter())
        .map(|o| o.sha256.as_str())
        .collect();
    if !superseding.is_empty() {
        meta.insert("raidstore.supersedes".to_string(), json!(superseding));
    }
    let mut claims = source_claims(staged);
    let replaced = old.iter().map(|o| supersede::replaced(o)).collect();
    let landed = store
        .append_claimed_units_replacing(EPISODES, &mut claims, episodes, replaced, meta)
        .await?;
    let mut outcomes = Vec::with_capacity(staged.len());
    for ((s, appended), old) in staged.iter().zip(landed).zip(old) {
        outcomes.push(match appended {
            Appended::Committed(version) => {
                remove_superseded(store, old).await;
                FileOutcome::Ingested {
                    episodes: s.batches.episode_ids.len(),
                    steps: s.batches.n_steps,
                    version,
                    superseded: old.iter().map(|o| o.sha256.clone()).collect(),
                }
            }
            Appended::Stale(_) => FileOutcome::AlreadyIngested {
                sha256: s.sha256.clone(),
            },
        });
    }
    Ok(outcomes)
}

/// The commit info of a batch of sources.
fn commit_meta(shas: &[&str], uris: &[&str]) -> HashMap<String, Value> {
    HashMap::from([
        ("raidstore.operation".to_string(), json!("ingest")),
        ("raidstore.source_sha256".to_string(), json!(shas)),
        ("raidstore.source_uri".to_string(), json!(uris)),
        (
            "raidstore.version".to_string(),
            json!(env!("CARGO_PKG_VERSION")),
        ),
    ])
}

/// The rows of `sources` and of `episodes` each staged source commits, one unit
/// per source, recording in `attrs` the salvaged sources `old[i]` it supersedes.
#[allow(clippy::type_complexity)]
fn lineage_rows(
    staged: &[StagedSource],
    old: &[&[Superseded]],
) -> Result<(Vec<Vec<RecordBatch>>, Vec<Vec<RecordBatch>>), IngestError> {
    let (mut sources, mut episodes) = (Vec::new(), Vec::new());
    for (s, old) in staged.iter().zip(old) {
        let err = |e| arrow_error(&s.path.display().to_string(), e);
        sources.push(vec![
            supersede::source_row(&s.batches.source, old).map_err(err)?
        ]);
        episodes.push(vec![
            supersede::episode_rows(&s.batches.episodes, old).map_err(err)?
        ]);
    }
    Ok((sources, episodes))
}

/// Removes the rest of each superseded source (its episodes went with the commit
/// that superseded it). A failure leaves rows no committed episode owns, which
/// the next ingest finds and removes: it is logged, not the source's failure.
async fn remove_superseded(store: &Store, old: &[Superseded]) {
    for o in old {
        if let Err(e) = supersede::remove_rest(store, o).await {
            tracing::warn!(
                "superseded source {}: its rows are hidden but not yet removed ({e}); \
                 the next ingest removes them",
                o.sha256
            );
        }
    }
}

/// The claim of each staged source, in order.
fn source_claims(staged: &[StagedSource]) -> Vec<Claim> {
    staged.iter().map(|s| source_claim(&s.sha256)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batches::{steps_batch, SourceInfo};
    use crate::job::stage::source_rows;
    use crate::job::testing::{count, episode};
    use crate::source::{EpisodeSummary, SourceMeta, StepChunk};
    use raid_store::output::query_read_only;
    use raid_store::session::{has_uncommitted_steps, RAW_SOURCES, RAW_STEPS};
    use raid_store::SessionOptions;

    /// Whether the plan of `SELECT * FROM steps` filters by the episodes table.
    async fn steps_filtered(store: &Store) -> bool {
        let ctx = store.session(SessionOptions::default()).await.unwrap();
        let b = query_read_only(&ctx, "EXPLAIN SELECT * FROM steps")
            .await
            .unwrap();
        let text = deltalake::arrow::util::pretty::pretty_format_batches(&b)
            .unwrap()
            .to_string();
        text.contains("Semi")
    }

    fn info(sha: &str) -> SourceInfo {
        SourceInfo {
            uri: "mem".into(),
            sha256: sha.into(),
            format: "test",
        }
    }

    /// The `steps` rows of the one episode of source `sha`.
    fn steps_rows(sha: &str) -> RecordBatch {
        let ep = episode("demo_0");
        let chunk = StepChunk {
            demo_key: &ep.meta.demo_key,
            first: 0,
            total: ep.steps.len,
            steps: ep.steps.clone(),
        };
        steps_batch(&info(sha), chunk).unwrap()
    }

    /// The `sources` and `episodes` rows of source `sha`: one episode of 3 steps.
    fn rows_of(sha: &str, attrs: Value) -> Batches {
        let meta = SourceMeta {
            attrs,
            episodes: vec![EpisodeSummary {
                meta: episode("demo_0").meta,
                len: 3,
            }],
        };
        source_rows(&info(sha), "mem", 3, meta).unwrap()
    }

    /// Source `sha`, one episode of 3 steps, its steps staged in `store`.
    async fn source(store: &Store, sha: &str) -> Batches {
        let rows = rows_of(sha, json!({ "file": "level" }));
        let batch = steps_rows(sha);
        let mut w = store.table_file_writer(STEPS);
        w.write(batch).await.unwrap();
        Batches {
            steps: w.finish().await.unwrap(),
            ..rows
        }
    }

    /// Commits the sources `shas` as one batch, as a run that planned now would.
    async fn commit_sources(store: &Store, shas: &[&str]) -> Vec<FileOutcome> {
        let ctx = store.session(SessionOptions::default()).await.unwrap();
        let orphans_possible = has_uncommitted_steps(&ctx).await.unwrap();
        let mut staged = Vec::new();
        for (index, sha) in shas.iter().enumerate() {
            staged.push(StagedSource {
                index,
                path: PathBuf::from("mem"),
                sha256: sha.to_string(),
                batches: source(store, sha).await,
            });
        }
        let mode = BatchMode {
            orphans_possible,
            replace: false,
        };
        let outcomes = commit_batch(store, staged, mode).await;
        outcomes.into_iter().map(|(_, _, o)| o).collect()
    }

    /// [`commit_sources`] of one source.
    async fn commit_one(store: &Store, sha: &str) -> FileOutcome {
        commit_sources(store, &[sha]).await.remove(0)
    }

    #[tokio::test]
    async fn a_batch_lands_in_one_commit_per_table_and_leaves_out_a_source_another_writer_landed() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        commit_one(&store, "b").await;
        let before = store.current_table(EPISODES).await.unwrap().unwrap();
        let outcomes = commit_sources(&store, &["a", "b", "c"]).await;
        let versions: Vec<_> = outcomes
            .iter()
            .map(|o| match o {
                FileOutcome::Ingested { version, .. } => Some(*version),
                _ => None,
            })
            .collect();
        let next = before.version().unwrap() + 1;
        assert_eq!(versions, [Some(next), None, Some(next)], "{outcomes:?}");
        assert!(matches!(outcomes[1], FileOutcome::AlreadyIngested { .. }));
        assert_eq!(count(&store, RAW_STEPS).await, 9, "b's steps once");
        assert_eq!(count(&store, EPISODES).await, 3);
        let files = std::fs::read_dir(dir.path().join("tables/steps"))
            .unwrap()
            .flatten()
            .filter(|e| e.path().extension().is_some_and(|x| x == "parquet"))
            .count();
        assert_eq!(files, 3, "the staged file of b's second copy is removed");
    }

    #[tokio::test]
    async fn a_source_killed_between_its_commits_is_rolled_forward_once() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        // A run that died after committing its claimed steps and sources row, before
        // its episodes row.
        let rows = rows_of("abc", json!({}));
        for (table, rows) in [(STEPS, steps_rows("abc")), (SOURCES, rows.source)] {
            let rows = vec![rows];
            let mut claim = source_claim("abc");
            store
                .append_claimed(table, &mut claim, rows, HashMap::new())
                .await
                .unwrap();
        }
        assert_eq!(count(&store, RAW_STEPS).await, 3);
        assert_eq!(count(&store, STEPS).await, 0, "orphan steps are invisible");
        assert_eq!(count(&store, RAW_SOURCES).await, 1);
        assert_eq!(count(&store, SOURCES).await, 0, "so is the orphan source");
        assert_eq!(count(&store, "transitions").await, 0);
        assert!(
            steps_filtered(&store).await,
            "hidden by the episodes filter"
        );
        let outcome = commit_one(&store, "abc").await;
        assert!(matches!(
            outcome,
            FileOutcome::Ingested {
                episodes: 1,
                steps: 3,
                ..
            }
        ));
        assert_eq!(
            count(&store, RAW_STEPS).await,
            3,
            "the claimed steps are reused"
        );
        assert_eq!(count(&store, STEPS).await, 3);
        assert_eq!(count(&store, EPISODES).await, 1);
        assert_eq!(
            count(&store, RAW_SOURCES).await,
            1,
            "the claimed row is reused"
        );
        assert_eq!(count(&store, SOURCES).await, 1);
        assert!(
            !steps_filtered(&store).await,
            "every step is committed: no filter to pay for"
        );
    }

    #[tokio::test]
    async fn a_second_writer_of_a_committed_source_adds_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        commit_one(&store, "abc").await;
        // A writer that planned before the first one committed.
        let late = commit_one(&store, "abc").await;
        assert!(
            matches!(late, FileOutcome::AlreadyIngested { .. }),
            "{late:?}"
        );
        assert_eq!(count(&store, RAW_STEPS).await, 3);
        assert_eq!(count(&store, EPISODES).await, 1);
    }

    #[tokio::test]
    async fn unclaimed_orphans_of_an_older_version_are_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        // Steps an earlier version wrote without a claim, then died.
        let rows = vec![steps_rows("abc")];
        store.append(STEPS, rows, HashMap::new()).await.unwrap();
        let outcome = commit_one(&store, "abc").await;
        assert!(
            matches!(outcome, FileOutcome::Ingested { .. }),
            "{outcome:?}"
        );
        assert_eq!(count(&store, RAW_STEPS).await, 3, "no duplicate steps");
        assert_eq!(count(&store, STEPS).await, 3);
    }
}
