//! Versioned tables: each table is a Delta table under `tables/<name>/`; every
//! change is one atomic Delta commit.
//!
//! This module opens tables and keeps their handles; [`staging`] writes data files
//! that no commit lists yet, [`commit`] commits them (under claims, with retries),
//! and [`rewrite`] rewrites the files of the rows an append replaces.

use crate::error::StoreError;
use crate::location::Store;
use deltalake::{DeltaTable, DeltaTableBuilder, DeltaTableError};
use raid_schemas::layout;

mod commit;
mod rewrite;
mod staging;

pub use commit::{Appended, Claim};
pub use rewrite::Replaced;
pub use staging::{StagedFiles, TableFileWriter, TARGET_FILE_BYTES};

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
    use deltalake::arrow::record_batch::RecordBatch;
    use raid_schemas::schema::episodes_schema;
    use std::collections::HashMap;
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
}
