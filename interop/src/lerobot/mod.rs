//! `raidstore export lerobot`: a LeRobot v3.0 dataset (what lerobot 0.4.4's
//! `LeRobotDataset(repo_id, root=DIR)` loads) from a dataset's episodes or a pinned
//! bank snapshot's split.
//!
//! Columns map as the inverse of the LeRobot reader's default (the Hub's LIBERO
//! conversions): `agentview_rgb` → `observation.images.image`, `eye_in_hand_rgb` →
//! `observation.images.wrist_image` (when the steps have it), `ee_pos ++ ee_ori ++
//! gripper_states` → the 8-d `observation.state` (an episode lacking one of them is
//! refused, naming episode, step and column), `action` → `action`; with
//! `with_features`, each (encoder, camera) of the `features` table →
//! `feat_<encoder name>_<camera>`, float32 of the encoder's width. Frames are
//! written as the store holds them; `info.json`'s `raidstore.image_convention`
//! says which way up (`opengl`: bottom-up), and `raidstore.provenance` where the
//! episodes came from (a bank's id and split).
//!
//! Episodes stream: one is read from the store while the one before is encoded, and
//! each camera's video is one FFmpeg process fed through a pipe.

mod data;
mod episodes;
mod info;
mod json;
pub mod layout;
pub mod options;
mod png;
pub mod read;
mod select;
mod sink;
pub mod stats;
mod tasks;
mod video;

pub use options::{
    ExportOptions, Selection, Split, UnknownCodec, UnknownSplit, VideoCodec, DEFAULT_CRF,
};
pub use select::{EpisodeMeta, Provenance};

use crate::error::InteropError;
use deltalake::datafusion::prelude::SessionContext;
use layout::{FeatSpec, Layout, ACTION_KEY, EPISODES_FILE, INFO_FILE, STATS_FILE, TASKS_FILE};
use raid_schemas::columns::{episodes as e, features as f};
use raid_schemas::layout::{encoder_path, EPISODES, FEATURES};
use raid_schemas::short_id;
use raid_store::columns::strings;
use raid_store::output::query_read_only;
use raid_store::session::sql_in_list;
use raid_store::user_dir::StagedDir;
use raid_store::{SessionOptions, Store};
use read::{read_episode, EpisodeData};
use sink::{layout_of, Sink, Written};
use stats::FeatureStats;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportReport {
    /// The dataset folder.
    pub out: PathBuf,
    /// Episodes written.
    pub episodes: usize,
    /// Frames written.
    pub frames: usize,
    /// Tasks (distinct instructions).
    pub tasks: usize,
    /// The image features written, e.g. `observation.images.image`.
    pub cameras: Vec<String>,
    /// The feature columns written (`feat_...`).
    pub features: Vec<String>,
    /// How frames were written.
    pub video: VideoCodec,
    /// Where the episodes came from.
    pub provenance: Provenance,
    /// Whether the action's dataset statistics are the `episode_stats` table's
    /// merge (false: some episode had none, and they were computed from the rows).
    pub action_stats_from_table: bool,
    /// Bytes written.
    pub bytes: u64,
    /// Wall time, seconds.
    pub seconds: f64,
}

impl ExportReport {
    /// One line for the terminal.
    pub fn summary(&self) -> String {
        let from = match &self.provenance {
            Provenance::Dataset { dataset, .. } => format!("dataset {dataset}"),
            Provenance::Bank {
                bank,
                bank_id,
                split,
                ..
            } => format!("bank {bank}@{} ({split})", short_id(bank_id)),
        };
        format!(
            "exported {} episode(s), {} frame(s), {} task(s) from {from} to {} (LeRobot v3.0, video {}{}): {:.1} MB in {:.2} s",
            self.episodes,
            self.frames,
            self.tasks,
            self.out.display(),
            self.video,
            if self.features.is_empty() {
                String::new()
            } else {
                format!(", features {}", self.features.join(", "))
            },
            self.bytes as f64 / 1e6,
            self.seconds
        )
    }
}

