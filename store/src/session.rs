//! One DataFusion session with every table of the store registered, plus views.
//!
//! The bounds on a query ([`crate::limits`]), the units they are written in
//! ([`crate::units`]), the views ([`crate::views`]) and SQL quoting
//! ([`crate::sql`]) live in their own modules; their items are re-exported here,
//! where the other crates name them.

use crate::catalog_table::register_catalogs;
use crate::error::StoreError;
use crate::location::Store;
use crate::views::register_views;
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::datafusion::catalog::MemTable;
use deltalake::datafusion::datasource::TableProvider;
use deltalake::datafusion::prelude::{SessionConfig, SessionContext};
use raid_schemas::layout::{EPISODES, EPISODE_STATS, FEATURES, SOURCES, STEPS};
use raid_schemas::schema::{
    episode_stats_schema, episodes_schema, features_read_schema, sources_schema, steps_schema,
};
use raid_schemas::Alignment;
use std::collections::BTreeMap;
use std::sync::Arc;

pub use crate::limits::{
    one_query, QueryLimits, SharedMemory, DEFAULT_MEMORY_LIMIT, DEFAULT_TIMEOUT,
};
pub use crate::sql::{sql_in_list, sql_literal};
pub use crate::units::{parse_duration, ByteSize, UnitError, MAX_DURATION_HOURS};
pub use crate::views::{
    has_uncommitted_steps, transitions_view_sql, FeatureChoice, DEFAULT_CAMERA, RAW_SOURCES,
    RAW_STEPS,
};

/// Choices that shape the views of a session; each is recorded wherever it is used.
#[derive(Debug, Clone, Default)]
pub struct SessionOptions {
    /// Which recorded action a transition carries.
    pub alignment: Alignment,
    /// Encoder id whose features `transitions` carries as `feat_t`/`feat_next`
    /// (`None`: no feature columns).
    pub encoder: Option<String>,
    /// Camera of those features (`None`: [`DEFAULT_CAMERA`]).
    pub camera: Option<String>,
    /// Rows per record batch (`None`: DataFusion's default). Jobs that stream frames
    /// keep it small so a batch of frames stays a few megabytes.
    pub batch_size: Option<usize>,
    /// Also register the catalog tables `banks`, `runs`, `evals` and `rebuilds`,
    /// listed from the store's manifests when a query scans them (for `raidstore
    /// sql`, not for jobs).
    pub catalog: bool,
}

impl SessionOptions {
    /// The features `transitions` carries: those of [`SessionOptions::encoder`] from
    /// [`SessionOptions::camera`] (or [`DEFAULT_CAMERA`]); `None` without an encoder.
    pub fn features(&self) -> Option<FeatureChoice<'_>> {
        self.encoder.as_deref().map(|id| FeatureChoice {
            encoder_id: id,
            camera: self.camera.as_deref().unwrap_or(DEFAULT_CAMERA),
        })
    }
}

impl Store {
    /// A DataFusion session over the store: `episodes`, `steps`, `raw_steps` and the
    /// `transitions` view. Tables not written yet appear empty with their schema.
    /// Queries are bounded by the default [`QueryLimits`].
    pub async fn session(&self, opts: SessionOptions) -> Result<SessionContext, StoreError> {
        Ok(self.session_with_versions(opts).await?.0)
    }

    /// [`Store::session`], plus the Delta version of each table it reads (`None`:
    /// never written). The session reads exactly those versions, so a job that
    /// records them records what it read.
    pub async fn session_with_versions(
        &self,
        opts: SessionOptions,
    ) -> Result<(SessionContext, BTreeMap<String, Option<u64>>), StoreError> {
        self.session_with_limits(opts, QueryLimits::default()).await
    }

    /// [`Store::session_with_versions`] with the given bounds on each query.
    pub async fn session_with_limits(
        &self,
        opts: SessionOptions,
        limits: QueryLimits,
    ) -> Result<(SessionContext, BTreeMap<String, Option<u64>>), StoreError> {
        let config = session_config(&opts, limits);
        let ctx = SessionContext::new_with_config_rt(config, limits.runtime()?);
        let mut versions = BTreeMap::new();
        for (table, as_name, schema) in served_tables() {
            let v = self.register(&ctx, table, as_name, schema).await?;
            versions.insert(table.to_string(), v);
        }
        if opts.catalog {
            register_catalogs(self, &ctx)?;
        }
        register_views(&ctx, opts.alignment, opts.features()).await?;
        Ok((ctx, versions))
    }

    /// Registers table `table` as `as_name` in `ctx`, at its current version (empty
    /// with `schema` when never written); returns that version.
    async fn register(
        &self,
        ctx: &SessionContext,
        table: &str,
        as_name: &str,
        schema: SchemaRef,
    ) -> Result<Option<u64>, StoreError> {
        let (provider, version): (Arc<dyn TableProvider>, _) =
            match self.current_table(table).await? {
                Some(t) => {
                    t.update_datafusion_session(&ctx.state())
                        .map_err(|e| StoreError::delta(table, e))?;
                    let v = t.version();
                    (t.table_provider().await?, v)
                }
                None => (Arc::new(MemTable::try_new(schema, vec![vec![]])?), None),
            };
        ctx.register_table(as_name, provider)?;
        Ok(version)
    }
}

/// The Delta tables every session serves: each table, the name it is served under
/// and its schema (what a table not written yet shows).
pub(crate) fn served_tables() -> [(&'static str, &'static str, SchemaRef); 5] {
    [
        (EPISODES, EPISODES, episodes_schema()),
        (SOURCES, RAW_SOURCES, sources_schema()),
        (STEPS, RAW_STEPS, steps_schema()),
        (FEATURES, FEATURES, features_read_schema()),
        (EPISODE_STATS, EPISODE_STATS, episode_stats_schema()),
    ]
}

/// The configuration of every raidstore session: tables in `raidstore.public`, the
/// information schema on, `opts`' batch size, and `limits` for [`QueryLimits::of`].
pub fn session_config(opts: &SessionOptions, limits: QueryLimits) -> SessionConfig {
    let config = SessionConfig::new()
        .with_information_schema(true)
        .with_default_catalog_and_schema("raidstore", "public")
        .with_extension(Arc::new(limits));
    match opts.batch_size {
        Some(n) => config.with_batch_size(n),
        None => config,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn catalog_tables_read_manifests_only_when_a_query_scans_them() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().display().to_string()).unwrap();
        let id = "ab".repeat(32);
        let path = format!("banks/b/{id}/manifest.json");
        store.put_object(&path, b"not json".to_vec()).await.unwrap();
        let opts = SessionOptions {
            catalog: true,
            ..Default::default()
        };
        // Opening the session and querying other tables reads no manifest...
        let ctx = store.session(opts).await.unwrap();
        crate::output::query_read_only(&ctx, "SELECT count(*) FROM episodes")
            .await
            .unwrap();
        // ...a scan of `banks` does, and sees the broken one.
        let err = crate::output::query_read_only(&ctx, "SELECT * FROM banks")
            .await
            .unwrap_err()
            .to_string();
        assert!(err.contains("manifest.json"), "{err}");
    }
}
