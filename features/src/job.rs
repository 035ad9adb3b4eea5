//! The featurisation job: every step without a feature for an encoder gets one.
//!
//! A bounded pipeline keeps the encoder busy: a reader task streams frames out of
//! the store, a preprocessing thread turns them into input tensors, an inference
//! thread runs the model, and the writer validates outputs and commits them. Each
//! stage holds at most two batches ahead. Every `commit_every` frames the writer
//! makes one Delta commit; a crash loses at most the uncommitted frames, and the
//! next run skips what is committed (it reads the `features` table first).

use crate::camera::frame_column;
use crate::encoder::{Encoder, EncoderInfo, InputBatch, Preprocess};
use crate::error::FeatureError;
use crate::frame::{is_bottom_up, Frame};
use crate::registry::register;
use crate::spec::EncoderSpec;
use deltalake::arrow::array::{
    Array, ArrayRef, FixedSizeListArray, Float32Array, Int64Array, StringArray,
};
use deltalake::arrow::datatypes::{DataType, Field};
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::datafusion::physical_plan::SendableRecordBatchStream;
use deltalake::datafusion::prelude::SessionContext;
use futures::StreamExt;
use indicatif::{ProgressBar, ProgressStyle};
use raid_schemas::columns::{episodes as e, features as f, steps as s};
use raid_schemas::layout::{EPISODES, FEATURES};
use raid_schemas::schema::features_schema;
use raid_schemas::Shard;
use raid_store::columns::{binaries, i64s, strings};
use raid_store::fault;
use raid_store::output::query_read_only;
use raid_store::session::{sql_in_list, sql_literal, RAW_STEPS};
use raid_store::{Appended, Claim, SessionOptions, Store};
use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::Instant;

/// Environment variable of the crash-test hook: abort the process right after this
/// many commits (tests use it to prove a killed run resumes without duplicates).
/// Read by [`fault::abort_after_commits`].
pub const FAULT_ABORT_AFTER_COMMITS: &str = fault::ABORT_AFTER_COMMITS_ENV;

/// Settings of one featurisation run.
#[derive(Debug, Clone)]
pub struct FeatureOptions {
    /// Frames per inference batch.
    pub batch: usize,
    /// Frames per Delta commit (rounded up to whole batches).
    pub commit_every: usize,
    /// Stop after this many new frames (`None`: all).
    pub limit: Option<usize>,
    /// Show a progress bar.
    pub progress: bool,
    /// The part of the store this run featurises: the episodes it owns.
    pub shard: Shard,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        FeatureOptions {
            batch: 64,
            commit_every: 4096,
            limit: None,
            progress: false,
            shard: Shard::WHOLE,
        }
    }
}

/// What a featurisation run did.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureReport {
    /// The encoder.
    pub encoder: EncoderInfo,
    /// Steps that already had a feature.
    pub already: u64,
    /// Steps featurised by this run.
    pub encoded: u64,
    /// Steps still without a feature (a `limit` stopped the run early).
    pub remaining: u64,
    /// Delta commits made.
    pub commits: u64,
    /// Version of `features` after the run (`None`: never written).
    pub version: Option<u64>,
    /// Wall time in seconds.
    pub seconds: f64,
}

impl FeatureReport {
    /// Frames per second of this run (new frames only).
    pub fn frames_per_second(&self) -> f64 {
        self.encoded as f64 / self.seconds.max(1e-9)
    }

    /// A one-paragraph human summary.
    pub fn summary(&self) -> String {
        format!(
            "encoder {} ({}, {} dims, camera {}): {} steps encoded in {:.2} s ({:.1} frames/s), \
             {} already present, {} remaining; {} commit(s), features at version {}",
            self.encoder.name,
            self.encoder.id,
            self.encoder.dim,
            self.encoder.camera,
            self.encoded,
            self.seconds,
            self.frames_per_second(),
            self.already,
            self.remaining,
            self.commits,
            self.version.map_or("-".to_string(), |v| v.to_string())
        )
    }
}

