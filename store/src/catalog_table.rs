//! The catalog tables `banks` and `runs` as table providers that read the store's
//! manifests when a query scans them, not when a session opens (a session that
//! never names them reads no manifest, and each scan sees the manifests of now).

use crate::error::StoreError;
use crate::location::Store;
use async_trait::async_trait;
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::datafusion::catalog::{MemTable, Session};
use deltalake::datafusion::datasource::{TableProvider, TableType};
use deltalake::datafusion::error::{DataFusionError, Result};
use deltalake::datafusion::logical_expr::Expr;
use deltalake::datafusion::physical_plan::ExecutionPlan;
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
