//! `raidstore`'s commands: each parses its flags and makes one call into a stage
//! crate; no pipeline logic lives here. The commands that run libtorch are handed to
//! `raidstore-torch` (see [`crate::forward`]).

use crate::forward::{to_torch_binary, Forwarded};
use crate::process::block_on;
use crate::shard_cli::ShardArgs;
use crate::{bank_cli, cluster_cli, features_cli, service_cli};
use crate::{note, outln};
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use raid_ingest::synth::{write_dataset, SynthOptions};
use raid_ingest::{
    ingest_paths, CommitLimits, FileOutcome, IngestOptions, LiberoReader, McapReader, SourceReader,
    TopicMapping,
};
use raid_schemas::Alignment;
use raid_store::output::{query_read_only, write_batches, OutputFormat};
use raid_store::session::QueryLimits;
use raid_store::user_file::{check_output_path, UserFile};
use raid_store::{SessionOptions, Store, StoreError};
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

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
        #[command(flatten)]
        batch: CommitArgs,
    },
    /// ROS 2 MCAP logs (files or directories); one episode per file unless --split-on-gap.
    Mcap(Box<McapArgs>),
}

/// How many sources one batch of commits carries (each source stays all-or-nothing),
/// and which shard of the sources this process ingests.
#[derive(Args)]
struct CommitArgs {
    /// Commit staged sources once their staged data (step files as written, and rows) holds this many bytes (e.g. 256MiB).
    #[arg(long, default_value = "64MiB")]
    commit_bytes: raid_store::session::ByteSize,
    /// Commit staged sources once this many are staged.
    #[arg(long, default_value_t = raid_ingest::DEFAULT_COMMIT_FILES)]
    commit_files: usize,
    #[command(flatten)]
    shard: ShardArgs,
}

impl CommitArgs {
    /// The ingest options these flags ask for.
    fn options(&self, dataset: Option<String>) -> Result<IngestOptions> {
        let limits = CommitLimits {
            bytes: self.commit_bytes.0,
            files: self.commit_files,
        };
        Ok(IngestOptions {
            shard: self.shard.resolve()?,
            ..ingest_options(dataset, limits)
        })
    }
}

#[derive(Args)]
struct McapArgs {
    /// Files or directories to ingest.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    #[command(flatten)]
    batch: CommitArgs,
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
    /// How a step picks each topic's sample: `nearest` in time, either side (default),
    /// or `latest` at or before the step time (causal, for state that holds).
    #[arg(long = "match", value_name = "nearest|latest")]
    matching: Option<raid_ingest::resample::Matching>,
    /// How far a sample may be from the step time, in seconds (default: half a period
    /// with `--match nearest`, one period with `--match latest`).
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
    /// Read a truncated or damaged log (a recorder that crashed) up to its first
    /// damaged record instead of refusing it; its episodes' attrs record the salvage.
    #[arg(long)]
    salvage: bool,
    /// Most memory a log's decoded frames may take at once: a log with more is read
    /// in two passes, its frames decoded again chunk by chunk (e.g. 256MiB; 1 reads every
    /// log in two passes).
    #[arg(long, default_value = "256MiB")]
    frame_memory: raid_store::session::ByteSize,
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
            matching: self.matching,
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
    /// Write to this file instead of standard output (required for parquet); refused
    /// inside the store.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Most memory the query may hold (its operators and the collected result; also
    /// the most it may spill to disk): e.g. 512MB, 2GiB.
    #[arg(long, default_value = "4GiB")]
    memory_limit: raid_store::session::ByteSize,
    /// Longest the query may run: seconds, or e.g. 30s, 5m, 1h.
    #[arg(long, default_value = "300s", value_parser = raid_store::session::parse_duration)]
    timeout: std::time::Duration,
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
                Command::Ingest(IngestSource::Libero {
                    paths,
                    dataset,
                    batch,
                }) => {
                    let opts = batch.options(dataset)?;
                    ingest(&store, Arc::new(LiberoReader), paths, opts).await
                }
                Command::Ingest(IngestSource::Mcap(a)) => {
                    let reader = McapReader::new(a.mapping()?)?
                        .with_salvage(a.salvage)
                        .with_frame_memory(a.frame_memory.0 as usize);
                    let opts = a.batch.options(None)?;
                    ingest(&store, Arc::new(reader), a.paths, opts).await
                }
                Command::Features(a) => features_cli::features(&store, a).await,
                Command::Stats(a) => features_cli::stats(&store, a).await,
                Command::Encoders => features_cli::encoders(&store).await,
                Command::Bank(cmd) => bank_cli::bank(&store, cmd).await,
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

/// The options of an ingest command, with a progress bar.
pub fn ingest_options(dataset: Option<String>, batch: CommitLimits) -> IngestOptions {
    IngestOptions {
        dataset,
        progress: true,
        batch,
        ..Default::default()
    }
}

/// Ingests `paths` with `reader`, prints what happened, fills in statistics.
pub async fn ingest(
    store: &Store,
    reader: Arc<dyn SourceReader>,
    paths: Vec<PathBuf>,
    opts: IngestOptions,
) -> Result<()> {
    let report = ingest_paths(store, reader, &paths, &opts).await?;
    for (path, outcome) in &report.files {
        match outcome {
            FileOutcome::AlreadyIngested { sha256 } => outln!(
                "{}: already ingested (sha256 {}), nothing added",
                path.display(),
                raid_schemas::short_id(sha256)
            )?,
            FileOutcome::Failed(err) => note!("error: {err}"),
            FileOutcome::Ingested { .. } => {}
        }
    }
    outln!("{}", report.summary())?;
    // Normalisation statistics of the new episodes (a crash here is repaired by the
    // next ingest or `raidstore stats`: episodes without statistics get them then).
    let added = raid_stats::fill_missing(store).await?;
    if added > 0 {
        outln!("episode_stats: statistics of {added} new episode(s)")?;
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
    match &a.output {
        Some(path) => check_output_path(store, path)?,
        None if a.format == OutputFormat::Parquet => bail!("--format parquet needs --output FILE"),
        None => {}
    }
    let limits = QueryLimits {
        memory: Some(a.memory_limit),
        timeout: Some(a.timeout),
    };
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
    check_output_path(store, &a.out)?;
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
    outln!(
        "wrote {} synthetic files ({} demos each) to {} (dataset `{}`)",
        files.len(),
        opts.demos,
        opts.out.display(),
        raid_ingest::synth::DATASET
    )?;
    Ok(())
}
