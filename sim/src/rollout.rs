//! Episodes: the LIBERO protocol's warm-up (10 no-op steps with the gripper
//! open), then a controller until success or the step limit, recorded step by
//! step as LIBERO files record them (obs[t] is what follows actions[t]).

use crate::bddl::{place_goals, BddlError};
use crate::env::{Env, EnvError, Observation, ResetRequest, TaskInfo, ACTION_DIM};
use crate::expert::{ExpertError, Extent, PickPlace};
use crate::render::RenderMode;
use std::collections::BTreeMap;

/// The no-op action of the warm-up: no motion, gripper open.
pub const NOOP: [f64; ACTION_DIM] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
/// Warm-up steps after the init state is set (objects settle).
pub const WARMUP_STEPS: usize = 10;

/// Step limit of a scripted-expert episode: longer than the evaluation limits,
/// since a demonstration that needed a second grasp attempt is still a good one.
pub const EXPERT_STEP_LIMIT: usize = 400;

/// Step limits of the LIBERO evaluations (after the warm-up), by suite.
pub fn max_steps(suite: &str) -> usize {
    match suite {
        "libero_object" => 280,
        "libero_goal" => 300,
        "libero_10" => 520,
        "libero_90" => 400,
        _ => 220,
    }
}

/// One recorded episode.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// The task, as the worker described it.
    pub task: TaskInfo,
    /// Where it started.
    pub request: ResetRequest,
    /// The observation after the warm-up, before `actions[0]`.
    pub initial: Observation,
    /// `actions[t]`, applied after the warm-up.
    pub actions: Vec<[f64; ACTION_DIM]>,
    /// `observations[t]`: what followed `actions[t]`.
    pub observations: Vec<Observation>,
    /// Whether the goal was reached.
    pub success: bool,
    /// How its frames were drawn.
    pub render: RenderMode,
}

/// Why an expert episode could not be run.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RolloutError {
    /// The simulator failed or refused the reset or a step.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The task's goal is not one the expert can reach.
    #[error("task {task} ({name}): {source}")]
    Goal {
        /// Index of the task in its suite.
        task: usize,
        /// The task's BDDL problem name.
        name: String,
        /// What was wrong.
        source: BddlError,
    },
    /// The goal names an object the simulator does not have.
    #[error(transparent)]
    Expert(#[from] ExpertError),
}

/// Resets to `request` and runs the warm-up; returns the task and the last
/// observation. Only that observation's frames are read, so the reset and the
/// settle steps before it ask for none.
pub fn start(
    env: &mut dyn Env,
    request: &ResetRequest,
) -> Result<(TaskInfo, Observation), EnvError> {
    let (task, _) = env.reset_unseen(request)?;
    for _ in 1..WARMUP_STEPS {
        env.step_unseen(&NOOP)?;
    }
    let obs = env.step(&NOOP)?;
    Ok((task, obs))
}

/// Runs the scripted expert for one episode of at most `limit` steps.
pub fn expert_episode(
    env: &mut dyn Env,
    request: &ResetRequest,
    limit: usize,
) -> Result<Rollout, RolloutError> {
    let (task, first) = start(env, request)?;
    let goals = place_goals(&task.bddl).map_err(|source| RolloutError::Goal {
        task: request.task,
        name: task.task_name.clone(),
        source,
    })?;
    let extents: BTreeMap<String, Extent> = task
        .extents
        .iter()
        .filter_map(|(k, v)| Extent::from_slice(v).map(|e| (k.clone(), e)))
        .collect();
    let mut experts = goals
        .into_iter()
        .map(|g| PickPlace::new(g, &extents))
        .collect::<Result<Vec<_>, _>>()?;
    let mut rollout = Rollout {
        task,
        request: request.clone(),
        initial: first,
        actions: Vec::new(),
        observations: Vec::new(),
        success: false,
        render: env.render_mode(),
    };
    // Goals are reached one after another; the last expert keeps the arm still.
    let mut current = 0;
    loop {
        let obs = rollout.observations.last().unwrap_or(&rollout.initial);
        if rollout.actions.len() >= limit || obs.success {
            break;
        }
        if current + 1 < experts.len() && experts[current].finished() {
            current += 1;
        }
        let before = experts[current].phase();
        let action = experts[current].act(obs);
        if experts[current].phase() != before {
            tracing::debug!(
                step = rollout.actions.len(),
                phase = experts[current].phase(),
                attempt = experts[current].attempts(),
                eef = ?obs.robot.eef_pos,
                "expert"
            );
        }
        let next = env.step(&action)?;
        rollout.actions.push(action);
        rollout.observations.push(next);
    }
    rollout.success = rollout
        .observations
        .last()
        .unwrap_or(&rollout.initial)
        .success;
    Ok(rollout)
}
