//! Versioned tables: each table is a Delta table under `tables/<name>/`; every
//! change is one atomic Delta commit.

use crate::error::StoreError;
use crate::location::Store;
use crate::physical;
use crate::session::sql_in_list;
use deltalake::arrow::array::{AsArray, BooleanArray};
use deltalake::arrow::compute::{cast, filter_record_batch};
use deltalake::arrow::datatypes::DataType;
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::arrow::error::ArrowError;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::kernel::engine::arrow_conversion::TryIntoKernel as _;
use deltalake::kernel::transaction::CommitBuilder;
use deltalake::kernel::transaction::{CommitProperties, TransactionError};
use deltalake::kernel::StructType;
use deltalake::kernel::Transaction;
use deltalake::kernel::{Action, Add, LogicalFileView, Remove};
use deltalake::parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use deltalake::parquet::basic::Compression;
use deltalake::parquet::file::properties::{EnabledStatistics, WriterProperties};
use deltalake::parquet::schema::types::ColumnPath;
use deltalake::protocol::{DeltaOperation, SaveMode};
use deltalake::writer::{DeltaWriter, RecordBatchWriter};
use deltalake::{DeltaTable, DeltaTableBuilder, DeltaTableError};
use object_store::ObjectStoreExt as _;
use raid_schemas::columns::{features as f, steps as s};
use raid_schemas::layout;
use serde_json::Value;
use std::collections::HashMap;

/// A table's name, its current Delta version and its row count.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TableInfo {
    /// Table name.
    pub name: String,
    /// Latest committed Delta version (`None`: the table does not exist yet).
    pub version: Option<u64>,
    /// Rows in the latest version.
    pub rows: u64,
}

/// A writer's claim on a unit of work in one table (a source, an encoder's
/// features, ...): the Delta application-transaction id that every commit of the
/// unit carries, and the transaction version this writer last saw.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claim {
    /// The application-transaction id.
    pub app_id: String,
    /// The version this writer last saw (`None`: no commit under the claim yet).
    pub seen: Option<i64>,
}

impl Claim {
    /// A claim on `app_id` as first seen at `seen`.
    pub fn new(app_id: impl Into<String>, seen: Option<i64>) -> Self {
        Claim {
            app_id: app_id.into(),
            seen,
        }
    }
}

/// The outcome of an append under a [`Claim`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    /// Committed as this table version.
    Committed(u64),
    /// Another writer committed under the claim since it was seen (its transaction
    /// version is now this); nothing was written. Re-read, then retry or give up.
    Stale(Option<i64>),
}

/// The rows of a table that one unit of an append replaces, removed in the very
/// commit that adds the unit's rows: those whose string `column` holds one of
/// `values` (none, when `values` is empty).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Replaced {
    /// The string column that names the rows.
    pub column: String,
    /// Its values in the rows replaced.
    pub values: Vec<String>,
}

/// Data files written into one table and not committed yet: no reader sees them
/// until a commit lists them ([`Store::commit_staged_units`]), and
/// [`Store::discard_staged`] removes them.
#[derive(Debug, Clone, Default)]
pub struct StagedFiles {
    adds: Vec<Add>,
    /// The schema they were written with (`None`: no rows were written).
    schema: Option<SchemaRef>,
}

impl StagedFiles {
    /// Bytes of the written files.
    pub fn bytes(&self) -> u64 {
        self.adds.iter().map(|a| a.size.max(0) as u64).sum()
    }

    /// Adds the files of `other` (written with the same schema).
    pub fn extend(&mut self, other: StagedFiles) {
        self.adds.extend(other.adds);
        self.schema = self.schema.take().or(other.schema);
    }
}

/// Writes record batches into new data files of one table, encoding and streaming
/// them to storage as they come (a file is rolled at [`TARGET_FILE_BYTES`]), so a
/// long source never sits in memory whole. Nothing is committed, and a table that
/// does not exist yet is not created: `finish` hands the files over as
/// [`StagedFiles`].
pub struct TableFileWriter {
    store: Store,
    name: String,
    writer: Option<(RecordBatchWriter, SchemaRef)>,
}

/// Size at which a data file being written is closed and the next one begun.
pub const TARGET_FILE_BYTES: u64 = 64 << 20;

impl TableFileWriter {
    /// Encodes `batch` into the open file.
    pub async fn write(&mut self, batch: RecordBatch) -> Result<(), StoreError> {
        let err = |e| StoreError::delta(&self.name, e);
        let batch = physical::declared(batch).map_err(|e| err(e.into()))?;
        let (writer, _) = match &mut self.writer {
            Some(w) => w,
            None => {
                let w = self
                    .store
                    .data_file_writer(&self.name, batch.schema())
                    .await?;
                self.writer.insert((w, batch.schema()))
            }
        };
        writer.write(batch).await.map_err(err)
    }

