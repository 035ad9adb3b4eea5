//! The featurisation job: every step without a feature for an encoder gets one.
//!
//! A bounded pipeline keeps the encoder busy: a reader task streams frames out of
//! the store, a preprocessing thread turns them into input tensors, an inference
//! thread runs the model, and the writer validates outputs and commits them. Each
//! stage holds at most two batches ahead. Every `commit_every` frames the writer
//! makes one Delta commit; a crash loses at most the uncommitted frames, and the
//! next run skips what is committed (it reads the `features` table first).
//!
//! `plan` reads what is left, `pipeline` runs the reader, preprocessing and
//! inference stages, `writer` commits.

mod pipeline;
mod plan;
mod writer;

use crate::camera::frame_column;
use crate::encoder::{Encoder, EncoderInfo};
use crate::error::FeatureError;
use crate::spec::EncoderSpec;
use indicatif::{ProgressBar, ProgressStyle};
use pipeline::Pipeline;
use plan::{plan, Plan};
use raid_schemas::Shard;
use raid_store::fault;
use raid_store::Store;
use std::time::Instant;
use writer::Writer;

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
    /// The encoder that ran (its registry identity).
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
        let bar = progress_bar(opts.progress, want);
        let mut pipeline = Pipeline::start(work, column, encoder, batch, want as usize).await?;
        let mut writer = Writer::new(store, &info, source, claim);
        let result = writer
            .write_all(opts.commit_every, &mut pipeline.encoded, &bar)
            .await;
        pipeline.stop();
        bar.finish_and_clear();
        result?;
        let w = writer.written;
        report.already += w.already;
        report.encoded = w.encoded;
        report.commits = w.commits;
        report.version = w.version.or(report.version);
        report.remaining = missing - w.encoded - w.already;
    }
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// A bar of `total` frames, drawn only when `show`.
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
