//! The LeRobot source reader: one dataset directory (v3.0 or v2.1) in, its
//! episodes out, each episode's rows joined with its frames and split into the step
//! columns the mapping names.

use super::cameras::Camera;
use super::data::{frames, in_episode, vectors};
use super::files::dataset_files;
use super::info::{read_info, Info};
use super::mapping::{LerobotMapping, CONVENTIONS};
use super::meta::{read_episodes, read_tasks, Episode};
use super::rows::DataRows;
use crate::error::IngestError;
use crate::init_states;
use crate::source::{
    EpisodeMeta, EpisodeSummary, Matrix, SourceLayout, SourceMeta, SourceReader, StepChunk,
    StepData, StepSink,
};
use crate::source_path::read_regular;
use crate::validate::validate_steps;
use deltalake::arrow::array::RecordBatch;
use serde_json::{json, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Name recorded in `episodes.source_format`.
pub const FORMAT: &str = "lerobot";

/// The key of the mapping in a LeRobot source's `attrs`.
pub const MAPPING_ATTR: &str = "lerobot_mapping";

/// The file whose presence makes a directory a LeRobot dataset.
pub const MARKER: &str = "meta/info.json";

/// Reads LeRobot datasets through a [`LerobotMapping`].
#[derive(Debug, Clone, Default)]
pub struct LerobotReader {
    mapping: LerobotMapping,
}

impl LerobotReader {
    /// A reader that maps features to columns as `mapping` says.
    pub fn new(mapping: LerobotMapping) -> LerobotReader {
        LerobotReader { mapping }
    }
}

impl SourceReader for LerobotReader {
    fn format(&self) -> &'static str {
        FORMAT
    }

    fn extensions(&self) -> &'static [&'static str] {
        &[]
    }

    fn layout(&self) -> SourceLayout {
        SourceLayout::Directory { marker: MARKER }
    }

    fn source_files(&self, dir: &Path) -> Result<Vec<PathBuf>, IngestError> {
        dataset_files(dir)
    }

    fn read_into(
        &self,
        path: &Path,
        dataset: Option<&str>,
        sink: &mut dyn StepSink,
    ) -> Result<SourceMeta, IngestError> {
        let info = read_info(path)?;
        let info_file = path.join(MARKER).display().to_string();
        self.mapping.check(&info_file, &info)?;
        let episodes = read_episodes(path, &info)?;
        let tasks: BTreeMap<String, i64> = read_tasks(path, &info)?
            .into_iter()
            .map(|(index, text)| (text, index))
            .collect();
        let dataset = dataset.map_or_else(|| dataset_name(path), str::to_string);
        let attrs = file_attrs(&info_file, &self.mapping)?;
        let convention = self.convention(&info_file, &attrs["lerobot_info"])?;
        let starts = exported_starts(&info_file, &attrs["lerobot_info"], &episodes)?;
        let mut read = Episodes::new(path, &info, &self.mapping, &episodes);
        let mut summaries = Vec::with_capacity(episodes.len());
        for episode in &episodes {
            let (demo_key, steps) = read.episode(episode)?;
            let len = steps.len;
            sink.push(StepChunk {
                demo_key: &demo_key,
                first: 0,
                total: len,
                steps,
            })?;
            let mut meta =
                self.episode_meta((&info, &tasks, &convention), episode, demo_key, &dataset);
            if let Some(started) = starts.get(&episode.index) {
                meta.attrs[init_states::ATTR] = started.clone();
            }
            summaries.push(EpisodeSummary { meta, len });
        }
        Ok(SourceMeta {
            attrs,
            episodes: summaries,
        })
    }
}

impl LerobotReader {
    /// The frames' convention: the mapping's, else what a raidstore export recorded
    /// in `info.json` (checked), else `upright`.
    fn convention(&self, info_file: &str, info: &Value) -> Result<String, IngestError> {
        if let Some(c) = &self.mapping.image_convention {
            return Ok(c.clone());
        }
        match info.pointer("/raidstore/image_convention") {
            None => Ok("upright".into()),
            Some(Value::String(c)) if CONVENTIONS.contains(&c.as_str()) => Ok(c.clone()),
            Some(other) => Err(IngestError::invalid(
                info_file,
                "raidstore.image_convention",
                format!("{other} (expected \"upright\" or \"opengl\")"),
            )),
        }
    }

    /// The facts of `episode`: its first task is its language and its task name,
    /// and that task's index in the dataset's `tasks` is its task index.
    fn episode_meta(
        &self,
        (info, tasks, convention): (&Info, &BTreeMap<String, i64>, &str),
        episode: &Episode,
        demo_key: String,
        dataset: &str,
    ) -> EpisodeMeta {
        let language = episode.tasks.first().cloned().unwrap_or_default();
        EpisodeMeta {
            demo_key,
            dataset: dataset.to_string(),
            task_index: tasks.get(&language).map(|i| *i as i32),
            task_name: language.clone(),
            language,
            fps: info.fps,
            image_convention: convention.to_string(),
            attrs: json!({ "episode_index": episode.index, "tasks": episode.tasks }),
        }
    }
}

/// The LIBERO init states each episode started from, by episode index, as a
/// raidstore export recorded them in `info.json`
/// (`raidstore.benchmark_init_states`, in episode-index order): the demos keep
/// them through a round trip, and `eval` still refuses those states.
fn exported_starts(
    info_file: &str,
    info: &Value,
    episodes: &[Episode],
) -> Result<BTreeMap<i64, Value>, IngestError> {
    let Some(list) = info.pointer("/raidstore/benchmark_init_states") else {
        return Ok(BTreeMap::new());
    };
    let field = "raidstore.benchmark_init_states";
    let list = list
        .as_array()
        .ok_or_else(|| IngestError::invalid(info_file, field, "not a list"))?;
    let mut out = BTreeMap::new();
    for e in episodes {
        let Some(started) = usize::try_from(e.index).ok().and_then(|i| list.get(i)) else {
            continue;
        };
        if started.is_null() {
            continue;
        }
        if serde_json::from_value::<Vec<init_states::InitStateRef>>(started.clone()).is_err() {
            return Err(IngestError::invalid(
                info_file,
                format!("{field}[{}]", e.index),
                "not a list of {suite, task, index, by}",
            ));
        }
        out.insert(e.index, started.clone());
    }
    Ok(out)
}

