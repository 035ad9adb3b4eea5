//! The sources a store already holds, as a run starts: their sha256 (bytes the
//! store has are not read again) and, by URI, what was ingested there (a source
//! at a known URI whose bytes changed is told as changed, not added beside its
//! old version: each episode would then be in the store twice, and a bank could
//! put one copy in its training split and the other in its validation split).

use crate::supersede;
use raid_schemas::columns::episodes as e;
use raid_schemas::layout::EPISODES;
use raid_store::columns::strings;
use raid_store::datafusion::prelude::SessionContext;
use raid_store::output::query_read_only;
use raid_store::StoreError;
use std::collections::{HashMap, HashSet};

/// A source committed at a URI.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct AtUri {
    /// sha256 of its bytes.
    pub sha256: String,
    /// The dataset its episodes are in.
    pub dataset: String,
    /// Whether its episodes were salvaged from an unfinished recording (which the
    /// finished file at its URI supersedes).
    pub salvaged: bool,
}

/// The sources of the store, by sha256 and by URI.
#[derive(Debug, Clone, Default)]
pub(crate) struct Known {
    /// sha256 of every source.
    pub shas: HashSet<String>,
    /// The sources at each URI.
    pub by_uri: HashMap<String, Vec<AtUri>>,
}

impl Known {
    /// The source at `uri` that one with the bytes `sha256` would stand beside:
    /// one of other bytes, not salvaged.
    pub(crate) fn changed_from(&self, uri: &str, sha256: &str) -> Option<&AtUri> {
        self.by_uri
            .get(uri)?
            .iter()
            .find(|a| a.sha256 != sha256 && !a.salvaged)
    }
}

/// The sources committed in `ctx`'s `episodes`.
pub(crate) async fn known_sources(ctx: &SessionContext) -> Result<Known, StoreError> {
    let salvaged = salvaged_sources(ctx).await?;
    let q = format!(
        "SELECT {sha}, {uri}, min({ds}) AS {ds} FROM {EPISODES} GROUP BY {sha}, {uri}",
        sha = e::SOURCE_SHA256,
        uri = e::SOURCE_URI,
        ds = e::DATASET,
    );
    let mut known = Known::default();
    for b in query_read_only(ctx, &q).await? {
        let (sha, uri) = (strings(&b, e::SOURCE_SHA256)?, strings(&b, e::SOURCE_URI)?);
        let dataset = strings(&b, e::DATASET)?;
        for i in 0..b.num_rows() {
            known.shas.insert(sha.value(i).to_string());
            known
                .by_uri
                .entry(uri.value(i).to_string())
                .or_default()
                .push(AtUri {
                    sha256: sha.value(i).to_string(),
                    dataset: dataset.value(i).to_string(),
                    salvaged: salvaged.contains(sha.value(i)),
                });
        }
    }
    Ok(known)
}

/// The sources with a salvaged episode, as [`supersede::is_salvaged`] reads an
/// episode's `attrs` (the SQL only narrows the rows it reads).
async fn salvaged_sources(ctx: &SessionContext) -> Result<HashSet<String>, StoreError> {
    let q = format!(
        "SELECT DISTINCT {sha}, {attrs} FROM {EPISODES} WHERE {attrs} LIKE '%\"salvaged\"%'",
        sha = e::SOURCE_SHA256,
        attrs = e::ATTRS,
    );
    let mut out = HashSet::new();
    for b in query_read_only(ctx, &q).await? {
        let (sha, attrs) = (strings(&b, e::SOURCE_SHA256)?, strings(&b, e::ATTRS)?);
        for i in (0..b.num_rows()).filter(|&i| supersede::is_salvaged(attrs.value(i))) {
            out.insert(sha.value(i).to_string());
        }
    }
    Ok(out)
}

/// Where a source the store holds already is: the dataset its episodes are in,
/// and the mapping it was read with (for the formats that take one).
#[derive(Debug, Clone, PartialEq)]
pub struct StoredAs {
    /// The dataset of its episodes.
    pub dataset: String,
    /// The mapping recorded in its `sources.attrs` (`lerobot_mapping`, `mapping`).
    pub mapping: Option<serde_json::Value>,
}

/// How each of the sources `shas` is stored (those in the store).
pub async fn stored_as(
    store: &raid_store::Store,
    shas: &[String],
) -> Result<HashMap<String, StoredAs>, StoreError> {
    use raid_schemas::columns::sources as src;
    use raid_schemas::layout::SOURCES;
    use raid_store::session::sql_in_list;
    let mut out = HashMap::new();
    if shas.is_empty() {
        return Ok(out);
    }
    let ctx = store.session(raid_store::SessionOptions::default()).await?;
    let q = format!(
        "SELECT {sha}, min({ds}) AS {ds} FROM {EPISODES} WHERE {} GROUP BY {sha}",
        sql_in_list(e::SOURCE_SHA256, shas),
        sha = e::SOURCE_SHA256,
        ds = e::DATASET,
    );
    for b in query_read_only(&ctx, &q).await? {
        let (sha, dataset) = (strings(&b, e::SOURCE_SHA256)?, strings(&b, e::DATASET)?);
        for i in 0..b.num_rows() {
            let stored = StoredAs {
                dataset: dataset.value(i).to_string(),
                mapping: None,
            };
            out.insert(sha.value(i).to_string(), stored);
        }
    }
    let q = format!(
        "SELECT {sha}, {attrs} FROM {SOURCES} WHERE {}",
        sql_in_list(src::SOURCE_SHA256, shas),
        sha = src::SOURCE_SHA256,
        attrs = src::ATTRS,
    );
    for b in query_read_only(&ctx, &q).await? {
        let (sha, attrs) = (strings(&b, src::SOURCE_SHA256)?, strings(&b, src::ATTRS)?);
        for i in 0..b.num_rows() {
            let attrs: serde_json::Value = serde_json::from_str(attrs.value(i)).unwrap_or_default();
            let keys = [
                crate::lerobot::reader::MAPPING_ATTR,
                crate::mcap::MAPPING_ATTR,
            ];
            let mapping = keys
                .iter()
                .find_map(|k| attrs.get(k).filter(|m| !m.is_null()).cloned());
            if let Some(stored) = out.get_mut(sha.value(i)) {
                stored.mapping = mapping;
            }
        }
    }
    Ok(out)
}
