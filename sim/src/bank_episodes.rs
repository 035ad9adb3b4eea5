//! What the store says of the episodes a bank was built from: each one's demo
//! attributes (init state index, render mode), read from the `episodes` table
//! for exactly the episodes of the bank's splits.

use crate::render::RenderMode;
use raid_bank::Bank;
use raid_schemas::columns::episodes as e;
use raid_schemas::layout::EPISODES;
use raid_store::columns::strings;
use raid_store::output::query_read_only;
use raid_store::session::sql_literal;
use raid_store::{SessionOptions, Store, StoreError};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};

/// One of the bank's episodes, as its row in `episodes` describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct BankEpisode {
    /// The episode's dataset.
    pub dataset: String,
    /// The demo's own attributes (`attrs.demo`; empty when the reader kept none).
    pub demo_attrs: Value,
}

/// The bank's episodes (train and validation splits), by episode id. Episodes
/// the store no longer holds are absent.
pub async fn bank_episodes(
    store: &Store,
    bank: &Bank,
) -> Result<BTreeMap<String, BankEpisode>, StoreError> {
    let splits = &bank.manifest.splits;
    let ids: Vec<String> = splits
        .train
        .iter()
        .chain(&splits.val)
        .map(|id| format!("'{}'", sql_literal(id.as_str())))
        .collect();
    let mut out = BTreeMap::new();
    if ids.is_empty() {
        return Ok(out);
    }
    let ctx = store.session(SessionOptions::default()).await?;
    let q = format!(
        "SELECT {id}, {ds}, {attrs} FROM {EPISODES} WHERE {id} IN ({})",
        ids.join(", "),
        id = e::EPISODE_ID,
        ds = e::DATASET,
        attrs = e::ATTRS,
    );
    for b in query_read_only(&ctx, &q).await? {
        let (id, ds, attrs) = (
            strings(&b, e::EPISODE_ID)?,
            strings(&b, e::DATASET)?,
            strings(&b, e::ATTRS)?,
        );
        for r in 0..b.num_rows() {
            let parsed: Value = serde_json::from_str(attrs.value(r)).unwrap_or(Value::Null);
            let demo_attrs = parsed.get("demo").cloned().unwrap_or(Value::Null);
            let episode = BankEpisode {
                dataset: ds.value(r).to_string(),
                demo_attrs,
            };
            out.insert(id.value(r).to_string(), episode);
        }
    }
    Ok(out)
}

/// The render modes of the frames of the bank's episodes.
pub async fn bank_render_modes(
    store: &Store,
    bank: &Bank,
) -> Result<BTreeSet<RenderMode>, StoreError> {
    Ok(bank_episodes(store, bank)
        .await?
        .values()
        .map(|ep| RenderMode::of_attrs(&ep.demo_attrs))
        .collect())
}
