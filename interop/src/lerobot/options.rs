//! What an export takes: which episodes, where to, and how frames are written.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

/// Which episodes an export writes, in which order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Selection {
    /// The episodes of a dataset, optionally narrowed by a SQL condition over
    /// `episodes` (the form `raidstore stats --episodes` takes), in demo order: task
    /// index, source file name, demo number, episode id.
    Dataset {
        /// The `episodes.dataset` value.
        dataset: String,
        /// A SQL condition over `episodes`, e.g. `task_index < 5`.
        episodes: Option<String>,
    },
    /// The episodes of a pinned bank snapshot, in the manifest's order (train, then
    /// validation for [`Split::All`]).
    Bank {
        /// `NAME`, `NAME@TAG` or `NAME@ID_PREFIX`.
        reference: String,
        /// Which of its splits.
        split: Split,
    },
}

impl fmt::Display for Selection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Selection::Dataset { dataset, episodes } => {
                write!(f, "dataset `{dataset}`")?;
                if let Some(e) = episodes {
                    write!(f, " where {e}")?;
                }
                Ok(())
            }
            Selection::Bank { reference, split } => {
                write!(f, "bank `{reference}` ({split} split)")
            }
        }
    }
}

/// A split of a bank snapshot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Split {
    /// The training episodes: what the bank serves, and what its statistics describe.
    #[default]
    Train,
    /// The held-out validation episodes.
    Val,
    /// Both, training first.
    All,
}

impl Split {
    /// The name on the command line and in `info.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::All => "all",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A split name that is not `train`, `val` or `all`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown split `{0}` (expected train, val or all)")]
pub struct UnknownSplit(pub String);

impl FromStr for Split {
    type Err = UnknownSplit;
    fn from_str(s: &str) -> Result<Self, UnknownSplit> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "all" => Ok(Split::All),
            o => Err(UnknownSplit(o.to_string())),
        }
    }
}

/// How camera frames are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VideoCodec {
    /// AV1 MP4 through libsvtav1, with lerobot's own writer's settings.
    #[default]
    Av1,
    /// H.264 MP4 through libx264 (g=2, yuv420p, as lerobot's `h264`, at `--crf`).
    H264,
    /// No video: `image` features, one PNG per frame inside the data Parquet.
    None,
}

impl VideoCodec {
    /// The rate factors the encoder honours: libx264 takes 0 (lossless) to 51;
    /// FFmpeg's libsvtav1 wrapper reads 0 as "unset" (its default quality, lower
    /// than crf 20's), so AV1 takes 1 to 63; PNG frames have none.
    pub fn crf_range(self) -> Option<std::ops::RangeInclusive<u8>> {
        match self {
            VideoCodec::Av1 => Some(1..=63),
            VideoCodec::H264 => Some(0..=51),
            VideoCodec::None => None,
        }
    }

    /// The name on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            VideoCodec::Av1 => "av1",
            VideoCodec::H264 => "h264",
            VideoCodec::None => "none",
        }
    }
}

/// A codec name that is not `av1`, `h264` or `none`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown video codec `{0}` (expected av1, h264 or none)")]
pub struct UnknownCodec(pub String);

impl FromStr for VideoCodec {
    type Err = UnknownCodec;
    fn from_str(s: &str) -> Result<Self, UnknownCodec> {
        match s {
            "av1" => Ok(VideoCodec::Av1),
            "h264" => Ok(VideoCodec::H264),
            "none" => Ok(VideoCodec::None),
            o => Err(UnknownCodec(o.to_string())),
        }
    }
}

impl fmt::Display for VideoCodec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How to export.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportOptions {
    /// The dataset folder to create: it must not exist, or be empty. The export is
    /// written beside it and renamed into place at the end.
    pub out: PathBuf,
    /// How frames are written.
    pub video: VideoCodec,
    /// Also write each (encoder, camera) feature column of the `features` table.
    pub with_features: bool,
    /// `info.json`'s `robot_type` (`None`: null).
    pub robot_type: Option<String>,
    /// The FFmpeg program (`None`: `RAIDSTORE_FFMPEG`, else `ffmpeg` on the PATH).
    pub ffmpeg: Option<String>,
    /// Constant rate factor of the video encoder: lower keeps more.
    pub crf: u8,
}

/// The default rate factor: 20, where every frame of the LIBERO fixture keeps
/// 35 dB PSNR in AV1 (lerobot's own 30 keeps 34.5 dB on average for the wrist
/// camera and 32.2 dB on its worst frame, at 0.7x the bytes).
pub const DEFAULT_CRF: u8 = 20;

impl ExportOptions {
    /// AV1 video, no feature columns, into `out`.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        ExportOptions {
            out: out.into(),
            video: VideoCodec::default(),
            with_features: false,
            robot_type: None,
            ffmpeg: None,
            crf: DEFAULT_CRF,
        }
    }

    /// The FFmpeg program to run.
    pub fn ffmpeg_program(&self) -> String {
        self.ffmpeg
            .clone()
            .or_else(|| std::env::var("RAIDSTORE_FFMPEG").ok())
            .unwrap_or_else(|| "ffmpeg".into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_print_back() {
        for s in ["train", "val", "all"] {
            assert_eq!(s.parse::<Split>().unwrap().to_string(), s);
        }
        for s in ["av1", "h264", "none"] {
            assert_eq!(s.parse::<VideoCodec>().unwrap().to_string(), s);
        }
        assert_eq!(
            "test".parse::<Split>().unwrap_err().to_string(),
            "unknown split `test` (expected train, val or all)"
        );
        assert!("vp9".parse::<VideoCodec>().is_err());
        let sel = Selection::Dataset {
            dataset: "d".into(),
            episodes: Some("task_index < 2".into()),
        };
        assert_eq!(sel.to_string(), "dataset `d` where task_index < 2");
    }
}