    /// Closes the open file; every file written, uncommitted.
    pub async fn finish(self) -> Result<StagedFiles, StoreError> {
        let Some((mut writer, schema)) = self.writer else {
            return Ok(StagedFiles::default());
        };
        let adds = writer
            .flush()
            .await
            .map_err(|e| StoreError::delta(&self.name, e))?;
        Ok(StagedFiles {
            adds,
            schema: Some(schema),
        })
    }
}

/// Attempts at one commit before a lost race is reported as an error (each attempt
/// re-reads the table first).
const COMMIT_ATTEMPTS: u32 = 40;

/// Whether `e` says another writer committed first (the commit may be retried).
fn is_conflict(e: &DeltaTableError) -> bool {
    matches!(
        e,
        DeltaTableError::VersionAlreadyExists(_)
            | DeltaTableError::Transaction {
                source: TransactionError::CommitConflict(_)
                    | TransactionError::MaxCommitAttempts(_)
                    | TransactionError::VersionAlreadyExists(_)
            }
    )
}

/// Waits before retry `attempt`: a few milliseconds, growing, with jitter so two
/// writers that collided do not collide again in lockstep.
async fn back_off(attempt: u32) {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let ms = 5 * u64::from(attempt.min(20)) + u64::from(nanos % 20);
    tokio::time::sleep(std::time::Duration::from_millis(ms)).await;
}

/// The transaction version of `app_id` in the snapshot `table` holds.
async fn txn_version(table: &DeltaTable, app_id: &str) -> Result<Option<i64>, DeltaTableError> {
    table
        .snapshot()?
        .transaction_version(table.log_store().as_ref(), app_id)
        .await
}

/// Columns that hold raw frames or feature vectors: no dictionary, no min/max
/// statistics (megabytes of useless stats otherwise), and no data-skipping stats in
/// the Delta log.
const FRAME_COLUMNS: &[&str] = &[s::AGENTVIEW_RGB, s::EYE_IN_HAND_RGB, f::FEAT];

/// Columns that get Delta data-skipping statistics in each table.
fn stats_columns(table: &str) -> Option<&'static str> {
    match table {
        layout::STEPS => Some("episode_id,step"),
        layout::FEATURES => Some("episode_id,step,encoder_id,camera"),
        layout::EPISODE_STATS => Some("episode_id,field,dim"),
        _ => None,
    }
}

/// Largest row group a writer buffers before writing it out: 1024 steps of large
/// frames would otherwise hold gigabytes in memory.
const MAX_ROW_GROUP_BYTES: usize = 32 << 20;

fn writer_properties() -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_max_row_group_row_count(Some(1024))
        .set_max_row_group_bytes(Some(MAX_ROW_GROUP_BYTES));
    for c in FRAME_COLUMNS {
        let path = ColumnPath::from(*c);
        b = b
            .set_column_dictionary_enabled(path.clone(), false)
            .set_column_statistics_enabled(path, EnabledStatistics::None);
    }
    b.build()
}

impl Store {
    /// Opens table `name` afresh, replaying its whole log; `Ok(None)` when it has
    /// never been written. Readers want [`Store::current_table`].
    pub async fn load_table(&self, name: &str) -> Result<Option<DeltaTable>, StoreError> {
        let mut table = self.table_handle(name)?;
        let err = |e| StoreError::delta(name, e);
        if !table.verify_deltatable_existence().await.map_err(err)? {
            return Ok(None);
        }
        table.load().await.map_err(err)?;
        Ok(Some(table))
    }

    /// Whether table `name` has a commit after `version` (`None`: any commit at
    /// all). Delta versions are consecutive and every commit writes its own log
    /// file, so one existence check of the next one answers without reading the log.
    pub async fn has_newer_version(
        &self,
        name: &str,
        version: Option<u64>,
    ) -> Result<bool, StoreError> {
        let next = version.map_or(0, |v| v + 1);
        self.object_exists(&format!(
            "{}/_delta_log/{next:020}.json",
            raid_schemas::layout::table_path(name)
        ))
        .await
    }

    /// Table `name` at its latest version, to read: the handle this store last used
    /// brought up to date (reading only the newer commits), else loaded afresh.
    /// `Ok(None)` when it has never been written.
    pub async fn current_table(&self, name: &str) -> Result<Option<DeltaTable>, StoreError> {
        let table = self.latest_table(name).await?;
        if let Some(t) = &table {
            self.remember(name, t.clone());
        }
        Ok(table)
    }

    /// [`Store::current_table`], taking the kept handle out (a writer puts its
    /// committed handle back with [`Store::remember`]).
    async fn latest_table(&self, name: &str) -> Result<Option<DeltaTable>, StoreError> {
        let kept = self.tables.lock().expect("table cache lock").remove(name);
        match kept {
            Some(mut t) => {
                t.update_incremental(None)
                    .await
                    .map_err(|e| StoreError::delta(name, e))?;
                Ok(Some(t))
            }
            None => self.load_table(name).await,
        }
    }

