//! `raidstore eval`: closed-loop evaluation of a trained run in the real
//! simulator, by the LIBERO protocol (reset, init state, 10 no-op steps, then the
//! policy until success or the step limit), on N workers. Results go to
//! `runs/<eval id>/` — episodes, per-task Wilson intervals, frame strips, an
//! optional GIF — with the manifest last.

use crate::bank_episodes::bank_render_modes;
use crate::env::{EnvError, Frame, Observation, ResetRequest, Timeouts, WorkerEnv, ACTION_DIM};
use crate::error::PolicyError;
use crate::figures::{episode_gif, strip_png};
use crate::install::{WorkerKind, WorkerScripts};
use crate::policy::{DeployPolicy, PolicySource};
use crate::pool::{run_parallel, threads_for};
use crate::progress::EpisodeBar;
use crate::record::recording_cameras;
use crate::render::{decide, RenderChoice, RenderDecision, RenderMode};
use crate::rollout::{start, Rollout};
use crate::timing::StepTimes;
use crate::world::WorldModel;
use crate::Env;
use raid_schemas::eval::EvalSeenInitState;
use raid_schemas::eval::{
    wilson_interval, EvalEpisode, EvalSubject, EvalTask, EvalTiming, EVAL_FORMAT, EVAL_KIND,
};
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::{run_dir, RUN_MANIFEST};
use raid_schemas::{EvalManifest, RunId};
use raid_store::objects::{IfFileExists, PublishOutcome};
use raid_store::{Store, StoreError};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// What to evaluate, and how.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The trained run.
    pub run: String,
    /// Bank reference (default: the bank the run pinned).
    pub bank: Option<String>,
    /// LIBERO suite of the tasks, e.g. `libero_spatial`.
    pub suite: String,
    /// Task indices.
    pub tasks: Vec<usize>,
    /// Init states run on each task.
    pub init_states: Vec<usize>,
    /// Step limit after the warm-up.
    pub max_steps: usize,
    /// Where f_{t+1} comes from.
    pub world_model: WorldModel,
    /// Worker processes side by side.
    pub workers: usize,
    /// Seed (recorded; the deployed policy acts with its mean, so it draws nothing).
    pub seed: u64,
    /// Frame size the simulator renders.
    pub image_size: u32,
    /// How the simulator draws its frames (`auto`: as the bank's were drawn).
    pub render: RenderChoice,
    /// Keep every rollout (both cameras) for recording.
    pub record: bool,
    /// Also write a GIF of the first episode.
    pub video: bool,
    /// The worker's Python.
    pub python: PathBuf,
    /// Extra environment of the worker processes (fault-injection tests).
    pub worker_env: Vec<(String, String)>,
    /// Time limits of the worker calls.
    pub timeouts: Timeouts,
    /// Draw a progress bar.
    pub progress: bool,
    /// Run init states the policy has seen (the bank's demos or the GRPO run's
    /// updates started from them) instead of refusing them.
    pub allow_seen_init_states: bool,
}

impl EvalOptions {
    /// The LIBERO-Spatial defaults for `run`: tasks 0–9, init states 40–49 (not
    /// `sim collect`'s 0–9), the 220-step limit, the kNN world model, a worker
    /// per core, 128 px, seed 0, frames drawn as the bank's were.
    pub fn for_run(run: &str, python: PathBuf) -> EvalOptions {
        EvalOptions {
            run: run.into(),
            bank: None,
            suite: "libero_spatial".into(),
            tasks: (0..10).collect(),
            init_states: (40..50).collect(),
            max_steps: crate::rollout::max_steps("libero_spatial"),
            world_model: WorldModel::Knn,
            workers: crate::pool::default_workers(),
            seed: 0,
            image_size: 128,
            render: RenderChoice::Auto,
            record: false,
            video: false,
            python,
            worker_env: Vec::new(),
            timeouts: Timeouts::default(),
            progress: false,
            allow_seen_init_states: false,
        }
    }
}

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Nothing to evaluate.
    #[error("need at least one task and one init state")]
    Empty,
    /// The policy could not be made or failed.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The simulator refused the request as a whole.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The worker scripts could not be unpacked.
    #[error("cannot unpack the simulator worker: {0}")]
    Unpack(std::io::Error),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Another writer owns the folder.
    #[error("{0} already exists: another evaluation owns this id")]
    Exists(String),
    /// Init states the policy has seen were asked for, or could not be checked.
    #[error(transparent)]
    Seen(#[from] crate::seen::SeenError),
}

