//! The episodes an export writes, and where they came from: a dataset (with an
//! optional SQL condition over `episodes`) or a pinned bank snapshot's split.

use super::options::{Selection, Split};
use crate::error::InteropError;
use deltalake::arrow::array::{Array, AsArray, RecordBatch};
use deltalake::arrow::compute::cast;
use deltalake::arrow::datatypes::{DataType, Float64Type};
use deltalake::datafusion::prelude::SessionContext;
use raid_bank::load::verified_manifest;
use raid_schemas::columns::episodes as e;
use raid_schemas::layout::EPISODES;
use raid_store::columns::{i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::{sql_in_list, sql_literal};
use raid_store::{Store, StoreError};
use serde::Serialize;
use serde_json::Value;
use std::collections::HashMap;

/// One episode to export, as its `episodes` row describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// Its id.
    pub episode_id: String,
    /// Natural-language instruction: the LeRobot task.
    pub language: String,
    /// Control rate in Hz.
    pub fps: f64,
    /// Recorded steps: the LeRobot episode's frames.
    pub n_steps: i64,
    /// `opengl` or `upright`.
    pub image_convention: String,
    /// Task index (null when unknown), for demo order.
    pub task_index: Option<i64>,
    /// Source file (its name orders demo order).
    pub source_uri: String,
    /// Demo key inside the source.
    pub demo_key: String,
    /// The LIBERO benchmark init states it started from, as ingest recorded them
    /// (`attrs.benchmark_init_states`; null when none were).
    pub init_states: Value,
}

/// Where the exported episodes came from, as `info.json` records it.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "source", rename_all = "lowercase")]
pub enum Provenance {
    /// A dataset's episodes.
    Dataset {
        /// The dataset.
        dataset: String,
        /// The SQL condition over `episodes`, as given.
        episodes_where: Option<String>,
    },
    /// A bank snapshot's episodes.
    Bank {
        /// The bank's name.
        bank: String,
        /// The snapshot id every consumer pins.
        bank_id: String,
        /// The reference as given.
        reference: String,
        /// How the reference resolved (`tag latest`, `id prefix 3f2a`).
        resolved_via: String,
        /// The split exported.
        split: String,
        /// The dataset the bank selected from.
        dataset: String,
        /// The bank's protocol.
        protocol: String,
        /// The bank build's inputs.
        selection: Box<raid_schemas::bank::Selection>,
    },
}

/// The episodes to export, in order, and their provenance.
#[derive(Debug, Clone)]
pub struct Chosen {
    /// The episodes, in export order (LeRobot episode index = position).
    pub episodes: Vec<EpisodeMeta>,
    /// Where they came from.
    pub provenance: Provenance,
}

/// Resolves `selection` to episodes through `ctx` (a session over `store`).
pub async fn choose(
    store: &Store,
    ctx: &SessionContext,
    selection: &Selection,
) -> Result<Chosen, InteropError> {
    let chosen = match selection {
        Selection::Dataset { dataset, episodes } => {
            let mut cond = format!("{} = '{}'", e::DATASET, sql_literal(dataset));
            if let Some(extra) = episodes {
                cond = format!("{cond} AND ({extra})");
            }
            let mut rows = episode_rows(ctx, &cond)
                .await
                .map_err(|error| match error {
                    InteropError::Store { error } => InteropError::Selection {
                        selection: selection.to_string(),
                        error,
                    },
                    other => other,
                })?;
            rows.sort_by(|a, b| demo_order(a).cmp(&demo_order(b)));
            Chosen {
                episodes: rows,
                provenance: Provenance::Dataset {
                    dataset: dataset.clone(),
                    episodes_where: episodes.clone(),
                },
            }
        }
        Selection::Bank { reference, split } => {
            bank_episodes(store, ctx, reference, *split).await?
        }
    };
    if chosen.episodes.is_empty() {
        return Err(InteropError::NoEpisodes {
            selection: selection.to_string(),
        });
    }
    Ok(chosen)
}

