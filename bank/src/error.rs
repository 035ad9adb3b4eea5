//! Errors of the bank stage.

use raid_schemas::SchemaError;
use raid_stats::StatsError;
use raid_store::StoreError;
use thiserror::Error;

/// Errors building, resolving, loading or querying a bank.
#[derive(Debug, Error)]
pub enum BankError {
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
    /// A reference matches no snapshot, or several.
    #[error("bank reference `{reference}`: {reason}")]
    Ref {
        /// The reference as given (`NAME` or `NAME@TAG_OR_ID_PREFIX`).
        reference: String,
        /// Why it does not resolve.
        reason: String,
    },
    /// A reference whose id prefix names no snapshot of its bank, or several.
    #[error("bank reference `{reference}`: {error} in bank `{name}`")]
    Prefix {
        /// The reference as given (`NAME@ID_PREFIX`).
        reference: String,
        /// The bank it names.
        name: String,
        /// Why the prefix names no single snapshot.
        error: Box<PrefixError>,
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
    /// A bank or tag name that is not allowed (see [`raid_schemas::bank::check_name`]).
    #[error(transparent)]
    Name(#[from] SchemaError),
    /// No episode of the dataset has a task index to select.
    #[error("bank selection: no episodes with a task index in dataset `{dataset}` (datasets: {})", none_or_list(.datasets))]
    NoCandidates {
        /// The dataset asked for.
        dataset: String,
        /// The datasets the store holds, sorted.
        datasets: Vec<String>,
    },
    /// Selected episodes without rows in `episode_stats`.
    #[error("bank selection: {missing} of {selected} episodes have no statistics; run `raidstore stats` first")]
    MissingStats {
        /// Episodes without statistics.
        missing: usize,
        /// Episodes whose statistics the build merges.
        selected: usize,
    },
    /// The merged statistics lack a 7-dim `action` field.
    #[error("bank selection: episode statistics hold no 7-dim `action` field")]
    NoActionStats,
    /// A selection whose served split has no transition.
    #[error("bank selection: the selection has no training transitions to serve")]
    NothingToServe,
    /// The encoder of the selection was never run on this store.
    #[error(
        "features: encoder `{encoder_id}` has no features in this store (no {path}); run `raidstore features` with it first, \
         `raidstore encoders` lists those that have"
    )]
    NoEncoder {
        /// The encoder id asked for.
        encoder_id: String,
        /// Its registry entry, absent (`encoders/<id>.json`).
        path: String,
    },
    /// An encoder registry entry that is not JSON.
    #[error("features: {path}: {error}")]
    EncoderJson {
        /// The entry (`encoders/<id>.json`).
        path: String,
        /// Why it does not parse.
        error: serde_json::Error,
    },
    /// An encoder registry entry without its feature width.
    #[error("features: {path}: no `dim`")]
    EncoderNoDim {
        /// The entry (`encoders/<id>.json`).
        path: String,
    },
    /// A selected transition whose frame has no feature of the encoder (boxed: it
    /// is rare, and keeps every `Result` of the crate small).
    #[error(
        "features: encoder {e} has no {c} feature for episode {} step {}; \
         run `raidstore features --encoder {e} --camera {c}`",
        .0.episode, .0.step, e = .0.encoder_id, c = .0.camera
    )]
    MissingFeature(Box<MissingFeature>),
    /// A payload or segment without a column it must have.
    #[error("payload has no column `{column}`")]
    NoPayloadColumn {
        /// The column missing.
        column: String,
    },
    /// A payload or segment column of another type than its schema says.
    #[error("payload column `{column}` is not {expected}")]
    PayloadColumnType {
        /// The column read.
        column: String,
        /// What it should hold, e.g. `a list of 7 f32`, `text`.
        expected: String,
    },
    /// A tag that kept being moved by others while this move retried.
    #[error("tag {name}@{tag}: gave up after {attempts} concurrent moves")]
    TagContended {
        /// Bank name.
        name: String,
        /// The tag that other moves kept taking.
        tag: String,
        /// Moves tried.
        attempts: usize,
    },
    /// A query for a transition the bank does not hold.
    #[error("bank {snapshot} has no transition ({episode}, step {step})")]
    NoTransition {
        /// The snapshot, as `name@short-id`.
        snapshot: String,
        /// The episode asked for.
        episode: String,
        /// The step asked for.
        step: i64,
    },
    /// A run manifest that is not JSON (`bank gc` reads every one).
    #[error("{path}: {error}")]
    RunManifestJson {
        /// The manifest (`runs/<id>/manifest.json`).
        path: String,
        /// Why it does not parse.
        error: serde_json::Error,
    },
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

/// A frame of a selected transition without the feature a build needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MissingFeature {
    /// The encoder of the selection.
    pub encoder_id: String,
    /// The camera of the selection.
    pub camera: String,
    /// The episode of the transition.
    pub episode: String,
    /// The step (t or t+1) whose feature is missing.
    pub step: i64,
}

/// `items` joined by `, `, or `none`.
fn none_or_list(items: &[String]) -> String {
    if items.is_empty() {
        "none".into()
    } else {
        items.join(", ")
    }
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
        /// The task index short of episodes.
        task: i64,
        /// Episodes of that task among the candidates.
        found: usize,
        /// Episodes per task asked for.
        requested: usize,
    },
    /// A task's selection is too small to hold out a validation episode.
    #[error(
        "task {task}: {selected} episode(s) selected, too few for a validation split (need 2; or --val-fraction 0)"
    )]
    NoValidation {
        /// The task index whose selection is too small.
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
        /// The id prefix as given (hex, at least 4 characters).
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
        /// Length of the flat key array (rows × dim when consistent).
        keys: usize,
        /// Rows (episode codes) given.
        rows: usize,
        /// Length of the task array (one per row when consistent).
        tasks: usize,
        /// Length of the flat action array (rows × 7 when consistent).
        actions: usize,
        /// Key width.
        dim: usize,
    },
    /// More rows than a row number can address.
    #[error("index: {rows} rows is more than {max} supported")]
    TooManyRows {
        /// Rows the index was asked to hold.
        rows: usize,
        /// The most supported.
        max: u32,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bank_error_stays_small_enough_to_return_unboxed() {
        // Rare errors with many fields are boxed, so that every `Result` of the
        // crate (and of the stages' errors that wrap it) stays cheap to return.
        let size = std::mem::size_of::<BankError>();
        assert!(size <= 80, "BankError is {size} bytes");
    }
}
