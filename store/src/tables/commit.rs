//! Commits: appends (of rows or of staged files) in one atomic Delta commit each,
//! under [`Claim`]s that admit one writer per version seen, retried when another
//! writer committed first; and deletes, guarded the same way.

use super::rewrite::Replaced;
use super::staging::StagedFiles;
use crate::error::StoreError;
use crate::location::Store;
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::kernel::engine::arrow_conversion::TryIntoKernel as _;
use deltalake::kernel::transaction::{CommitBuilder, CommitProperties, TransactionError};
use deltalake::kernel::{Action, StructType, Transaction};
use deltalake::protocol::SaveMode;
use deltalake::{DeltaTable, DeltaTableError};
use raid_schemas::layout;
use serde_json::Value;
use std::collections::HashMap;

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

/// Columns that get Delta data-skipping statistics in each table.
fn stats_columns(table: &str) -> Option<&'static str> {
    match table {
        layout::STEPS => Some("episode_id,step"),
        layout::FEATURES => Some("episode_id,step,encoder_id,camera"),
        layout::EPISODE_STATS => Some("episode_id,field,dim"),
        _ => None,
    }
}

impl Store {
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
                    tracing::info!(
                        "table `{name}`: another writer committed first; re-read and retrying"
                    );
                    back_off(attempt).await;
                }
                Err(e) => return Err(err(e)),
            }
        }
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
        let columns: StructType =
            schema
                .as_ref()
                .try_into_kernel()
                .map_err(|error| StoreError::TableSchema {
                    table: name.to_string(),
                    error: Box::new(error),
                })?;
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
                    tracing::info!("table `{name}`: another writer committed first; re-read and retrying the delete");
                    back_off(attempt).await;
                }
                Err(e) => return Err(err(e)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tables::tests::episodes;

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
}
