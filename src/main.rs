//! `raidstore`: the command line. Each subcommand parses its flags and makes one
//! call into a stage crate; no pipeline logic lives here.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use raid_ingest::synth::{write_dataset, SynthOptions};
use raid_ingest::{ingest_paths, FileOutcome, IngestOptions, LiberoReader};
use raid_schemas::Alignment;
use raid_store::output::{query_read_only, write_batches, OutputFormat};
use raid_store::{SessionOptions, Store};
use std::path::PathBuf;
use std::sync::Arc;

/// Data pipeline and feature store for retrieval-augmented inverse dynamics.
#[derive(Parser)]
#[command(name = "raidstore", version, about)]
struct Cli {
    /// Store root: a local path or s3://bucket/prefix.
    #[arg(long, global = true, env = "RAIDSTORE_STORE", default_value = raid_store::location::DEFAULT_STORE)]
    store: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Ingest demonstrations into the `episodes` and `steps` tables.
    #[command(subcommand)]
    Ingest(IngestSource),
    /// Run a read-only SQL query over the store's tables and views.
    Sql(SqlArgs),
    /// List the store's tables with their Delta version and row count.
    Tables,
    /// Write a synthetic LIBERO-layout dataset (procedurally rendered, labelled synthetic).
    Synth(SynthArgs),
}

#[derive(Subcommand)]
enum IngestSource {
    /// LIBERO / robomimic HDF5 demo files (files or directories).
    Libero {
        /// Files or directories to ingest.
        #[arg(required = true)]
        paths: Vec<PathBuf>,
        /// Dataset name (default: the LIBERO suite named by each file's bddl path).
        #[arg(long)]
        dataset: Option<String>,
    },
}

#[derive(Args)]
struct SqlArgs {
    /// The query.
    query: String,
    /// Which action a transition carries: `next` (actions[t+1], correct for LIBERO) or `same` (actions[t]).
    #[arg(long, default_value = "next")]
    alignment: Alignment,
    /// Output format: table, csv, json, parquet.
    #[arg(long, default_value = "table")]
    format: OutputFormat,
    /// Write to this file instead of standard output (required for parquet).
    #[arg(long)]
    output: Option<PathBuf>,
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

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("RAIDSTORE_LOG")
                .unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    rt.block_on(async move {
        match cli.command {
            Command::Synth(a) => synth(a),
            command => {
                let store = Store::open(&cli.store)
                    .with_context(|| format!("opening store {}", cli.store))?;
                match command {
                    Command::Ingest(IngestSource::Libero { paths, dataset }) => {
                        ingest(&store, paths, dataset).await
                    }
                    Command::Sql(a) => sql(&store, a).await,
                    Command::Tables => tables(&store).await,
                    Command::Synth(_) => unreachable!("handled above"),
                }
            }
        }
    })
}

async fn ingest(store: &Store, paths: Vec<PathBuf>, dataset: Option<String>) -> Result<()> {
    let opts = IngestOptions {
        dataset,
        progress: true,
    };
    let report = ingest_paths(store, Arc::new(LiberoReader), &paths, &opts).await?;
    for (path, outcome) in &report.files {
        match outcome {
            FileOutcome::AlreadyIngested { sha256 } => {
                println!(
                    "{}: already ingested (sha256 {}), nothing added",
                    path.display(),
                    &sha256[..12]
                )
            }
            FileOutcome::Failed(err) => eprintln!("error: {err}"),
            FileOutcome::Ingested { .. } => {}
        }
    }
    println!("{}", report.summary());
    if report.failed() > 0 {
        bail!(
            "{} of {} files failed; nothing of them was written",
            report.failed(),
            report.files.len()
        );
    }
    Ok(())
}

async fn sql(store: &Store, a: SqlArgs) -> Result<()> {
    let ctx = store
        .session(SessionOptions {
            alignment: a.alignment,
        })
        .await?;
    let batches = query_read_only(&ctx, &a.query).await?;
    match &a.output {
        Some(path) => {
            let mut f = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            write_batches(&batches, a.format, &mut f)?;
        }
        None if a.format == OutputFormat::Parquet => bail!("--format parquet needs --output FILE"),
        None => write_batches(&batches, a.format, &mut std::io::stdout().lock())?,
    }
    Ok(())
}

async fn tables(store: &Store) -> Result<()> {
    println!("{:<12} {:>8} {:>10}", "table", "version", "rows");
    for t in store.table_info().await? {
        let v = t
            .version
            .map(|v| v.to_string())
            .unwrap_or_else(|| "-".into());
        println!("{:<12} {:>8} {:>10}", t.name, v, t.rows);
    }
    Ok(())
}

fn synth(a: SynthArgs) -> Result<()> {
    let opts = SynthOptions {
        out: a.out,
        tasks: a.tasks,
        demos: a.demos,
        min_steps: a.min_steps,
        max_steps: a.max_steps,
        image_size: a.image_size,
        seed: a.seed,
    };
    let files = write_dataset(&opts).map_err(anyhow::Error::msg)?;
    println!(
        "wrote {} synthetic files ({} demos each) to {} (dataset `{}`)",
        files.len(),
        opts.demos,
        opts.out.display(),
        raid_ingest::synth::DATASET
    );
    Ok(())
}
