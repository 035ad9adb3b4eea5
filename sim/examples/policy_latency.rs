//! Policy latency per step on the CPU, by stage (encoder, world model, retrieval,
//! head), with a run's real encoder, bank and checkpoint, no simulator:
//! `cargo run --release -p raid-sim --example policy_latency -- STORE RUN [STEPS] [WORLD]`
//! (WORLD: knn, forward:RUN or onnx:SPEC; default knn). One intra-op thread, as
//! in `raidstore eval`.

use raid_sim::env::{Frame, Observation, RobotState};
use raid_sim::policy::PolicySource;
use raid_sim::world::WorldModel;
use raid_store::Store;
use std::collections::BTreeMap;

#[tokio::main]
async fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (store, run) = (&args[1], &args[2]);
    let steps: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(500);
    let world: WorldModel = args.get(4).map_or("knn", String::as_str).parse().unwrap();
    tch::set_num_threads(1);
    let store = Store::open(store).unwrap();
    let source = PolicySource::load(&store, run, None, &world).await.unwrap();
    let mut policy = source.instantiate().unwrap();
    let size = 128;
    let mut obs = Observation {
        step: 0,
        robot: RobotState {
            joint_pos: vec![0.0; 7],
            eef_pos: [0.0; 3],
            eef_quat: [0.0, 0.0, 0.0, 1.0],
            gripper_qpos: [0.0; 2],
        },
        objects: BTreeMap::new(),
        frames: BTreeMap::new(),
        sim_state: Vec::new(),
        reward: 0.0,
        done: false,
        success: false,
    };
    let mut state = 0x9E37_79B9_u32;
    for step in 0..steps + 20 {
        let pixels = (0..size * size * 3)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                (state >> 24) as u8
            })
            .collect();
        obs.step = step;
        obs.frames.insert(
            source.camera().to_string(),
            Frame {
                height: size,
                width: size,
                pixels,
            },
        );
        policy.act(&obs).unwrap();
    }
    // The first 20 calls warm caches and libtorch up; they are not counted.
    let all = policy.latencies_ms()[20..].to_vec();
    let mut sorted = all.clone();
    sorted.sort_by(f64::total_cmp);
    let t = policy.stage_times();
    let per = |s: f64| 1e3 * s / t.calls as f64;
    println!(
        "policy latency over {} steps ({} bank keys, k = {}, world model {world}): mean {:.3} ms, p50 {:.3} ms, p95 {:.3} ms",
        all.len(),
        source.bank.payload.len(),
        source.checkpoint.meta.config.k,
        all.iter().sum::<f64>() / all.len() as f64,
        sorted[sorted.len() / 2],
        sorted[sorted.len() * 95 / 100],
    );
    println!(
        "per stage (mean over all calls): encoder {:.3} ms, world model {:.3} ms, retrieval {:.3} ms, head {:.3} ms",
        per(t.encode),
        per(t.dream),
        per(t.retrieve),
        per(t.head)
    );
}