/// The episodes of split `split` of the snapshot `reference` resolves to, in the
/// manifest's order.
async fn bank_episodes(
    store: &Store,
    ctx: &SessionContext,
    reference: &str,
    split: Split,
) -> Result<Chosen, InteropError> {
    let resolved = raid_bank::resolve(store, reference).await?;
    let manifest = verified_manifest(store, &resolved.name, &resolved.id).await?;
    let ids: Vec<String> = match split {
        Split::Train => manifest.splits.train.iter().collect::<Vec<_>>(),
        Split::Val => manifest.splits.val.iter().collect(),
        Split::All => manifest
            .splits
            .train
            .iter()
            .chain(&manifest.splits.val)
            .collect(),
    }
    .into_iter()
    .map(|id| id.as_str().to_string())
    .collect();
    let mut found: HashMap<String, EpisodeMeta> = HashMap::new();
    if !ids.is_empty() {
        for row in episode_rows(ctx, &sql_in_list(e::EPISODE_ID, &ids)).await? {
            found.insert(row.episode_id.clone(), row);
        }
    }
    let bank = format!("{}@{}", resolved.name, resolved.id);
    let episodes = ids
        .iter()
        .map(|id| {
            found
                .remove(id)
                .ok_or_else(|| InteropError::BankEpisodeMissing {
                    bank: bank.clone(),
                    episode: id.clone(),
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Chosen {
        episodes,
        provenance: Provenance::Bank {
            bank: resolved.name,
            bank_id: resolved.id,
            reference: reference.to_string(),
            resolved_via: resolved.via,
            split: split.as_str().to_string(),
            dataset: manifest.selection.dataset.clone(),
            protocol: manifest.protocol.as_str().to_string(),
            selection: Box::new(manifest.selection),
        },
    })
}

/// The `episodes` rows matching the SQL condition `cond`.
async fn episode_rows(ctx: &SessionContext, cond: &str) -> Result<Vec<EpisodeMeta>, InteropError> {
    let q = format!(
        "SELECT {id}, {lang}, {fps}, {n}, {conv}, {task}, {uri}, {demo}, {attrs} FROM {EPISODES} WHERE {cond}",
        id = e::EPISODE_ID,
        lang = e::LANGUAGE,
        fps = e::FPS,
        n = e::N_STEPS,
        conv = e::IMAGE_CONVENTION,
        task = e::TASK_INDEX,
        uri = e::SOURCE_URI,
        demo = e::DEMO_KEY,
        attrs = e::ATTRS,
    );
    let mut out = Vec::new();
    for b in query_read_only(ctx, &q).await? {
        out.extend(rows_of(&b)?);
    }
    Ok(out)
}

/// The episodes of one batch of `episode_rows`.
fn rows_of(b: &RecordBatch) -> Result<Vec<EpisodeMeta>, StoreError> {
    let (ids, lang, conv) = (
        strings(b, e::EPISODE_ID)?,
        strings(b, e::LANGUAGE)?,
        strings(b, e::IMAGE_CONVENTION)?,
    );
    let (uri, demo) = (strings(b, e::SOURCE_URI)?, strings(b, e::DEMO_KEY)?);
    let attrs = strings(b, e::ATTRS)?;
    let init_states = |i: usize| {
        serde_json::from_str::<Value>(attrs.value(i))
            .ok()
            .and_then(|a| a.get(e::ATTRS_INIT_STATES).cloned())
            .unwrap_or(Value::Null)
    };
    let (n, task) = (i64s(b, e::N_STEPS)?, i64s(b, e::TASK_INDEX)?);
    let fps_col = b
        .column_by_name(e::FPS)
        .ok_or_else(|| StoreError::NoColumn {
            column: e::FPS.to_string(),
        })?;
    let fps = cast(fps_col, &DataType::Float64).map_err(|error| StoreError::ColumnType {
        column: e::FPS.to_string(),
        error: Box::new(error),
    })?;
    let fps = fps.as_primitive::<Float64Type>();
    Ok((0..b.num_rows())
        .map(|i| EpisodeMeta {
            episode_id: ids.value(i).to_string(),
            language: lang.value(i).to_string(),
            fps: fps.value(i),
            n_steps: n.value(i),
            image_convention: conv.value(i).to_string(),
            task_index: (!task.is_null(i)).then(|| task.value(i)),
            source_uri: uri.value(i).to_string(),
            demo_key: demo.value(i).to_string(),
            init_states: init_states(i),
        })
        .collect())
}

/// Demo order: source file name, demo number, demo key, episode id — the order the
/// sources hold their episodes in, so a LeRobot dataset imported and exported keeps
/// its episode order (a LIBERO suite's files are one per task).
fn demo_order(m: &EpisodeMeta) -> (&str, u64, &str, &str) {
    let file = m
        .source_uri
        .rsplit(['/', '\\'])
        .next()
        .unwrap_or(&m.source_uri);
    let number = m
        .demo_key
        .rsplit('_')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or(u64::MAX);
    (file, number, &m.demo_key, &m.episode_id)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(task: Option<i64>, uri: &str, demo: &str) -> EpisodeMeta {
        EpisodeMeta {
            episode_id: format!("{uri}{demo}"),
            language: String::new(),
            fps: 20.0,
            n_steps: 1,
            image_convention: "opengl".into(),
            task_index: task,
            source_uri: uri.into(),
            demo_key: demo.into(),
            init_states: Value::Null,
        }
    }

    #[test]
    fn demo_order_follows_the_source_files_and_sorts_demo_numbers_numerically() {
        let mut v = [
            meta(Some(1), "/a/x.hdf5", "demo_0"),
            meta(None, "/a/x.hdf5", "demo_0"),
            meta(Some(0), "/b/y.hdf5", "demo_10"),
            meta(Some(0), "/b/y.hdf5", "demo_2"),
            meta(Some(0), "/a/a.hdf5", "demo_5"),
        ];
        v.sort_by(|a, b| demo_order(a).cmp(&demo_order(b)));
        let keys: Vec<_> = v
            .iter()
            .map(|m| (m.task_index, m.demo_key.as_str()))
            .collect();
        assert_eq!(
            keys,
            [
                (Some(0), "demo_5"),
                (Some(1), "demo_0"),
                (None, "demo_0"),
                (Some(0), "demo_2"),
                (Some(0), "demo_10")
            ]
        );
    }
}
