//! The store's tables as plain listings of Parquet files, for engines that cannot
//! run a Delta scan (a Ballista cluster ships only plans its codec knows, and
//! deltalake has no codec for its scan).
//!
//! A listing of exactly the files of one Delta version holds that version's rows
//! only while no file carries a deletion vector and columns are not mapped to
//! physical names; a table that uses either is refused, never read wrong.

use crate::error::StoreError;
use crate::location::Store;
use crate::session::{served_tables, SessionOptions};
use crate::views::{register_views, RAW_SOURCES, RAW_STEPS};
use deltalake::datafusion::datasource::file_format::parquet::ParquetFormat;
use deltalake::datafusion::datasource::listing::{
    ListingOptions, ListingTable, ListingTableConfig, ListingTableUrl,
};
use deltalake::datafusion::prelude::SessionContext;
use deltalake::table::state::DeltaTableState;
use deltalake::DeltaTable;
use raid_schemas::layout::EPISODES;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Why the files of `snapshot` (a table at one version) are not its rows as they
/// are, if so.
pub fn listing_obstacle(snapshot: &DeltaTableState) -> Option<String> {
    let mode = snapshot
        .metadata()
        .configuration()
        .get("delta.columnMapping.mode")
        .cloned();
    if let Some(mode) = mode.filter(|m| m != "none") {
        return Some(format!("column mapping is on (mode `{mode}`)"));
    }
    let with_dv = snapshot
        .log_data()
        .into_iter()
        .filter(|f| f.deletion_vector_descriptor().is_some())
        .count();
    (with_dv > 0).then(|| format!("{with_dv} file(s) carry deletion vectors"))
}

/// `table` (loaded at the version to serve) as a listing of exactly its files;
/// `None` when it has none.
pub fn pinned_listing(name: &str, table: &DeltaTable) -> Result<Option<ListingTable>, StoreError> {
    let version = table.version().unwrap_or(0);
    let snapshot = table.snapshot().map_err(|e| StoreError::delta(name, e))?;
    if let Some(reason) = listing_obstacle(snapshot) {
        return Err(StoreError::NotListable {
            table: name.to_string(),
            version,
            reason,
        });
    }
    let urls = table
        .get_file_uris()
        .map_err(|e| StoreError::delta(name, e))?
        .map(|uri| ListingTableUrl::parse(&uri))
        .collect::<Result<Vec<_>, _>>()?;
    if urls.is_empty() {
        return Ok(None);
    }
    let schema = snapshot.snapshot().arrow_schema();
    let options =
        ListingOptions::new(Arc::new(ParquetFormat::default())).with_file_extension(".parquet");
    let config = ListingTableConfig::new_with_multi_paths(urls)
        .with_listing_options(options)
        .with_schema(schema);
    Ok(Some(ListingTable::try_new(config)?))
}

