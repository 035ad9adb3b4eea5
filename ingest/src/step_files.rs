//! The step sink of the ingest job: each chunk a reader decodes becomes a `steps`
//! batch, encoded into uncommitted Parquet files of the store by writing tasks while
//! the reader decodes the next chunk.

use crate::batches::{steps_batch, SourceInfo};
use crate::error::arrow_error;
use crate::error::IngestError;
use crate::source::{StepChunk, StepSink};
use deltalake::arrow::array::RecordBatch;
use raid_schemas::layout::STEPS;
use raid_store::{StagedFiles, Store, StoreError};
use tokio::sync::mpsc::error::TrySendError;
use tokio::sync::mpsc::{channel, Receiver, Sender};

/// Chunk batches waiting for one writing task, at most (memory stays bounded).
const CHUNKS_AHEAD: usize = 2;

/// The steps sink of one source. A chunk goes to the first writing task with room;
/// when every task is busy, one more is started (up to one per core), so encoding
/// a long source spreads over the cores while a short one stays in one file.
pub(crate) struct StepFiles<'a> {
    store: &'a Store,
    runtime: &'a tokio::runtime::Handle,
    src: &'a SourceInfo,
    file: &'a str,
    writers: Vec<StepWriter>,
    /// Writing tasks to start at most.
    max_writers: usize,
    /// The task the next chunk waits for when all are busy.
    next: usize,
}

/// A writing task and the way batches reach it.
struct StepWriter {
    batches: Sender<RecordBatch>,
    task: tokio::task::JoinHandle<Result<StagedFiles, StoreError>>,
}

/// Encodes every batch it receives into new `steps` data files; the files, once
/// the senders are gone.
async fn write_steps(
    store: Store,
    mut batches: Receiver<RecordBatch>,
) -> Result<StagedFiles, StoreError> {
    let mut writer = store.table_file_writer(STEPS);
    while let Some(batch) = batches.recv().await {
        writer.write(batch).await?;
    }
    writer.finish().await
}

impl<'a> StepFiles<'a> {
    /// A sink writing source `src` (read from `file`) into `store` on `runtime`,
    /// with at most `max_writers` writing tasks.
    pub(crate) fn new(
        store: &'a Store,
        runtime: &'a tokio::runtime::Handle,
        max_writers: usize,
        src: &'a SourceInfo,
        file: &'a str,
    ) -> Self {
        StepFiles {
            store,
            runtime,
            src,
            file,
            writers: Vec::new(),
            max_writers,
            next: 0,
        }
    }

    /// Ends the source: its writing tasks finish on their own, and the returned
    /// [`PendingFiles`] waits for them (so the reader can go on to the next source).
    pub(crate) fn finish(mut self) -> PendingFiles {
        self.pending()
    }

    /// The writing tasks, taken over by a [`PendingFiles`].
    fn pending(&mut self) -> PendingFiles {
        PendingFiles {
            store: self.store.clone(),
            file: self.file.to_string(),
            writers: std::mem::take(&mut self.writers),
        }
    }

    /// Starts one more writing task.
    fn spawn(&mut self) -> &StepWriter {
        let (batches, rx) = channel(CHUNKS_AHEAD);
        let task = self.runtime.spawn(write_steps(self.store.clone(), rx));
        self.writers.push(StepWriter { batches, task });
        self.writers.last().expect("just pushed")
    }

    /// Hands `batch` to a writing task: one with room, else a new one, else the
    /// next in turn (waiting for room).
    fn send(&mut self, mut batch: RecordBatch) -> Result<(), TrySendError<RecordBatch>> {
        for w in &self.writers {
            match w.batches.try_send(batch) {
                Ok(()) => return Ok(()),
                Err(TrySendError::Full(b)) => batch = b,
                Err(closed) => return Err(closed),
            }
        }
        if self.writers.len() < self.max_writers {
            return self.spawn().batches.try_send(batch);
        }
        self.next = (self.next + 1) % self.writers.len();
        self.writers[self.next]
            .batches
            .blocking_send(batch)
            .map_err(|e| TrySendError::Closed(e.0))
    }
}

impl StepSink for StepFiles<'_> {
    fn push(&mut self, chunk: StepChunk<'_>) -> Result<(), IngestError> {
        let batch = steps_batch(self.src, chunk).map_err(|e| arrow_error(self.file, e))?;
        if self.send(batch).is_ok() {
            return Ok(());
        }
        // A task stopped at an error: it is the error to report.
        let pending = self.pending();
        match self.runtime.block_on(pending.wait()) {
            Err(e) => Err(e),
            Ok(_) => unreachable!("a writing task ends early only on an error"),
        }
    }
}

/// The writing tasks of a source whose chunks have all been sent.
pub(crate) struct PendingFiles {
    store: Store,
    file: String,
    writers: Vec<StepWriter>,
}

impl PendingFiles {
    /// Waits for the writing tasks: the source's staged step files, or the first
    /// error (and the files of the other tasks removed).
    pub(crate) async fn wait(self) -> Result<StagedFiles, IngestError> {
        let mut staged = StagedFiles::default();
        let mut failed = None;
        for StepWriter { batches, task } in self.writers {
            drop(batches);
            match task.await.expect("steps writing task panicked") {
                Ok(files) => staged.extend(files),
                Err(e) => failed = failed.or(Some(e)),
            }
        }
        match failed {
            None => Ok(staged),
            Some(e) => {
                self.store.discard_staged(STEPS, staged).await;
                Err(IngestError::Commit {
                    file: self.file,
                    error: std::sync::Arc::new(IngestError::Store(e)),
                })
            }
        }
    }
}
