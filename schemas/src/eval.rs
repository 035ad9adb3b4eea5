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
}

/// One task's tally.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalTask {
    /// Task index.
    pub task: usize,
    /// Task name.
    pub task_name: String,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes solved.
    pub successes: usize,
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
    /// env_steps / seconds.
    pub env_steps_per_second: f64,
    /// Mean policy latency per step (encoder + world model + retrieval + head), ms.
    pub policy_ms_mean: f64,
    /// Median policy latency, ms.
    pub policy_ms_p50: f64,
    /// 95th percentile policy latency, ms.
    pub policy_ms_p95: f64,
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
    /// Seed.
    pub seed: u64,
    /// Init states run on every task.
    pub init_states: Vec<usize>,
    /// Worker processes.
    pub workers: usize,
    /// The simulator's versions (from the worker's `hello`).
    pub simulator: BTreeMap<String, String>,
    /// Per task.
    pub tasks: Vec<EvalTask>,
    /// Every episode, task by task.
    pub episodes: Vec<EvalEpisode>,
    /// Throughput and latency.
    pub timing: EvalTiming,
    /// Dataset the rollouts were recorded into (`--record`).
    pub recorded_dataset: Option<String>,
    /// Files of the folder, with their sha256.
    pub files: BTreeMap<String, String>,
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
