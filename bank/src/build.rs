//! `bank build`: load the candidates, select and split them, compute the action
//! statistics, read the transitions, assemble the payload and the manifest, publish.
//!
//! Every read goes through one session pinned at the table versions the manifest
//! records, so the lineage says exactly what the build saw.

use crate::error::{BankError, MissingFeature};
use crate::load::verified_bytes;
use crate::publish::{ensure_published, move_tag, publish, LATEST};
use crate::segment::{plan, segments_digest, Row, Segment, SEGMENTS_FORMAT};
use crate::selection::{select, Candidate, Request};
use deltalake::datafusion::prelude::SessionContext;
use raid_schemas::bank::{
    ActionStats, Counts, DimNorm, Lineage, PayloadInfo, SegmentInfo, Selection, Splits,
    MANIFEST_FORMAT,
};
use raid_schemas::columns::{episodes as e, transitions as t};
use raid_schemas::layout::{encoder_path, segment_path, BANK_SEGMENTS, EPISODES};
use raid_schemas::schema::ACTION_DIM;
use raid_schemas::{short_id, BankId, BankManifest, EpisodeId, Protocol};
use raid_stats::{merged_stats, STD_FLOOR};
use raid_store::columns::{f32_matrix, i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::{sql_in_list, sql_literal};
use raid_store::{SessionOptions, Store};
use std::collections::BTreeMap;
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
    /// Bytes of payload this build wrote (a new segment; 0 when every episode was
    /// in a segment already).
    pub written: u64,
    /// Wall time in seconds.
    pub seconds: f64,
    /// Episodes whose statistics the build computed first: those ingested before
    /// statistics existed, or by an ingest that stopped before computing them.
    pub stats_added: usize,
}

