//! The views every session defines over its tables: `steps` and `sources` (only what
//! committed episodes hold) and `transitions` (consecutive step pairs, with an
//! encoder's features when asked), and the names the physical tables hide under.

use crate::columns::i64s;
use crate::error::StoreError;
use crate::sql::sql_literal;
use deltalake::datafusion::prelude::SessionContext;
use raid_schemas::layout::{EPISODES, FEATURES, SOURCES, STEPS, TRANSITIONS};
use raid_schemas::Alignment;

/// Name under which the physical steps table is registered. `steps` itself is a view
/// that keeps only steps whose episode row is committed: steps are committed before
/// their episodes row, so a crash between the two commits never shows a half source.
pub const RAW_STEPS: &str = "raw_steps";

/// Name under which the physical sources table is registered. `sources` itself is
/// a view of the sources that have committed episodes: a source's row is committed
/// before its episodes rows, as its steps are.
pub const RAW_SOURCES: &str = "raw_sources";

/// Camera whose features `transitions` carries unless told otherwise.
pub const DEFAULT_CAMERA: &str = "agentview";

/// Whether the session's `raw_steps` holds rows of episodes that have no committed
/// `episodes` row (an ingest that died between its two commits). Every committed
/// episode has all its `n_steps` steps, each once, so there are none exactly when
/// the step count equals the episodes' total.
pub async fn has_uncommitted_steps(ctx: &SessionContext) -> Result<bool, StoreError> {
    let q = format!(
        "SELECT (SELECT count(*) FROM {RAW_STEPS}) AS steps, \
                (SELECT coalesce(sum({n}), 0) FROM {EPISODES}) AS committed",
        n = raid_schemas::columns::episodes::N_STEPS
    );
    let batches = ctx.sql(&q).await?.collect().await?;
    let batch = batches.first().ok_or(StoreError::NoRow {
        what: "step counts",
    })?;
    let steps = i64s(batch, "steps")?.value(0);
    let committed = i64s(batch, "committed")?.value(0);
    Ok(steps != committed)
}

/// Creates the `steps`, `sources` and `transitions` views over the session's
/// `raw_steps`, `raw_sources` and `episodes` (and `features`, when `features` is given).
pub(crate) async fn register_views(
    ctx: &SessionContext,
    alignment: Alignment,
    features: Option<FeatureChoice<'_>>,
) -> Result<(), StoreError> {
    ctx.sql(&steps_view_sql(has_uncommitted_steps(ctx).await?))
        .await?;
    ctx.sql(&sources_view_sql()).await?;
    ctx.sql(&transitions_view_sql(alignment, features)).await?;
    Ok(())
}

/// SQL of the `steps` view: the raw steps, filtered to committed episodes only when
/// the session holds any that are not ([`has_uncommitted_steps`]), so a query of
/// a store without them pays no semi-join.
fn steps_view_sql(filter_uncommitted: bool) -> String {
    let filter = if filter_uncommitted {
        format!(" WHERE episode_id IN (SELECT episode_id FROM {EPISODES})")
    } else {
        String::new()
    };
    format!("CREATE VIEW {STEPS} AS SELECT * FROM {RAW_STEPS}{filter}")
}

/// SQL of the `sources` view: the sources whose episodes are committed.
fn sources_view_sql() -> String {
    let sha = raid_schemas::columns::sources::SOURCE_SHA256;
    format!(
        "CREATE VIEW {SOURCES} AS SELECT * FROM {RAW_SOURCES} \
         WHERE {sha} IN (SELECT {sha} FROM {EPISODES})"
    )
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
