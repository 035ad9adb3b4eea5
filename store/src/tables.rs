//! Versioned tables: each table is a Delta table under `tables/<name>/`; every
//! change is one atomic Delta commit.

use crate::error::StoreError;
use crate::location::Store;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::kernel::transaction::CommitProperties;
use deltalake::parquet::basic::Compression;
use deltalake::parquet::file::properties::{EnabledStatistics, WriterProperties};
use deltalake::parquet::schema::types::ColumnPath;
use deltalake::protocol::SaveMode;
use deltalake::{DeltaTable, DeltaTableBuilder, DeltaTableError};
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

fn writer_properties() -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_max_row_group_row_count(Some(1024));
    for c in FRAME_COLUMNS {
        let path = ColumnPath::from(*c);
        b = b
            .set_column_dictionary_enabled(path.clone(), false)
            .set_column_statistics_enabled(path, EnabledStatistics::None);
    }
    b.build()
}

impl Store {
    /// Opens table `name`; `Ok(None)` when it has never been written.
    pub async fn load_table(&self, name: &str) -> Result<Option<DeltaTable>, StoreError> {
        let mut table = self.table_handle(name)?;
        let err = |e| StoreError::delta(name, e);
        if !table.verify_deltatable_existence().await.map_err(err)? {
            return Ok(None);
        }
        table.load().await.map_err(err)?;
        Ok(Some(table))
    }

    /// Table `name` at its latest version: the handle kept from this store's last
    /// write brought up to date (reading only newer commits), else loaded afresh.
    async fn latest_table(&self, name: &str) -> Result<Option<DeltaTable>, StoreError> {
        let kept = self.written.lock().expect("table cache lock").remove(name);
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

    fn remember(&self, name: &str, table: DeltaTable) {
        self.written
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
    pub async fn append(
        &self,
        name: &str,
        batches: Vec<RecordBatch>,
        metadata: HashMap<String, Value>,
    ) -> Result<u64, StoreError> {
        let table = match self.latest_table(name).await? {
            Some(t) => t,
            None => self.table_handle(name)?,
        };
        let mut write = table
            .write(batches)
            .with_save_mode(SaveMode::Append)
            .with_writer_properties(writer_properties())
            .with_commit_properties(CommitProperties::default().with_metadata(metadata));
        if let Some(cols) = stats_columns(name) {
            write = write.with_configuration([("delta.dataSkippingStatsColumns", Some(cols))]);
        }
        let table = write.await.map_err(|e| StoreError::delta(name, e))?;
        let version = table.version().unwrap_or(0);
        self.remember(name, table);
        Ok(version)
    }

    /// Deletes the rows of table `name` matching the SQL `predicate` in one commit.
    /// Returns the new version, or `None` when nothing matched (no commit is made).
    pub async fn delete_where(
        &self,
        name: &str,
        predicate: &str,
    ) -> Result<Option<u64>, StoreError> {
        let Some(table) = self.latest_table(name).await? else {
            return Ok(None);
        };
        let before = table.version();
        let (table, metrics) = table
            .delete()
            .with_predicate(predicate)
            .await
            .map_err(|e| StoreError::delta(name, e))?;
        let after = table.version();
        self.remember(name, table);
        if metrics.num_deleted_rows.unwrap_or(0) == 0 {
            return Ok(None);
        }
        Ok(after.filter(|v| Some(*v) != before))
    }

    /// Version and row count of every table of the store.
    pub async fn table_info(&self) -> Result<Vec<TableInfo>, StoreError> {
        let mut out = Vec::new();
        for name in layout::TABLES {
            let info = match self.load_table(name).await? {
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
mod tests {
    use super::*;
    use deltalake::arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, StringArray};
    use raid_schemas::schema::episodes_schema;
    use std::sync::Arc;

    fn episodes(ids: &[&str]) -> RecordBatch {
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
        assert_eq!((v0, v1), (0, 1));
        let info = store.table_info().await.unwrap();
        assert_eq!(
            info[0],
            TableInfo {
                name: "episodes".into(),
                version: Some(1),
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
            Some(2)
        );
        assert_eq!(store.table_info().await.unwrap()[0].rows, 2);
    }
}
