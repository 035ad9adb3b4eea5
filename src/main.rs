//! `raidstore`: the command line. Each subcommand parses its flags and makes one
//! call into a stage crate; no pipeline logic lives here.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use raid_ingest::synth::{write_dataset, SynthOptions};
use raid_ingest::{
    ingest_paths, FileOutcome, IngestOptions, LiberoReader, McapReader, SourceReader, TopicMapping,
};
use raid_schemas::Alignment;
use raid_store::output::{query_read_only, write_batches, OutputFormat};
use raid_store::{SessionOptions, Store};
use std::path::PathBuf;
use std::sync::Arc;

mod bank_cli;
mod features_cli;
mod train_cli;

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
    /// Add feature columns: encode every step's frame that has no feature for the encoder yet.
    Features(features_cli::FeaturesArgs),
    /// Print normalisation statistics (computing those of new episodes first).
    Stats(features_cli::StatsArgs),
    /// List the encoders registered in the store.
    Encoders,
    /// Memory-bank snapshots: build, resolve, tag, list, show, diff, verify, gc, query.
    #[command(subcommand)]
    Bank(bank_cli::BankCommand),
    /// Train RAID, direct-MLP or kNN on a pinned bank; writes runs/<run_id>/.
    Train(Box<train_cli::TrainArgs>),
    /// Finished training runs: list, show.
    #[command(subcommand)]
    Runs(train_cli::RunsCommand),
    /// Validation MSE vs number of demos for several models, protocols and seeds (resumable).
    Sweep(Box<train_cli::SweepArgs>),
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
    /// ROS 2 MCAP logs (files or directories); one episode per file unless --split-on-gap.
    Mcap(Box<McapArgs>),
}

#[derive(Args)]
struct McapArgs {
    /// Files or directories to ingest.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    /// TOML file with the same settings (flags override it).
    #[arg(long)]
    mapping: Option<PathBuf>,
    /// Third-person camera topic (sensor_msgs/Image or CompressedImage); its stamps are the clock.
    #[arg(long)]
    image_topic: Option<String>,
    /// Wrist camera topic.
    #[arg(long)]
    wrist_image_topic: Option<String>,
    /// Action topic: 7-D Float32/64MultiArray, or Twist(Stamped) with --gripper-topic.
    #[arg(long)]
    action_topic: Option<String>,
    /// Joint state topic.
    #[arg(long)]
    joint_topic: Option<String>,
    /// Gripper topic (first value is the 7th action dim for Twist actions).
    #[arg(long)]
    gripper_topic: Option<String>,
    /// Resample at a fixed rate (Hz) instead of the image clock.
    #[arg(long)]
    rate: Option<f64>,
    /// Oldest a sample may be at a step, in seconds (default: one period).
    #[arg(long)]
    tolerance: Option<f64>,
    /// Split into episodes where the action stream pauses longer than this (seconds).
    #[arg(long)]
    split_on_gap: Option<f64>,
    /// Dataset name (default `mcap`).
    #[arg(long)]
    dataset: Option<String>,
    /// Task name (default: the file stem).
    #[arg(long)]
    task_name: Option<String>,
    /// Language instruction.
    #[arg(long)]
    language: Option<String>,
}

impl McapArgs {
    fn mapping(&self) -> Result<TopicMapping> {
        let base = match &self.mapping {
            Some(p) => TopicMapping::from_toml_file(p).map_err(anyhow::Error::msg)?,
            None => TopicMapping::default(),
        };
        Ok(base.overlay(TopicMapping {
            image_topic: self.image_topic.clone(),
            wrist_image_topic: self.wrist_image_topic.clone(),
            action_topic: self.action_topic.clone(),
            joint_topic: self.joint_topic.clone(),
            gripper_topic: self.gripper_topic.clone(),
            rate: self.rate,
            tolerance: self.tolerance,
            split_on_gap: self.split_on_gap,
            dataset: self.dataset.clone(),
            task_name: self.task_name.clone(),
            language: self.language.clone(),
        }))
    }
}

#[derive(Args)]
struct SqlArgs {
    /// The query.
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
                        ingest(&store, Arc::new(LiberoReader), paths, dataset).await
                    }
                    Command::Ingest(IngestSource::Mcap(a)) => {
                        let reader = McapReader::new(a.mapping()?).map_err(anyhow::Error::msg)?;
                        ingest(&store, Arc::new(reader), a.paths, None).await
                    }
                    Command::Features(a) => features_cli::features(&store, a).await,
                    Command::Stats(a) => features_cli::stats(&store, a).await,
                    Command::Encoders => features_cli::encoders(&store).await,
                    Command::Bank(cmd) => bank_cli::bank(&store, cmd).await,
                    Command::Train(a) => train_cli::train(&store, *a).await,
                    Command::Runs(cmd) => train_cli::runs(&store, cmd).await,
                    Command::Sweep(a) => train_cli::run_sweep(&store, *a).await,
                    Command::Sql(a) => sql(&store, a).await,
                    Command::Tables => tables(&store).await,
                    Command::Synth(_) => unreachable!("handled above"),
                }
            }
        }
    })
}

async fn ingest(
    store: &Store,
    reader: Arc<dyn SourceReader>,
    paths: Vec<PathBuf>,
    dataset: Option<String>,
) -> Result<()> {
    let opts = IngestOptions {
        dataset,
        progress: true,
    };
    let report = ingest_paths(store, reader, &paths, &opts).await?;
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
    // Normalisation statistics of the new episodes (a crash here is repaired by the
    // next ingest or `raidstore stats`: episodes without statistics get them then).
    let added = raid_stats::fill_missing(store).await?;
    if added > 0 {
        println!("episode_stats: statistics of {added} new episode(s)");
    }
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
            encoder: features_cli::session_encoder(store, a.encoder.as_deref(), &a.camera).await?,
            camera: Some(a.camera.clone()),
            catalog: true,
            ..Default::default()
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
    println!("{:<14} {:>8} {:>10}", "table", "version", "rows");
    for t in store.table_info().await? {
        let v = t
            .version
            .map(|v| v.to_string())
            .unwrap_or_else(|| "-".into());
        println!("{:<14} {:>8} {:>10}", t.name, v, t.rows);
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
