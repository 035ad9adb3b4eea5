//! Column names of the store's tables. They are part of the public interface:
//! later stages add tables and columns, never rename these.

/// Columns of the `episodes` table (one row per demonstration).
pub mod episodes {
    /// Content-derived id: sha256 of the source bytes and the demo key.
    pub const EPISODE_ID: &str = "episode_id";
    /// Dataset name, e.g. `libero_spatial` or `synthetic_libero`.
    pub const DATASET: &str = "dataset";
    /// Task index in the benchmark's order (null when unknown).
    pub const TASK_INDEX: &str = "task_index";
    /// Task name (the bddl file stem for LIBERO).
    pub const TASK_NAME: &str = "task_name";
    /// Natural-language instruction.
    pub const LANGUAGE: &str = "language";
    /// Where the source file was read from (absolute path or URL).
    pub const SOURCE_URI: &str = "source_uri";
    /// sha256 of the source file's bytes.
    pub const SOURCE_SHA256: &str = "source_sha256";
    /// Reader that produced the row, e.g. `libero_hdf5`.
    pub const SOURCE_FORMAT: &str = "source_format";
    /// Demo key inside the source, e.g. `demo_3`.
    pub const DEMO_KEY: &str = "demo_key";
    /// Number of recorded steps.
    pub const N_STEPS: &str = "n_steps";
    /// Control rate in Hz.
    pub const FPS: &str = "fps";
    /// How frames are stored: `opengl` (bottom-up) or `upright`.
    pub const IMAGE_CONVENTION: &str = "image_convention";
    /// Raw demo attributes as a JSON object (the file's are in `sources.attrs`;
    /// stores ingested before the `sources` table keep them here under `file`).
    pub const ATTRS: &str = "attrs";
    /// The key in `attrs` of the LIBERO benchmark init states the episode started
    /// from (a list of `{suite, task, index, by}`), as ingest matched them.
    pub const ATTRS_INIT_STATES: &str = "benchmark_init_states";
}

/// Columns of the `sources` table (one row per ingested source file).
pub mod sources {
    /// sha256 of the file's bytes (the source's identity).
    pub const SOURCE_SHA256: &str = "source_sha256";
    /// Where it was read from (absolute path or URL).
    pub const SOURCE_URI: &str = "source_uri";
    /// Reader that read it, e.g. `libero_hdf5`.
    pub const SOURCE_FORMAT: &str = "source_format";
    /// Size in bytes.
    pub const BYTES: &str = "bytes";
    /// Episodes it holds.
    pub const N_EPISODES: &str = "n_episodes";
    /// File-level attributes as a JSON object (HDF5 `data` attributes, MCAP mapping).
    pub const ATTRS: &str = "attrs";
}

/// Columns of the `steps` table (one row per recorded step, as recorded).
pub mod steps {
    /// Episode the step belongs to.
    pub const EPISODE_ID: &str = "episode_id";
    /// Step index within the episode, from 0.
    pub const STEP: &str = "step";
    /// The recorded 7-D action `actions[t]` (f32).
    pub const ACTION: &str = "action";
    /// Joint positions.
    pub const JOINT_STATES: &str = "joint_states";
    /// Gripper finger positions.
    pub const GRIPPER_STATES: &str = "gripper_states";
    /// End-effector position.
    pub const EE_POS: &str = "ee_pos";
    /// End-effector orientation (axis-angle).
    pub const EE_ORI: &str = "ee_ori";
    /// End-effector position and orientation.
    pub const EE_STATES: &str = "ee_states";
    /// Gripper qpos (2), eef pos (3), eef quat (4).
    pub const ROBOT_STATES: &str = "robot_states";
    /// Flattened simulator state before the step.
    pub const STATES: &str = "states";
    /// Reward recorded at the step.
    pub const REWARD: &str = "reward";
    /// Done flag recorded at the step.
    pub const DONE: &str = "done";
    /// True on the first step of an episode.
    pub const IS_FIRST: &str = "is_first";
    /// True on the last step of an episode.
    pub const IS_LAST: &str = "is_last";
    /// Third-person camera frame, raw HxWx3 uint8 in the episode's convention.
    pub const AGENTVIEW_RGB: &str = "agentview_rgb";
    /// Wrist camera frame, raw HxWx3 uint8 in the episode's convention.
    pub const EYE_IN_HAND_RGB: &str = "eye_in_hand_rgb";
    /// Frame height in pixels.
    pub const IMAGE_HEIGHT: &str = "image_height";
    /// Frame width in pixels.
    pub const IMAGE_WIDTH: &str = "image_width";
}

/// Cameras a LIBERO step records, with the `steps` column holding their frames.
pub const CAMERAS: &[(&str, &str)] = &[
    ("agentview", steps::AGENTVIEW_RGB),
    ("eye_in_hand", steps::EYE_IN_HAND_RGB),
];

/// The `steps` column holding `camera`'s frames (`None`: unknown camera).
pub fn camera_column(camera: &str) -> Option<&'static str> {
    CAMERAS
        .iter()
        .find(|(c, _)| *c == camera)
        .map(|(_, col)| *col)
}

