//! Reader for LIBERO demonstration files (robomimic HDF5 layout): `data/demo_<i>`
//! groups with `actions`, `states`, `robot_states`, `rewards`, `dones` and `obs/*`.

use crate::bounds::{declared_bytes, rgb_frame_bytes, vector_width};
use crate::error::IngestError;
use crate::hdf5_attrs::attrs_to_json;
use crate::init_states::{self, InitStateRef};
use crate::source::{
    EpisodeMeta, EpisodeSummary, Matrix, SourceMeta, SourceReader, StepChunk, StepData, StepSink,
};
use crate::validate::validate_steps;
use hdf5::types::{IntSize, TypeDescriptor};
use hdf5::{Dataset, Group};
use hdf5::{LinkType, LocationToken};
use raid_schemas::schema::ACTION_DIM;
use raid_schemas::tasks;
use serde_json::{json, Map, Value};
use std::path::Path;

/// `source_format` of episodes read by [`LiberoReader`].
pub const FORMAT: &str = "libero_hdf5";

/// LIBERO's control rate (20 Hz) when `env_args` does not say otherwise.
const DEFAULT_FPS: f64 = 20.0;

/// File attribute with an explicit task index (written by `raidstore synth`), used
/// when the task is not in a known benchmark list.
pub const TASK_INDEX_ATTR: &str = "raidstore_task_index";

/// Reads LIBERO / robomimic demo files.
#[derive(Debug, Default, Clone, Copy)]
pub struct LiberoReader;

impl SourceReader for LiberoReader {
    fn format(&self) -> &'static str {
        FORMAT
    }

    fn extensions(&self) -> &'static [&'static str] {
        &["hdf5", "h5"]
    }

    fn read_into(
        &self,
        path: &Path,
        dataset: Option<&str>,
        sink: &mut dyn StepSink,
    ) -> Result<SourceMeta, IngestError> {
        let file = path.display().to_string();
        let h5 = hdf5::File::open(path).map_err(|e| IngestError::Unreadable {
            file: file.clone(),
            message: format!("cannot open as HDF5 (truncated or not an HDF5 file?): {e}"),
        })?;
        let data = h5.group("data").map_err(|_| {
            IngestError::invalid(
                &file,
                "data",
                "missing group `data` (not a LIBERO/robomimic demo file)",
            )
        })?;
        let h5err = |loc: &str, e: hdf5::Error| {
            IngestError::invalid(&file, loc, format!("cannot read: {e}"))
        };
        refuse_links(&h5, &file)?;
        let file_attrs = attrs_to_json(&data).map_err(|e| h5err("data (attributes)", e))?;
        let info = FileInfo::from_attrs(path, &file_attrs, dataset);

        let names = data.member_names().map_err(|e| h5err("data", e))?;
        let (keys, skipped) = demo_keys(names);
        if keys.is_empty() {
            return Err(IngestError::invalid(&file, "data", "no `demo_<i>` groups"));
        }
        for key in &skipped {
            tracing::warn!("{file}: data/{key}: skipped (not a `demo_<i>` group)");
        }
        let file_len = std::fs::metadata(path).map_or(0, |m| m.len());
        check_declared(&file, "data", &data, "num_demos", keys.len())?;
        let mut out = Vec::with_capacity(keys.len());
        for key in keys {
            let g = data
                .group(&key)
                .map_err(|e| h5err(&format!("data/{key}"), e))?;
            let steps = read_steps(&g, &file, &key, file_len)?;
            check_declared(&file, &format!("data/{key}"), &g, "num_samples", steps.len)?;
            validate_steps(&steps, &file, &|f| format!("data/{key}/{f}"))?;
            let demo_attrs =
                attrs_to_json(&g).map_err(|e| h5err(&format!("data/{key} (attributes)"), e))?;
            let started =
                init_states::demo_matches(info.suite.as_deref(), info.task_index, &demo_attrs);
            let len = steps.len;
            sink.push(StepChunk {
                demo_key: &key,
                first: 0,
                total: len,
                steps,
            })?;
            out.push(EpisodeSummary {
                meta: EpisodeMeta {
                    demo_key: key,
                    dataset: info.dataset.clone(),
                    task_index: info.task_index,
                    task_name: info.task_name.clone(),
                    language: info.language.clone(),
                    fps: info.fps,
                    image_convention: info.image_convention.clone(),
                    attrs: episode_attrs(demo_attrs, &skipped, &started),
                },
                len,
            });
        }
        let total = out.iter().map(|e| e.len).sum();
        check_declared(&file, "data", &data, "total", total)?;
        Ok(SourceMeta {
            attrs: Value::Object(file_attrs),
            episodes: out,
        })
    }
}

