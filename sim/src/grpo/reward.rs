//! Rewards of GRPO rollouts. Shaped, from the task's BDDL goal: −0.5 · the
//! distance from the goal object to the end effector, +0.5 while the object is
//! lifted (3 cm above its rest height measured at reset, not the reference's fixed
//! z > 0.9, which a resting bowl at 0.898 meets on a 2 mm bump), the environment's
//! reward, and +10 on success. Sparse: 1 on success.

use crate::env::Observation;
use crate::grpo::config::RewardKind;

/// Height above rest that counts as lifted, in metres.
pub const LIFT_MARGIN: f64 = 0.03;
/// Weight of the distance term.
const DISTANCE_WEIGHT: f64 = 0.5;
/// Bonus per step while lifted.
const LIFT_BONUS: f64 = 0.5;
/// Bonus on success.
const SUCCESS_BONUS: f64 = 10.0;

/// Scores the steps of one rollout.
#[derive(Debug, Clone)]
pub struct Reward {
    kind: RewardKind,
    object: String,
    rest_z: f64,
}

impl Reward {
    /// A reward for moving `object`, whose rest height is read from `initial`.
    pub fn new(kind: RewardKind, object: &str, initial: &Observation) -> Reward {
        let rest_z = initial.objects.get(object).map_or(0.0, |p| p.pos[2]);
        Reward {
            kind,
            object: object.into(),
            rest_z,
        }
    }

    /// The reward of the step that led to `obs`.
    pub fn step(&self, obs: &Observation) -> f64 {
        match self.kind {
            RewardKind::Sparse => f64::from(u8::from(obs.success)),
            RewardKind::Shaped => {
                let mut r = obs.reward;
                if let Some(p) = obs.objects.get(&self.object) {
                    let e = obs.robot.eef_pos;
                    let d = ((p.pos[0] - e[0]).powi(2)
                        + (p.pos[1] - e[1]).powi(2)
                        + (p.pos[2] - e[2]).powi(2))
                    .sqrt();
                    r -= DISTANCE_WEIGHT * d;
                    if p.pos[2] > self.rest_z + LIFT_MARGIN {
                        r += LIFT_BONUS;
                    }
                }
                if obs.success {
                    r += SUCCESS_BONUS;
                }
                r
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Pose, RobotState};
    use std::collections::BTreeMap;

    fn obs(bowl_z: f64, eef: [f64; 3], success: bool) -> Observation {
        Observation {
            step: 0,
            robot: RobotState {
                joint_pos: vec![0.0; 7],
                eef_pos: eef,
                eef_quat: [0.0, 0.0, 0.0, 1.0],
                gripper_qpos: [0.0; 2],
            },
            objects: BTreeMap::from([(
                "bowl".to_string(),
                Pose {
                    pos: [0.0, 0.0, bowl_z],
                    quat: [0.0, 0.0, 0.0, 1.0],
                },
            )]),
            frames: BTreeMap::new(),
            sim_state: Vec::new(),
            reward: f64::from(u8::from(success)),
            done: success,
            success,
        }
    }

    #[test]
    fn a_two_millimetre_bump_is_not_a_lift() {
        let rest = obs(0.898, [0.0, 0.0, 1.0], false);
        let r = Reward::new(RewardKind::Shaped, "bowl", &rest);
        let bump = r.step(&obs(0.900, [0.0, 0.0, 0.900], false));
        let lifted = r.step(&obs(0.940, [0.0, 0.0, 0.940], false));
        assert!((bump - 0.0).abs() < 1e-9, "{bump}");
        assert!((lifted - 0.5).abs() < 1e-9, "{lifted}");
        let far = r.step(&obs(0.898, [0.0, 0.0, 1.098], false));
        assert!((far + 0.1).abs() < 1e-9, "{far}");
        let won = r.step(&obs(0.898, [0.0, 0.0, 0.898], true));
        assert!((won - 11.0).abs() < 1e-9, "{won}");
        let sparse = Reward::new(RewardKind::Sparse, "bowl", &rest);
        assert_eq!(sparse.step(&obs(0.95, [0.0; 3], false)), 0.0);
        assert_eq!(sparse.step(&obs(0.95, [0.0; 3], true)), 1.0);
    }
}
