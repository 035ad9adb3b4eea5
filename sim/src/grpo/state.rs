//! What a GRPO run carries between updates and into its folder: the per-update
//! log, the best weights by each score, the checkpoint generation its manifest
//! lists, and the manifest itself; made fresh, or again from what `--resume`
//! reads back.

use crate::grpo::config::{GrpoConfig, ACTION_CLIPPING, TORCH_THREADS};
use crate::grpo::files::GRPO_KIND;
use crate::policy::PolicySource;
use crate::timing::StepTimes;
use raid_schemas::eval::RenderRecord;
use raid_schemas::ids::sha256_hex;
use raid_schemas::run::{GrpoSummary, RunBank, RunMetrics, RunRetrieval, RunTiming, RUN_FORMAT};
use raid_schemas::{RunId, RunManifest};
use raid_train::checkpoint::Tensors;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;

/// One update, as logged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpdateRecord {
    /// Update, from 1.
    pub update: usize,
    /// Index of the init state all of the group's rollouts started from.
    pub init_state: usize,
    /// Each rollout's return.
    pub returns: Vec<f64>,
    /// Mean of the group's returns.
    pub mean_reward: f64,
    /// Highest of the group's returns.
    pub max_reward: f64,
    /// Share of rollouts that succeeded.
    pub success_rate: f64,
    /// Mean KL(π ‖ π_ref) over the visited states.
    pub kl: f64,
    /// The learner's loss: policy-gradient term, β·KL and the log_std penalty.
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

/// The best weights so far by one score: the weights the rollouts that earned it
/// acted with.
#[derive(Clone)]
pub(crate) struct Best {
    /// The mean reward or the success rate they earned.
    pub(super) score: f64,
    /// The update (from 1) whose rollouts earned it.
    pub(super) update: usize,
    /// The head's weights those rollouts acted with.
    pub(super) weights: Tensors,
}

/// The best a manifest's summary records (`score` at `update`, with the saved
/// `weights`), or none when no update ran (update 0: every one so far was
/// skipped), as in the run had it not been interrupted.
pub(super) fn restored_best(weights: Tensors, score: f64, update: usize) -> Option<Best> {
    (update > 0).then_some(Best {
        score,
        update,
        weights,
    })
}

/// What `--resume` reads back from the generation a manifest lists.
pub(crate) struct SavedState {
    /// The checkpoint generation it was read from.
    pub generation: u64,
    /// Weights after the last update.
    pub last: Tensors,
    /// Adam moments and step count (see [`crate::grpo::learner::Learner::optimizer_state`]).
    pub optimizer: Tensors,
    /// Weights of the best mean reward.
    pub best_reward: Tensors,
    /// Weights of the best success rate.
    pub best_success: Tensors,
    /// Every update logged so far.
    pub log: Vec<UpdateRecord>,
}

/// What a run carries between updates and into its folder.
pub(crate) struct RunState {
    pub(super) id: RunId,
    pub(super) log: Vec<UpdateRecord>,
    pub(super) best_reward: Option<Best>,
    pub(super) best_success: Option<Best>,
    pub(super) started: Instant,
    /// The checkpoint generation the run folder's manifest lists (0: none yet).
    pub(super) generation: u64,
    /// The files that manifest lists (removed once the next one is in).
    pub(super) files: BTreeMap<String, String>,
    /// How frames are drawn, and where this process's steps spent their time.
    pub(super) clock: RolloutClock,
}

/// How a GRPO run's frames are drawn and where its rollout steps' time goes.
#[derive(Default)]
pub(crate) struct RolloutClock {
    /// The render decision, as the manifest records it.
    pub(super) render: RenderRecord,
    /// The workers' calls, summed.
    pub(super) times: StepTimes,
    /// Time in the policy (head input and mean) over `policy_steps`, ms.
    pub(super) policy_ms: f64,
    /// Rollout steps the policy acted in.
    pub(super) policy_steps: usize,
}

impl RolloutClock {
    /// Adds a rollout's policy time: `ms` over `steps` steps.
    pub(super) fn add_policy(&mut self, ms: f64, steps: usize) {
        self.policy_ms += ms;
        self.policy_steps += steps;
    }
}

impl RunState {
    /// A new run of `source`'s policy, with a fresh id and nothing done.
    pub(super) fn fresh(source: &PolicySource, c: &GrpoConfig) -> RunState {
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
        RunState::started(id)
    }

    /// Run `id` with nothing done yet, its clock started now.
    pub(super) fn started(id: RunId) -> RunState {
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

    /// The run manifest `m` lists, continued from what was read back of it.
    pub(super) fn resumed(m: RunManifest, saved: SavedState) -> RunState {
        let summary = m.grpo.as_ref();
        RunState {
            id: m.id.clone(),
            best_reward: summary.and_then(|s| {
                restored_best(saved.best_reward, s.best_mean_reward, s.best_reward_update)
            }),
            best_success: summary.and_then(|s| {
                restored_best(
                    saved.best_success,
                    s.best_success_rate,
                    s.best_success_update,
                )
            }),
            log: saved.log,
            started: Instant::now(),
            generation: saved.generation,
            files: m.files,
            clock: RolloutClock::default(),
        }
    }

    /// Logs `record`, keeping `weights` (those its rollouts acted with, which
    /// earned its scores) if they beat the best so far.
    pub(super) fn log_update(&mut self, record: UpdateRecord, weights: &Tensors) -> &UpdateRecord {
        self.observe(&record, weights);
        self.log.push(record);
        self.log.last().expect("just logged")
    }

    /// Keeps `weights` if `record`'s scores beat the best so far.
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

    /// Records that the manifest of `generation`, listing `files`, is now the
    /// run's; returns the files the previous one listed.
    pub(super) fn committed(
        &mut self,
        generation: u64,
        files: BTreeMap<String, String>,
    ) -> BTreeMap<String, String> {
        self.generation = generation;
        std::mem::replace(&mut self.files, files)
    }

    /// The run's manifest as of now.
    pub(super) fn manifest(&self, source: &PolicySource, c: &GrpoConfig) -> RunManifest {
        let m = &source.bank.manifest;
        let br = self.best_reward.as_ref();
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
            grpo: Some(self.summary(source)),
        }
    }

    /// The manifest's GRPO section as of now.
    fn summary(&self, source: &PolicySource) -> GrpoSummary {
        let (br, bs) = (self.best_reward.as_ref(), self.best_success.as_ref());
        GrpoSummary {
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
        }
    }

    /// The best weights by mean reward and by success, if any update ran.
    pub(crate) fn bests(&self) -> (Option<&Tensors>, Option<&Tensors>) {
        (
            self.best_reward.as_ref().map(|b| &b.weights),
            self.best_success.as_ref().map(|b| &b.weights),
        )
    }
}
