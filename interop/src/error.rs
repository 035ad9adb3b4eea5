//! Errors of the interop stage.

use raid_bank::BankError;
use raid_stats::StatsError;
use raid_store::StoreError;
use std::path::PathBuf;
use thiserror::Error;

/// Errors exporting the store's data to another format.
///
/// A variant that wraps another error shows its message and keeps it typed in a
/// field named `error`, which is not the variant's `source()`: the CLI prints an
/// error's chain, and would print that message twice.
#[derive(Debug, Error)]
pub enum InteropError {
    /// Reading the store failed.
    #[error("reading the store: {error}")]
    Store {
        /// The store's error.
        error: StoreError,
    },
    /// The selection's SQL over `episodes` failed (a bad condition, an unknown column).
    #[error("selecting the episodes of {selection}: {error}")]
    Selection {
        /// The selection, as a user wrote it.
        selection: String,
        /// The store's error (it holds the SQL engine's words).
        error: StoreError,
    },
    /// The output folder may not be written (it lies inside the store, is a file,
    /// or holds something: an export never overwrites), or could not be renamed
    /// into place.
    #[error("{}", out_error(error))]
    Out {
        /// The store's refusal, naming the path and the store.
        error: StoreError,
    },
    /// `with_features` was asked, but the selected episodes have no feature column.
    #[error(
        "--with-features: the selected episodes have no features; run `raidstore features` first"
    )]
    NoFeatures,
    /// Reading the merged statistics failed.
    #[error("reading the statistics: {error}")]
    Stats {
        /// The statistics stage's error.
        error: StatsError,
    },
    /// The bank reference did not resolve, or its snapshot did not verify.
    #[error("{error}")]
    Bank {
        /// The bank stage's error (it names the reference).
        error: BankError,
    },
    /// A file or folder of the export could not be written (or read back).
    #[error("{}: {error}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the system said.
        error: std::io::Error,
    },
    /// A Parquet file of the export could not be written.
    #[error("{}: {error}", path.display())]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The Parquet writer's error.
        error: deltalake::parquet::errors::ParquetError,
    },
    /// A batch of rows could not be built (columns of unequal length, wrong type).
    #[error("{what}: {error}")]
    Arrow {
        /// What was being built, e.g. `data rows of episode 3`.
        what: String,
        /// Arrow's error.
        error: deltalake::arrow::error::ArrowError,
    },
    /// FFmpeg could not be started, or failed while encoding a video.
    #[error("{}: encoding with `{program}`: {message}", path.display())]
    Ffmpeg {
        /// The video being written.
        path: PathBuf,
        /// The program run (`ffmpeg`, or `RAIDSTORE_FFMPEG`).
        program: String,
        /// What went wrong: the spawn error, or FFmpeg's exit status and its words.
        message: String,
    },
    /// A frame could not be encoded as PNG.
    #[error("episode {episode}, step {step}, {camera}: PNG encoding: {error}")]
    Png {
        /// The episode id.
        episode: String,
        /// The step.
        step: usize,
        /// The camera column.
        camera: String,
        /// The encoder's error.
        error: image::ImageError,
    },
    /// A rate factor the chosen video encoder does not honour.
    #[error("--crf {crf}: {codec} takes {} to {}", range.start(), range.end())]
    Crf {
        /// The codec asked for.
        codec: &'static str,
        /// The rate factor asked for.
        crf: u8,
        /// What the codec takes.
        range: std::ops::RangeInclusive<u8>,
    },
    /// The selection holds no episode.
    #[error("nothing to export: {selection} selects no episode")]
    NoEpisodes {
        /// The selection, as a user wrote it.
        selection: String,
    },
    /// An episode of a bank snapshot is not in the store's `episodes` any more.
    #[error("bank {bank}: episode {episode} is not in the store's episodes table (superseded or removed since the bank was built)")]
    BankEpisodeMissing {
        /// `name@id` of the snapshot.
        bank: String,
        /// The episode id.
        episode: String,
    },
    /// A step lacks a column the export needs.
    #[error("episode {episode}, step {step}: no `{column}` ({needed})")]
    MissingColumn {
        /// The episode id.
        episode: String,
        /// The step.
        step: i64,
        /// The `steps` column.
        column: String,
        /// What it is needed for.
        needed: &'static str,
    },
    /// A step's column has another width than the export needs.
    #[error("episode {episode}, step {step}: `{column}` has {found} values, expected {expected}")]
    ColumnWidth {
        /// The episode id.
        episode: String,
        /// The step.
        step: i64,
        /// The column.
        column: String,
        /// Values found.
        found: usize,
        /// Values needed.
        expected: usize,
    },
    /// An episode's steps are not the steps 0..n_steps its `episodes` row says.
    #[error("episode {episode}: {reason}")]
    Steps {
        /// The episode id.
        episode: String,
        /// What is wrong (a missing or repeated step, another count).
        reason: String,
    },
    /// Episodes that cannot share one LeRobot dataset (fps, frame size, cameras,
    /// image convention or feature columns differ from the first episode's).
    #[error("episode {episode}: {what} is {found}, but episode {first} has {expected}; a LeRobot dataset has one")]
    Mismatch {
        /// The episode that differs.
        episode: String,
        /// The first episode exported.
        first: String,
        /// What differs.
        what: &'static str,
        /// This episode's value.
        found: String,
        /// The first episode's.
        expected: String,
    },
    /// A control rate LeRobot cannot hold (it takes a whole number of frames a second).
    #[error("episode {episode}: fps {fps} is not a positive whole number, which LeRobot needs")]
    Fps {
        /// The episode id.
        episode: String,
        /// Its fps.
        fps: f64,
    },
    /// A frame size the video codec refuses (4:2:0 needs even sides).
    #[error("{camera}: {width}x{height} frames cannot be encoded as {codec} in yuv420p (odd side); use --video none")]
    FrameSize {
        /// The camera column.
        camera: String,
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// The codec.
        codec: &'static str,
    },
    /// A worker task died (a panic): a bug.
    #[error("{what}: {error}")]
    Join {
        /// The work it did.
        what: &'static str,
        /// The runtime's error.
        error: tokio::task::JoinError,
    },
}