/// Columns of the `transitions` view (one row per consecutive step pair).
pub mod transitions {
    /// Episode of the pair.
    pub const EPISODE_ID: &str = "episode_id";
    /// Step t of the pair (frame_t is `steps` row (episode_id, step)).
    pub const STEP: &str = "step";
    /// Step t+1 (frame_next is `steps` row (episode_id, next_step)).
    pub const NEXT_STEP: &str = "next_step";
    /// Task index of the episode (what a model conditions on).
    pub const TASK: &str = "task";
    /// Task name of the episode.
    pub const TASK_NAME: &str = "task_name";
    /// The action that causes obs[t] -> obs[t+1] under the chosen alignment.
    pub const ACTION: &str = "action";
    /// Step whose recorded action was taken (t+1 for `next`, t for `same`).
    pub const ACTION_STEP: &str = "action_step";
    /// The alignment used: `next` or `same`.
    pub const ALIGNMENT: &str = "alignment";
    /// Feature of frame t under the session's encoder (present when one is chosen).
    pub const FEAT_T: &str = "feat_t";
    /// Feature of frame t+1 under the session's encoder.
    pub const FEAT_NEXT: &str = "feat_next";
}

/// Columns of the `features` table (one row per step, encoder and camera).
pub mod features {
    /// Episode of the featurised step.
    pub const EPISODE_ID: &str = "episode_id";
    /// Step index within the episode.
    pub const STEP: &str = "step";
    /// Encoder that produced the vector (see `encoders/<id>.json`).
    pub const ENCODER_ID: &str = "encoder_id";
    /// Camera whose frame was encoded, e.g. `agentview`.
    pub const CAMERA: &str = "camera";
    /// The feature vector, D f32 values.
    pub const FEAT: &str = "feat";
}

/// Columns of the `episode_stats` table: mergeable moments and a fixed-edge
/// histogram per (episode, field, dimension).
pub mod episode_stats {
    /// Episode the statistics summarise.
    pub const EPISODE_ID: &str = "episode_id";
    /// Step column summarised, e.g. `action` or `joint_states`.
    pub const FIELD: &str = "field";
    /// Dimension index within the field.
    pub const DIM: &str = "dim";
    /// Values summarised: the episode's steps that hold the field.
    pub const COUNT: &str = "count";
    /// Their arithmetic mean, merged with the count by Chan's formula.
    pub const MEAN: &str = "mean";
    /// Sum of squared deviations from the mean (Welford's M2).
    pub const M2: &str = "m2";
    /// Smallest value.
    pub const MIN: &str = "min";
    /// Largest value.
    pub const MAX: &str = "max";
    /// Name of the fixed bin-edge scheme the histogram uses.
    pub const HIST_SCHEME: &str = "hist_scheme";
    /// Indices of the non-empty histogram bins, ascending.
    pub const HIST_BINS: &str = "hist_bins";
    /// Counts of those bins.
    pub const HIST_COUNTS: &str = "hist_counts";
}

/// Columns of a bank payload, one row per transition of the selection, train rows
/// first: a loaded snapshot, `bank export`'s file, a format-1 `payload.arrow`. A
/// segment has the raw ones of them (see `schema::bank_segment_schema`).
pub mod bank_payload {
    /// Episode of the transition.
    pub const EPISODE_ID: &str = "episode_id";
    /// Step t.
    pub const STEP: &str = "step";
    /// Step t+1.
    pub const NEXT_STEP: &str = "next_step";
    /// Task index.
    pub const TASK: &str = "task";
    /// `train` or `val`.
    pub const SPLIT: &str = "split";
    /// Whether the retrieval index serves the row (train rows; also val under `paper`).
    pub const SERVED: &str = "served";
    /// Feature of frame t.
    pub const FEAT_T: &str = "feat_t";
    /// Feature of frame t+1.
    pub const FEAT_NEXT: &str = "feat_next";
    /// Retrieval key: L2-normalised concat(feat_t, feat_next).
    pub const KEY: &str = "key";
    /// The raw action under the bank's alignment.
    pub const ACTION: &str = "action";
    /// The action z-scored with the bank's statistics.
    pub const ACTION_NORM: &str = "action_norm";
}

/// Columns of the `banks` table (one row per published bank snapshot; built from
/// the manifests when a session opens).
pub mod banks {
    /// Bank name.
    pub const NAME: &str = "name";
    /// Snapshot id (64 hex).
    pub const BANK_ID: &str = "bank_id";
    /// When it was published.
    pub const CREATED_AT: &str = "created_at";
    /// Tags pointing at it now.
    pub const TAGS: &str = "tags";
    /// `honest` or `paper`.
    pub const PROTOCOL: &str = "protocol";
    /// Dataset selected.
    pub const DATASET: &str = "dataset";
    /// Encoder of the keys.
    pub const ENCODER_ID: &str = "encoder_id";
    /// Action alignment.
    pub const ALIGNMENT: &str = "alignment";
    /// Training episodes.
    pub const TRAIN_EPISODES: &str = "train_episodes";
    /// Validation episodes.
    pub const VAL_EPISODES: &str = "val_episodes";
    /// Training transitions.
    pub const TRAIN_TRANSITIONS: &str = "train_transitions";
    /// Validation transitions.
    pub const VAL_TRANSITIONS: &str = "val_transitions";
    /// Transitions the index serves.
    pub const SERVED: &str = "served";
    /// Payload size in bytes.
    pub const PAYLOAD_BYTES: &str = "payload_bytes";
}

