//! `meta/info.json`: the dataset's shape as lerobot 0.4.4 reads it (codebase
//! version, counts, fps, path templates, features in order), plus a `raidstore`
//! object saying where the episodes came from (dataset, or bank id and split), the
//! episode ids in episode-index order, the frames' image convention and what each
//! feature column was made from.

use super::json::Ordered;
use super::layout::{
    Layout, CHUNKS_SIZE, CODEBASE_VERSION, DATA_FILES_SIZE_IN_MB, DATA_PATH, STATE_COLUMNS,
    VIDEO_FILES_SIZE_IN_MB, VIDEO_PATH,
};
use super::select::Provenance;
use super::video::codec_name;
use raid_schemas::columns::episodes::ATTRS_INIT_STATES as INIT_STATES_KEY;
use serde_json::{json, Value};

/// The counts `info.json` records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Totals {
    /// Episodes.
    pub episodes: usize,
    /// Frames.
    pub frames: usize,
    /// Tasks.
    pub tasks: usize,
}

/// The `features` object: cameras, vectors, then the index columns.
fn features(layout: &Layout) -> Ordered {
    let mut f = Ordered::default();
    for c in &layout.cameras {
        let shape = json!([c.height, c.width, 3]);
        let names = json!(["height", "width", "channel"]);
        let entry = if layout.has_video() {
            json!({
                "dtype": "video", "shape": shape, "names": names,
                "info": {
                    "video.height": c.height, "video.width": c.width,
                    "video.codec": codec_name(layout.video), "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": false, "video.fps": layout.fps,
                    "video.channels": 3, "has_audio": false
                }
            })
        } else {
            json!({"dtype": "image", "shape": shape, "names": names})
        };
        f.push(&c.key, entry);
    }
    for v in layout.vectors() {
        f.push(
            &v.key,
            json!({"dtype": "float32", "shape": [v.dim], "names": v.names}),
        );
    }
    f.push(
        "timestamp",
        json!({"dtype": "float32", "shape": [1], "names": null}),
    );
    for k in ["frame_index", "episode_index", "index", "task_index"] {
        f.push(k, json!({"dtype": "int64", "shape": [1], "names": null}));
    }
    f
}

/// The exported episodes, in episode-index order.
#[derive(Debug, Clone, Copy)]
pub struct Exported<'a> {
    /// Their ids in the store.
    pub ids: &'a [String],
    /// The LIBERO benchmark init states each started from, as the store recorded
    /// them (null where it recorded none): `ingest lerobot` reads them back, so
    /// `eval` still refuses the init states the demos started from.
    pub init_states: &'a [Value],
}

/// The `raidstore` object: provenance, episode ids and init states, conventions,
/// column sources.
fn raidstore(layout: &Layout, provenance: &Provenance, episodes: Exported<'_>) -> Value {
    let cameras: serde_json::Map<String, Value> = layout
        .cameras
        .iter()
        .map(|c| (c.key.clone(), json!(c.column)))
        .collect();
    let feats: serde_json::Map<String, Value> = layout
        .features
        .iter()
        .map(|f| {
            (
                f.key.clone(),
                json!({"encoder_id": f.encoder_id, "encoder_name": f.encoder_name, "camera": f.camera, "dim": f.dim}),
            )
        })
        .collect();
    let mut state_from = Vec::new();
    let mut at = 0;
    for (col, w) in STATE_COLUMNS {
        state_from.push(json!({"column": col, "slice": [at, at + w]}));
        at += w;
    }
    json!({
        "exported_by": format!("raidstore {}", env!("CARGO_PKG_VERSION")),
        "provenance": provenance,
        "episode_ids": episodes.ids,
        INIT_STATES_KEY: episodes.init_states,
        "image_convention": layout.image_convention,
        "columns": {
            "cameras": cameras,
            "observation.state": state_from,
            "action": "action",
            "features": feats,
        }
    })
}

/// The whole `info.json` text.
pub fn info_json(
    layout: &Layout,
    totals: Totals,
    robot_type: Option<&str>,
    provenance: &Provenance,
    episodes: Exported<'_>,
) -> String {
    let mut info = Ordered::default();
    info.push("codebase_version", CODEBASE_VERSION)
        .push("robot_type", robot_type.map_or(Value::Null, |r| json!(r)))
        .push("total_episodes", totals.episodes)
        .push("total_frames", totals.frames)
        .push("total_tasks", totals.tasks)
        .push("chunks_size", CHUNKS_SIZE)
        .push("data_files_size_in_mb", DATA_FILES_SIZE_IN_MB)
        .push("video_files_size_in_mb", VIDEO_FILES_SIZE_IN_MB)
        .push("fps", layout.fps)
        .push("splits", json!({"train": format!("0:{}", totals.episodes)}))
        .push("data_path", DATA_PATH)
        .push(
            "video_path",
            if layout.has_video() {
                json!(VIDEO_PATH)
            } else {
                Value::Null
            },
        )
        .push_object("features", features(layout))
        .push("raidstore", raidstore(layout, provenance, episodes));
    info.to_pretty()
}