    /// Keeps `table` as the handle the next use of `name` starts from.
    fn remember(&self, name: &str, table: DeltaTable) {
        self.tables
            .lock()
            .expect("table cache lock")
            .insert(name.to_string(), table);
    }

    /// An unloaded handle on table `name` (which may not exist yet).
    fn table_handle(&self, name: &str) -> Result<DeltaTable, StoreError> {
        let url = self.url_of(&layout::table_path(name));
        DeltaTableBuilder::from_url(url)
            .and_then(|b| {
                b.with_storage_options(self.storage_options().clone())
                    .build()
            })
            .map_err(|e| StoreError::delta(name, e))
    }

    /// Appends `batches` to table `name` in one atomic commit (creating the table on
    /// first write) and returns the new version. `metadata` goes into the commit info.
    /// A commit that loses a race with another writer is retried on the new version.
    pub async fn append(
        &self,
        name: &str,
        batches: Vec<RecordBatch>,
        metadata: HashMap<String, Value>,
    ) -> Result<u64, StoreError> {
        let outcomes = self
            .commit_append(name, Vec::new(), vec![batches], metadata)
            .await?;
        match outcomes.first() {
            Some(Appended::Committed(version)) => Ok(*version),
            _ => unreachable!("an unclaimed append commits or fails"),
        }
    }

    /// Appends `batches` under `claim`: the rows are committed only if no other writer
    /// committed under the same claim since this writer last saw it (`claim.seen`),
    /// and that check and the write are one atomic Delta commit (the claim is an
    /// application transaction of the commit; two commits under one claim conflict).
    /// On success `claim.seen` moves to this commit's transaction version.
    pub async fn append_claimed(
        &self,
        name: &str,
        claim: &mut Claim,
        batches: Vec<RecordBatch>,
        metadata: HashMap<String, Value>,
    ) -> Result<Appended, StoreError> {
        let outcomes = self
            .commit_append(name, vec![claim], vec![batches], metadata)
            .await?;
        Ok(outcomes[0])
    }

    /// The transaction version of `app_id` in table `name` now (`None`: no commit was
    /// ever made under it, or the table does not exist).
    pub async fn claim_version(&self, name: &str, app_id: &str) -> Result<Option<i64>, StoreError> {
        let Some(table) = self.latest_table(name).await? else {
            return Ok(None);
        };
        let version = txn_version(&table, app_id)
            .await
            .map_err(|e| StoreError::delta(name, e))?;
        self.remember(name, table);
        Ok(version)
    }

    /// [`Store::append_claimed`] for several units at once, in one atomic commit:
    /// unit `i` is `units[i]` under `claims[i]`. A unit whose claim another writer
    /// committed under since it was seen is left out (its outcome is `Stale`); the
    /// others land together or not at all, each claim an application transaction of
    /// the one commit. Returns each unit's outcome, in order.
    pub async fn append_claimed_units(
        &self,
        name: &str,
        claims: &mut [Claim],
        units: Vec<Vec<RecordBatch>>,
        metadata: HashMap<String, Value>,
    ) -> Result<Vec<Appended>, StoreError> {
        assert_eq!(claims.len(), units.len(), "one claim per unit");
        self.commit_append(name, claims.iter_mut().collect(), units, metadata)
            .await
    }

    /// [`Store::append_claimed_units`], where the commit that adds unit `i` also
    /// removes the rows `replaced[i]` names (the files holding them are rewritten
    /// without them), so a reader sees the old rows or the new ones, never both and
    /// never neither. A stale unit adds and removes nothing. Each data file whose
    /// statistics allow a replaced row is read whole: this is for small tables
    /// (`episodes`), not for `steps`.
    pub async fn append_claimed_units_replacing(
        &self,
        name: &str,
        claims: &mut [Claim],
        units: Vec<Vec<RecordBatch>>,
        replaced: Vec<Replaced>,
        metadata: HashMap<String, Value>,
    ) -> Result<Vec<Appended>, StoreError> {
        assert_eq!(claims.len(), units.len(), "one claim per unit");
        assert_eq!(replaced.len(), units.len(), "one replacement per unit");
        let staged = self.stage_units(name, units).await?;
        let claims = claims.iter_mut().collect();
        self.commit_staged(name, claims, staged, &replaced, metadata)
            .await
    }

    /// Every append: each unit's rows are written into data files once, then
    /// committed by [`Store::commit_staged_units`]. `claims` is empty (one
    /// unclaimed unit) or one per unit.
    async fn commit_append(
        &self,
        name: &str,
        claims: Vec<&mut Claim>,
        units: Vec<Vec<RecordBatch>>,
        metadata: HashMap<String, Value>,
    ) -> Result<Vec<Appended>, StoreError> {
        let staged = self.stage_units(name, units).await?;
        self.commit_staged(name, claims, staged, &[], metadata)
            .await
    }

