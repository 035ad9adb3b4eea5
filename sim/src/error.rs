//! The errors several parts of the simulator stage share: [`PolicyError`] (the
//! deployment policy and its world model, raised to `eval` and `grpo`),
//! [`GrpoError`] and the [`ResumeError`] inside it (the GRPO job, its learner and
//! its run folder).

use crate::env::EnvError;
use crate::grpo::config::ConfigError;
use crate::grpo::files::GenerationError;
use raid_bank::BankError;
use raid_features::FeatureError;
use raid_store::StoreError;
use raid_train::TrainError;

/// Why a policy cannot be made or cannot act.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The bank could not be loaded.
    #[error(transparent)]
    Bank(#[from] BankError),
    /// The checkpoint could not be read or run.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The encoder or an ONNX world model failed.
    #[error(transparent)]
    Feature(#[from] FeatureError),
    /// No finished run has this id.
    #[error("no finished run `{0}` in the store (see `raidstore runs list`)")]
    NoRun(String),
    /// A GRPO run's manifest lists no single checkpoint generation.
    #[error("run {run}: {source}")]
    Generation {
        /// Id of the run it concerns.
        run: String,
        /// How the manifest's files are spread.
        source: GenerationError,
    },
    /// The checkpoint file the run's manifest lists is not in its folder.
    #[error("run {run}: {path} is missing")]
    MissingCheckpoint {
        /// Id of the run it concerns.
        run: String,
        /// The checkpoint's path in the store.
        path: String,
    },
    /// The checkpoint's bytes are not those the run's manifest lists.
    #[error("run {run}: {path} has sha256 {sha}, the manifest lists {listed}")]
    CheckpointHash {
        /// Id of the run it concerns.
        run: String,
        /// The checkpoint's path in the store.
        path: String,
        /// Short sha256 of the bytes found.
        sha: String,
        /// Short sha256 the manifest lists (`nothing` when it lists none).
        listed: String,
    },
    /// The run and the bank disagree on the encoder or the alignment.
    #[error(
        "run {run} cannot use bank {bank}: {what} differ (run: {run_value}, bank: {bank_value})"
    )]
    Mismatch {
        /// Id of the run (or path of the ONNX world model) that disagrees.
        run: String,
        /// Id of the bank it was to retrieve from.
        bank: String,
        /// What differs, plural: `encoders`, `alignments`, `feature widths`.
        what: &'static str,
        /// The run's value of it.
        run_value: String,
        /// The bank's value of it.
        bank_value: String,
    },
    /// The run's encoder is not in the registry.
    #[error("encoder {0} of the run is not registered in this store")]
    UnknownEncoder(String),
    /// The observation lacks the encoder's camera.
    #[error("step {step}: the observation has no `{camera}` frame")]
    MissingFrame {
        /// Steps since the reset of the observation that lacks it.
        step: usize,
        /// Simulator camera the encoder reads, e.g. `agentview`.
        camera: String,
    },
}

/// Why a GRPO run cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum GrpoError {
    /// The configuration is not runnable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The run has no `log_std` to be a Gaussian policy.
    #[error("GRPO needs a RAID run (its head has the learnable log_std); this run is `{0}`")]
    NoLogStd(String),
    /// The policy could not be made.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The simulator failed or refused the request.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The task's goal has nothing to reward.
    #[error("task {0}: its BDDL goal names no object to place")]
    Goal(String),
    /// The worker scripts could not be unpacked.
    #[error("cannot unpack the simulator worker: {0}")]
    Unpack(std::io::Error),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A checkpoint could not be read or run.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// `--resume` cannot continue that run (the reason in the message, not as
    /// `source()`, so the printed chain says it once).
    #[error("cannot resume: {error}")]
    Resume {
        /// Why.
        error: ResumeError,
    },
}

impl From<ResumeError> for GrpoError {
    fn from(error: ResumeError) -> Self {
        GrpoError::Resume { error }
    }
}

/// Why `--resume` cannot continue a GRPO run.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    /// The store has no GRPO run of that id.
    #[error("no GRPO run `{0}` in the store")]
    NoRun(String),
    /// The run was pinned to another bank than the one its policy now loads.
    #[error("run {run} was pinned to bank {saved}, this one is {now}")]
    OtherBank {
        /// Id of the run it concerns.
        run: String,
        /// Bank id the run's manifest pins.
        saved: String,
        /// Bank id the policy loaded now.
        now: String,
    },
    /// The run's manifest holds no readable GRPO configuration.
    #[error("run {run}: config: {error}")]
    Config {
        /// Id of the run it concerns.
        run: String,
        /// Why the manifest's `config` is no [`crate::grpo::GrpoConfig`].
        error: serde_json::Error,
    },
    /// The flags differ from those the run was made with.
    #[error("run {run} was made with another configuration: {}", .differences.join("; "))]
    OtherConfig {
        /// Id of the run it concerns.
        run: String,
        /// Each differing field, as [`crate::grpo::GrpoConfig::differences`] says it.
        differences: Vec<String>,
    },
    /// The manifest lists no single checkpoint generation.
    #[error("run {run}: {error}")]
    Generation {
        /// Id of the run it concerns.
        run: String,
        /// How the manifest's files are spread.
        error: GenerationError,
    },
    /// A file the manifest lists is not in the run folder.
    #[error("{0} is missing")]
    Missing(String),
    /// A file's bytes are not those the manifest lists.
    #[error("{0} does not hash to what the manifest lists")]
    Hash(String),
    /// The per-update log does not parse.
    #[error("{}: {error}", crate::grpo::files::LOG)]
    Log {
        /// serde's reason.
        error: serde_json::Error,
    },
    /// The optimizer file is no safetensors file.
    #[error("{path}: {error:?}")]
    Safetensors {
        /// The file's path in the store.
        path: String,
        /// What safetensors says.
        error: safetensors::SafeTensorError,
    },
    /// A tensor of the optimizer file is not f32.
    #[error("{path}: `{name}` is not F32")]
    NotF32 {
        /// The file's path in the store.
        path: String,
        /// Name of the tensor that is not.
        name: String,
    },
    /// The saved weights or optimizer state lack a tensor the learner has.
    #[error("the saved state has no `{0}`")]
    MissingTensor(String),
}
