//! `raidstore`'s commands: each parses its flags and makes one call into a stage
//! crate; no pipeline logic lives here. The commands that run libtorch are handed to
//! `raidstore-torch` (see [`crate::forward`]).

use crate::forward::{to_torch_binary, Forwarded};
use crate::limits_cli::QueryLimitArgs;
use crate::outln;
use crate::process::block_on;
use crate::{bank_cli, cluster_cli, export_cli, features_cli, ingest_cli, service_cli};
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use raid_ingest::synth::{write_dataset, SynthOptions};
use raid_schemas::Alignment;
use raid_store::output::{query_read_only, write_batches, OutputFormat};
use raid_store::user_file::{check_output_path, OutputGuard, UserFile};
use raid_store::{SessionOptions, Store, StoreError};
use std::io::Write;
use std::path::PathBuf;

/// Data pipeline and feature store for retrieval-augmented inverse dynamics.
#[derive(Parser)]
#[command(name = "raidstore", version, about)]
pub struct Cli {
    #[command(flatten)]
    store: StoreArg,
    #[command(subcommand)]
    command: Command,
}

/// The store a command works on (every command of both binaries takes it).
#[derive(Args)]
pub struct StoreArg {
    /// Store root: a local path or s3://bucket/prefix.
    #[arg(long, global = true, env = "RAIDSTORE_STORE", default_value = raid_store::location::DEFAULT_STORE)]
    pub store: String,
}

#[derive(Subcommand)]
enum Command {
    /// Ingest demonstrations into the `episodes` and `steps` tables.
    Ingest(ingest_cli::IngestArgs),
    /// Add feature columns: encode every step's frame that has no feature for the encoder yet.
    Features(features_cli::FeaturesArgs),
    /// Print normalisation statistics (computing those of new episodes first).
    Stats(features_cli::StatsArgs),
    /// List the encoders registered in the store.
    Encoders,
    /// Memory-bank snapshots: build, resolve, tag, list, show, diff, verify, gc, query.
    #[command(subcommand)]
    Bank(bank_cli::BankCommand),
    /// Write the store's episodes in another ecosystem's format: lerobot.
    #[command(subcommand)]
    Export(export_cli::ExportCommand),
    /// Train RAID, direct-MLP or kNN on a pinned bank; writes runs/<run_id>/.
    #[command(disable_help_flag = true)]
    Train(Forwarded),
    /// Finished training runs: list, show.
    #[command(disable_help_flag = true)]
    Runs(Forwarded),
    /// Validation MSE vs number of demos for several models, protocols and seeds (resumable).
    #[command(disable_help_flag = true)]
    Sweep(Forwarded),
    /// Run a read-only SQL query over the store's tables and views.
    Sql(SqlArgs),
    /// List the store's tables with their Delta version and row count.
    Tables,
    /// Write a synthetic LIBERO-layout dataset (procedurally rendered, labelled synthetic).
    Synth(SynthArgs),
    /// The real LIBERO simulator: scripted-expert demonstrations.
    #[command(disable_help_flag = true)]
    Sim(Forwarded),
    /// Closed-loop evaluation of a trained run in the real LIBERO simulator; writes runs/<eval_id>/.
    #[command(disable_help_flag = true)]
    Eval(Forwarded),
    /// GRPO fine-tuning of a RAID run in the real LIBERO simulator (bank pinned; resumable).
    #[command(disable_help_flag = true)]
    Grpo(Forwarded),
    /// One incremental pass of a pipeline file: ingest new sources, featurise new steps,
    /// fill statistics, rebuild banks whose inputs moved, move their nightly tags.
    Rebuild(service_cli::RebuildArgs),
    /// A read-only Arrow Flight SQL endpoint over the store (every table and view of
    /// `sql`), optionally rebuilding a pipeline file on a cron schedule.
    Serve(service_cli::ServeArgs),
    /// An Apache DataFusion Ballista cluster's roles, for `sql --cluster` and
    /// `serve --cluster`: one scheduler, any number of executors.
    #[command(subcommand)]
    Cluster(cluster_cli::ClusterCommand),
}

#[derive(Args)]
struct SqlArgs {
    /// A read-only SQL query (DataFusion's dialect) over the tables and views.
    query: String,
    /// Which action a transition carries: `next` (actions[t+1], correct for LIBERO) or `same` (actions[t]).
    #[arg(long, default_value = "next")]
    alignment: Alignment,
    /// Encoder whose features `transitions` carries as feat_t/feat_next: `builtin`, a name,
    /// an id or a spec file (default: the only registered encoder, if there is one).
    #[arg(long)]
    encoder: Option<String>,
    /// Camera of those features.
    #[arg(long, default_value = raid_store::session::DEFAULT_CAMERA)]
    camera: String,
    /// Output format: table, csv, json, parquet.
    #[arg(long, default_value = "table")]
    format: OutputFormat,
    /// Write to this file instead of standard output (required for parquet); refused
    /// inside the store.
    #[arg(long)]
    output: Option<PathBuf>,
    #[command(flatten)]
    limits: QueryLimitArgs,
    /// Run the query on a Ballista cluster (df://HOST:PORT: its scheduler) over the
    /// Parquet files of each table's current version; the catalogs (banks, runs, ...)
    /// are not served there.
    #[arg(long, value_name = "df://HOST:PORT")]
    cluster: Option<String>,
}

