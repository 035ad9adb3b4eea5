//! One DataFusion session with every table of the store registered, plus views.

use crate::catalog::CatalogEntry;
use crate::error::StoreError;
use crate::location::Store;
use deltalake::arrow::array::{
    ArrayRef, Float64Array, Float64Builder, Int64Array, ListBuilder, StringArray, StringBuilder,
};
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::datafusion::catalog::MemTable;
use deltalake::datafusion::datasource::TableProvider;
use deltalake::datafusion::prelude::{SessionConfig, SessionContext};
use raid_schemas::layout::{BANKS, EPISODES, EPISODE_STATS, FEATURES, RUNS, STEPS, TRANSITIONS};
use raid_schemas::schema::{
    banks_schema, episode_stats_schema, episodes_schema, features_read_schema, runs_schema,
    steps_schema,
};
use raid_schemas::Alignment;
use raid_schemas::RunManifest;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Name under which the physical steps table is registered. `steps` itself is a view
/// that keeps only steps whose episode row is committed: steps are committed before
/// their episodes row, so a crash between the two commits never shows a half source.
pub const RAW_STEPS: &str = "raw_steps";

/// Camera whose features `transitions` carries unless told otherwise.
pub const DEFAULT_CAMERA: &str = "agentview";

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
    /// Also register the catalog tables `banks` and `runs`, built from every
    /// manifest in the store (a few reads per snapshot and run: for `raidstore sql`,
    /// not for jobs).
    pub catalog: bool,
}

