//! `raidstore grpo`: the update loop. Each update runs G rollouts from one init
//! state (cycling through the range) on the workers, scores them, takes one
//! learner step, and logs it; every `checkpoint_every` updates (and at the end)
//! a new checkpoint generation is written, then the manifest that makes it current
//! (see [`crate::grpo::files`]).

use crate::bank_episodes::bank_render_modes;
use crate::bddl::place_goals;
use crate::env::{Observation, ResetRequest, Timeouts, WorkerEnv, ACTION_DIM};
use crate::grpo::config::GrpoConfig;
use crate::grpo::learner::{Learner, Tensors, Trajectory};
use crate::grpo::reward::Reward;
use crate::grpo::GrpoError;
use crate::install::{WorkerKind, WorkerScripts};
use crate::policy::{DeployPolicy, PolicySource};
use crate::render::decide;
use crate::rollout::start;
use crate::timing::StepTimes;
use crate::world::WorldModel;
use crate::Env;
use raid_schemas::eval::RenderRecord;
use raid_schemas::ids::sha256_hex;
use raid_schemas::run::{GrpoSummary, RunBank, RunMetrics, RunRetrieval, RunTiming, RUN_FORMAT};
use raid_schemas::{RunId, RunManifest};
use raid_store::Store;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// The `kind` of GRPO run manifests.
pub const GRPO_KIND: &str = "grpo";
/// How actions reach the simulator (recorded in the manifest).
pub const ACTION_CLIPPING: &str = "a ~ N(head mean, exp(log_std)^2) in z-scored action space; log-probabilities are of a before clipping; the simulator receives clip(a * action_std + action_mean, -1, 1)";
/// libtorch intra-op threads of every rollout thread and of the learner step:
/// fixed, so the sums do not depend on the machine's core count (the rollouts run
/// side by side, one per worker, as in `raidstore eval`).
pub const TORCH_THREADS: i32 = 1;

/// File names of a GRPO checkpoint generation (each in the run folder's
/// `gen-<n>/`, the one the manifest lists: see [`crate::grpo::files::current_file`]).
pub mod files {
    /// Weights of the best mean reward (what `raidstore eval` loads).
    pub const BEST_REWARD: &str = "model.safetensors";
    /// Weights of the best group success rate.
    pub const BEST_SUCCESS: &str = "best_success.safetensors";
    /// Weights after the last update.
    pub const LAST: &str = "last.safetensors";
    /// Adam moments and step count, for `--resume`.
    pub const OPTIMIZER: &str = "optimizer.safetensors";
    /// The per-update log.
    pub const LOG: &str = "updates.json";
    /// Mean and max reward per update.
    pub const REWARD_PNG: &str = "reward.png";
    /// Group success rate per update.
    pub const SUCCESS_PNG: &str = "success.png";
    /// KL to the reference per update.
    pub const KL_PNG: &str = "kl.png";
}

/// How to run the job (besides the recorded configuration).
#[derive(Debug, Clone)]
pub struct GrpoOptions {
    /// The configuration.
    pub config: GrpoConfig,
    /// Worker processes side by side.
    pub workers: usize,
    /// The worker's Python.
    pub python: PathBuf,
    /// Extra environment of the workers (fault-injection tests).
    pub worker_env: Vec<(String, String)>,
    /// Time limits of the worker calls.
    pub timeouts: Timeouts,
    /// Continue this GRPO run.
    pub resume: Option<String>,
    /// Draw a progress bar.
    pub progress: bool,
}

/// One update, as logged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpdateRecord {
    /// Update, from 1.
    pub update: usize,
    /// The group's init state.
    pub init_state: usize,
    /// Each rollout's return.
    pub returns: Vec<f64>,
    /// Mean return.
    pub mean_reward: f64,
    /// Best return.
    pub max_reward: f64,
    /// Share of rollouts that succeeded.
    pub success_rate: f64,
    /// Mean KL(π ‖ π_ref) over the visited states.
    pub kl: f64,
    /// The loss.
    pub loss: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// `log_std` after the step.
    pub log_std: Vec<f64>,
    /// Wall time of the update in seconds (not compared across runs).
    pub seconds: f64,
    /// Why the update was skipped (a rollout failed: twice after a worker fault,
    /// else once), if it was.
    pub skipped: Option<String>,
}