    /// Writes each unit's rows into uncommitted data files of table `name`.
    async fn stage_units(
        &self,
        name: &str,
        units: Vec<Vec<RecordBatch>>,
    ) -> Result<Vec<StagedFiles>, StoreError> {
        let mut staged = Vec::with_capacity(units.len());
        for unit in units {
            let mut writer = self.table_file_writer(name);
            for batch in unit {
                writer.write(batch).await?;
            }
            staged.push(writer.finish().await?);
        }
        Ok(staged)
    }

    /// A writer of new, uncommitted data files of table `name` (which need not
    /// exist yet).
    pub fn table_file_writer(&self, name: &str) -> TableFileWriter {
        TableFileWriter {
            store: self.clone(),
            name: name.to_string(),
            writer: None,
        }
    }

    /// The delta-rs writer behind a [`TableFileWriter`]: with the table's own
    /// statistics settings when it exists, else for its location with `schema`.
    async fn data_file_writer(
        &self,
        name: &str,
        schema: SchemaRef,
    ) -> Result<RecordBatchWriter, StoreError> {
        let err = |e| StoreError::delta(name, e);
        // The writer needs only the table's schema and settings, which no commit of
        // raidstore changes: a kept handle serves as it is, without a log read.
        let kept = self
            .tables
            .lock()
            .expect("table cache lock")
            .get(name)
            .cloned();
        let table = match kept {
            Some(t) => Some(t),
            None => self.current_table(name).await?,
        };
        let writer = match table {
            Some(table) => RecordBatchWriter::for_table(&table).map_err(err)?,
            None => RecordBatchWriter::try_new(
                self.url_of(&layout::table_path(name)),
                schema,
                None,
                Some(self.storage_options().clone()),
            )
            .map_err(err)?,
        };
        Ok(writer
            .with_writer_properties(writer_properties())
            .with_target_file_size(TARGET_FILE_BYTES))
    }

    /// Commits staged files of table `name` in one atomic commit, unit `i` being
    /// `units[i]` under `claims[i]`, as [`Store::append_claimed_units`] commits
    /// rows: a unit whose claim moved is left out (`Stale`) and its files removed.
    /// Returns each unit's outcome, in order.
    pub async fn commit_staged_units(
        &self,
        name: &str,
        claims: &mut [Claim],
        units: Vec<StagedFiles>,
        metadata: HashMap<String, Value>,
    ) -> Result<Vec<Appended>, StoreError> {
        assert_eq!(claims.len(), units.len(), "one claim per unit");
        self.commit_staged(name, claims.iter_mut().collect(), units, &[], metadata)
            .await
    }

    /// Removes staged files that will never be committed.
    pub async fn discard_staged(&self, name: &str, files: StagedFiles) {
        for add in files.adds {
            let rel = format!("{}/{}", layout::table_path(name), add.path);
            if let Err(e) = self.delete_object(&rel).await {
                tracing::warn!("table `{name}`: cannot remove uncommitted file {rel}: {e}");
            }
        }
    }

