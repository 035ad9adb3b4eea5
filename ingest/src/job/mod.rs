//! The ingest job: expand paths, read sources off the commit path, skip sources
//! already in the store, and commit new sources in batches, each source atomically.

//! The ingest job: expand paths, read sources off the commit path, skip sources
//! already in the store, and commit new sources in batches, each source atomically.

mod commit;
mod discovery;
mod known;
mod options;
mod report;
mod stage;
mod staged;
#[cfg(test)]
mod testing;

pub use crate::source_path::has_extension;
pub use discovery::{expand, expand_sources};
pub use known::{stored_as, StoredAs};
pub use options::{CommitLimits, IngestOptions, DEFAULT_COMMIT_BYTES, DEFAULT_COMMIT_FILES};
pub use report::{FileOutcome, IngestReport};

use crate::error::IngestError;
use crate::source::SourceReader;
use crate::supersede;
use commit::BatchCommitter;
use discovery::{canonical_uri, hash_source, source_len};
use indicatif::{ProgressBar, ProgressStyle};
use raid_schemas::layout::STEPS;
use raid_store::session::has_uncommitted_steps;
use raid_store::{SessionOptions, Store};
use stage::{Stager, HASH_AHEAD};
use staged::Prepared;
use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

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
    let files = expand_sources(paths, reader.as_ref())?;
    let ctx = store.session(SessionOptions::default()).await?;
    let sources = known::known_sources(&ctx).await?;
    let mut known = sources.shas.clone();
    let orphans_possible = has_uncommitted_steps(&ctx).await?;
    if orphans_possible {
        // Rows of uncommitted episodes: perhaps a supersession a run did not finish.
        supersede::finish_unfinished(store, &ctx, &known).await?;
    }
    let bar = progress_bar(opts.progress, &files);

    // Four stages side by side: a thread hashes each file (its identity, needed to
    // skip known ones before decoding), a thread decodes the hashed files chunk by
    // chunk, a task encodes each chunk into uncommitted Parquet files of `steps` as
    // it comes, and each full batch of staged sources is committed on a task of its
    // own while the next one is staged. So hashing, decoding and encoding overlap,
    // and no source is ever held in memory whole.
    let (hashed, hasher) = spawn_hasher(reader.clone(), files, opts.shard);
    let (mut decoded, decoder) = spawn_decoder(store, reader, hashed, opts, sources);
    let mut run = Run {
        files: Vec::new(),
        batches: BatchCommitter::new(store, orphans_possible, opts.replace),
        bytes: 0,
    };
    while let Some(p) = decoded.recv().await {
        bar.set_message(
            p.path
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default(),
        );
        bar.inc(p.bytes);
        run.take(store, p, &mut known).await;
        if run.batches.is_full(&opts.batch) {
            run.batches.send(&mut run.files, &mut known).await;
        }
    }
    run.batches.drain(&mut run.files, &mut known).await;
    decoder.join().expect("ingest reader thread panicked");
    let other_shards = hasher.join().expect("ingest hashing thread panicked");
    bar.finish_and_clear();
    Ok(run.report(other_shards, started))
}

/// A progress bar over the bytes of `files`, drawn for a run of several files
/// when `show` (and then only on a terminal).
fn progress_bar(show: bool, files: &[PathBuf]) -> ProgressBar {
    if !show || files.len() <= 1 {
        return ProgressBar::hidden();
    }
    let total = files.iter().map(|f| source_len(f)).sum();
    let b = ProgressBar::new(total);
    b.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {bytes}/{total_bytes} {binary_bytes_per_sec} {msg}",
        )
        .expect("valid progress template"),
    );
    b
}

/// A hashed source: its path, and its sha256 and length (or why it cannot be read).
type Hashed = (PathBuf, Result<(String, u64), IngestError>);

/// The hashing stage: a thread that hashes `files` (the sources `reader` reads)
/// in order and hands on those `shard` owns, [`HASH_AHEAD`] at most ahead; it
/// returns how many it left to other shards.
fn spawn_hasher(
    reader: Arc<dyn SourceReader>,
    files: Vec<PathBuf>,
    shard: raid_schemas::Shard,
) -> (
    std::sync::mpsc::Receiver<Hashed>,
    std::thread::JoinHandle<usize>,
) {
    let (tx, rx) = std::sync::mpsc::sync_channel(HASH_AHEAD);
    let hasher = std::thread::spawn(move || {
        let mut others = 0;
        for path in files {
            let hashed = hash_source(reader.as_ref(), &path);
            // A file that cannot be read has no sha256: every shard reports it.
            if matches!(&hashed, Ok((sha, _)) if !shard.owns(sha)) {
                others += 1;
                continue;
            }
            if tx.send((path, hashed)).is_err() {
                break;
            }
        }
        others
    });
    (rx, hasher)
}

