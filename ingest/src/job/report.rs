//! What one ingest run did: each source's outcome and a summary line.

use crate::error::IngestError;
use std::path::PathBuf;
use std::time::Duration;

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
        /// sha256 of the earlier versions at its URI it superseded (salvaged, or
        /// replaced), their rows removed.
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
                n => format!("; {n} earlier version(s) superseded at their URI"),
            },
            match self.other_shards {
                0 => String::new(),
                n => format!("; {n} left to other shards"),
            },
            mb / secs
        )
    }
}
