//! The ingest job: expand paths, read sources off the commit path, skip sources
//! already in the store, and commit new sources in batches, each source atomically.

use crate::batches::{episodes_batch, sources_batch, SourceInfo};
use crate::error::IngestError;
use crate::source::{SourceMeta, SourceReader};
use crate::step_files::{PendingFiles, StepFiles};
use crate::supersede::{self, Superseded};
use deltalake::arrow::array::{AsArray, RecordBatch};
use indicatif::{ProgressBar, ProgressStyle};
use raid_schemas::columns::{episodes as e, steps as s};
use raid_schemas::layout::{EPISODES, SOURCES, STEPS};
use raid_schemas::{EpisodeId, Shard};
use raid_store::datafusion::prelude::SessionContext;
use raid_store::fault;
use raid_store::output::query_read_only;
use raid_store::session::{has_uncommitted_steps, sql_in_list};
use raid_store::{Appended, Claim, SessionOptions, StagedFiles, Store, StoreError};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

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

/// What happened to one source file.
#[derive(Debug)]
pub enum FileOutcome {
    /// Committed: new episodes and steps, and the `episodes` table version.
    Ingested {
        /// Episodes added.
        episodes: usize,
        /// Steps added.
        steps: usize,
        /// Version of `episodes` after the commit.
        version: u64,
        /// sha256 of the salvaged sources at its URI that it superseded (their
        /// rows removed).
        superseded: Vec<String>,
    },
    /// Its bytes (same sha256) are already in the store; nothing was written.
    AlreadyIngested {
        /// sha256 of the file.
        sha256: String,
    },
    /// It failed to read or validate; nothing of it was written.
    Failed(IngestError),
}

/// The result of an ingest run.
#[derive(Debug)]
pub struct IngestReport {
    /// Each source with its outcome, in input order.
    pub files: Vec<(PathBuf, FileOutcome)>,
    /// Bytes of all source files read.
    pub bytes: u64,
    /// Sources left to the other shards (hashed, not read further).
    pub other_shards: usize,
    /// Wall time of the run.
    pub elapsed: Duration,
}

impl IngestReport {
    /// Number of sources that failed.
    pub fn failed(&self) -> usize {
        self.files
            .iter()
            .filter(|(_, o)| matches!(o, FileOutcome::Failed(_)))
            .count()
    }

    /// One-line summary: files, episodes, steps, throughput.
    pub fn summary(&self) -> String {
        let (mut new, mut skipped, mut eps, mut steps, mut superseding) = (0, 0, 0, 0, 0);
        for (_, o) in &self.files {
            match o {
                FileOutcome::Ingested {
                    episodes,
                    steps: s,
                    superseded,
                    ..
                } => {
                    new += 1;
                    eps += episodes;
                    steps += s;
                    superseding += superseded.len();
                }
                FileOutcome::AlreadyIngested { .. } => skipped += 1,
                FileOutcome::Failed(_) => {}
            }
        }
        let secs = self.elapsed.as_secs_f64().max(1e-9);
        let mb = self.bytes as f64 / 1e6;
        format!(
            "ingested {new} of {} files ({skipped} already in the store, {} failed{}{}): {eps} episodes, {steps} steps, {mb:.1} MB in {secs:.2} s ({:.1} MB/s)",
            self.files.len(),
            self.failed(),
            match superseding {
                0 => String::new(),
                n => format!("; {n} salvaged source(s) superseded by the finished file"),
            },
            match self.other_shards {
                0 => String::new(),
                n => format!("; {n} left to other shards"),
            },
            mb / secs
        )
    }
}

/// A source read and converted off the commit path.
struct Prepared {
    path: PathBuf,
    sha256: String,
    bytes: u64,
    content: Result<Option<Staging>, IngestError>,
}

/// A source read whole, whose last step files may still be being encoded.
struct Staging {
    rows: Batches,
    files: PendingFiles,
}

impl Staging {
    /// Waits for the step files: the source ready to commit.
    async fn finish(self) -> Result<Batches, IngestError> {
        let steps = self.files.wait().await?;
        Ok(Batches { steps, ..self.rows })
    }
}

/// A source ready to commit: its steps written into uncommitted data files as they
/// were decoded, its `sources` and `episodes` rows in memory.
struct Batches {
    source: RecordBatch,
    episodes: RecordBatch,
    steps: StagedFiles,
    episode_ids: Vec<String>,
    n_steps: usize,
    uri: String,
}

