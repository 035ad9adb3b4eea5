//! LeRobot datasets (layouts v2.1 and v3.0) as sources: the dataset's
//! `meta/info.json` (`info`), its tasks and episodes (`meta`), the columns of its
//! data files (`data`, `rows`), which features fill which step columns (`mapping`),
//! where an episode's files are (`paths`) and which files make the dataset
//! (`files`), its frames from MP4s or images (`video`, `cameras`), and the reader
//! that joins them (`reader`).

mod cameras;
pub mod data;
pub mod files;
pub mod info;
pub mod mapping;
pub mod meta;
pub mod paths;
pub mod reader;
mod rows;
pub mod video;

pub use info::{read_info, Feature, Info, Kind, Version};
pub use mapping::LerobotMapping;
pub use reader::{LerobotReader, FORMAT};
