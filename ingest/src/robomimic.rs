//! Writing robomimic-layout HDF5 files, the layout of the official LIBERO demos:
//! one file per task, `data/demo_<i>` groups, frames bottom-up, and the same file
//! and demo attributes. Used by `raidstore synth` and by simulator collection.
//!
//! Bytes are deterministic: the same demos give the same file, so re-ingesting a
//! re-written file is a no-op.

use hdf5::types::VarLenUnicode;
use hdf5::{Group, H5Type};
use raid_store::user_file::{OutputGuard, Staged};
use raid_store::StoreError;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Why a robomimic file could not be written (nothing was replaced).
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The path is refused (inside the store), or its temporary file could not be
    /// made or renamed into place.
    #[error(transparent)]
    Output(#[from] StoreError),
    /// HDF5 refused to write the file.
    #[error("{}: {reason}", path.display())]
    Hdf5 {
        /// The file as named.
        path: PathBuf,
        /// What HDF5 said (rendered on the writing thread, where its error stack lives).
        reason: String,
    },
}

/// The file-level attributes of `data`.
#[derive(Debug, Clone, Default)]
pub struct FileAttrs {
    /// `env_name`: the robosuite environment the demos were recorded in.
    pub env_name: String,
    /// `problem_info` (JSON text).
    pub problem_info: String,
    /// `bddl_file_name` (its folder is the suite).
    pub bddl_file_name: String,
    /// `bddl_file_content`: the task's whole BDDL text (its goal, objects, regions).
    pub bddl_file_content: String,
    /// `env_args` (JSON text).
    pub env_args: String,
    /// Further text attributes, in order.
    pub text: Vec<(String, String)>,
    /// Further integer attributes, in order.
    pub ints: Vec<(String, i64)>,
}

/// One demonstration, row-major columns of `len` rows each.
#[derive(Debug, Clone, Default)]
pub struct DemoRecord {
    /// Steps.
    pub len: usize,
    /// `model_file` attribute (MuJoCo XML).
    pub model_file: String,
    /// `init_state` attribute (flattened simulator state).
    pub init_state: Vec<f64>,
    /// Further integer attributes of the demo group.
    pub ints: Vec<(String, i64)>,
    /// Further text attributes of the demo group.
    pub text: Vec<(String, String)>,
    /// `len x 7` actions.
    pub actions: Vec<f64>,
    /// `len x S` simulator state before each step.
    pub states: Vec<f64>,
    /// `len x 9` robot state (gripper qpos, eef pos, eef quat).
    pub robot_states: Vec<f64>,
    /// Reward per step.
    pub rewards: Vec<u8>,
    /// Done flag per step.
    pub dones: Vec<u8>,
    /// Frame height and width.
    pub image_size: usize,
    /// `len` bottom-up frames of the third-person camera.
    pub agentview: Vec<u8>,
    /// `len` bottom-up frames of the wrist camera.
    pub eye_in_hand: Vec<u8>,
    /// `len x 7` joint positions.
    pub joint_states: Vec<f64>,
    /// `len x 2` gripper finger positions.
    pub gripper_states: Vec<f64>,
    /// `len x 3` end-effector position.
    pub ee_pos: Vec<f64>,
    /// `len x 3` end-effector orientation (axis-angle).
    pub ee_ori: Vec<f64>,
}