impl Batches {
    /// Bytes the source's staged data takes: its step files and its rows.
    fn staged_bytes(&self) -> u64 {
        let rows = [&self.source, &self.episodes].map(|b| b.get_array_memory_size());
        self.steps.bytes() + rows.iter().sum::<usize>() as u64
    }
}

/// Ingests every source under `paths` (files, or directories searched for the
/// reader's extensions) into `store`. Sources fail one by one: a bad file is
/// reported in the report and leaves no trace; the others still land. New sources
/// are committed in batches (`opts.batch`), each source all-or-nothing.
pub async fn ingest_paths(
    store: &Store,
    reader: Arc<dyn SourceReader>,
    paths: &[PathBuf],
    opts: &IngestOptions,
) -> Result<IngestReport, IngestError> {
    let started = Instant::now();
    let files = expand(paths, reader.extensions())?;
    let ctx = store.session(SessionOptions::default()).await?;
    let mut known = ingested_sources(&ctx).await?;
    let orphans_possible = has_uncommitted_steps(&ctx).await?;
    if orphans_possible {
        // Rows of uncommitted episodes: perhaps a supersession a run did not finish.
        supersede::finish_unfinished(store, &ctx, &known).await?;
    }

    let total: u64 = files
        .iter()
        .map(|f| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0))
        .sum();
    let bar = if opts.progress && files.len() > 1 {
        let b = ProgressBar::new(total);
        b.set_style(
            ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {bytes}/{total_bytes} {binary_bytes_per_sec} {msg}")
                .expect("valid progress template"),
        );
        b
    } else {
        ProgressBar::hidden()
    };

    // Four stages side by side: a thread hashes each file (its identity, needed to
    // skip known ones before decoding), a thread decodes the hashed files chunk by
    // chunk, a task encodes each chunk into uncommitted Parquet files of `steps` as
    // it comes, and each full batch of staged sources is committed on a task of its
    // own while the next one is staged. So hashing, decoding and encoding overlap,
    // and no source is ever held in memory whole.
    let (hashed_tx, hashed_rx) = std::sync::mpsc::sync_channel(HASH_AHEAD);
    let hashed_files = files.clone();
    let shard = opts.shard;
    let hasher = std::thread::spawn(move || {
        let mut others = 0;
        for path in hashed_files {
            let hashed = hash_file(&path);
            // A file that cannot be read has no sha256: every shard reports it.
            if matches!(&hashed, Ok((sha, _)) if !shard.owns(sha)) {
                others += 1;
                continue;
            }
            if hashed_tx.send((path, hashed)).is_err() {
                break;
            }
        }
        others
    });
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Prepared>(1);
    let known_at_start = known.clone();
    let dataset = opts.dataset.clone();
    let uris = opts.uris.clone();
    let stager = Stager {
        store: store.clone(),
        runtime: tokio::runtime::Handle::current(),
        writers: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let producer = std::thread::spawn(move || {
        for (path, hashed) in hashed_rx {
            let uri = uris
                .get(&path)
                .cloned()
                .unwrap_or_else(|| canonical_uri(&path));
            let p = stager.prepare(
                reader.as_ref(),
                (&path, hashed),
                &uri,
                dataset.as_deref(),
                &known_at_start,
            );
            if tx.blocking_send(p).is_err() {
                break;
            }
        }
    });

    let mut files: Vec<(PathBuf, Option<FileOutcome>)> = Vec::new();
    let mut batches = BatchCommitter::new(store, orphans_possible);
    let mut bytes = 0;
    while let Some(p) = rx.recv().await {
        bar.set_message(
            p.path
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default(),
        );
        bytes += p.bytes;
        bar.inc(p.bytes);
        if batches.holds(&p.sha256) {
            // The same bytes twice in one run: the second copy is decided once the
            // first is committed (or has failed, and is tried again).
            batches.drain(&mut files, &mut known).await;
        }
        let content = match p.content {
            Ok(Some(staging)) => staging.finish().await.map(Some),
            Ok(None) => Ok(None),
            Err(e) => Err(e),
        };
        let outcome = match content {
            Err(err) => Some(FileOutcome::Failed(err)),
            Ok(Some(b)) if known.contains(&p.sha256) => {
                // Committed meanwhile (an earlier copy of the same bytes in this run).
                store.discard_staged(STEPS, b.steps).await;
                Some(FileOutcome::AlreadyIngested { sha256: p.sha256 })
            }
            Ok(None) => Some(FileOutcome::AlreadyIngested { sha256: p.sha256 }),
            Ok(Some(b)) => {
                batches.stage(files.len(), &p.path, p.sha256, b);
                None
            }
        };
        files.push((p.path, outcome));
        if batches.is_full(&opts.batch) {
            batches.send(&mut files, &mut known).await;
        }
    }
    batches.drain(&mut files, &mut known).await;
    producer.join().expect("ingest reader thread panicked");
    let other_shards = hasher.join().expect("ingest hashing thread panicked");
    bar.finish_and_clear();
    let files = files
        .into_iter()
        .map(|(path, o)| {
            (
                path,
                o.expect("every staged source was committed or failed"),
            )
        })
        .collect::<Vec<_>>();
    for (_, o) in &files {
        if let FileOutcome::Failed(err) = o {
            tracing::debug!("{err}");
        }
    }
    Ok(IngestReport {
        files,
        bytes,
        other_shards,
        elapsed: started.elapsed(),
    })
}

