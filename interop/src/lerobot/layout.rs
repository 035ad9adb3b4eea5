//! What an exported dataset holds: its cameras, numeric features and index columns,
//! named as the Hub's LIBERO conversions name them (the inverse of the LeRobot
//! reader's default mapping), and the paths of its files.

use super::options::VideoCodec;
use raid_schemas::columns::steps as s;
use std::path::{Path, PathBuf};

/// The codebase version written (lerobot 0.4.4 reads it).
pub const CODEBASE_VERSION: &str = "v3.0";
/// Files per chunk folder, as lerobot's writer.
pub const CHUNKS_SIZE: usize = 1000;
/// A data file is closed once it holds this many MB (lerobot's default).
pub const DATA_FILES_SIZE_IN_MB: u64 = 100;
/// A video file is closed once it holds this many MB (lerobot's default).
pub const VIDEO_FILES_SIZE_IN_MB: u64 = 200;

/// The state feature: `ee_pos` (3) ++ `ee_ori` (3, axis-angle) ++ `gripper_states` (2).
pub const STATE_KEY: &str = "observation.state";
/// Names of the state's dimensions (the Hub's LIBERO conversions).
pub const STATE_NAMES: [&str; 8] = [
    "x",
    "y",
    "z",
    "axis_angle1",
    "axis_angle2",
    "axis_angle3",
    "gripper1",
    "gripper2",
];
/// The `steps` columns the state concatenates, with their widths.
pub const STATE_COLUMNS: [(&str, usize); 3] =
    [(s::EE_POS, 3), (s::EE_ORI, 3), (s::GRIPPER_STATES, 2)];
/// The action feature (the recorded `action`, 7-d).
pub const ACTION_KEY: &str = "action";
/// The width of the action.
pub const ACTION_DIM: usize = 7;
/// Each camera column and the image feature it becomes.
pub const CAMERA_KEYS: [(&str, &str); 2] = [
    (s::AGENTVIEW_RGB, "observation.images.image"),
    (s::EYE_IN_HAND_RGB, "observation.images.wrist_image"),
];
/// The per-frame index columns every data file ends with (`timestamp` is f32,
/// the others i64).
pub const INDEX_KEYS: [&str; 5] = [
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
];

/// One exported camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpec {
    /// The LeRobot feature key, e.g. `observation.images.image`.
    pub key: String,
    /// The `steps` column its frames come from.
    pub column: &'static str,
    /// Frame height in pixels.
    pub height: usize,
    /// Frame width in pixels.
    pub width: usize,
}

/// One exported feature column of the `features` table.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatSpec {
    /// The LeRobot feature key: `feat_<encoder name>_<camera>`.
    pub key: String,
    /// The encoder's id.
    pub encoder_id: String,
    /// The encoder's registered name (its id where it has none).
    pub encoder_name: String,
    /// The camera whose frames were encoded.
    pub camera: String,
    /// The vector's width (known once the first episode is read).
    pub dim: usize,
}

/// A numeric vector feature of the data files.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorSpec {
    /// The feature key.
    pub key: String,
    /// Its width.
    pub dim: usize,
    /// Its dimensions' names (`None`: null in `info.json`).
    pub names: Option<Vec<String>>,
}

/// What kind of statistics a feature has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatKind {
    /// Per-channel statistics of pixel values in [0, 1], shaped (3, 1, 1).
    Image,
    /// Per-dimension statistics of float values.
    Float,
    /// Per-dimension statistics of integer values (min and max stay integers).
    Int,
}

/// The shape of an export, fixed by its first episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Frames per second.
    pub fps: u32,
    /// How frames are written.
    pub video: VideoCodec,
    /// The exported cameras, in [`CAMERA_KEYS`] order.
    pub cameras: Vec<CameraSpec>,
    /// The exported feature columns.
    pub features: Vec<FeatSpec>,
    /// How the frames are stored: `opengl` (bottom-up) or `upright`.
    pub image_convention: String,
}

impl Layout {
    /// The numeric vector features, in data-file order: state, action, features.
    pub fn vectors(&self) -> Vec<VectorSpec> {
        let mut v = vec![
            VectorSpec {
                key: STATE_KEY.into(),
                dim: STATE_NAMES.len(),
                names: Some(STATE_NAMES.iter().map(|n| n.to_string()).collect()),
            },
            VectorSpec {
                key: ACTION_KEY.into(),
                dim: ACTION_DIM,
                names: Some(vec!["actions".into()]),
            },
        ];
        v.extend(self.features.iter().map(|f| VectorSpec {
            key: f.key.clone(),
            dim: f.dim,
            names: None,
        }));
        v
    }

