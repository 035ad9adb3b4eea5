//! LeRobot datasets (layouts v2.1 and v3.0) as sources. So far: the dataset's
//! `meta/info.json` (`info`), its tasks and episodes (`meta`), the columns of its
//! data files (`data`), which features fill which step columns (`mapping`), and
//! MP4 decoding (`video`); the reader that joins the registry follows.

pub mod data;
pub mod info;
pub mod mapping;
pub mod meta;
pub mod video;

pub use info::{read_info, Feature, Info, Kind, Version};
