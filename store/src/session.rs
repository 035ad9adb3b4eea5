//! One DataFusion session with every table of the store registered, plus views.

use crate::error::StoreError;
use crate::location::Store;
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::datafusion::catalog::MemTable;
use deltalake::datafusion::datasource::TableProvider;
use deltalake::datafusion::prelude::{SessionConfig, SessionContext};
use raid_schemas::layout::{EPISODES, STEPS, TRANSITIONS};
use raid_schemas::schema::{episodes_schema, steps_schema};
use raid_schemas::Alignment;
use std::sync::Arc;

/// Name under which the physical steps table is registered. `steps` itself is a view
/// that keeps only steps whose episode row is committed: steps are committed before
/// their episodes row, so a crash between the two commits never shows a half source.
pub const RAW_STEPS: &str = "raw_steps";

/// Choices that shape the views of a session; each is recorded wherever it is used.
#[derive(Debug, Clone, Copy, Default)]
pub struct SessionOptions {
    /// Which recorded action a transition carries.
    pub alignment: Alignment,
}

impl Store {
    /// A DataFusion session over the store: `episodes`, `steps`, `raw_steps` and the
    /// `transitions` view. Tables not written yet appear empty with their schema.
    pub async fn session(&self, opts: SessionOptions) -> Result<SessionContext, StoreError> {
        let config = SessionConfig::new()
            .with_information_schema(true)
            .with_default_catalog_and_schema("raidstore", "public");
        let ctx = SessionContext::new_with_config(config);
        self.register(&ctx, EPISODES, EPISODES, episodes_schema())
            .await?;
        self.register(&ctx, STEPS, RAW_STEPS, steps_schema())
            .await?;
        ctx.sql(&format!(
            "CREATE VIEW {STEPS} AS SELECT * FROM {RAW_STEPS} \
             WHERE episode_id IN (SELECT episode_id FROM {EPISODES})"
        ))
        .await?;
        ctx.sql(&transitions_view_sql(opts.alignment)).await?;
        Ok(ctx)
    }

    async fn register(
        &self,
        ctx: &SessionContext,
        table: &str,
        as_name: &str,
        schema: SchemaRef,
    ) -> Result<(), StoreError> {
        let provider: Arc<dyn TableProvider> = match self.load_table(table).await? {
            Some(t) => {
                t.update_datafusion_session(&ctx.state())
                    .map_err(|e| StoreError::delta(table, e))?;
                t.table_provider().await?
            }
            None => Arc::new(MemTable::try_new(schema, vec![vec![]])?),
        };
        ctx.register_table(as_name, provider)?;
        Ok(())
    }
}

/// SQL of the `transitions` view: one row per consecutive pair (t, t+1) within an
/// episode, carrying the action chosen by `alignment` (see [`Alignment`]).
pub fn transitions_view_sql(alignment: Alignment) -> String {
    let a = match alignment {
        Alignment::Next => "n",
        Alignment::Same => "s",
    };
    format!(
        "CREATE VIEW {TRANSITIONS} AS \
         SELECT s.episode_id, s.step, n.step AS next_step, e.task_index AS task, e.task_name, \
                {a}.action AS action, {a}.step AS action_step, '{align}' AS alignment \
         FROM {RAW_STEPS} s \
         JOIN {RAW_STEPS} n ON n.episode_id = s.episode_id AND n.step = s.step + 1 \
         JOIN {EPISODES} e ON e.episode_id = s.episode_id",
        align = alignment.as_str()
    )
}
