//! Flags and wiring of `raidstore bank ...`.

use crate::{note, out, outln};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use raid_bank::admin;
use raid_bank::query::neighbours_of;
use raid_bank::selection::parse_tasks;
use raid_bank::{build_bank, describe, load, move_tag, Resolved};
use raid_features::registry::resolve_id;
use raid_schemas::bank::Selection;
use raid_schemas::{short_id, Alignment, BankManifest, EncoderId, Protocol};
use raid_store::session::DEFAULT_CAMERA;
use raid_store::Store;

/// `raidstore bank`.
#[derive(Subcommand)]
pub enum BankCommand {
    /// Select, split and publish a new snapshot of bank NAME (then move its `latest` tag).
    Build(Box<BuildArgs>),
    /// Print the snapshot id a reference (NAME, NAME@TAG, NAME@ID-PREFIX) resolves to.
    Resolve {
        /// NAME, NAME@TAG or NAME@ID-PREFIX.
        reference: String,
    },
    /// Point TAG of a bank at the snapshot REF resolves to (appends to the tag's history).
    Tag {
        /// The snapshot.
        reference: String,
        /// The tag to point at the snapshot (moved if it exists).
        tag: String,
    },
    /// List snapshots (of one bank, or all).
    List {
        /// Bank name.
        name: Option<String>,
    },
    /// Summarise a snapshot's manifest.
    Show {
        /// The snapshot.
        reference: String,
        /// Print the whole manifest as JSON.
        #[arg(long)]
        json: bool,
    },
    /// What changed between two snapshots: episodes added/removed, statistics.
    Diff {
        /// Older snapshot.
        a: String,
        /// Newer snapshot.
        b: String,
    },
    /// Recompute a snapshot's hashes (payload and manifest).
    Verify {
        /// The snapshot.
        reference: String,
    },
    /// Remove snapshots no tag history and no run references.
    Gc {
        /// Only list what would be removed.
        #[arg(long)]
        dry_run: bool,
        /// Unpublished leftovers (payload, no manifest), and untagged snapshots published,
        /// younger than this many seconds are kept: they may be a build in progress.
        #[arg(long, default_value_t = 3600)]
        orphan_age: i64,
    },
    /// Show the neighbours the bank serves for one of its transitions.
    Query(QueryArgs),
    /// Write a snapshot's whole payload (split, keys and normalised actions
    /// included) as one Arrow IPC file, for tools outside raidstore (pyarrow).
    Export {
        /// The snapshot.
        reference: String,
        /// The file to write.
        #[arg(long)]
        out: std::path::PathBuf,
    },
}

/// What a bank selects from, shared by `bank build` and `sweep`.
#[derive(Args)]
pub struct SourceArgs {
    /// Dataset to select from.
    #[arg(long)]
    pub dataset: String,
    /// Encoder of the keys: `builtin`, a registered name or id, or a spec file.
    #[arg(long, default_value = "builtin")]
    pub encoder: String,
    /// Camera of the features.
    #[arg(long, default_value = DEFAULT_CAMERA)]
    pub camera: String,
    /// Fraction of each task's episodes held out for validation.
    #[arg(long, default_value_t = 0.2)]
    pub val_fraction: f64,
    /// Which action a transition carries.
    #[arg(long, default_value = "next")]
    pub alignment: Alignment,
}

impl SourceArgs {
    /// The encoder's id (names and spec files resolved).
    pub async fn encoder_id(&self, store: &Store) -> Result<EncoderId> {
        let id = resolve_id(store, &self.encoder, &self.camera)
            .await
            .with_context(|| format!("encoder `{}`", self.encoder))?;
        Ok(EncoderId::from_stored(&id))
    }
}

/// `raidstore bank build`.
#[derive(Args)]
pub struct BuildArgs {
    /// Bank name.
    name: String,
    #[command(flatten)]
    source: SourceArgs,
    /// Tasks, e.g. `0-9` or `0,2,5-7` (default: all).
    #[arg(long)]
    tasks: Option<String>,
    /// Episodes per task.
    #[arg(long, conflicts_with = "demos")]
    demos_per_task: Option<usize>,
    /// Episodes in all, spread evenly over the tasks (the reference's "N demos").
    #[arg(long)]
    demos: Option<usize>,
    /// Seed of the selection order.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// `honest` (default) or `paper` (the RAID reference's leaky protocol, labelled).
    #[arg(long, default_value = "honest")]
    protocol: Protocol,
}