/// The decoding stage: a thread that reads each hashed file not `known` with
/// `reader`, staging its steps as it goes, and hands on one prepared source at a time.
fn spawn_decoder(
    store: &Store,
    reader: Arc<dyn SourceReader>,
    hashed: std::sync::mpsc::Receiver<Hashed>,
    opts: &IngestOptions,
    known: known::Known,
) -> (
    tokio::sync::mpsc::Receiver<Prepared>,
    std::thread::JoinHandle<()>,
) {
    let (tx, rx) = tokio::sync::mpsc::channel::<Prepared>(1);
    let dataset = opts.dataset.clone();
    let uris = opts.uris.clone();
    let replace = opts.replace;
    let stager = Stager {
        store: store.clone(),
        runtime: tokio::runtime::Handle::current(),
        writers: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let decoder = std::thread::spawn(move || {
        for (path, hashed) in hashed {
            let uri = uris
                .get(&path)
                .cloned()
                .unwrap_or_else(|| canonical_uri(&path));
            let p = stager.prepare(
                reader.as_ref(),
                (&path, hashed),
                &uri,
                dataset.as_deref(),
                (&known, replace),
            );
            if tx.blocking_send(p).is_err() {
                break;
            }
        }
    });
    (rx, decoder)
}

/// The commit side of a run: each file with its outcome once decided, the batch
/// committer, and the bytes read.
struct Run {
    files: Vec<(PathBuf, Option<FileOutcome>)>,
    batches: BatchCommitter,
    bytes: u64,
}

impl Run {
    /// Takes one prepared source: decided at once (failed, or already in the
    /// store), or staged into the next batch.
    async fn take(&mut self, store: &Store, p: Prepared, known: &mut HashSet<String>) {
        self.bytes += p.bytes;
        if self.batches.holds(&p.sha256) {
            // The same bytes twice in one run: the second copy is decided once the
            // first is committed (or has failed, and is tried again).
            self.batches.drain(&mut self.files, known).await;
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
                self.batches.stage(self.files.len(), &p.path, p.sha256, b);
                None
            }
        };
        self.files.push((p.path, outcome));
    }

    /// The report of the finished run (every batch drained).
    fn report(self, other_shards: usize, started: Instant) -> IngestReport {
        let files: Vec<_> = self
            .files
            .into_iter()
            .map(|(path, o)| {
                (
                    path,
                    o.expect("every staged source was committed or failed"),
                )
            })
            .collect();
        for (_, o) in &files {
            if let FileOutcome::Failed(err) = o {
                tracing::debug!("{err}");
            }
        }
        IngestReport {
            files,
            bytes: self.bytes,
            other_shards,
            elapsed: started.elapsed(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batches::{steps_batch, SourceInfo};
    use crate::job::testing::{count, episode};
    use crate::source::{EpisodeSummary, SourceMeta, StepChunk, StepData};
    use deltalake::arrow::array::RecordBatch;
    use raid_schemas::layout::EPISODES;
    use raid_schemas::EpisodeId;
    use raid_store::columns::strings;
    use raid_store::output::query_read_only;
    use raid_store::session::{RAW_SOURCES, RAW_STEPS};
    use serde_json::{json, Value};
    use std::collections::HashMap;
    use std::path::Path;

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
        ingest_log_with(store, path, text, IngestOptions::default()).await
    }

    /// [`ingest_log`] with `opts`.
    async fn ingest_log_with(
        store: &Store,
        path: &Path,
        text: &str,
        opts: IngestOptions,
    ) -> FileOutcome {
        std::fs::write(path, text).unwrap();
        let paths = [path.to_path_buf()];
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
        let mut out = Vec::new();
        for b in query_read_only(&ctx, sql).await.unwrap() {
            let name = b.schema().field(0).name().clone();
            out.extend(
                strings(&b, &name)
                    .unwrap()
                    .iter()
                    .flatten()
                    .map(str::to_string),
            );
        }
        out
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
    async fn a_changed_source_is_refused_unless_it_replaces_its_old_version() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
        let log = dir.path().join("robot.log");
        ingest_log(&store, &log, "15").await;
        let old = strings_of(&store, "SELECT source_sha256 FROM episodes")
            .await
            .remove(0);
        // Rewritten at the same path: never added beside its old version.
        let second = ingest_log(&store, &log, "25").await;
        let FileOutcome::Failed(err) = &second else {
            panic!("{second:?}")
        };
        let err = err.to_string();
        assert!(
            err.contains("robot.log: changed since it was ingested") && err.contains("--replace"),
            "{err}"
        );
        assert_eq!(
            count(&store, EPISODES).await,
            1,
            "the changed file added nothing"
        );
        // With `replace` it supersedes the old version, as a finished log its salvage.
        let opts = IngestOptions {
            replace: true,
            ..IngestOptions::default()
        };
        let third = ingest_log_with(&store, &log, "25", opts).await;
        assert!(
            matches!(&third, FileOutcome::Ingested { superseded, .. } if superseded == std::slice::from_ref(&old)),
            "{third:?}"
        );
        assert_eq!(count(&store, EPISODES).await, 1, "never both");
        assert_eq!(count(&store, RAW_STEPS).await, 25);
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
}
