//! What the store says of the episodes a bank was built from, read from the
//! `episodes` table (joined to `sources` for the file's attributes) for exactly
//! the episodes of the bank's splits: where each came from, and its attributes
//! (the init state it started from, the render mode of its frames).

use crate::render::RenderMode;
use raid_schemas::arrow::array::Array;
use raid_schemas::columns::{episodes as e, sources as src};
use raid_schemas::layout::{EPISODES, SOURCES};
use raid_schemas::BankManifest;
use raid_store::columns::{i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::sql_in_list;
use raid_store::{SessionOptions, Store, StoreError};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};

/// One of the bank's episodes, as its rows in `episodes` and `sources` describe it.
#[derive(Debug, Clone, PartialEq)]
pub struct BankEpisode {
    /// The episode id (its `episode_id` in the store).
    pub id: String,
    /// Name of the dataset it was ingested into.
    pub dataset: String,
    /// Its demo key in the source, e.g. `demo_3`.
    pub demo_key: String,
    /// Where the source was read from.
    pub source_uri: String,
    /// Its task index, when known.
    pub task_index: Option<i64>,
    /// The episode's attributes (JSON text: `demo` holds the demo group's own).
    pub attrs: String,
    /// The source file's attributes (JSON text), when the store has a `sources` row.
    pub file_attrs: Option<String>,
}

impl BankEpisode {
    /// The demo group's own attributes (`attrs.demo`; null when the reader kept none).
    pub fn demo_attrs(&self) -> Value {
        serde_json::from_str::<Value>(&self.attrs)
            .ok()
            .and_then(|a| a.get("demo").cloned())
            .unwrap_or(Value::Null)
    }
}

/// The bank's episodes (train and validation splits), by episode id. Episodes
/// the store no longer holds are absent.
pub async fn bank_episodes(
    store: &Store,
    bank: &BankManifest,
) -> Result<BTreeMap<String, BankEpisode>, StoreError> {
    let ids: Vec<&str> = bank
        .splits
        .train
        .iter()
        .chain(&bank.splits.val)
        .map(|id| id.as_str())
        .collect();
    let mut out = BTreeMap::new();
    if ids.is_empty() {
        return Ok(out);
    }
    let ctx = store.session(SessionOptions::default()).await?;
    let q = format!(
        "SELECT e.{id}, e.{ds}, e.{demo}, e.{uri}, e.{task}, e.{attrs}, s.{sattrs} AS file_attrs \
         FROM {EPISODES} e LEFT JOIN {SOURCES} s ON e.{sha} = s.{ssha} WHERE {within}",
        id = e::EPISODE_ID,
        ds = e::DATASET,
        demo = e::DEMO_KEY,
        uri = e::SOURCE_URI,
        task = e::TASK_INDEX,
        attrs = e::ATTRS,
        sattrs = src::ATTRS,
        sha = e::SOURCE_SHA256,
        ssha = src::SOURCE_SHA256,
        within = sql_in_list(&format!("e.{}", e::EPISODE_ID), &ids),
    );
    for b in query_read_only(&ctx, &q).await? {
        let (id, ds, demo, uri) = (
            strings(&b, e::EPISODE_ID)?,
            strings(&b, e::DATASET)?,
            strings(&b, e::DEMO_KEY)?,
            strings(&b, e::SOURCE_URI)?,
        );
        let (task, attrs, file) = (
            i64s(&b, e::TASK_INDEX)?,
            strings(&b, e::ATTRS)?,
            strings(&b, "file_attrs")?,
        );
        for r in 0..b.num_rows() {
            let episode = BankEpisode {
                id: id.value(r).to_string(),
                dataset: ds.value(r).to_string(),
                demo_key: demo.value(r).to_string(),
                source_uri: uri.value(r).to_string(),
                task_index: (!task.is_null(r)).then(|| task.value(r)),
                attrs: attrs.value(r).to_string(),
                file_attrs: (!file.is_null(r)).then(|| file.value(r).to_string()),
            };
            out.entry(episode.id.clone()).or_insert(episode);
        }
    }
    Ok(out)
}

/// The render modes of the frames of the bank's episodes.
pub async fn bank_render_modes(
    store: &Store,
    bank: &BankManifest,
) -> Result<BTreeSet<RenderMode>, StoreError> {
    Ok(bank_episodes(store, bank)
        .await?
        .values()
        .map(|ep| RenderMode::of_attrs(&ep.demo_attrs()))
        .collect())
}
