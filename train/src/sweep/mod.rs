//! `raidstore sweep`: validation MSE vs number of demos and neighbours k, for
//! each model and protocol over several seeds. One bank per (protocol, N) is
//! built or reused by id; every (protocol, N, model, k, seed) cell is one run
//! (`direct` reads no neighbours, so it runs at the first k only). Finished
//! cells are recorded in `sweeps/<sweep_id>/cells/`, so a rerun trains only
//! what is missing. The summary is `sweep.json`, `sweep.md` and `sweep.png`.
//!
//! The spec, the cells and their aggregates are in [`spec`]; `sweep.md` and
//! `sweep.png` are drawn by [`report`].

mod report;
mod spec;

use crate::config::{ModelKind, TrainConfig};
use crate::error::TrainError;
use crate::run::train_run;
use raid_bank::build_bank;
use raid_schemas::bank::Selection;
use raid_schemas::layout::SWEEPS_DIR;
use raid_schemas::Protocol;
use raid_store::Store;
use report::write_summary;
use std::io::Write;

pub use report::markdown;
pub use spec::{aggregate, bank_name, Aggregate, Cell, SweepSpec, SweepSummary};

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

/// The name of a cell's record under `cells/`, e.g. `honest-n25-raid-k3-s1`.
fn cell_key(p: Protocol, n: usize, m: ModelKind, k: usize, seed: u64) -> String {
    format!("{p}-n{n}-{m}-k{k}-s{seed}")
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
