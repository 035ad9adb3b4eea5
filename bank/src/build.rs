//! `bank build`: load the candidates, select and split them, compute the action
//! statistics, read the transitions, assemble the payload and the manifest, publish.
//!
//! Every read goes through one session pinned at the table versions the manifest
//! records, so the lineage says exactly what the build saw.

use crate::error::BankError;
use crate::payload::Payload;
use crate::publish::{move_tag, publish, LATEST};
use crate::retrieval::normalise;
use crate::selection::{select, Candidate, Request};
use deltalake::datafusion::prelude::SessionContext;
use raid_schemas::bank::{
    ActionStats, Counts, DimNorm, Lineage, PayloadInfo, Selection, Splits, MANIFEST_FORMAT,
};
use raid_schemas::columns::{episodes as e, transitions as t};
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::{encoder_path, BANK_PAYLOAD, EPISODES};
use raid_schemas::schema::ACTION_DIM;
use raid_schemas::{short_id, BankId, BankManifest, EpisodeId, Protocol};
use raid_stats::{merged_stats, STD_FLOOR};
use raid_store::columns::{f32_matrix, i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::{sql_in_list, sql_literal};
use raid_store::{SessionOptions, Store};
use std::collections::{BTreeMap, HashMap};
use std::time::Instant;

const A: usize = ACTION_DIM as usize;

/// What a build did.
#[derive(Debug, Clone)]
pub struct BuildReport {
    /// The snapshot's manifest (the stored one when it already existed).
    pub manifest: BankManifest,
    /// Whether this build published a new snapshot (false: same content existed).
    pub created: bool,
    /// Whether `latest` moved to it.
    pub tag_moved: bool,
    /// Wall time in seconds.
    pub seconds: f64,
}

impl BuildReport {
    /// One-paragraph human summary.
    pub fn summary(&self) -> String {
        let m = &self.manifest;
        format!(
            "bank {}@{} ({}): {} train / {} val episodes, {} / {} transitions, {} served; {}; \
             payload {:.1} MB; latest {} ({:.2} s)\nprotocol: {}",
            m.name,
            short_id(m.id.as_str()),
            if self.created {
                "new snapshot"
            } else {
                "already published, nothing written"
            },
            m.counts.train_episodes,
            m.counts.val_episodes,
            m.counts.train_transitions,
            m.counts.val_transitions,
            m.counts.served,
            m.encoder_id,
            m.payload.bytes as f64 / 1e6,
            if self.tag_moved {
                "moved to it"
            } else {
                "already there"
            },
            self.seconds,
            m.protocol.label()
        )
    }
}

/// Feature width of a registered encoder (`encoders/<id>.json`, field `dim`).
async fn encoder_dim(store: &Store, encoder_id: &str) -> Result<usize, BankError> {
    let path = encoder_path(encoder_id);
    let bytes = store.get_object(&path).await?.ok_or_else(|| {
        BankError::Features(format!(
            "encoder `{encoder_id}` has no features in this store (no {path}); run `raidstore features` with it first, \
             `raidstore encoders` lists those that have"
        ))
    })?;
    let v: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| BankError::Features(format!("{path}: {e}")))?;
    v.get("dim")
        .and_then(|d| d.as_u64())
        .map(|d| d as usize)
        .ok_or_else(|| BankError::Features(format!("{path}: no `dim`")))
}

