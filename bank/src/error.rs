//! Errors of the bank stage.

use raid_stats::StatsError;
use raid_store::StoreError;
use thiserror::Error;

/// Errors building, resolving, loading or querying a bank.
#[derive(Debug, Error)]
pub enum BankError {
    /// The selection asked for is impossible (unknown dataset, too few episodes...).
    #[error("bank selection: {0}")]
    Selection(String),
    /// The selection and split of a dataset's episodes cannot be made as asked.
    // The message includes `error`'s and it is not the `source()`, so that printing
    // the chain does not print it twice.
    #[error("bank selection: dataset `{dataset}`: {error}")]
    Select {
        /// The dataset selected from.
        dataset: String,
        /// Why the selection is impossible.
        error: SelectionError,
    },
    /// The encoder's features do not cover the selection.
    #[error("features: {0}")]
    Features(String),
    /// A reference matches no snapshot, or several.
    #[error("bank reference `{reference}`: {reason}")]
    Ref {
        /// The reference as given.
        reference: String,
        /// Why it does not resolve.
        reason: String,
    },
    /// A stored snapshot fails verification (payload or manifest tampered with, truncated).
    #[error("bank {name}@{id}: {reason}")]
    Corrupt {
        /// Bank name.
        name: String,
        /// Snapshot id.
        id: String,
        /// What does not verify.
        reason: String,
    },
    /// A snapshot another build published while this one did, gone before it could
    /// be read back (removed by a concurrent `bank gc`).
    #[error(
        "bank {name}@{id}: a concurrent build published this snapshot, but its manifest \
         was gone before it could be read back (removed by a concurrent `bank gc`?); build again"
    )]
    Vanished {
        /// Bank name.
        name: String,
        /// Snapshot id.
        id: String,
    },
    /// A user-supplied argument is invalid.
    #[error("{0}")]
    Invalid(String),
    /// The retrieval index cannot be built from the rows given.
    #[error(transparent)]
    Index(#[from] IndexError),
    /// Statistics could not be merged.
    #[error(transparent)]
    Stats(#[from] StatsError),
    /// A store operation failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

// DataFusion and Arrow errors convert as the store converts them (one place).
impl From<deltalake::datafusion::error::DataFusionError> for BankError {
    fn from(e: deltalake::datafusion::error::DataFusionError) -> Self {
        BankError::Store(e.into())
    }
}

impl From<deltalake::arrow::error::ArrowError> for BankError {
    fn from(e: deltalake::arrow::error::ArrowError) -> Self {
        BankError::Store(e.into())
    }
}

/// Why episodes cannot be selected and split as asked (see [`crate::selection`]).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SelectionError {
    /// A task list that does not parse.
    #[error("task list `{0}`: expected e.g. `0-9` or `0,2,5-7`")]
    TaskList(String),
    /// A validation fraction outside [0, 1).
    #[error("--val-fraction {0} must be in [0, 1)")]
    ValFraction(f64),
    /// No candidate has a task index.
    #[error("no episodes with a task index to select from")]
    NoTasks,
    /// Both `--demos-per-task` and `--demos`.
    #[error("give --demos-per-task or --demos, not both")]
    BothSizes,
    /// `--demos` smaller than the number of tasks.
    #[error("--demos {demos} over {tasks} tasks is less than one per task")]
    LessThanOnePerTask {
        /// Episodes asked for in all.
        demos: usize,
        /// Tasks they spread over.
        tasks: usize,
    },
    /// `--demos-per-task 0`.
    #[error("--demos-per-task must be at least 1")]
    ZeroPerTask,
    /// A task asked for has no candidates.
    #[error("task {0} has no episodes")]
    EmptyTask(i64),
    /// A task has fewer candidates than asked for.
    #[error("task {task} has {found} episode(s), {requested} requested")]
    TooFewEpisodes {
        /// The task.
        task: i64,
        /// Its candidates.
        found: usize,
        /// Episodes per task asked for.
        requested: usize,
    },
    /// A task's selection is too small to hold out a validation episode.
    #[error(
        "task {task}: {selected} episode(s) selected, too few for a validation split (need 2; or --val-fraction 0)"
    )]
    NoValidation {
        /// The task.
        task: i64,
        /// Episodes selected for it.
        selected: usize,
    },
}

/// Why an id prefix names no single snapshot (see [`crate::refs::match_prefix`]).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PrefixError {
    /// No id starts with the prefix.
    #[error("no tag or snapshot id `{0}`")]
    NoMatch(String),
    /// Several ids start with the prefix.
    #[error("`{prefix}` matches {} snapshots ({}); give more of the id", .matches.len(), .matches.join(", "))]
    Ambiguous {
        /// The prefix as given.
        prefix: String,
        /// The short ids it matches.
        matches: Vec<String>,
    },
}

/// Why rows cannot make a retrieval index (see [`crate::retrieval::Index::new`]).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum IndexError {
    /// The columns disagree on the number of rows, or the key width is 0.
    #[error("index: {keys} key values, {rows} episodes, {tasks} tasks, {actions} action values do not describe {rows} rows of dim {dim}")]
    Shape {
        /// Key values given.
        keys: usize,
        /// Rows (episode codes) given.
        rows: usize,
        /// Task values given.
        tasks: usize,
        /// Action values given.
        actions: usize,
        /// Key width.
        dim: usize,
    },
    /// More rows than a row number can address.
    #[error("index: {rows} rows is more than {max} supported")]
    TooManyRows {
        /// Rows given.
        rows: usize,
        /// The most supported.
        max: u32,
    },
}