/// A finished evaluation.
#[derive(Debug)]
pub struct EvalReport {
    /// The manifest, as written.
    pub manifest: EvalManifest,
    /// Every rollout, when recording.
    pub rollouts: Vec<Rollout>,
}

impl EvalReport {
    /// Human summary: per-task success with intervals, totals, throughput.
    pub fn summary(&self) -> String {
        let m = &self.manifest;
        let mut out = format!(
            "eval {}: run {} ({}) on bank {}@{}, world model {}, {} init states per task\n",
            m.id,
            m.subject.run_id,
            m.subject.model,
            m.subject.bank_name,
            raid_schemas::short_id(m.subject.bank_id.as_str()),
            m.subject.world_model,
            m.init_states.len()
        );
        for t in &m.tasks {
            out.push_str(&format!(
                "  task {:>2}: {}/{} ({:.0}%, 95% CI {:.0}–{:.0}%)  {}\n",
                t.task,
                t.successes,
                t.episodes,
                100.0 * t.success_rate,
                100.0 * t.wilson_low,
                100.0 * t.wilson_high,
                t.task_name
            ));
        }
        let (s, n) = m
            .tasks
            .iter()
            .fold((0, 0), |(s, n), t| (s + t.successes, n + t.episodes));
        let (lo, hi) = wilson_interval(s, n);
        let faulted: usize = m.tasks.iter().map(|t| t.faulted).sum();
        let reruns: usize = m.episodes.iter().map(|e| e.reruns).sum();
        out.push_str(&format!(
            "  all: {s}/{n} ({:.0}%, 95% CI {:.0}–{:.0}%); {reruns} episodes rerun after a worker fault, {faulted} faulted twice and left out of the rate\n",
            100.0 * s as f64 / n.max(1) as f64,
            100.0 * lo,
            100.0 * hi
        ));
        let r = &m.render;
        out.push_str(&format!(
            "  frames: {} (asked {}; bank's: {})\n",
            r.mode,
            r.requested,
            if r.bank_modes.is_empty() {
                "unknown".into()
            } else {
                r.bank_modes.join(", ")
            }
        ));
        if let Some(w) = &r.warning {
            out.push_str(&format!("  warning: {w}\n"));
        }
        let p = &m.timing.per_step;
        out.push_str(&format!(
            "  {} env steps in {:.1} s ({:.1} steps/s, {} workers); per step: render {:.1} ms, physics {:.1} ms, policy {:.2} ms (p95 {:.2}), ipc {:.1} ms\n  files: {}/",
            m.timing.env_steps,
            m.timing.seconds,
            m.timing.env_steps_per_second,
            m.workers,
            p.render_ms,
            p.physics_ms,
            m.timing.policy_ms_mean,
            m.timing.policy_ms_p95,
            p.ipc_ms,
            run_dir(m.id.as_str())
        ));
        out
    }
}

/// One episode as run: its record in the manifest, its actions, and what the
/// folder and the timing need of it.
struct EpisodeRun {
    episode: EvalEpisode,
    actions: Vec<[f64; ACTION_DIM]>,
    task_name: String,
    env_steps: usize,
    latencies_ms: Vec<f64>,
    /// Where the simulator's time went.
    times: StepTimes,
    /// The policy camera's frames (first episode of each task only).
    frames: Vec<Frame>,
    rollout: Option<Rollout>,
}

/// A thread's simulator and policy.
struct Seat<'a> {
    env: WorkerEnv,
    policy: DeployPolicy<'a>,
}

/// Evaluates `opts.run` and records the evaluation in the store.
pub async fn evaluate(store: &Store, opts: &EvalOptions) -> Result<EvalReport, EvalError> {
    if opts.tasks.is_empty() || opts.init_states.is_empty() {
        return Err(EvalError::Empty);
    }
    let source =
        PolicySource::load(store, &opts.run, opts.bank.as_deref(), &opts.world_model).await?;
    let (suite, allow) = (opts.suite.as_str(), opts.allow_seen_init_states);
    let seen =
        crate::seen::check(store, &source, suite, &opts.tasks, &opts.init_states, allow).await?;
    let render = decide(
        opts.render,
        &bank_render_modes(store, &source.bank.manifest).await?,
    );
    if let Some(w) = &render.warning {
        tracing::warn!("{w}");
    }
    let started = Instant::now();
    let (runs, simulator) =
        tokio::task::block_in_place(|| run_episodes(&source, opts, render.mode))?;
    let seconds = started.elapsed().as_secs_f64();
    let ran = Ran {
        runs,
        simulator,
        seconds,
        render,
    };
    publish(store, &source, opts, ran, seen).await
}

