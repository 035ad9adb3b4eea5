//! A synthetic LIBERO-layout dataset, rendered procedurally, so the whole pipeline
//! runs on a fresh machine with no downloads.
//!
//! Each frame shows a square "gripper marker" on a task-coloured table with the
//! task's target ring. The marker moves by the translational action (dx, dy), grows
//! with height (dz), carries a needle that turns with the yaw action, a dot that
//! shifts with the roll/pitch actions, and changes colour with the grip command, so
//! the action really is recoverable from a frame pair. As in LIBERO, obs[t] is
//! rendered *after* actions[t] is applied (so obs[t] -> obs[t+1] is caused by
//! actions[t+1]) and frames are stored bottom-up (`opengl`). Everything is labelled
//! synthetic: the dataset name, the file attributes, the instructions.

use crate::robomimic::{write_file, DemoRecord, FileAttrs, WriteError};
use raid_store::user_file::OutputGuard;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde_json::json;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Dataset name of the synthetic files (the bddl folder they claim).
pub const DATASET: &str = "synthetic_libero";

/// What to generate.
#[derive(Debug, Clone)]
pub struct SynthOptions {
    /// Output directory (created).
    pub out: PathBuf,
    /// Number of tasks (one file each).
    pub tasks: usize,
    /// Demos per task.
    pub demos: usize,
    /// Shortest demo, in steps.
    pub min_steps: usize,
    /// Longest demo, in steps.
    pub max_steps: usize,
    /// Frame height and width.
    pub image_size: usize,
    /// Seed: same seed, same bytes.
    pub seed: u64,
    /// The store the files must stay out of (the CLI's; none by default).
    pub guard: OutputGuard,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            out: PathBuf::from("synthetic_libero"),
            tasks: 10,
            demos: 50,
            min_steps: 40,
            max_steps: 60,
            image_size: 128,
            seed: 0,
            guard: OutputGuard::default(),
        }
    }
}

