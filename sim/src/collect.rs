//! `raidstore sim collect`: scripted-expert demonstrations in the real simulator,
//! with both cameras, on N workers; per-task success rates; the kept rollouts
//! written as robomimic files (one per task) for the ingest path.

use crate::env::{Timeouts, WorkerEnv};
use crate::install::{WorkerKind, WorkerScripts};
use crate::pool::{run_parallel, threads_for};
use crate::progress::EpisodeBar;
use crate::record::{recording_cameras, write_task_file, RecordError};
use crate::render::RenderMode;
use crate::rollout::{expert_episode, Rollout, RolloutError, EXPERT_STEP_LIMIT};
use crate::ResetRequest;
use raid_schemas::Shard;
use raid_store::user_file::OutputGuard;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What to collect.
#[derive(Debug, Clone)]
pub struct CollectOptions {
    /// Suite, e.g. `libero_spatial`.
    pub suite: String,
    /// Task indices.
    pub tasks: Vec<usize>,
    /// Init states tried per task, in order; the first `episodes` of them are run.
    pub init_states: Vec<usize>,
    /// Episodes per task.
    pub episodes: usize,
    /// Frame size of both cameras.
    pub image_size: u32,
    /// How the frames are drawn (recorded in every episode's attrs).
    pub render: RenderMode,
    /// Worker processes side by side.
    pub workers: usize,
    /// Step limit of one episode.
    pub step_limit: usize,
    /// Keep failed rollouts too.
    pub keep_failures: bool,
    /// The worker's Python.
    pub python: PathBuf,
    /// Draw a progress bar.
    pub progress: bool,
    /// The part of the tasks this run collects: every N-th of the list, from I.
    /// A task stays whole, so its file is the one an unsharded run writes.
    pub shard: Shard,
}

/// One attempted episode.
#[derive(Debug)]
pub struct Attempt {
    /// Index of the task in the suite.
    pub task: usize,
    /// Index of the init state the episode started from.
    pub init_state: usize,
    /// The rollout, or why there is none (a worker fault, a goal the expert cannot read).
    pub outcome: Result<Rollout, RolloutError>,
}

impl Attempt {
    /// Whether the expert solved it.
    pub fn solved(&self) -> bool {
        matches!(&self.outcome, Ok(r) if r.success)
    }
}

/// How the expert did on one task: episodes attempted and solved, and the
/// failures that were not the expert's.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskTally {
    /// Index of the task in the suite.
    pub task: usize,
    /// Task name (empty when no episode reached the simulator).
    pub task_name: String,
    /// Episodes attempted.
    pub attempted: usize,
    /// Episodes solved.
    pub solved: usize,
    /// Episodes that failed for a reason other than the expert (worker faults).
    pub errors: Vec<String>,
}

/// A finished collection.
#[derive(Debug)]
pub struct Collection {
    /// Every attempt, task by task, in init-state order.
    pub attempts: Vec<Attempt>,
    /// Wall time of the collection, in seconds.
    pub seconds: f64,
}

