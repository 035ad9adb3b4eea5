//! Flags and wiring of `raidstore train`, `raidstore runs ...` and `raidstore sweep`.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use raid_bank::refs::match_prefix;
use raid_bank::PrefixError;
use raid_schemas::layout::run_dir;
use raid_schemas::Protocol;
use raid_store::Store;
use raid_train::forward::{train_forward_run, ForwardConfig, FORWARD};
use raid_train::{sweep, train_run, ModelKind, SweepSpec, TrainConfig};
use raidstore::bank_cli::SourceArgs;
use raidstore::{note, outln};

/// Optimiser and schedule flags shared by `train` and `sweep`.
#[derive(Args, Clone)]
pub struct OptimArgs {
    /// Passes over the training transitions.
    #[arg(long, default_value_t = 100)]
    epochs: usize,
    /// Transitions per optimiser step.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Peak learning rate (AdamW, cosine-annealed to 0).
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// AdamW weight decay.
    #[arg(long, default_value_t = 1e-4)]
    weight_decay: f64,
    /// `cpu` or `cuda`.
    #[arg(long, default_value = "cpu")]
    device: String,
}

impl OptimArgs {
    fn config(&self, model: ModelKind, seed: u64, k: usize) -> TrainConfig {
        TrainConfig {
            model,
            seed,
            k,
            epochs: self.epochs,
            batch: self.batch,
            lr: self.lr,
            weight_decay: self.weight_decay,
            device: self.device.clone(),
            ..Default::default()
        }
    }
}

/// `raidstore train`.
#[derive(Args)]
pub struct TrainArgs {
    /// The bank: NAME (its `latest`), NAME@TAG or NAME@ID-PREFIX; the run pins the id.
    #[arg(long)]
    bank: String,
    /// `raid`, `raid-sa` (similarity-aware RAID), `direct`, `knn`, or `forward`
    /// (a latent world model f_t -> f_{t+1}).
    #[arg(long, default_value = "raid")]
    model: String,
    /// Neighbours retrieved per transition (the run and its checkpoint keep it).
    #[arg(long, default_value_t = 3)]
    k: usize,
    /// Seed of initialisation, shuffling, dropout and jitter.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    #[command(flatten)]
    optim: OptimArgs,
    /// Print the run manifest as JSON instead of the summary.
    #[arg(long)]
    json: bool,
}

/// `raidstore runs`.
#[derive(Subcommand)]
pub enum RunsCommand {
    /// List finished runs, oldest first.
    List,
    /// Print a run's manifest (ID or a unique prefix of it).
    Show {
        /// Run id or prefix.
        id: String,
    },
}

/// `raidstore sweep`.
#[derive(Args)]
pub struct SweepArgs {
    #[command(flatten)]
    source: SourceArgs,
    /// Numbers of demos (over all tasks), e.g. 25,50,100,200.
    #[arg(long, value_delimiter = ',', default_value = "25,50,100,200")]
    demos: Vec<usize>,
    /// Training seeds.
    #[arg(long, value_delimiter = ',', default_value = "42,1337,2024")]
    seeds: Vec<u64>,
    /// Models: any of raid, raid-sa, direct, knn.
    #[arg(long, value_delimiter = ',', default_value = "raid,direct,knn")]
    models: Vec<ModelKind>,
    /// Neighbours per transition to sweep, e.g. 1,3,5,10 (direct runs at the first only).
    #[arg(long, value_delimiter = ',', default_value = "3")]
    k: Vec<usize>,
    /// `honest`, `paper` or `both`.
    #[arg(long, default_value = "honest")]
    protocol: String,
    /// Seed of the honest protocol's demo shuffle.
    #[arg(long, default_value_t = 0)]
    split_seed: u64,
    #[command(flatten)]
    optim: OptimArgs,
}