/// A batch of frames read from the store, with their (episode, step) keys.
struct Chunk {
    keys: Vec<(String, i64)>,
    frames: Vec<(Vec<u8>, usize, usize, bool)>,
}

struct Prepared {
    keys: Vec<(String, i64)>,
    batch: InputBatch,
}

struct Encoded {
    keys: Vec<(String, i64)>,
    feats: Vec<f32>,
}

/// Featurises every step of the store that has no feature for `encoder` yet.
/// `source` is the spec an ONNX encoder came from (recorded in the registry).
pub async fn featurise(
    store: &Store,
    encoder: Box<dyn Encoder>,
    source: Option<&EncoderSpec>,
    opts: &FeatureOptions,
) -> Result<FeatureReport, FeatureError> {
    let started = Instant::now();
    let info = encoder.info().clone();
    let column = frame_column(&info.camera)?;
    let batch = opts.batch.max(1);
    let Plan {
        claim,
        work,
        missing,
        version,
    } = plan(store, &info, batch, opts.shard).await?;
    let want = opts.limit.map_or(missing, |l| missing.min(l as u64));
    let mut report = FeatureReport {
        encoder: info.clone(),
        already: work.done.len() as u64,
        encoded: 0,
        remaining: missing,
        commits: 0,
        version,
        seconds: 0.0,
    };
    if want > 0 {
        let already_at_start = report.already;
        let bar = progress_bar(opts.progress, want);
        let mut pipeline = Pipeline::start(work, column, encoder, batch, want as usize).await?;
        let mut writer = Writer::new(store, &info, source, claim);
        let result = writer
            .write_all(opts, &mut pipeline.encoded, &bar, &mut report)
            .await;
        pipeline.stop();
        bar.finish_and_clear();
        result?;
        report.remaining = missing - report.encoded - (report.already - already_at_start);
    }
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// What a run has to do, read from the store before anything is encoded.
struct Plan {
    /// The claim every commit of this run carries.
    claim: Claim,
    /// Where the frames come from and which steps to skip.
    work: Work,
    /// Steps without a feature.
    missing: u64,
    /// Version of `features` when planned (`None`: no table yet).
    version: Option<u64>,
}

/// The frames still to encode: a session over the store, the steps already done,
/// and the episodes with steps left.
struct Work {
    ctx: SessionContext,
    done: HashSet<(String, i64)>,
    todo: HashMap<String, Todo>,
}

/// Reads the claim, then what is already featurised and what is left.
/// Only `shard`'s episodes are planned.
async fn plan(
    store: &Store,
    info: &EncoderInfo,
    batch: usize,
    shard: Shard,
) -> Result<Plan, FeatureError> {
    // The claim is read before the plan, so a commit the plan did not see makes
    // this run's next append stale (and it re-reads what is done).
    let app_id = features_claim(info);
    let claim = Claim::new(&app_id, store.claim_version(FEATURES, &app_id).await?);
    let ctx = store
        .session(SessionOptions {
            batch_size: Some(batch),
            ..Default::default()
        })
        .await?;
    let mut done = featurised_steps(&ctx, info).await?;
    done.retain(|(episode, _)| shard.owns(episode));
    let mut todo = episodes_to_do(&ctx, &done).await?;
    todo.retain(|episode, _| shard.owns(episode));
    let missing = todo.values().map(|t| t.missing).sum();
    let version = store
        .current_table(FEATURES)
        .await?
        .and_then(|t| t.version());
    Ok(Plan {
        claim,
        work: Work { ctx, done, todo },
        missing,
        version,
    })
}

/// The running reader, preprocessing and inference stages; the writer drains
/// `encoded`. Each link holds at most two batches.
struct Pipeline {
    reader: tokio::task::JoinHandle<()>,
    preprocess: std::thread::JoinHandle<()>,
    inference: std::thread::JoinHandle<()>,
    encoded: tokio::sync::mpsc::Receiver<Result<Encoded, FeatureError>>,
}

impl Pipeline {
    /// Starts reader -> preprocessing -> inference over `work`'s frames of `column`,
    /// `batch` frames at a time, at most `want` in all.
    async fn start(
        work: Work,
        column: &str,
        encoder: Box<dyn Encoder>,
        batch: usize,
        want: usize,
    ) -> Result<Pipeline, FeatureError> {
        let stream = frames_stream(&work.ctx, column, &work.todo).await?;
        let bottom_up: HashMap<String, bool> = work
            .todo
            .into_iter()
            .map(|(k, t)| (k, t.bottom_up))
            .collect();
        let (chunk_tx, chunk_rx) = tokio::sync::mpsc::channel(2);
        let reader = tokio::spawn(read_frames(
            stream, work.done, bottom_up, batch, want, chunk_tx,
        ));
        let (prep_tx, prep_rx) = std::sync::mpsc::sync_channel(2);
        let preprocess = spawn_preprocess(encoder.preprocessor(), chunk_rx, prep_tx);
        let (enc_tx, encoded) = tokio::sync::mpsc::channel(2);
        let inference = spawn_inference(encoder, prep_rx, enc_tx);
        Ok(Pipeline {
            reader,
            preprocess,
            inference,
            encoded,
        })
    }

    /// Stops every stage and waits for the threads.
    fn stop(self) {
        // Dropping the last receiver stops every upstream stage at its next send.
        drop(self.encoded);
        self.reader.abort();
        let _ = self.preprocess.join();
        let _ = self.inference.join();
    }
}

/// The frames, with their keys and sizes, of every step of the episodes in `todo`.
async fn frames_stream(
    ctx: &SessionContext,
    column: &str,
    todo: &HashMap<String, Todo>,
) -> Result<SendableRecordBatchStream, FeatureError> {
    let ids: Vec<&String> = todo.keys().collect();
    let query = format!(
        "SELECT {ep}, {st}, {column} AS frame, {h}, {w} FROM {RAW_STEPS} WHERE {}",
        sql_in_list(s::EPISODE_ID, &ids),
        ep = s::EPISODE_ID,
        st = s::STEP,
        h = s::IMAGE_HEIGHT,
        w = s::IMAGE_WIDTH,
    );
    Ok(ctx.sql(&query).await?.execute_stream().await?)
}

/// The preprocessing stage: chunks of stored frames in, input batches out. Stops at
/// the first error (after passing it on) or when either neighbour hangs up.
fn spawn_preprocess(
    pre: Arc<dyn Preprocess>,
    mut rx: tokio::sync::mpsc::Receiver<Result<Chunk, FeatureError>>,
    tx: std::sync::mpsc::SyncSender<Result<Prepared, FeatureError>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while let Some(chunk) = rx.blocking_recv() {
            let r = chunk.and_then(|c| {
                let frames: Vec<Frame<'_>> = c
                    .frames
                    .iter()
                    .map(|(px, h, w, b)| Frame {
                        pixels: px,
                        height: *h,
                        width: *w,
                        bottom_up: *b,
                    })
                    .collect();
                let batch = pre.prepare(&frames)?;
                Ok(Prepared {
                    keys: c.keys,
                    batch,
                })
            });
            let stop = r.is_err();
            if tx.send(r).is_err() || stop {
                break;
            }
        }
    })
}

