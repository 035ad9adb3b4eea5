//! `raidstore train`: resolve a bank reference to an id, retrieve every
//! transition's neighbours once, train, and write `runs/<run_id>/` — checkpoint,
//! curves, figures — with the manifest last, so a run is visible only when whole.

use crate::checkpoint::{Checkpoint, CheckpointMeta, CHECKPOINT_FORMAT};
use crate::config::TrainConfig;
use crate::data::{prepare, Prepared, A};
use crate::diagnostics::diagnostics;
use crate::error::TrainError;
use crate::frames::frames;
use crate::plots::{self, TransitionRow};
use crate::trainer::{train, EpochRecord, Trained};
use raid_bank::{load, resolve, Bank};
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::{run_dir, RUN_MANIFEST};
use raid_schemas::run::{
    RetrievalDiagnostics, RunBank, RunMetrics, RunRetrieval, RunTiming, RUN_FORMAT,
};
use raid_schemas::{short_id, RunId, RunManifest};
use raid_store::objects::{IfFileExists, PublishOutcome};
use raid_store::Store;
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// File names of a run folder.
pub mod files {
    /// The best-validation weights and standardisation, as safetensors.
    pub const CHECKPOINT: &str = "model.safetensors";
    /// Per-epoch numbers.
    pub const CURVES: &str = "curves.json";
    /// Training and validation curves.
    pub const LOSS_PNG: &str = "loss.png";
    /// Per-dimension validation MSE.
    pub const PER_DIM_PNG: &str = "val_mse_per_dim.png";
    /// Predicted vs ground-truth actions of 16 validation transitions.
    pub const TRANSITIONS_PNG: &str = "transitions.png";
    /// Top-1 similarity histograms and validation MSE by similarity decile.
    pub const RETRIEVAL_PNG: &str = "retrieval.png";
}

/// Validation transitions drawn in `transitions.png`.
pub const FIGURE_ROWS: usize = 16;

/// `curves.json`.
#[derive(Debug, Serialize)]
struct Curves<'a> {
    model: String,
    bank_id: &'a str,
    protocol: String,
    best_epoch: usize,
    epochs: &'a [EpochRecord],
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// Its manifest, as written.
    pub manifest: RunManifest,
}

impl RunReport {
    /// Human summary.
    pub fn summary(&self) -> String {
        let m = &self.manifest;
        let dims = m
            .metrics
            .val_mse_per_dim
            .iter()
            .zip(plots::ACTION_NAMES)
            .map(|(v, n)| format!("{n} {v:.3}"))
            .collect::<Vec<_>>()
            .join(", ");
        let best = if m.metrics.best_epoch > 0 {
            format!(" at epoch {}/{}", m.metrics.best_epoch, m.metrics.epochs)
        } else {
            String::new()
        };
        format!(
            "run {id}: {model} on bank {name}@{bid} ({protocol}), seed {seed}, {dev}\n\
             val MSE {val:.4}{best} (train loss {train:.4}); {nt} train / {nv} val transitions; \
             {wall:.1} s ({spe:.3} s/epoch, retrieval once {ret:.2} s)\n\
             per dim: {dims}\n\
             {retrieval}\n\
             files: {dir}/",
            id = m.id,
            model = m.model,
            name = m.bank.name,
            bid = short_id(m.bank.id.as_str()),
            protocol = m.bank.protocol,
            seed = m.seed,
            dev = m.device,
            val = m.metrics.best_val_mse,
            train = m.metrics.final_train_mse,
            nt = m.metrics.train_transitions,
            nv = m.metrics.val_transitions,
            wall = m.wall_seconds,
            spe = m.timing.seconds_per_epoch,
            ret = m.timing.retrieval_seconds,
            retrieval = retrieval_line(m),
            dir = run_dir(m.id.as_str()),
        )
    }
}

/// One line on the run's neighbours: k, median top-1 similarity of both splits,
/// and the validation MSE in the least and most similar deciles.
fn retrieval_line(m: &RunManifest) -> String {
    let k = m.retrieval.k;
    let Some(d) = &m.retrieval.diagnostics else {
        return format!("retrieval: k={k}");
    };
    let (first, last) = (d.val_by_decile.first(), d.val_by_decile.last());
    let deciles = match (first, last) {
        (Some(lo), Some(hi)) => format!(
            "; val MSE {:.4} in the least similar decile (kNN {:.4}), {:.4} in the most (kNN {:.4})",
            lo.val_mse, lo.knn_mse, hi.val_mse, hi.knn_mse
        ),
        _ => String::new(),
    };
    format!(
        "retrieval: k={k}, median top-1 similarity train {:.3} / val {:.3}{deciles}",
        d.train_top1.quantiles[3], d.val_top1.quantiles[3]
    )
}