/// Exports the episodes `selection` names as a LeRobot v3.0 dataset in `opts.out`
/// (refused inside the store, or when it holds anything), which appears whole when
/// the export succeeds and not at all when it fails. Writes nothing to the store.
pub async fn export_lerobot(
    store: &Store,
    selection: Selection,
    opts: &ExportOptions,
) -> Result<ExportReport, InteropError> {
    let started = Instant::now();
    if let Some(range) = opts.video.crf_range().filter(|r| !r.contains(&opts.crf)) {
        return Err(InteropError::Crf {
            codec: opts.video.as_str(),
            crf: opts.crf,
            range,
        });
    }
    let staging =
        StagedDir::begin(store, &opts.out).map_err(|error| InteropError::Out { error })?;
    // Messages name the files as they will be under --out, not the staging folder.
    let written = write_dataset(store, &selection, opts, staging.dir())
        .await
        .map_err(|e| e.relocated(|p| staging.shown(p)))?;
    let out = staging
        .commit()
        .map_err(|error| InteropError::Out { error })?;
    Ok(ExportReport {
        out,
        seconds: started.elapsed().as_secs_f64(),
        ..written
    })
}

/// Writes the export of `selection` into `root`; the report's `out` is `root`.
async fn write_dataset(
    store: &Store,
    selection: &Selection,
    opts: &ExportOptions,
    root: &Path,
) -> Result<ExportReport, InteropError> {
    let ctx = store
        .session(SessionOptions {
            batch_size: Some(256),
            ..Default::default()
        })
        .await?;
    let chosen = select::choose(store, &ctx, selection).await?;
    let ids: Vec<String> = chosen
        .episodes
        .iter()
        .map(|m| m.episode_id.clone())
        .collect();
    let init_states: Vec<serde_json::Value> = chosen
        .episodes
        .iter()
        .map(|m| m.init_states.clone())
        .collect();
    let feats = match opts.with_features {
        true => match feature_specs(store, &ctx, &ids).await? {
            specs if specs.is_empty() => return Err(InteropError::NoFeatures),
            specs => specs,
        },
        false => Vec::new(),
    };
    let (layout, mut written) =
        write_episodes(ctx.clone(), chosen.episodes, feats, root, opts).await?;
    let frames = written.frames;
    let from_table = action_from_table(&ctx, &ids, &layout, frames, &mut written.stats).await?;
    written.tasks.write(&root.join(TASKS_FILE))?;
    episodes::write_episodes(&root.join(EPISODES_FILE), &layout, &written.records)?;
    let stats = stats::stats_json(&layout.stat_keys(), &written.stats);
    write_text(
        &root.join(STATS_FILE),
        &serde_json::to_string_pretty(&stats).expect("JSON"),
    )?;
    let totals = info::Totals {
        episodes: written.records.len(),
        frames: written.frames,
        tasks: written.tasks.texts().len(),
    };
    let info = info::info_json(
        &layout,
        totals,
        opts.robot_type.as_deref(),
        &chosen.provenance,
        info::Exported {
            ids: &ids,
            init_states: &init_states,
        },
    );
    write_text(&root.join(INFO_FILE), &info)?;
    Ok(ExportReport {
        out: root.to_path_buf(),
        episodes: totals.episodes,
        frames: totals.frames,
        tasks: totals.tasks,
        cameras: layout.cameras.iter().map(|c| c.key.clone()).collect(),
        features: layout.features.iter().map(|f| f.key.clone()).collect(),
        video: opts.video,
        provenance: chosen.provenance,
        action_stats_from_table: from_table,
        bytes: dir_size(root),
        seconds: 0.0,
    })
}

/// Reads the episodes on one task and writes them on a blocking thread, a couple
/// of episodes apart; returns the layout the first fixed and what was written.
async fn write_episodes(
    ctx: SessionContext,
    episodes: Vec<EpisodeMeta>,
    feats: Vec<FeatSpec>,
    root: &Path,
    opts: &ExportOptions,
) -> Result<(Layout, Written), InteropError> {
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Result<EpisodeData, InteropError>>(2);
    let reader = tokio::spawn(read_all(ctx, episodes, feats.clone(), tx));
    let first = match rx.recv().await {
        Some(first) => first?,
        None => return Err(join_error(reader.await.err(), "reading the episodes")),
    };
    let layout = layout_of(&first, opts.video, &feats)?;
    let (root, program, fixed) = (root.to_path_buf(), opts.ffmpeg_program(), layout.clone());
    let crf = opts.crf;
    let writer = tokio::task::spawn_blocking(move || {
        let mut sink = Sink::open(&root, fixed, (program, crf), &first.meta.episode_id.clone());
        sink.write(first)?;
        while let Some(ep) = rx.blocking_recv() {
            sink.write(ep?)?;
        }
        sink.finish()
    });
    let written = writer.await.map_err(|error| InteropError::Join {
        what: "writing the episodes",
        error,
    })??;
    reader.await.map_err(|error| InteropError::Join {
        what: "reading the episodes",
        error,
    })?;
    Ok((layout, written))
}