/// The inference stage: input batches in, features out. Stops like preprocessing.
fn spawn_inference(
    mut encoder: Box<dyn Encoder>,
    rx: std::sync::mpsc::Receiver<Result<Prepared, FeatureError>>,
    tx: tokio::sync::mpsc::Sender<Result<Encoded, FeatureError>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for p in rx {
            let r = p.and_then(|p| {
                let feats = encoder.encode(&p.batch)?;
                Ok(Encoded {
                    keys: p.keys,
                    feats,
                })
            });
            let stop = r.is_err();
            if tx.blocking_send(r).is_err() || stop {
                break;
            }
        }
    })
}

fn progress_bar(show: bool, total: u64) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(total);
    b.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} frames {per_sec} eta {eta}",
        )
        .expect("valid progress template"),
    );
    b
}

/// (episode, step) pairs that already have a feature for `info`.
async fn featurised_steps(
    ctx: &SessionContext,
    info: &EncoderInfo,
) -> Result<HashSet<(String, i64)>, FeatureError> {
    let q = format!(
        "SELECT {ep}, {st} FROM {FEATURES} WHERE {enc} = '{}' AND {cam} = '{}'",
        sql_literal(&info.id),
        sql_literal(&info.camera),
        ep = f::EPISODE_ID,
        st = f::STEP,
        enc = f::ENCODER_ID,
        cam = f::CAMERA,
    );
    let mut out = HashSet::new();
    for b in query_read_only(ctx, &q).await? {
        let (ids, steps) = (strings(&b, f::EPISODE_ID)?, i64s(&b, f::STEP)?);
        for i in 0..b.num_rows() {
            out.insert((ids.value(i).to_string(), steps.value(i)));
        }
    }
    Ok(out)
}