/// A finished (or checkpointed) GRPO run.
#[derive(Debug)]
pub struct GrpoReport {
    /// Its manifest.
    pub manifest: RunManifest,
    /// Every update so far.
    pub log: Vec<UpdateRecord>,
}

/// One rollout's outcome.
struct RolloutRun {
    traj: Trajectory,
    ret: f64,
    success: bool,
    /// Time in the policy (head input and mean), ms.
    policy_ms: f64,
}

/// A thread's simulator and policy copy.
struct Seat<'a> {
    env: WorkerEnv,
    policy: DeployPolicy<'a>,
}

/// The best weights so far by one score: the weights the rollouts that earned it
/// acted with.
#[derive(Clone)]
struct Best {
    score: f64,
    update: usize,
    weights: Tensors,
}

/// Runs (or resumes) a GRPO fine-tuning of `opts.config.run`.
pub async fn grpo(store: &Store, opts: &GrpoOptions) -> Result<GrpoReport, GrpoError> {
    let c = &opts.config;
    c.validate().map_err(GrpoError::Config)?;
    let source = PolicySource::load(store, &c.run, None, &WorldModel::Knn).await?;
    let render = decide(
        c.render,
        &bank_render_modes(store, &source.bank.manifest).await?,
    );
    if let Some(w) = &render.warning {
        tracing::warn!("{w}");
    }
    let mut learner = Learner::new(&source.checkpoint)?;
    let mut state = match &opts.resume {
        Some(id) => resume(store, id, c, &source, &mut learner).await?,
        None => RunState::fresh(&source, c),
    };
    state.clock.render = render.record();
    let scripts = WorkerScripts::unpack().map_err(GrpoError::Unpack)?;
    let mut seats = Vec::new();
    let workers = crate::pool::threads_for(opts.workers, c.group);
    for _ in 0..workers {
        let spec = scripts.spec(
            WorkerKind::Libero,
            &opts.python,
            opts.worker_env.clone(),
            workers,
        );
        seats.push(Seat {
            env: WorkerEnv::new(spec, opts.timeouts).with_render(render.mode),
            policy: source.instantiate()?,
        });
    }
    let bar = crate::progress::UpdateBar::new(c.updates, state.log.len(), opts.progress);
    let mut written = None;
    while state.log.len() < c.updates {
        let u = state.log.len();
        let acting = Acting {
            u,
            init_state: c.init_states[u % c.init_states.len()],
            weights: learner.weights(),
            started: Instant::now(),
        };
        let log_std = learner.log_std();
        let runs = tokio::task::block_in_place(|| {
            group_rollouts(
                &mut seats,
                c,
                u,
                acting.init_state,
                &acting.weights,
                &log_std,
            )
        })?;
        state.clock.observe(&mut seats, &runs);
        let record = state.advance(&mut learner, c, acting, runs);
        bar.update(record.mean_reward);
        let n = state.log.len();
        if n % c.checkpoint_every.max(1) == 0 || n == c.updates {
            written = Some(state.write(store, &source, c, &learner).await?);
        }
    }
    bar.done();
    let manifest = match written {
        Some(m) => m,
        None => state.write(store, &source, c, &learner).await?,
    };
    Ok(GrpoReport {
        manifest,
        log: state.log,
    })
}

/// What an update acts with: its index (from 0), its init state, the weights its
/// rollouts run with (the learner's before its step), and when it began.
struct Acting {
    u: usize,
    init_state: usize,
    weights: Tensors,
    started: Instant,
}

/// Pins this thread's libtorch intra-op threads to [`TORCH_THREADS`]. libtorch
/// sets a thread's count at the thread's first parallel operation, to whatever
/// count any thread set last; reading the count first makes that happen now, so
/// the count set here stays.
fn pin_torch_threads() {
    let _ = tch::get_num_threads();
    tch::set_num_threads(TORCH_THREADS);
}

