//! Rollouts as robomimic-layout HDF5, the layout of the official LIBERO demos, so
//! they enter the store through the normal ingest path (and other tools read them).
//!
//! One file per task, demos in the order given. Nothing in a file depends on when
//! or by which job it was written: the same rollouts give the same bytes, and
//! ingesting them again is a no-op.

use crate::env::{Observation, ACTION_DIM};
use crate::render::RENDER_MODE_ATTR;
use crate::rollout::Rollout;
use raid_ingest::libero::TASK_INDEX_ATTR;
use raid_ingest::robomimic::{quat_to_axis_angle, write_file, DemoRecord, FileAttrs, WriteError};
use raid_store::user_file::OutputGuard;
use serde_json::json;
use std::path::{Path, PathBuf};

/// The simulator's name of the third-person camera.
pub const AGENTVIEW: &str = "agentview";
/// The simulator's name of the wrist camera.
pub const EYE_IN_HAND: &str = "robot0_eye_in_hand";
/// Both cameras, as a recording needs them.
pub fn recording_cameras() -> Vec<String> {
    vec![AGENTVIEW.to_string(), EYE_IN_HAND.to_string()]
}

/// The simulator camera behind a store camera name (`agentview`, `eye_in_hand`).
pub fn sim_camera(store_camera: &str) -> &str {
    match store_camera {
        "eye_in_hand" => EYE_IN_HAND,
        other => other,
    }
}

/// Why rollouts could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A rollout lacks a camera the file needs (it was run without rendering it).
    #[error("task {task}, init state {init_state}, step {step}: no `{camera}` frame (record with both cameras)")]
    MissingFrame {
        /// Index of the rollout's task in its suite.
        task: usize,
        /// Index of the init state the rollout started from.
        init_state: usize,
        /// Steps since the reset of the observation that lacks the frame.
        step: usize,
        /// Simulator camera the file needs, e.g. `robot0_eye_in_hand`.
        camera: String,
    },
    /// The rollouts of one file are of different tasks.
    #[error("rollouts of tasks {0} and {1} cannot share a file")]
    MixedTasks(usize, usize),
    /// The file could not be written (HDF5 refused it, or its path is refused).
    #[error(transparent)]
    Write(#[from] WriteError),
    /// The folder of the files could not be made.
    #[error("{}: {source}", path.display())]
    Folder {
        /// The folder.
        path: PathBuf,
        /// Why it could not be made.
        source: std::io::Error,
    },
}

/// Writes `rollouts` (all of one task, none empty) as `<dir>/<task name>_demo.hdf5`
/// (checked by `guard`); returns the path. `provenance` becomes text attributes of
/// the file.
pub fn write_task_file(
    guard: &OutputGuard,
    dir: &Path,
    rollouts: &[&Rollout],
    provenance: &[(String, String)],
) -> Result<PathBuf, RecordError> {
    let first = rollouts.first().expect("at least one rollout");
    if let Some(other) = rollouts
        .iter()
        .find(|r| r.request.task != first.request.task)
    {
        return Err(RecordError::MixedTasks(
            first.request.task,
            other.request.task,
        ));
    }
    let demos = rollouts
        .iter()
        .map(|r| demo_record(r))
        .collect::<Result<Vec<_>, _>>()?;
    let path = dir.join(format!("{}_demo.hdf5", first.task.task_name));
    write_file(guard, &path, &file_attrs(first, provenance), &demos)?;
    Ok(path)
}

/// The file attributes LIBERO's own demos carry, for `r`'s task.
fn file_attrs(r: &Rollout, provenance: &[(String, String)]) -> FileAttrs {
    let suite = &r.request.suite;
    let bddl = format!("{suite}/{}.bddl", r.task.task_name);
    let size = r.request.size;
    let env_args = json!({
        "type": 1,
        "env_name": "Libero_Tabletop_Manipulation",
        "problem_name": "libero_tabletop_manipulation",
        "bddl_file": bddl,
        "env_kwargs": {
            "control_freq": 20, "camera_heights": size, "camera_widths": size,
            "camera_names": r.request.cameras, "controller": "OSC_POSE",
        },
    });
    let problem = json!({
        "problem_name": "libero_tabletop_manipulation",
        "domain_name": "robosuite",
        "language_instruction": r.task.language,
    });
    FileAttrs {
        env_name: "Libero_Tabletop_Manipulation".into(),
        problem_info: problem.to_string(),
        bddl_file_name: bddl,
        bddl_file_content: r.task.bddl.clone(),
        env_args: env_args.to_string(),
        text: provenance.to_vec(),
        ints: vec![(TASK_INDEX_ATTR.into(), r.request.task as i64)],
    }
}

