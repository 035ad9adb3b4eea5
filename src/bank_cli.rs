//! Flags and wiring of `raidstore bank ...`.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use raid_bank::admin::{diff, gc};
use raid_bank::query::neighbours_of;
use raid_bank::selection::parse_tasks;
use raid_bank::{build_bank, load, move_tag, resolve};
use raid_features::registry::resolve_id;
use raid_schemas::bank::Selection;
use raid_schemas::{Alignment, Protocol};
use raid_store::session::DEFAULT_CAMERA;
use raid_store::Store;

/// `raidstore bank`.
#[derive(Subcommand)]
pub enum BankCommand {
    /// Select, split and publish a new snapshot of bank NAME (then move its `latest` tag).
    Build(Box<BuildArgs>),
    /// Print the snapshot id a reference (NAME, NAME@TAG, NAME@ID-PREFIX) resolves to.
    Resolve {
        /// The reference.
        reference: String,
    },
    /// Point TAG of a bank at the snapshot REF resolves to (appends to the tag's history).
    Tag {
        /// The snapshot.
        reference: String,
        /// Tag name.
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
        /// Unpublished leftovers (payload, no manifest) younger than this many seconds
        /// are kept: they may be a build in progress.
        #[arg(long, default_value_t = 3600)]
        orphan_age: i64,
    },
    /// Show the neighbours the bank serves for one of its transitions.
    Query(QueryArgs),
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
    /// The encoder's id (names and spec files resolved), after filling in the
    /// statistics of episodes ingested before statistics existed.
    pub async fn encoder_id(&self, store: &Store) -> Result<String> {
        let id = resolve_id(store, &self.encoder, &self.camera)
            .await
            .with_context(|| format!("encoder `{}`", self.encoder))?;
        raid_stats::fill_missing(store).await?;
        Ok(id)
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
        BankCommand::Build(a) => {
            let encoder_id = a.source.encoder_id(store).await?;
            let tasks = a
                .tasks
                .as_deref()
                .map(parse_tasks)
                .transpose()
                .map_err(anyhow::Error::msg)?;
            let sel = Selection {
                dataset: a.source.dataset,
                encoder_id,
                camera: a.source.camera,
                tasks,
                demos_per_task: a.demos_per_task,
                demos: a.demos,
                val_fraction: a.source.val_fraction,
                seed: a.seed,
                alignment: a.source.alignment.as_str().to_string(),
                protocol: a.protocol,
            };
            let report = build_bank(store, &a.name, sel).await?;
            println!("{}", report.summary());
        }
        BankCommand::Resolve { reference } => println!("{}", resolve(store, &reference).await?.id),
        BankCommand::Tag { reference, tag } => {
            let r = resolve(store, &reference).await?;
            let moved = move_tag(store, &r.name, &tag, &r.id, "bank tag").await?;
            println!(
                "{}@{tag} {} {}",
                r.name,
                if moved {
                    "now points at"
                } else {
                    "already points at"
                },
                r.id
            );
        }
        BankCommand::List { name } => {
            println!(
                "{:<16} {:<14} {:<25} {:<8} {:>7} {:>7} {:>9} tags",
                "name", "id", "created_at", "protocol", "train", "val", "served"
            );
            for e in store.bank_catalog().await? {
                let m = &e.manifest;
                if name.as_ref().is_some_and(|n| *n != m.name) {
                    continue;
                }
                println!(
                    "{:<16} {:<14} {:<25} {:<8} {:>7} {:>7} {:>9} {}",
                    m.name,
                    &m.id[..12],
                    m.lineage.created_at,
                    m.protocol,
                    m.counts.train_episodes,
                    m.counts.val_episodes,
                    m.counts.served,
                    e.tags.join(",")
                );
            }
        }
        BankCommand::Show { reference, json } => {
            let r = resolve(store, &reference).await?;
            let m = store
                .bank_manifest(&r.name, &r.id)
                .await?
                .with_context(|| format!("{reference}: no manifest"))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&m)?);
                return Ok(());
            }
            println!("bank {} snapshot {} ({})", m.name, m.id, r.via);
            println!("protocol: {}", m.protocol.label());
            println!(
                "created {} by raidstore {}",
                m.lineage.created_at, m.lineage.raidstore_version
            );
            let s = &m.selection;
            println!(
                "selection: dataset {}, tasks {}, {}, val fraction {}, seed {}, alignment {}",
                s.dataset,
                s.tasks.as_ref().map_or("all".into(), |t| format!("{t:?}")),
                match (s.demos_per_task, s.demos) {
                    (Some(k), _) => format!("{k} demos per task"),
                    (None, Some(n)) => format!("{n} demos"),
                    _ => "all demos".into(),
                },
                s.val_fraction,
                s.seed,
                m.alignment
            );
            println!(
                "encoder: {} ({}), feature dim {}, key dim {}",
                m.encoder_id, s.camera, m.payload.feat_dim, m.payload.key_dim
            );
            let c = &m.counts;
            println!(
                "episodes: {} train, {} val; transitions: {} train, {} val; served: {}",
                c.train_episodes, c.val_episodes, c.train_transitions, c.val_transitions, c.served
            );
            println!(
                "payload: {} ({} bytes, sha256 {})",
                m.payload.file, m.payload.bytes, m.payload.sha256
            );
            let t: Vec<String> = m
                .lineage
                .tables
                .iter()
                .map(|(k, v)| format!("{k}@{}", v.map_or("-".into(), |v| v.to_string())))
                .collect();
            println!("read: {}", t.join(", "));
            println!(
                "action statistics from {} ({} episodes; std floored at {}):",
                m.action_stats.from, m.action_stats.episodes, m.action_stats.std_floor
            );
            for (d, n) in m.action_stats.dims.iter().enumerate() {
                println!(
                    "  dim {d}: mean {:>9.5} std {:>8.5} (used {:>8.5}) min {:>8.4} max {:>8.4}",
                    n.mean, n.std, n.std_used, n.min, n.max
                );
            }
        }
        BankCommand::Diff { a, b } => {
            let (ra, rb) = (resolve(store, &a).await?, resolve(store, &b).await?);
            let ma = store
                .bank_manifest(&ra.name, &ra.id)
                .await?
                .with_context(|| format!("{a}: no manifest"))?;
            let mb = store
                .bank_manifest(&rb.name, &rb.id)
                .await?
                .with_context(|| format!("{b}: no manifest"))?;
            println!(
                "{}@{} -> {}@{}",
                ra.name,
                &ra.id[..12],
                rb.name,
                &rb.id[..12]
            );
            print!("{}", diff(&ma, &mb));
        }
        BankCommand::Verify { reference } => {
            let r = resolve(store, &reference).await?;
            let bank = load(store, &r.name, &r.id).await?;
            println!(
                "{}@{}: ok (manifest hashes to its id; payload {} bytes, sha256 matches; {} rows)",
                r.name,
                &r.id[..12],
                bank.manifest.payload.bytes,
                bank.payload.len()
            );
        }
        BankCommand::Gc {
            dry_run,
            orphan_age,
        } => {
            let rep = gc(store, dry_run, chrono::Duration::seconds(orphan_age)).await?;
            let verb = if dry_run { "would remove" } else { "removed" };
            for (n, id) in &rep.removed {
                println!("{verb} {n}@{}", &id[..12]);
            }
            for o in &rep.orphans {
                println!("{verb} unpublished leftover {o}");
            }
            println!(
                "{verb} {} snapshot(s) and {} leftover(s), {:.1} MB; kept {} snapshot(s)",
                rep.removed.len(),
                rep.orphans.len(),
                rep.bytes as f64 / 1e6,
                rep.kept
            );
        }
        BankCommand::Query(q) => {
            let r = resolve(store, &q.reference).await?;
            let bank = load(store, &r.name, &r.id).await?;
            let hits = neighbours_of(&bank, &q.episode, q.step, q.k, q.exclude_task)?;
            if q.json {
                println!("{}", serde_json::to_string_pretty(&hits)?);
                return Ok(());
            }
            println!(
                "bank {}@{} ({}); query ({}, step {}), own episode excluded{}",
                r.name,
                &r.id[..12],
                bank.manifest.protocol,
                q.episode,
                q.step,
                if q.exclude_task {
                    ", own task excluded"
                } else {
                    ""
                }
            );
            println!(
                "{:>4} {:>8} {:<34} {:>5} {:>4} {:<5} action",
                "rank", "cosine", "episode", "step", "task", "split"
            );
            for h in &hits {
                let a: Vec<String> = h.action.iter().map(|v| format!("{v:.3}")).collect();
                println!(
                    "{:>4} {:>8.4} {:<34} {:>5} {:>4} {:<5} [{}]",
                    h.rank,
                    h.score,
                    h.episode_id,
                    h.step,
                    h.task,
                    h.split,
                    a.join(", ")
                );
            }
            if hits.len() < q.k {
                println!(
                    "({} of {} neighbours: no more rows outside the excluded ones)",
                    hits.len(),
                    q.k
                );
            }
        }
    }
    Ok(())
}
