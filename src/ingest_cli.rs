//! `raidstore ingest FORMAT PATH...`: the format is looked up in ingest's registry
//! (`raid_ingest::registry`), which says which settings it takes; the flags below
//! are parsed into those settings and handed to one library call.

use crate::shard_cli::ShardArgs;
use crate::{note, outln};
use anyhow::{bail, Context, Result};
use clap::builder::{PossibleValue, PossibleValuesParser};
use clap::Args;
use raid_ingest::registry::{self, Mapping, MappingKind, ReaderSettings};
use raid_ingest::resample::Matching;
use raid_ingest::{CommitLimits, FileOutcome, IngestOptions, IngestReport, TopicMapping};
use raid_store::session::ByteSize;
use raid_store::Store;
use std::collections::HashMap;
use std::path::PathBuf;

/// `raidstore ingest`.
#[derive(Args)]
pub struct IngestArgs {
    /// The source format (its registry entry says which settings below it takes).
    #[arg(value_parser = formats())]
    format: String,
    /// Files or directories to ingest.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    /// Dataset name (default: what each file says: the LIBERO suite of its bddl path,
    /// `mcap` for a log).
    #[arg(long, value_parser = crate::flags::name)]
    dataset: Option<String>,
    #[command(flatten)]
    batch: CommitArgs,
    #[command(flatten)]
    mapping: MappingArgs,
    /// Read a truncated or damaged file (a recorder that crashed) up to its first
    /// damaged record instead of refusing it; its episodes' attrs record the salvage.
    #[arg(long)]
    salvage: bool,
    /// Let a source whose content changed since it was ingested from the same path
    /// replace the old version (its episodes, steps, features and statistics are
    /// removed as the new ones land). Without it a changed source is refused: added
    /// beside the old one, each episode would be in the store twice.
    #[arg(long)]
    replace: bool,
    /// Most memory a file's decoded frames may take at once: a log with more is read
    /// in two passes, its frames decoded again chunk by chunk (e.g. 256MiB, the
    /// default; 1 reads every log in two passes).
    #[arg(long)]
    frame_memory: Option<ByteSize>,
}

/// The registry's formats, each with its one-line description, for `--help`.
fn formats() -> PossibleValuesParser {
    PossibleValuesParser::new(
        registry::FORMATS
            .iter()
            .map(|f| PossibleValue::new(f.name).help(f.about)),
    )
}

/// How many sources one batch of commits carries (each source stays all-or-nothing),
/// and which shard of the sources this process ingests.
#[derive(Args)]
struct CommitArgs {
    /// Commit staged sources once their staged data (step files as written, and rows) holds this many bytes (e.g. 256MiB).
    #[arg(long, default_value = "64MiB")]
    commit_bytes: ByteSize,
    /// Commit staged sources once this many are staged.
    #[arg(long, default_value_t = raid_ingest::DEFAULT_COMMIT_FILES)]
    commit_files: usize,
    #[command(flatten)]
    shard: ShardArgs,
}

/// The mapping of a format that takes one: for `mcap` a TOML file and topic flags
/// that override it, for `lerobot` a TOML file of which features fill which columns.
#[derive(Args)]
#[command(next_help_heading = "Mapping (formats that take one: mcap's topics, lerobot's features)")]
struct MappingArgs {
    /// TOML mapping file (mcap: the topic settings below, which flags override;
    /// lerobot: agentview, eye_in_hand, action, state, state_slices, image_convention,
    /// tolerance_s; default the Hub's LIBERO layout).
    #[arg(long = "mapping")]
    file: Option<PathBuf>,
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
    matching: Option<Matching>,
    /// How far a sample may be from the step time, in seconds (default: half a period
    /// with `--match nearest`, one period with `--match latest`).
    #[arg(long)]
    tolerance: Option<f64>,
    /// Split into episodes where the action stream pauses longer than this (seconds).
    #[arg(long)]
    split_on_gap: Option<f64>,
    /// Task name (default: the file stem).
    #[arg(long)]
    task_name: Option<String>,
    /// Language instruction.
    #[arg(long)]
    language: Option<String>,
}

impl MappingArgs {
    /// The first mapping flag given, as typed.
    fn first_given(&self) -> Option<&'static str> {
        match self.file {
            Some(_) => Some("--mapping"),
            None => self.first_topic_flag(),
        }
    }

    /// The first topic flag given (a mapping flag other than `--mapping`), as typed.
    fn first_topic_flag(&self) -> Option<&'static str> {
        [
            (self.image_topic.is_some(), "--image-topic"),
            (self.wrist_image_topic.is_some(), "--wrist-image-topic"),
            (self.action_topic.is_some(), "--action-topic"),
            (self.joint_topic.is_some(), "--joint-topic"),
            (self.gripper_topic.is_some(), "--gripper-topic"),
            (self.rate.is_some(), "--rate"),
            (self.matching.is_some(), "--match"),
            (self.tolerance.is_some(), "--tolerance"),
            (self.split_on_gap.is_some(), "--split-on-gap"),
            (self.task_name.is_some(), "--task-name"),
            (self.language.is_some(), "--language"),
        ]
        .into_iter()
        .find_map(|(given, flag)| given.then_some(flag))
    }

    /// The mapping file overlaid with the flags (and `dataset`, which a mapping
    /// records too).
    fn mapping(&self, dataset: Option<String>) -> Result<TopicMapping> {
        let base = match &self.file {
            Some(p) => TopicMapping::from_toml_file(p)?,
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
            dataset,
            task_name: self.task_name.clone(),
            language: self.language.clone(),
        }))
    }
}

