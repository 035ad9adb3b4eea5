//! `raidstore sweep`: validation MSE vs number of demos and neighbours k, for
//! each model and protocol over several seeds. One bank per (protocol, N) is
//! built or reused by id; every (protocol, N, model, k, seed) cell is one run
//! (`direct` reads no neighbours, so it runs at the first k only). Finished
//! cells are recorded in `sweeps/<sweep_id>/cells/`, so a rerun trains only
//! what is missing. The summary is `sweep.json`, `sweep.md` and `sweep.png`.

use crate::config::{ModelKind, TrainConfig};
use crate::error::TrainError;
use crate::plots::{self, Panel, SweepLine};
use crate::run::train_run;
use raid_bank::build_bank;
use raid_schemas::bank::Selection;
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::SWEEPS_DIR;
use raid_schemas::{short_id, Alignment, EncoderId, Protocol};
use raid_store::Store;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;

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
    /// Models.
    pub models: Vec<ModelKind>,
    /// Neighbours per query to sweep (`train.k` is set per cell).
    pub ks: Vec<usize>,
    /// Protocols.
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
    /// Model.
    pub model: ModelKind,
    /// Neighbours per query.
    #[serde(default = "default_k")]
    pub k: usize,
    /// Training seed.
    pub seed: u64,
    /// Bank name.
    pub bank_name: String,
    /// Bank snapshot id the cell trained on.
    pub bank_id: String,
    /// The run.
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
    /// Protocol.
    pub protocol: Protocol,
    /// Model.
    pub model: ModelKind,
    /// Neighbours per query.
    pub k: usize,
    /// Demos.
    pub demos: usize,
    /// Seeds finished.
    pub runs: usize,
    /// Mean validation MSE.
    pub mean: f64,
    /// Sample standard deviation over seeds (0 for one seed).
    pub sd: f64,
    /// Bank snapshot id.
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

/// What a sweep did.
#[derive(Debug, Clone)]
pub struct SweepReport {
    /// The summary written.
    pub summary: SweepSummary,
    /// Cells trained by this call.
    pub trained: usize,
    /// Cells found finished and skipped.
    pub resumed: usize,
    /// `sweep.md`.
    pub markdown: String,
    /// Folder of the outputs in the store.
    pub dir: String,
}

