//! A source on its way through the pipeline: decoded (`Prepared`), its last step
//! files still being encoded (`Staging`), ready to commit (`Batches`), and waiting
//! in a batch (`StagedSource`).

use crate::error::IngestError;
use crate::step_files::PendingFiles;
use deltalake::arrow::array::RecordBatch;
use raid_store::StagedFiles;
use std::path::PathBuf;

/// A source read and converted off the commit path.
pub(super) struct Prepared {
    pub(super) path: PathBuf,
    /// Empty for a file that could not be read (it has no identity).
    pub(super) sha256: String,
    pub(super) bytes: u64,
    /// `None` when its bytes are in the store already.
    pub(super) content: Result<Option<Staging>, IngestError>,
}

/// A source read whole, whose last step files may still be being encoded.
pub(super) struct Staging {
    pub(super) rows: Batches,
    pub(super) files: PendingFiles,
}

impl Staging {
    /// Waits for the step files: the source ready to commit.
    pub(super) async fn finish(self) -> Result<Batches, IngestError> {
        let steps = self.files.wait().await?;
        Ok(Batches { steps, ..self.rows })
    }
}

/// A source ready to commit: its steps written into uncommitted data files as they
/// were decoded, its `sources` and `episodes` rows in memory.
pub(super) struct Batches {
    pub(super) source: RecordBatch,
    pub(super) episodes: RecordBatch,
    pub(super) steps: StagedFiles,
    pub(super) episode_ids: Vec<String>,
    pub(super) n_steps: usize,
    pub(super) uri: String,
}

impl Batches {
    /// Bytes the source's staged data takes: its step files and its rows.
    pub(super) fn staged_bytes(&self) -> u64 {
        let rows = [&self.source, &self.episodes].map(|b| b.get_array_memory_size());
        self.steps.bytes() + rows.iter().sum::<usize>() as u64
    }
}

/// A source decoded, validated and waiting for its batch's commit.
pub(super) struct StagedSource {
    /// Its place in the run's list of files.
    pub(super) index: usize,
    pub(super) path: PathBuf,
    pub(super) sha256: String,
    pub(super) batches: Batches,
}
