//! The scripted expert: a pick-and-place controller on the object poses the
//! simulator reports. It reads which object goes where from the task's BDDL goal
//! and the objects' sizes from the worker, moves above the object, yaws the hand so
//! the fingers straddle the object's wall, descends, closes, lifts clear of
//! everything, carries it over the target, lowers it and lets go. A grasp that
//! stalls (something in the way) or comes up empty is retried about the other
//! axis or side, up to [`GRASP_AXES`] attempts.

use crate::bddl::PlaceGoal;
use crate::env::{Observation, ACTION_DIM};
use std::collections::BTreeMap;

/// Grasp directions in the table plane, in the order they are tried: the finger
/// closing axis and the side of the object the hand comes down on.
pub const GRASP_AXES: [[f64; 2]; 4] = [[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]];

/// Position gain: metres of error to action units (1.0 = the controller's 5 cm).
const GAIN: f64 = 10.0;
/// Rotation gain: radians of error to action units (1.0 = 0.5 rad).
const ROT_GAIN: f64 = 2.0;
/// How far inside the object's half-width the hand centre comes down (m).
const INSET: f64 = 0.012;
/// How far below the object's top the fingertips close (m).
const DEPTH: f64 = 0.025;
/// Clearance above the target when the object is let go (m).
const RELEASE_CLEARANCE: f64 = 0.015;
/// Steps the gripper gets to close or open.
const GRIP_STEPS: usize = 12;
/// Steps a descent may take before the attempt counts as stalled.
const DESCENT_STEPS: usize = 60;
/// Steps without progress after which a descent counts as blocked.
const STALL_STEPS: usize = 8;
/// Steps to get above the grasp point before trying the next axis.
const ABOVE_STEPS: usize = 80;

/// An object's collision box as offsets from its position: `[lo; 3]`, `[hi; 3]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extent {
    /// Lowest corner, relative to the position.
    pub lo: [f64; 3],
    /// Highest corner, relative to the position.
    pub hi: [f64; 3],
}

impl Extent {
    /// From the worker's `[lo_x, lo_y, lo_z, hi_x, hi_y, hi_z]`.
    pub fn from_slice(v: &[f64]) -> Option<Extent> {
        (v.len() == 6).then(|| Extent {
            lo: [v[0], v[1], v[2]],
            hi: [v[3], v[4], v[5]],
        })
    }

    fn half_width(&self, axis: [f64; 2]) -> f64 {
        let hx = (self.hi[0] - self.lo[0]) / 2.0;
        let hy = (self.hi[1] - self.lo[1]) / 2.0;
        (axis[0].abs() * hx + axis[1].abs() * hy).max(0.0)
    }

    fn height(&self) -> f64 {
        self.hi[2] - self.lo[2]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Above,
    Descend,
    Close,
    Lift,
    Carry,
    Lower,
    Release,
    Retreat,
    Rest,
}

/// Why the expert cannot run a task.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExpertError {
    /// The goal names an object the simulator does not report.
    #[error("goal object `{0}` is not among the simulator's objects ({1})")]
    UnknownObject(String, String),
}

/// One episode of scripted pick-and-place.
#[derive(Debug, Clone)]
pub struct PickPlace {
    goal: PlaceGoal,
    object: Extent,
    target: Extent,
    phase: Phase,
    in_phase: usize,
    attempt: usize,
    start_pos: [f64; 3],
    lift_z: f64,
    hold: [f64; 3],
    best_err: f64,
    improved_at: usize,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// Columns of the rotation matrix of a unit quaternion (x, y, z, w).
fn axes(q: [f64; 4]) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let [x, y, z, w] = q;
    let c0 = [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y + z * w),
        2.0 * (x * z - y * w),
    ];
    let c1 = [
        2.0 * (x * y - z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z + x * w),
    ];
    let c2 = [
        2.0 * (x * z + y * w),
        2.0 * (y * z - x * w),
        1.0 - 2.0 * (x * x + y * y),
    ];
    (c0, c1, c2)
}

