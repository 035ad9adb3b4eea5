//! Render modes in the real LIBERO simulator: `fast` draws other frames than
//! `faithful` but never other physics, its frames are deterministic, and the
//! frames nothing reads are not drawn or sent.

use raid_sim::env::{Env, Observation, ResetRequest, Timeouts, WorkerEnv};
use raid_sim::install::{WorkerKind, WorkerScripts};
use raid_sim::render::RenderMode;
use raid_sim::rollout::start;

fn env(scripts: &WorkerScripts, mode: RenderMode) -> WorkerEnv {
    let spec = scripts.spec(
        WorkerKind::Libero,
        &raid_testkit::sim_python(),
        Vec::new(),
        1,
    );
    WorkerEnv::new(spec, Timeouts::default()).with_render(mode)
}

fn request() -> ResetRequest {
    ResetRequest {
        suite: "libero_spatial".into(),
        task: 0,
        init_state: 3,
        cameras: vec!["agentview".into()],
        size: 64,
    }
}

/// A fixed action sequence that moves the arm and works the gripper.
fn actions(n: usize) -> Vec<[f64; 7]> {
    (0..n)
        .map(|t| {
            let s = (t as f64 * 0.7).sin();
            let g = if t < n / 2 { -1.0 } else { 1.0 };
            [
                0.5 * s,
                -0.4 * s,
                0.3 * (t as f64 * 0.3).cos(),
                0.1 * s,
                0.0,
                -0.1 * s,
                g,
            ]
        })
        .collect()
}

/// The warm-up, then `actions`: every observation after the warm-up's last.
fn episode(env: &mut WorkerEnv, actions: &[[f64; 7]]) -> Vec<Observation> {
    let (_, first) = start(env, &request()).unwrap();
    let mut out = vec![first];
    for a in actions {
        out.push(env.step(a).unwrap());
    }
    out
}

#[test]
fn fast_and_faithful_share_the_physics_bit_for_bit_and_fast_frames_repeat() {
    let scripts = WorkerScripts::unpack().unwrap();
    let acts = actions(25);
    let mut faithful = env(&scripts, RenderMode::Faithful);
    let mut fast = env(&scripts, RenderMode::Fast);
    let a = episode(&mut faithful, &acts);
    let b = episode(&mut fast, &acts);
    for (t, (x, y)) in a.iter().zip(&b).enumerate() {
        let (sx, sy): (Vec<u64>, Vec<u64>) = (
            x.sim_state.iter().map(|v| v.to_bits()).collect(),
            y.sim_state.iter().map(|v| v.to_bits()).collect(),
        );
        assert!(!sx.is_empty());
        assert_eq!(sx, sy, "step {t}: the simulator states differ");
        assert_eq!(x.success, y.success, "step {t}");
        assert_eq!(x.reward.to_bits(), y.reward.to_bits(), "step {t}");
    }
    let frame = |o: &Observation| o.frames["agentview"].pixels.clone();
    assert_ne!(
        frame(&a[5]),
        frame(&b[5]),
        "fast mode draws other frames (no MSAA)"
    );
    // The same episode again, on the warm worker: the same frames.
    let again = episode(&mut fast, &acts);
    for (t, (x, y)) in b.iter().zip(&again).enumerate() {
        assert_eq!(
            frame(x),
            frame(y),
            "step {t}: fast frames are not deterministic"
        );
    }
}

#[test]
fn unread_frames_are_neither_drawn_nor_sent_and_each_call_is_timed() {
    let scripts = WorkerScripts::unpack().unwrap();
    for mode in [RenderMode::Fast, RenderMode::Faithful] {
        let mut e = env(&scripts, mode);
        let (_, obs) = e.reset_unseen(&request()).unwrap();
        assert!(
            obs.frames.is_empty(),
            "{mode}: a reset nobody reads sends no frame"
        );
        let unseen = e
            .step_unseen(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
            .unwrap();
        assert!(unseen.frames.is_empty(), "{mode}");
        let t = e.take_times();
        assert_eq!(t.calls, 2);
        assert!(t.physics_ms > 0.0 && t.round_trip_ms >= t.physics_ms + t.render_ms);
        if mode == RenderMode::Fast {
            assert_eq!(t.render_ms, 0.0, "fast mode draws no unread frame");
        } else {
            assert!(
                t.render_ms > 0.0,
                "faithful mode draws them, as LIBERO does"
            );
        }
        let seen = e.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap();
        assert_eq!(seen.frames["agentview"].pixels.len(), 64 * 64 * 3);
        assert!(
            e.take_times().render_ms > 0.0,
            "{mode}: a read frame is drawn"
        );
    }
}
