//! `raidstore grpo`: the update loop. Each update runs G rollouts from one init
//! state (cycling through the range) on the workers, scores them, takes one
//! learner step, and logs it; every `checkpoint_every` updates (and at the end)
//! a new checkpoint generation is written, then the manifest that makes it current
//! (see [`crate::grpo::files`]).

use crate::bank_episodes::bank_render_modes;
use crate::env::{Timeouts, WorkerEnv};
use crate::error::GrpoError;
use crate::grpo::config::{pin_torch_threads, GrpoConfig};
use crate::grpo::generation::{resume, write};
use crate::grpo::learner::{Learner, Trajectory};
use crate::grpo::rollouts::{group_rollouts, Group, RolloutRun, Seat};
use crate::grpo::state::{RolloutClock, RunState, UpdateRecord};
use crate::install::{WorkerKind, WorkerScripts};
use crate::policy::PolicySource;
use crate::render::{decide, RenderMode};
use crate::world::WorldModel;
use raid_schemas::RunManifest;
use raid_store::Store;
use raid_train::checkpoint::Tensors;
use std::path::PathBuf;
use std::time::Instant;

/// How to run the job (besides the recorded configuration).
#[derive(Debug, Clone)]
pub struct GrpoOptions {
    /// What the run is, recorded whole in its manifest.
    pub config: GrpoConfig,
    /// Worker processes side by side.
    pub workers: usize,
    /// The worker's Python.
    pub python: PathBuf,
    /// Extra environment of the workers (fault-injection tests).
    pub worker_env: Vec<(String, String)>,
    /// Time limits of the worker calls.
    pub timeouts: Timeouts,
    /// Id of a GRPO run to continue to `config.updates` (same bank and configuration).
    pub resume: Option<String>,
    /// Draw a progress bar.
    pub progress: bool,
}

/// A finished (or checkpointed) GRPO run.
#[derive(Debug)]
pub struct GrpoReport {
    /// The run's manifest as last written (it lists the current checkpoint generation).
    pub manifest: RunManifest,
    /// Every update so far.
    pub log: Vec<UpdateRecord>,
}

/// Runs (or resumes) a GRPO fine-tuning of `opts.config.run`.
pub async fn grpo(store: &Store, opts: &GrpoOptions) -> Result<GrpoReport, GrpoError> {
    let c = &opts.config;
    c.validate()?;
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
    // The unpacked scripts live as long as the workers that run them.
    let scripts = WorkerScripts::unpack().map_err(GrpoError::Unpack)?;
    let mut seats = seats(&scripts, &source, opts, render.mode)?;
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
        let group = tokio::task::block_in_place(|| {
            group_rollouts(
                &mut seats,
                c,
                u,
                acting.init_state,
                &acting.weights,
                &log_std,
            )
        })?;
        clock_group(&mut state.clock, &mut seats, &group);
        let record = state.advance(&mut learner, c, acting, group);
        bar.update(record.mean_reward);
        let n = state.log.len();
        if n % c.checkpoint_every.max(1) == 0 || n == c.updates {
            written = Some(write(&mut state, store, &source, c, &learner).await?);
        }
    }
    bar.done();
    let manifest = match written {
        Some(m) => m,
        None => write(&mut state, store, &source, c, &learner).await?,
    };
    Ok(GrpoReport {
        manifest,
        log: state.log,
    })
}

/// One seat per worker thread (at most one per rollout of a group): a simulator
/// worker running `scripts`, drawing frames in `render` mode, and its own copy
/// of the policy.
fn seats<'a>(
    scripts: &WorkerScripts,
    source: &'a PolicySource,
    opts: &GrpoOptions,
    render: RenderMode,
) -> Result<Vec<Seat<'a>>, GrpoError> {
    let workers = crate::pool::threads_for(opts.workers, opts.config.group);
    (0..workers)
        .map(|_| {
            let spec = scripts.spec(
                WorkerKind::Libero,
                &opts.python,
                opts.worker_env.clone(),
                workers,
            );
            Ok(Seat {
                env: WorkerEnv::new(spec, opts.timeouts).with_render(render),
                policy: source.instantiate()?,
            })
        })
        .collect()
}

/// Adds an update's worker calls and, when its group ran, its rollouts' policy
/// time to `clock`.
fn clock_group(clock: &mut RolloutClock, seats: &mut [Seat<'_>], group: &Group) {
    for seat in seats {
        clock.times += seat.env.take_times();
    }
    if let Group::Ran(runs) = group {
        for r in runs {
            clock.add_policy(r.policy_ms, r.traj.steps);
        }
    }
}

/// What an update acts with: its index (from 0), its init state, the weights its
/// rollouts run with (the learner's before its step), and when it began.
struct Acting {
    u: usize,
    init_state: usize,
    weights: Tensors,
    started: Instant,
}

impl RunState {
    /// Scores the group (or records the skip), takes the learner step, keeps the
    /// weights the group acted with if they beat the best so far, and logs the
    /// update.
    fn advance(
        &mut self,
        learner: &mut Learner,
        c: &GrpoConfig,
        acting: Acting,
        group: Group,
    ) -> &UpdateRecord {
        let Acting {
            u,
            init_state,
            weights,
            started,
        } = acting;
        let record = match group {
            Group::Skipped(skip) => skipped(u, init_state, skip.to_string(), learner, started),
            Group::Ran(runs) => update(learner, c, u, init_state, runs, started),
        };
        self.log_update(record, &weights)
    }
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

/// The record of update `u` (from 0), skipped for `reason`: no step, nothing scored.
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grpo::config::{RewardKind, TORCH_THREADS};
    use crate::grpo::state::restored_best;
    use crate::policy::Neighbours;
    use raid_schemas::RunId;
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
        RunState::started(RunId::new("test-grpo".to_string()))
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
                nb: Neighbours {
                    actions: (0..steps * K * 7)
                        .map(|i| (i as f32 * 0.11).cos())
                        .collect(),
                    sims: vec![0.5; steps * K],
                    valid: vec![true; steps * K],
                },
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
        let record = state.advance(
            &mut learner,
            &config(),
            acting(0, acted.clone()),
            Group::Ran(group),
        );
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
            bare_state().advance(&mut learner, &config(), acting(0, acted), Group::Ran(group));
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
        state.advance(&mut learner, &config(), acting(1, acted), Group::Ran(group));
        let b = state.best_reward.as_ref().expect("a best");
        assert_eq!((b.update, b.score), (2, -2.0));
        assert_eq!(state.best_success.as_ref().map(|b| b.update), Some(2));
    }

    #[test]
    fn advantages_are_group_relative_and_zero_for_a_flat_group() {
        let a = advantages(&[1.0, 2.0, 3.0]);
        assert!((a.iter().sum::<f64>()).abs() < 1e-9);
        assert!(a[0] < 0.0 && a[2] > 0.0);
        assert_eq!(advantages(&[5.0, 5.0, 5.0 + 1e-12]), vec![0.0; 3]);
    }
}