/// A source decoded, validated and waiting for its batch's commit.
struct StagedSource {
    /// Its place in the run's list of files.
    index: usize,
    path: PathBuf,
    sha256: String,
    batches: Batches,
}

/// The outcome of each source of one committed batch: its place in the run, its
/// sha256 and what happened.
type BatchOutcomes = Vec<(usize, String, FileOutcome)>;

/// Collects staged sources into batches and commits each batch on a task of its
/// own, so the next batch is read and staged meanwhile. One batch is in flight at
/// a time, so batches land in the order they were staged.
struct BatchCommitter {
    store: Store,
    orphans_possible: bool,
    staged: Vec<StagedSource>,
    staged_bytes: u64,
    in_flight: Option<(HashSet<String>, tokio::task::JoinHandle<BatchOutcomes>)>,
}

impl BatchCommitter {
    fn new(store: &Store, orphans_possible: bool) -> Self {
        BatchCommitter {
            store: store.clone(),
            orphans_possible,
            staged: Vec::new(),
            staged_bytes: 0,
            in_flight: None,
        }
    }

    /// Whether a source with these bytes is staged or being committed.
    fn holds(&self, sha256: &str) -> bool {
        self.staged.iter().any(|s| s.sha256 == sha256)
            || self
                .in_flight
                .as_ref()
                .is_some_and(|(shas, _)| shas.contains(sha256))
    }

    fn stage(&mut self, index: usize, path: &Path, sha256: String, batches: Batches) {
        self.staged_bytes += batches.staged_bytes();
        self.staged.push(StagedSource {
            index,
            path: path.to_path_buf(),
            sha256,
            batches,
        });
    }

    fn is_full(&self, limits: &CommitLimits) -> bool {
        self.staged.len() >= limits.files.max(1) || self.staged_bytes >= limits.bytes
    }

    /// Waits for the batch in flight, then starts committing the staged one.
    async fn send(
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
        let orphans_possible = self.orphans_possible;
        let task =
            tokio::spawn(async move { commit_batch(&store, staged, orphans_possible).await });
        self.in_flight = Some((shas, task));
    }