    /// The commit loop: re-read the table, leave out the units whose claim moved,
    /// commit the rest's files in one commit, with the rows they replace removed;
    /// on a lost race, start again from the new version (the units' files stay as
    /// written, the rewritten ones are written anew). `claims` is empty (one
    /// unclaimed unit) or one per unit; `replaced` is empty or one per unit.
    async fn commit_staged(
        &self,
        name: &str,
        mut claims: Vec<&mut Claim>,
        mut units: Vec<StagedFiles>,
        replaced: &[Replaced],
        metadata: HashMap<String, Value>,
    ) -> Result<Vec<Appended>, StoreError> {
        let err = |e| StoreError::delta(name, e);
        let mut attempt = 0;
        loop {
            let Some(table) = self.latest_table(name).await? else {
                // Created by a commit of its own first: delta-rs commits a lost
                // creation race over the winner without checking it for conflicts,
                // so a claimed commit must never be the one that creates a table.
                match units.iter().find_map(|u| u.schema.clone()) {
                    Some(schema) => {
                        self.create_table(name, schema).await?;
                        continue;
                    }
                    None => return Err(err(DeltaTableError::Generic("nothing to append".into()))),
                }
            };
            let mut outcomes: Vec<Option<Appended>> = vec![None; units.len()];
            let mut txns = Vec::new();
            // Each lookup replays the log's transactions on the blocking pool: all
            // at once, not one after another.
            let lookups = claims.iter().map(|c| txn_version(&table, &c.app_id));
            let versions = futures::future::try_join_all(lookups).await.map_err(err)?;
            for (i, (c, current)) in claims.iter().zip(versions).enumerate() {
                if c.seen == current {
                    txns.push(Transaction::new(&c.app_id, current.map_or(1, |v| v + 1)));
                } else {
                    outcomes[i] = Some(Appended::Stale(current));
                }
            }
            let live: Vec<usize> = (0..units.len())
                .filter(|&i| outcomes[i].is_none())
                .collect();
            if live.is_empty() {
                self.remember(name, table);
                self.discard_stale(name, &outcomes, &mut units).await;
                return Ok(outcomes.into_iter().flatten().collect());
            }
            let mut actions: Vec<Action> = live
                .iter()
                .flat_map(|&i| units[i].adds.iter().cloned().map(Action::Add))
                .collect();
            let removing: Vec<&Replaced> = live.iter().filter_map(|&i| replaced.get(i)).collect();
            let rewrite = self.rewrite_without(name, &table, &removing).await?;
            actions.extend(rewrite.actions());
            let props = CommitProperties::default()
                .with_metadata(metadata.clone())
                .with_application_transactions(txns.clone());
            let operation = rewrite.operation();
            let snapshot = table.snapshot().map_err(err)?;
            let commit = CommitBuilder::from(props)
                .with_actions(actions)
                .build(Some(snapshot), table.log_store(), operation)
                .await;
            if commit.is_err() {
                // Rewritten from this version: the next attempt rewrites from its own.
                self.discard_staged(name, rewrite.kept).await;
            }
            match commit {
                Ok(done) => {
                    let version = done.version();
                    let mut table = table;
                    table.state = Some(done.snapshot());
                    self.remember(name, table);
                    self.discard_stale(name, &outcomes, &mut units).await;
                    let claimed = claims.iter_mut().enumerate();
                    for (c, txn) in claimed.filter(|(i, _)| outcomes[*i].is_none()).zip(&txns) {
                        c.1.seen = Some(txn.version);
                    }
                    let committed = Appended::Committed(version);
                    return Ok(outcomes
                        .into_iter()
                        .map(|o| o.unwrap_or(committed))
                        .collect());
                }
                Err(e) if is_conflict(&e) && attempt + 1 < COMMIT_ATTEMPTS => {
                    attempt += 1;
                    tracing::debug!("table `{name}`: commit lost a race ({e}); retrying");
                    back_off(attempt).await;
                }
                Err(e) => return Err(err(e)),
            }
        }
    }

    /// The files of `table` that hold rows `replaced` names, and what replaces them:
    /// their other rows, written into new files. Nothing when no row matches.
    async fn rewrite_without(
        &self,
        name: &str,
        table: &DeltaTable,
        replaced: &[&Replaced],
    ) -> Result<Rewrite, StoreError> {
        let mut rewrite = Rewrite::default();
        let replaced: Vec<&Replaced> = replaced
            .iter()
            .copied()
            .filter(|r| !r.values.is_empty())
            .collect();
        if replaced.is_empty() {
            return Ok(rewrite);
        }
        let err = |e| StoreError::delta(name, e);
        let mut writer = self.table_file_writer(name);
        let files: Vec<LogicalFileView> = table
            .snapshot()
            .map_err(err)?
            .log_data()
            .into_iter()
            .collect();
        for file in files.iter().filter(|f| may_hold(f, &replaced)) {
            if file.deletion_vector_descriptor().is_some() {
                let why = format!(
                    "{}: has a deletion vector, which raidstore does not rewrite",
                    file.path()
                );
                return Err(err(DeltaTableError::Generic(why)));
            }
            let batches = read_data_file(table, file).await.map_err(err)?;
            let mut kept = Vec::with_capacity(batches.len());
            let mut hit = false;
            for batch in batches {
                let keep = keep_mask(&batch, &replaced).map_err(|e| err(e.into()))?;
                hit |= keep.true_count() < batch.num_rows();
                kept.push(filter_record_batch(&batch, &keep).map_err(|e| err(e.into()))?);
            }
            if hit {
                rewrite.removes.push(file.remove_action(true));
                for batch in kept.into_iter().filter(|b| b.num_rows() > 0) {
                    writer.write(batch).await?;
                }
            }
        }
        rewrite.kept = writer.finish().await?;
        if !rewrite.removes.is_empty() {
            rewrite.predicates = replaced
                .iter()
                .map(|r| sql_in_list(&r.column, &r.values))
                .collect();
        }
        Ok(rewrite)
    }

    /// Removes the files of the units left out as stale.
    async fn discard_stale(
        &self,
        name: &str,
        outcomes: &[Option<Appended>],
        units: &mut [StagedFiles],
    ) {
        for (o, unit) in outcomes.iter().zip(units) {
            if o.is_some() {
                self.discard_staged(name, std::mem::take(unit)).await;
            }
        }
    }

