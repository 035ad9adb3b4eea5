//! The catalog tables `banks`, `runs`, `evals` and `rebuilds`: their rows, built in
//! memory from the store's manifests, and the table providers that build them when
//! a query scans them, not when a session opens (a session that never names them
//! reads no manifest, and each scan sees the manifests of now).

use crate::catalog::CatalogEntry;
use crate::error::StoreError;
use crate::location::Store;
use async_trait::async_trait;
use deltalake::arrow::array::{
    ArrayRef, BooleanArray, Float64Array, Float64Builder, Int64Array, ListBuilder, StringArray,
    StringBuilder,
};
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::datafusion::catalog::{MemTable, Session};
use deltalake::datafusion::datasource::{TableProvider, TableType};
use deltalake::datafusion::error::{DataFusionError, Result};
use deltalake::datafusion::logical_expr::Expr;
use deltalake::datafusion::physical_plan::ExecutionPlan;
use deltalake::datafusion::prelude::SessionContext;
use raid_schemas::eval::EvalEpisode;
use raid_schemas::layout::{BANKS, EVALS, REBUILDS, RUNS};
use raid_schemas::schema::{banks_schema, evals_schema, rebuilds_schema, runs_schema};
use raid_schemas::{EvalManifest, RebuildRecord, RunManifest};
use std::sync::Arc;

/// Which manifests a [`CatalogTable`] lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Catalog {
    /// One row per published bank snapshot.
    Banks,
    /// One row per finished run.
    Runs,
    /// One row per evaluated episode.
    Evals,
    /// One row per finished rebuild.
    Rebuilds,
}

/// A catalog table, listed from the manifests at each scan.
#[derive(Debug)]
pub(crate) struct CatalogTable {
    store: Store,
    catalog: Catalog,
    schema: SchemaRef,
}

/// Registers the four catalog tables of `store` in `ctx`, each listed from the
/// manifests when a query scans it.
pub(crate) fn register_catalogs(store: &Store, ctx: &SessionContext) -> Result<(), StoreError> {
    let tables = [
        (BANKS, Catalog::Banks, banks_schema()),
        (RUNS, Catalog::Runs, runs_schema()),
        (EVALS, Catalog::Evals, evals_schema()),
        (REBUILDS, Catalog::Rebuilds, rebuilds_schema()),
    ];
    for (name, catalog, schema) in tables {
        ctx.register_table(
            name,
            Arc::new(CatalogTable::new(store.clone(), catalog, schema)),
        )?;
    }
    Ok(())
}

impl CatalogTable {
    /// The `catalog` table of `store`, with its fixed `schema`.
    pub(crate) fn new(store: Store, catalog: Catalog, schema: SchemaRef) -> Self {
        CatalogTable {
            store,
            catalog,
            schema,
        }
    }

    /// The rows as of now, read from the manifests.
    async fn listed(&self) -> std::result::Result<MemTable, StoreError> {
        match self.catalog {
            Catalog::Banks => self.store.banks_table().await,
            Catalog::Runs => self.store.runs_table().await,
            Catalog::Evals => self.store.evals_table().await,
            Catalog::Rebuilds => self.store.rebuilds_table().await,
        }
    }
}

#[async_trait]
impl TableProvider for CatalogTable {
    fn schema(&self) -> SchemaRef {
        self.schema.clone()
    }

    fn table_type(&self) -> TableType {
        TableType::Base
    }

    async fn scan(
        &self,
        state: &dyn Session,
        projection: Option<&Vec<usize>>,
        filters: &[Expr],
        limit: Option<usize>,
    ) -> Result<Arc<dyn ExecutionPlan>> {
        let table = self
            .listed()
            .await
            .map_err(|e| DataFusionError::External(Box::new(e)))?;
        table.scan(state, projection, filters, limit).await
    }
}

impl Store {
    /// The `banks` table: one row per published snapshot, from the manifests.
    pub(crate) async fn banks_table(&self) -> Result<MemTable, StoreError> {
        let entries = self.bank_catalog().await?;
        let schema = banks_schema();
        let m = |f: fn(&CatalogEntry) -> String| -> ArrayRef {
            Arc::new(StringArray::from(entries.iter().map(f).collect::<Vec<_>>()))
        };
        let n = |f: fn(&CatalogEntry) -> usize| -> ArrayRef {
            Arc::new(Int64Array::from(
                entries.iter().map(|e| f(e) as i64).collect::<Vec<_>>(),
            ))
        };
        let mut tags = ListBuilder::new(StringBuilder::new());
        for e in &entries {
            for t in &e.tags {
                tags.values().append_value(t);
            }
            tags.append(true);
        }
        let tags = tags.finish();
        let columns: Vec<ArrayRef> = vec![
            m(|e| e.manifest.name.clone()),
            m(|e| e.manifest.id.to_string()),
            m(|e| e.manifest.lineage.created_at.clone()),
            Arc::new(tags),
            m(|e| e.manifest.protocol.to_string()),
            m(|e| e.manifest.selection.dataset.clone()),
            m(|e| e.manifest.encoder_id.to_string()),
            m(|e| e.manifest.alignment.to_string()),
            n(|e| e.manifest.counts.train_episodes),
            n(|e| e.manifest.counts.val_episodes),
            n(|e| e.manifest.counts.train_transitions),
            n(|e| e.manifest.counts.val_transitions),
            n(|e| e.manifest.counts.served),
            n(|e| e.manifest.payload.bytes as usize),
        ];
        mem_table(BANKS, schema, columns)
    }