impl Store {
    /// A DataFusion session over the store: `episodes`, `steps`, `raw_steps` and the
    /// `transitions` view. Tables not written yet appear empty with their schema.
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
        let mut config = SessionConfig::new()
            .with_information_schema(true)
            .with_default_catalog_and_schema("raidstore", "public");
        if let Some(n) = opts.batch_size {
            config = config.with_batch_size(n);
        }
        let ctx = SessionContext::new_with_config(config);
        let mut versions = BTreeMap::new();
        for (table, as_name, schema) in [
            (EPISODES, EPISODES, episodes_schema()),
            (STEPS, RAW_STEPS, steps_schema()),
            (FEATURES, FEATURES, features_read_schema()),
            (EPISODE_STATS, EPISODE_STATS, episode_stats_schema()),
        ] {
            let v = self.register(&ctx, table, as_name, schema).await?;
            versions.insert(table.to_string(), v);
        }
        if opts.catalog {
            ctx.register_table(BANKS, Arc::new(self.banks_table().await?))?;
            ctx.register_table(RUNS, Arc::new(self.runs_table().await?))?;
        }
        ctx.sql(&format!(
            "CREATE VIEW {STEPS} AS SELECT * FROM {RAW_STEPS} \
             WHERE episode_id IN (SELECT episode_id FROM {EPISODES})"
        ))
        .await?;
        let features = opts.encoder.as_deref().map(|id| FeatureChoice {
            encoder_id: id,
            camera: opts.camera.as_deref().unwrap_or(DEFAULT_CAMERA),
        });
        ctx.sql(&transitions_view_sql(opts.alignment, features))
            .await?;
        Ok((ctx, versions))
    }

    /// The `banks` table: one row per published snapshot, from the manifests.
    async fn banks_table(&self) -> Result<MemTable, StoreError> {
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
            m(|e| e.manifest.id.clone()),
            m(|e| e.manifest.lineage.created_at.clone()),
            Arc::new(tags),
            m(|e| e.manifest.protocol.to_string()),
            m(|e| e.manifest.selection.dataset.clone()),
            m(|e| e.manifest.encoder_id.clone()),
            m(|e| e.manifest.alignment.clone()),
            n(|e| e.manifest.counts.train_episodes),
            n(|e| e.manifest.counts.val_episodes),
            n(|e| e.manifest.counts.train_transitions),
            n(|e| e.manifest.counts.val_transitions),
            n(|e| e.manifest.counts.served),
            n(|e| e.manifest.payload.bytes as usize),
        ];
        let batch = RecordBatch::try_new(schema.clone(), columns)
            .map_err(|e| StoreError::Column(format!("banks table: {e}")))?;
        Ok(MemTable::try_new(schema, vec![vec![batch]])?)
    }

    /// The `runs` table: one row per finished run, from the run manifests.
    async fn runs_table(&self) -> Result<MemTable, StoreError> {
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
            s(|r| r.id.clone()),
            s(|r| r.created_at.clone()),
            s(|r| r.kind.clone()),
            s(|r| r.model.clone()),
            s(|r| r.bank.name.clone()),
            s(|r| r.bank.id.clone()),
            s(|r| r.bank.protocol.clone()),
            s(|r| r.bank.encoder_id.clone()),
            i(|r| r.seed as i64),
            i(|r| r.metrics.epochs as i64),
            i(|r| r.metrics.best_epoch as i64),
            x(|r| r.metrics.best_val_mse),
            Arc::new(dims.finish()),
            x(|r| r.metrics.final_train_mse),
            s(|r| r.device.clone()),
            x(|r| r.wall_seconds),
        ];
        let batch = RecordBatch::try_new(schema.clone(), columns)
            .map_err(|e| StoreError::Column(format!("runs table: {e}")))?;
        Ok(MemTable::try_new(schema, vec![vec![batch]])?)
    }

    async fn register(
        &self,
        ctx: &SessionContext,
        table: &str,
        as_name: &str,
        schema: SchemaRef,
    ) -> Result<Option<u64>, StoreError> {
        let (provider, version): (Arc<dyn TableProvider>, _) = match self.load_table(table).await? {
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

/// Which features the `transitions` view pairs with each transition.
#[derive(Debug, Clone, Copy)]
pub struct FeatureChoice<'a> {
    /// Encoder id (already resolved from a name).
    pub encoder_id: &'a str,
    /// Camera the features were computed from.
    pub camera: &'a str,
}

/// SQL of the `transitions` view: one row per consecutive pair (t, t+1) within an
/// episode, carrying the action chosen by `alignment` (see [`Alignment`]) and, when
/// `features` is given, `feat_t`/`feat_next` (null where a step has no feature yet).
pub fn transitions_view_sql(alignment: Alignment, features: Option<FeatureChoice>) -> String {
    let a = match alignment {
        Alignment::Next => "n",
        Alignment::Same => "s",
    };
    let (feat_cols, feat_joins) = match features {
        None => (String::new(), String::new()),
        Some(f) => {
            let sel = format!(
                "(SELECT episode_id, step, feat FROM {FEATURES} \
                 WHERE encoder_id = '{}' AND camera = '{}')",
                sql_literal(f.encoder_id),
                sql_literal(f.camera)
            );
            (
                ", ft.feat AS feat_t, fn.feat AS feat_next".to_string(),
                format!(
                    " LEFT JOIN {sel} ft ON ft.episode_id = s.episode_id AND ft.step = s.step \
                      LEFT JOIN {sel} fn ON fn.episode_id = n.episode_id AND fn.step = n.step"
                ),
            )
        }
    };
    format!(
        "CREATE VIEW {TRANSITIONS} AS \
         SELECT s.episode_id, s.step, n.step AS next_step, e.task_index AS task, e.task_name, \
                {a}.action AS action, {a}.step AS action_step, '{align}' AS alignment{feat_cols} \
         FROM {RAW_STEPS} s \
         JOIN {RAW_STEPS} n ON n.episode_id = s.episode_id AND n.step = s.step + 1 \
         JOIN {EPISODES} e ON e.episode_id = s.episode_id{feat_joins}",
        align = alignment.as_str()
    )
}

/// `s` with single quotes doubled, for use inside a SQL string literal.
pub fn sql_literal(s: &str) -> String {
    s.replace('\'', "''")
}
