//! The scripted expert's success rate per LIBERO-Spatial task, without cameras:
//! `cargo run --release -p raid-sim --example expert_rate -- TASKS N [LIMIT] [FIRST]`
//! runs init states FIRST..FIRST+N of each task (default 0) with a step limit of
//! LIMIT (default the expert's 400; the eval's is 220), e.g. `0-9 10 220 40`.
//! `RUST_LOG=debug` prints every phase change.

use raid_sim::env::{ResetRequest, Timeouts, WorkerEnv};
use raid_sim::install::{python, WorkerKind, WorkerScripts};
use raid_sim::rollout::{expert_episode, EXPERT_STEP_LIMIT};

fn range(s: &str) -> Vec<usize> {
    match s.split_once('-') {
        Some((a, b)) => (a.parse().unwrap()..=b.parse().unwrap()).collect(),
        None => s.split(',').map(|x| x.parse().unwrap()).collect(),
    }
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args: Vec<String> = std::env::args().collect();
    let tasks = range(args.get(1).map(String::as_str).unwrap_or("0-9"));
    let inits: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    let limit: usize = args
        .get(3)
        .and_then(|s| s.parse().ok())
        .unwrap_or(EXPERT_STEP_LIMIT);
    let first: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(0);
    let scripts = WorkerScripts::unpack().expect("unpack the worker");
    let spec = scripts.spec(WorkerKind::Libero, &python(None), vec![], 1);
    let mut env = WorkerEnv::new(spec, Timeouts::default());
    let mut total = 0;
    for &task in &tasks {
        let mut wins = 0;
        let mut steps = Vec::new();
        for init_state in first..first + inits {
            let req = ResetRequest {
                suite: "libero_spatial".into(),
                task,
                init_state,
                cameras: vec![],
                size: 128,
            };
            let r = expert_episode(&mut env, &req, limit).expect("episode");
            wins += r.success as usize;
            steps.push(if r.success {
                r.actions.len() as i64
            } else {
                -1
            });
        }
        total += wins;
        println!("task {task}: {wins}/{inits} solved; steps {steps:?}");
    }
    println!(
        "all: {total}/{} (init states {first}-{}, step limit {limit})",
        tasks.len() * inits,
        first + inits - 1
    );
}