fn cell_key(p: Protocol, n: usize, m: ModelKind, k: usize, seed: u64) -> String {
    format!("{p}-n{n}-{m}-k{k}-s{seed}")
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

/// Runs (or resumes) the sweep.
pub async fn sweep(
    store: &Store,
    spec: &SweepSpec,
    progress: bool,
) -> Result<SweepReport, TrainError> {
    check(spec)?;
    let id = spec.id();
    let dir = format!("{SWEEPS_DIR}/{id}");
    store
        .put_object(
            &format!("{dir}/spec.json"),
            serde_json::to_vec_pretty(spec).expect("spec serialises"),
        )
        .await?;
    let (mut cells, mut trained, mut resumed) = (Vec::new(), 0, 0);
    for &protocol in &spec.protocols {
        for &n in &spec.demos {
            let bank = sweep_bank(store, spec, protocol, n).await?;
            for &model in &spec.models {
                for &k in spec.ks_of(model) {
                    for &seed in &spec.seeds {
                        let at = CellAt { model, k, seed };
                        let (cell, resumed_cell) =
                            cell(store, spec, &dir, &bank, at, progress).await?;
                        if resumed_cell {
                            resumed += 1;
                        } else {
                            trained += 1;
                        }
                        cells.push(cell);
                    }
                }
            }
        }
    }
    let summary = SweepSummary {
        id,
        spec: spec.clone(),
        table: aggregate(&cells),
        cells,
    };
    let markdown = write_summary(store, &dir, &summary).await?;
    Ok(SweepReport {
        summary,
        trained,
        resumed,
        markdown,
        dir,
    })
}

/// Refuses a spec with nothing to sweep or a training config that cannot run.
fn check(spec: &SweepSpec) -> Result<(), TrainError> {
    if spec.demos.is_empty()
        || spec.seeds.is_empty()
        || spec.models.is_empty()
        || spec.ks.is_empty()
        || spec.protocols.is_empty()
    {
        return Err(TrainError::EmptySweep);
    }
    for &k in &spec.ks {
        TrainConfig {
            k,
            ..spec.train.clone()
        }
        .validate()?;
    }
    Ok(spec.train.validate()?)
}

/// The bank of one (protocol, N): its name, protocol, demos and snapshot id.
struct SweepBank {
    name: String,
    protocol: Protocol,
    demos: usize,
    id: String,
}

/// Builds (or finds, by id) the bank of `n` demos under `protocol`.
async fn sweep_bank(
    store: &Store,
    spec: &SweepSpec,
    protocol: Protocol,
    n: usize,
) -> Result<SweepBank, TrainError> {
    let name = bank_name(&spec.dataset, protocol, n);
    let sel = Selection {
        dataset: spec.dataset.clone(),
        encoder_id: spec.encoder_id.clone(),
        camera: spec.camera.clone(),
        tasks: None,
        demos_per_task: None,
        demos: Some(n),
        val_fraction: spec.val_fraction,
        seed: spec.split_seed,
        alignment: spec.alignment,
        protocol,
    };
    let built = build_bank(store, &name, sel).await?;
    tracing::info!("{}", built.summary());
    Ok(SweepBank {
        name,
        protocol,
        demos: n,
        id: built.manifest.id.to_string(),
    })
}

/// Where a cell sits on a bank: model, k and seed.
#[derive(Debug, Clone, Copy)]
struct CellAt {
    model: ModelKind,
    k: usize,
    seed: u64,
}

/// One cell: the recorded one when it is finished on this bank snapshot (and
/// `true`), else a new run, recorded (and `false`).
async fn cell(
    store: &Store,
    spec: &SweepSpec,
    dir: &str,
    bank: &SweepBank,
    at: CellAt,
    progress: bool,
) -> Result<(Cell, bool), TrainError> {
    let CellAt { model, k, seed } = at;
    let key = cell_key(bank.protocol, bank.demos, model, k, seed);
    let path = format!("{dir}/cells/{key}.json");
    if let Some(cell) = finished_cell(store, &path, &bank.id).await? {
        return Ok((cell, true));
    }
    let config = TrainConfig {
        model,
        seed,
        k,
        ..spec.train.clone()
    };
    let reference = format!("{}@{}", bank.name, bank.id);
    let run = train_run(store, &reference, &config, progress).await?;
    if progress {
        // Not `eprintln!`: a progress note on a closed standard error is no reason to panic.
        let _ = writeln!(
            std::io::stderr(),
            "{key}: val MSE {:.4} (run {})",
            run.manifest.metrics.best_val_mse,
            run.manifest.id
        );
    }
    let cell = Cell {
        protocol: bank.protocol,
        demos: bank.demos,
        model,
        k,
        seed,
        bank_name: bank.name.clone(),
        bank_id: bank.id.clone(),
        run_id: run.manifest.id.to_string(),
        val_mse: run.manifest.metrics.best_val_mse,
    };
    store
        .put_object(
            &path,
            serde_json::to_vec_pretty(&cell).expect("cell serialises"),
        )
        .await?;
    Ok((cell, false))
}

/// The cell recorded at `path`, if it trained on snapshot `bank_id` and its run is
/// still in the store.
async fn finished_cell(
    store: &Store,
    path: &str,
    bank_id: &str,
) -> Result<Option<Cell>, TrainError> {
    let Some(bytes) = store.get_object(path).await? else {
        return Ok(None);
    };
    let cell: Cell = serde_json::from_slice(&bytes).map_err(|error| TrainError::Cell {
        path: path.to_string(),
        error,
    })?;
    let finished = cell.bank_id == bank_id && store.run_manifest(&cell.run_id).await?.is_some();
    Ok(finished.then_some(cell))
}

/// Writes `sweep.json`, `sweep.md` and `sweep.png`; returns the markdown.
async fn write_summary(
    store: &Store,
    dir: &str,
    summary: &SweepSummary,
) -> Result<String, TrainError> {
    let markdown = markdown(summary);
    let png = plots::sweep(&plot_panels(summary))?;
    store
        .put_object(
            &format!("{dir}/sweep.json"),
            serde_json::to_vec_pretty(summary).expect("summary serialises"),
        )
        .await?;
    store
        .put_object(&format!("{dir}/sweep.md"), markdown.clone().into_bytes())
        .await?;
    store.put_object(&format!("{dir}/sweep.png"), png).await?;
    Ok(markdown)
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

/// A legend entry: model and protocol.
fn line_label(m: ModelKind, p: Protocol) -> String {
    let protocol = if p == Protocol::Paper {
        "PAPER, leaky"
    } else {
        "honest"
    };
    format!("{m} ({protocol})")
}

/// One line per (protocol, model) through `xs`, each point from `point`.
fn lines_over<'a>(
    s: &'a SweepSummary,
    xs: &[usize],
    point: impl Fn(Protocol, ModelKind, usize) -> Option<&'a Aggregate>,
) -> Vec<SweepLine> {
    let mut lines = Vec::new();
    for &p in &s.spec.protocols {
        for &m in &s.spec.models {
            let points: Vec<(f64, f64, f64)> = xs
                .iter()
                .filter_map(|&x| point(p, m, x).map(|a| (x as f64, a.mean, a.sd)))
                .collect();
            if !points.is_empty() {
                lines.push(SweepLine {
                    label: line_label(m, p),
                    points,
                    dashed: p == Protocol::Paper,
                });
            }
        }
    }
    lines
}

/// `sweep.png`'s panels: val MSE vs N at the reference k, and (when several k
/// are swept) val MSE vs k at the largest N, `direct` flat across k.
fn plot_panels(s: &SweepSummary) -> Vec<Panel> {
    let spec = &s.spec;
    let what = format!("{} / {}", spec.dataset, short_id(spec.encoder_id.as_str()));
    let y = "val MSE (z-scored actions)".to_string();
    let k = s.reference_k();
    let mut panels = vec![Panel {
        title: format!("val MSE vs demos at k={k}: {what}"),
        desc: ("demos (N)".into(), y.clone()),
        lines: lines_over(s, &spec.demos, |p, m, n| s.at(p, m, k, n)),
    }];
    if spec.ks.len() > 1 {
        let n = *spec.demos.iter().max().expect("demos checked non-empty");
        panels.push(Panel {
            title: format!("val MSE vs k at N={n}: {what}"),
            desc: ("neighbours per query (k)".into(), y),
            lines: lines_over(s, &spec.ks, |p, m, k| s.at(p, m, k, n)),
        });
    }
    panels
}

/// `sweep.md`: one table per protocol, (model, k) as rows, N as columns, the
/// best k of each model per N, and every cell.
pub fn markdown(s: &SweepSummary) -> String {
    let mut md = format!(
        "# Sweep {}\n\nDataset `{}`, encoder `{}`, seeds {:?}, k {:?}, {} epochs, batch {}, lr {}; \
         validation MSE on z-scored actions (mean ± sd over seeds). `direct` reads no neighbours, \
         so it runs at the first k only.\n",
        s.id,
        s.spec.dataset,
        s.spec.encoder_id,
        s.spec.seeds,
        s.spec.ks,
        s.spec.train.epochs,
        s.spec.train.batch,
        s.spec.train.lr
    );
    for &p in &s.spec.protocols {
        md.push_str(&format!("\n## {}\n\n{}\n\n| model | k |", p, p.label()));
        for n in &s.spec.demos {
            md.push_str(&format!(" N={n} |"));
        }
        md.push_str("\n|---|---|");
        md.push_str(&"---|".repeat(s.spec.demos.len()));
        md.push('\n');
        for &m in &s.spec.models {
            for &k in s.spec.ks_of(m) {
                let shown = if m.reads_neighbours() {
                    k.to_string()
                } else {
                    "–".into()
                };
                md.push_str(&format!("| {m} | {shown} |"));
                for &n in &s.spec.demos {
                    match s.at(p, m, k, n) {
                        Some(a) => md.push_str(&format!(" {:.3} ± {:.3} |", a.mean, a.sd)),
                        None => md.push_str(" – |"),
                    }
                }
                md.push('\n');
            }
        }
        if s.spec.ks.len() > 1 {
            md.push_str(&best_k_lines(s, p));
        }
        md.push_str("\nBanks: ");
        let banks: Vec<String> = s
            .spec
            .demos
            .iter()
            .filter_map(|&n| {
                s.table
                    .iter()
                    .find(|a| a.protocol == p && a.demos == n)
                    .map(|a| {
                        format!(
                            "N={n} `{}@{}`",
                            bank_name(&s.spec.dataset, p, n),
                            short_id(&a.bank_id)
                        )
                    })
            })
            .collect();
        md.push_str(&banks.join(", "));
        md.push('\n');
    }
    md.push_str("\n## Cells\n\n| protocol | N | model | k | seed | val MSE | bank id | run |\n|---|---|---|---|---|---|---|---|\n");
    for c in &s.cells {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.4} | {} | {} |\n",
            c.protocol,
            c.demos,
            c.model,
            c.k,
            c.seed,
            c.val_mse,
            short_id(&c.bank_id),
            c.run_id
        ));
    }
    md
}