/// Writes `demos` as one file at `path` (checked by `guard`), with `num_demos`
/// and `total` filled in: created new under a random temporary name (never
/// through a name planted beside it) and renamed into place.
pub fn write_file(
    guard: &OutputGuard,
    path: &Path,
    attrs: &FileAttrs,
    demos: &[DemoRecord],
) -> Result<(), WriteError> {
    let hdf5_error = |e: hdf5::Error| WriteError::Hdf5 {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let mut staged = Staged::create_with(guard, path, |p| {
        // HDF5's own error for a name that exists says so only in words: tell the
        // temporary-name loop as an I/O error, so it draws another name.
        if p.symlink_metadata().is_ok() {
            return Err(std::io::ErrorKind::AlreadyExists.into());
        }
        hdf5::File::create_excl(p).map_err(|e| std::io::Error::other(e.to_string()))
    })?;
    write_groups(staged.file_mut(), attrs, demos).map_err(hdf5_error)?;
    staged.commit_with(|f| f.close().map_err(|e| std::io::Error::other(e.to_string())))?;
    Ok(())
}

/// The `data` group of a robomimic file and its demos.
fn write_groups(f: &hdf5::File, attrs: &FileAttrs, demos: &[DemoRecord]) -> hdf5::Result<()> {
    let data = f.create_group("data")?;
    str_attr(&data, "env_name", &attrs.env_name)?;
    str_attr(&data, "problem_info", &attrs.problem_info)?;
    str_attr(&data, "macros_image_convention", "opengl")?;
    str_attr(&data, "bddl_file_name", &attrs.bddl_file_name)?;
    str_attr(&data, "bddl_file_content", &attrs.bddl_file_content)?;
    str_attr(&data, "env_args", &attrs.env_args)?;
    for (k, v) in &attrs.text {
        str_attr(&data, k, v)?;
    }
    for (k, v) in &attrs.ints {
        scalar_attr(&data, k, *v)?;
    }
    scalar_attr(&data, "num_demos", demos.len() as i64)?;
    for (i, d) in demos.iter().enumerate() {
        write_demo(&data.create_group(&format!("demo_{i}"))?, d)?;
    }
    let total: usize = demos.iter().map(|d| d.len).sum();
    scalar_attr(&data, "total", total as i64)
}

fn write_demo(g: &Group, d: &DemoRecord) -> hdf5::Result<()> {
    let len = d.len;
    let size = d.image_size;
    scalar_attr(g, "num_samples", len as i64)?;
    str_attr(g, "model_file", &d.model_file)?;
    g.new_attr::<f64>()
        .shape(d.init_state.len())
        .create("init_state")?
        .write_raw(&d.init_state)?;
    for (k, v) in &d.ints {
        scalar_attr(g, k, *v)?;
    }
    for (k, v) in &d.text {
        str_attr(g, k, v)?;
    }
    let width = |v: &[f64]| v.len() / len.max(1);
    dataset(g, "actions", &[len, 7], &d.actions)?;
    dataset(g, "states", &[len, width(&d.states)], &d.states)?;
    dataset(g, "robot_states", &[len, 9], &d.robot_states)?;
    dataset(g, "rewards", &[len], &d.rewards)?;
    dataset(g, "dones", &[len], &d.dones)?;
    let obs = g.create_group("obs")?;
    dataset(&obs, "agentview_rgb", &[len, size, size, 3], &d.agentview)?;
    dataset(
        &obs,
        "eye_in_hand_rgb",
        &[len, size, size, 3],
        &d.eye_in_hand,
    )?;
    dataset(&obs, "joint_states", &[len, 7], &d.joint_states)?;
    dataset(&obs, "gripper_states", &[len, 2], &d.gripper_states)?;
    dataset(&obs, "ee_pos", &[len, 3], &d.ee_pos)?;
    dataset(&obs, "ee_ori", &[len, 3], &d.ee_ori)?;
    let ee_states: Vec<f64> = (0..len)
        .flat_map(|t| {
            d.ee_pos[t * 3..t * 3 + 3]
                .iter()
                .chain(&d.ee_ori[t * 3..t * 3 + 3])
                .copied()
        })
        .collect();
    dataset(&obs, "ee_states", &[len, 6], &ee_states)?;
    Ok(())
}

fn dataset<T: H5Type>(g: &Group, name: &str, shape: &[usize], values: &[T]) -> hdf5::Result<()> {
    g.new_dataset::<T>()
        .shape(shape.to_vec())
        .create(name)?
        .write_raw(values)
}

fn str_attr(g: &Group, name: &str, value: &str) -> hdf5::Result<()> {
    let v =
        VarLenUnicode::from_str(value).map_err(|e| hdf5::Error::from(e.to_string().as_str()))?;
    g.new_attr::<VarLenUnicode>()
        .shape(())
        .create(name)?
        .write_scalar(&v)
}

fn scalar_attr(g: &Group, name: &str, value: i64) -> hdf5::Result<()> {
    g.new_attr::<i64>()
        .shape(())
        .create(name)?
        .write_scalar(&value)
}

/// Axis-angle (3) of a unit quaternion given as `[x, y, z, w]` (robosuite's order).
pub fn quat_to_axis_angle(q: [f64; 4]) -> [f64; 3] {
    let w = q[3].clamp(-1.0, 1.0);
    let s = (1.0 - w * w).sqrt();
    if s < 1e-9 {
        return [0.0; 3];
    }
    let angle = 2.0 * w.acos();
    [q[0] / s * angle, q[1] / s * angle, q[2] / s * angle]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::libero::LiberoReader;
    use crate::source::SourceReader;

    fn demo(len: usize) -> DemoRecord {
        let n = |w: usize| (0..len * w).map(|i| i as f64 * 0.01).collect::<Vec<_>>();
        DemoRecord {
            len,
            model_file: "<mujoco/>".into(),
            init_state: vec![0.5; 4],
            ints: vec![("init_state_index".into(), 3)],
            text: vec![("render_mode".into(), "fast".into())],
            actions: n(7).iter().map(|v| v.min(1.0)).collect(),
            states: n(4),
            robot_states: n(9),
            rewards: (0..len).map(|t| u8::from(t + 1 == len)).collect(),
            dones: (0..len).map(|t| u8::from(t + 1 == len)).collect(),
            image_size: 4,
            agentview: vec![7; len * 48],
            eye_in_hand: vec![9; len * 48],
            joint_states: n(7),
            gripper_states: n(2),
            ee_pos: n(3),
            ee_ori: n(3),
        }
    }

    #[test]
    fn written_files_read_back_and_bytes_repeat() {
        let dir = tempfile::tempdir().unwrap();
        let attrs = FileAttrs {
            env_name: "Libero_Tabletop_Manipulation".into(),
            problem_info: r#"{"language_instruction": "pick it up"}"#.into(),
            bddl_file_name: "libero_spatial/task_a.bddl".into(),
            bddl_file_content: "(define)".into(),
            env_args: r#"{"env_kwargs": {"control_freq": 20}}"#.into(),
            ..Default::default()
        };
        let a = dir.path().join("a_demo.hdf5");
        let b = dir.path().join("b_demo.hdf5");
        let guard = OutputGuard::default();
        write_file(&guard, &a, &attrs, &[demo(3), demo(5)]).unwrap();
        write_file(&guard, &b, &attrs, &[demo(3), demo(5)]).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().flatten().collect();
        assert_eq!(names.len(), 2, "no temporary file is left: {names:?}");
        let eps = LiberoReader.read(&a, None).unwrap().episodes;
        assert_eq!(eps.len(), 2);
        assert_eq!(eps[1].steps.len, 5);
        assert_eq!(eps[0].meta.dataset, "libero_spatial");
        assert_eq!(eps[0].meta.task_name, "task_a");
        assert_eq!(eps[0].meta.language, "pick it up");
        assert_eq!(eps[0].steps.dones, [false, false, true]);
        assert_eq!(eps[0].steps.eye_in_hand.as_deref(), Some(&[9u8; 144][..]));
        assert_eq!(eps[0].meta.attrs["demo"]["render_mode"], "fast");
        assert_eq!(eps[0].meta.attrs["demo"]["init_state_index"], 3);
    }

    #[test]
    fn axis_angle_of_a_quarter_turn_about_z() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let v = quat_to_axis_angle([0.0, 0.0, h, h]);
        assert!((v[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-9, "{v:?}");
        assert_eq!(quat_to_axis_angle([0.0, 0.0, 0.0, 1.0]), [0.0; 3]);
    }
}
