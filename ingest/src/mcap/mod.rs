//! Reader for ROS 2 MCAP logs: decodes the mapped topics by their schemas (CDR with
//! `ros2msg` definitions, or JSON), resamples them onto one clock and yields one
//! episode per file (or per run of actions, with `split_on_gap`). The reader and
//! its episodes are in `reader`; the log's messages and channels in `messages`;
//! the two decoding passes in `decode`; the step clock in `clock`; the planned
//! steps turned into chunks in `steps`.

mod clock;
mod decode;
mod messages;
mod reader;
mod steps;

pub use decode::KEPT_FRAME_BYTES;
pub use reader::{McapReader, FORMAT, MAPPING_ATTR};