/// Why a collection could not run at all.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    /// Nothing to do.
    #[error("need at least one task, one episode and as many init states (got {tasks} tasks, {episodes} episodes, {inits} init states)")]
    Empty {
        /// Tasks asked for.
        tasks: usize,
        /// Episodes asked for per task.
        episodes: usize,
        /// Init states given to draw them from.
        inits: usize,
    },
    /// The worker scripts could not be unpacked.
    #[error("cannot unpack the simulator worker: {0}")]
    Unpack(std::io::Error),
    /// The simulator is not installed, or refused the request as a whole.
    #[error(transparent)]
    Env(#[from] crate::EnvError),
    /// A file could not be written.
    #[error(transparent)]
    Record(#[from] RecordError),
}

/// Runs the scripted expert on every task and init state asked for.
pub fn collect(opts: &CollectOptions) -> Result<Collection, CollectError> {
    if opts.tasks.is_empty() || opts.episodes == 0 || opts.init_states.len() < opts.episodes {
        return Err(CollectError::Empty {
            tasks: opts.tasks.len(),
            episodes: opts.episodes,
            inits: opts.init_states.len(),
        });
    }
    let started = std::time::Instant::now();
    let tasks = shard_tasks(&opts.tasks, opts.shard);
    if tasks.is_empty() {
        return Ok(Collection {
            attempts: Vec::new(),
            seconds: 0.0,
        });
    }
    let scripts = WorkerScripts::unpack().map_err(CollectError::Unpack)?;
    let jobs: Vec<ResetRequest> = tasks
        .iter()
        .flat_map(|&task| {
            opts.init_states[..opts.episodes]
                .iter()
                .map(move |&init_state| (task, init_state))
        })
        .map(|(task, init_state)| ResetRequest {
            suite: opts.suite.clone(),
            task,
            init_state,
            cameras: recording_cameras(),
            size: opts.image_size,
        })
        .collect();
    let bar = EpisodeBar::new(jobs.len(), opts.progress, "solved");
    let workers = threads_for(opts.workers, jobs.len());
    let attempts = run_parallel(
        &jobs,
        workers,
        |_| -> Result<WorkerEnv, CollectError> {
            let spec = scripts.spec(WorkerKind::Libero, &opts.python, vec![], workers);
            let mut env = WorkerEnv::new(spec, Timeouts::default()).with_render(opts.render);
            env.hello()?;
            Ok(env)
        },
        |env, req| Attempt {
            task: req.task,
            init_state: req.init_state,
            outcome: expert_episode(env, req, opts.step_limit),
        },
        |_, a| bar.finished(a.solved()),
    )?;
    bar.done();
    // A request the simulator refuses as a whole (unknown task, init state out of
    // range, no install) fails the collection rather than counting as unsolved.
    if let Some(e) = attempts.iter().find_map(|a| match &a.outcome {
        Err(RolloutError::Env(e)) if e.is_request_error() => Some(e.clone()),
        _ => None,
    }) {
        return Err(CollectError::Env(e));
    }
    Ok(Collection {
        attempts,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The tasks of `tasks` that `shard` collects: those at its positions.
pub fn shard_tasks(tasks: &[usize], shard: Shard) -> Vec<usize> {
    tasks
        .iter()
        .enumerate()
        .filter(|(i, _)| shard.owns_position(*i))
        .map(|(_, &t)| t)
        .collect()
}

impl Collection {
    /// Per-task tallies, in task order.
    pub fn tallies(&self) -> Vec<TaskTally> {
        let mut by_task: BTreeMap<usize, TaskTally> = BTreeMap::new();
        for a in &self.attempts {
            let t = by_task.entry(a.task).or_insert_with(|| TaskTally {
                task: a.task,
                task_name: String::new(),
                attempted: 0,
                solved: 0,
                errors: Vec::new(),
            });
            t.attempted += 1;
            t.solved += usize::from(a.solved());
            match &a.outcome {
                Ok(r) => t.task_name.clone_from(&r.task.task_name),
                Err(e) => t.errors.push(format!("init state {}: {e}", a.init_state)),
            }
        }
        by_task.into_values().collect()
    }

    /// The rollouts kept: the solved ones, and the failed ones when `keep_failures`.
    pub fn kept(&self, keep_failures: bool) -> Vec<&Rollout> {
        self.attempts
            .iter()
            .filter_map(|a| a.outcome.as_ref().ok())
            .filter(|r| r.success || keep_failures)
            .filter(|r| !r.actions.is_empty())
            .collect()
    }

    /// Writes the kept rollouts into `dir` (checked by `guard`), one file per task;
    /// returns the paths.
    pub fn write(
        &self,
        guard: &OutputGuard,
        dir: &Path,
        keep_failures: bool,
        provenance: &[(String, String)],
    ) -> Result<Vec<PathBuf>, CollectError> {
        write_rollouts(guard, dir, &self.kept(keep_failures), provenance)
    }
}

/// Writes `rollouts` into `dir` (created; checked by `guard`, as each file is), one
/// robomimic file per task, tasks in order; returns the paths.
pub fn write_rollouts(
    guard: &OutputGuard,
    dir: &Path,
    rollouts: &[&Rollout],
    provenance: &[(String, String)],
) -> Result<Vec<PathBuf>, CollectError> {
    let folder = |source| RecordError::Folder {
        path: dir.to_path_buf(),
        source,
    };
    let resolved = guard
        .output_path(dir)
        .map_err(|e| RecordError::Write(e.into()))?;
    std::fs::create_dir_all(&resolved).map_err(folder)?;
    let mut by_task: BTreeMap<usize, Vec<&Rollout>> = BTreeMap::new();
    for r in rollouts {
        by_task.entry(r.request.task).or_default().push(r);
    }
    by_task
        .values()
        .map(|rs| Ok(write_task_file(guard, &resolved, rs, provenance)?))
        .collect()
}

/// The default step limit of an expert episode.
pub const DEFAULT_STEP_LIMIT: usize = EXPERT_STEP_LIMIT;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_deal_out_whole_tasks_by_position() {
        let tasks = [3, 4, 5, 6, 7, 8, 9];
        let of = |i| shard_tasks(&tasks, Shard::new(i, 3).unwrap());
        assert_eq!(
            (of(0), of(1), of(2)),
            (vec![3, 6, 9], vec![4, 7], vec![5, 8])
        );
        assert_eq!(shard_tasks(&tasks, Shard::WHOLE), tasks.to_vec());
        assert!(shard_tasks(&[1], Shard::new(1, 2).unwrap()).is_empty());
    }
}
