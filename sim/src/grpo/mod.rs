//! `raidstore grpo`: group-relative policy optimisation of a trained RAID run in
//! the real simulator, with the bank frozen and pinned, resumable and
//! reproducible (see the README for the exact loss).
//!
//! [`job`] is the update loop; `rollouts` runs a group on the workers;
//! [`learner`] takes the step; `state` is what a run carries; `generation`
//! writes and reads its checkpoints, laid out as [`files`] says.

pub mod config;
pub mod files;
mod generation;
pub mod job;
pub mod learner;
pub mod reward;
mod rollouts;
mod state;

pub use crate::error::{GrpoError, ResumeError};
pub use config::{ConfigError, GrpoConfig, RewardKind, TORCH_THREADS};
pub use job::{advantages, grpo, GrpoOptions, GrpoReport};
pub use state::UpdateRecord;
