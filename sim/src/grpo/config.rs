//! What a GRPO run is: its flags, recorded whole in the manifest, compared on
//! `--resume`.

use serde::{Deserialize, Serialize};

/// Which reward the rollouts are scored by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardKind {
    /// Shaped from the task's BDDL goal (see [`crate::grpo::reward`]).
    Shaped,
    /// 1 on success, else 0.
    Sparse,
}

impl std::str::FromStr for RewardKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "shaped" => Ok(RewardKind::Shaped),
            "sparse" => Ok(RewardKind::Sparse),
            o => Err(format!("unknown reward `{o}`: expected shaped or sparse")),
        }
    }
}

/// A GRPO run's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrpoConfig {
    /// The RAID run fine-tuned.
    pub run: String,
    /// Suite.
    pub suite: String,
    /// Task index.
    pub task: usize,
    /// Rollouts per group (from the same init state).
    pub group: usize,
    /// Updates in all (a resumed run continues to this many).
    pub updates: usize,
    /// Steps per rollout after the warm-up.
    pub horizon: usize,
    /// KL weight.
    pub beta: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Gradient-norm clip.
    pub grad_clip: f64,
    /// The reward.
    pub reward: RewardKind,
    /// Init states, cycled one per update.
    pub init_states: Vec<usize>,
    /// Seed of the action noise.
    pub seed: u64,
    /// Frame size.
    pub image_size: u32,
    /// Checkpoint every this many updates (and at the end).
    pub checkpoint_every: usize,
    /// How the simulator draws its frames (`auto`: as the bank's were drawn).
    #[serde(default)]
    pub render: crate::render::RenderChoice,
}

impl GrpoConfig {
    /// Why the configuration cannot run, if it cannot.
    pub fn validate(&self) -> Result<(), String> {
        if self.group < 2 {
            return Err(format!(
                "--group {} needs at least 2 rollouts to compare",
                self.group
            ));
        }
        if self.updates == 0 || self.horizon == 0 || self.init_states.is_empty() {
            return Err("--updates, --horizon and --init-states must not be empty".into());
        }
        if !(self.lr > 0.0 && self.beta >= 0.0 && self.grad_clip > 0.0) {
            return Err("need --lr > 0, --beta >= 0 and --grad-clip > 0".into());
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
        assert!(b.validate().is_err());
    }
}
