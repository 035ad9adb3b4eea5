//! Ingest: read robot demonstrations (LIBERO HDF5, ROS 2 MCAP, LeRobot datasets) into the store's
//! `sources`, `episodes` and `steps` tables, streamed chunk by chunk and committed in
//! batches, each source file all-or-nothing.
#![warn(missing_docs)]

pub mod batches;
pub mod bounds;
pub mod cdr;
pub mod encoded_image;
pub mod error;
pub mod hdf5_attrs;
pub mod init_states;
pub mod job;
pub mod lerobot;
pub mod libero;
pub mod mapping;
pub mod mcap;
pub mod registry;
pub mod resample;
pub mod robomimic;
pub mod ros2msg;
pub mod ros_types;
pub mod source;
pub mod source_path;
mod step_files;
mod supersede;
pub mod synth;
pub mod validate;

pub use error::IngestError;
pub use job::{
    ingest_paths, stored_as, CommitLimits, FileOutcome, IngestOptions, IngestReport, StoredAs,
    DEFAULT_COMMIT_BYTES, DEFAULT_COMMIT_FILES,
};
pub use lerobot::{LerobotMapping, LerobotReader};
pub use libero::{LiberoReader, SimRolloutReader};
pub use mapping::{MappingError, TopicMapping};
pub use mcap::McapReader;
pub use source::{
    EpisodeData, EpisodeMeta, EpisodeSummary, Matrix, SourceData, SourceLayout, SourceMeta,
    SourceReader, StepChunk, StepData, StepSink,
};