    /// Commits everything staged and waits until it has landed (or failed).
    async fn drain(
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
/// The URI a local file is recorded under: its canonical path.
fn canonical_uri(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .display()
        .to_string()
}

/// Files hashed ahead of the decoder: enough to keep it fed, few enough that a
/// run that stops early has not read much more than it used.
const HASH_AHEAD: usize = 2;

/// Reads sources on the reader thread, writing their steps into uncommitted data
/// files of the store's `steps` table as they are decoded.
struct Stager {
    store: Store,
    runtime: tokio::runtime::Handle,
    /// Writing tasks a source may use at most: one per core.
    writers: usize,
}

impl Stager {
    /// Decodes and stages one hashed file, unless its bytes are `known`.
    fn prepare(
        &self,
        reader: &dyn SourceReader,
        (path, hashed): (&Path, std::io::Result<(String, u64)>),
        uri: &str,
        dataset: Option<&str>,
        known: &HashSet<String>,
    ) -> Prepared {
        let file = path.display().to_string();
        let (sha256, bytes) = match hashed {
            Ok(h) => h,
            Err(e) => {
                return Prepared {
                    path: path.to_path_buf(),
                    sha256: String::new(),
                    bytes: 0,
                    content: Err(IngestError::Unreadable {
                        file,
                        message: unreadable_reason(path, &e),
                    }),
                }
            }
        };
        let content = if known.contains(&sha256) {
            Ok(None)
        } else {
            let src = SourceInfo {
                uri: uri.to_string(),
                sha256: sha256.clone(),
                format: reader.format(),
            };
            self.stage(reader, path, &src, bytes, dataset).map(Some)
        };
        Prepared {
            path: path.to_path_buf(),
            sha256,
            bytes,
            content,
        }
    }

    /// Reads `path` with its steps going straight into data files (the last of them
    /// still being encoded when this returns); on any error the files written so
    /// far are removed.
    fn stage(
        &self,
        reader: &dyn SourceReader,
        path: &Path,
        src: &SourceInfo,
        bytes: u64,
        dataset: Option<&str>,
    ) -> Result<Staging, IngestError> {
        let file = path.display().to_string();
        let mut sink = StepFiles::new(&self.store, &self.runtime, self.writers, src, &file);
        let read = reader
            .read_into(path, dataset, &mut sink)
            .and_then(|meta| source_rows(src, &file, bytes, meta));
        let files = sink.finish();
        match read {
            Ok(rows) => Ok(Staging { rows, files }),
            Err(e) => {
                // Nothing of a bad source stays: wait for its writers, remove their files.
                let store = &self.store;
                self.runtime.block_on(async {
                    if let Ok(staged) = files.wait().await {
                        store.discard_staged(STEPS, staged).await;
                    }
                });
                Err(e)
            }
        }
    }
}

/// The error of a batch that Arrow refused to build.
pub(crate) fn arrow_error(file: &str, e: deltalake::arrow::error::ArrowError) -> IngestError {
    IngestError::Unreadable {
        file: file.to_string(),
        message: format!("cannot build Arrow batches: {e}"),
    }
}

/// The `sources` and `episodes` rows of a source read into `meta` (its steps are
/// not in the result: the caller puts its staged files there).
fn source_rows(
    src: &SourceInfo,
    file: &str,
    bytes: u64,
    meta: SourceMeta,
) -> Result<Batches, IngestError> {
    let eps = meta.episodes;
    let source =
        sources_batch(src, bytes, eps.len(), &meta.attrs).map_err(|e| arrow_error(file, e))?;
    let episodes = episodes_batch(src, &eps).map_err(|e| arrow_error(file, e))?;
    let episode_ids = eps
        .iter()
        .map(|e| EpisodeId::derive(&src.sha256, &e.meta.demo_key).to_string())
        .collect();
    Ok(Batches {
        source,
        episodes,
        steps: StagedFiles::default(),
        episode_ids,
        n_steps: eps.iter().map(|e| e.len).sum(),
        uri: src.uri.clone(),
    })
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
async fn commit_batch(
    store: &Store,
    staged: Vec<StagedSource>,
    orphans_possible: bool,
) -> BatchOutcomes {
    fault::pause_at(fault::INGEST_BEFORE_COMMIT);
    fault::abort_at(fault::INGEST_BEFORE_COMMIT);
    match commit_tables(store, &staged, orphans_possible).await {
        Ok(outcomes) => staged
            .into_iter()
            .zip(outcomes)
            .map(|(s, o)| (s.index, s.sha256, o))
            .collect(),
        Err(e) => staged
            .into_iter()
            .map(|s| {
                let err = IngestError::Commit {
                    file: s.path.display().to_string(),
                    message: e.to_string(),
                };
                (s.index, s.sha256, FileOutcome::Failed(err))
            })
            .collect(),
    }
}

/// The three commits of [`commit_batch`]; the outcome of each source, in order. A
/// source at the URI of a salvaged source supersedes it: its `episodes` commit
/// removes the salvaged source's episodes, and the rest of it goes right after.
async fn commit_tables(
    store: &Store,
    staged: &[StagedSource],
    orphans_possible: bool,
) -> Result<Vec<FileOutcome>, IngestError> {
    let shas: Vec<&str> = staged.iter().map(|s| s.sha256.as_str()).collect();
    let uris: Vec<&str> = staged.iter().map(|s| s.batches.uri.as_str()).collect();
    let mut meta = commit_meta(&shas, &uris);
    // Decided against the episodes committed now; the removal itself is decided
    // again against the version the `episodes` commit lands on.
    let salvaged = supersede::salvaged_at(store, &uris, &shas).await?;
    let old: Vec<&[Superseded]> = staged
        .iter()
        .map(|s| salvaged.get(&s.batches.uri).map_or(&[][..], Vec::as_slice))
        .collect();
    let (sources, episodes) = lineage_rows(staged, &old)?;
    if orphans_possible {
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

/// sha256 of every source already in the store.
async fn ingested_sources(ctx: &SessionContext) -> Result<HashSet<String>, StoreError> {
    let q = format!("SELECT DISTINCT {} FROM {EPISODES}", e::SOURCE_SHA256);
    Ok(string_column(&query_read_only(ctx, &q).await?)
        .into_iter()
        .collect())
}

fn string_column(batches: &[RecordBatch]) -> Vec<String> {
    let mut out = Vec::new();
    for b in batches {
        let col = deltalake::arrow::compute::cast(
            b.column(0),
            &deltalake::arrow::datatypes::DataType::Utf8,
        )
        .expect("string column casts to Utf8");
        out.extend(col.as_string::<i32>().iter().flatten().map(str::to_string));
    }
    out
}

/// Bytes of a file hashed through one map at a time.
const HASH_WINDOW: u64 = 64 << 20;

/// sha256 and length of the file at `path`, hashed through read-only maps of
/// [`HASH_WINDOW`] bytes at a time: the pages come from the page cache (where the
/// decoder, a file behind, finds them again) without a copy into a buffer, and
/// resident memory stays at one window however large the file.
fn hash_file(path: &Path) -> std::io::Result<(String, u64)> {
    let f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    let mut h = Sha256::new();
    let mut offset = 0;
    while offset < len {
        let window = HASH_WINDOW.min(len - offset);
        // SAFETY: as for the MCAP reader's map: a source is a finished file by
        // contract (its sha256 is its identity), nothing in raidstore writes one, and
        // the map is read-only and dropped at once.
        let map = unsafe {
            memmap2::MmapOptions::new()
                .offset(offset)
                .len(window as usize)
                .populate()
                .map(&f)
        }?;
        h.update(&map[..]);
        offset += window;
    }
    Ok((hex::encode(h.finalize()), len))
}

/// Files named by `paths`: files as given, directories searched recursively for
/// `extensions`, in sorted order; duplicates removed.
pub fn expand(paths: &[PathBuf], extensions: &[&str]) -> Result<Vec<PathBuf>, IngestError> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found = Vec::new();
            walk(p, extensions, &mut found).map_err(|e| IngestError::Unreadable {
                file: p.display().to_string(),
                message: e.to_string(),
            })?;
            found.sort();
            out.extend(found);
        } else if p.exists() || is_symlink(p) {
            // A dangling link is a bad source of its own: it fails alone when read.
            out.push(p.clone());
        } else {
            return Err(IngestError::Unreadable {
                file: p.display().to_string(),
                message: "no such file or directory".into(),
            });
        }
    }
    let mut seen = HashSet::new();
    out.retain(|p| seen.insert(p.clone()));
    Ok(out)
}

/// Collects matching files under `dir`, entering each real directory once (so
/// symlink loops end) and listing each real file once, however many links reach it.
fn walk(dir: &Path, extensions: &[&str], out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    let mut dirs_seen = HashSet::new();
    let mut files_seen = HashSet::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        if !dirs_seen.insert(std::fs::canonicalize(&d)?) {
            continue;
        }
        for entry in std::fs::read_dir(&d)? {
            let path = entry?.path();
            if path.is_dir() {
                pending.push(path);
            } else if has_extension(&path, extensions) {
                // A link that leads nowhere has no canonical path: it is listed as
                // itself, and fails alone when it is read.
                let real = std::fs::canonicalize(&path).unwrap_or_else(|_| path.clone());
                if files_seen.insert(real) {
                    out.push(path);
                }
            }
        }
    }
    Ok(())
}

/// Whether `path` is a symbolic link (dangling or not).
fn is_symlink(path: &Path) -> bool {
    path.symlink_metadata()
        .is_ok_and(|m| m.file_type().is_symlink())
}

/// Why the file at `path` could not be opened: `e`, or for a link that leads
/// nowhere, where it leads.
fn unreadable_reason(path: &Path, e: &std::io::Error) -> String {
    match std::fs::read_link(path) {
        Ok(target) if !path.exists() => {
            format!(
                "a symbolic link to `{}`, which does not exist",
                target.display()
            )
        }
        _ => e.to_string(),
    }
}

/// Whether `path` ends in one of `extensions` (case-insensitive), as the readers'
/// folder search counts a file as theirs.
pub fn has_extension(path: &Path, extensions: &[&str]) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| extensions.contains(&e.to_ascii_lowercase().as_str()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batches::steps_batch;
    use crate::source::{EpisodeData, EpisodeMeta, EpisodeSummary, StepChunk, StepData};
    use raid_store::session::{RAW_SOURCES, RAW_STEPS};

    fn episode(key: &str) -> EpisodeData {
        EpisodeData {
            meta: EpisodeMeta {
                demo_key: key.into(),
                dataset: "t".into(),
                task_index: Some(0),
                task_name: "task".into(),
                language: "do it".into(),
                fps: 20.0,
                image_convention: "upright".into(),
                attrs: json!({}),
            },
            steps: StepData {
                len: 3,
                actions: vec![0.5; 21],
                rewards: vec![0.0; 3],
                dones: vec![false, false, true],
                height: 2,
                width: 2,
                agentview: vec![7; 36],
                ..Default::default()
            },
        }
    }

    async fn count(store: &Store, table: &str) -> i64 {
        let ctx = store.session(SessionOptions::default()).await.unwrap();
        let b = query_read_only(&ctx, &format!("SELECT count(*) FROM {table}"))
            .await
            .unwrap();
        b[0].column(0)
            .as_primitive::<deltalake::arrow::datatypes::Int64Type>()
            .value(0)
    }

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
        let outcomes = commit_batch(store, staged, orphans_possible).await;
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

    /// `n` steps of one episode, 2x2 frames.
    fn steps_of(n: usize) -> StepData {
        StepData {
            len: n,
            actions: (0..7 * n).map(|i| i as f32).collect(),
            rewards: vec![0.0; n],
            dones: (0..n).map(|i| i + 1 == n).collect(),
            height: 2,
            width: 2,
            agentview: vec![7; 12 * n],
            ..Default::default()
        }
    }

    /// A recorder's log as a test reads it: the file says how many steps its one
    /// episode has, and `salvaged` when the recorder had not finished it.
    struct GrowingLog;

    impl SourceReader for GrowingLog {
        fn format(&self) -> &'static str {
            "growing_log"
        }

        fn extensions(&self) -> &'static [&'static str] {
            &["log"]
        }

