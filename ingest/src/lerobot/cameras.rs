//! One camera feature's frames, episode after episode: decoded from its MP4s
//! (each file once, in order, never by seeking) or from the PNG/JPEG bytes of an
//! `image` feature, as packed RGB of the size `info.json` gives.

use super::data::{images, in_episode};
use super::info::{Info, Kind};
use super::meta::Episode;
use super::paths::video_file;
use super::video::{probe, VideoFrames};
use crate::encoded_image::{decode_rgb, header_size, DecodeError};
use crate::error::IngestError;
use deltalake::arrow::array::RecordBatch;
use std::path::{Path, PathBuf};

/// How far a video's frame rate may be from the dataset's, as a fraction of it.
const FPS_TOLERANCE: f64 = 1e-3;

/// A camera feature being read: its key, its frame size, and the video file open
/// at the last episode's end.
pub struct Camera {
    key: String,
    kind: Kind,
    height: usize,
    width: usize,
    pix_fmt: Option<String>,
    open: Option<(PathBuf, VideoFrames)>,
}

impl Camera {
    /// The camera of feature `key` (a video or image feature, as the mapping checked).
    pub fn new(info: &Info, key: &str) -> Camera {
        let f = &info.features[key];
        Camera {
            key: key.to_string(),
            kind: f.kind.clone(),
            height: f.shape[0],
            width: f.shape[1],
            pix_fmt: f.pix_fmt.clone(),
            open: None,
        }
    }

    /// Frame size as `(height, width)`.
    pub fn size(&self) -> (usize, usize) {
        (self.height, self.width)
    }

    /// The feature key, e.g. `observation.images.image`.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// `episode`'s frames at `timestamps` (seconds from its start), packed RGB
    /// row after row; `rows` are its data rows (of `data_file`), read for image
    /// features.
    pub fn frames(
        &mut self,
        (dir, info): (&Path, &Info),
        episode: &Episode,
        timestamps: &[f64],
        (data_file, rows): (&str, &RecordBatch),
    ) -> Result<Vec<u8>, IngestError> {
        match self.kind {
            Kind::Video => self.video_frames(dir, info, episode, timestamps),
            _ => self.image_frames(data_file, rows, episode),
        }
    }

    /// Frames decoded from the episode's video file, continuing where the last
    /// episode of the same file stopped.
    fn video_frames(
        &mut self,
        dir: &Path,
        info: &Info,
        episode: &Episode,
        timestamps: &[f64],
    ) -> Result<Vec<u8>, IngestError> {
        let path = video_file(dir, info, episode, &self.key)?;
        if self.open.as_ref().is_none_or(|(p, _)| *p != path) {
            if !path.is_file() {
                return Err(IngestError::invalid(
                    &path.display().to_string(),
                    format!("episode {}, {}", episode.index, self.key),
                    "the video file is missing",
                ));
            }
            self.check_stream(&path, episode, info.fps)?;
            let frames = VideoFrames::open(&path, self.width as u64, self.height as u64)?;
            self.open = Some((path.clone(), frames));
        }
        let (_, video) = self.open.as_mut().expect("opened above");
        let from = episode
            .videos
            .get(&self.key)
            .map_or(0.0, |s| s.from_timestamp);
        let file = path.display().to_string();
        let at = |what: String| {
            (
                file.as_str(),
                format!("episode {}, {}", episode.index, self.key),
                what,
            )
        };
        let mut out = Vec::with_capacity(timestamps.len() * self.height * self.width * 3);
        for t in timestamps {
            let target = ((from + t) * info.fps).round() as usize;
            if video.decoded() > target {
                let (f, l, m) = at(format!(
                    "frame {target} of the file ({:.4} s) was passed already: episode spans overlap or go back",
                    from + t
                ));
                return Err(IngestError::invalid(f, l, m));
            }
            let frame = loop {
                let n = video.decoded();
                let next = video
                    .next_frame()
                    .map_err(|e| located(e, episode.index, &self.key))?;
                match next {
                    Some(frame) if n == target => break frame,
                    Some(_) => continue,
                    None => {
                        let (f, l, m) = at(format!(
                            "the video ends after {n} frames, but the episode needs frame {target} ({:.4} s): the video is shorter than its episode",
                            from + t
                        ));
                        return Err(IngestError::invalid(f, l, m));
                    }
                }
            };
            out.extend_from_slice(&frame);
        }
        Ok(out)
    }

    /// Checks the header of the video at `path` (of `episode`) against what
    /// `info.json` declares of this feature: its frame size, its pixel format
    /// (where declared) and the dataset's `fps`. A stream of another size would
    /// be cut into frames at the wrong places, one at another rate would pair
    /// frames with the wrong rows.
    fn check_stream(&self, path: &Path, episode: &Episode, fps: f64) -> Result<(), IngestError> {
        let stream = probe(path)?;
        let mismatch = |what: &str, declared: String, found: String| {
            IngestError::invalid(
                &path.display().to_string(),
                format!("episode {}, {}", episode.index, self.key),
                format!("info.json declares {what} {declared}, the video stream is {found}"),
            )
        };
        if (stream.height, stream.width) != (self.height as u64, self.width as u64) {
            return Err(mismatch(
                "frames of",
                format!("{}x{} (height x width)", self.height, self.width),
                format!("{}x{}", stream.height, stream.width),
            ));
        }
        if let Some(declared) = self.pix_fmt.as_deref().filter(|p| *p != stream.pix_fmt) {
            return Err(mismatch("pixel format", declared.into(), stream.pix_fmt));
        }
        if (stream.fps - fps).abs() > FPS_TOLERANCE * fps {
            return Err(mismatch(
                "a frame rate of",
                format!("{fps} fps"),
                format!("{} fps", stream.fps),
            ));
        }
        Ok(())
    }

    /// Frames decoded from the PNG/JPEG bytes of the episode's data rows.
    fn image_frames(
        &self,
        data_file: &str,
        rows: &RecordBatch,
        episode: &Episode,
    ) -> Result<Vec<u8>, IngestError> {
        let encoded =
            images(data_file, rows, &self.key).map_err(|e| in_episode(e, episode.index))?;
        let mut out = Vec::new();
        for (i, bytes) in encoded.iter().enumerate() {
            let at = || format!("episode {}, frame {i}, {}", episode.index, self.key);
            let bad = |e: DecodeError| {
                IngestError::invalid(data_file, at(), format!("not a PNG or JPEG image: {e}"))
            };
            // The header's size first: nothing is decoded into a buffer it sized.
            let (height, width) = header_size(bytes, None).map_err(bad)?;
            if (height, width) != (self.height, self.width) {
                return Err(IngestError::invalid(
                    data_file,
                    at(),
                    format!(
                        "the image is {height}x{width}; info.json says {}x{}",
                        self.height, self.width
                    ),
                ));
            }
            let rgb = decode_rgb(bytes, None).map_err(bad)?.rgb;
            if i == 0 {
                // Sized by a frame that is there, not by what info.json declares.
                out.reserve(encoded.len() * rgb.len());
            }
            out.extend_from_slice(&rgb);
        }
        Ok(out)
    }
}

/// `e` (of the video file) located in `episode` and feature `key`.
fn located(e: IngestError, episode: i64, key: &str) -> IngestError {
    match e {
        IngestError::Invalid {
            file,
            location,
            message,
        } => IngestError::Invalid {
            file,
            location: format!("episode {episode}, {}, {location} of the file", key),
            message,
        },
        other => other,
    }
}
