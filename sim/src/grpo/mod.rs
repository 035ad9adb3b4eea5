//! `raidstore grpo`: group-relative policy optimisation of a trained RAID run in
//! the real simulator, with the bank frozen and pinned, resumable and
//! reproducible (see the README for the exact loss).

pub mod config;
pub mod files;
pub mod job;
pub mod learner;
pub mod reward;

pub use config::{GrpoConfig, RewardKind};
pub use job::{advantages, grpo, GrpoOptions, GrpoReport, UpdateRecord};

use crate::env::EnvError;
use crate::policy::PolicyError;

/// Why a GRPO run cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum GrpoError {
    /// The configuration is not runnable.
    #[error("{0}")]
    Config(String),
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
    Store(#[from] raid_store::StoreError),
    /// A checkpoint could not be read or run.
    #[error(transparent)]
    Train(#[from] raid_train::TrainError),
    /// `--resume` cannot continue that run.
    #[error("cannot resume: {0}")]
    Resume(String),
}