    /// The `runs` table: one row per finished run, from the run manifests.
    pub(crate) async fn runs_table(&self) -> Result<MemTable, StoreError> {
        let runs = self.run_manifests().await?;
        let schema = runs_schema();
        let s = |f: fn(&RunManifest) -> String| -> ArrayRef {
            Arc::new(StringArray::from(runs.iter().map(f).collect::<Vec<_>>()))
        };
        let i = |f: fn(&RunManifest) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(runs.iter().map(f).collect::<Vec<_>>()))
        };
        let x = |f: fn(&RunManifest) -> f64| -> ArrayRef {
            Arc::new(Float64Array::from(runs.iter().map(f).collect::<Vec<_>>()))
        };
        let mut dims = ListBuilder::new(Float64Builder::new());
        for r in &runs {
            dims.values().append_slice(&r.metrics.val_mse_per_dim);
            dims.append(true);
        }
        let columns: Vec<ArrayRef> = vec![
            s(|r| r.id.to_string()),
            s(|r| r.created_at.clone()),
            s(|r| r.kind.clone()),
            s(|r| r.model.clone()),
            s(|r| r.bank.name.clone()),
            s(|r| r.bank.id.to_string()),
            s(|r| r.bank.protocol.to_string()),
            s(|r| r.bank.encoder_id.to_string()),
            i(|r| r.seed as i64),
            i(|r| r.metrics.epochs as i64),
            i(|r| r.metrics.best_epoch as i64),
            x(|r| r.metrics.best_val_mse),
            Arc::new(dims.finish()),
            x(|r| r.metrics.final_train_mse),
            s(|r| r.device.clone()),
            x(|r| r.wall_seconds),
        ];
        mem_table(RUNS, schema, columns)
    }

    /// The `rebuilds` table: one row per finished rebuild, from the reports.
    pub(crate) async fn rebuilds_table(&self) -> Result<MemTable, StoreError> {
        let rows = self.rebuild_records().await?;
        let schema = rebuilds_schema();
        let s = |f: fn(&RebuildRecord) -> String| -> ArrayRef {
            Arc::new(StringArray::from(rows.iter().map(f).collect::<Vec<_>>()))
        };
        let i = |f: fn(&RebuildRecord) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(rows.iter().map(f).collect::<Vec<_>>()))
        };
        let columns: Vec<ArrayRef> = vec![
            s(|r| r.id.clone()),
            s(|r| r.started_at.clone()),
            Arc::new(Float64Array::from(
                rows.iter().map(|r| r.seconds).collect::<Vec<_>>(),
            )),
            s(|r| r.owner.clone()),
            i(|r| r.files_seen as i64),
            i(|r| r.files_ingested.len() as i64),
            i(|r| r.files_failed.len() as i64),
            i(|r| r.episodes_added as i64),
            i(|r| r.steps_added as i64),
            i(|r| r.features_added as i64),
            i(|r| r.banks.iter().filter(|b| b.published).count() as i64),
            s(|r| serde_json::to_string(r).expect("a rebuild record serialises")),
        ];
        mem_table(REBUILDS, schema, columns)
    }

    /// The `evals` table: one row per evaluated episode, from the eval manifests.
    pub(crate) async fn evals_table(&self) -> Result<MemTable, StoreError> {
        let evals = self.eval_manifests().await?;
        let rows: Vec<(&EvalManifest, &EvalEpisode)> = evals
            .iter()
            .flat_map(|m| m.episodes.iter().map(move |e| (m, e)))
            .collect();
        let schema = evals_schema();
        let s = |f: fn(&EvalManifest, &EvalEpisode) -> String| -> ArrayRef {
            Arc::new(StringArray::from(
                rows.iter().map(|(m, e)| f(m, e)).collect::<Vec<_>>(),
            ))
        };
        let i = |f: fn(&EvalManifest, &EvalEpisode) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(
                rows.iter().map(|(m, e)| f(m, e)).collect::<Vec<_>>(),
            ))
        };
        let columns: Vec<ArrayRef> = vec![
            s(|m, _| m.id.to_string()),
            s(|m, _| m.created_at.clone()),
            s(|m, _| m.subject.run_id.to_string()),
            s(|m, _| m.subject.model.clone()),
            s(|m, _| m.subject.bank_id.to_string()),
            s(|m, _| m.subject.world_model.clone()),
            s(|m, _| m.suite.clone()),
            i(|_, e| e.task as i64),
            i(|_, e| e.init_state as i64),
            i(|m, _| m.seed as i64),
            Arc::new(BooleanArray::from(
                rows.iter().map(|(_, e)| e.success).collect::<Vec<_>>(),
            )),
            i(|_, e| e.steps as i64),
            Arc::new(Float64Array::from(
                rows.iter()
                    .map(|(_, e)| e.episode_return)
                    .collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from(
                rows.iter()
                    .map(|(_, e)| e.failure.clone())
                    .collect::<Vec<_>>(),
            )),
        ];
        mem_table(EVALS, schema, columns)
    }
}

/// Catalog table `table` of one batch of `columns` in `schema`.
fn mem_table(
    table: &'static str,
    schema: SchemaRef,
    columns: Vec<ArrayRef>,
) -> Result<MemTable, StoreError> {
    let batch =
        RecordBatch::try_new(schema.clone(), columns).map_err(|e| StoreError::CatalogBatch {
            table,
            error: Box::new(e),
        })?;
    Ok(MemTable::try_new(schema, vec![vec![batch]])?)
}