/// Refuses a link other than a hard one anywhere in the file `h5` (of `file`): an
/// external link would be followed into another file, a soft one may lead to
/// one, and a source is read from its own bytes only (they are its identity).
/// Every group is visited once, so a group linked into itself ends the walk.
fn refuse_links(h5: &hdf5::File, file: &str) -> Result<(), IngestError> {
    let unlisted =
        |loc: &str, e: hdf5::Error| IngestError::invalid(file, loc, format!("cannot list: {e}"));
    let mut visited: Vec<LocationToken> = Vec::new();
    let mut pending = vec![(h5.group("/").map_err(|e| unlisted("/", e))?, String::new())];
    while let Some((g, loc)) = pending.pop() {
        let token = g.loc_info().map_err(|e| unlisted(&loc, e))?.token;
        if visited.contains(&token) {
            continue;
        }
        visited.push(token);
        let mut links = Vec::new();
        g.iter_visit_default(|name, info| {
            links.push((name.to_string(), info.link_type));
            Ok(())
        })
        .map_err(|e| unlisted(&loc, e))?;
        for (name, kind) in links {
            let at = format!("{loc}/{name}").trim_start_matches('/').to_string();
            let why = match kind {
                LinkType::Hard => {
                    if let Ok(sub) = g.group(&name) {
                        pending.push((sub, at));
                    }
                    continue;
                }
                LinkType::External => "an external link into another file",
                LinkType::Soft => "a soft link (it may lead into another file)",
            };
            return Err(IngestError::invalid(
                file,
                at,
                format!("{why}; a source is read from its own file only"),
            ));
        }
    }
    Ok(())
}

/// Checks the count attribute `attr` of group `g` (at `loc` in `file`), where
/// it is there, against `found`, the count read.
fn check_declared(
    file: &str,
    loc: &str,
    g: &Group,
    attr: &str,
    found: usize,
) -> Result<(), IngestError> {
    let Ok(a) = g.attr(attr) else {
        return Ok(());
    };
    match a.read_scalar::<i64>() {
        Ok(declared) if usize::try_from(declared) == Ok(found) => Ok(()),
        Ok(declared) => Err(IngestError::invalid(
            file,
            format!("{loc} (attribute {attr})"),
            format!("says {declared}, but {found} were read"),
        )),
        // A count stored as another type is not one to compare.
        Err(_) => Ok(()),
    }
}

/// An episode's attributes: the demo's, the members of `data` that were skipped
/// as not demos, and the benchmark init states the demo started from (each only
/// when there were any). The file's are the source's.
fn episode_attrs(demo: Map<String, Value>, skipped: &[String], started: &[InitStateRef]) -> Value {
    let mut attrs = json!({ "demo": Value::Object(demo) });
    if !skipped.is_empty() {
        attrs["skipped_keys"] = json!(skipped);
    }
    if !started.is_empty() {
        attrs[init_states::ATTR] = json!(started);
    }
    attrs
}

/// The suite a LIBERO file's attributes name: the folder of its bddl file
/// (`.../bddl_files/libero_spatial/x.bddl`).
pub fn suite_of(file_attrs: &Map<String, Value>) -> Option<String> {
    let bddl = file_attrs.get("bddl_file_name")?.as_str()?;
    let folder = Path::new(bddl).parent()?.file_name()?.to_str()?;
    Some(folder.to_string())
}

