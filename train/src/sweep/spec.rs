//! What a sweep covers ([`SweepSpec`]), its finished cells ([`Cell`]) and their
//! mean ± sd over seeds ([`Aggregate`], [`SweepSummary`]).

use crate::config::{ModelKind, TrainConfig};
use raid_schemas::ids::sha256_hex;
use raid_schemas::{Alignment, EncoderId, Protocol};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What a sweep covers; its hash is the sweep id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    /// Dataset the banks select from.
    pub dataset: String,
    /// Encoder of the features.
    pub encoder_id: EncoderId,
    /// Camera of those features.
    pub camera: String,
    /// Action alignment.
    pub alignment: Alignment,
    /// Numbers of demos (over all tasks) to sweep.
    pub demos: Vec<usize>,
    /// Training seeds.
    pub seeds: Vec<u64>,
    /// Models to train in every (protocol, N) cell, e.g. `raid`, `direct`.
    pub models: Vec<ModelKind>,
    /// Neighbours per query to sweep (`train.k` is set per cell).
    pub ks: Vec<usize>,
    /// Bank protocols to build each N under (`honest`, `paper`).
    pub protocols: Vec<Protocol>,
    /// Validation fraction of each task's demos.
    pub val_fraction: f64,
    /// Seed of the honest protocol's demo shuffle (fixed across training seeds).
    pub split_seed: u64,
    /// Training settings shared by every cell (model and seed set per cell).
    pub train: TrainConfig,
}

impl SweepSpec {
    /// The sweep id: the first 12 hex of the spec's canonical JSON hash.
    pub fn id(&self) -> String {
        let json = serde_json::to_string(self).expect("spec serialises");
        sha256_hex(json.as_bytes())[..12].to_string()
    }
}

/// One finished cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Protocol of the bank.
    pub protocol: Protocol,
    /// Demos selected.
    pub demos: usize,
    /// Model the cell trained.
    pub model: ModelKind,
    /// Neighbours per query.
    #[serde(default = "default_k")]
    pub k: usize,
    /// Training seed.
    pub seed: u64,
    /// Name of the sweep's bank it trained on (see [`bank_name`]).
    pub bank_name: String,
    /// Bank snapshot id the cell trained on.
    pub bank_id: String,
    /// The cell's training run (a folder under `runs/`).
    pub run_id: String,
    /// Its best validation MSE.
    pub val_mse: f64,
}

/// The k of cells recorded before k was swept.
fn default_k() -> usize {
    TrainConfig::default().k
}

/// Mean ± sd of one (protocol, model, k, N) over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aggregate {
    /// Protocol of the cells' bank.
    pub protocol: Protocol,
    /// Model of the cells.
    pub model: ModelKind,
    /// Neighbours per query.
    pub k: usize,
    /// Demos (N, over all tasks) of the cells' bank.
    pub demos: usize,
    /// Seeds finished.
    pub runs: usize,
    /// Mean validation MSE.
    pub mean: f64,
    /// Sample standard deviation over seeds (0 for one seed).
    pub sd: f64,
    /// Snapshot id of the cells' bank (one per protocol and N).
    pub bank_id: String,
}

/// `sweep.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepSummary {
    /// Sweep id.
    pub id: String,
    /// What was swept.
    pub spec: SweepSpec,
    /// Every cell.
    pub cells: Vec<Cell>,
    /// Mean ± sd per (protocol, model, k, N).
    pub table: Vec<Aggregate>,
}

impl SweepSpec {
    /// The k values `model` is run at: every swept k, or only the first for a
    /// model that reads no neighbours.
    pub fn ks_of(&self, model: ModelKind) -> &[usize] {
        if model.reads_neighbours() {
            &self.ks
        } else {
            &self.ks[..1.min(self.ks.len())]
        }
    }
}

/// Bank name of the sweep's (protocol, N) bank.
pub fn bank_name(dataset: &str, p: Protocol, n: usize) -> String {
    format!("sweep-{dataset}-{p}-n{n}")
}

/// Mean ± sample sd over seeds of every (protocol, model, k, N).
pub fn aggregate(cells: &[Cell]) -> Vec<Aggregate> {
    let mut groups: BTreeMap<(String, ModelKind, usize, usize), Vec<&Cell>> = BTreeMap::new();
    for c in cells {
        groups
            .entry((c.protocol.to_string(), c.model, c.k, c.demos))
            .or_default()
            .push(c);
    }
    groups
        .into_values()
        .map(|g| {
            let n = g.len() as f64;
            let mean = g.iter().map(|c| c.val_mse).sum::<f64>() / n;
            let sd = if g.len() > 1 {
                (g.iter().map(|c| (c.val_mse - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
            } else {
                0.0
            };
            Aggregate {
                protocol: g[0].protocol,
                model: g[0].model,
                k: g[0].k,
                demos: g[0].demos,
                runs: g.len(),
                mean,
                sd,
                bank_id: g[0].bank_id.clone(),
            }
        })
        .collect()
}

impl SweepSummary {
    /// The aggregate of (protocol, model, k, N); `direct` is found at any k.
    pub fn at(&self, p: Protocol, m: ModelKind, k: usize, n: usize) -> Option<&Aggregate> {
        self.table.iter().find(|a| {
            a.protocol == p && a.model == m && a.demos == n && (a.k == k || !m.reads_neighbours())
        })
    }

    /// The k the demos panel is drawn at: 3 (the paper's) when swept, else the first.
    pub fn reference_k(&self) -> usize {
        let ks = &self.spec.ks;
        if ks.contains(&3) {
            3
        } else {
            ks[0]
        }
    }
}
