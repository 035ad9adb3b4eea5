//! The scripted expert in the real LIBERO-Spatial simulator (no cameras, so each
//! episode takes seconds): it must solve the task, including the one whose bowl
//! sits in a drawer (the retry about the other axis).

use raid_sim::env::{ResetRequest, Timeouts, WorkerEnv};
use raid_sim::install::{WorkerKind, WorkerScripts};
use raid_sim::rollout::{expert_episode, EXPERT_STEP_LIMIT};
use std::path::PathBuf;

fn libero_python() -> PathBuf {
    raid_testkit::sim_python()
}

fn solves(task: usize, init_state: usize) -> (bool, usize) {
    let scripts = WorkerScripts::unpack().unwrap();
    let spec = scripts.spec(WorkerKind::Libero, &libero_python(), vec![], 1);
    let mut env = WorkerEnv::new(spec, Timeouts::default());
    let req = ResetRequest {
        suite: "libero_spatial".into(),
        task,
        init_state,
        cameras: vec![],
        size: 128,
    };
    let r = expert_episode(&mut env, &req, EXPERT_STEP_LIMIT).unwrap();
    assert_eq!(r.actions.len(), r.observations.len());
    assert!(r.actions.iter().flatten().all(|a| (-1.0..=1.0).contains(a)));
    (r.success, r.actions.len())
}

#[test]
fn the_expert_places_the_bowl_on_the_plate() {
    let (ok, steps) = solves(0, 0);
    assert!(ok, "task 0 init 0 not solved in {steps} steps");
}

#[test]
fn the_expert_takes_the_bowl_out_of_the_drawer() {
    let (ok, steps) = solves(4, 0);
    assert!(ok, "task 4 init 0 not solved in {steps} steps");
}