/// Demo group names in numeric order (`demo_2` before `demo_10`), and the other
/// members, which are not demos, in name order.
pub fn demo_keys(names: Vec<String>) -> (Vec<String>, Vec<String>) {
    let mut keyed: Vec<(u64, String)> = Vec::new();
    let mut skipped = Vec::new();
    for n in names {
        match n.strip_prefix("demo_").and_then(|i| i.parse().ok()) {
            Some(i) => keyed.push((i, n)),
            None => skipped.push(n),
        }
    }
    keyed.sort();
    skipped.sort();
    (keyed.into_iter().map(|(_, n)| n).collect(), skipped)
}

/// The first of `names` that `g` has as a dataset, with the name it was found under
/// (LIBERO and robomimic name the same streams differently).
fn dataset_named(g: &Group, names: &[&'static str]) -> Option<(Dataset, &'static str)> {
    names
        .iter()
        .find_map(|n| g.dataset(n).ok().map(|d| (d, *n)))
}

/// Names of the third-person camera: LIBERO's, then robomimic's.
const AGENTVIEW: &[&str] = &["obs/agentview_rgb", "obs/agentview_image"];
/// Names of the wrist camera: LIBERO's, then robomimic's.
const EYE_IN_HAND: &[&str] = &["obs/eye_in_hand_rgb", "obs/robot0_eye_in_hand_image"];

/// A read error, with the remedy when the cause is a compression filter this build
/// of HDF5 cannot decode.
fn read_error(e: hdf5::Error) -> String {
    let msg = e.to_string();
    if msg.to_ascii_lowercase().contains("filter") {
        format!(
            "cannot read: {msg} (the dataset is compressed with an HDF5 filter this build cannot decode; \
             gzip, szip and lzf are supported: re-save it with `h5repack -f GZIP=4 IN OUT`)"
        )
    } else {
        format!("cannot read: {msg}")
    }
}

/// `source_format` of simulator rollouts (`raidstore sim collect`, `eval --record`).
pub const SIM_FORMAT: &str = "sim";

/// Reads robomimic files of simulator rollouts: the same layout, validation and
/// commit path as [`LiberoReader`], recorded with `source_format = "sim"`.
#[derive(Debug, Default, Clone, Copy)]
pub struct SimRolloutReader;

impl SourceReader for SimRolloutReader {
    fn format(&self) -> &'static str {
        SIM_FORMAT
    }

    fn extensions(&self) -> &'static [&'static str] {
        LiberoReader.extensions()
    }

    fn read_into(
        &self,
        path: &Path,
        dataset: Option<&str>,
        sink: &mut dyn StepSink,
    ) -> Result<SourceMeta, IngestError> {
        LiberoReader.read_into(path, dataset, sink)
    }
}

/// Episode facts shared by every demo of one file.
struct FileInfo {
    dataset: String,
    /// The suite of the bddl file, when the attributes name one.
    suite: Option<String>,
    task_index: Option<i32>,
    task_name: String,
    language: String,
    fps: f64,
    image_convention: String,
}

impl FileInfo {
    fn from_attrs(path: &Path, attrs: &Map<String, Value>, dataset: Option<&str>) -> Self {
        let text = |k: &str| attrs.get(k).and_then(Value::as_str).map(str::to_string);
        let json_attr = |k: &str| text(k).and_then(|s| serde_json::from_str::<Value>(&s).ok());
        let bddl = text("bddl_file_name").map(|b| Path::new(&b).to_path_buf());
        let suite = suite_of(attrs);
        let dataset = dataset
            .map(str::to_string)
            .or_else(|| suite.clone())
            .or_else(|| path.parent()?.file_name()?.to_str().map(str::to_string))
            .unwrap_or_else(|| "libero".into());
        let file_stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("unknown");
        let task_name = bddl
            .as_ref()
            .and_then(|b| b.file_stem()?.to_str().map(str::to_string))
            .unwrap_or_else(|| file_stem.trim_end_matches("_demo").to_string());
        let task_index = tasks::task_index(&dataset, &task_name).or_else(|| {
            attrs
                .get(TASK_INDEX_ATTR)
                .and_then(Value::as_i64)
                .map(|i| i as i32)
        });
        let language = json_attr("problem_info")
            .and_then(|p| p.get("language_instruction")?.as_str().map(str::to_string))
            .unwrap_or_default();
        let fps = json_attr("env_args")
            .and_then(|a| a.pointer("/env_kwargs/control_freq")?.as_f64())
            .unwrap_or(DEFAULT_FPS);
        // robosuite renders bottom-up unless its macro says otherwise.
        let image_convention = text("macros_image_convention").unwrap_or_else(|| "opengl".into());
        FileInfo {
            dataset,
            suite,
            task_index,
            task_name,
            language,
            fps,
            image_convention,
        }
    }
}