/// `raidstore bank query`.
#[derive(Args)]
pub struct QueryArgs {
    /// The snapshot.
    reference: String,
    /// Episode of the query transition.
    #[arg(long)]
    episode: String,
    /// Step t of the query transition.
    #[arg(long)]
    step: i64,
    /// Neighbours.
    #[arg(long, default_value_t = 3)]
    k: usize,
    /// Also exclude the query's task.
    #[arg(long)]
    exclude_task: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `raidstore bank ...`.
pub async fn bank(store: &Store, cmd: BankCommand) -> Result<()> {
    match cmd {
        BankCommand::Build(a) => build(store, *a).await,
        BankCommand::Resolve { reference } => resolve(store, &reference).await,
        BankCommand::Tag { reference, tag: t } => tag(store, &reference, &t).await,
        BankCommand::List { name } => list(store, name.as_deref()).await,
        BankCommand::Show { reference, json } => show(store, &reference, json).await,
        BankCommand::Diff { a, b } => diff(store, &a, &b).await,
        BankCommand::Verify { reference } => verify(store, &reference).await,
        BankCommand::Gc {
            dry_run,
            orphan_age,
        } => gc(store, dry_run, orphan_age).await,
        BankCommand::Query(q) => query(store, &q).await,
        BankCommand::Export { reference, out } => export(store, &reference, &out).await,
    }
}

/// `bank build`.
async fn build(store: &Store, a: BuildArgs) -> Result<()> {
    let encoder_id = a.source.encoder_id(store).await?;
    let tasks = a.tasks.as_deref().map(parse_tasks).transpose()?;
    let sel = Selection {
        dataset: a.source.dataset,
        encoder_id,
        camera: a.source.camera,
        tasks,
        demos_per_task: a.demos_per_task,
        demos: a.demos,
        val_fraction: a.source.val_fraction,
        seed: a.seed,
        alignment: a.source.alignment,
        protocol: a.protocol,
    };
    let report = build_bank(store, &a.name, sel).await?;
    if report.stats_added > 0 {
        note!("computed statistics of {} episode(s)", report.stats_added);
    }
    outln!("{}", report.summary())?;
    Ok(())
}

/// `bank resolve`.
async fn resolve(store: &Store, reference: &str) -> Result<()> {
    outln!("{}", raid_bank::resolve(store, reference).await?.id)?;
    Ok(())
}

/// `bank tag`.
async fn tag(store: &Store, reference: &str, tag: &str) -> Result<()> {
    let r = raid_bank::resolve(store, reference).await?;
    let moved = move_tag(store, &r.name, tag, &r.id, "bank tag").await?;
    outln!(
        "{}@{tag} {} {}",
        r.name,
        if moved {
            "now points at"
        } else {
            "already points at"
        },
        r.id
    )?;
    Ok(())
}

/// `bank list`.
async fn list(store: &Store, name: Option<&str>) -> Result<()> {
    outln!(
        "{:<16} {:<14} {:<25} {:<8} {:>7} {:>7} {:>9} tags",
        "name",
        "id",
        "created_at",
        "protocol",
        "train",
        "val",
        "served"
    )?;
    for e in store.bank_catalog().await? {
        let m = &e.manifest;
        if name.is_some_and(|n| n != m.name) {
            continue;
        }
        outln!(
            "{:<16} {:<14} {:<25} {:<8} {:>7} {:>7} {:>9} {}",
            m.name,
            short_id(m.id.as_str()),
            m.lineage.created_at,
            m.protocol,
            m.counts.train_episodes,
            m.counts.val_episodes,
            m.counts.served,
            e.tags.join(",")
        )?;
    }
    Ok(())
}

/// The manifest of the snapshot `r` (`reference`, as given) resolved to.
async fn manifest_of(store: &Store, r: &Resolved, reference: &str) -> Result<BankManifest> {
    store
        .bank_manifest(&r.name, &r.id)
        .await?
        .with_context(|| format!("{reference}: no manifest"))
}

/// `bank show`.
async fn show(store: &Store, reference: &str, json: bool) -> Result<()> {
    let r = raid_bank::resolve(store, reference).await?;
    let m = manifest_of(store, &r, reference).await?;
    if json {
        outln!("{}", serde_json::to_string_pretty(&m)?)?;
    } else {
        out!("{}", describe(&m, &r.via))?;
    }
    Ok(())
}

/// `bank diff`.
async fn diff(store: &Store, a: &str, b: &str) -> Result<()> {
    let (ra, rb) = (
        raid_bank::resolve(store, a).await?,
        raid_bank::resolve(store, b).await?,
    );
    let ma = manifest_of(store, &ra, a).await?;
    let mb = manifest_of(store, &rb, b).await?;
    outln!(
        "{}@{} -> {}@{}",
        ra.name,
        short_id(&ra.id),
        rb.name,
        short_id(&rb.id)
    )?;
    out!("{}", admin::diff(&ma, &mb))?;
    Ok(())
}

/// `bank verify`.
async fn verify(store: &Store, reference: &str) -> Result<()> {
    let r = raid_bank::resolve(store, reference).await?;
    let bank = load(store, &r.name, &r.id).await?;
    outln!(
        "{}@{}: ok (manifest hashes to its id; payload {} bytes in {} segment(s), sha256 matches; {} rows)",
        r.name,
        short_id(&r.id),
        bank.manifest.payload.bytes,
        bank.manifest.payload.segments.len().max(1),
        bank.payload.len()
    )?;
    Ok(())
}

/// `bank export`: the verified payload as one Arrow IPC file, written whole or not at all.
async fn export(store: &Store, reference: &str, out: &std::path::Path) -> Result<()> {
    let r = raid_bank::resolve(store, reference).await?;
    let bank = load(store, &r.name, &r.id).await?;
    let bytes = bank.payload.to_ipc()?;
    raid_store::user_file::write_user_file(store, out, &bytes)?;
    outln!(
        "{}@{}: {} rows, {:.1} MB -> {}",
        r.name,
        short_id(&r.id),
        bank.payload.len(),
        bytes.len() as f64 / 1e6,
        out.display()
    )?;
    Ok(())
}

/// `bank gc`.
async fn gc(store: &Store, dry_run: bool, orphan_age: i64) -> Result<()> {
    let Some(age) =
        chrono::Duration::try_seconds(orphan_age).filter(|a| *a >= chrono::Duration::zero())
    else {
        bail!(
            "--orphan-age {orphan_age}: expected 0 to {} seconds",
            chrono::Duration::MAX.num_seconds()
        );
    };
    let rep = admin::gc(store, dry_run, age).await?;
    let verb = if dry_run { "would remove" } else { "removed" };
    for (n, id) in &rep.removed {
        outln!("{verb} {n}@{}", short_id(id))?;
    }
    for o in &rep.orphans {
        outln!("{verb} unpublished leftover {o}")?;
    }
    for o in &rep.segments {
        outln!("{verb} unlisted segment {o}")?;
    }
    outln!(
        "{verb} {} snapshot(s), {} leftover(s) and {} segment(s), {:.1} MB; kept {} snapshot(s)",
        rep.removed.len(),
        rep.orphans.len(),
        rep.segments.len(),
        rep.bytes as f64 / 1e6,
        rep.kept
    )?;
    Ok(())
}

/// `bank query`.
async fn query(store: &Store, q: &QueryArgs) -> Result<()> {
    let r = raid_bank::resolve(store, &q.reference).await?;
    let bank = load(store, &r.name, &r.id).await?;
    let hits = neighbours_of(&bank, &q.episode, q.step, q.k, q.exclude_task)?;
    if q.json {
        outln!("{}", serde_json::to_string_pretty(&hits)?)?;
        return Ok(());
    }
    outln!(
        "bank {}@{} ({}); query ({}, step {}), own episode excluded{}",
        r.name,
        short_id(&r.id),
        bank.manifest.protocol,
        q.episode,
        q.step,
        if q.exclude_task {
            ", own task excluded"
        } else {
            ""
        }
    )?;
    outln!(
        "{:>4} {:>8} {:<34} {:>5} {:>4} {:<5} action",
        "rank",
        "cosine",
        "episode",
        "step",
        "task",
        "split"
    )?;
    for h in &hits {
        let a: Vec<String> = h.action.iter().map(|v| format!("{v:.3}")).collect();
        outln!(
            "{:>4} {:>8.4} {:<34} {:>5} {:>4} {:<5} [{}]",
            h.rank,
            h.score,
            h.episode_id,
            h.step,
            h.task,
            h.split,
            a.join(", ")
        )?;
    }
    if hits.len() < q.k {
        outln!(
            "({} of {} neighbours: no more rows outside the excluded ones)",
            hits.len(),
            q.k
        )?;
    }
    Ok(())
}