        fn read_into(
            &self,
            path: &Path,
            _dataset: Option<&str>,
            sink: &mut dyn crate::source::StepSink,
        ) -> Result<SourceMeta, IngestError> {
            let text = std::fs::read_to_string(path).unwrap();
            let n: usize = text.split_whitespace().next().unwrap().parse().unwrap();
            let salvage = text
                .contains("salvaged")
                .then(|| json!({ "salvaged": true }));
            let mut meta = episode("episode_0").meta;
            meta.attrs = json!({ "salvage": salvage });
            sink.push(StepChunk {
                demo_key: "episode_0",
                first: 0,
                total: n,
                steps: steps_of(n),
            })?;
            Ok(SourceMeta {
                attrs: json!({ "recorder": "test" }),
                episodes: vec![EpisodeSummary { meta, len: n }],
            })
        }
    }

    /// Writes `text` to `path` and ingests it; its outcome.
    async fn ingest_log(store: &Store, path: &Path, text: &str) -> FileOutcome {
        std::fs::write(path, text).unwrap();
        let paths = [path.to_path_buf()];
        let opts = IngestOptions::default();
        let mut report = ingest_paths(store, Arc::new(GrowingLog), &paths, &opts)
            .await
            .unwrap();
        report.files.remove(0).1
    }

    /// A `features` row and an `episode_stats` row of episode `id`.
    async fn derived_rows(store: &Store, id: &str) {
        use deltalake::arrow::array::{
            Array, ArrayRef, FixedSizeListArray, Float64Array, Int32Array, Int64Array, ListArray,
            StringArray,
        };
        use raid_schemas::schema::{episode_stats_schema, feature_type, features_schema};
        let s = |v: &str| -> ArrayRef { Arc::new(StringArray::from(vec![v])) };
        let feat = FixedSizeListArray::from_iter_primitive::<
            deltalake::arrow::datatypes::Float32Type,
            _,
            _,
        >([Some([Some(1.0f32), Some(2.0)])], 2);
        assert_eq!(feat.data_type(), &feature_type(2));
        let features = RecordBatch::try_new(
            features_schema(2),
            vec![
                s(id),
                Arc::new(Int64Array::from(vec![0])),
                s("enc"),
                s("agentview"),
                Arc::new(feat),
            ],
        )
        .unwrap();
        store
            .append(
                raid_schemas::layout::FEATURES,
                vec![features],
                HashMap::new(),
            )
            .await
            .unwrap();
        let f64s = |v: f64| -> ArrayRef { Arc::new(Float64Array::from(vec![v])) };
        let bins = ListArray::from_iter_primitive::<deltalake::arrow::datatypes::Int32Type, _, _>(
            [Some([Some(1)])],
        );
        let counts = ListArray::from_iter_primitive::<deltalake::arrow::datatypes::Int64Type, _, _>(
            [Some([Some(1)])],
        );
        let stats = RecordBatch::try_new(
            episode_stats_schema(),
            vec![
                s(id),
                s("action"),
                Arc::new(Int32Array::from(vec![0])),
                Arc::new(Int64Array::from(vec![1])),
                f64s(0.0),
                f64s(0.0),
                f64s(0.0),
                f64s(0.0),
                s("fixed"),
                Arc::new(bins),
                Arc::new(counts),
            ],
        )
        .unwrap();
        store
            .append(
                raid_schemas::layout::EPISODE_STATS,
                vec![stats],
                HashMap::new(),
            )
            .await
            .unwrap();
    }

    /// One string column of a query.
    async fn strings_of(store: &Store, sql: &str) -> Vec<String> {
        let ctx = store.session(SessionOptions::default()).await.unwrap();
        string_column(&query_read_only(&ctx, sql).await.unwrap())
    }

    #[tokio::test]
    async fn a_salvaged_source_is_superseded_by_the_finished_file_at_its_uri() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
        let log = dir.path().join("robot.log");
        // Night 1: the recorder is still writing; its complete part is salvaged.
        let first = ingest_log(&store, &log, "15 salvaged").await;
        assert!(
            matches!(first, FileOutcome::Ingested { steps: 15, .. }),
            "{first:?}"
        );
        let old = strings_of(&store, "SELECT source_sha256 FROM episodes")
            .await
            .remove(0);
        let old_id = EpisodeId::derive(&old, "episode_0").to_string();
        derived_rows(&store, &old_id).await;
        let before = store
            .current_table(EPISODES)
            .await
            .unwrap()
            .unwrap()
            .version()
            .unwrap();
        // Night 2: the log is finished, 25 steps, at the same path.
        let second = ingest_log(&store, &log, "25").await;
        let FileOutcome::Ingested {
            steps: 25,
            version,
            superseded,
            ..
        } = second
        else {
            panic!("{second:?}")
        };
        assert_eq!(superseded, std::slice::from_ref(&old));
        assert_eq!(
            version,
            before + 1,
            "the old episodes go in the commit that adds the new"
        );
        assert_eq!(count(&store, EPISODES).await, 1, "never both");
        assert_eq!(
            strings_of(&store, "SELECT CAST(n_steps AS VARCHAR) FROM episodes").await,
            ["25"]
        );
        for (table, rows) in [
            (RAW_STEPS, 25),
            (RAW_SOURCES, 1),
            ("features", 0),
            ("episode_stats", 0),
        ] {
            assert_eq!(count(&store, table).await, rows, "{table}");
        }
        // Lineage: the new source and its episodes name what they superseded.
        let attrs = strings_of(&store, "SELECT attrs FROM episodes").await;
        let attrs: Value = serde_json::from_str(&attrs[0]).unwrap();
        assert_eq!(attrs[supersede::SUPERSEDES], json!([old]));
        let attrs = strings_of(&store, "SELECT attrs FROM sources").await;
        let attrs: Value = serde_json::from_str(&attrs[0]).unwrap();
        assert_eq!(attrs["recorder"], "test", "the file's own attrs are kept");
        assert_eq!(attrs[supersede::SUPERSEDES][0]["source_sha256"], json!(old));
        assert_eq!(
            attrs[supersede::SUPERSEDES][0]["episode_ids"],
            json!([old_id])
        );
    }

    #[tokio::test]
    async fn a_finished_source_is_never_superseded() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
        let log = dir.path().join("robot.log");
        ingest_log(&store, &log, "15").await;
        let second = ingest_log(&store, &log, "25").await;
        assert!(
            matches!(&second, FileOutcome::Ingested { superseded, .. } if superseded.is_empty()),
            "{second:?}"
        );
        assert_eq!(
            count(&store, EPISODES).await,
            2,
            "a rewritten file is a new source"
        );
    }

    #[tokio::test]
    async fn a_supersession_cut_short_is_finished_by_the_next_ingest() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
        let log = dir.path().join("robot.log");
        ingest_log(&store, &log, "15 salvaged").await;
        let old = strings_of(&store, "SELECT source_sha256 FROM episodes")
            .await
            .remove(0);
        let old_id = EpisodeId::derive(&old, "episode_0").to_string();
        // A run that died after the superseding commit: the salvaged source's rows
        // outside `episodes` are still there, hidden.
        let src = SourceInfo {
            uri: "x".into(),
            sha256: old.clone(),
            format: "growing_log",
        };
        let chunk = StepChunk {
            demo_key: "episode_0",
            first: 0,
            total: 15,
            steps: steps_of(15),
        };
        let old_steps = vec![steps_batch(&src, chunk).unwrap()];
        ingest_log(&store, &log, "25").await;
        store
            .append(STEPS, old_steps, HashMap::new())
            .await
            .unwrap();
        derived_rows(&store, &old_id).await;
        assert_eq!(count(&store, RAW_STEPS).await, 40);
        assert_eq!(count(&store, STEPS).await, 25, "hidden");
        // The next ingest (of anything) removes them.
        let other = ingest_log(&store, &dir.path().join("other.log"), "5").await;
        assert!(matches!(other, FileOutcome::Ingested { .. }), "{other:?}");
        for (table, rows) in [(RAW_STEPS, 30), ("features", 0), ("episode_stats", 0)] {
            assert_eq!(count(&store, table).await, rows, "{table}");
        }
    }

    #[test]
    fn expand_finds_sources_in_sorted_order() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        for f in ["b.hdf5", "a.HDF5", "sub/c.h5", "notes.txt"] {
            std::fs::write(dir.path().join(f), "x").unwrap();
        }
        let found = expand(&[dir.path().to_path_buf()], &["hdf5", "h5"]).unwrap();
        let names: Vec<_> = found
            .iter()
            .map(|p| p.strip_prefix(dir.path()).unwrap().display().to_string())
            .collect();
        assert_eq!(names, ["a.HDF5", "b.hdf5", "sub/c.h5"]);
        let missing = expand(&[dir.path().join("nope")], &["hdf5"])
            .unwrap_err()
            .to_string();
        assert!(missing.contains("no such file"), "{missing}");
    }

    #[cfg(unix)]
    #[test]
    fn expand_reads_each_file_once_through_symlink_loops() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.hdf5"), "x").unwrap();
        std::os::unix::fs::symlink(".", dir.path().join("loop1")).unwrap();
        std::os::unix::fs::symlink(".", dir.path().join("loop2")).unwrap();
        std::os::unix::fs::symlink("a.hdf5", dir.path().join("b.hdf5")).unwrap();
        let found = expand(&[dir.path().to_path_buf()], &["hdf5"]).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
    }

    #[cfg(unix)]
    #[test]
    fn a_dangling_symlink_is_listed_to_fail_alone() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.hdf5"), "x").unwrap();
        let link = dir.path().join("gone.hdf5");
        std::os::unix::fs::symlink("moved-away.hdf5", &link).unwrap();
        let found = expand(&[dir.path().to_path_buf()], &["hdf5"]).unwrap();
        assert_eq!(found, [dir.path().join("a.hdf5"), link.clone()]);
        let named = expand(std::slice::from_ref(&link), &["hdf5"]).unwrap();
        assert_eq!(
            named,
            std::slice::from_ref(&link),
            "named alone, it is listed too"
        );
        let e = hash_file(&link).unwrap_err();
        let why = unreadable_reason(&link, &e);
        assert!(
            why.contains("moved-away.hdf5") && why.contains("does not exist"),
            "{why}"
        );
    }
}