impl IngestArgs {
    /// The reader settings the flags give, checked against what the format takes.
    fn settings(&self, format: &'static registry::SourceFormat) -> Result<ReaderSettings> {
        let mapping = match format.mapping {
            MappingKind::Topics => {
                Some(Mapping::Topics(self.mapping.mapping(self.dataset.clone())?))
            }
            MappingKind::Features => {
                if let Some(flag) = self.mapping.first_topic_flag() {
                    bail!(
                        "{flag}: the {} format takes a feature mapping file (--mapping), not topic flags",
                        format.name
                    );
                }
                let file = self.mapping.file.as_ref();
                file.map(|p| format.read_mapping(p)).transpose()?
            }
            MappingKind::None => match self.mapping.first_given() {
                Some(flag) => bail!("{flag}: the {} format takes no topic mapping", format.name),
                None => None,
            },
        };
        let settings = ReaderSettings {
            mapping,
            salvage: self.salvage,
            frame_memory: self.frame_memory.map(|b| b.0 as usize),
        };
        format.check(&settings.given()).map_err(flag_error)?;
        Ok(settings)
    }

    /// The ingest options these flags ask for.
    fn options(&self) -> Result<IngestOptions> {
        Ok(IngestOptions {
            dataset: self.dataset.clone(),
            progress: true,
            batch: CommitLimits {
                bytes: self.batch.commit_bytes.0,
                files: self.batch.commit_files,
            },
            shard: self.batch.shard.resolve()?,
            replace: self.replace,
            ..IngestOptions::default()
        })
    }
}

/// A registry error about a setting, told by the flag that gave it
/// (`--salvage: only an mcap source can be salvaged`).
fn flag_error(e: registry::RegistryError) -> anyhow::Error {
    match e.setting() {
        Some(s) => anyhow::anyhow!(
            "--{}",
            e.to_string()
                .replacen(s.name(), &s.name().replace('_', "-"), 1)
        ),
        None => anyhow::Error::new(e),
    }
}

/// Ingests the paths `a` names, prints what happened to each file, and gives the
/// new episodes their statistics.
pub async fn ingest(store: &Store, a: IngestArgs) -> Result<()> {
    let format = registry::format(&a.format)?;
    let reader = format
        .reader(a.settings(format)?)
        .with_context(|| format!("ingest {}", format.name))?;
    let done =
        raid_service::workflows::ingest_with_stats(store, reader, &a.paths, &a.options()?).await?;
    // Notes only: a store that cannot say where a known source is fails nothing.
    let notes = stored_notes(store, &done.report, &a)
        .await
        .unwrap_or_else(|e| {
            tracing::debug!("where the known sources are: {e}");
            HashMap::new()
        });
    print_ingested(&done.report, done.stats_added, &notes)
}

/// For each source already in the store (by sha256), where it is: its dataset,
/// the mapping it was read with, and when `--dataset` or `--mapping` asked for
/// another reading, why none is added.
async fn stored_notes(
    store: &Store,
    report: &IngestReport,
    a: &IngestArgs,
) -> Result<HashMap<String, String>> {
    let known: Vec<String> = report
        .files
        .iter()
        .filter_map(|(_, o)| match o {
            FileOutcome::AlreadyIngested { sha256 } => Some(sha256.clone()),
            _ => None,
        })
        .collect();
    let stored = raid_ingest::stored_as(store, &known).await?;
    let why = "; a source is in a store once, under the dataset and mapping it was first read with (its episode ids come from its content): to read it under another, ingest it into another --store";
    Ok(stored
        .into_iter()
        .map(|(sha, s)| {
            let mapping = match &s.mapping {
                Some(m) => format!(", read with the mapping {m}"),
                None => String::new(),
            };
            let other_dataset = a.dataset.as_ref().is_some_and(|d| *d != s.dataset);
            let asked_other = other_dataset || a.mapping.file.is_some();
            let why = if asked_other { why } else { "" };
            (sha, format!(" as dataset `{}`{mapping}{why}", s.dataset))
        })
        .collect())
}

/// Prints what an ingest did (each file already in the store, with `notes` on
/// where by its sha256, or failed, then the summary and the statistics filled)
/// and fails when a file failed.
pub fn print_ingested(
    report: &IngestReport,
    stats_added: usize,
    notes: &HashMap<String, String>,
) -> Result<()> {
    for (path, outcome) in &report.files {
        match outcome {
            FileOutcome::AlreadyIngested { sha256 } => outln!(
                "{}: already ingested (sha256 {}){}, nothing added",
                path.display(),
                raid_schemas::short_id(sha256),
                notes.get(sha256).map_or("", String::as_str)
            )?,
            FileOutcome::Failed(err) => note!("error: {err}"),
            FileOutcome::Ingested { .. } => {}
        }
    }
    outln!("{}", report.summary())?;
    if stats_added > 0 {
        outln!("episode_stats: statistics of {stats_added} new episode(s)")?;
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