/// Columns of the `runs` table (one row per finished run, from the run manifests).
pub mod runs {
    /// The run's folder under `runs/`, e.g. `20261216T063415Z-raid-4cb56988`.
    pub const RUN_ID: &str = "run_id";
    /// When it finished.
    pub const CREATED_AT: &str = "created_at";
    /// Job, e.g. `train`.
    pub const KIND: &str = "kind";
    /// `raid`, `direct` or `knn`.
    pub const MODEL: &str = "model";
    /// Name of the bank the run trained against (its snapshot is `bank_id`).
    pub const BANK_NAME: &str = "bank_name";
    /// Bank snapshot id the run pinned.
    pub const BANK_ID: &str = "bank_id";
    /// The bank's protocol.
    pub const PROTOCOL: &str = "protocol";
    /// Encoder of the features.
    pub const ENCODER_ID: &str = "encoder_id";
    /// Seed of initialisation, shuffling, dropout and jitter.
    pub const SEED: &str = "seed";
    /// Epochs run.
    pub const EPOCHS: &str = "epochs";
    /// Epoch (from 1) whose validation MSE was lowest: the checkpoint kept.
    pub const BEST_EPOCH: &str = "best_epoch";
    /// Validation MSE at the best epoch.
    pub const BEST_VAL_MSE: &str = "best_val_mse";
    /// Per-dimension validation MSE at the best epoch.
    pub const VAL_MSE_PER_DIM: &str = "val_mse_per_dim";
    /// Training loss of the last epoch.
    pub const FINAL_TRAIN_MSE: &str = "final_train_mse";
    /// Where it trained: `cpu` or `cuda`.
    pub const DEVICE: &str = "device";
    /// Wall time in seconds.
    pub const WALL_SECONDS: &str = "wall_seconds";
}

/// Columns of the `evals` catalog table (one row per evaluated episode).
pub mod evals {
    /// The evaluation's folder under `runs/` (its manifest's `kind` is `eval`).
    pub const EVAL_ID: &str = "eval_id";
    /// When the eval finished.
    pub const CREATED_AT: &str = "created_at";
    /// The evaluated run.
    pub const RUN_ID: &str = "run_id";
    /// Model of the evaluated run: `raid`, `raid-sa`, `direct` or `knn`.
    pub const MODEL: &str = "model";
    /// Bank snapshot retrieved from.
    pub const BANK_ID: &str = "bank_id";
    /// Where f_{t+1} came from: `knn`, `forward:RUN` or `onnx:SPEC`.
    pub const WORLD_MODEL: &str = "world_model";
    /// LIBERO suite evaluated, e.g. `libero_spatial`.
    pub const SUITE: &str = "suite";
    /// Task index.
    pub const TASK: &str = "task";
    /// Init state index.
    pub const INIT_STATE: &str = "init_state";
    /// Seed the evaluation recorded (the deployed policy acts with its mean).
    pub const SEED: &str = "seed";
    /// Whether the episode succeeded.
    pub const SUCCESS: &str = "success";
    /// Policy steps.
    pub const STEPS: &str = "steps";
    /// Sum of rewards.
    pub const RETURN: &str = "return";
    /// Why it failed without an answer (worker crash, timeout), or null.
    pub const FAILURE: &str = "failure";
}

/// Columns of the `rebuilds` catalog table (one row per finished rebuild).
pub mod rebuilds {
    /// The report's name under `rebuilds/`: `<UTC time>-rebuild-<8 hex>`.
    pub const REBUILD_ID: &str = "rebuild_id";
    /// When it started.
    pub const STARTED_AT: &str = "started_at";
    /// Wall time in seconds.
    pub const SECONDS: &str = "seconds";
    /// Who ran it.
    pub const OWNER: &str = "owner";
    /// Source files matched.
    pub const FILES_SEEN: &str = "files_seen";
    /// Source files ingested.
    pub const FILES_INGESTED: &str = "files_ingested";
    /// Source files that failed.
    pub const FILES_FAILED: &str = "files_failed";
    /// Episodes the rebuild's ingest committed (new source bytes only).
    pub const EPISODES_ADDED: &str = "episodes_added";
    /// Steps of those episodes, over all of them.
    pub const STEPS_ADDED: &str = "steps_added";
    /// Feature vectors added.
    pub const FEATURES_ADDED: &str = "features_added";
    /// Banks that got a new snapshot.
    pub const BANKS_PUBLISHED: &str = "banks_published";
    /// The whole report, as JSON.
    pub const REPORT: &str = "report";
}
