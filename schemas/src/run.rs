//! Runs: `runs/<run_id>/manifest.json`, what every training run pins and reports.

use crate::alignment::Alignment;
use crate::bank::Protocol;
use crate::ids::{BankId, EncoderId, RunId};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Version of the run-manifest layout.
pub const RUN_FORMAT: u32 = 1;

/// The bank a run was trained on, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunBank {
    /// The reference the user gave (`name`, `name@tag`, `name@<id>`).
    pub reference: String,
    /// Bank name.
    pub name: String,
    /// Snapshot id the reference resolved to (what the run pins).
    pub id: BankId,
    /// `honest` or `paper`.
    pub protocol: Protocol,
    /// Encoder of the features.
    pub encoder_id: EncoderId,
    /// Action alignment of the transitions.
    pub alignment: Alignment,
    /// Delta versions of the tables the bank was built from.
    pub tables: BTreeMap<String, Option<u64>>,
}

impl RunBank {
    /// The snapshot `m` that `reference` resolved to, as a run pins it.
    pub fn pinned(reference: &str, m: &crate::BankManifest) -> RunBank {
        RunBank {
            reference: reference.into(),
            name: m.name.clone(),
            id: m.id.clone(),
            protocol: m.protocol,
            encoder_id: m.encoder_id.clone(),
            alignment: m.alignment,
            tables: m.lineage.tables.clone(),
        }
    }
}

/// What a run measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Epoch (from 1) whose weights the checkpoint holds (0: nothing trained, kNN).
    pub best_epoch: usize,
    /// Validation MSE on z-scored actions at the best epoch, mean over the 7 dims.
    pub best_val_mse: f64,
    /// Per-dimension validation MSE at the best epoch.
    pub val_mse_per_dim: Vec<f64>,
    /// Training loss of the last epoch (mean over its batches, training mode).
    pub final_train_mse: f64,
    /// Validation MSE of the last epoch.
    pub final_val_mse: f64,
    /// Epochs run.
    pub epochs: usize,
    /// Training transitions (queries of the training set).
    pub train_transitions: usize,
    /// Validation transitions.
    pub val_transitions: usize,
}

/// What the neighbours of one split came from, counted from the retrieval
/// indices: the leakage audit every run records.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RetrievalAudit {
    /// Transitions of the split whose neighbours were retrieved.
    pub queries: usize,
    /// Valid neighbours returned.
    pub neighbours: usize,
    /// Neighbours that are validation transitions.
    pub from_val: usize,
    /// Neighbours from the query's own episode.
    pub from_own_episode: usize,
    /// Neighbours that are the query transition itself.
    pub self_hits: usize,
    /// Queries with fewer than k valid neighbours.
    pub short_queries: usize,
}

/// The leakage audit of both splits, and how close their neighbours were.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunRetrieval {
    /// Neighbours per query.
    pub k: usize,
    /// Training queries.
    pub train: RetrievalAudit,
    /// Validation queries.
    pub val: RetrievalAudit,
    /// Top-1 similarities and validation error by similarity (absent in
    /// manifests written before they were recorded, and in GRPO runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostics: Option<RetrievalDiagnostics>,
}

/// The distribution of one split's top-1 neighbour similarity (−1 for a query
/// with no neighbour).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SimilarityDistribution {
    /// Queries of the split, those without a neighbour included.
    pub queries: usize,
    /// Mean top-1 cosine similarity (in [-1, 1]).
    pub mean: f64,
    /// Quantiles 0, 0.05, 0.25, 0.5, 0.75, 0.95 and 1.
    pub quantiles: Vec<f64>,
    /// Histogram counts over [`RetrievalDiagnostics::bin_edges`].
    pub histogram: Vec<usize>,
}