/// An `--out` refusal, naming the flag where the store's words name only the path.
fn out_error(e: &StoreError) -> String {
    match e {
        StoreError::OutputNotEmpty { .. } | StoreError::OutputNotAFolder { .. } => {
            format!("--out {e}")
        }
        other => other.to_string(),
    }
}

impl From<StoreError> for InteropError {
    fn from(error: StoreError) -> Self {
        InteropError::Store { error }
    }
}

impl From<StatsError> for InteropError {
    fn from(error: StatsError) -> Self {
        InteropError::Stats { error }
    }
}

impl From<BankError> for InteropError {
    fn from(error: BankError) -> Self {
        InteropError::Bank { error }
    }
}

// DataFusion errors convert as the store converts them (one place).
impl From<deltalake::datafusion::error::DataFusionError> for InteropError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        InteropError::Store { error: e.into() }
    }
}

impl InteropError {
    /// The error with each file path it names mapped through `shown` (a path in
    /// the staging folder becomes the path it has under `--out`).
    pub fn relocated(self, shown: impl Fn(&std::path::Path) -> PathBuf) -> Self {
        match self {
            InteropError::Io { path, error } => InteropError::Io {
                path: shown(&path),
                error,
            },
            InteropError::Parquet { path, error } => InteropError::Parquet {
                path: shown(&path),
                error,
            },
            InteropError::Ffmpeg {
                path,
                program,
                message,
            } => InteropError::Ffmpeg {
                path: shown(&path),
                program,
                message,
            },
            other => other,
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, error: std::io::Error) -> Self {
        InteropError::Io {
            path: path.into(),
            error,
        }
    }

    /// A Parquet error on `path`.
    pub fn parquet(
        path: impl Into<PathBuf>,
        error: deltalake::parquet::errors::ParquetError,
    ) -> Self {
        InteropError::Parquet {
            path: path.into(),
            error,
        }
    }

    /// An Arrow error while building `what`.
    pub fn arrow(what: impl Into<String>, error: deltalake::arrow::error::ArrowError) -> Self {
        InteropError::Arrow {
            what: what.into(),
            error,
        }
    }
}