/// The steps of demo group `g` (`data/<key>` of `file`, a file of `file_len`
/// bytes): every dataset's declared extent is checked against the bytes the file
/// has before it is read.
fn read_steps(g: &Group, file: &str, key: &str, file_len: u64) -> Result<StepData, IngestError> {
    let loc = |f: &str| format!("data/{key}/{f}");
    let bad = |f: &str, m: String| IngestError::invalid(file, loc(f), m);
    let h5 = |f: &str, e: hdf5::Error| bad(f, read_error(e));
    let fits = |ds: &Dataset, f: &str, element: usize| {
        fits_in(ds, element, file_len).map_err(|m| bad(f, m))
    };
    let (n, actions) = read_actions(g, &bad, file_len)?;

    let (av, av_name) = dataset_named(g, AGENTVIEW).ok_or_else(|| {
        bad(
            AGENTVIEW[0],
            format!("missing dataset (also looked for `{}`)", AGENTVIEW[1]),
        )
    })?;
    let (height, width) = frame_shape(&av, n, &|m| bad(av_name, m))?;
    fits(&av, av_name, 1)?;
    let agentview = av.read_raw::<u8>().map_err(|e| h5(av_name, e))?;
    let eye_in_hand = match dataset_named(g, EYE_IN_HAND) {
        None => None,
        Some((ds, name)) => {
            let hw = frame_shape(&ds, n, &|m| bad(name, m))?;
            if hw != (height, width) {
                return Err(bad(
                    name,
                    format!(
                        "frame size {}x{} differs from agentview's {height}x{width}",
                        hw.0, hw.1
                    ),
                ));
            }
            fits(&ds, name, 1)?;
            Some(ds.read_raw::<u8>().map_err(|e| h5(name, e))?)
        }
    };
    let matrix_of = |names: &[&'static str]| -> Result<Option<Matrix>, IngestError> {
        let Some((ds, f)) = dataset_named(g, names) else {
            return Ok(None);
        };
        let shape = ds.shape();
        let width = match shape.as_slice() {
            [t] if *t == n => 1,
            [t, w] if *t == n => vector_width(*w as u64).map_err(|e| bad(f, e.to_string()))?,
            _ => {
                return Err(bad(
                    f,
                    format!(
                        "length mismatch: expected shape ({n}, k) like actions, found {}",
                        fmt_shape(&shape)
                    ),
                ))
            }
        };
        fits(&ds, f, 8)?;
        let values = ds.read_raw::<f64>().map_err(|e| h5(f, e))?;
        Ok(Some(Matrix { width, values }))
    };
    let matrix = |f: &'static str| matrix_of(&[f]);
    let column = |f: &'static str| -> Result<Option<Vec<f64>>, IngestError> {
        Ok(matrix(f)?.map(|m| (0..n).map(|i| m.row(i)[0]).collect()))
    };
    let rewards = column("rewards")?.unwrap_or_else(|| vec![0.0; n]);
    // Only the last `dones` entry is 1 in LIBERO files; default to that when absent.
    let dones = column("dones")?
        .unwrap_or_else(|| (0..n).map(|i| if i + 1 == n { 1.0 } else { 0.0 }).collect());
    Ok(StepData {
        len: n,
        actions,
        joint_states: matrix_of(&["obs/joint_states", "obs/robot0_joint_pos"])?,
        gripper_states: matrix_of(&["obs/gripper_states", "obs/robot0_gripper_qpos"])?,
        ee_pos: matrix_of(&["obs/ee_pos", "obs/robot0_eef_pos"])?,
        ee_ori: matrix("obs/ee_ori")?,
        ee_states: matrix("obs/ee_states")?,
        robot_states: matrix("robot_states")?,
        states: matrix("states")?,
        rewards: rewards.into_iter().map(|r| r as f32).collect(),
        dones: dones.into_iter().map(|d| d != 0.0).collect(),
        height,
        width,
        agentview,
        eye_in_hand,
    })
}