    /// Every feature with statistics, in `info.json` order: cameras, vectors, index
    /// columns.
    pub fn stat_keys(&self) -> Vec<(String, StatKind)> {
        let mut keys: Vec<(String, StatKind)> = self
            .cameras
            .iter()
            .map(|c| (c.key.clone(), StatKind::Image))
            .collect();
        keys.extend(self.vectors().into_iter().map(|v| (v.key, StatKind::Float)));
        keys.push((INDEX_KEYS[0].into(), StatKind::Float));
        keys.extend(
            INDEX_KEYS[1..]
                .iter()
                .map(|k| (k.to_string(), StatKind::Int)),
        );
        keys
    }

    /// Whether frames go into videos (else PNGs in the data files).
    pub fn has_video(&self) -> bool {
        self.video != VideoCodec::None
    }
}

/// A (chunk, file) pair: where a data or video file sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FileSlot {
    /// The chunk folder's index.
    pub chunk: usize,
    /// The file's index inside the chunk.
    pub file: usize,
}

impl FileSlot {
    /// The slot after this one ([`CHUNKS_SIZE`] files to a chunk).
    pub fn next(self) -> FileSlot {
        if self.file + 1 == CHUNKS_SIZE {
            FileSlot {
                chunk: self.chunk + 1,
                file: 0,
            }
        } else {
            FileSlot {
                chunk: self.chunk,
                file: self.file + 1,
            }
        }
    }

    /// `data/chunk-CCC/file-FFF.parquet` under `root`.
    pub fn data_path(self, root: &Path) -> PathBuf {
        root.join(format!(
            "data/chunk-{:03}/file-{:03}.parquet",
            self.chunk, self.file
        ))
    }

    /// `videos/KEY/chunk-CCC/file-FFF.mp4` under `root`.
    pub fn video_path(self, root: &Path, key: &str) -> PathBuf {
        root.join(format!(
            "videos/{key}/chunk-{:03}/file-{:03}.mp4",
            self.chunk, self.file
        ))
    }
}

/// `info.json`'s template of data paths.
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// `info.json`'s template of video paths.
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// Where the episodes metadata goes (one file).
pub const EPISODES_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";
/// Where the tasks go.
pub const TASKS_FILE: &str = "meta/tasks.parquet";
/// Where the info goes.
pub const INFO_FILE: &str = "meta/info.json";
/// Where the statistics go.
pub const STATS_FILE: &str = "meta/stats.json";

/// A feature key for the features of `encoder_name` from `camera`: characters other
/// than letters, digits, `_`, `-` and `.` become `_` (a key may not hold `/`).
pub fn feature_key(encoder_name: &str, camera: &str) -> String {
    let clean = |s: &str| -> String {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    };
    format!("feat_{}_{}", clean(encoder_name), clean(camera))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_roll_over_into_the_next_chunk() {
        let s = FileSlot {
            chunk: 0,
            file: CHUNKS_SIZE - 1,
        };
        assert_eq!(s.next(), FileSlot { chunk: 1, file: 0 });
        assert_eq!(
            FileSlot { chunk: 2, file: 7 }.video_path(Path::new("/r"), "observation.images.image"),
            Path::new("/r/videos/observation.images.image/chunk-002/file-007.mp4")
        );
        assert_eq!(
            FileSlot::default().data_path(Path::new("r")),
            Path::new("r/data/chunk-000/file-000.parquet")
        );
    }

    #[test]
    fn keys_follow_the_hub_layout() {
        let l = Layout {
            fps: 20,
            video: VideoCodec::Av1,
            cameras: vec![],
            features: vec![FeatSpec {
                key: feature_key("gr 1/x", "agentview"),
                encoder_id: "e".into(),
                encoder_name: "gr 1/x".into(),
                camera: "agentview".into(),
                dim: 4,
            }],
            image_convention: "opengl".into(),
        };
        let keys: Vec<String> = l.stat_keys().into_iter().map(|k| k.0).collect();
        assert_eq!(
            keys,
            [
                "observation.state",
                "action",
                "feat_gr_1_x_agentview",
                "timestamp",
                "frame_index",
                "episode_index",
                "index",
                "task_index"
            ]
        );
    }
}