/// What the episodes came to, before they are published.
struct Ran {
    runs: Vec<EpisodeRun>,
    simulator: BTreeMap<String, String>,
    seconds: f64,
    render: RenderDecision,
}

/// Runs every (task, init state) episode on `opts.workers` threads, drawing
/// frames in `render` mode.
fn run_episodes(
    source: &PolicySource,
    opts: &EvalOptions,
    render: RenderMode,
) -> Result<(Vec<EpisodeRun>, BTreeMap<String, String>), EvalError> {
    let scripts = WorkerScripts::unpack().map_err(EvalError::Unpack)?;
    let cameras = if opts.record {
        recording_cameras()
    } else {
        vec![source.camera().to_string()]
    };
    let jobs: Vec<ResetRequest> = opts
        .tasks
        .iter()
        .flat_map(|&task| opts.init_states.iter().map(move |&i| (task, i)))
        .map(|(task, init_state)| ResetRequest {
            suite: opts.suite.clone(),
            task,
            init_state,
            cameras: cameras.clone(),
            size: opts.image_size,
        })
        .collect();
    let first_init = opts.init_states[0];
    let bar = EpisodeBar::new(jobs.len(), opts.progress, "success");
    let versions = std::sync::OnceLock::new();
    let workers = threads_for(opts.workers, jobs.len());
    let runs = run_parallel(
        &jobs,
        workers,
        |_| -> Result<Seat<'_>, EvalError> {
            // One intra-op thread per worker: the workers already fill the cores,
            // and a fixed thread count keeps the head's arithmetic reproducible.
            tch::set_num_threads(1);
            let spec = scripts.spec(
                WorkerKind::Libero,
                &opts.python,
                opts.worker_env.clone(),
                workers,
            );
            let mut env = WorkerEnv::new(spec, opts.timeouts).with_render(render);
            let hello = env.hello()?;
            versions.get_or_init(|| hello);
            Ok(Seat {
                env,
                policy: source.instantiate()?,
            })
        },
        |seat, req| {
            let keep_frames = req.init_state == first_init;
            run_episode_with_rerun(seat, req, opts, keep_frames)
        },
        |_, r| {
            if let Ok(r) = r {
                bar.finished(r.episode.success);
            }
        },
    )?;
    bar.done();
    let runs = runs.into_iter().collect::<Result<Vec<_>, _>>()?;
    let versions = versions.into_inner().unwrap_or_default();
    Ok((runs, versions))
}

/// Why an episode stopped early.
enum StepError {
    /// The simulator failed (a worker fault fails the episode only).
    Env(EnvError),
    /// The policy failed (stops the job: it would fail every episode).
    Policy(PolicyError),
}

impl From<EnvError> for StepError {
    fn from(e: EnvError) -> Self {
        StepError::Env(e)
    }
}

/// One episode, run once more on a fresh worker (a fault has killed the old one)
/// when a worker fault cut it short. If it is cut short again it keeps its
/// failure, and the tally leaves it out of the rate.
fn run_episode_with_rerun(
    seat: &mut Seat<'_>,
    req: &ResetRequest,
    opts: &EvalOptions,
    keep_frames: bool,
) -> Result<EpisodeRun, EvalError> {
    let first = run_episode(seat, req, opts, keep_frames)?;
    let Some(reason) = &first.episode.failure else {
        return Ok(first);
    };
    tracing::warn!(
        "task {}, init state {}: {reason}; running it again on a fresh worker",
        req.task,
        req.init_state
    );
    let mut again = run_episode(seat, req, opts, keep_frames)?;
    again.episode.reruns = 1;
    again.env_steps += first.env_steps;
    again.times += first.times;
    Ok(again)
}

