//! One scripted-expert episode, phase by phase, for debugging a task:
//! `cargo run -p raid-sim --example expert_trace -- TASK INIT_STATE`.

use raid_sim::env::{ResetRequest, Timeouts, WorkerEnv};
use raid_sim::install::{python, WorkerKind, WorkerScripts};
use raid_sim::rollout::{expert_episode, EXPERT_STEP_LIMIT};

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter("raid_sim=debug")
        .with_ansi(false)
        .with_writer(std::io::stderr)
        .init();
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let scripts = WorkerScripts::unpack().unwrap();
    let mut env = WorkerEnv::new(
        scripts.spec(WorkerKind::Libero, &python(None), vec![], 1),
        Timeouts::default(),
    );
    let req = ResetRequest {
        suite: "libero_spatial".into(),
        task: args[0],
        init_state: args[1],
        cameras: vec![],
        size: 128,
    };
    let r = expert_episode(&mut env, &req, EXPERT_STEP_LIMIT).unwrap();
    let last = r.observations.last().unwrap();
    println!(
        "success {} after {} steps; objects at the end: {:?}",
        r.success,
        r.actions.len(),
        last.objects
            .iter()
            .map(|(k, p)| format!("{k} {:.3?}", p.pos))
            .collect::<Vec<_>>()
    );
}