/// Trains `config.model` on the bank `reference` resolves to and records the run.
pub async fn train_run(
    store: &Store,
    reference: &str,
    config: &TrainConfig,
    progress: bool,
) -> Result<RunReport, TrainError> {
    let started = Instant::now();
    config.validate()?;
    let r = resolve(store, reference).await?;
    let bank = load(store, &r.name, &r.id).await?;
    let retrieval = Instant::now();
    let data = prepare(&bank.payload, bank.manifest.protocol, config.k)?;
    let retrieval_seconds = retrieval.elapsed().as_secs_f64();
    let trained = train(&data, config, progress)?;
    let timing = RunTiming {
        retrieval_seconds,
        train_seconds: trained.train_seconds,
        seconds_per_epoch: trained.train_seconds / trained.curves.len().max(1) as f64,
        torch_threads: tch::get_num_threads() as i64,
    };
    let run = RunInputs {
        reference,
        bank: &bank,
        data: &data,
        config,
        trained: &trained,
        diagnostics: diagnostics(&data, &trained.val_predictions),
    };
    write_run(store, run, timing, started).await
}

/// A fresh run id: time, model and a hash of what makes the run unique.
pub(crate) fn unique_run_id(model: &str, bank_id: &str, config_json: &str) -> RunId {
    let now = chrono::Utc::now();
    let salt = format!(
        "{bank_id}|{config_json}|{}|{}",
        now.timestamp_nanos_opt().unwrap_or_default(),
        std::process::id()
    );
    RunId::new(format!(
        "{}-{model}-{}",
        now.format("%Y%m%dT%H%M%SZ"),
        &sha256_hex(salt.as_bytes())[..8]
    ))
}

async fn figure_rows(
    store: &Store,
    bank: &Bank,
    data: &Prepared,
    trained: &Trained,
    seed: u64,
) -> Result<Vec<TransitionRow>, TrainError> {
    let p = &bank.payload;
    let n = data.val.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut picks = sample(&mut rng, n, FIGURE_ROWS.min(n)).into_vec();
    picks.sort_unstable();
    let mut wanted = Vec::new();
    for &i in &picks {
        let r = data.val.rows[i];
        wanted.push((p.episode_id[r].clone(), p.step[r]));
        wanted.push((p.episode_id[r].clone(), p.next_step[r]));
    }
    let got = frames(store, &bank.manifest.selection.camera, &wanted).await?;
    Ok(picks
        .iter()
        .map(|&i| {
            let r = data.val.rows[i];
            let mut predicted = [0f32; A];
            predicted.copy_from_slice(&trained.val_predictions[i * A..(i + 1) * A]);
            let mut truth = [0f32; A];
            truth.copy_from_slice(&data.val.y[i * A..(i + 1) * A]);
            let mse = predicted
                .iter()
                .zip(&truth)
                .map(|(a, b)| ((a - b) * (a - b)) as f64)
                .sum::<f64>()
                / A as f64;
            let ep = &p.episode_id[r];
            TransitionRow {
                title: format!(
                    "{} t={}→{}  MSE {mse:.3}",
                    &ep[..ep.len().min(10)],
                    p.step[r],
                    p.next_step[r]
                ),
                frame_t: got.get(&(ep.clone(), p.step[r])).cloned(),
                frame_next: got.get(&(ep.clone(), p.next_step[r])).cloned(),
                predicted,
                truth,
            }
        })
        .collect())
}

/// What a finished training hands to the writer.
struct RunInputs<'a> {
    reference: &'a str,
    bank: &'a Bank,
    data: &'a Prepared,
    config: &'a TrainConfig,
    trained: &'a Trained,
    diagnostics: RetrievalDiagnostics,
}

/// Writes `runs/<run_id>/`: the checkpoint and figures, then the manifest last.
async fn write_run(
    store: &Store,
    run: RunInputs<'_>,
    timing: RunTiming,
    started: Instant,
) -> Result<RunReport, TrainError> {
    let files = run_files(store, &run).await?;
    let config_json = serde_json::to_value(run.config).expect("config serialises");
    let id = unique_run_id(
        run.config.model.as_str(),
        run.bank.manifest.id.as_str(),
        &config_json.to_string(),
    );
    let manifest = publish_run(store, &id, files, |hashes| {
        run_manifest(&run, id.clone(), config_json, timing, hashes, started)
    })
    .await?;
    Ok(RunReport { manifest })
}

/// Publishes `runs/<id>/`: `files` put-if-absent, then the manifest `make` builds
/// from their sha256s, last — made only once the files are in, so its
/// `created_at` and `wall_seconds` count their writes.
pub(crate) async fn publish_run(
    store: &Store,
    id: &RunId,
    files: Vec<(&str, Vec<u8>)>,
    make: impl FnOnce(BTreeMap<String, String>) -> RunManifest,
) -> Result<RunManifest, TrainError> {
    let hashes: BTreeMap<String, String> = files
        .iter()
        .map(|(name, bytes)| (name.to_string(), sha256_hex(bytes)))
        .collect();
    let mut made = None;
    let outcome = store
        .publish_files(
            &run_dir(id.as_str()),
            files,
            RUN_MANIFEST,
            IfFileExists::Refuse,
            || {
                let manifest = make(hashes);
                let bytes = serde_json::to_vec_pretty(&manifest).expect("manifest serialises");
                made = Some(manifest);
                bytes
            },
        )
        .await?;
    match outcome {
        PublishOutcome::FileExists(path) => Err(TrainError::RunExists(path)),
        PublishOutcome::Published | PublishOutcome::AlreadyPublished => {
            Ok(made.expect("the manifest is made once the files are in"))
        }
    }
}

