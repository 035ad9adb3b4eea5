//! Flags and wiring of `raidstore sim collect` and `raidstore eval`.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use raid_sim::collect::{shard_tasks, CollectOptions, DEFAULT_STEP_LIMIT};
use raid_sim::eval::{evaluate, EvalOptions};
use raid_sim::grpo::{GrpoConfig, GrpoOptions};
use raid_sim::indices::parse_indices;
use raid_sim::ingest::{collect_demos, record_evaluation, Ingested};
use raid_sim::install::python;
use raid_sim::pool::default_workers;
use raid_sim::render::{RenderChoice, RenderMode};
use raid_sim::rollout::max_steps;
use raid_sim::world::WorldModel;
use raid_sim::Timeouts;
use raid_store::Store;
use raidstore::shard_cli::ShardArgs;
use raidstore::{note, outln};
use std::path::PathBuf;

/// Dataset of scripted-expert demonstrations.
pub const SCRIPTED_DATASET: &str = "libero_spatial_scripted";

/// The default `--init-states`: every init state of a LIBERO task.
const ALL_INIT_STATES: &str = "0-49";

/// `raidstore sim ...`.
#[derive(Subcommand)]
pub enum SimCommand {
    /// Scripted-expert demonstrations in the real LIBERO simulator, ingested into the store.
    Collect(CollectArgs),
}

/// Flags shared by the jobs that drive the simulator.
#[derive(Args, Clone)]
pub struct SimArgs {
    /// LIBERO suite.
    #[arg(long, default_value = "libero_spatial")]
    suite: String,
    /// Tasks: indices and ranges, e.g. 0-9 or 0,3,5.
    #[arg(long, default_value = "0-9")]
    tasks: String,
    /// Episodes per task: the first N of --init-states.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Init states to draw the episodes from, in order [default: 0-49; `eval`
    /// without it takes the last --episodes of 0-49, not the first ones that
    /// `sim collect` records demos from].
    #[arg(long)]
    init_states: Option<String>,
    /// Simulator workers side by side (default: one per core).
    #[arg(long, default_value_t = default_workers())]
    workers: usize,
    /// Camera frame size in pixels.
    #[arg(long, default_value_t = 128)]
    image_size: u32,
    /// How frames are drawn: `faithful` (LIBERO's defaults, the official datasets'
    /// frames), `fast` (the same physics, cheaper frames) or `auto` (eval: as the
    /// bank's frames were drawn; collect: faithful).
    #[arg(long, default_value = "auto")]
    render: RenderChoice,
    /// Python of the simulator worker (default: $RAIDSTORE_SIM_PYTHON, .venv-sim, python3).
    #[arg(long)]
    python: Option<PathBuf>,
}

impl SimArgs {
    fn tasks(&self) -> Result<Vec<usize>> {
        Ok(parse_indices(&self.tasks)?)
    }

    /// `--init-states` as given, or its default.
    fn init_states_text(&self) -> &str {
        self.init_states.as_deref().unwrap_or(ALL_INIT_STATES)
    }

    /// All of `--init-states`, checked to hold `episodes` of them.
    fn all_init_states(&self) -> Result<Vec<usize>> {
        let all = parse_indices(self.init_states_text())?;
        if all.len() < self.episodes {
            bail!(
                "--episodes {} needs as many init states, --init-states {} has {}",
                self.episodes,
                self.init_states_text(),
                all.len()
            );
        }
        Ok(all)
    }

    /// The first `episodes` init states.
    fn init_states(&self) -> Result<Vec<usize>> {
        Ok(self.all_init_states()?[..self.episodes].to_vec())
    }

    /// An evaluation's: the first `episodes` of `--init-states` when given, else
    /// the last of the default range (not those a collection starts from).
    fn eval_init_states(&self) -> Result<Vec<usize>> {
        if self.init_states.is_some() {
            return self.init_states();
        }
        let all = self.all_init_states()?;
        Ok(all[all.len() - self.episodes..].to_vec())
    }
}

/// `raidstore sim collect`.
#[derive(Args)]
pub struct CollectArgs {
    #[command(flatten)]
    sim: SimArgs,
    /// Keep failed rollouts too (default: only the solved ones).
    #[arg(long)]
    keep_failures: bool,
    /// Also keep the robomimic HDF5 files here (the official demos' layout).
    #[arg(long)]
    hdf5_out: Option<PathBuf>,
    /// Step limit of one episode.
    #[arg(long, default_value_t = DEFAULT_STEP_LIMIT, value_parser = raidstore::flags::positive)]
    step_limit: usize,
    /// Dataset name in the store.
    #[arg(long, default_value = SCRIPTED_DATASET, value_parser = raidstore::flags::name)]
    dataset: String,
    #[command(flatten)]
    shard: ShardArgs,
}