/// One episode by the LIBERO protocol. A worker fault fails the episode (with its
/// reason) and the job goes on; a request the simulator refuses, or a policy
/// error, stops the job.
fn run_episode(
    seat: &mut Seat<'_>,
    req: &ResetRequest,
    opts: &EvalOptions,
    keep_frames: bool,
) -> Result<EpisodeRun, EvalError> {
    let before = seat.policy.latencies_ms().len();
    let mut actions: Vec<[f64; ACTION_DIM]> = Vec::new();
    let mut observations: Vec<Observation> = Vec::new();
    let mut frames = Vec::new();
    let mut task_name = String::new();
    let mut env_steps = 0;
    let mut episode_return = 0.0;
    let mut initial = None;
    let outcome: Result<bool, StepError> = (|| {
        let (task, first) = start(&mut seat.env, req)?;
        env_steps += crate::rollout::WARMUP_STEPS;
        task_name = task.task_name.clone();
        let mut obs = first.clone();
        initial = Some((task, first));
        while actions.len() < opts.max_steps && !(obs.done || obs.success) {
            if keep_frames {
                if let Some(f) = obs.frames.get(seat_camera(seat)) {
                    frames.push(f.clone());
                }
            }
            let action = seat.policy.act(&obs).map_err(StepError::Policy)?;
            let next = seat.env.step(&action)?;
            env_steps += 1;
            episode_return += next.reward;
            actions.push(action);
            if opts.record {
                observations.push(next.clone());
            }
            obs = next;
        }
        if keep_frames {
            if let Some(f) = obs.frames.get(seat_camera(seat)) {
                frames.push(f.clone());
            }
        }
        Ok(obs.success)
    })();
    let (success, failure) = match outcome {
        Ok(s) => (s, None),
        Err(StepError::Policy(e)) => return Err(e.into()),
        Err(StepError::Env(e)) if e.is_request_error() => return Err(e.into()),
        Err(StepError::Env(e)) => (false, Some(e.to_string())),
    };
    let action_bytes: Vec<u8> = actions
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let rollout = match (opts.record, initial) {
        (true, Some((task, first))) if failure.is_none() && !actions.is_empty() => Some(Rollout {
            task,
            request: req.clone(),
            initial: first,
            actions: actions.clone(),
            observations,
            success,
            render: seat.env.render_mode(),
        }),
        _ => None,
    };
    let steps = actions.len();
    Ok(EpisodeRun {
        episode: EvalEpisode {
            task: req.task,
            init_state: req.init_state,
            success,
            steps,
            episode_return,
            failure,
            actions_sha256: sha256_hex(&action_bytes),
            reruns: 0,
        },
        actions,
        task_name,
        env_steps,
        latencies_ms: seat.policy.latencies_ms()[before..].to_vec(),
        times: seat.env.take_times(),
        frames,
        rollout,
    })
}

fn seat_camera<'s>(seat: &'s Seat<'_>) -> &'s str {
    seat.policy.camera()
}

/// Per-task tallies with Wilson intervals, in task order. Episodes a worker
/// fault cut short (twice) are counted apart, not as failures.
fn tally(runs: &[EpisodeRun]) -> Vec<EvalTask> {
    let mut by_task: BTreeMap<usize, (String, usize, usize, usize)> = BTreeMap::new();
    for r in runs {
        let e = by_task.entry(r.episode.task).or_default();
        if e.0.is_empty() {
            e.0.clone_from(&r.task_name);
        }
        if r.episode.failure.is_some() {
            e.3 += 1;
            continue;
        }
        e.1 += 1;
        e.2 += usize::from(r.episode.success);
    }
    by_task
        .into_iter()
        .map(|(task, (task_name, n, s, faulted))| {
            let (wilson_low, wilson_high) = wilson_interval(s, n);
            EvalTask {
                task,
                task_name,
                episodes: n,
                successes: s,
                faulted,
                success_rate: s as f64 / n.max(1) as f64,
                wilson_low,
                wilson_high,
            }
        })
        .collect()
}

/// Mean, median and 95th percentile.
fn latency_stats(mut v: Vec<f64>) -> (f64, f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    (v.iter().sum::<f64>() / v.len() as f64, at(0.5), at(0.95))
}

/// A fresh eval id: time and a hash of what was evaluated.
fn eval_id(source: &PolicySource, opts: &EvalOptions) -> RunId {
    let now = chrono::Utc::now();
    let salt = format!(
        "{}|{}|{}|{:?}|{}|{}",
        source.run.id,
        source.bank.manifest.id,
        opts.world_model,
        opts.init_states,
        now.timestamp_nanos_opt().unwrap_or_default(),
        std::process::id()
    );
    RunId::new(format!(
        "{}-eval-{}",
        now.format("%Y%m%dT%H%M%SZ"),
        &sha256_hex(salt.as_bytes())[..8]
    ))
}

/// Writes `runs/<eval id>/`: episodes with their actions, strips, the GIF, then
/// the manifest last.
async fn publish(
    store: &Store,
    source: &PolicySource,
    opts: &EvalOptions,
    mut ran: Ran,
    seen: Vec<EvalSeenInitState>,
) -> Result<EvalReport, EvalError> {
    let id = eval_id(source, opts);
    let files = episode_files(&ran.runs, opts.video);
    let hashes: BTreeMap<String, String> = files
        .iter()
        .map(|(n, b)| (n.clone(), sha256_hex(b)))
        .collect();
    let manifest = eval_manifest(&id, source, opts, &ran, seen, hashes);
    let mut written = None;
    let outcome = store
        .publish_files(
            &run_dir(id.as_str()),
            files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect(),
            RUN_MANIFEST,
            IfFileExists::Refuse,
            || {
                let mut m = manifest;
                m.created_at =
                    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
                let bytes = serde_json::to_vec_pretty(&m).expect("manifest serialises");
                written = Some(m);
                bytes
            },
        )
        .await?;
    if let PublishOutcome::FileExists(path) = outcome {
        return Err(EvalError::Exists(path));
    }
    Ok(EvalReport {
        manifest: written.expect("the manifest is made once the files are in"),
        rollouts: ran
            .runs
            .iter_mut()
            .filter_map(|r| r.rollout.take())
            .collect(),
    })
}

