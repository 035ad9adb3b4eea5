//! Supersession of salvaged sources. A log salvaged while it was still being
//! recorded (`salvage`: its complete part) is replaced by the file found later at
//! the same URI, the finished recording: the store keeps one version of a
//! recording, never both. An ingest with `replace` supersedes any other version
//! at the source's URI the same way (a dataset whose files were changed). The new source's `episodes` commit removes the salvaged
//! source's episodes in the same atomic commit that adds its own, so a reader sees
//! one version or the other. The salvaged source's other rows (steps, its sources
//! row, features, statistics) belong to no committed episode from then on, and are
//! removed right after, steps last: a run that dies in between leaves steps of
//! uncommitted episodes behind, which the next run's check finds, and it finishes
//! the removal from the lineage the new source's row records (`attrs.supersedes`).

use deltalake::arrow::array::{Array, ArrayRef, RecordBatch, StringArray};
use deltalake::arrow::error::ArrowError;
use raid_schemas::columns::{episode_stats as st, episodes as e, features as f};
use raid_schemas::columns::{sources as src, steps as s};
use raid_schemas::layout::{EPISODES, EPISODE_STATS, FEATURES, SOURCES, STEPS};
use raid_store::columns::strings;
use raid_store::datafusion::prelude::SessionContext;
use raid_store::output::query_read_only;
use raid_store::session::{sql_in_list, sql_literal, RAW_SOURCES, RAW_STEPS};
use raid_store::tables::Replaced;
use raid_store::{Store, StoreError};
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::Arc;

/// The attribute, in a source's and its episodes' `attrs`, that names the salvaged
/// sources it superseded.
pub const SUPERSEDES: &str = "supersedes";

/// A salvaged source that a newer file at its URI supersedes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Superseded {
    /// sha256 of its bytes.
    pub sha256: String,
    /// Ids of the salvaged source's episodes, hidden by the superseding commit.
    pub episode_ids: Vec<String>,
}

impl Superseded {
    /// As the new source's `sources.attrs.supersedes` records it.
    fn to_json(&self) -> Value {
        json!({ "source_sha256": self.sha256, "episode_ids": self.episode_ids })
    }

    /// Read back from a `sources.attrs.supersedes` entry.
    fn from_json(v: &Value) -> Option<Superseded> {
        let ids = v["episode_ids"].as_array()?;
        Some(Superseded {
            sha256: v["source_sha256"].as_str()?.to_string(),
            episode_ids: ids
                .iter()
                .filter_map(|i| i.as_str().map(str::to_string))
                .collect(),
        })
    }
}

/// Whether an episode's `attrs` say it was salvaged from a damaged log.
pub(crate) fn is_salvaged(attrs: &str) -> bool {
    serde_json::from_str::<Value>(attrs).is_ok_and(|a| a["salvage"]["salvaged"] == true)
}

/// The salvaged sources committed at each of `uris` (every source there, with
/// `all`), other than the sources `shas` themselves: what a new source at that URI
/// supersedes.
pub(crate) async fn superseded_at(
    store: &Store,
    (uris, shas): (&[&str], &[&str]),
    all: bool,
) -> Result<HashMap<String, Vec<Superseded>>, StoreError> {
    // The `episodes` table alone, at its latest version: a batch asks this before
    // its commits, so a whole session (every table, the views) would cost more.
    let Some(table) = store.current_table(EPISODES).await? else {
        return Ok(HashMap::new());
    };
    let ctx = SessionContext::new();
    let delta = |e| StoreError::delta(EPISODES, e);
    table
        .update_datafusion_session(&ctx.state())
        .map_err(delta)?;
    ctx.register_table(EPISODES, table.table_provider().await?)?;
    let q = format!(
        "SELECT {uri}, {sha}, {id}, {attrs} FROM {EPISODES} WHERE {at} AND NOT {mine} \
         ORDER BY {sha}, {id}",
        uri = e::SOURCE_URI,
        sha = e::SOURCE_SHA256,
        id = e::EPISODE_ID,
        attrs = e::ATTRS,
        at = sql_in_list(e::SOURCE_URI, uris),
        mine = sql_in_list(e::SOURCE_SHA256, shas),
    );
    // (uri, sha) -> (episode ids, any salvaged)
    let mut found: BTreeMap<(String, String), (Vec<String>, bool)> = BTreeMap::new();
    for b in ctx.sql(&q).await?.collect().await? {
        let (uri, sha) = (strings(&b, e::SOURCE_URI)?, strings(&b, e::SOURCE_SHA256)?);
        let (id, attrs) = (strings(&b, e::EPISODE_ID)?, strings(&b, e::ATTRS)?);
        for i in 0..b.num_rows() {
            let key = (uri.value(i).to_string(), sha.value(i).to_string());
            let entry = found.entry(key).or_default();
            entry.0.push(id.value(i).to_string());
            entry.1 |= is_salvaged(attrs.value(i));
        }
    }
    let mut out: HashMap<String, Vec<Superseded>> = HashMap::new();
    for ((uri, sha256), (episode_ids, salvaged)) in found {
        if salvaged || all {
            out.entry(uri).or_default().push(Superseded {
                sha256,
                episode_ids,
            });
        }
    }
    Ok(out)
}

/// What the `episodes` commit of a source superseding `old` removes.
pub(crate) fn replaced(old: &[Superseded]) -> Replaced {
    Replaced {
        column: e::SOURCE_SHA256.to_string(),
        values: old.iter().map(|o| o.sha256.clone()).collect(),
    }
}