impl BuildReport {
    /// One-paragraph human summary.
    pub fn summary(&self) -> String {
        let m = &self.manifest;
        format!(
            "bank {}@{} ({}): {} train / {} val episodes, {} / {} transitions, {} served; {}; \
             payload {:.1} MB in {} segment(s), {:.1} MB written; latest {} ({:.2} s)\nprotocol: {}",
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
            m.payload.segments.len().max(1),
            self.written as f64 / 1e6,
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
    let Some(bytes) = store.get_object(&path).await? else {
        return Err(BankError::NoEncoder {
            encoder_id: encoder_id.to_string(),
            path,
        });
    };
    let v: serde_json::Value = match serde_json::from_slice(&bytes) {
        Ok(v) => v,
        Err(error) => return Err(BankError::EncoderJson { path, error }),
    };
    v.get("dim")
        .and_then(|d| d.as_u64())
        .map(|d| d as usize)
        .ok_or(BankError::EncoderNoDim { path })
}

/// Builds bank `name` from `sel` and publishes it (see the crate docs). Episodes
/// without statistics get theirs first, so that the bank's action statistics can
/// be merged from `episode_stats`.
pub async fn build_bank(
    store: &Store,
    name: &str,
    sel: Selection,
) -> Result<BuildReport, BankError> {
    let started = Instant::now();
    raid_schemas::bank::check_name("bank", name)?;
    let stats_added = raid_stats::fill_missing(store).await?;
    let dim = encoder_dim(store, sel.encoder_id.as_str()).await?;
    let (ctx, versions) = pinned_session(store, &sel).await?;
    let candidates = load_candidates(&ctx, &sel.dataset).await?;
    let splits = split(&candidates, &sel)?;
    let action_stats = action_stats(&ctx, &splits, sel.protocol).await?;
    let (segments, fresh) = segments(store, &ctx, name, &sel, &splits, dim).await?;
    let counts = counts(&splits, &segments, sel.protocol)?;
    let contents = Contents {
        payload: payload_info(
            segments,
            counts.train_transitions + counts.val_transitions,
            dim,
        ),
        splits,
        counts,
        action_stats,
    };
    let manifest = manifest(name, sel, contents, versions);
    let new_bytes = fresh.as_ref().map_or(0, |(_, b)| b.len() as u64);
    let (manifest, created) = publish(store, manifest, fresh).await?;
    let tag_moved = move_tag(store, name, LATEST, manifest.id.as_str(), "bank build").await?;
    ensure_published(store, &manifest).await?;
    Ok(BuildReport {
        manifest,
        created,
        tag_moved,
        written: if created { new_bytes } else { 0 },
        seconds: started.elapsed().as_secs_f64(),
        stats_added,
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
    let mut datasets = Vec::new();
    for b in query_read_only(ctx, &q).await? {
        let d = strings(&b, "d")?;
        datasets.extend((0..b.num_rows()).map(|i| d.value(i).to_string()));
    }
    Ok(BankError::NoCandidates {
        dataset: dataset.to_string(),
        datasets,
    })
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
        return Err(BankError::MissingStats {
            missing: stat_eps.len() - merged_n,
            selected: stat_eps.len(),
        });
    }
    let action = merged
        .get(t::ACTION)
        .filter(|d| d.len() == A)
        .ok_or(BankError::NoActionStats)?;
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

/// A new segment to publish: its path and bytes.
type NewSegment = (String, Vec<u8>);

/// The snapshot's segments: those of its parent it keeps (see [`plan`]), then a
/// new one of the selected episodes they do not hold, returned to be published.
async fn segments(
    store: &Store,
    ctx: &SessionContext,
    name: &str,
    sel: &Selection,
    splits: &Splits,
    dim: usize,
) -> Result<(Vec<SegmentInfo>, Option<NewSegment>), BankError> {
    let parent = parent_segments(store, name, sel, dim).await?;
    let wanted: Vec<EpisodeId> = splits.train.iter().chain(&splits.val).cloned().collect();
    let plan = plan(&parent, &wanted);
    let mut segments = plan.kept;
    if plan.missing.is_empty() {
        return Ok((segments, None));
    }
    let segment = read_transitions(ctx, sel, &plan.missing, dim).await?;
    let bytes = segment.to_ipc()?;
    let info = segment.info(&bytes);
    let path = segment_path(name, &info.sha256);
    segments.push(info);
    Ok((segments, Some((path, bytes))))
}

/// The segments of bank `name`'s `latest` snapshot that a build of `sel` can
/// share: those of a segmented snapshot with the same encoder, camera, alignment
/// and feature width whose files are still there (a missing one is rewritten).
async fn parent_segments(
    store: &Store,
    name: &str,
    sel: &Selection,
    dim: usize,
) -> Result<Vec<SegmentInfo>, BankError> {
    let Some(head) = store.tag_head(name, LATEST).await? else {
        return Ok(Vec::new());
    };
    let Some(parent) = store.bank_manifest(name, head.bank_id.as_str()).await? else {
        return Ok(Vec::new());
    };
    let p = &parent.selection;
    if p.encoder_id != sel.encoder_id
        || p.camera != sel.camera
        || p.alignment != sel.alignment
        || parent.payload.feat_dim != dim
    {
        return Ok(Vec::new());
    }
    let mut present = Vec::new();
    for s in parent.payload.segments {
        let path = segment_path(name, &s.sha256);
        // A reused segment is read back and checked, so that a snapshot is never
        // published on top of a file changed since it was written.
        if let Some(data) = store.get_object(&path).await? {
            verified_bytes(
                (name, head.bank_id.as_str()),
                &path,
                data,
                s.bytes,
                &s.sha256,
            )
            .map_err(|e| refuse_reuse(&path, e))?;
            present.push(s);
        }
    }
    Ok(present)
}

/// The error for a parent's segment at `path` that fails verification.
fn refuse_reuse(path: &str, e: BankError) -> BankError {
    match e {
        BankError::Corrupt { name, id, reason } => BankError::Corrupt {
            name,
            id,
            reason: format!(
                "{reason}; refusing to build on segment {path} (remove it and build again: a missing segment is rewritten from the tables)"
            ),
        },
        e => e,
    }
}

/// The transitions of `episodes` with the encoder's features, as one segment
/// sorted by episode and step. Refuses a transition missing a feature.
async fn read_transitions(
    ctx: &SessionContext,
    sel: &Selection,
    episodes: &[EpisodeId],
    dim: usize,
) -> Result<Segment, BankError> {
    let q = format!(
        "SELECT {ep}, {st}, {nx}, {task}, {act}, {ft}, {fnx} FROM transitions WHERE {}",
        sql_in_list(t::EPISODE_ID, episodes),
        ep = t::EPISODE_ID,
        st = t::STEP,
        nx = t::NEXT_STEP,
        task = t::TASK,
        act = t::ACTION,
        ft = t::FEAT_T,
        fnx = t::FEAT_NEXT,
    );
    let mut segment = Segment::new(dim);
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
                return Err(BankError::MissingFeature(Box::new(MissingFeature {
                    encoder_id: sel.encoder_id.to_string(),
                    camera: sel.camera.clone(),
                    episode: ep.value(i).to_string(),
                    step: missing,
                })));
            }
            segment.push(Row {
                episode_id: ep.value(i),
                step: st.value(i),
                next_step: nx.value(i),
                task: task.value(i),
                action: &act[i * A..(i + 1) * A],
                feat_t: &ft[i * dim..(i + 1) * dim],
                feat_next: &fnx[i * dim..(i + 1) * dim],
            });
        }
    }
    Ok(segment.sorted())
}

/// The snapshot's counts from its segments' episode rows (an episode in no
/// segment has none). Validation rows are served only under the paper protocol.
fn counts(
    splits: &Splits,
    segments: &[SegmentInfo],
    protocol: Protocol,
) -> Result<Counts, BankError> {
    let rows = |id: &EpisodeId| {
        segments
            .iter()
            .find_map(|s| s.episodes.get(id).copied())
            .unwrap_or(0)
    };
    let train: usize = splits.train.iter().map(rows).sum();
    let val: usize = splits.val.iter().map(rows).sum();
    let served = train + if protocol == Protocol::Paper { val } else { 0 };
    if served == 0 {
        return Err(BankError::NothingToServe);
    }
    Ok(Counts {
        train_episodes: splits.train.len(),
        val_episodes: splits.val.len(),
        train_transitions: train,
        val_transitions: val,
        served,
    })
}

/// The payload entry of a snapshot of `rows` transitions in `segments`.
fn payload_info(segments: Vec<SegmentInfo>, rows: usize, feat_dim: usize) -> PayloadInfo {
    PayloadInfo {
        file: BANK_SEGMENTS.into(),
        format: SEGMENTS_FORMAT.into(),
        sha256: segments_digest(&segments),
        bytes: segments.iter().map(|s| s.bytes).sum(),
        rows,
        feat_dim,
        key_dim: 2 * feat_dim,
        segments,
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
