//! The format-independent shape of a source: every reader (LIBERO HDF5, MCAP, ...)
//! turns one file into a list of episodes with their steps, column by column.

use crate::error::IngestError;
use std::path::{Path, PathBuf};

/// A row-major matrix of `rows x width` f64 values (one row per step).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Matrix {
    /// Values per row.
    pub width: usize,
    /// `rows * width` values.
    pub values: Vec<f64>,
}

impl Matrix {
    /// Rows of the matrix (one per step).
    pub fn rows(&self) -> usize {
        self.values.len().checked_div(self.width).unwrap_or(0)
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.values[i * self.width..(i + 1) * self.width]
    }
}

/// What is known about one demonstration besides its steps.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// Key of the demo inside its source, e.g. `demo_3`.
    pub demo_key: String,
    /// Dataset the episode belongs to (`libero_spatial`; a run's `--dataset` overrides).
    pub dataset: String,
    /// Task index in the benchmark's order, when known.
    pub task_index: Option<i32>,
    /// Task name as the source gives it (LIBERO: the BDDL file's stem).
    pub task_name: String,
    /// Language instruction.
    pub language: String,
    /// Control rate in Hz.
    pub fps: f64,
    /// Frame convention as recorded: `opengl` (bottom-up) or `upright`.
    pub image_convention: String,
    /// Raw demo-level attributes as JSON (the file's are [`SourceData::attrs`]).
    pub attrs: serde_json::Value,
}

/// The recorded steps of one demonstration, column by column.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepData {
    /// Number of steps.
    pub len: usize,
    /// `len x 7` actions, as recorded (actions[t] was applied before obs[t]).
    pub actions: Vec<f32>,
    /// Joint positions.
    pub joint_states: Option<Matrix>,
    /// Gripper finger positions.
    pub gripper_states: Option<Matrix>,
    /// End-effector position.
    pub ee_pos: Option<Matrix>,
    /// End-effector orientation.
    pub ee_ori: Option<Matrix>,
    /// End-effector position and orientation.
    pub ee_states: Option<Matrix>,
    /// Robot state vector.
    pub robot_states: Option<Matrix>,
    /// Flattened simulator state.
    pub states: Option<Matrix>,
    /// Reward per step.
    pub rewards: Vec<f32>,
    /// Done flag per step.
    pub dones: Vec<bool>,
    /// Frame height.
    pub height: usize,
    /// Frame width.
    pub width: usize,
    /// `len` frames of `height x width x 3` bytes from the third-person camera.
    pub agentview: Vec<u8>,
    /// `len` frames from the wrist camera, when recorded.
    pub eye_in_hand: Option<Vec<u8>>,
}

impl StepData {
    /// Bytes of one RGB frame: height x width x 3.
    pub fn frame_bytes(&self) -> usize {
        self.height * self.width * 3
    }

    /// Appends the steps of `next` (the chunk after these, of the same episode).
    pub fn extend(&mut self, next: StepData) {
        if self.len == 0 {
            *self = next;
            return;
        }
        self.len += next.len;
        self.actions.extend(next.actions);
        for (m, n) in [
            (&mut self.joint_states, next.joint_states),
            (&mut self.gripper_states, next.gripper_states),
            (&mut self.ee_pos, next.ee_pos),
            (&mut self.ee_ori, next.ee_ori),
            (&mut self.ee_states, next.ee_states),
            (&mut self.robot_states, next.robot_states),
            (&mut self.states, next.states),
        ] {
            if let (Some(m), Some(n)) = (m.as_mut(), n) {
                m.values.extend(n.values);
            }
        }
        self.rewards.extend(next.rewards);
        self.dones.extend(next.dones);
        self.agentview.extend(next.agentview);
        if let (Some(e), Some(n)) = (self.eye_in_hand.as_mut(), next.eye_in_hand) {
            e.extend(n);
        }
    }
}

/// One demonstration read from a source.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeData {
    /// Episode-level facts.
    pub meta: EpisodeMeta,
    /// Every step of the episode, in order.
    pub steps: StepData,
}

/// Everything read from one source file.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceData {
    /// File-level attributes as JSON, kept once per file (the `sources` table).
    pub attrs: serde_json::Value,
    /// Every episode of the file, in the file's order.
    pub episodes: Vec<EpisodeData>,
}