struct Todo {
    missing: u64,
    bottom_up: bool,
}

/// Committed episodes with at least one step lacking a feature.
async fn episodes_to_do(
    ctx: &SessionContext,
    done: &HashSet<(String, i64)>,
) -> Result<HashMap<String, Todo>, FeatureError> {
    let mut per_episode: HashMap<&str, u64> = HashMap::new();
    for (ep, _) in done {
        *per_episode.entry(ep.as_str()).or_default() += 1;
    }
    let q = format!(
        "SELECT {}, {}, {} FROM {EPISODES}",
        e::EPISODE_ID,
        e::N_STEPS,
        e::IMAGE_CONVENTION
    );
    let mut out = HashMap::new();
    for b in query_read_only(ctx, &q).await? {
        let ids = strings(&b, e::EPISODE_ID)?;
        let n = i64s(&b, e::N_STEPS)?;
        let conv = strings(&b, e::IMAGE_CONVENTION)?;
        for i in 0..b.num_rows() {
            let have = per_episode.get(ids.value(i)).copied().unwrap_or(0);
            let total = n.value(i).max(0) as u64;
            if have < total {
                out.insert(
                    ids.value(i).to_string(),
                    Todo {
                        missing: total - have,
                        bottom_up: is_bottom_up(conv.value(i)),
                    },
                );
            }
        }
    }
    Ok(out)
}

/// Streams frames of steps not in `done`, `batch` at a time, at most `want`.
async fn read_frames(
    mut stream: SendableRecordBatchStream,
    done: HashSet<(String, i64)>,
    bottom_up: HashMap<String, bool>,
    batch: usize,
    want: usize,
    tx: tokio::sync::mpsc::Sender<Result<Chunk, FeatureError>>,
) {
    let mut chunk = Chunk {
        keys: Vec::new(),
        frames: Vec::new(),
    };
    let mut sent = 0usize;
    while let Some(rb) = stream.next().await {
        let rows = match rb.map_err(FeatureError::from).and_then(|rb| frames_of(&rb)) {
            Ok(r) => r,
            Err(err) => {
                let _ = tx.send(Err(err)).await;
                return;
            }
        };
        for (key, px, h, w) in rows {
            if done.contains(&key) || sent + chunk.keys.len() >= want {
                continue;
            }
            let flip = bottom_up.get(&key.0).copied().unwrap_or(false);
            chunk.keys.push(key);
            chunk.frames.push((px, h, w, flip));
            if chunk.keys.len() == batch {
                sent += batch;
                let full = std::mem::replace(
                    &mut chunk,
                    Chunk {
                        keys: Vec::new(),
                        frames: Vec::new(),
                    },
                );
                if tx.send(Ok(full)).await.is_err() {
                    return;
                }
            }
        }
        if sent >= want {
            break;
        }
    }
    if !chunk.keys.is_empty() {
        let _ = tx.send(Ok(chunk)).await;
    }
}

type FrameRow = ((String, i64), Vec<u8>, usize, usize);

