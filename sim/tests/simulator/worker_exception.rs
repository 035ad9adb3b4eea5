//! A Python exception in a worker (the point-mass worker's `raise_at_step` hook,
//! replied as an `internal` refusal the way the LIBERO worker replies one) is a
//! worker fault: the worker is killed and the next episode gets a fresh one, so
//! GRPO retries the rollout and evaluation fails only the episode.

use raid_sim::env::{Env, EnvError, ResetRequest, Timeouts, WorkerEnv};
use raid_sim::install::{WorkerKind, WorkerScripts};
use raid_sim::worker::WorkerError;
use std::path::Path;
use std::time::Duration;

fn request() -> ResetRequest {
    ResetRequest {
        suite: "pointmass".into(),
        task: 0,
        init_state: 0,
        cameras: vec!["agentview".into()],
        size: 8,
    }
}

#[test]
fn an_exception_in_the_worker_is_a_worker_fault_and_the_worker_is_replaced() {
    let scripts = WorkerScripts::unpack().unwrap();
    let fault = vec![("RAIDSIM_WORKER_FAULT".into(), "raise_at_step:2".into())];
    let spec = scripts.spec(WorkerKind::PointMass, Path::new("python3"), fault, 1);
    let timeouts = Timeouts {
        reset: Duration::from_secs(30),
        step: Duration::from_secs(10),
    };
    let mut env = WorkerEnv::new(spec, timeouts);
    let right = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
    env.reset(&request()).unwrap();
    env.step(&right).unwrap();
    let err = env.step(&right).unwrap_err();
    assert!(
        matches!(
            &err,
            EnvError::Worker(WorkerError::Exception { op, message, .. })
                if op == "step" && message == "RuntimeError: raise_at_step:2"
        ),
        "{err:?}"
    );
    assert!(err.is_worker_fault(), "{err}");
    assert!(!err.is_request_error(), "{err}");
    assert_eq!(env.worker_failures(), 1);
    assert_eq!(env.worker_pid(), None, "the worker must be gone");
    let (_, obs) = env.reset(&request()).unwrap();
    assert_eq!(obs.step, 0, "a fresh worker");
}
