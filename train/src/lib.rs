//! raidstore's training stage: the RAID head (MLP trunk blended by a per-dimension
//! gate with a cross-attention prior over retrieved actions) and its
//! similarity-aware variant `raid-sa`, the direct-MLP and
//! kNN baselines, the trainer (AdamW, cosine schedule, clipping, best-validation
//! checkpoint), runs with their figures, and demo-count sweeps — on libtorch (tch).
#![warn(missing_docs)]

pub mod checkpoint;
pub mod config;
pub mod data;
pub mod diagnostics;
pub mod error;
pub mod forward;
pub mod frames;
pub mod model;
pub mod plots;
pub mod run;
pub mod sweep;
pub mod trainer;

pub use checkpoint::Checkpoint;
pub use config::{ModelKind, TrainConfig};
pub use error::{ConfigError, TrainError};
pub use run::{train_run, RunReport};
pub use sweep::{sweep, SweepReport, SweepSpec};