fn frames_of(rb: &RecordBatch) -> Result<Vec<FrameRow>, FeatureError> {
    let ids = strings(rb, s::EPISODE_ID)?;
    let steps = i64s(rb, s::STEP)?;
    let frames = binaries(rb, "frame")?;
    let h = i64s(rb, s::IMAGE_HEIGHT)?;
    let w = i64s(rb, s::IMAGE_WIDTH)?;
    let mut out = Vec::with_capacity(rb.num_rows());
    for i in 0..rb.num_rows() {
        let key = (ids.value(i).to_string(), steps.value(i));
        if frames.is_null(i) {
            return Err(FeatureError::Frame {
                episode_id: key.0,
                step: key.1,
                field: "frame".into(),
                reason: "this camera recorded no frame".into(),
            });
        }
        let (hh, ww) = (h.value(i).max(0) as usize, w.value(i).max(0) as usize);
        let px = frames.value(i);
        if px.len() != hh * ww * 3 {
            return Err(FeatureError::Frame {
                episode_id: key.0,
                step: key.1,
                field: "frame".into(),
                reason: format!("{} bytes, but the step says {hh}x{ww}x3", px.len()),
            });
        }
        out.push((key, px.to_vec(), hh, ww));
    }
    Ok(out)
}

/// The claim every commit of one encoder and camera's features carries.
fn features_claim(info: &EncoderInfo) -> String {
    format!("raidstore.features.{}.{}", info.id, info.camera)
}

/// The writer stage: validates encoded batches and commits them under the claim.
struct Writer<'a> {
    store: &'a Store,
    info: &'a EncoderInfo,
    source: Option<&'a EncoderSpec>,
    claim: Claim,
    /// Steps other writers committed, as last re-read after a stale append: with
    /// `claim.seen` moved past their commits, every later batch must skip them too.
    written_by_others: HashSet<(String, i64)>,
    registered: bool,
}

impl<'a> Writer<'a> {
    /// A writer that has registered nothing and knows of no other writer's rows yet.
    fn new(
        store: &'a Store,
        info: &'a EncoderInfo,
        source: Option<&'a EncoderSpec>,
        claim: Claim,
    ) -> Self {
        Writer {
            store,
            info,
            source,
            claim,
            written_by_others: HashSet::new(),
            registered: false,
        }
    }

    /// Validates each encoded batch and commits every `commit_every` rows.
    async fn write_all(
        &mut self,
        opts: &FeatureOptions,
        rx: &mut tokio::sync::mpsc::Receiver<Result<Encoded, FeatureError>>,
        bar: &ProgressBar,
        report: &mut FeatureReport,
    ) -> Result<(), FeatureError> {
        let mut pending: Vec<Encoded> = Vec::new();
        let mut pending_rows = 0usize;
        loop {
            let next = rx.recv().await;
            let finished = next.is_none();
            if let Some(r) = next {
                let enc = r?;
                check_output(self.info, &enc)?;
                pending_rows += enc.keys.len();
                bar.inc(enc.keys.len() as u64);
                pending.push(enc);
            }
            if pending_rows > 0 && (finished || pending_rows >= opts.commit_every) {
                self.commit(std::mem::take(&mut pending), report).await?;
                pending_rows = 0;
                fault::abort_after_commits(report.commits);
            }
            if finished {
                return Ok(());
            }
        }
    }