/// `raidstore eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// The trained run (id).
    #[arg(long)]
    run: String,
    /// Bank to retrieve from (default: the one the run pinned).
    #[arg(long)]
    bank: Option<String>,
    #[command(flatten)]
    sim: SimArgs,
    /// Step limit after the warm-up (default: 220 spatial, 280 object, 300 goal, 520 libero_10).
    #[arg(long, value_parser = raidstore::flags::positive)]
    max_steps: Option<usize>,
    /// World model of f_{t+1}: knn, forward:RUN or onnx:SPEC.
    #[arg(long, default_value = "knn")]
    world_model: WorldModel,
    /// Seed (recorded; the policy acts with its mean).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Store the rollouts as episodes of dataset `sim/<eval id>`.
    #[arg(long)]
    record: bool,
    /// Also write an animated GIF of the first episode.
    #[arg(long)]
    video: bool,
    /// Print the eval manifest as JSON instead of the summary.
    #[arg(long)]
    json: bool,
    /// Run init states the policy has seen (its bank's demos or its GRPO updates
    /// started from them) instead of refusing them; recorded in the manifest.
    #[arg(long)]
    allow_seen_init_states: bool,
}

/// `raidstore grpo`.
#[derive(Args)]
pub struct GrpoArgs {
    /// The RAID run to fine-tune (its bank stays frozen and pinned).
    #[arg(long)]
    run: String,
    /// Task index.
    #[arg(long)]
    task: usize,
    /// LIBERO suite.
    #[arg(long, default_value = "libero_spatial")]
    suite: String,
    /// Rollouts per group, all from the same init state.
    #[arg(long, default_value_t = 4)]
    group: usize,
    /// Updates in all (a resumed run continues to this many).
    #[arg(long, default_value_t = 200)]
    updates: usize,
    /// Steps per rollout after the warm-up.
    #[arg(long, default_value_t = 150)]
    horizon: usize,
    /// KL weight.
    #[arg(long, default_value_t = 0.08)]
    beta: f64,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-5)]
    lr: f64,
    /// Gradient-norm clip.
    #[arg(long, default_value_t = 0.5)]
    grad_clip: f64,
    /// `shaped` (from the BDDL goal) or `sparse` (success only).
    #[arg(long, default_value = "shaped")]
    reward: raid_sim::grpo::RewardKind,
    /// Init states, one per update, cycled (by default not eval's 40-49).
    #[arg(long, default_value = "0-39")]
    init_states: String,
    /// Simulator workers side by side (default: one per core).
    #[arg(long, default_value_t = default_workers())]
    workers: usize,
    /// Seed of the action noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Camera frame size in pixels.
    #[arg(long, default_value_t = 128)]
    image_size: u32,
    /// Rewrite the run folder every this many updates (and at the end).
    #[arg(long, default_value_t = 10)]
    checkpoint_every: usize,
    /// How frames are drawn: `fast`, `faithful` or `auto` (as the bank's frames were).
    #[arg(long, default_value = "auto")]
    render: RenderChoice,
    /// Continue this GRPO run (same bank and configuration) to --updates.
    #[arg(long)]
    resume: Option<String>,
    /// Python of the simulator worker.
    #[arg(long)]
    python: Option<PathBuf>,
}

/// Runs `raidstore grpo`.
pub async fn grpo(store: &Store, a: GrpoArgs) -> Result<()> {
    let opts = GrpoOptions {
        config: GrpoConfig {
            run: a.run.clone(),
            suite: a.suite,
            task: a.task,
            group: a.group,
            updates: a.updates,
            horizon: a.horizon,
            beta: a.beta,
            lr: a.lr,
            grad_clip: a.grad_clip,
            reward: a.reward,
            init_states: parse_indices(&a.init_states)?,
            seed: a.seed,
            image_size: a.image_size,
            checkpoint_every: a.checkpoint_every,
            render: a.render,
        },
        workers: a.workers,
        python: python(a.python.as_deref()),
        worker_env: Vec::new(),
        timeouts: Timeouts::default(),
        resume: a.resume,
        progress: true,
    };
    let report = raid_sim::grpo::grpo(store, &opts)
        .await
        .with_context(|| format!("GRPO on run {}", a.run))?;
    let m = &report.manifest;
    let g = m.grpo.as_ref().expect("a GRPO manifest");
    if let Some(w) = &g.render.warning {
        note!("{w}");
    }
    let p = &g.per_step;
    outln!(
        "frames: {} (asked {}); per rollout step: render {:.1} ms, physics {:.1} ms, policy {:.2} ms, ipc {:.1} ms",
        g.render.mode,
        g.render.requested,
        p.render_ms,
        p.physics_ms,
        p.policy_ms,
        p.ipc_ms
    )?;
    outln!(
        "grpo {}: {} updates ({} skipped) of run {} on task {}; best mean reward {:.3} at update {}, best group success {:.2} at update {}\nfiles: {}/",
        m.id,
        g.updates_done,
        g.updates_skipped,
        g.initial_run,
        opts.config.task,
        g.best_mean_reward,
        g.best_reward_update,
        g.best_success_rate,
        g.best_success_update,
        raid_schemas::layout::run_dir(m.id.as_str())
    )?;
    Ok(())
}