/// The group's G rollouts on the seats. `Err(reason)` when a rollout failed
/// (twice after a worker fault, else once; the update is skipped); a request the
/// simulator refuses stops the job.
fn group_rollouts(
    seats: &mut [Seat<'_>],
    c: &GrpoConfig,
    update: usize,
    init_state: usize,
    weights: &Tensors,
    log_std: &[f64],
) -> Result<Result<Vec<RolloutRun>, String>, GrpoError> {
    let w = seats.len();
    let results: Vec<(usize, Result<RolloutRun, Failed>)> = std::thread::scope(|s| {
        let handles: Vec<_> = seats
            .iter_mut()
            .enumerate()
            .map(|(i, seat)| {
                s.spawn(move || {
                    pin_torch_threads();
                    seat.policy.set_head_weights(weights);
                    (i..c.group)
                        .step_by(w)
                        .map(|j| {
                            (
                                j,
                                rollout_with_retry(
                                    seat,
                                    Draw {
                                        c,
                                        update,
                                        j,
                                        init_state,
                                        log_std,
                                    },
                                ),
                            )
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("rollout thread"))
            .collect()
    });
    let mut ordered: Vec<Option<RolloutRun>> = (0..c.group).map(|_| None).collect();
    for (j, r) in results {
        match r {
            Ok(run) => ordered[j] = Some(run),
            Err(Failed {
                error: GrpoError::Env(e),
                attempts,
            }) if !e.is_request_error() => return Ok(Err(skip_reason(j, attempts, &e))),
            Err(f) => return Err(f.error),
        }
    }
    Ok(Ok(ordered
        .into_iter()
        .map(|r| r.expect("every rollout ran"))
        .collect()))
}

/// Which rollout to run: rollout `j` of update `update` (from 0), from
/// `init_state`, with the policy's current `log_std`.
#[derive(Clone, Copy)]
struct Draw<'a> {
    c: &'a GrpoConfig,
    update: usize,
    j: usize,
    init_state: usize,
    log_std: &'a [f64],
}

/// A rollout that failed, and how many attempts failed.
struct Failed {
    error: GrpoError,
    attempts: usize,
}

/// A rollout, retried once after a worker fault.
fn rollout_with_retry(seat: &mut Seat<'_>, d: Draw<'_>) -> Result<RolloutRun, Failed> {
    retry_once(d.update, d.j, || rollout(seat, d))
}

/// `attempt` (rollout `j` of update `update`, from 0), and once more if it failed
/// by a worker fault.
fn retry_once<T>(
    update: usize,
    j: usize,
    mut attempt: impl FnMut() -> Result<T, GrpoError>,
) -> Result<T, Failed> {
    match attempt() {
        Err(GrpoError::Env(e)) if e.is_worker_fault() => {
            tracing::warn!("update {}, rollout {j}: {e}; retrying once", update + 1);
            attempt().map_err(|error| Failed { error, attempts: 2 })
        }
        other => other.map_err(|error| Failed { error, attempts: 1 }),
    }
}

/// Why an update is skipped: rollout `j` failed with `e` after `attempts` attempts.
fn skip_reason(j: usize, attempts: usize, e: &crate::env::EnvError) -> String {
    match attempts {
        1 => format!("rollout {j} failed once (not a worker fault, so not retried): {e}"),
        2 => format!("rollout {j} failed twice (retried once after a worker fault): {e}"),
        n => format!("rollout {j} failed {n} times: {e}"),
    }
}

/// The noise of rollout `j` of update `update`: its own stream, so results do not
/// depend on which worker ran it.
fn noise(seed: u64, update: usize, j: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((update as u64) << 16) | j as u64);
    rng
}

/// One rollout: sampled actions, their head inputs, the rewards.
fn rollout(seat: &mut Seat<'_>, d: Draw<'_>) -> Result<RolloutRun, GrpoError> {
    let Draw {
        c,
        update,
        j,
        init_state,
        log_std,
    } = d;
    let req = ResetRequest {
        suite: c.suite.clone(),
        task: c.task,
        init_state,
        cameras: vec![seat.policy.camera().to_string()],
        size: c.image_size,
    };
    let (task, mut obs) = start(&mut seat.env, &req)?;
    let goal = place_goals(&task.bddl)
        .ok()
        .and_then(|g| g.into_iter().next())
        .ok_or_else(|| GrpoError::Goal(task.task_name.clone()))?;
    let reward = Reward::new(c.reward, &goal.object, &obs);
    let mut rng = noise(c.seed, update, j);
    let (mean, std) = {
        let (m, s) = seat.policy.action_stats();
        (m.to_vec(), s.to_vec())
    };
    let mut run = RolloutRun {
        traj: Trajectory::default(),
        ret: 0.0,
        success: false,
        policy_ms: 0.0,
    };
    while run.traj.steps < c.horizon && !finished(&obs) {
        let acting = Instant::now();
        let input = seat.policy.head_input(&obs)?;
        let mu = seat.policy.mean_z(&input);
        run.policy_ms += acting.elapsed().as_secs_f64() * 1e3;
        let mut action = [0f64; ACTION_DIM];
        for d in 0..ACTION_DIM {
            let eps: f64 = StandardNormal.sample(&mut rng);
            let z = f64::from(mu[d]) + log_std[d].exp() * eps;
            run.traj.z.push(z as f32);
            action[d] = (z * f64::from(std[d]) + f64::from(mean[d])).clamp(-1.0, 1.0);
        }
        run.traj.x.extend_from_slice(&input.f_t);
        run.traj.x.extend_from_slice(&input.f_next);
        run.traj.nb_actions.extend_from_slice(&input.nb_actions);
        run.traj.nb_sims.extend_from_slice(&input.nb_sims);
        run.traj.nb_valid.extend_from_slice(&input.nb_valid);
        run.traj.steps += 1;
        obs = seat.env.step(&action)?;
        run.ret += reward.step(&obs);
        run.success |= obs.success;
    }
    Ok(run)
}

fn finished(obs: &Observation) -> bool {
    obs.done || obs.success
}

/// Group-relative advantages: (R − mean) / (std + 1e-8), and 0 for every rollout
/// when the group's returns are all alike (std ≈ 0).
pub fn advantages(returns: &[f64]) -> Vec<f64> {
    let n = returns.len().max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    if std < 1e-6 {
        return vec![0.0; returns.len()];
    }
    returns.iter().map(|r| (r - mean) / (std + 1e-8)).collect()
}

/// One learner step on a scored group.
fn update(
    learner: &mut Learner,
    c: &GrpoConfig,
    u: usize,
    init_state: usize,
    runs: Vec<RolloutRun>,
    started: Instant,
) -> UpdateRecord {
    let returns: Vec<f64> = runs.iter().map(|r| r.ret).collect();
    let adv = advantages(&returns);
    let successes = runs.iter().filter(|r| r.success).count();
    let group: Vec<(Trajectory, f64)> = runs.into_iter().map(|r| r.traj).zip(adv).collect();
    pin_torch_threads();
    let stats = learner.step(&group, c.beta, c.lr, c.grad_clip);
    UpdateRecord {
        update: u + 1,
        init_state,
        mean_reward: returns.iter().sum::<f64>() / returns.len().max(1) as f64,
        max_reward: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        success_rate: successes as f64 / c.group as f64,
        returns,
        kl: stats.kl,
        loss: stats.loss,
        grad_norm: stats.grad_norm,
        log_std: learner.log_std(),
        seconds: started.elapsed().as_secs_f64(),
        skipped: None,
    }
}

fn skipped(
    u: usize,
    init_state: usize,
    reason: String,
    learner: &Learner,
    started: Instant,
) -> UpdateRecord {
    tracing::warn!("update {} skipped: {reason}", u + 1);
    UpdateRecord {
        update: u + 1,
        init_state,
        returns: Vec::new(),
        mean_reward: 0.0,
        max_reward: 0.0,
        success_rate: 0.0,
        kl: 0.0,
        loss: 0.0,
        grad_norm: 0.0,
        log_std: learner.log_std(),
        seconds: started.elapsed().as_secs_f64(),
        skipped: Some(reason),
    }
}

/// What a run carries between updates and into its folder.
pub(crate) struct RunState {
    id: RunId,
    log: Vec<UpdateRecord>,
    best_reward: Option<Best>,
    best_success: Option<Best>,
    started: Instant,
    /// The checkpoint generation the run folder's manifest lists (0: none yet).
    generation: u64,
    /// The files that manifest lists (removed once the next one is in).
    files: BTreeMap<String, String>,
    /// How frames are drawn, and where this process's steps spent their time.
    clock: RolloutClock,
}

/// How a GRPO run's frames are drawn and where its rollout steps' time goes.
#[derive(Default)]
struct RolloutClock {
    render: RenderRecord,
    times: StepTimes,
    policy_ms: f64,
    policy_steps: usize,
}

impl RolloutClock {
    /// Adds an update's worker calls and, when it ran, its rollouts' policy time.
    fn observe(&mut self, seats: &mut [Seat<'_>], runs: &Result<Vec<RolloutRun>, String>) {
        for seat in seats {
            self.times += seat.env.take_times();
        }
        if let Ok(runs) = runs {
            for r in runs {
                self.policy_ms += r.policy_ms;
                self.policy_steps += r.traj.steps;
            }
        }
    }
}

impl RunState {
    fn fresh(source: &PolicySource, c: &GrpoConfig) -> RunState {
        let now = chrono::Utc::now();
        let salt = format!(
            "{}|{}|{}|{}",
            source.run.id,
            serde_json::to_string(c).expect("config serialises"),
            now.timestamp_nanos_opt().unwrap_or_default(),
            std::process::id()
        );
        let id = RunId::new(format!(
            "{}-grpo-{}",
            now.format("%Y%m%dT%H%M%SZ"),
            &sha256_hex(salt.as_bytes())[..8]
        ));
        RunState {
            id,
            log: Vec::new(),
            best_reward: None,
            best_success: None,
            started: Instant::now(),
            generation: 0,
            files: BTreeMap::new(),
            clock: RolloutClock::default(),
        }
    }

    /// Scores the group (or records the skip), takes the learner step, keeps the
    /// weights the group acted with if they beat the best so far, and logs the
    /// update.
    fn advance(
        &mut self,
        learner: &mut Learner,
        c: &GrpoConfig,
        acting: Acting,
        runs: Result<Vec<RolloutRun>, String>,
    ) -> &UpdateRecord {
        let Acting {
            u,
            init_state,
            weights,
            started,
        } = acting;
        let record = match runs {
            Err(reason) => skipped(u, init_state, reason, learner, started),
            Ok(runs) => update(learner, c, u, init_state, runs, started),
        };
        self.observe(&record, &weights);
        self.log.push(record);
        self.log.last().expect("just logged")
    }

    /// Keeps `weights` (those `record`'s rollouts acted with, which earned its
    /// scores) if they beat the best so far.
    fn observe(&mut self, record: &UpdateRecord, weights: &Tensors) {
        if record.skipped.is_some() {
            return;
        }
        for (best, score) in [
            (&mut self.best_reward, record.mean_reward),
            (&mut self.best_success, record.success_rate),
        ] {
            if best.as_ref().is_none_or(|b| score > b.score) {
                *best = Some(Best {
                    score,
                    update: record.update,
                    weights: weights.clone(),
                });
            }
        }
    }

    /// The run's manifest as of now.
    fn manifest(&self, source: &PolicySource, c: &GrpoConfig) -> RunManifest {
        let m = &source.bank.manifest;
        let (br, bs) = (self.best_reward.as_ref(), self.best_success.as_ref());
        RunManifest {
            format: RUN_FORMAT,
            id: self.id.clone(),
            kind: GRPO_KIND.into(),
            created_at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
            raidstore_version: env!("CARGO_PKG_VERSION").into(),
            device: "cpu".into(),
            model: source.run.model.clone(),
            seed: c.seed,
            bank: RunBank::pinned(&source.run.bank.reference, m),
            config: serde_json::to_value(c).expect("config serialises"),
            metrics: RunMetrics {
                best_epoch: br.map_or(0, |b| b.update),
                epochs: self.log.len(),
                ..source.run.metrics.clone()
            },
            retrieval: RunRetrieval::default(),
            wall_seconds: self.started.elapsed().as_secs_f64(),
            timing: RunTiming {
                torch_threads: i64::from(TORCH_THREADS),
                ..Default::default()
            },
            files: BTreeMap::new(),
            grpo: Some(GrpoSummary {
                initial_run: source.run.id.clone(),
                initial_checkpoint_sha256: source.checkpoint_sha256.clone(),
                updates_done: self.log.len(),
                updates_skipped: self.log.iter().filter(|r| r.skipped.is_some()).count(),
                best_mean_reward: br.map_or(0.0, |b| b.score),
                best_reward_update: br.map_or(0, |b| b.update),
                best_success_rate: bs.map_or(0.0, |b| b.score),
                best_success_update: bs.map_or(0, |b| b.update),
                action_clipping: ACTION_CLIPPING.into(),
                render: self.clock.render.clone(),
                per_step: self
                    .clock
                    .times
                    .per_step(self.clock.policy_ms, self.clock.policy_steps),
            }),
        }
    }

    /// Writes the next checkpoint generation: weights, optimizer state, log and
    /// curves under new names, then the manifest that lists them (the commit
    /// point), then removes the previous generation. A crash anywhere leaves the
    /// folder at one whole generation.
    async fn write(
        &mut self,
        store: &Store,
        source: &PolicySource,
        c: &GrpoConfig,
        learner: &Learner,
    ) -> Result<RunManifest, GrpoError> {
        let out = crate::grpo::files::run_files(self, source, learner)?;
        let mut manifest = self.manifest(source, c);
        let dir = raid_schemas::layout::run_dir(self.id.as_str());
        let generation = self.generation + 1;
        for (name, bytes) in out {
            let key = crate::grpo::files::generation_file(generation, name);
            manifest.files.insert(key.clone(), sha256_hex(&bytes));
            store.put_object(&format!("{dir}/{key}"), bytes).await?;
        }
        raid_store::fault::abort_at(raid_store::fault::GRPO_BEFORE_MANIFEST);
        let bytes = serde_json::to_vec_pretty(&manifest).expect("manifest serialises");
        store
            .put_object(
                &format!("{dir}/{}", raid_schemas::layout::RUN_MANIFEST),
                bytes,
            )
            .await?;
        let previous = std::mem::replace(&mut self.files, manifest.files.clone());
        self.generation = generation;
        crate::grpo::files::remove_previous(store, &dir, &previous, &manifest.files, generation)
            .await;
        Ok(manifest)
    }
}

/// Loads the state of GRPO run `id` to continue it, refusing a different bank or
/// configuration.
async fn resume(
    store: &Store,
    id: &str,
    c: &GrpoConfig,
    source: &PolicySource,
    learner: &mut Learner,
) -> Result<RunState, GrpoError> {
    let m = store
        .run_manifest(id)
        .await?
        .filter(|m| m.kind == GRPO_KIND)
        .ok_or_else(|| GrpoError::Resume(format!("no GRPO run `{id}` in the store")))?;
    if m.bank.id != source.bank.manifest.id {
        return Err(GrpoError::Resume(format!(
            "run {id} was pinned to bank {}, this one is {}",
            m.bank.id, source.bank.manifest.id
        )));
    }
    let saved: GrpoConfig = serde_json::from_value(m.config.clone())
        .map_err(|e| GrpoError::Resume(format!("run {id}: config: {e}")))?;
    let diff = saved.differences(c);
    if !diff.is_empty() {
        return Err(GrpoError::Resume(format!(
            "run {id} was made with another configuration: {}",
            diff.join("; ")
        )));
    }
    let st = crate::grpo::files::read_state(store, id, &m).await?;
    learner.restore(&st.last, &st.optimizer)?;
    let summary = m.grpo.as_ref();
    Ok(RunState {
        id: m.id.clone(),
        best_reward: summary
            .and_then(|s| restored_best(st.best_reward, s.best_mean_reward, s.best_reward_update)),
        best_success: summary.and_then(|s| {
            restored_best(st.best_success, s.best_success_rate, s.best_success_update)
        }),
        log: st.log,
        started: Instant::now(),
        generation: st.generation,
        files: m.files,
        clock: RolloutClock::default(),
    })
}

/// The best a manifest's summary records (`score` at `update`, with the saved
/// `weights`), or none when no update ran (update 0: every one so far was
/// skipped), as in the run had it not been interrupted.
fn restored_best(weights: Tensors, score: f64, update: usize) -> Option<Best> {
    (update > 0).then_some(Best {
        score,
        update,
        weights,
    })
}

impl RunState {
    /// The run id.
    pub(crate) fn id(&self) -> &RunId {
        &self.id
    }

    /// The per-update log.
    pub(crate) fn log(&self) -> &[UpdateRecord] {
        &self.log
    }

    /// The best weights by mean reward and by success, if any update ran.
    pub(crate) fn bests(&self) -> (Option<&Tensors>, Option<&Tensors>) {
        (
            self.best_reward.as_ref().map(|b| &b.weights),
            self.best_success.as_ref().map(|b| &b.weights),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvError;
    use crate::grpo::config::RewardKind;
    use crate::worker::WorkerError;
    use raid_train::checkpoint::{Checkpoint, CheckpointMeta, CHECKPOINT_FORMAT};
    use raid_train::model::{Policy, Standardisation};
    use raid_train::{ModelKind, TrainConfig};

    const FEAT: usize = 3;
    const K: usize = 2;

    /// A learner over a tiny, freshly initialised RAID head.
    fn tiny_learner() -> Learner {
        let config = TrainConfig {
            model: ModelKind::Raid,
            hidden: 8,
            attn_dim: 4,
            k: K,
            ..Default::default()
        };
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let in_dim = 2 * FEAT;
        let _head = Policy::new(
            &vs.root(),
            in_dim,
            &config,
            &Standardisation::identity(in_dim),
        );
        let meta = CheckpointMeta {
            format: CHECKPOINT_FORMAT,
            config,
            feat_dim: FEAT,
            bank_id: "bank".into(),
            encoder_id: "encoder".into(),
            protocol: "protocol".into(),
            alignment: "alignment".into(),
            best_epoch: 0,
        };
        Learner::new(&Checkpoint::capture(meta, &vs, &[0.0; 7], &[1.0; 7])).unwrap()
    }

    fn config() -> GrpoConfig {
        GrpoConfig {
            run: "r".into(),
            suite: "libero_spatial".into(),
            task: 0,
            group: 2,
            updates: 4,
            horizon: 3,
            beta: 0.08,
            lr: 1e-2,
            grad_clip: 0.5,
            reward: RewardKind::Shaped,
            init_states: vec![0],
            seed: 0,
            image_size: 64,
            checkpoint_every: 10,
            render: crate::render::RenderChoice::Auto,
        }
    }

    fn bare_state() -> RunState {
        RunState {
            id: RunId::new("test-grpo".to_string()),
            log: Vec::new(),
            best_reward: None,
            best_success: None,
            started: Instant::now(),
            generation: 0,
            files: BTreeMap::new(),
            clock: RolloutClock::default(),
        }
    }

    /// A 3-step rollout whose sampled actions are all `z`, with return `ret`.
    fn run(z: f32, ret: f64) -> RolloutRun {
        let steps = 3;
        RolloutRun {
            traj: Trajectory {
                steps,
                x: (0..steps * 2 * FEAT)
                    .map(|i| (i as f32 * 0.37).sin())
                    .collect(),
                nb_actions: (0..steps * K * 7)
                    .map(|i| (i as f32 * 0.11).cos())
                    .collect(),
                nb_sims: vec![0.5; steps * K],
                nb_valid: vec![true; steps * K],
                z: vec![z; steps * 7],
            },
            ret,
            success: false,
            policy_ms: 0.0,
        }
    }

    fn acting(u: usize, weights: Tensors) -> Acting {
        Acting {
            u,
            init_state: 0,
            weights,
            started: Instant::now(),
        }
    }

    #[test]
    fn the_best_weights_are_those_the_group_acted_with_not_the_stepped_ones() {
        let mut learner = tiny_learner();
        let mut state = bare_state();
        let acted = learner.weights();
        let group = vec![run(-1.0, -3.0), run(1.0, -1.0)];
        let record = state.advance(&mut learner, &config(), acting(0, acted.clone()), Ok(group));
        assert!(record.skipped.is_none() && record.grad_norm > 0.0);
        assert_ne!(learner.weights(), acted, "the step moved the weights");
        let (best_reward, best_success) = state.bests();
        assert!(
            best_reward == Some(&acted),
            "best reward: the stepped weights"
        );
        assert!(
            best_success == Some(&acted),
            "best success: the stepped weights"
        );
    }

    #[test]
    fn the_learner_step_runs_on_the_fixed_thread_count() {
        std::thread::spawn(|| {
            let _ = tch::get_num_threads();
            tch::set_num_threads(3);
            let mut learner = tiny_learner();
            let acted = learner.weights();
            let group = vec![run(-1.0, 0.0), run(1.0, 1.0)];
            bare_state().advance(&mut learner, &config(), acting(0, acted), Ok(group));
            assert_eq!(tch::get_num_threads(), TORCH_THREADS);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_resume_after_only_skipped_updates_has_no_best_until_an_update_runs() {
        assert!(restored_best(Tensors::new(), 0.0, 0).is_none());
        let b = restored_best(Tensors::new(), -2.5, 3).expect("update 3 ran");
        assert_eq!((b.score, b.update), (-2.5, 3));
        // Resumed after one skipped update, the first real one is best however
        // low its mean reward, as it is in a run that was never interrupted.
        let mut learner = tiny_learner();
        let mut state = bare_state();
        state
            .log
            .push(skipped(0, 0, "a fault".into(), &learner, Instant::now()));
        state.best_reward = restored_best(learner.weights(), 0.0, 0);
        state.best_success = restored_best(learner.weights(), 0.0, 0);
        let group = vec![run(-1.0, -3.0), run(1.0, -1.0)];
        let acted = learner.weights();
        state.advance(&mut learner, &config(), acting(1, acted), Ok(group));
        let b = state.best_reward.as_ref().expect("a best");
        assert_eq!((b.update, b.score), (2, -2.0));
        assert_eq!(state.best_success.as_ref().map(|b| b.update), Some(2));
    }

    fn exception() -> GrpoError {
        GrpoError::Env(EnvError::Worker(WorkerError::Exception {
            label: "libero".into(),
            op: "step".into(),
            message: "ValueError: bad".into(),
        }))
    }

    #[test]
    fn a_worker_exception_is_retried_once_and_the_skip_says_so() {
        let mut calls = 0;
        let failed = retry_once::<()>(0, 1, || {
            calls += 1;
            Err(exception())
        })
        .expect_err("failed");
        assert_eq!((calls, failed.attempts), (2, 2));
        let GrpoError::Env(e) = &failed.error else {
            panic!("{}", failed.error)
        };
        let reason = skip_reason(1, failed.attempts, e);
        assert!(reason.starts_with("rollout 1 failed twice"), "{reason}");
        assert!(reason.contains("raised an exception"), "{reason}");
        let mut calls = 0;
        let ok = retry_once(0, 1, || {
            calls += 1;
            if calls == 1 {
                Err(exception())
            } else {
                Ok(calls)
            }
        });
        assert_eq!(ok.ok(), Some(2), "the retry succeeds");
    }

    #[test]
    fn a_failure_that_is_no_worker_fault_is_not_retried_and_the_skip_says_once() {
        let mut calls = 0;
        let failed = retry_once::<()>(0, 0, || {
            calls += 1;
            Err(GrpoError::Env(EnvError::Refused("busy".into())))
        })
        .expect_err("failed");
        assert_eq!((calls, failed.attempts), (1, 1));
        let GrpoError::Env(e) = &failed.error else {
            panic!("{}", failed.error)
        };
        let reason = skip_reason(0, failed.attempts, e);
        assert!(reason.starts_with("rollout 0 failed once"), "{reason}");
        assert!(!reason.contains("twice"), "{reason}");
    }

    #[test]
    fn advantages_are_group_relative_and_zero_for_a_flat_group() {
        let a = advantages(&[1.0, 2.0, 3.0]);
        assert!((a.iter().sum::<f64>()).abs() < 1e-9);
        assert!(a[0] < 0.0 && a[2] > 0.0);
        assert_eq!(advantages(&[5.0, 5.0, 5.0 + 1e-12]), vec![0.0; 3]);
    }

    #[test]
    fn each_rollout_has_its_own_noise_stream() {
        use rand::RngCore;
        let a = noise(1, 0, 0).next_u64();
        assert_eq!(a, noise(1, 0, 0).next_u64());
        assert_ne!(a, noise(1, 0, 1).next_u64());
        assert_ne!(a, noise(1, 1, 0).next_u64());
        assert_ne!(a, noise(2, 0, 0).next_u64());
    }
}