impl Store {
    /// Registers in `ctx` (a cluster's session) every table of the store as a
    /// listing of the Parquet files of its current version, and the views of
    /// [`Store::session`] over them; returns the versions served. Tables not
    /// written yet, and views over them, are left out; so are the catalogs
    /// (`banks`, `runs`, ...), which live in manifests, not files.
    pub async fn register_listings(
        &self,
        ctx: &SessionContext,
        opts: &SessionOptions,
    ) -> Result<BTreeMap<String, Option<u64>>, StoreError> {
        let mut versions = BTreeMap::new();
        for (table, as_name, _) in served_tables() {
            let loaded = self.current_table(table).await?;
            let version = loaded.as_ref().and_then(|t| t.version());
            versions.insert(table.to_string(), version);
            if let Some(listing) = loaded
                .as_ref()
                .map(|t| pinned_listing(table, t))
                .transpose()?
                .flatten()
            {
                ctx.register_table(as_name, Arc::new(listing))?;
            }
        }
        let present = |name: &str| ctx.table_exist(name).unwrap_or(false);
        if present(RAW_STEPS) && present(EPISODES) && present(RAW_SOURCES) {
            register_views(ctx, opts.alignment, opts.features()).await?;
        }
        Ok(versions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tables::tests::episodes;
    use std::collections::HashMap;

    async fn rows(listing: ListingTable) -> usize {
        let ctx = SessionContext::new();
        ctx.register_table("t", Arc::new(listing)).unwrap();
        let batches = ctx.sql("SELECT * FROM t").await.unwrap().collect().await;
        batches.unwrap().iter().map(|b| b.num_rows()).sum()
    }

    /// A store whose episodes took two appends, and the table's next version.
    async fn store_with_two_commits() -> (tempfile::TempDir, Store, u64) {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        for ids in [&["a", "b"][..], &["c"][..]] {
            store
                .append(EPISODES, vec![episodes(ids)], HashMap::new())
                .await
                .unwrap();
        }
        let table = store.current_table(EPISODES).await.unwrap().unwrap();
        let next = table.version().unwrap() + 1;
        (dir, store, next)
    }

    #[tokio::test]
    async fn a_listing_holds_exactly_the_rows_of_the_version_it_pinned() {
        let (_dir, store, _) = store_with_two_commits().await;
        let table = store.current_table(EPISODES).await.unwrap().unwrap();
        let pinned = pinned_listing(EPISODES, &table).unwrap().unwrap();
        store
            .append(EPISODES, vec![episodes(&["d", "e"])], HashMap::new())
            .await
            .unwrap();
        assert_eq!(rows(pinned).await, 3);
        let newer = store.current_table(EPISODES).await.unwrap().unwrap();
        assert_eq!(
            rows(pinned_listing(EPISODES, &newer).unwrap().unwrap()).await,
            5
        );
    }

    /// Appends commit `version` to the episodes log, made of `actions` (JSON lines).
    fn commit(dir: &std::path::Path, version: u64, actions: &[serde_json::Value]) {
        let log = dir.join("tables").join(EPISODES).join("_delta_log");
        let text: Vec<String> = actions.iter().map(|a| a.to_string()).collect();
        std::fs::write(
            log.join(format!("{version:020}.json")),
            text.join("\n") + "\n",
        )
        .unwrap();
    }

    /// The first action of `kind` in commit `version` of the episodes log.
    fn action(dir: &std::path::Path, version: u64, kind: &str) -> serde_json::Value {
        let log = dir.join("tables").join(EPISODES).join("_delta_log");
        let text = std::fs::read_to_string(log.join(format!("{version:020}.json"))).unwrap();
        text.lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .find(|a| a.get(kind).is_some())
            .unwrap()
    }

    #[tokio::test]
    async fn a_table_with_column_mapping_is_refused() {
        let (dir, store, next) = store_with_two_commits().await;
        let mut meta = action(dir.path(), 0, "metaData");
        meta["metaData"]["configuration"]["delta.columnMapping.mode"] = "name".into();
        // Mapped columns keep their names as physical names: the files still read.
        let mut schema: serde_json::Value =
            serde_json::from_str(meta["metaData"]["schemaString"].as_str().unwrap()).unwrap();
        let fields = schema["fields"].as_array_mut().unwrap();
        for (i, field) in fields.iter_mut().enumerate() {
            field["metadata"]["delta.columnMapping.id"] = (i + 1).into();
            field["metadata"]["delta.columnMapping.physicalName"] = field["name"].clone();
        }
        let max_id = fields.len().to_string();
        meta["metaData"]["schemaString"] = schema.to_string().into();
        meta["metaData"]["configuration"]["delta.columnMapping.maxColumnId"] = max_id.into();
        let protocol =
            serde_json::json!({"protocol": {"minReaderVersion": 2, "minWriterVersion": 5}});
        commit(dir.path(), next, &[protocol, meta]);
        let table = store.current_table(EPISODES).await.unwrap().unwrap();
        assert_eq!(table.version(), Some(next));
        let err = pinned_listing(EPISODES, &table).unwrap_err().to_string();
        assert!(
            err.contains("column mapping") && err.contains(&format!("version {next}")),
            "{err}"
        );
    }

    #[tokio::test]
    async fn a_table_with_a_deletion_vector_is_refused() {
        let (dir, store, next) = store_with_two_commits().await;
        let mut add = action(dir.path(), next - 1, "add");
        // One row of the file deleted, inline (base85 of a one-value bitmap).
        add["add"]["deletionVector"] = serde_json::json!({
            "storageType": "i",
            "pathOrInlineDv": "wi5b=000010000siXQKl0rr91000f55c8Xg0@@D72lkbi5=-{L",
            "sizeInBytes": 40,
            "cardinality": 1
        });
        add["add"]["dataChange"] = true.into();
        let path = add["add"]["path"].clone();
        let remove = serde_json::json!({"remove": {"path": path, "dataChange": true,
            "deletionTimestamp": 1, "extendedFileMetadata": false}});
        let protocol = serde_json::json!({"protocol": {
            "minReaderVersion": 3, "minWriterVersion": 7,
            "readerFeatures": ["deletionVectors"], "writerFeatures": ["deletionVectors"]}});
        commit(dir.path(), next, &[protocol, remove, add]);
        let table = store.current_table(EPISODES).await.unwrap().unwrap();
        assert_eq!(table.version(), Some(next));
        let err = pinned_listing(EPISODES, &table).unwrap_err().to_string();
        assert!(err.contains("deletion vectors"), "{err}");
    }
}
