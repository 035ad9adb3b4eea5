//! One GRPO group: its G rollouts from one init state, side by side on the
//! workers (one thread per worker, each with its own policy copy), each drawing
//! its action noise from a stream of its own, each retried once after a worker
//! fault.

use crate::bddl::place_goals;
use crate::env::{EnvError, Observation, ResetRequest, WorkerEnv, ACTION_DIM};
use crate::error::GrpoError;
use crate::grpo::config::{pin_torch_threads, GrpoConfig};
use crate::grpo::learner::Trajectory;
use crate::grpo::reward::Reward;
use crate::policy::DeployPolicy;
use crate::rollout::start;
use crate::Env;
use raid_train::checkpoint::Tensors;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::time::Instant;

/// One rollout's outcome.
pub(crate) struct RolloutRun {
    /// The head inputs, neighbours and sampled actions of its steps.
    pub(super) traj: Trajectory,
    /// Its return: the reward summed over its steps.
    pub(super) ret: f64,
    /// Whether the task's goal held at some step.
    pub(super) success: bool,
    /// Time in the policy (head input and mean), ms.
    pub(super) policy_ms: f64,
}

/// A thread's simulator and policy copy.
pub(crate) struct Seat<'a> {
    /// The simulator worker this thread drives.
    pub(super) env: WorkerEnv,
    /// This thread's copy of the policy, given the learner's weights per group.
    pub(super) policy: DeployPolicy<'a>,
}

/// What a group's rollouts came to.
pub(crate) enum Group {
    /// Every rollout ran, in rollout order.
    Ran(Vec<RolloutRun>),
    /// A rollout failed, so the update is skipped.
    Skipped(Skip),
}

/// Why an update is skipped: rollout `rollout` failed with `error`, after
/// `attempts` attempts (2: it was retried once after a worker fault).
#[derive(Debug, Clone, thiserror::Error)]
#[error("rollout {rollout} failed {}: {error}", attempts_text(*.attempts))]
pub(crate) struct Skip {
    /// The rollout, from 0.
    pub(super) rollout: usize,
    /// Attempts that failed.
    pub(super) attempts: usize,
    /// The last attempt's error.
    pub(super) error: EnvError,
}

/// How a skip reason says how often a rollout failed.
fn attempts_text(attempts: usize) -> String {
    match attempts {
        1 => "once (not a worker fault, so not retried)".into(),
        2 => "twice (retried once after a worker fault)".into(),
        n => format!("{n} times"),
    }
}

/// The group's G rollouts on the seats, acting with `weights` and `log_std`.
/// [`Group::Skipped`] when a rollout failed (twice after a worker fault, else
/// once); a request the simulator refuses stops the job.
pub(super) fn group_rollouts(
    seats: &mut [Seat<'_>],
    c: &GrpoConfig,
    update: usize,
    init_state: usize,
    weights: &Tensors,
    log_std: &[f64],
) -> Result<Group, GrpoError> {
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
                            let draw = Draw {
                                c,
                                update,
                                j,
                                init_state,
                                log_std,
                            };
                            (j, rollout_with_retry(seat, draw))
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
        let Failed { error, attempts } = match r {
            Ok(run) => {
                ordered[j] = Some(run);
                continue;
            }
            Err(f) => f,
        };
        return match *error {
            GrpoError::Env(error) if !error.is_request_error() => Ok(Group::Skipped(Skip {
                rollout: j,
                attempts,
                error,
            })),
            error => Err(error),
        };
    }
    Ok(Group::Ran(
        ordered
            .into_iter()
            .map(|r| r.expect("every rollout ran"))
            .collect(),
    ))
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
    /// The last attempt's error (boxed: a `Result` carries it).
    error: Box<GrpoError>,
    /// Attempts that failed (1 or 2).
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
            attempt().map_err(|error| Failed {
                error: Box::new(error),
                attempts: 2,
            })
        }
        other => other.map_err(|error| Failed {
            error: Box::new(error),
            attempts: 1,
        }),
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
        run.traj.nb.extend(&input.nb);
        run.traj.steps += 1;
        obs = seat.env.step(&action)?;
        run.ret += reward.step(&obs);
        run.success |= obs.success;
    }
    Ok(run)
}

/// Whether the episode is over: the simulator ended it or the goal holds.
fn finished(obs: &Observation) -> bool {
    obs.done || obs.success
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::worker::WorkerError;

    fn exception() -> GrpoError {
        GrpoError::Env(EnvError::Worker(WorkerError::Exception {
            label: "libero".into(),
            op: "step".into(),
            message: "ValueError: bad".into(),
        }))
    }

    /// The skip of rollout `j` after `failed`.
    fn skip(j: usize, failed: Failed) -> String {
        let GrpoError::Env(error) = *failed.error else {
            panic!("{}", failed.error)
        };
        Skip {
            rollout: j,
            attempts: failed.attempts,
            error,
        }
        .to_string()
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
        let reason = skip(1, failed);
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
        let reason = skip(0, failed);
        assert!(reason.starts_with("rollout 0 failed once"), "{reason}");
        assert!(!reason.contains("twice"), "{reason}");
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
