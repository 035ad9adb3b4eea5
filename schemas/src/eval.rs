//! `runs/<eval_id>/manifest.json` of a closed-loop evaluation (`kind = "eval"`):
//! what was evaluated (run, checkpoint hash, bank, world model, seed, init
//! states), every episode, and each task's success rate with its Wilson interval.

use crate::ids::{BankId, RunId};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Layout version of [`EvalManifest`].
pub const EVAL_FORMAT: u32 = 1;
/// The `kind` of evaluation manifests.
pub const EVAL_KIND: &str = "eval";

/// One episode's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalEpisode {
    /// Task index.
    pub task: usize,
    /// Init state index.
    pub init_state: usize,
    /// Whether the task was solved.
    pub success: bool,
    /// Policy steps taken (after the warm-up).
    pub steps: usize,
    /// Sum of the environment's rewards.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Why the episode failed without an answer from the policy (a worker crash,
    /// a timeout); `None` when it ran to success or the step limit.
    pub failure: Option<String>,
    /// sha256 of the episode's actions (f64 little-endian, step by step).
    pub actions_sha256: String,
    /// Times the episode was run again on a fresh worker after a worker fault
    /// (at most once); an episode still faulted after it is left out of the rate.
    #[serde(default)]
    pub reruns: usize,
}

/// One task's tally.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalTask {
    /// Task index.
    pub task: usize,
    /// The suite's name of the task, as its demo files are named (`<name>_demo.hdf5`).
    pub task_name: String,
    /// Episodes in the rate (run to success or the step limit).
    pub episodes: usize,
    /// Episodes solved.
    pub successes: usize,
    /// Episodes lost to worker faults twice, left out of the rate.
    #[serde(default)]
    pub faulted: usize,
    /// successes / episodes.
    pub success_rate: f64,
    /// Wilson 95% interval, low end.
    pub wilson_low: f64,
    /// Wilson 95% interval, high end.
    pub wilson_high: f64,
}

/// What was evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSubject {
    /// The trained run.
    pub run_id: RunId,
    /// Its model (`raid`, `direct`, `knn`).
    pub model: String,
    /// sha256 of its checkpoint file.
    pub checkpoint_sha256: String,
    /// Bank retrieved from, pinned by id.
    pub bank_name: String,
    /// Bank snapshot id.
    pub bank_id: BankId,
    /// Encoder of the features.
    pub encoder_id: String,
    /// World model (`knn`, `forward:RUN`, `onnx:SPEC`).
    pub world_model: String,
}

/// Throughput and latency.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalTiming {
    /// Wall time of the episodes.
    pub seconds: f64,
    /// Environment steps, warm-up included.
    pub env_steps: usize,
    /// Environment steps per wall second (`env_steps / seconds`).
    pub env_steps_per_second: f64,
    /// Mean policy latency per step (encoder + world model + retrieval + head), ms.
    pub policy_ms_mean: f64,
    /// Median policy latency, ms.
    pub policy_ms_p50: f64,
    /// 95th percentile policy latency, ms.
    pub policy_ms_p95: f64,
    /// Where a step's time goes.
    #[serde(default)]
    pub per_step: StepTiming,
}

/// A step's time, split so that the next bottleneck is visible: means per
/// environment step in milliseconds. `render` and `physics` are measured inside
/// the worker; `ipc` is the rest of each call's round trip (framing, pipes,
/// observation packing); `policy` is the policy's act (encoder, world model,
/// retrieval, head), over the policy's steps.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepTiming {
    /// Environment steps measured (resets and settle steps included).
    pub env_steps: usize,
    /// Drawing frames, ms per step.
    pub render_ms: f64,
    /// Physics, the controller and LIBERO's bookkeeping, ms per step.
    pub physics_ms: f64,
    /// The policy, ms per policy step.
    pub policy_ms: f64,
    /// The rest of the round trip to the worker, ms per step.
    pub ipc_ms: f64,
    /// Seconds spent building environments (a task's first reset in each
    /// worker), in all; not part of any step's time.
    #[serde(default)]
    pub setup_s: f64,
}

