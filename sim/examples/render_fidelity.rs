//! What `--render fast` does to the frames a policy reads, against LIBERO's
//! defaults (`faithful`), on the very same simulator states: the same init
//! state and actions in both modes (the physics is identical, which this checks
//! step by step), then per step the PSNR of the fast frame against the faithful
//! one and the cosine of the built-in encoder's features of the two.
//! `cargo run --release -p raid-sim --example render_fidelity -- [TASKS] [INIT_STATES] [STEPS]`
//! (default `0-9 40 60`, the 128 px agentview camera; the actions are a fixed
//! sweep of the arm with the gripper closing halfway).

use raid_features::builtin::BuiltinEncoder;
use raid_features::encoder::encode_frames;
use raid_features::Frame as EncoderFrame;
use raid_sim::env::{Env, Frame, ResetRequest, Timeouts, WorkerEnv};
use raid_sim::indices::parse_indices;
use raid_sim::install::{python, WorkerKind, WorkerScripts};
use raid_sim::render::RenderMode;
use raid_sim::rollout::start;

const CAMERA: &str = "agentview";

fn psnr(a: &Frame, b: &Frame) -> f64 {
    let mse = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2))
        .sum::<f64>()
        / a.pixels.len() as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum();
    let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    dot / (norm(a) * norm(b))
}

fn action(t: usize, n: usize) -> [f64; 7] {
    let s = (t as f64 * 0.35).sin();
    let g = if t < n / 2 { -1.0 } else { 1.0 };
    [
        0.5 * s,
        -0.4 * s,
        0.3 * (t as f64 * 0.2).cos(),
        0.1 * s,
        0.0,
        -0.1 * s,
        g,
    ]
}

/// A simulator frame as the encoder reads it (LIBERO renders bottom-up).
fn frame(f: &Frame) -> EncoderFrame<'_> {
    EncoderFrame {
        pixels: &f.pixels,
        height: f.height,
        width: f.width,
        bottom_up: true,
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let tasks = parse_indices(args.get(1).map_or("0-9", String::as_str)).unwrap();
    let inits = parse_indices(args.get(2).map_or("40", String::as_str)).unwrap();
    let steps: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(60);
    let scripts = WorkerScripts::unpack().expect("unpack the worker");
    let env = |mode| {
        let spec = scripts.spec(WorkerKind::Libero, &python(None), vec![], 2);
        WorkerEnv::new(spec, Timeouts::default()).with_render(mode)
    };
    let (mut fast, mut faithful) = (env(RenderMode::Fast), env(RenderMode::Faithful));
    let mut encoder = BuiltinEncoder::new(CAMERA);
    let (mut psnrs, mut cosines, mut identical) = (Vec::new(), Vec::new(), true);
    for &task in &tasks {
        for &init_state in &inits {
            let req = ResetRequest {
                suite: "libero_spatial".into(),
                task,
                init_state,
                cameras: vec![CAMERA.into()],
                size: 128,
            };
            let (_, mut a) = start(&mut fast, &req).expect("reset");
            let (_, mut b) = start(&mut faithful, &req).expect("reset");
            for t in 0..=steps {
                identical &= a.sim_state == b.sim_state;
                let (fa, fb) = (&a.frames[CAMERA], &b.frames[CAMERA]);
                psnrs.push(psnr(fa, fb));
                let feats = encode_frames(&mut encoder, &[frame(fa), frame(fb)]).unwrap();
                let (x, y) = feats.split_at(feats.len() / 2);
                cosines.push(cosine(x, y));
                if t < steps {
                    a = fast.step(&action(t, steps)).expect("step");
                    b = faithful.step(&action(t, steps)).expect("step");
                }
            }
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "{} frames (tasks {tasks:?}, init states {inits:?}, {steps} steps each, 128 px {CAMERA}): \
         simulator states bit-identical in both modes: {identical}",
        psnrs.len()
    );
    println!(
        "PSNR fast vs faithful: mean {:.1} dB, min {:.1} dB; built-in encoder feature cosine: mean {:.4}, min {:.4}",
        mean(&psnrs),
        min(&psnrs),
        mean(&cosines),
        min(&cosines)
    );
}
