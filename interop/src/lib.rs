//! raidstore's interop stage: the store's data written in other ecosystems'
//! formats. `export lerobot` writes a LeRobot v3.0 dataset (data and metadata
//! Parquet, statistics from raidstore's mergeable statistics, AV1/H.264 video through
//! FFmpeg, or PNG frames) from a dataset's episodes or a pinned bank snapshot's
//! split. Reads through `store`, `stats` and `bank`; writes nothing to the store.
#![warn(missing_docs)]

pub mod error;
pub mod lerobot;

pub use error::InteropError;
pub use lerobot::{
    export_lerobot, ExportOptions, ExportReport, Selection, Split, VideoCodec, DEFAULT_CRF,
};