/// The name a dataset gets without `--dataset`: its directory's.
fn dataset_name(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .file_name()
        .map_or_else(|| "lerobot".into(), |n| n.to_string_lossy().into_owned())
}

/// The source's attributes: its `info.json` as written, and the mapping it was read by.
fn file_attrs(info_file: &str, mapping: &LerobotMapping) -> Result<Value, IngestError> {
    let text = read_regular(Path::new(info_file)).map_err(|error| IngestError::Io {
        file: info_file.to_string(),
        error,
    })?;
    let info: Value = serde_json::from_slice(&text)
        .map_err(|e| IngestError::invalid(info_file, "(the file)", e.to_string()))?;
    Ok(json!({ "lerobot_info": info, MAPPING_ATTR: mapping }))
}

/// A dataset being read episode after episode: the data file and the video files
/// at hand stay open from one episode to the next.
struct Episodes<'a> {
    dir: &'a Path,
    info: &'a Info,
    mapping: &'a LerobotMapping,
    listed: BTreeSet<i64>,
    rows: DataRows,
    agentview: Camera,
    eye_in_hand: Option<Camera>,
}

impl<'a> Episodes<'a> {
    /// The reading of `episodes` of the dataset at `dir`.
    fn new(
        dir: &'a Path,
        info: &'a Info,
        mapping: &'a LerobotMapping,
        episodes: &[Episode],
    ) -> Episodes<'a> {
        Episodes {
            dir,
            info,
            mapping,
            listed: episodes.iter().map(|e| e.index).collect(),
            rows: DataRows::default(),
            agentview: Camera::new(info, &mapping.agentview),
            eye_in_hand: mapping.eye_in_hand.as_ref().map(|k| Camera::new(info, k)),
        }
    }

    /// `episode`'s key and steps, validated.
    fn episode(&mut self, episode: &Episode) -> Result<(String, StepData), IngestError> {
        let (file, rows) = self.rows.of((self.dir, self.info), episode, &self.listed)?;
        let timing = frames(&file, &rows).map_err(|e| in_episode(e, episode.index))?;
        timing.check_grid(&file, self.info.fps, self.mapping.tolerance_s)?;
        let len = rows.num_rows();
        let at = |key: &str| format!("episode {}, {key}", episode.index);
        let action = vectors(&file, &rows, &self.mapping.action, 7)
            .map_err(|e| in_episode(e, episode.index))?;
        let mut steps = StepData {
            len,
            actions: action,
            rewards: vec![0.0; len],
            dones: (0..len).map(|i| i + 1 == len).collect(),
            ..StepData::default()
        };
        self.fill_state(&file, &rows, episode, &mut steps)?;
        self.fill_frames(&file, &rows, episode, &timing.timestamp, &mut steps)?;
        let demo_key = format!("episode_{:06}", episode.index);
        validate_steps(&steps, &file, &|f| at(f))?;
        Ok((demo_key, steps))
    }

    /// The state columns, sliced from the state feature.
    fn fill_state(
        &self,
        file: &str,
        rows: &RecordBatch,
        episode: &Episode,
        steps: &mut StepData,
    ) -> Result<(), IngestError> {
        let Some(key) = &self.mapping.state else {
            return Ok(());
        };
        let width = self.info.features[key].shape[0];
        let state = vectors(file, rows, key, width).map_err(|e| in_episode(e, episode.index))?;
        for (column, [start, end]) in &self.mapping.state_slices {
            let m = Matrix {
                width: end - start,
                values: state
                    .chunks_exact(width)
                    .flat_map(|row| row[*start..*end].iter().map(|v| *v as f64))
                    .collect(),
            };
            let slot = match column.as_str() {
                "joint_states" => &mut steps.joint_states,
                "gripper_states" => &mut steps.gripper_states,
                "ee_pos" => &mut steps.ee_pos,
                "ee_ori" => &mut steps.ee_ori,
                "ee_states" => &mut steps.ee_states,
                _ => &mut steps.robot_states,
            };
            *slot = Some(m);
        }
        Ok(())
    }

    /// The frames of both cameras, which must be of one size.
    fn fill_frames(
        &mut self,
        file: &str,
        rows: &RecordBatch,
        episode: &Episode,
        timestamps: &[f64],
        steps: &mut StepData,
    ) -> Result<(), IngestError> {
        let at = (self.dir, self.info);
        steps.agentview = self
            .agentview
            .frames(at, episode, timestamps, (file, rows))?;
        (steps.height, steps.width) = self.agentview.size();
        if let Some(wrist) = &mut self.eye_in_hand {
            if wrist.size() != self.agentview.size() {
                let info_file = self.dir.join(MARKER).display().to_string();
                return Err(IngestError::invalid(
                    &info_file,
                    format!("features.{}.shape", wrist.key()),
                    format!(
                        "the wrist frames are {:?}, the third-person frames {:?}: a store keeps one frame size per episode",
                        wrist.size(),
                        self.agentview.size()
                    ),
                ));
            }
            steps.eye_in_hand = Some(wrist.frames(at, episode, timestamps, (file, rows))?);
        }
        Ok(())
    }
}
