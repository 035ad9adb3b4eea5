//! What the tests compare an export with: the store's own steps, read back.

use deltalake::arrow::array::Array;
use raid_store::columns::{binaries, f32_matrix, i64s, strings};
use raid_store::{SessionOptions, Store};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// One stored step.
pub struct Step {
    /// The recorded action.
    pub action: Vec<f32>,
    /// ee_pos ++ ee_ori ++ gripper_states, as f32.
    pub state: Vec<f32>,
    /// The agentview frame's bytes.
    pub agentview: Vec<u8>,
}

/// Every episode's steps, in step order, and its language.
pub struct StoreSteps {
    /// Steps by episode id.
    pub episodes: HashMap<String, Vec<Step>>,
    /// Language by episode id.
    pub language: HashMap<String, String>,
    /// Frame height (of the last step read).
    pub height: usize,
    /// Frame width.
    pub width: usize,
}

impl StoreSteps {
    /// Reads them from `store`.
    pub async fn read(store: &Store) -> StoreSteps {
        let ctx = store.session(SessionOptions::default()).await.unwrap();
        let q = "SELECT s.episode_id, s.step, s.action, s.ee_pos, s.ee_ori, s.gripper_states, s.agentview_rgb, \
                 s.image_height, s.image_width, e.language \
                 FROM steps s JOIN episodes e ON e.episode_id = s.episode_id ORDER BY s.episode_id, s.step";
        let mut out = StoreSteps {
            episodes: HashMap::new(),
            language: HashMap::new(),
            height: 0,
            width: 0,
        };
        for b in ctx.sql(q).await.unwrap().collect().await.unwrap() {
            let (ids, steps, lang) = (
                strings(&b, "episode_id").unwrap(),
                i64s(&b, "step").unwrap(),
                strings(&b, "language").unwrap(),
            );
            let action = f32_matrix(&b, "action", 7).unwrap().0;
            let parts = [("ee_pos", 3), ("ee_ori", 3), ("gripper_states", 2)]
                .map(|(c, w)| (f32_matrix(&b, c, w).unwrap().0, w));
            let frames = binaries(&b, "agentview_rgb").unwrap();
            let (h, w) = (
                i64s(&b, "image_height").unwrap(),
                i64s(&b, "image_width").unwrap(),
            );
            for i in 0..b.num_rows() {
                let id = ids.value(i).to_string();
                let ep = out.episodes.entry(id.clone()).or_default();
                assert_eq!(steps.value(i) as usize, ep.len());
                let state = parts
                    .iter()
                    .flat_map(|(m, w)| m[i * w..(i + 1) * w].to_vec())
                    .collect();
                ep.push(Step {
                    action: action[i * 7..(i + 1) * 7].to_vec(),
                    state,
                    agentview: frames.value(i).to_vec(),
                });
                assert!(!frames.is_null(i));
                out.language.insert(id, lang.value(i).to_string());
                (out.height, out.width) = (h.value(i) as usize, w.value(i) as usize);
            }
        }
        out
    }
}

/// Where a test writes its exports: inside its temporary folder, or, when
/// `RAIDSTORE_KEEP_EXPORTS` names a folder, there (kept, for a look with lerobot).
pub fn keep(root: &tempfile::TempDir) -> PathBuf {
    match std::env::var_os("RAIDSTORE_KEEP_EXPORTS") {
        Some(dir) => {
            let dir = Path::new(&dir).join(format!("{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            dir.join(root.path().file_name().unwrap())
        }
        None => root.path().to_path_buf(),
    }
}