#[derive(Args)]
struct SynthArgs {
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Number of tasks (one file each).
    #[arg(long, default_value_t = 10)]
    tasks: usize,
    /// Demos per task.
    #[arg(long, default_value_t = 50)]
    demos: usize,
    /// Shortest demo in steps.
    #[arg(long, default_value_t = 40)]
    min_steps: usize,
    /// Longest demo in steps.
    #[arg(long, default_value_t = 60)]
    max_steps: usize,
    /// Frame size in pixels.
    #[arg(long, default_value_t = 128)]
    image_size: usize,
    /// Random seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Runs the command `cli` names.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth(a) => synth(&open_store(&cli.store.store)?, a),
        Command::Train(_)
        | Command::Runs(_)
        | Command::Sweep(_)
        | Command::Sim(_)
        | Command::Eval(_)
        | Command::Grpo(_) => to_torch_binary(),
        Command::Cluster(cmd) => block_on(cluster_cli::cluster(cmd)),
        command => block_on(async move {
            let store = open_store(&cli.store.store)?;
            match command {
                Command::Ingest(a) => ingest_cli::ingest(&store, a).await,
                Command::Features(a) => features_cli::features(&store, a).await,
                Command::Stats(a) => features_cli::stats(&store, a).await,
                Command::Encoders => features_cli::encoders(&store).await,
                Command::Bank(cmd) => bank_cli::bank(&store, cmd).await,
                Command::Export(cmd) => export_cli::export(&store, cmd).await,
                Command::Sql(a) => sql(&store, a).await,
                Command::Tables => tables(&store).await,
                Command::Rebuild(a) => service_cli::rebuild_cmd(&store, a).await,
                Command::Serve(a) => service_cli::serve_cmd(&store, a).await,
                _ => unreachable!("handled above"),
            }
        }),
    }
}

/// Opens the store at `url`, naming it in the error.
pub fn open_store(url: &str) -> Result<Store> {
    Store::open(url).with_context(|| format!("opening store {url}"))
}

async fn sql(store: &Store, a: SqlArgs) -> Result<()> {
    match &a.output {
        Some(path) => check_output_path(store, path)?,
        None if a.format == OutputFormat::Parquet => bail!("--format parquet needs --output FILE"),
        None => {}
    }
    let limits = a.limits.limits();
    let opts = SessionOptions {
        alignment: a.alignment,
        encoder: features_cli::session_encoder(store, a.encoder.as_deref(), &a.camera).await?,
        camera: Some(a.camera.clone()),
        catalog: true,
        ..Default::default()
    };
    let ctx = match &a.cluster {
        Some(url) => {
            raid_service::cluster::cluster_session(store, url, opts, limits)
                .await?
                .0
        }
        None => store.session_with_limits(opts, limits).await?.0,
    };
    let batches = query_read_only(&ctx, &a.query).await.map_err(|e| match e {
        StoreError::MemoryLimit { .. } => anyhow::anyhow!("{e} (--memory-limit)"),
        StoreError::Timeout(_) => anyhow::anyhow!("{e} (--timeout)"),
        e => e.into(),
    })?;
    let Some(path) = &a.output else {
        let mut out = std::io::BufWriter::new(std::io::stdout().lock());
        write_batches(&batches, a.format, &mut out)?;
        return out.flush().context("writing output");
    };
    // Written beside the target and renamed into place: never truncated in place.
    let mut file = std::io::BufWriter::new(UserFile::create(store, path)?);
    write_batches(&batches, a.format, &mut file)?;
    let file = file
        .into_inner()
        .map_err(|e| anyhow::anyhow!("writing {}: {}", path.display(), e.error()))?;
    file.commit()?;
    Ok(())
}

async fn tables(store: &Store) -> Result<()> {
    outln!("{:<14} {:>8} {:>10}", "table", "version", "rows")?;
    for t in store.table_info().await? {
        let v = t
            .version
            .map(|v| v.to_string())
            .unwrap_or_else(|| "-".into());
        outln!("{:<14} {:>8} {:>10}", t.name, v, t.rows)?;
    }
    Ok(())
}

fn synth(store: &Store, a: SynthArgs) -> Result<()> {
    let opts = SynthOptions {
        out: a.out,
        tasks: a.tasks,
        demos: a.demos,
        min_steps: a.min_steps,
        max_steps: a.max_steps,
        image_size: a.image_size,
        seed: a.seed,
        guard: OutputGuard::of(store),
    };
    let files = write_dataset(&opts)?;
    outln!(
        "wrote {} synthetic files ({} demos each) to {} (dataset `{}`)",
        files.len(),
        opts.demos,
        opts.out.display(),
        raid_ingest::synth::DATASET
    )?;
    Ok(())
}
