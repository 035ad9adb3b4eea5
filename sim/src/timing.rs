//! Where a simulator step's time goes: the worker reports how long each call
//! spent drawing frames and in physics, the caller measures the round trip
//! (the rest is IPC), and the policy's act is timed by the job.

use raid_schemas::eval::StepTiming;
use std::ops::AddAssign;

/// Totals over a number of worker calls, in milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTimes {
    /// Calls (resets and steps).
    pub calls: usize,
    /// Drawing frames, inside the worker.
    pub render_ms: f64,
    /// Physics and LIBERO's bookkeeping, inside the worker.
    pub physics_ms: f64,
    /// Whole round trips, as the caller saw them, less `setup_ms`.
    pub round_trip_ms: f64,
    /// Building environments (a task's first reset in a worker), inside the worker.
    pub setup_ms: f64,
}

impl StepTimes {
    /// Adds one call: the worker's own split and the caller's round trip, of
    /// which `setup_ms` built the environment (kept apart: it is no step's time).
    pub fn record(&mut self, render_ms: f64, physics_ms: f64, setup_ms: f64, round_trip_ms: f64) {
        self.calls += 1;
        self.render_ms += render_ms;
        self.physics_ms += physics_ms;
        self.setup_ms += setup_ms;
        self.round_trip_ms += (round_trip_ms - setup_ms).max(0.0);
    }

    /// Per-step means, with the policy's total `policy_ms` over `policy_steps`.
    pub fn per_step(&self, policy_ms: f64, policy_steps: usize) -> StepTiming {
        let per = |v: f64| v / self.calls.max(1) as f64;
        let ipc = (self.round_trip_ms - self.render_ms - self.physics_ms).max(0.0);
        StepTiming {
            env_steps: self.calls,
            render_ms: per(self.render_ms),
            physics_ms: per(self.physics_ms),
            policy_ms: policy_ms / policy_steps.max(1) as f64,
            ipc_ms: per(ipc),
            setup_s: self.setup_ms / 1e3,
        }
    }
}

impl AddAssign for StepTimes {
    fn add_assign(&mut self, o: StepTimes) {
        self.calls += o.calls;
        self.render_ms += o.render_ms;
        self.physics_ms += o.physics_ms;
        self.round_trip_ms += o.round_trip_ms;
        self.setup_ms += o.setup_ms;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ipc_is_the_round_trip_less_the_worker_time() {
        let mut t = StepTimes::default();
        t.record(10.0, 20.0, 0.0, 33.0);
        t.record(0.0, 20.0, 5000.0, 5021.0);
        let s = t.per_step(12.0, 3);
        assert_eq!(s.env_steps, 2);
        assert_eq!((s.render_ms, s.physics_ms, s.ipc_ms), (5.0, 20.0, 2.0));
        assert_eq!(s.policy_ms, 4.0);
        assert_eq!(s.setup_s, 5.0, "building the environment is kept apart");
        let mut sum = t;
        sum += t;
        assert_eq!(sum.calls, 4);
    }
}