/// The error for a reader that ended without sending anything (it panicked).
fn join_error(error: Option<tokio::task::JoinError>, what: &'static str) -> InteropError {
    match error {
        Some(error) => InteropError::Join { what, error },
        None => InteropError::NoEpisodes {
            selection: what.to_string(),
        },
    }
}

/// Reads each episode in turn and sends it on, stopping at the first error (sent
/// too) or when the writer hangs up.
async fn read_all(
    ctx: SessionContext,
    episodes: Vec<EpisodeMeta>,
    feats: Vec<FeatSpec>,
    tx: tokio::sync::mpsc::Sender<Result<EpisodeData, InteropError>>,
) {
    let total = episodes.len();
    for (i, meta) in episodes.into_iter().enumerate() {
        let read = read_episode(&ctx, meta, &feats).await;
        let failed = read.is_err();
        if tx.send(read).await.is_err() || failed {
            return;
        }
        if (i + 1) % 100 == 0 {
            tracing::info!("export: read {} of {total} episodes", i + 1);
        }
    }
}

/// The (encoder, camera) feature columns the episodes `ids` have, by encoder name
/// (`encoders/<id>.json`; the short id where the name is taken or unknown).
async fn feature_specs(
    store: &Store,
    ctx: &SessionContext,
    ids: &[String],
) -> Result<Vec<FeatSpec>, InteropError> {
    let q = format!(
        "SELECT DISTINCT {enc}, {cam} FROM {FEATURES} WHERE {} ORDER BY {enc}, {cam}",
        sql_in_list(f::EPISODE_ID, ids),
        enc = f::ENCODER_ID,
        cam = f::CAMERA
    );
    let mut pairs = Vec::new();
    for b in query_read_only(ctx, &q).await? {
        let (enc, cam) = (strings(&b, f::ENCODER_ID)?, strings(&b, f::CAMERA)?);
        for i in 0..b.num_rows() {
            pairs.push((enc.value(i).to_string(), cam.value(i).to_string()));
        }
    }
    let mut specs: Vec<FeatSpec> = Vec::new();
    for (encoder_id, camera) in pairs {
        let name = encoder_name(store, &encoder_id).await?;
        let mut key = layout::feature_key(&name, &camera);
        if specs.iter().any(|s| s.key == key) {
            key = layout::feature_key(&format!("{name}-{}", short_id(&encoder_id)), &camera);
        }
        specs.push(FeatSpec {
            key,
            encoder_name: name,
            encoder_id,
            camera,
            dim: 0,
        });
    }
    Ok(specs)
}

/// The registered name of encoder `id` (its short id when it has no record).
async fn encoder_name(store: &Store, id: &str) -> Result<String, InteropError> {
    let record = store.get_object(&encoder_path(id)).await?;
    let name = record
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v.get("name").and_then(|n| n.as_str()).map(str::to_string));
    Ok(name.unwrap_or_else(|| short_id(id).to_string()))
}

/// Replaces the action's merged statistics with the `episode_stats` table's merge
/// of the episodes `ids` (what `raidstore stats` and a bank's action statistics
/// read) when the table covers every exported frame; says whether it did.
async fn action_from_table(
    ctx: &SessionContext,
    ids: &[String],
    layout: &Layout,
    frames: usize,
    stats: &mut [FeatureStats],
) -> Result<bool, InteropError> {
    let selection = format!(
        "SELECT {id} FROM {EPISODES} WHERE {}",
        sql_in_list(e::EPISODE_ID, ids),
        id = e::EPISODE_ID
    );
    let (episodes, merged) = raid_stats::merged_stats(ctx, &selection).await?;
    let Some(dims) = merged.get(ACTION_KEY) else {
        return Ok(false);
    };
    let covers = episodes == ids.len()
        && dims.len() == layout::ACTION_DIM
        && dims.iter().all(|d| d.moments.count as usize == frames);
    let at = layout.stat_keys().iter().position(|(k, _)| k == ACTION_KEY);
    match (covers, at) {
        (true, Some(at)) => {
            stats[at] = FeatureStats::Vector(dims.clone());
            Ok(true)
        }
        _ => Ok(false),
    }
}

/// Writes `text` to `path`.
fn write_text(path: &Path, text: &str) -> Result<(), InteropError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| InteropError::io(dir, e))?;
    }
    std::fs::write(path, text).map_err(|e| InteropError::io(path, e))
}

/// Bytes of the files under `dir`.
fn dir_size(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => dir_size(&e.path()),
            _ => e.metadata().map_or(0, |m| m.len()),
        })
        .sum()
}