/// Runs `raidstore sim ...`.
pub async fn sim(store: &Store, cmd: SimCommand) -> Result<()> {
    match cmd {
        SimCommand::Collect(a) => collect(store, a).await,
    }
}

/// Runs `raidstore sim collect`.
async fn collect(store: &Store, a: CollectArgs) -> Result<()> {
    let opts = CollectOptions {
        suite: a.sim.suite.clone(),
        tasks: a.sim.tasks()?,
        init_states: a.sim.init_states()?,
        episodes: a.sim.episodes,
        image_size: a.sim.image_size,
        render: match a.sim.render {
            RenderChoice::Fast => RenderMode::Fast,
            RenderChoice::Faithful | RenderChoice::Auto => RenderMode::Faithful,
        },
        workers: a.sim.workers,
        step_limit: a.step_limit,
        keep_failures: a.keep_failures,
        python: python(a.sim.python.as_deref()),
        progress: true,
        shard: a.shard.resolve()?,
    };
    if !opts.shard.is_whole() {
        let mine = shard_tasks(&opts.tasks, opts.shard);
        outln!("shard {}: tasks {mine:?}", opts.shard)?;
    }
    let demos = collect_demos(store, &opts, &a.dataset, a.hdf5_out.as_deref()).await?;
    outln!(
        "scripted expert on {} (init states {}):",
        opts.suite,
        a.sim.init_states_text()
    )?;
    let collection = &demos.collection;
    for t in collection.tallies() {
        outln!(
            "  task {:>2}: {}/{} solved ({:.0}%)  {}",
            t.task,
            t.solved,
            t.attempted,
            100.0 * t.solved as f64 / t.attempted.max(1) as f64,
            t.task_name
        )?;
        for e in &t.errors {
            note!("  task {}: {e}", t.task);
        }
    }
    outln!(
        "{} rollouts kept of {} ({:.1} s)",
        demos.kept,
        collection.attempts.len(),
        collection.seconds
    )?;
    print_ingested(demos.ingested.as_ref())
}

/// Prints what ingesting rollouts did (`None`: there was nothing to ingest);
/// fails when a file failed.
fn print_ingested(ingested: Option<&Ingested>) -> Result<()> {
    let Some(Ingested {
        report,
        stats_added,
    }) = ingested
    else {
        note!("nothing to ingest");
        return Ok(());
    };
    raidstore::ingest_cli::print_ingested(report, *stats_added, &Default::default())
}

/// Runs `raidstore eval`.
pub async fn eval(store: &Store, a: EvalArgs) -> Result<()> {
    let opts = EvalOptions {
        run: a.run.clone(),
        bank: a.bank.clone(),
        suite: a.sim.suite.clone(),
        tasks: a.sim.tasks()?,
        init_states: a.sim.eval_init_states()?,
        max_steps: a.max_steps.unwrap_or_else(|| max_steps(&a.sim.suite)),
        world_model: a.world_model.clone(),
        workers: a.sim.workers,
        seed: a.seed,
        image_size: a.sim.image_size,
        render: a.sim.render,
        record: a.record,
        video: a.video,
        python: python(a.sim.python.as_deref()),
        worker_env: Vec::new(),
        timeouts: Timeouts::default(),
        progress: true,
        allow_seen_init_states: a.allow_seen_init_states,
    };
    let report = evaluate(store, &opts)
        .await
        .with_context(|| format!("evaluating run {}", a.run))?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report.manifest)?)?;
    } else {
        outln!("{}", report.summary())?;
    }
    if a.record {
        print_ingested(record_evaluation(store, &report).await?.as_ref())?;
    }
    Ok(())
}