/// The `sources` row of a source superseding `old`, recording each superseded
/// source and its episodes in `attrs.supersedes` (the row as it is, for none).
pub(crate) fn source_row(row: &RecordBatch, old: &[Superseded]) -> Result<RecordBatch, ArrowError> {
    if old.is_empty() {
        return Ok(row.clone());
    }
    let lineage = Value::Array(old.iter().map(Superseded::to_json).collect());
    with_attr(row, src::ATTRS, &lineage)
}

/// The `episodes` rows of a source superseding `old`, each naming the superseded
/// sources' sha256 in `attrs.supersedes` (the rows as they are, for none).
pub(crate) fn episode_rows(
    rows: &RecordBatch,
    old: &[Superseded],
) -> Result<RecordBatch, ArrowError> {
    if old.is_empty() {
        return Ok(rows.clone());
    }
    let shas = Value::Array(old.iter().map(|o| json!(o.sha256)).collect());
    with_attr(rows, e::ATTRS, &shas)
}

/// `batch` with `attrs.supersedes = value` in the JSON object of each row's column
/// `column`.
fn with_attr(batch: &RecordBatch, column: &str, value: &Value) -> Result<RecordBatch, ArrowError> {
    let at = batch.schema().index_of(column)?;
    let old = batch
        .column(at)
        .as_any()
        .downcast_ref::<StringArray>()
        .ok_or_else(|| {
            ArrowError::SchemaError(format!("column `{column}` is not a string column"))
        })?;
    let new: StringArray = (0..old.len())
        .map(|i| {
            let mut attrs: Value = serde_json::from_str(old.value(i)).unwrap_or_else(|_| json!({}));
            if !attrs.is_object() {
                attrs = json!({ "value": attrs });
            }
            attrs[SUPERSEDES] = value.clone();
            Some(attrs.to_string())
        })
        .collect();
    let mut columns = batch.columns().to_vec();
    columns[at] = Arc::new(new) as ArrayRef;
    RecordBatch::try_new(batch.schema(), columns)
}

/// Removes what is left of `old` once its episodes are gone: its features, its
/// statistics, its sources row, then its steps, last, so that steps left behind
/// mark a removal still to finish.
pub(crate) async fn remove_rest(store: &Store, old: &Superseded) -> Result<(), StoreError> {
    let ids = &old.episode_ids;
    store
        .delete_where(FEATURES, &sql_in_list(f::EPISODE_ID, ids))
        .await?;
    store
        .delete_where(EPISODE_STATS, &sql_in_list(st::EPISODE_ID, ids))
        .await?;
    let sha = std::slice::from_ref(&old.sha256);
    store
        .delete_where(SOURCES, &sql_in_list(src::SOURCE_SHA256, sha))
        .await?;
    store
        .delete_where(STEPS, &sql_in_list(s::EPISODE_ID, ids))
        .await?;
    Ok(())
}

/// Finishes the supersessions that a run committed and did not clean up after (it
/// died first): the superseded sources, recorded by committed sources (`committed`:
/// their sha256), whose steps are still in the store. Returns how many it finished.
pub(crate) async fn finish_unfinished(
    store: &Store,
    ctx: &SessionContext,
    committed: &HashSet<String>,
) -> Result<usize, StoreError> {
    let q = format!(
        "SELECT {sha}, {attrs} FROM {RAW_SOURCES} WHERE {attrs} LIKE '%\"{key}\"%'",
        sha = src::SOURCE_SHA256,
        attrs = src::ATTRS,
        key = sql_literal(SUPERSEDES),
    );
    let mut recorded = Vec::new();
    for b in query_read_only(ctx, &q).await? {
        let (sha, attrs) = (strings(&b, src::SOURCE_SHA256)?, strings(&b, src::ATTRS)?);
        for i in (0..b.num_rows()).filter(|&i| committed.contains(sha.value(i))) {
            let attrs: Value = serde_json::from_str(attrs.value(i)).unwrap_or_default();
            let entries = attrs[SUPERSEDES].as_array().cloned().unwrap_or_default();
            recorded.extend(entries.iter().filter_map(Superseded::from_json));
        }
    }
    recorded.retain(|old| !committed.contains(&old.sha256));
    let left = with_steps_left(ctx, &recorded).await?;
    let unfinished: Vec<&Superseded> = recorded
        .iter()
        .filter(|o| o.episode_ids.iter().any(|i| left.contains(i)))
        .collect();
    for old in &unfinished {
        remove_rest(store, old).await?;
        tracing::info!("finished superseding source {}", old.sha256);
    }
    Ok(unfinished.len())
}

/// The episodes of `sources` that still have steps in the session's raw `steps`.
async fn with_steps_left(
    ctx: &SessionContext,
    sources: &[Superseded],
) -> Result<HashSet<String>, StoreError> {
    let ids: Vec<&String> = sources.iter().flat_map(|o| &o.episode_ids).collect();
    if ids.is_empty() {
        return Ok(HashSet::new());
    }
    let q = format!(
        "SELECT DISTINCT {id} FROM {RAW_STEPS} WHERE {}",
        sql_in_list(s::EPISODE_ID, &ids),
        id = s::EPISODE_ID,
    );
    let mut out = HashSet::new();
    for b in query_read_only(ctx, &q).await? {
        let id = strings(&b, s::EPISODE_ID)?;
        out.extend((0..b.num_rows()).map(|i| id.value(i).to_string()));
    }
    Ok(out)
}