impl PickPlace {
    /// An expert for `goal`, given every object's extent (from the reset).
    pub fn new(goal: PlaceGoal, extents: &BTreeMap<String, Extent>) -> Result<Self, ExpertError> {
        let known = || extents.keys().cloned().collect::<Vec<_>>().join(", ");
        let object = *extents
            .get(&goal.object)
            .ok_or_else(|| ExpertError::UnknownObject(goal.object.clone(), known()))?;
        let target = *extents
            .get(&goal.target)
            .ok_or_else(|| ExpertError::UnknownObject(goal.target.clone(), known()))?;
        Ok(PickPlace {
            goal,
            object,
            target,
            phase: Phase::Above,
            in_phase: 0,
            attempt: 0,
            start_pos: [0.0; 3],
            lift_z: 0.0,
            hold: [0.0; 3],
            best_err: f64::INFINITY,
            improved_at: 0,
        })
    }

    /// Whether the object has been let go over the target (or every attempt failed).
    pub fn finished(&self) -> bool {
        self.phase == Phase::Rest
    }

    /// The current phase, for logs (`above`, `descend`, `close`, `lift`, `carry`,
    /// `lower`, `release`, `retreat`, `rest`).
    pub fn phase(&self) -> &'static str {
        match self.phase {
            Phase::Above => "above",
            Phase::Descend => "descend",
            Phase::Close => "close",
            Phase::Lift => "lift",
            Phase::Carry => "carry",
            Phase::Lower => "lower",
            Phase::Release => "release",
            Phase::Retreat => "retreat",
            Phase::Rest => "rest",
        }
    }

    /// Grasp attempts started so far (1 on the first).
    pub fn attempts(&self) -> usize {
        self.attempt + 1
    }

    fn axis(&self) -> [f64; 2] {
        GRASP_AXES[self.attempt % GRASP_AXES.len()]
    }

    /// Where the hand centre goes to grasp, relative to the object's position.
    fn grasp_offset(&self) -> [f64; 3] {
        let u = self.axis();
        let r = (self.object.half_width(u) - INSET).max(0.0);
        [u[0] * r, u[1] * r, self.object.hi[2] - DEPTH]
    }

    fn enter(&mut self, phase: Phase) {
        self.phase = phase;
        self.in_phase = 0;
        self.best_err = f64::INFINITY;
        self.improved_at = 0;
    }

    /// Whether the error `err` has stopped shrinking (by 1 mm in [`STALL_STEPS`]).
    fn stalled(&mut self, err: f64) -> bool {
        if err < self.best_err - 0.001 {
            self.best_err = err;
            self.improved_at = self.in_phase;
        }
        self.in_phase - self.improved_at > STALL_STEPS
    }

    /// The next action for observation `obs`.
    pub fn act(&mut self, obs: &Observation) -> [f64; ACTION_DIM] {
        let Some(obj) = obs.objects.get(&self.goal.object).map(|p| p.pos) else {
            return self.hold_still(obs, -1.0);
        };
        let tgt = obs
            .objects
            .get(&self.goal.target)
            .map(|p| p.pos)
            .unwrap_or(obj);
        let eef = obs.robot.eef_pos;
        let off = self.grasp_offset();
        self.in_phase += 1;
        let (goal, grip) = match self.phase {
            Phase::Above => {
                if self.in_phase == 1 {
                    self.start_pos = obj;
                }
                let g = [obj[0] + off[0], obj[1] + off[1], obj[2] + off[2] + 0.10];
                let e = sub(g, eef);
                let (xy, z, yaw) = (max_abs(&e[..2]), e[2].abs(), self.yaw_error(obs).abs());
                let aligned = xy < 0.01 && z < 0.02 && yaw < 0.05;
                // A neighbour (or the wrist's joint limit) can keep the hand a
                // little off: near enough after a while is good enough, and a
                // hand that never gets near tries the next axis.
                let near = xy < 0.02 && z < 0.03 && yaw < 0.15;
                if aligned || (near && self.in_phase > ABOVE_STEPS / 2) {
                    self.enter(Phase::Descend);
                } else if self.in_phase > ABOVE_STEPS {
                    self.retry(eef);
                }
                (g, -1.0)
            }
            Phase::Descend => {
                let g = [obj[0] + off[0], obj[1] + off[1], obj[2] + off[2]];
                let pushed = max_abs(&sub(obj, self.start_pos)[..2]) > 0.02;
                let err = max_abs(&sub(g, eef));
                if err < 0.008 {
                    self.hold = eef;
                    self.enter(Phase::Close);
                } else if pushed || self.stalled(err) || self.in_phase > DESCENT_STEPS {
                    self.retry(eef);
                }
                (g, -1.0)
            }
            Phase::Close => {
                if self.in_phase >= GRIP_STEPS {
                    let clear = obj[2] + self.object.height() + 0.12;
                    let over = tgt[2] + self.target.hi[2] + self.object.height() + 0.12;
                    self.lift_z = (eef[2] + 0.08).max(clear).max(over);
                    self.enter(Phase::Lift);
                }
                (self.hold, 1.0)
            }
            Phase::Lift => {
                let g = [eef[0], eef[1], self.lift_z];
                if obj[2] - self.start_pos[2] < 0.03 && self.in_phase > 25 {
                    self.retry(eef); // came up empty
                } else if (g[2] - eef[2]).abs() < 0.02 {
                    self.enter(Phase::Carry);
                }
                (g, 1.0)
            }
            Phase::Carry => {
                let g = [tgt[0] + off[0], tgt[1] + off[1], self.lift_z];
                let e = sub(g, eef);
                if max_abs(&e[..2]) < 0.01 || (max_abs(&e[..2]) < 0.02 && self.in_phase > 80) {
                    self.enter(Phase::Lower);
                }
                (g, 1.0)
            }
            Phase::Lower => {
                let bottom = tgt[2] + self.target.hi[2] + RELEASE_CLEARANCE;
                let g = [
                    tgt[0] + off[0],
                    tgt[1] + off[1],
                    bottom - self.object.lo[2] + off[2],
                ];
                let e = sub(g, eef);
                if (max_abs(&e[..2]) < 0.02 && e[2].abs() < 0.01) || self.in_phase > 60 {
                    self.hold = eef;
                    self.enter(Phase::Release);
                }
                (g, 1.0)
            }
            Phase::Release => {
                if self.in_phase >= GRIP_STEPS {
                    self.hold = [eef[0], eef[1], eef[2] + 0.08];
                    self.enter(Phase::Rest);
                }
                (self.hold, -1.0)
            }
            Phase::Retreat => {
                if (self.hold[2] - eef[2]).abs() < 0.02 || self.in_phase > 40 {
                    self.enter(Phase::Above);
                }
                (self.hold, -1.0)
            }
            Phase::Rest => (self.hold, -1.0),
        };
        self.action(obs, goal, grip)
    }

    /// Opens, backs up and starts the next grasp attempt (about the next axis).
    fn retry(&mut self, eef: [f64; 3]) {
        self.attempt += 1;
        self.hold = [eef[0], eef[1], eef[2] + 0.10];
        if self.attempt >= GRASP_AXES.len() * 2 {
            self.enter(Phase::Rest);
        } else {
            self.enter(Phase::Retreat);
        }
    }

    /// Signed yaw (rad) from the finger closing axis to the wanted grasp axis,
    /// folded into (−π/2, π/2] since the fingers are symmetric.
    fn yaw_error(&self, obs: &Observation) -> f64 {
        let (_, c, _) = axes(obs.robot.eef_quat);
        let u = self.axis();
        let mut a = (c[0] * u[1] - c[1] * u[0]).atan2(c[0] * u[0] + c[1] * u[1]);
        if a > std::f64::consts::FRAC_PI_2 {
            a -= std::f64::consts::PI;
        } else if a <= -std::f64::consts::FRAC_PI_2 {
            a += std::f64::consts::PI;
        }
        a
    }

    fn hold_still(&self, obs: &Observation, grip: f64) -> [f64; ACTION_DIM] {
        self.action(obs, obs.robot.eef_pos, grip)
    }

    /// A proportional step toward `goal`, keeping the hand pointing down and the
    /// fingers about the grasp axis.
    fn action(&self, obs: &Observation, goal: [f64; 3], grip: f64) -> [f64; ACTION_DIM] {
        let e = sub(goal, obs.robot.eef_pos);
        let (_, _, approach) = axes(obs.robot.eef_quat);
        // Rotation taking the approach axis onto −z: approach × (0, 0, −1).
        let tilt = [-approach[1], approach[0]];
        let yaw = self.yaw_error(obs);
        let clip = |x: f64| x.clamp(-1.0, 1.0);
        [
            clip(GAIN * e[0]),
            clip(GAIN * e[1]),
            clip(GAIN * e[2]),
            clip(ROT_GAIN * tilt[0]),
            clip(ROT_GAIN * tilt[1]),
            clip(ROT_GAIN * yaw),
            grip,
        ]
    }
}