    /// Creates table `name` with `schema` and no rows, unless it exists (two creators
    /// at once are fine: both end with the one table).
    async fn create_table(&self, name: &str, schema: SchemaRef) -> Result<(), StoreError> {
        let err = |e| StoreError::delta(name, e);
        let columns: StructType = schema
            .as_ref()
            .try_into_kernel()
            .map_err(|e| err(DeltaTableError::Generic(format!("schema: {e}"))))?;
        let mut create = self
            .table_handle(name)?
            .create()
            .with_columns(columns.fields().cloned())
            .with_save_mode(SaveMode::Ignore);
        if let Some(cols) = stats_columns(name) {
            create = create.with_configuration([("delta.dataSkippingStatsColumns", Some(cols))]);
        }
        match create.await {
            Ok(table) => {
                self.remember(name, table);
                Ok(())
            }
            Err(e) if is_conflict(&e) => Ok(()),
            Err(e) => Err(err(e)),
        }
    }

    /// Deletes the rows of table `name` matching the SQL `predicate` in one commit.
    /// Returns the new version, or `None` when nothing matched (no commit is made).
    pub async fn delete_where(
        &self,
        name: &str,
        predicate: &str,
    ) -> Result<Option<u64>, StoreError> {
        self.delete_unless_claimed(name, predicate, None).await
    }

    /// Deletes the rows matching `predicate` only while no commit was ever made under
    /// `unless` (when given): the check and the delete read the same table version,
    /// and a delete that races a new write of matching rows is retried, so rows
    /// written under that claim are never removed.
    pub async fn delete_unless_claimed(
        &self,
        name: &str,
        predicate: &str,
        unless: Option<&str>,
    ) -> Result<Option<u64>, StoreError> {
        let err = |e| StoreError::delta(name, e);
        let mut attempt = 0;
        loop {
            let Some(table) = self.latest_table(name).await? else {
                return Ok(None);
            };
            if let Some(app_id) = unless {
                if txn_version(&table, app_id).await.map_err(err)?.is_some() {
                    self.remember(name, table);
                    return Ok(None);
                }
            }
            let before = table.version();
            match table.delete().with_predicate(predicate).await {
                Ok((table, metrics)) => {
                    let after = table.version();
                    self.remember(name, table);
                    if metrics.num_deleted_rows.unwrap_or(0) == 0 {
                        return Ok(None);
                    }
                    return Ok(after.filter(|v| Some(*v) != before));
                }
                Err(e) if is_conflict(&e) && attempt + 1 < COMMIT_ATTEMPTS => {
                    attempt += 1;
                    tracing::debug!("table `{name}`: delete lost a race ({e}); retrying");
                    back_off(attempt).await;
                }
                Err(e) => return Err(err(e)),
            }
        }
    }

    /// Version and row count of every table of the store.
    pub async fn table_info(&self) -> Result<Vec<TableInfo>, StoreError> {
        let mut out = Vec::new();
        for name in layout::TABLES {
            let info = match self.current_table(name).await? {
                None => TableInfo {
                    name: name.to_string(),
                    version: None,
                    rows: 0,
                },
                Some(t) => TableInfo {
                    name: name.to_string(),
                    version: t.version(),
                    rows: row_count(&t).map_err(|e| StoreError::delta(name, e))?,
                },
            };
            out.push(info);
        }
        Ok(out)
    }
}

/// The files an append removes in its commit, and the files of their rows it keeps.
#[derive(Default)]
struct Rewrite {
    removes: Vec<Remove>,
    kept: StagedFiles,
    /// What the removed rows match, one predicate per replaced set.
    predicates: Vec<String>,
}

impl Rewrite {
    /// The actions the commit adds for it: the kept rows' files, the removals.
    fn actions(&self) -> impl Iterator<Item = Action> + '_ {
        let adds = self.kept.adds.iter().cloned().map(Action::Add);
        adds.chain(self.removes.iter().cloned().map(Action::Remove))
    }

    /// The commit's operation: an append, or a write that replaces the rows its
    /// predicate matches (Delta's `replaceWhere`).
    fn operation(&self) -> DeltaOperation {
        if self.removes.is_empty() {
            return DeltaOperation::Write {
                mode: SaveMode::Append,
                partition_by: None,
                predicate: None,
            };
        }
        DeltaOperation::Write {
            mode: SaveMode::Overwrite,
            partition_by: None,
            predicate: Some(self.predicates.join(" OR ")),
        }
    }
}