/// The files of a run folder, in writing order: checkpoint, curves and figures.
async fn run_files(
    store: &Store,
    run: &RunInputs<'_>,
) -> Result<Vec<(&'static str, Vec<u8>)>, TrainError> {
    let (m, c, trained) = (&run.bank.manifest, run.config, run.trained);
    let model = c.model.as_str();
    let title = format!(
        "{model} on {}@{} ({}), seed {}",
        m.name,
        short_id(m.id.as_str()),
        m.protocol,
        c.seed
    );
    let curves = serde_json::to_vec_pretty(&Curves {
        model: model.into(),
        bank_id: m.id.as_str(),
        protocol: m.protocol.to_string(),
        best_epoch: trained.best_epoch,
        epochs: &trained.curves,
    })
    .expect("curves serialise");
    let mut out = vec![
        (files::CHECKPOINT, checkpoint_bytes(run)),
        (files::CURVES, curves),
    ];
    if !trained.curves.is_empty() {
        out.push((
            files::LOSS_PNG,
            plots::loss_curves(&title, &trained.curves, trained.best_epoch)?,
        ));
    }
    out.push((
        files::PER_DIM_PNG,
        plots::per_dim_bars(
            &format!("val MSE per dimension: {title}"),
            &trained.best_val_per_dim,
        )?,
    ));
    out.push((
        files::RETRIEVAL_PNG,
        plots::retrieval(&format!("k={}, {title}", c.k), &run.diagnostics)?,
    ));
    let rows = figure_rows(store, run.bank, run.data, trained, c.seed).await?;
    out.push((
        files::TRANSITIONS_PNG,
        plots::transitions(
            &format!("{FIGURE_ROWS} validation transitions: frame t | frame t+1 | z-scored action — {title}"),
            &rows,
        )?,
    ));
    Ok(out)
}

/// The safetensors checkpoint: best weights, provenance and action statistics.
fn checkpoint_bytes(run: &RunInputs<'_>) -> Vec<u8> {
    let (m, trained) = (&run.bank.manifest, run.trained);
    let meta = CheckpointMeta {
        format: CHECKPOINT_FORMAT,
        config: run.config.clone(),
        feat_dim: run.data.feat_dim,
        bank_id: m.id.to_string(),
        encoder_id: m.encoder_id.to_string(),
        protocol: m.protocol.to_string(),
        alignment: m.alignment.to_string(),
        best_epoch: trained.best_epoch,
    };
    let mean: Vec<f32> = m.action_stats.dims.iter().map(|d| d.mean as f32).collect();
    let std: Vec<f32> = m
        .action_stats
        .dims
        .iter()
        .map(|d| d.std_used as f32)
        .collect();
    Checkpoint::capture(meta, &trained.vs, &mean, &std).to_bytes()
}

/// The run manifest of run `id`, listing `files` (name → sha256).
fn run_manifest(
    run: &RunInputs<'_>,
    id: RunId,
    config: serde_json::Value,
    timing: RunTiming,
    files: BTreeMap<String, String>,
    started: Instant,
) -> RunManifest {
    let (m, c, data, trained) = (&run.bank.manifest, run.config, run.data, run.trained);
    RunManifest {
        format: RUN_FORMAT,
        id,
        kind: "train".into(),
        created_at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
        raidstore_version: env!("CARGO_PKG_VERSION").into(),
        device: c.device.clone(),
        model: c.model.as_str().into(),
        seed: c.seed,
        bank: RunBank::pinned(run.reference, m),
        config,
        metrics: RunMetrics {
            best_epoch: trained.best_epoch,
            best_val_mse: trained.best_val_mse,
            val_mse_per_dim: trained.best_val_per_dim.clone(),
            final_train_mse: trained.final_train_mse,
            final_val_mse: trained
                .curves
                .last()
                .map(|r| r.val_mse)
                .unwrap_or(trained.best_val_mse),
            epochs: trained.curves.len(),
            train_transitions: data.train.len(),
            val_transitions: data.val.len(),
        },
        retrieval: RunRetrieval {
            k: data.k,
            train: data.train_audit.clone(),
            val: data.val_audit.clone(),
            diagnostics: Some(run.diagnostics.clone()),
        },
        wall_seconds: started.elapsed().as_secs_f64(),
        timing,
        files,
        grpo: None,
    }
}