/// Validation error of the queries in one decile of top-1 similarity.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SimilarityDecile {
    /// Decile, 1 (least similar) to 10.
    pub decile: usize,
    /// Validation queries whose top-1 similarity falls in this decile.
    pub queries: usize,
    /// Lowest top-1 similarity in it.
    pub min_similarity: f64,
    /// Highest top-1 similarity in it.
    pub max_similarity: f64,
    /// The run's validation MSE on them (z-scored actions, mean over dims).
    pub val_mse: f64,
    /// MSE of the mean of their retrieved actions (the kNN prior), for reference.
    pub knn_mse: f64,
}

/// Where retrieval was close and where the model erred: every training run's.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RetrievalDiagnostics {
    /// Edges of the similarity histogram bins (one more than the bins).
    pub bin_edges: Vec<f64>,
    /// Training queries' top-1 similarity.
    pub train_top1: SimilarityDistribution,
    /// Validation queries' top-1 similarity.
    pub val_top1: SimilarityDistribution,
    /// Validation MSE by decile of top-1 similarity, least similar first.
    pub val_by_decile: Vec<SimilarityDecile>,
}

/// Where a run's time went (not part of its results: timings vary run to run).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunTiming {
    /// Retrieving every transition's neighbours, once, before training.
    pub retrieval_seconds: f64,
    /// The epochs (optimiser steps and per-epoch validation).
    pub train_seconds: f64,
    /// `train_seconds` per epoch.
    pub seconds_per_epoch: f64,
    /// libtorch intra-op threads.
    pub torch_threads: i64,
}

/// `runs/<run_id>/manifest.json`: written last, so a run is visible only once
/// every file it lists is in place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    /// Layout version ([`RUN_FORMAT`]).
    pub format: u32,
    /// Run id (the folder name).
    pub id: RunId,
    /// Job that made it, e.g. `train`.
    pub kind: String,
    /// When it finished (RFC 3339, UTC).
    pub created_at: String,
    /// raidstore version that ran it.
    pub raidstore_version: String,
    /// `cpu` or `cuda`.
    pub device: String,
    /// Model: `raid`, `direct` or `knn`.
    pub model: String,
    /// Seed of initialisation, shuffling, dropout and jitter.
    pub seed: u64,
    /// The bank, pinned by id.
    pub bank: RunBank,
    /// The full training configuration.
    pub config: serde_json::Value,
    /// Losses and validation errors of the run (best epoch, per dimension).
    pub metrics: RunMetrics,
    /// What the neighbours came from.
    #[serde(default)]
    pub retrieval: RunRetrieval,
    /// Wall time of the job in seconds.
    pub wall_seconds: f64,
    /// Where the time went (absent in manifests written before it was recorded).
    #[serde(default)]
    pub timing: RunTiming,
    /// Files of the run folder, with their sha256.
    pub files: BTreeMap<String, String>,
    /// What a GRPO fine-tuning run did (`kind = "grpo"` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grpo: Option<GrpoSummary>,
}

/// The summary of a GRPO run, in its manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrpoSummary {
    /// The run fine-tuned.
    pub initial_run: RunId,
    /// sha256 (hex) of the checkpoint file the fine-tuning started from.
    pub initial_checkpoint_sha256: String,
    /// Updates done so far (including skipped ones).
    pub updates_done: usize,
    /// Updates skipped after a rollout failed twice.
    pub updates_skipped: usize,
    /// Best mean group reward, and its update (`model.safetensors` holds it).
    pub best_mean_reward: f64,
    /// Update of the best mean reward (from 1).
    pub best_reward_update: usize,
    /// Best group success rate, and its update (`best_success.safetensors`).
    pub best_success_rate: f64,
    /// Update of the best success rate (from 1).
    pub best_success_update: usize,
    /// How actions reach the simulator.
    pub action_clipping: String,
    /// How the simulator drew its frames.
    #[serde(default)]
    pub render: crate::eval::RenderRecord,
    /// Where a rollout step's time went (this process's updates).
    #[serde(default)]
    pub per_step: crate::eval::StepTiming,
}