/// One rollout's columns: `states[t]` is the state before `actions[t]`, and
/// `obs[t]` what followed it, as LIBERO records them.
fn demo_record(r: &Rollout) -> Result<DemoRecord, RecordError> {
    let len = r.actions.len();
    let size = r.request.size as usize;
    let mut d = DemoRecord {
        len,
        model_file: String::new(),
        init_state: r.initial.sim_state.clone(),
        ints: vec![
            ("init_state_index".into(), r.request.init_state as i64),
            ("success".into(), i64::from(r.success)),
        ],
        text: vec![(RENDER_MODE_ATTR.into(), r.render.to_string())],
        image_size: size,
        ..Default::default()
    };
    let mut before: &Observation = &r.initial;
    for (t, (action, obs)) in r.actions.iter().zip(&r.observations).enumerate() {
        d.actions.extend_from_slice(&action[..ACTION_DIM]);
        d.states.extend_from_slice(&before.sim_state);
        let robot = &obs.robot;
        d.robot_states.extend_from_slice(&robot.gripper_qpos);
        d.robot_states.extend_from_slice(&robot.eef_pos);
        d.robot_states.extend_from_slice(&robot.eef_quat);
        d.rewards.push(u8::from(obs.reward > 0.0));
        d.dones
            .push(u8::from(obs.done || obs.success || t + 1 == len));
        let mut joints = robot.joint_pos.clone();
        joints.resize(7, 0.0);
        d.joint_states.extend_from_slice(&joints);
        d.gripper_states.extend_from_slice(&robot.gripper_qpos);
        d.ee_pos.extend_from_slice(&robot.eef_pos);
        d.ee_ori
            .extend_from_slice(&quat_to_axis_angle(robot.eef_quat));
        for (camera, out) in [
            (AGENTVIEW, &mut d.agentview),
            (EYE_IN_HAND, &mut d.eye_in_hand),
        ] {
            let frame = obs
                .frames
                .get(camera)
                .ok_or_else(|| RecordError::MissingFrame {
                    task: r.request.task,
                    init_state: r.request.init_state,
                    step: t,
                    camera: camera.into(),
                })?;
            out.extend_from_slice(&frame.pixels);
        }
        before = obs;
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Frame, RobotState, TaskInfo};
    use raid_ingest::{SimRolloutReader, SourceReader};
    use std::collections::BTreeMap;

    /// An observation whose every number is `v` (frames of both cameras, 2x2).
    fn obs(v: f64, cameras: bool) -> Observation {
        let frame = |c: u8| Frame {
            height: 2,
            width: 2,
            pixels: vec![c; 12],
        };
        let mut frames = BTreeMap::new();
        if cameras {
            frames.insert(AGENTVIEW.to_string(), frame(v as u8));
            frames.insert(EYE_IN_HAND.to_string(), frame(v as u8 + 100));
        }
        Observation {
            step: v as usize,
            robot: RobotState {
                joint_pos: vec![v; 7],
                eef_pos: [v; 3],
                eef_quat: [0.0, 0.0, 0.0, 1.0],
                gripper_qpos: [v, -v],
            },
            objects: BTreeMap::new(),
            frames,
            sim_state: vec![v; 5],
            reward: 0.0,
            done: false,
            success: false,
        }
    }

    fn rollout(task: usize, steps: usize, cameras: bool) -> Rollout {
        let mut observations: Vec<Observation> =
            (1..=steps).map(|t| obs(t as f64, cameras)).collect();
        observations.last_mut().unwrap().success = true;
        observations.last_mut().unwrap().reward = 1.0;
        Rollout {
            task: TaskInfo {
                task_name: format!("task_{task}"),
                language: "put it there".into(),
                bddl: "(define (problem p))".into(),
                init_states: 50,
                extents: BTreeMap::new(),
            },
            request: crate::env::ResetRequest {
                suite: "libero_spatial".into(),
                task,
                init_state: 7,
                cameras: recording_cameras(),
                size: 2,
            },
            initial: obs(0.0, cameras),
            actions: (0..steps).map(|t| [t as f64 / 10.0; ACTION_DIM]).collect(),
            observations,
            success: true,
            render: crate::render::RenderMode::Fast,
        }
    }

    #[test]
    fn states_precede_their_action_and_observations_follow_it() {
        let dir = tempfile::tempdir().unwrap();
        let r = rollout(3, 4, true);
        let path = write_task_file(&OutputGuard::default(), dir.path(), &[&r, &r], &[]).unwrap();
        assert!(path.ends_with("task_3_demo.hdf5"));
        let eps = SimRolloutReader
            .read(&path, Some("scripted"))
            .unwrap()
            .episodes;
        assert_eq!(eps.len(), 2);
        let (meta, s) = (&eps[0].meta, &eps[0].steps);
        assert_eq!(meta.dataset, "scripted");
        assert_eq!(meta.task_index, Some(3), "from the task index attribute");
        assert_eq!(meta.attrs["demo"][RENDER_MODE_ATTR], "fast");
        assert_eq!(meta.attrs["demo"]["init_state_index"], 7);
        assert_eq!(meta.image_convention, "opengl");
        assert_eq!(s.len, 4);
        // states[t] is the state before actions[t]: the initial one, then obs[t-1]'s.
        let states = s.states.as_ref().unwrap();
        assert_eq!(states.row(0), &[0.0; 5]);
        assert_eq!(states.row(3), &[3.0; 5]);
        // obs[t] is what followed actions[t].
        assert_eq!(s.joint_states.as_ref().unwrap().row(0), &[1.0; 7]);
        assert_eq!(s.actions[7], 0.1);
        assert_eq!(&s.agentview[..12], &[1u8; 12]);
        assert_eq!(&s.eye_in_hand.as_ref().unwrap()[..12], &[101u8; 12]);
        assert_eq!(s.dones, [false, false, false, true]);
        assert_eq!(s.rewards, [0.0, 0.0, 0.0, 1.0]);
        // The same rollouts, the same bytes.
        let again = tempfile::tempdir().unwrap();
        let path2 = write_task_file(&OutputGuard::default(), again.path(), &[&r, &r], &[]).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), std::fs::read(path2).unwrap());
    }

    #[test]
    fn a_rollout_without_both_cameras_or_of_another_task_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let blind = rollout(0, 2, false);
        let err = write_task_file(&OutputGuard::default(), dir.path(), &[&blind], &[]).unwrap_err();
        assert!(err.to_string().contains("no `agentview` frame"), "{err}");
        let (a, b) = (rollout(0, 2, true), rollout(1, 2, true));
        let err = write_task_file(&OutputGuard::default(), dir.path(), &[&a, &b], &[]).unwrap_err();
        assert!(matches!(err, RecordError::MixedTasks(0, 1)), "{err}");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "nothing written"
        );
    }
}