/// Whether `file` may hold a row `replaced` names: its statistics' range of the
/// column covers one of the values (a file without statistics may).
fn may_hold(file: &LogicalFileView, replaced: &[&Replaced]) -> bool {
    let Some(stats) = file
        .stats()
        .and_then(|s| serde_json::from_str::<Value>(&s).ok())
    else {
        return true;
    };
    replaced.iter().any(|r| {
        let bound = |side: &str| stats[side][r.column.as_str()].as_str().map(str::to_string);
        match (bound("minValues"), bound("maxValues")) {
            (Some(lo), Some(hi)) => r.values.iter().any(|v| lo <= *v && *v <= hi),
            _ => true,
        }
    })
}

/// Every row of one data file of `table` (a file of raidstore's, so without
/// deletion vectors).
async fn read_data_file(
    table: &DeltaTable,
    file: &LogicalFileView,
) -> Result<Vec<RecordBatch>, DeltaTableError> {
    let objects = table.log_store().object_store(None);
    let bytes = objects
        .get(&file.object_store_path())
        .await?
        .bytes()
        .await?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(bytes)?.build()?;
    Ok(reader.collect::<Result<Vec<_>, _>>()?)
}

/// Which rows of `batch` to keep: those whose column of every `replaced` holds
/// none of its values.
fn keep_mask(batch: &RecordBatch, replaced: &[&Replaced]) -> Result<BooleanArray, ArrowError> {
    let mut keep = vec![true; batch.num_rows()];
    for r in replaced {
        let column = batch.column_by_name(&r.column).ok_or_else(|| {
            ArrowError::SchemaError(format!("no column `{}` to replace rows by", r.column))
        })?;
        let column = cast(column, &DataType::Utf8)?;
        let values: std::collections::HashSet<&str> = r.values.iter().map(String::as_str).collect();
        for (k, v) in keep.iter_mut().zip(column.as_string::<i32>().iter()) {
            *k &= !v.is_some_and(|v| values.contains(v));
        }
    }
    Ok(BooleanArray::from(keep))
}