    /// Commits `rows` under the claim. When another writer committed features of
    /// this encoder since this one last looked, the rows it wrote are dropped (it
    /// encoded the same frames) and the rest are committed.
    async fn commit(
        &mut self,
        mut rows: Vec<Encoded>,
        report: &mut FeatureReport,
    ) -> Result<(), FeatureError> {
        // The encoder is registered once its first batch has proven good, just
        // before the first commit that refers to it.
        if !self.registered {
            register(self.store, self.info, self.source).await?;
            self.registered = true;
            fault::pause_at(fault::FEATURES_BEFORE_COMMIT);
        }
        let meta = HashMap::from([
            (
                "operation".to_string(),
                serde_json::json!("raidstore features"),
            ),
            ("encoder_id".to_string(), serde_json::json!(self.info.id)),
            ("camera".to_string(), serde_json::json!(self.info.camera)),
        ]);
        report.already += drop_done(&mut rows, &self.written_by_others) as u64;
        loop {
            let n: usize = rows.iter().map(|r| r.keys.len()).sum();
            if n == 0 {
                return Ok(());
            }
            let rb = features_batch(self.info, &rows)?;
            match self
                .store
                .append_claimed(FEATURES, &mut self.claim, vec![rb], meta.clone())
                .await?
            {
                Appended::Committed(v) => {
                    report.version = Some(v);
                    report.commits += 1;
                    report.encoded += n as u64;
                    return Ok(());
                }
                Appended::Stale(current) => {
                    // Read after the stale check, so it sees at least that commit.
                    self.claim.seen = current;
                    let ctx = self.store.session(SessionOptions::default()).await?;
                    self.written_by_others = featurised_steps(&ctx, self.info).await?;
                    let dropped = drop_done(&mut rows, &self.written_by_others);
                    tracing::debug!("features: another writer committed {dropped} of these frames");
                    report.already += dropped as u64;
                }
            }
        }
    }
}

/// Removes the rows whose (episode, step) is in `done`; returns how many.
fn drop_done(rows: &mut [Encoded], done: &HashSet<(String, i64)>) -> usize {
    let mut dropped = 0;
    for r in rows.iter_mut() {
        let dim = if r.keys.is_empty() {
            0
        } else {
            r.feats.len() / r.keys.len()
        };
        let (mut keys, mut feats) = (Vec::new(), Vec::new());
        for (k, f) in r.keys.drain(..).zip(r.feats.chunks(dim.max(1))) {
            if done.contains(&k) {
                dropped += 1;
            } else {
                keys.push(k);
                feats.extend_from_slice(f);
            }
        }
        r.keys = keys;
        r.feats = feats;
    }
    dropped
}

/// Refuses an encoded batch of the wrong size or with a non-finite value, naming
/// the first offending step.
fn check_output(info: &EncoderInfo, enc: &Encoded) -> Result<(), FeatureError> {
    if enc.feats.len() != enc.keys.len() * info.dim {
        return Err(FeatureError::Encoder {
            encoder: info.name.clone(),
            reason: format!(
                "returned {} values for {} frames, expected {} per frame",
                enc.feats.len(),
                enc.keys.len(),
                info.dim
            ),
        });
    }
    for (key, v) in enc.keys.iter().zip(enc.feats.chunks(info.dim)) {
        if let Some(j) = v.iter().position(|x| !x.is_finite()) {
            return Err(FeatureError::Frame {
                episode_id: key.0.clone(),
                step: key.1,
                field: format!("feat[{j}]"),
                reason: format!("encoder {} output {} (not finite)", info.name, v[j]),
            });
        }
    }
    Ok(())
}

fn features_batch(info: &EncoderInfo, rows: &[Encoded]) -> Result<RecordBatch, FeatureError> {
    let keys: Vec<&(String, i64)> = rows.iter().flat_map(|r| &r.keys).collect();
    let n = keys.len();
    let values: Vec<f32> = rows.iter().flat_map(|r| r.feats.iter().copied()).collect();
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    let feat = FixedSizeListArray::try_new(
        item,
        info.dim as i32,
        Arc::new(Float32Array::from(values)),
        None,
    )?;
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            keys.iter().map(|k| k.0.as_str()),
        )),
        Arc::new(Int64Array::from_iter_values(keys.iter().map(|k| k.1))),
        Arc::new(StringArray::from(vec![info.id.as_str(); n])),
        Arc::new(StringArray::from(vec![info.camera.as_str(); n])),
        Arc::new(feat),
    ];
    Ok(RecordBatch::try_new(
        features_schema(info.dim as i32),
        cols,
    )?)
}