/// Runs `raidstore train`.
pub async fn train(store: &Store, a: TrainArgs) -> Result<()> {
    if a.model == FORWARD {
        return train_forward(store, a).await;
    }
    let model: ModelKind = a.model.parse()?;
    let config = a.optim.config(model, a.seed, a.k);
    let report = train_run(store, &a.bank, &config, true)
        .await
        .with_context(|| format!("training {} on bank `{}`", a.model, a.bank))?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report.manifest)?)?;
    } else {
        outln!("{}", report.summary())?;
    }
    Ok(())
}

/// `raidstore train --model forward`: the latent world model for deployment.
async fn train_forward(store: &Store, a: TrainArgs) -> Result<()> {
    let config = ForwardConfig {
        epochs: a.optim.epochs,
        batch: a.optim.batch,
        lr: a.optim.lr,
        weight_decay: a.optim.weight_decay,
        seed: a.seed,
        ..Default::default()
    };
    if a.optim.device != "cpu" {
        bail!(
            "the forward model trains on the CPU only (got --device {})",
            a.optim.device
        );
    }
    let report = train_forward_run(store, &a.bank, &config)
        .await
        .with_context(|| format!("training a forward model on bank `{}`", a.bank))?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report.manifest)?)?;
    } else {
        outln!("{}", report.summary())?;
    }
    Ok(())
}

/// Runs `raidstore runs ...`.
pub async fn runs(store: &Store, cmd: RunsCommand) -> Result<()> {
    match cmd {
        RunsCommand::List => {
            outln!(
                "{:<34} {:<7} {:>3} {:<22} {:<7} {:>6} {:>7} {:>10} {:>8}",
                "run",
                "model",
                "k",
                "bank",
                "proto",
                "seed",
                "epochs",
                "val_mse",
                "wall_s"
            )?;
            for m in store.run_manifests().await? {
                outln!(
                    "{:<34} {:<7} {:>3} {:<22} {:<7} {:>6} {:>7} {:>10.4} {:>8.1}",
                    m.id,
                    m.model,
                    m.retrieval.k,
                    format!("{}@{}", m.bank.name, &m.bank.id.as_str()[..8]),
                    m.bank.protocol,
                    m.seed,
                    m.metrics.epochs,
                    m.metrics.best_val_mse,
                    m.wall_seconds
                )?;
            }
        }
        RunsCommand::Show { id } => {
            let all = store.run_manifests().await?;
            let ids: Vec<String> = all.iter().map(|m| m.id.to_string()).collect();
            let full = match match_prefix(&ids, &id) {
                Ok(full) => full,
                Err(PrefixError::NoMatch(_)) => {
                    bail!("no run `{id}` (raidstore runs list shows them)")
                }
                Err(PrefixError::Ambiguous { matches, .. }) => bail!(
                    "run prefix `{id}` matches {} runs; give more of it",
                    matches.len()
                ),
            };
            let m = all
                .iter()
                .find(|m| m.id.as_str() == full)
                .expect("matched id");
            outln!("{}", serde_json::to_string_pretty(m)?)?;
            note!("files in {}/", run_dir(m.id.as_str()));
        }
    }
    Ok(())
}

/// Runs `raidstore sweep`.
pub async fn run_sweep(store: &Store, a: SweepArgs) -> Result<()> {
    let protocols = match a.protocol.as_str() {
        "both" => vec![Protocol::Honest, Protocol::Paper],
        p => vec![p.parse::<Protocol>()?],
    };
    let encoder_id = a.source.encoder_id(store).await?;
    let spec = SweepSpec {
        dataset: a.source.dataset,
        encoder_id,
        camera: a.source.camera,
        alignment: a.source.alignment,
        demos: a.demos,
        seeds: a.seeds,
        models: a.models,
        ks: a.k,
        protocols,
        val_fraction: a.source.val_fraction,
        split_seed: a.split_seed,
        train: a.optim.config(ModelKind::Raid, 0, TrainConfig::default().k),
    };
    let report = sweep(store, &spec, true).await?;
    outln!("{}", report.markdown)?;
    outln!(
        "sweep {}: {} cells trained, {} already finished; sweep.md, sweep.json, sweep.png in {}/",
        report.summary.id,
        report.trained,
        report.resumed,
        report.dir
    )?;
    Ok(())
}