/// Checks that dataset `ds`, of `element`-byte values, declares no more data than
/// a file of `file_len` bytes can hold.
fn fits_in(ds: &Dataset, element: usize, file_len: u64) -> Result<(), String> {
    declared_bytes(&ds.shape(), element, file_len)
        .map(|_| ())
        .map_err(|e| format!("{}: {e}", fmt_shape(&ds.shape())))
}

/// The `(T, 7)` actions of demo group `g` as f32, and `T`; `bad` names a field's error.
fn read_actions(
    g: &Group,
    bad: &dyn Fn(&str, String) -> IngestError,
    file_len: u64,
) -> Result<(usize, Vec<f32>), IngestError> {
    let actions_ds = g
        .dataset("actions")
        .map_err(|_| bad("actions", "missing dataset".into()))?;
    let shape = actions_ds.shape();
    if shape.len() != 2 || shape[1] != ACTION_DIM as usize {
        return Err(bad(
            "actions",
            format!(
                "expected shape (T, {ACTION_DIM}), found {}",
                fmt_shape(&shape)
            ),
        ));
    }
    fits_in(&actions_ds, 8, file_len).map_err(|m| bad("actions", m))?;
    let actions = actions_ds
        .read_raw::<f64>()
        .map_err(|e| bad("actions", read_error(e)))?
        .into_iter()
        .map(|v| v as f32)
        .collect();
    Ok((shape[0], actions))
}

/// Checks a frame dataset is (n, H, W, 3) uint8 and returns (H, W).
fn frame_shape(
    ds: &Dataset,
    n: usize,
    bad: &dyn Fn(String) -> IngestError,
) -> Result<(usize, usize), IngestError> {
    let shape = ds.shape();
    match shape.as_slice() {
        [t, h, w, 3] if *t == n => {
            rgb_frame_bytes(*h as u64, *w as u64).map_err(|e| bad(e.to_string()))?;
        }
        [t, _, _, 3] => {
            return Err(bad(format!(
                "length mismatch: actions has {n} rows, frames have {t}"
            )))
        }
        _ => {
            return Err(bad(format!(
                "expected shape (T, H, W, 3), found {}",
                fmt_shape(&shape)
            )))
        }
    }
    let dtype = ds
        .dtype()
        .and_then(|d| d.to_descriptor())
        .map_err(|e| bad(format!("cannot read type: {e}")))?;
    if dtype != TypeDescriptor::Unsigned(IntSize::U1) {
        return Err(bad(format!("expected uint8 frames, found {dtype}")));
    }
    Ok((shape[1], shape[2]))
}

fn fmt_shape(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    format!("({})", parts.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn demo_keys_sort_numerically() {
        let names = ["demo_10", "demo_2", "mask", "demo_1", "demo_x"]
            .map(String::from)
            .to_vec();
        let (keys, skipped) = demo_keys(names);
        assert_eq!(keys, ["demo_1", "demo_2", "demo_10"]);
        assert_eq!(skipped, ["demo_x", "mask"]);
    }

    proptest! {
        #[test]
        fn demo_keys_keep_every_demo_in_order(mut ids in proptest::collection::btree_set(0u64..100_000, 0..50)) {
            let names: Vec<String> = ids.iter().rev().map(|i| format!("demo_{i}")).collect();
            let (keys, _) = demo_keys(names);
            let back: Vec<u64> = keys.iter().map(|k| k[5..].parse().unwrap()).collect();
            let expected: Vec<u64> = std::mem::take(&mut ids).into_iter().collect();
            prop_assert_eq!(back, expected);
        }
    }
}
