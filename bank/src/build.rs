//! `bank build`: select, split, compute statistics, assemble the payload, publish.

use crate::error::BankError;
use crate::payload::Payload;
use crate::publish::{move_tag, publish, LATEST};
use crate::retrieval::normalise;
use crate::selection::{select, Candidate, Request};
use raid_schemas::bank::{
    ActionStats, Counts, DimNorm, Lineage, PayloadInfo, Selection, MANIFEST_FORMAT,
};
use raid_schemas::columns::{episodes as e, transitions as t};
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::{encoder_path, BANK_PAYLOAD, EPISODES};
use raid_schemas::schema::ACTION_DIM;
use raid_schemas::{Alignment, BankManifest, Protocol};
use raid_stats::{merged_stats, STD_FLOOR};
use raid_store::columns::{f32_matrix, i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::sql_literal;
use raid_store::{SessionOptions, Store};
use std::collections::HashMap;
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
            &m.id[..12],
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

fn in_list(ids: &[String]) -> String {
    ids.iter()
        .map(|i| format!("'{}'", sql_literal(i)))
        .collect::<Vec<_>>()
        .join(", ")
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
    raid_schemas::bank::check_name("bank", name).map_err(BankError::Invalid)?;
    let alignment: Alignment = sel
        .alignment
        .parse()
        .map_err(|e: raid_schemas::SchemaError| BankError::Invalid(e.to_string()))?;
    let dim = encoder_dim(store, &sel.encoder_id).await?;
    let (ctx, versions) = store
        .session_with_versions(SessionOptions {
            alignment,
            encoder: Some(sel.encoder_id.clone()),
            camera: Some(sel.camera.clone()),
            batch_size: Some(8192),
            catalog: false,
        })
        .await?;

    // Candidates.
    let q = format!(
        "SELECT {id}, {task}, {uri}, {demo} FROM {EPISODES} WHERE {ds} = '{}' AND {task} IS NOT NULL",
        sql_literal(&sel.dataset),
        id = e::EPISODE_ID,
        task = e::TASK_INDEX,
        uri = e::SOURCE_URI,
        demo = e::DEMO_KEY,
        ds = e::DATASET,
    );
    let mut candidates = Vec::new();
    for b in query_read_only(&ctx, &q).await? {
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
        let mut known = Vec::new();
        for b in query_read_only(
            &ctx,
            &format!(
                "SELECT DISTINCT {} AS d FROM {EPISODES} ORDER BY 1",
                e::DATASET
            ),
        )
        .await?
        {
            let d = strings(&b, "d")?;
            known.extend((0..b.num_rows()).map(|i| d.value(i).to_string()));
        }
        return Err(BankError::Selection(format!(
            "no episodes with a task index in dataset `{}` (datasets: {})",
            sel.dataset,
            if known.is_empty() {
                "none".into()
            } else {
                known.join(", ")
            }
        )));
    }
    let splits = select(
        &candidates,
        &Request {
            tasks: sel.tasks.clone(),
            demos_per_task: sel.demos_per_task,
            demos: sel.demos,
            val_fraction: sel.val_fraction,
            seed: sel.seed,
            protocol: sel.protocol,
        },
    )
    .map_err(|r| BankError::Selection(format!("dataset `{}`: {r}", sel.dataset)))?;

    // Statistics: train split (honest) or every selected episode (paper).
    let all: Vec<String> = splits.train.iter().chain(&splits.val).cloned().collect();
    let stat_eps = match sel.protocol {
        Protocol::Honest => &splits.train,
        Protocol::Paper => &all,
    };
    let (merged_n, merged) = merged_stats(
        store,
        &format!(
            "SELECT {} FROM {EPISODES} WHERE {} IN ({})",
            e::EPISODE_ID,
            e::EPISODE_ID,
            in_list(stat_eps)
        ),
    )
    .await?;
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
    let dims: Vec<DimNorm> = action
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

    // Transitions with their features.
    let q = format!(
        "SELECT {ep}, {st}, {nx}, {task}, {act}, {ft}, {fnx} FROM transitions WHERE {ep} IN ({})",
        in_list(&all),
        ep = t::EPISODE_ID,
        st = t::STEP,
        nx = t::NEXT_STEP,
        task = t::TASK,
        act = t::ACTION,
        ft = t::FEAT_T,
        fnx = t::FEAT_NEXT,
    );
    struct Row {
        step: i64,
        next: i64,
        task: i64,
        action: Vec<f32>,
        ft: Vec<f32>,
        fn_: Vec<f32>,
    }
    let mut by_episode: HashMap<String, Vec<Row>> = HashMap::new();
    for b in query_read_only(&ctx, &q).await? {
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
                .push(Row {
                    step: st.value(i),
                    next: nx.value(i),
                    task: task.value(i),
                    action: act[i * A..(i + 1) * A].to_vec(),
                    ft: ft[i * dim..(i + 1) * dim].to_vec(),
                    fn_: fnx[i * dim..(i + 1) * dim].to_vec(),
                });
        }
    }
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
        for id in ids {
            let mut rows = by_episode.remove(id).unwrap_or_default();
            rows.sort_by_key(|r| r.step);
            let served = train || sel.protocol == Protocol::Paper;
            for r in rows {
                p.episode_id.push(id.clone());
                p.step.push(r.step);
                p.next_step.push(r.next);
                p.task.push(r.task);
                p.train.push(train);
                p.served.push(served);
                let mut key = [r.ft.as_slice(), r.fn_.as_slice()].concat();
                normalise(&mut key);
                p.key.extend(key);
                p.feat_t.extend(r.ft);
                p.feat_next.extend(r.fn_);
                for (j, a) in r.action.iter().enumerate() {
                    p.action_norm
                        .push(((*a as f64 - dims[j].mean) / dims[j].std_used) as f32);
                }
                p.action.extend(r.action);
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
    let bytes = p.to_ipc()?;
    let protocol = sel.protocol;
    let mut manifest = BankManifest {
        format: MANIFEST_FORMAT,
        id: String::new(),
        name: name.to_string(),
        protocol,
        protocol_label: protocol.label().to_string(),
        encoder_id: sel.encoder_id.clone(),
        alignment: alignment.as_str().to_string(),
        action_stats: ActionStats {
            from: match protocol {
                Protocol::Honest => "train".into(),
                Protocol::Paper => "all".into(),
            },
            episodes: stat_eps.len(),
            std_floor: STD_FLOOR,
            dims,
        },
        selection: sel,
        splits,
        counts,
        payload: PayloadInfo {
            file: BANK_PAYLOAD.into(),
            format: "arrow-ipc-file".into(),
            sha256: sha256_hex(&bytes),
            bytes: bytes.len() as u64,
            rows: p.len(),
            feat_dim: dim,
            key_dim: 2 * dim,
        },
        lineage: Lineage {
            created_at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
            raidstore_version: env!("CARGO_PKG_VERSION").into(),
            tables: versions,
        },
    };
    manifest.id = manifest.content_id();
    let (manifest, created) = publish(store, manifest, bytes).await?;
    let tag_moved = move_tag(store, name, LATEST, &manifest.id, "bank build").await?;
    Ok(BuildReport {
        manifest,
        created,
        tag_moved,
        seconds: started.elapsed().as_secs_f64(),
    })
}