/// Why the synthetic dataset could not be written.
#[derive(Debug, Error)]
pub enum SynthError {
    /// Sizes that cannot make a dataset.
    #[error("need tasks >= 1, demos >= 1 and 2 <= min_steps <= max_steps")]
    BadOptions,
    /// The output folder could not be created.
    #[error("{}: {error}", path.display())]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// What the file system said.
        error: std::io::Error,
    },
    /// The output folder is refused (inside the store).
    #[error(transparent)]
    Output(#[from] raid_store::StoreError),
    /// A task's file could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Translation per unit action, in pixels (LIBERO: 0.05 m).
const PX_PER_ACTION: f64 = 5.0;
/// Height change per unit action (height in [0, 1]).
const Z_PER_ACTION: f64 = 0.08;
/// Rotation per unit action, in radians (LIBERO: 0.5 rad; smaller here to stay legible).
const RAD_PER_ACTION: f64 = 0.25;
/// Width of LIBERO's flattened MuJoCo state.
const STATE_DIM: usize = 92;

/// File name of task `i`.
pub fn file_name(task: usize) -> String {
    format!("synthetic_task_{task}_demo.hdf5")
}

/// Writes one LIBERO-layout HDF5 file per task into `opts.out`; returns their paths
/// (resolved: absolute, `..` applied). Files appear atomically (written under a
/// new temporary name, then renamed).
pub fn write_dataset(opts: &SynthOptions) -> Result<Vec<PathBuf>, SynthError> {
    if opts.tasks == 0 || opts.demos == 0 || opts.min_steps < 2 || opts.max_steps < opts.min_steps {
        return Err(SynthError::BadOptions);
    }
    // `missing/..` resolved as creating the folder would resolve it, and checked.
    let out = opts.guard.output_path(&opts.out)?;
    std::fs::create_dir_all(&out).map_err(|error| SynthError::CreateDir {
        path: opts.out.clone(),
        error,
    })?;
    let paths: Vec<PathBuf> = (0..opts.tasks).map(|t| out.join(file_name(t))).collect();
    let results: Vec<Result<(), SynthError>> = std::thread::scope(|s| {
        let workers = 2.min(opts.tasks);
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let paths = &paths;
                s.spawn(move || -> Result<(), SynthError> {
                    for t in (w..opts.tasks).step_by(workers) {
                        write_task(opts, t, &paths[t])?;
                    }
                    Ok(())
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("synth worker panicked"))
            .collect()
    });
    results.into_iter().collect::<Result<(), SynthError>>()?;
    Ok(paths)
}

/// The state the renderer draws: marker pose and grip.
#[derive(Debug, Clone, Copy)]
struct Pose {
    x: f64,
    y: f64,
    z: f64,
    yaw: f64,
    roll: f64,
    pitch: f64,
    grip: f64,
}

impl Pose {
    fn apply(&mut self, a: &[f64; 7]) {
        self.x += PX_PER_ACTION * a[0];
        self.y += PX_PER_ACTION * a[1];
        self.z = (self.z + Z_PER_ACTION * a[2]).clamp(0.0, 1.0);
        self.roll += RAD_PER_ACTION * a[3];
        self.pitch += RAD_PER_ACTION * a[4];
        self.yaw += RAD_PER_ACTION * a[5];
        self.grip = a[6];
    }
}

/// Where task `t`'s target ring is, and its colour.
fn task_target(t: usize, size: f64) -> ((f64, f64), [u8; 3]) {
    let ang = t as f64 * 2.399_963; // golden angle: distinct spots for any task count
    let r = size * (0.18 + 0.06 * (t % 3) as f64);
    let c = size / 2.0;
    let palette = [
        [230, 180, 40],
        [60, 140, 230],
        [200, 80, 200],
        [40, 200, 200],
        [240, 120, 60],
    ];
    (
        (c + r * ang.cos(), c + r * ang.sin()),
        palette[t % palette.len()],
    )
}

struct Demo {
    actions: Vec<f64>,
    poses: Vec<Pose>,
    frames: Vec<u8>,
    wrist: Vec<u8>,
    init: Pose,
}

fn simulate(rng: &mut ChaCha8Rng, task: usize, len: usize, size: usize) -> Demo {
    let s = size as f64;
    let ((tx, ty), _) = task_target(task, s);
    let noise = Normal::new(0.0, 0.15).expect("valid normal");
    let mut pose = Pose {
        x: rng.random_range(0.2 * s..0.8 * s),
        y: rng.random_range(0.2 * s..0.8 * s),
        z: rng.random_range(0.5..1.0),
        yaw: rng.random_range(-1.0..1.0),
        roll: 0.0,
        pitch: 0.0,
        grip: -1.0,
    };
    let init = pose;
    let mut actions = Vec::with_capacity(len * 7);
    let mut poses = Vec::with_capacity(len);
    let frame = size * size * 3;
    let mut frames = vec![0u8; len * frame];
    let mut wrist = vec![0u8; len * frame];
    // Reach the task's ring, close the gripper there, then carry to the mirrored spot.
    let grasp_at = rng.random_range(len * 2 / 5..=len / 2);
    for t in 0..len {
        let mut n = || noise.sample(rng);
        let reach = t < grasp_at;
        let (gx, gy) = if reach { (tx, ty) } else { (s - tx, s - ty) };
        let a = [
            ((gx - pose.x) / (4.0 * PX_PER_ACTION) + n()).clamp(-1.0, 1.0),
            ((gy - pose.y) / (4.0 * PX_PER_ACTION) + n()).clamp(-1.0, 1.0),
            ((if reach { 0.1 } else { 0.8 } - pose.z) * 2.0 + n()).clamp(-1.0, 1.0),
            (-pose.roll + n()).clamp(-1.0, 1.0),
            (-pose.pitch + n()).clamp(-1.0, 1.0),
            (0.4 * (t as f64 * 0.3 + task as f64).sin() + n()).clamp(-1.0, 1.0),
            if reach {
                (-0.9 + 0.1 * n()).clamp(-1.0, 1.0)
            } else {
                (0.9 + 0.1 * n()).clamp(-1.0, 1.0)
            },
        ];
        // obs[t] is what the scene looks like after actions[t] (LIBERO's recording order).
        pose.apply(&a);
        actions.extend_from_slice(&a);
        poses.push(pose);
        render_agentview(&pose, task, size, &mut frames[t * frame..(t + 1) * frame]);
        render_wrist(&pose, task, size, &mut wrist[t * frame..(t + 1) * frame]);
    }
    Demo {
        actions,
        poses,
        frames,
        wrist,
        init,
    }
}

fn put(buf: &mut [u8], size: usize, x: i64, y: i64, c: [u8; 3]) {
    if x < 0 || y < 0 || x >= size as i64 || y >= size as i64 {
        return;
    }
    // Rendered upright (row 0 at the top), then stored bottom-up like OpenGL.
    let row = size - 1 - y as usize;
    let i = (row * size + x as usize) * 3;
    buf[i..i + 3].copy_from_slice(&c);
}

fn render_agentview(p: &Pose, task: usize, size: usize, buf: &mut [u8]) {
    let s = size as f64;
    let ((tx, ty), ring) = task_target(task, s);
    let tint = [
        (task * 37 % 60) as u8,
        (task * 53 % 60) as u8,
        (task * 71 % 60) as u8,
    ];
    for y in 0..size {
        for x in 0..size {
            let checker = if (x / 16 + y / 16) % 2 == 0 { 90 } else { 110 };
            put(
                buf,
                size,
                x as i64,
                y as i64,
                [checker + tint[0], checker + tint[1], checker + tint[2]],
            );
        }
    }
    let ring_r = s * 0.07;
    for y in 0..size {
        for x in 0..size {
            let d = ((x as f64 - tx).powi(2) + (y as f64 - ty).powi(2)).sqrt();
            if (d - ring_r).abs() < 1.5 {
                put(buf, size, x as i64, y as i64, ring);
            }
        }
    }
    draw_marker(p, size, buf, p.x, p.y, 4.0 + 9.0 * p.z);
}

/// The wrist camera looks down from the marker: the scene shifts opposite to it.
fn render_wrist(p: &Pose, task: usize, size: usize, buf: &mut [u8]) {
    let s = size as f64;
    let ((tx, ty), ring) = task_target(task, s);
    let zoom = 1.5 + p.z;
    for y in 0..size {
        for x in 0..size {
            let wx = p.x + (x as f64 - s / 2.0) / zoom * 2.0;
            let wy = p.y + (y as f64 - s / 2.0) / zoom * 2.0;
            let checker = if ((wx / 16.0).floor() + (wy / 16.0).floor()) as i64 % 2 == 0 {
                80
            } else {
                120
            };
            let d = ((wx - tx).powi(2) + (wy - ty).powi(2)).sqrt();
            let c = if (d - s * 0.07).abs() < 2.0 {
                ring
            } else {
                [checker, checker, checker]
            };
            put(buf, size, x as i64, y as i64, c);
        }
    }
    let g = ((p.grip + 1.0) / 2.0 * 255.0) as u8;
    for x in 0..size as i64 {
        for dy in 0..4 {
            put(buf, size, x, dy, [g, 255 - g, 0]);
        }
    }
}

fn draw_marker(p: &Pose, size: usize, buf: &mut [u8], cx: f64, cy: f64, half: f64) {
    let g = ((p.grip + 1.0) / 2.0).clamp(0.0, 1.0);
    let colour = [(40.0 + 200.0 * g) as u8, (220.0 - 180.0 * g) as u8, 40];
    let (x0, x1) = ((cx - half).round() as i64, (cx + half).round() as i64);
    let (y0, y1) = ((cy - half).round() as i64, (cy + half).round() as i64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            put(buf, size, x, y, colour);
        }
    }
    let len = half + 5.0;
    for k in 0..(len * 2.0) as i64 {
        let r = k as f64 / 2.0;
        put(
            buf,
            size,
            (cx + r * p.yaw.cos()).round() as i64,
            (cy + r * p.yaw.sin()).round() as i64,
            [255, 255, 255],
        );
    }
    let (dx, dy) = (0.8 * half * p.roll.sin(), 0.8 * half * p.pitch.sin());
    for oy in -1..=1 {
        for ox in -1..=1 {
            put(
                buf,
                size,
                (cx + dx).round() as i64 + ox,
                (cy + dy).round() as i64 + oy,
                [20, 20, 230],
            );
        }
    }
}

fn write_task(opts: &SynthOptions, task: usize, path: &Path) -> Result<(), WriteError> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(opts.seed ^ (task as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let size = opts.image_size;
    let task_name = format!("synthetic_task_{task}");
    let bddl = format!("{DATASET}/{task_name}.bddl");
    let language = format!("move the synthetic marker to target ring {task} and lift it");
    let env_args = json!({
        "type": 1, "env_name": "Synthetic_Marker", "problem_name": "raidstore_synthetic", "bddl_file": bddl,
        "env_kwargs": {"control_freq": 20, "camera_heights": size, "camera_widths": size,
                       "camera_names": ["robot0_eye_in_hand", "agentview"], "synthetic": true}
    });
    let problem = json!({"problem_name": "raidstore_synthetic", "domain_name": "raidstore_synthetic", "language_instruction": language});
    let attrs = FileAttrs {
        env_name: "Synthetic_Marker".into(),
        problem_info: problem.to_string(),
        bddl_file_name: bddl,
        bddl_file_content: format!("(define (problem {task_name}) ; synthetic, rendered by raidstore synth\n  (:language {language}))"),
        env_args: env_args.to_string(),
        text: vec![
            ("tag".into(), "raidstore-synthetic-v1".into()),
            (
                "synthetic".into(),
                format!("procedural marker renderer, seed {}", opts.seed),
            ),
        ],
        ints: vec![(crate::libero::TASK_INDEX_ATTR.into(), task as i64)],
    };
    let demos: Vec<DemoRecord> = (0..opts.demos)
        .map(|_| {
            let len = rng.random_range(opts.min_steps..=opts.max_steps);
            demo_record(&simulate(&mut rng, task, len, size), len, size)
        })
        .collect();
    write_file(&opts.guard, path, &attrs, &demos)
}

/// The robomimic columns of a simulated demo.
fn demo_record(d: &Demo, len: usize, size: usize) -> DemoRecord {
    let rows = |f: &dyn Fn(&Pose) -> Vec<f64>| -> Vec<f64> { d.poses.iter().flat_map(f).collect() };
    // `states` holds the state *before* each step, as in LIBERO.
    let mut before = vec![d.init];
    before.extend_from_slice(&d.poses[..len - 1]);
    let mut rewards = vec![0u8; len];
    rewards[len - 1] = 1;
    DemoRecord {
        len,
        model_file: "<mujoco model=\"raidstore_synthetic\"/>".into(),
        init_state: state_vector(&d.init),
        ints: Vec::new(),
        text: Vec::new(),
        actions: d.actions.clone(),
        states: before.iter().flat_map(state_vector).collect(),
        robot_states: rows(&|p| {
            let q = yaw_quat(p.yaw);
            vec![
                grip_qpos(p.grip),
                -grip_qpos(p.grip),
                p.x,
                p.y,
                p.z,
                q[0],
                q[1],
                q[2],
                q[3],
            ]
        }),
        dones: rewards.clone(),
        rewards,
        image_size: size,
        agentview: d.frames.clone(),
        eye_in_hand: d.wrist.clone(),
        joint_states: rows(&|p| {
            vec![
                p.x / 100.0,
                p.y / 100.0,
                p.z,
                p.yaw,
                p.roll,
                p.pitch,
                p.grip,
            ]
        }),
        gripper_states: rows(&|p| vec![grip_qpos(p.grip), -grip_qpos(p.grip)]),
        ee_pos: rows(&|p| vec![p.x, p.y, p.z]),
        ee_ori: rows(&|p| vec![p.roll, p.pitch, p.yaw]),
    }
}

fn grip_qpos(grip: f64) -> f64 {
    0.04 * (1.0 - grip) / 2.0
}

fn yaw_quat(yaw: f64) -> [f64; 4] {
    [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
}

fn state_vector(p: &Pose) -> Vec<f64> {
    let mut v = vec![0.0; STATE_DIM];
    v[..7].copy_from_slice(&[p.x, p.y, p.z, p.yaw, p.roll, p.pitch, p.grip]);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marker_moves_with_the_translation_action() {
        let mut p = Pose {
            x: 50.0,
            y: 50.0,
            z: 0.5,
            yaw: 0.0,
            roll: 0.0,
            pitch: 0.0,
            grip: -1.0,
        };
        p.apply(&[1.0, -0.5, 0.5, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!((p.x, p.y), (55.0, 47.5));
        assert!((p.z - 0.54).abs() < 1e-12);
        assert_eq!(p.grip, 1.0);
    }

    #[test]
    fn same_seed_same_demo() {
        let a = simulate(&mut ChaCha8Rng::seed_from_u64(7), 3, 10, 32);
        let b = simulate(&mut ChaCha8Rng::seed_from_u64(7), 3, 10, 32);
        assert_eq!(a.actions, b.actions);
        assert_eq!(a.frames, b.frames);
        let c = simulate(&mut ChaCha8Rng::seed_from_u64(8), 3, 10, 32);
        assert_ne!(a.actions, c.actions);
    }

    #[test]
    fn frames_change_between_steps() {
        let d = simulate(&mut ChaCha8Rng::seed_from_u64(1), 0, 5, 64);
        let f = 64 * 64 * 3;
        assert_ne!(d.frames[..f], d.frames[f..2 * f]);
    }
}