/// The lowest-mean k of every neighbour-reading model at each N, under `p`.
fn best_k_lines(s: &SweepSummary, p: Protocol) -> String {
    let mut out = String::from("\nBest k (lowest mean):");
    for &m in s.spec.models.iter().filter(|m| m.reads_neighbours()) {
        let best: Vec<String> = s
            .spec
            .demos
            .iter()
            .filter_map(|&n| {
                s.spec
                    .ks
                    .iter()
                    .filter_map(|&k| s.at(p, m, k, n))
                    .min_by(|a, b| a.mean.total_cmp(&b.mean))
                    .map(|a| format!("N={n} k={}", a.k))
            })
            .collect();
        out.push_str(&format!(" {m}: {};", best.join(", ")));
    }
    out.pop();
    out.push('\n');
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(p: Protocol, n: usize, m: ModelKind, seed: u64, v: f64) -> Cell {
        Cell {
            protocol: p,
            demos: n,
            model: m,
            k: 3,
            seed,
            bank_name: "b".into(),
            bank_id: "f".repeat(64),
            run_id: format!("r{seed}"),
            val_mse: v,
        }
    }

    #[test]
    fn aggregates_are_mean_and_sample_sd_and_markdown_has_every_cell() {
        let cells = vec![
            cell(Protocol::Honest, 25, ModelKind::Raid, 1, 0.4),
            cell(Protocol::Honest, 25, ModelKind::Raid, 2, 0.6),
            cell(Protocol::Paper, 25, ModelKind::Raid, 1, 0.1),
        ];
        let t = aggregate(&cells);
        assert_eq!(t.len(), 2);
        let h = t.iter().find(|a| a.protocol == Protocol::Honest).unwrap();
        assert!((h.mean - 0.5).abs() < 1e-12 && (h.sd - 0.02f64.sqrt()).abs() < 1e-12);
        let spec = SweepSpec {
            dataset: "d".into(),
            encoder_id: EncoderId::from_stored("e"),
            camera: "agentview".into(),
            alignment: Alignment::Next,
            demos: vec![25],
            seeds: vec![1, 2],
            models: vec![ModelKind::Raid],
            ks: vec![3],
            protocols: vec![Protocol::Honest, Protocol::Paper],
            val_fraction: 0.2,
            split_seed: 0,
            train: TrainConfig::default(),
        };
        let s = SweepSummary {
            id: spec.id(),
            spec,
            cells,
            table: t,
        };
        let md = markdown(&s);
        assert!(md.contains("| raid | 3 | 0.500 ± 0.141 |"), "{md}");
        assert!(md.contains("PAPER"), "paper protocol is labelled");
        assert_eq!(
            md.matches("| r1 |").count() + md.matches("| r2 |").count(),
            3
        );
    }

    #[test]
    fn a_k_sweep_has_a_row_per_k_runs_direct_once_and_draws_a_k_panel() {
        let spec = SweepSpec {
            dataset: "d".into(),
            encoder_id: EncoderId::from_stored("e"),
            camera: "agentview".into(),
            alignment: Alignment::Next,
            demos: vec![10, 20],
            seeds: vec![1],
            models: vec![ModelKind::RaidSa, ModelKind::Direct],
            ks: vec![1, 5],
            protocols: vec![Protocol::Honest],
            val_fraction: 0.2,
            split_seed: 0,
            train: TrainConfig::default(),
        };
        assert_eq!(spec.ks_of(ModelKind::RaidSa), &[1, 5]);
        assert_eq!(spec.ks_of(ModelKind::Direct), &[1]);
        let mut cells = Vec::new();
        for n in [10, 20] {
            let later = if n == 20 { 0.125 } else { 0.0 };
            for (k, v) in [(1, 0.75), (5, 0.5)] {
                cells.push(Cell {
                    k,
                    ..cell(Protocol::Honest, n, ModelKind::RaidSa, 1, v + later)
                });
            }
            cells.push(Cell {
                k: 1,
                ..cell(Protocol::Honest, n, ModelKind::Direct, 1, 0.5)
            });
        }
        let s = SweepSummary {
            id: spec.id(),
            table: aggregate(&cells),
            spec,
            cells,
        };
        assert_eq!(s.reference_k(), 1);
        assert_eq!(
            s.at(Protocol::Honest, ModelKind::Direct, 5, 10)
                .unwrap()
                .mean,
            0.5
        );
        let md = markdown(&s);
        assert!(
            md.contains("| raid-sa | 1 | 0.750 ± 0.000 | 0.875 ± 0.000 |"),
            "{md}"
        );
        assert!(
            md.contains("| raid-sa | 5 | 0.500 ± 0.000 | 0.625 ± 0.000 |"),
            "{md}"
        );
        assert!(
            md.contains("| direct | – | 0.500 ± 0.000 | 0.500 ± 0.000 |"),
            "{md}"
        );
        assert!(
            md.contains("Best k (lowest mean): raid-sa: N=10 k=5, N=20 k=5\n"),
            "{md}"
        );
        assert!(
            md.contains("| honest | 20 | raid-sa | 5 | 1 | 0.6250 |"),
            "{md}"
        );
        let panels = plot_panels(&s);
        assert_eq!(panels.len(), 2);
        assert!(
            panels[1].title.contains("vs k at N=20"),
            "{}",
            panels[1].title
        );
        let k_axis: Vec<Vec<(f64, f64, f64)>> =
            panels[1].lines.iter().map(|l| l.points.clone()).collect();
        assert_eq!(k_axis[0], vec![(1.0, 0.875, 0.0), (5.0, 0.625, 0.0)]);
        assert_eq!(
            k_axis[1],
            vec![(1.0, 0.5, 0.0), (5.0, 0.5, 0.0)],
            "direct is flat"
        );
    }
}
