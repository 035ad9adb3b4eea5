//! What a GRPO run is: its flags, recorded whole in the manifest, compared on
//! `--resume`, and the settings every run shares (recorded in the manifest too).

use serde::{Deserialize, Serialize};

/// How actions reach the simulator (recorded in the manifest).
pub const ACTION_CLIPPING: &str = "a ~ N(head mean, exp(log_std)^2) in z-scored action space; log-probabilities are of a before clipping; the simulator receives clip(a * action_std + action_mean, -1, 1)";
/// libtorch intra-op threads of every rollout thread and of the learner step:
/// fixed, so the sums do not depend on the machine's core count (the rollouts run
/// side by side, one per worker, as in `raidstore eval`).
pub const TORCH_THREADS: i32 = 1;

/// Pins this thread's libtorch intra-op threads to [`TORCH_THREADS`]. libtorch
/// sets a thread's count at the thread's first parallel operation, to whatever
/// count any thread set last; reading the count first makes that happen now, so
/// the count set here stays.
pub(crate) fn pin_torch_threads() {
    let _ = tch::get_num_threads();
    tch::set_num_threads(TORCH_THREADS);
}

/// Which reward the rollouts are scored by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardKind {
    /// Shaped from the task's BDDL goal (see [`crate::grpo::reward`]).
    Shaped,
    /// 1 on success, else 0.
    Sparse,
}

/// A `--reward` that is neither `shaped` nor `sparse`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown reward `{0}`: expected shaped or sparse")]
pub struct UnknownReward(
    /// The value given.
    pub String,
);

impl std::str::FromStr for RewardKind {
    type Err = UnknownReward;
    fn from_str(s: &str) -> Result<Self, UnknownReward> {
        match s {
            "shaped" => Ok(RewardKind::Shaped),
            "sparse" => Ok(RewardKind::Sparse),
            o => Err(UnknownReward(o.to_string())),
        }
    }
}

/// Why a GRPO configuration cannot run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// A group of fewer than 2 rollouts has nothing to compare.
    #[error("--group {0} needs at least 2 rollouts to compare")]
    Group(usize),
    /// No update, no step or no init state to run.
    #[error("--updates, --horizon and --init-states must not be empty")]
    Empty,
    /// A learning rate, KL weight or clip out of range.
    #[error("need --lr > 0, --beta >= 0 and --grad-clip > 0")]
    Rates,
}

/// A GRPO run's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrpoConfig {
    /// The RAID run fine-tuned.
    pub run: String,
    /// LIBERO suite of the task, e.g. `libero_spatial`.
    pub suite: String,
    /// Index of the task within the suite (from 0).
    pub task: usize,
    /// Rollouts per group (from the same init state).
    pub group: usize,
    /// Updates in all (a resumed run continues to this many).
    pub updates: usize,
    /// Steps per rollout after the warm-up.
    pub horizon: usize,
    /// Weight β of the KL(π ‖ π_ref) term of the loss.
    pub beta: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Gradient-norm clip.
    pub grad_clip: f64,
    /// How rollouts are scored: shaped from the BDDL goal, or success only.
    pub reward: RewardKind,
    /// Init states, cycled one per update.
    pub init_states: Vec<usize>,
    /// Seed of the action noise.
    pub seed: u64,
    /// Height and width of the simulator's frames, in pixels.
    pub image_size: u32,
    /// Checkpoint every this many updates (and at the end).
    pub checkpoint_every: usize,
    /// How the simulator draws its frames (`auto`: as the bank's were drawn).
    #[serde(default)]
    pub render: crate::render::RenderChoice,
}

impl GrpoConfig {
    /// Why the configuration cannot run, if it cannot.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.group < 2 {
            return Err(ConfigError::Group(self.group));
        }
        if self.updates == 0 || self.horizon == 0 || self.init_states.is_empty() {
            return Err(ConfigError::Empty);
        }
        if !(self.lr > 0.0 && self.beta >= 0.0 && self.grad_clip > 0.0) {
            return Err(ConfigError::Rates);
        }
        Ok(())
    }

    /// The fields in which `other` differs from this one, by name (the update
    /// count may differ: a resume continues to a new total).
    pub fn differences(&self, other: &GrpoConfig) -> Vec<String> {
        let (a, b) = (
            serde_json::to_value(self).expect("config serialises"),
            serde_json::to_value(other).expect("config serialises"),
        );
        let (a, b) = (
            a.as_object().expect("object"),
            b.as_object().expect("object"),
        );
        a.iter()
            .filter(|(k, _)| k.as_str() != "updates")
            .filter(|(k, v)| b.get(*k) != Some(v))
            .map(|(k, v)| {
                format!(
                    "{k}: {v} (saved) vs {} (now)",
                    b.get(k).unwrap_or(&serde_json::Value::Null)
                )
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> GrpoConfig {
        GrpoConfig {
            run: "r".into(),
            suite: "libero_spatial".into(),
            task: 0,
            group: 4,
            updates: 200,
            horizon: 150,
            beta: 0.08,
            lr: 1e-5,
            grad_clip: 0.5,
            reward: RewardKind::Shaped,
            init_states: (0..50).collect(),
            seed: 0,
            image_size: 128,
            checkpoint_every: 10,
            render: crate::render::RenderChoice::Auto,
        }
    }

    #[test]
    fn differences_name_the_field_and_ignore_the_update_count() {
        let a = config();
        let mut b = config();
        b.updates = 400;
        assert!(a.differences(&b).is_empty());
        b.beta = 0.04;
        let d = a.differences(&b);
        assert_eq!(d.len(), 1);
        assert!(d[0].starts_with("beta: 0.08"), "{d:?}");
        assert!(a.validate().is_ok());
        b.group = 1;
        assert_eq!(b.validate(), Err(ConfigError::Group(1)));
        assert!("dense".parse::<RewardKind>().is_err());
    }
}