/// The files of the eval folder besides the manifest: every episode's actions, a
/// frame strip per task, and (with `video`) the first episode's GIF.
fn episode_files(runs: &[EpisodeRun], video: bool) -> Vec<(String, Vec<u8>)> {
    let actions: Vec<serde_json::Value> = runs
        .iter()
        .map(|r| {
            serde_json::json!({
                "task": r.episode.task,
                "init_state": r.episode.init_state,
                "actions": r.actions,
            })
        })
        .collect();
    let mut files = vec![(
        "episodes.json".to_string(),
        serde_json::to_vec_pretty(&actions).expect("episodes serialise"),
    )];
    for r in runs.iter().filter(|r| !r.frames.is_empty()) {
        if let Some(png) = strip_png(&r.frames) {
            files.push((format!("strip_task_{}.png", r.episode.task), png));
        }
    }
    if video {
        if let Some(gif) = runs
            .iter()
            .find(|r| !r.frames.is_empty())
            .and_then(|r| episode_gif(&r.frames))
        {
            files.push(("first_episode.gif".into(), gif));
        }
    }
    files
}

/// The manifest of evaluation `id` (its `created_at` is set when it is written),
/// listing `files` by sha256.
fn eval_manifest(
    id: &RunId,
    source: &PolicySource,
    opts: &EvalOptions,
    ran: &Ran,
    seen: Vec<EvalSeenInitState>,
    files: BTreeMap<String, String>,
) -> EvalManifest {
    let m = &source.bank.manifest;
    EvalManifest {
        format: EVAL_FORMAT,
        id: id.clone(),
        kind: EVAL_KIND.into(),
        created_at: String::new(),
        raidstore_version: env!("CARGO_PKG_VERSION").into(),
        subject: EvalSubject {
            run_id: source.run.id.clone(),
            model: source.run.model.clone(),
            checkpoint_sha256: source.checkpoint_sha256.clone(),
            bank_name: m.name.clone(),
            bank_id: m.id.clone(),
            encoder_id: m.encoder_id.to_string(),
            world_model: opts.world_model.to_string(),
        },
        suite: opts.suite.clone(),
        max_steps: opts.max_steps,
        seed: opts.seed,
        init_states: opts.init_states.clone(),
        workers: opts.workers,
        simulator: ran.simulator.clone(),
        render: ran.render.record(),
        tasks: tally(&ran.runs),
        episodes: ran.runs.iter().map(|r| r.episode.clone()).collect(),
        timing: timing(&ran.runs, ran.seconds),
        recorded_dataset: opts.record.then(|| format!("sim/{id}")),
        allow_seen_init_states: opts.allow_seen_init_states,
        seen_init_states: seen,
        files,
    }
}

/// Throughput and where the time of `runs`' steps went, over `seconds` of wall time.
fn timing(runs: &[EpisodeRun], seconds: f64) -> EvalTiming {
    let latencies: Vec<f64> = runs.iter().flat_map(|r| r.latencies_ms.clone()).collect();
    let policy_total: f64 = latencies.iter().sum();
    let policy_steps = latencies.len();
    let (mean, p50, p95) = latency_stats(latencies);
    let mut times = StepTimes::default();
    for r in runs {
        times += r.times;
    }
    let env_steps: usize = runs.iter().map(|r| r.env_steps).sum();
    EvalTiming {
        seconds,
        env_steps,
        env_steps_per_second: env_steps as f64 / seconds.max(1e-9),
        policy_ms_mean: mean,
        policy_ms_p50: p50,
        policy_ms_p95: p95,
        per_step: times.per_step(policy_total, policy_steps),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_percentiles() {
        let (mean, p50, p95) = latency_stats((1..=100).map(f64::from).collect());
        assert_eq!(mean, 50.5);
        assert_eq!(p50, 51.0);
        assert_eq!(p95, 95.0);
        assert_eq!(latency_stats(vec![]), (0.0, 0.0, 0.0));
    }
}