/// How the simulator drew its frames, and whether that matches the bank's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderRecord {
    /// The mode the simulator ran in: `fast` or `faithful`.
    pub mode: String,
    /// What was asked for: `fast`, `faithful` or `auto`.
    pub requested: String,
    /// The render modes of the bank's episodes.
    pub bank_modes: Vec<String>,
    /// Why the bank's frames and the deployed frames differ, when they do.
    pub warning: Option<String>,
}

impl Default for RenderRecord {
    /// What manifests from before render modes ran in: LIBERO's defaults.
    fn default() -> Self {
        RenderRecord {
            mode: "faithful".into(),
            requested: "faithful".into(),
            bank_modes: Vec::new(),
            warning: None,
        }
    }
}

/// The manifest of an evaluation, written last.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalManifest {
    /// Layout version ([`EVAL_FORMAT`]).
    pub format: u32,
    /// Eval id (the folder name under `runs/`).
    pub id: RunId,
    /// Always [`EVAL_KIND`].
    pub kind: String,
    /// When it finished (RFC 3339, UTC).
    pub created_at: String,
    /// raidstore version that ran it.
    pub raidstore_version: String,
    /// What was evaluated.
    pub subject: EvalSubject,
    /// Suite, e.g. `libero_spatial`.
    pub suite: String,
    /// Step limit after the warm-up.
    pub max_steps: usize,
    /// Seed recorded for the run (the deployed policy acts with its mean).
    pub seed: u64,
    /// Init states run on every task.
    pub init_states: Vec<usize>,
    /// Worker processes.
    pub workers: usize,
    /// The simulator's versions (from the worker's `hello`).
    pub simulator: BTreeMap<String, String>,
    /// How the frames were drawn.
    #[serde(default)]
    pub render: RenderRecord,
    /// Success tally of each task, in task order.
    pub tasks: Vec<EvalTask>,
    /// Every episode, task by task.
    pub episodes: Vec<EvalEpisode>,
    /// Throughput and latency.
    pub timing: EvalTiming,
    /// Dataset the rollouts were recorded into (`--record`).
    pub recorded_dataset: Option<String>,
    /// Whether init states the policy had seen were allowed
    /// (`--allow-seen-init-states`; false in manifests from before the check).
    #[serde(default)]
    pub allow_seen_init_states: bool,
    /// The init states run that the policy had seen (only when allowed).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seen_init_states: Vec<EvalSeenInitState>,
    /// Files of the folder, with their sha256.
    pub files: BTreeMap<String, String>,
}

/// An init state the policy had seen: the bank's demos started from it, or a GRPO
/// run's updates trained on it. Evaluated from it, the kNN world model replays them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSeenInitState {
    /// Task index.
    pub task: usize,
    /// Init state index.
    pub init_state: usize,
    /// Where it was seen (a bank's episode, a GRPO run's updates), for humans.
    pub seen_in: Vec<String>,
}

/// The Wilson score interval of `successes` in `n` trials at 95% (z = 1.96).
pub fn wilson_interval(successes: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let n = n as f64;
    let p = successes as f64 / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn wilson_matches_known_values() {
        // 8/10: the textbook interval is [0.490, 0.943].
        let (lo, hi) = wilson_interval(8, 10);
        assert!(
            (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_interval(0, 5);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.4345).abs() < 1e-3, "{hi}");
        assert_eq!(wilson_interval(0, 0), (0.0, 1.0));
    }

    proptest! {
        #[test]
        fn wilson_contains_the_rate(n in 1usize..500, frac in 0.0f64..=1.0) {
            let s = ((n as f64) * frac).round() as usize;
            let (lo, hi) = wilson_interval(s, n);
            let p = s as f64 / n as f64;
            prop_assert!(0.0 <= lo && lo <= p + 1e-12 && p <= hi + 1e-12 && hi <= 1.0);
        }
    }
}