/// Row count from the Delta log's per-file statistics (no data file is read).
fn row_count(table: &DeltaTable) -> Result<u64, DeltaTableError> {
    let snapshot = table.snapshot()?;
    let mut rows = 0u64;
    for add in snapshot.log_data() {
        rows += add.num_records().unwrap_or(0) as u64;
    }
    Ok(rows)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use deltalake::arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, StringArray};
    use raid_schemas::schema::episodes_schema;
    use std::sync::Arc;

    pub(crate) fn episodes(ids: &[&str]) -> RecordBatch {
        let n = ids.len();
        let s = |v: &str| -> ArrayRef { Arc::new(StringArray::from(vec![v; n])) };
        RecordBatch::try_new(
            episodes_schema(),
            vec![
                Arc::new(StringArray::from(ids.to_vec())),
                s("d"),
                Arc::new(Int32Array::from(vec![Some(0); n])),
                s("t"),
                s("l"),
                s("u"),
                s("sha"),
                s("f"),
                s("demo_0"),
                Arc::new(Int64Array::from(vec![3; n])),
                Arc::new(Float64Array::from(vec![20.0; n])),
                s("opengl"),
                s("{}"),
            ],
        )
        .unwrap()
    }

    #[tokio::test]
    async fn appends_are_versioned_commits_and_deletes_only_commit_when_matching() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        assert!(store.load_table(layout::EPISODES).await.unwrap().is_none());
        let v0 = store
            .append(
                layout::EPISODES,
                vec![episodes(&["a", "b"])],
                HashMap::new(),
            )
            .await
            .unwrap();
        let v1 = store
            .append(layout::EPISODES, vec![episodes(&["c"])], HashMap::new())
            .await
            .unwrap();
        // Version 0 is the table's creation; each append is one more.
        assert_eq!((v0, v1), (1, 2));
        let info = store.table_info().await.unwrap();
        assert_eq!(
            info[0],
            TableInfo {
                name: "episodes".into(),
                version: Some(2),
                rows: 3
            }
        );
        assert_eq!(info[1].version, None);
        assert_eq!(
            store
                .delete_where(layout::EPISODES, "episode_id = 'zzz'")
                .await
                .unwrap(),
            None
        );
        assert_eq!(
            store
                .delete_where(layout::EPISODES, "episode_id = 'a'")
                .await
                .unwrap(),
            Some(3)
        );
        assert_eq!(store.table_info().await.unwrap()[0].rows, 2);
    }

    #[tokio::test]
    async fn a_claim_admits_one_writer_per_version_seen() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        let (t, app) = (layout::EPISODES, "unit-a");
        assert_eq!(store.claim_version(t, app).await.unwrap(), None);
        // Two writers that both saw the unit unwritten: the first commits...
        let (mut first, mut second) = (Claim::new(app, None), Claim::new(app, None));
        let a = store.append_claimed(t, &mut first, vec![episodes(&["a"])], HashMap::new());
        assert_eq!(a.await.unwrap(), Appended::Committed(1));
        assert_eq!(first.seen, Some(1));
        // ...the second is told it is stale and writes nothing.
        let b = store.append_claimed(t, &mut second, vec![episodes(&["a"])], HashMap::new());
        assert_eq!(b.await.unwrap(), Appended::Stale(Some(1)));
        assert_eq!(store.table_info().await.unwrap()[0].rows, 1);
        // Having re-read, it may commit at the version it now knows.
        second.seen = Some(1);
        let c = store.append_claimed(t, &mut second, vec![episodes(&["b"])], HashMap::new());
        assert_eq!(c.await.unwrap(), Appended::Committed(2));
        assert_eq!(store.claim_version(t, app).await.unwrap(), Some(2));
        // Other claims and a fresh handle on the store see the same.
        let other = Store::open(dir.path().to_str().unwrap()).unwrap();
        assert_eq!(other.claim_version(t, app).await.unwrap(), Some(2));
        assert_eq!(other.claim_version(t, "unit-b").await.unwrap(), None);
        // A delete guarded by a claim that exists removes nothing.
        let d = store.delete_unless_claimed(t, "episode_id = 'a'", Some(app));
        assert_eq!(d.await.unwrap(), None);
        assert_eq!(store.table_info().await.unwrap()[0].rows, 2);
    }

    /// The episode ids of table `episodes` at its latest version, sorted.
    async fn episode_ids(store: &Store) -> Vec<String> {
        let ctx = store
            .session(crate::SessionOptions::default())
            .await
            .unwrap();
        let q = "SELECT episode_id FROM episodes ORDER BY episode_id";
        let batches = ctx.sql(q).await.unwrap().collect().await.unwrap();
        let mut out = Vec::new();
        for b in batches {
            let col = crate::columns::strings(&b, "episode_id").unwrap();
            out.extend(col.iter().flatten().map(str::to_string));
        }
        out
    }

    #[tokio::test]
    async fn a_replacing_append_removes_the_rows_it_replaces_in_its_own_commit() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        let t = layout::EPISODES;
        store
            .append(t, vec![episodes(&["a", "b"])], HashMap::new())
            .await
            .unwrap();
        let v = store
            .append(t, vec![episodes(&["c"])], HashMap::new())
            .await
            .unwrap();
        let replace = |ids: &[&str]| Replaced {
            column: "episode_id".into(),
            values: ids.iter().map(|s| s.to_string()).collect(),
        };
        let mut claims = [Claim::new("unit-d", None), Claim::new("unit-e", Some(7))];
        let outcomes = store
            .append_claimed_units_replacing(
                t,
                &mut claims,
                vec![vec![episodes(&["d"])], vec![episodes(&["e"])]],
                vec![replace(&["a", "c"]), replace(&["b"])],
                HashMap::new(),
            )
            .await
            .unwrap();
        assert_eq!(
            outcomes,
            [Appended::Committed(v + 1), Appended::Stale(None)]
        );
        assert_eq!(
            episode_ids(&store).await,
            ["b", "d"],
            "a stale unit removes nothing"
        );
        // Nothing to replace: a plain append.
        let mut claims = [Claim::new("unit-f", None)];
        let none = store
            .append_claimed_units_replacing(
                t,
                &mut claims,
                vec![vec![episodes(&["f"])]],
                vec![replace(&["zzz"])],
                HashMap::new(),
            )
            .await
            .unwrap();
        assert_eq!(none, [Appended::Committed(v + 2)]);
        assert_eq!(episode_ids(&store).await, ["b", "d", "f"]);
    }

    #[tokio::test]
    async fn fixed_size_lists_are_stored_as_the_lists_the_schema_declares() {
        use deltalake::arrow::array::{Array, FixedSizeListArray, Float32Array};
        use deltalake::arrow::datatypes::{DataType, Field, Schema};
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("with space").to_str().unwrap()).unwrap();
        let item = Arc::new(Field::new("item", DataType::Float32, true));
        let v = FixedSizeListArray::try_new(
            item,
            2,
            Arc::new(Float32Array::from(vec![1.0, 2.0])),
            None,
        )
        .unwrap();
        let schema = Schema::new(vec![Field::new("v", v.data_type().clone(), true)]);
        let batch = RecordBatch::try_new(Arc::new(schema), vec![Arc::new(v)]).unwrap();
        store
            .append("t", vec![batch], HashMap::new())
            .await
            .unwrap();
        let table = store.load_table("t").await.unwrap().unwrap();
        let files: Vec<String> = table.get_file_uris().unwrap().collect();
        assert_eq!(files.len(), 1);
        let path = files[0].trim_start_matches("file://");
        let reader =
            deltalake::parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
                std::fs::File::open(path).unwrap(),
            )
            .unwrap();
        let field = reader.schema().field(0).clone();
        assert!(matches!(field.data_type(), DataType::List(_)), "{field:?}");
    }
}