/// Builds bank `name` from `sel` and publishes it (see the crate docs).
pub async fn build_bank(
    store: &Store,
    name: &str,
    sel: Selection,
) -> Result<BuildReport, BankError> {
    let started = Instant::now();
    raid_schemas::bank::check_name("bank", name).map_err(|e| BankError::Invalid(e.to_string()))?;
    let dim = encoder_dim(store, sel.encoder_id.as_str()).await?;
    let (ctx, versions) = pinned_session(store, &sel).await?;
    let candidates = load_candidates(&ctx, &sel.dataset).await?;
    let splits = split(&candidates, &sel)?;
    let action_stats = action_stats(&ctx, &splits, sel.protocol).await?;
    let transitions = read_transitions(&ctx, &sel, &splits, dim).await?;
    let (payload, counts) =
        assemble_payload(transitions, &splits, &action_stats.dims, sel.protocol, dim)?;
    let bytes = payload.to_ipc()?;
    let contents = Contents {
        splits,
        counts,
        action_stats,
        payload: payload_info(&payload, &bytes),
    };
    let manifest = manifest(name, sel, contents, versions);
    let (manifest, created) = publish(store, manifest, bytes).await?;
    let tag_moved = move_tag(store, name, LATEST, manifest.id.as_str(), "bank build").await?;
    Ok(BuildReport {
        manifest,
        created,
        tag_moved,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// A session over the selection's encoder, camera and alignment, and the table
/// versions it reads (recorded in the manifest's lineage).
async fn pinned_session(
    store: &Store,
    sel: &Selection,
) -> Result<(SessionContext, BTreeMap<String, Option<u64>>), BankError> {
    Ok(store
        .session_with_versions(SessionOptions {
            alignment: sel.alignment,
            encoder: Some(sel.encoder_id.to_string()),
            camera: Some(sel.camera.clone()),
            batch_size: Some(8192),
            catalog: false,
        })
        .await?)
}

/// The episodes of `dataset` that have a task index.
async fn load_candidates(ctx: &SessionContext, dataset: &str) -> Result<Vec<Candidate>, BankError> {
    let q = format!(
        "SELECT {id}, {task}, {uri}, {demo} FROM {EPISODES} WHERE {ds} = '{}' AND {task} IS NOT NULL",
        sql_literal(dataset),
        id = e::EPISODE_ID,
        task = e::TASK_INDEX,
        uri = e::SOURCE_URI,
        demo = e::DEMO_KEY,
        ds = e::DATASET,
    );
    let mut candidates = Vec::new();
    for b in query_read_only(ctx, &q).await? {
        let (id, task, uri, demo) = (
            strings(&b, e::EPISODE_ID)?,
            i64s(&b, e::TASK_INDEX)?,
            strings(&b, e::SOURCE_URI)?,
            strings(&b, e::DEMO_KEY)?,
        );
        for i in 0..b.num_rows() {
            candidates.push(Candidate {
                episode_id: id.value(i).to_string(),
                task: task.value(i),
                source_uri: uri.value(i).to_string(),
                demo_key: demo.value(i).to_string(),
            });
        }
    }
    if candidates.is_empty() {
        return Err(no_candidates(ctx, dataset).await?);
    }
    Ok(candidates)
}

/// The error for a dataset without candidates, naming the datasets there are.
async fn no_candidates(ctx: &SessionContext, dataset: &str) -> Result<BankError, BankError> {
    let q = format!(
        "SELECT DISTINCT {} AS d FROM {EPISODES} ORDER BY 1",
        e::DATASET
    );
    let mut known = Vec::new();
    for b in query_read_only(ctx, &q).await? {
        let d = strings(&b, "d")?;
        known.extend((0..b.num_rows()).map(|i| d.value(i).to_string()));
    }
    Ok(BankError::Selection(format!(
        "no episodes with a task index in dataset `{dataset}` (datasets: {})",
        if known.is_empty() {
            "none".into()
        } else {
            known.join(", ")
        }
    )))
}

/// Selects the bank's episodes from `candidates` and splits them (see [`select`]).
fn split(candidates: &[Candidate], sel: &Selection) -> Result<Splits, BankError> {
    let req = Request {
        tasks: sel.tasks.clone(),
        demos_per_task: sel.demos_per_task,
        demos: sel.demos,
        val_fraction: sel.val_fraction,
        seed: sel.seed,
        protocol: sel.protocol,
    };
    select(candidates, &req).map_err(|error| BankError::Select {
        dataset: sel.dataset.clone(),
        error,
    })
}

/// Action statistics merged from `episode_stats`: of the train split (honest) or of
/// every selected episode (paper).
async fn action_stats(
    ctx: &SessionContext,
    splits: &Splits,
    protocol: Protocol,
) -> Result<ActionStats, BankError> {
    let all: Vec<EpisodeId> = splits.train.iter().chain(&splits.val).cloned().collect();
    let (from, stat_eps) = match protocol {
        Protocol::Honest => ("train", &splits.train),
        Protocol::Paper => ("all", &all),
    };
    let selection = format!(
        "SELECT {} FROM {EPISODES} WHERE {}",
        e::EPISODE_ID,
        sql_in_list(e::EPISODE_ID, stat_eps)
    );
    let (merged_n, merged) = merged_stats(ctx, &selection).await?;
    if merged_n != stat_eps.len() {
        return Err(BankError::Selection(format!(
            "{} of {} episodes have no statistics; run `raidstore stats` first",
            stat_eps.len() - merged_n,
            stat_eps.len()
        )));
    }
    let action = merged
        .get(t::ACTION)
        .filter(|d| d.len() == A)
        .ok_or_else(|| {
            BankError::Selection("episode statistics hold no 7-dim `action` field".into())
        })?;
    let dims = action
        .iter()
        .map(|d| {
            let s = d.summary();
            DimNorm {
                count: s.count,
                mean: s.mean,
                std: s.std,
                std_used: s.std_used,
                min: s.min,
                max: s.max,
                quantiles: s.quantiles,
            }
        })
        .collect();
    Ok(ActionStats {
        from: from.into(),
        episodes: stat_eps.len(),
        std_floor: STD_FLOOR,
        dims,
    })
}

/// One transition of the selection with its features, as read.
struct Transition {
    step: i64,
    next: i64,
    task: i64,
    action: Vec<f32>,
    feat_t: Vec<f32>,
    feat_next: Vec<f32>,
}

/// The transitions of every selected episode with the encoder's features, per
/// episode (in no particular order). Refuses a transition missing a feature.
async fn read_transitions(
    ctx: &SessionContext,
    sel: &Selection,
    splits: &Splits,
    dim: usize,
) -> Result<HashMap<String, Vec<Transition>>, BankError> {
    let all: Vec<&EpisodeId> = splits.train.iter().chain(&splits.val).collect();
    let q = format!(
        "SELECT {ep}, {st}, {nx}, {task}, {act}, {ft}, {fnx} FROM transitions WHERE {}",
        sql_in_list(t::EPISODE_ID, &all),
        ep = t::EPISODE_ID,
        st = t::STEP,
        nx = t::NEXT_STEP,
        task = t::TASK,
        act = t::ACTION,
        ft = t::FEAT_T,
        fnx = t::FEAT_NEXT,
    );
    let mut by_episode: HashMap<String, Vec<Transition>> = HashMap::new();
    for b in query_read_only(ctx, &q).await? {
        let ep = strings(&b, t::EPISODE_ID)?;
        let (st, nx, task) = (
            i64s(&b, t::STEP)?,
            i64s(&b, t::NEXT_STEP)?,
            i64s(&b, t::TASK)?,
        );
        let (act, _) = f32_matrix(&b, t::ACTION, A)?;
        let (ft, ft_ok) = f32_matrix(&b, t::FEAT_T, dim)?;
        let (fnx, fn_ok) = f32_matrix(&b, t::FEAT_NEXT, dim)?;
        for i in 0..b.num_rows() {
            if !ft_ok[i] || !fn_ok[i] {
                let missing = if ft_ok[i] { nx.value(i) } else { st.value(i) };
                return Err(BankError::Features(format!(
                    "encoder {} has no {} feature for episode {} step {missing}; run `raidstore features --encoder {} --camera {}`",
                    sel.encoder_id, sel.camera, ep.value(i), sel.encoder_id, sel.camera
                )));
            }
            by_episode
                .entry(ep.value(i).to_string())
                .or_default()
                .push(Transition {
                    step: st.value(i),
                    next: nx.value(i),
                    task: task.value(i),
                    action: act[i * A..(i + 1) * A].to_vec(),
                    feat_t: ft[i * dim..(i + 1) * dim].to_vec(),
                    feat_next: fnx[i * dim..(i + 1) * dim].to_vec(),
                });
        }
    }
    Ok(by_episode)
}

/// The payload, train rows first (episodes in split order, steps ascending), with
/// its counts. Validation rows are served only under the paper protocol.
fn assemble_payload(
    mut by_episode: HashMap<String, Vec<Transition>>,
    splits: &Splits,
    dims: &[DimNorm],
    protocol: Protocol,
    dim: usize,
) -> Result<(Payload, Counts), BankError> {
    let mut p = Payload {
        feat_dim: dim,
        ..Default::default()
    };
    let mut counts = Counts {
        train_episodes: splits.train.len(),
        val_episodes: splits.val.len(),
        ..Default::default()
    };
    for (ids, train) in [(&splits.train, true), (&splits.val, false)] {
        let served = train || protocol == Protocol::Paper;
        for id in ids {
            let mut rows = by_episode.remove(id.as_str()).unwrap_or_default();
            rows.sort_by_key(|r| r.step);
            for r in rows {
                push_row(&mut p, id.as_str(), r, train, served, dims);
                if train {
                    counts.train_transitions += 1;
                } else {
                    counts.val_transitions += 1;
                }
                if served {
                    counts.served += 1;
                }
            }
        }
    }
    if counts.served == 0 {
        return Err(BankError::Selection(
            "the selection has no training transitions to serve".into(),
        ));
    }
    Ok((p, counts))
}

/// Appends transition `r` of episode `id` to `p`: its key (the L2-normalised
/// concatenation of both features) and its action normalised by `dims`.
fn push_row(p: &mut Payload, id: &str, r: Transition, train: bool, served: bool, dims: &[DimNorm]) {
    p.episode_id.push(id.to_string());
    p.step.push(r.step);
    p.next_step.push(r.next);
    p.task.push(r.task);
    p.train.push(train);
    p.served.push(served);
    let mut key = [r.feat_t.as_slice(), r.feat_next.as_slice()].concat();
    normalise(&mut key);
    p.key.extend(key);
    p.feat_t.extend(r.feat_t);
    p.feat_next.extend(r.feat_next);
    for (a, d) in r.action.iter().zip(dims) {
        p.action_norm
            .push(((*a as f64 - d.mean) / d.std_used) as f32);
    }
    p.action.extend(r.action);
}

/// Where the payload `p`, encoded as `bytes`, is and what it holds.
fn payload_info(p: &Payload, bytes: &[u8]) -> PayloadInfo {
    PayloadInfo {
        file: BANK_PAYLOAD.into(),
        format: "arrow-ipc-file".into(),
        sha256: sha256_hex(bytes),
        bytes: bytes.len() as u64,
        rows: p.len(),
        feat_dim: p.feat_dim,
        key_dim: 2 * p.feat_dim,
    }
}

/// What a build selected and computed, for its manifest.
struct Contents {
    splits: Splits,
    counts: Counts,
    action_stats: ActionStats,
    payload: PayloadInfo,
}

/// The manifest of the snapshot, its id set to the hash of its content.
fn manifest(
    name: &str,
    sel: Selection,
    contents: Contents,
    versions: BTreeMap<String, Option<u64>>,
) -> BankManifest {
    let protocol = sel.protocol;
    let mut manifest = BankManifest {
        format: MANIFEST_FORMAT,
        id: BankId::from_stored(""),
        name: name.to_string(),
        protocol,
        protocol_label: protocol.label().to_string(),
        encoder_id: sel.encoder_id.clone(),
        alignment: sel.alignment,
        action_stats: contents.action_stats,
        selection: sel,
        splits: contents.splits,
        counts: contents.counts,
        payload: contents.payload,
        lineage: Lineage {
            created_at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
            raidstore_version: env!("CARGO_PKG_VERSION").into(),
            tables: versions,
        },
    };
    manifest.id = manifest.content_id();
    manifest
}