/// One episode of a source as a streamed read reports it: its facts and its length.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSummary {
    /// Episode-level facts.
    pub meta: EpisodeMeta,
    /// Number of steps.
    pub len: usize,
}

/// What a streamed read returns once every step went to its sink.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceMeta {
    /// File-level attributes as JSON, kept once per file (the `sources` table).
    pub attrs: serde_json::Value,
    /// Its episodes, in order.
    pub episodes: Vec<EpisodeSummary>,
}

/// A run of consecutive, validated steps of one episode.
#[derive(Debug)]
pub struct StepChunk<'a> {
    /// Key of the demo inside its source.
    pub demo_key: &'a str,
    /// Index of the chunk's first step in the episode.
    pub first: usize,
    /// Steps of the whole episode.
    pub total: usize,
    /// The chunk's steps: `first..first + steps.len` of the episode.
    pub steps: StepData,
}

/// Where a streamed read puts the steps it decodes, chunk by chunk, in order, so
/// that no reader needs a whole long log in memory.
pub trait StepSink {
    /// Takes the next chunk of steps (episodes in order, each chunk after the last).
    fn push(&mut self, chunk: StepChunk<'_>) -> Result<(), IngestError>;
}

/// A sink that keeps every episode's steps in memory (for [`SourceReader::read`]).
#[derive(Default)]
struct Collect(Vec<(String, StepData)>);

impl StepSink for Collect {
    fn push(&mut self, chunk: StepChunk<'_>) -> Result<(), IngestError> {
        match self.0.last_mut() {
            Some((key, steps)) if key == chunk.demo_key && chunk.first > 0 => {
                steps.extend(chunk.steps)
            }
            _ => self.0.push((chunk.demo_key.to_string(), chunk.steps)),
        }
        Ok(())
    }
}

/// How a format's sources lie on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceLayout {
    /// Each source is one file, found in folders by [`SourceReader::extensions`].
    File,
    /// Each source is a directory holding `marker` (a path inside it, such as
    /// `meta/info.json`); its identity is the sha256 over the files its reader
    /// reads ([`SourceReader::source_files`]).
    Directory {
        /// The file whose presence makes a directory a source.
        marker: &'static str,
    },
}

/// A reader for one input format: a file in, its episodes out (fully validated, or
/// an error naming file, demo and field).
pub trait SourceReader: Send + Sync {
    /// Name recorded in `episodes.source_format`.
    fn format(&self) -> &'static str;

    /// File extensions (lower case, no dot) picked up when a directory is given.
    fn extensions(&self) -> &'static [&'static str];

    /// Whether a source is a file or a directory ([`SourceLayout::File`] unless a
    /// format says otherwise).
    fn layout(&self) -> SourceLayout {
        SourceLayout::File
    }

    /// The files of the directory source at `dir` that it reads: its identity is
    /// hashed over them, so a file beside them (a note, a store kept inside the
    /// folder) changes nothing. Every regular file under `dir` unless a format
    /// names its own; an error names the file or field that stops the listing.
    fn source_files(&self, dir: &Path) -> Result<Vec<PathBuf>, IngestError> {
        crate::source_path::regular_files(dir).map_err(|error| IngestError::Io {
            file: dir.display().to_string(),
            error,
        })
    }

    /// Reads every episode of `path`, passing its steps to `sink` as they are
    /// decoded, and returns the file-level attributes and each episode's facts.
    /// `dataset` overrides the dataset name the reader would infer. On an error,
    /// what the sink took is not a source: its taker discards it.
    fn read_into(
        &self,
        path: &Path,
        dataset: Option<&str>,
        sink: &mut dyn StepSink,
    ) -> Result<SourceMeta, IngestError>;

    /// Reads every episode of `path` into memory, and its file-level attributes.
    fn read(&self, path: &Path, dataset: Option<&str>) -> Result<SourceData, IngestError> {
        let mut steps = Collect::default();
        let meta = self.read_into(path, dataset, &mut steps)?;
        let episodes = meta
            .episodes
            .into_iter()
            .zip(steps.0)
            .map(|(e, (_, steps))| EpisodeData {
                meta: e.meta,
                steps,
            })
            .collect();
        Ok(SourceData {
            attrs: meta.attrs,
            episodes,
        })
    }
}
