//! Encoding one MP4 through the `ffmpeg` binary: packed RGB frames go down a pipe
//! (rawvideo rgb24), FFmpeg converts them to yuv420p and encodes them with the
//! settings of lerobot's own `encode_video_frames` (libsvtav1: g=2, preset 12;
//! libx264: g=2; AV1 frames under 64 px, which SVT-AV1 refuses, go through
//! libaom-av1 at g=2) but for the rate factor, `--crf` (default 20, lerobot's 30). One process per video file; a thread of its
//! own feeds the pipe, so the caller never waits on the encoder for long.

use super::options::VideoCodec;
use crate::error::InteropError;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

/// Episodes of frames queued for the pipe before [`VideoEncoder::send`] waits.
const QUEUED: usize = 2;

/// The `video.codec` name `info.json` records for `codec` (what pyav reports).
pub fn codec_name(codec: VideoCodec) -> &'static str {
    match codec {
        VideoCodec::Av1 => "av1",
        VideoCodec::H264 => "h264",
        VideoCodec::None => "none",
    }
}

/// SVT-AV1 (as Debian's FFmpeg links it, v1.4) refuses frames narrower or lower
/// than this; smaller frames are encoded by libaom-av1 instead.
pub const SVT_MIN_SIDE: usize = 64;

/// FFmpeg's output arguments for `codec` at constant rate factor `crf` and
/// `width` x `height` frames (lerobot's own settings but for the rate factor).
fn codec_args(codec: VideoCodec, crf: u8, width: usize, height: usize) -> Vec<String> {
    let crf = crf.to_string();
    let args: &[&str] = match codec {
        VideoCodec::Av1 if width < SVT_MIN_SIDE || height < SVT_MIN_SIDE => &[
            "-c:v",
            "libaom-av1",
            "-g",
            "2",
            "-crf",
            &crf,
            "-b:v",
            "0",
            "-cpu-used",
            "8",
            "-row-mt",
            "1",
        ],
        VideoCodec::Av1 => &[
            "-c:v",
            "libsvtav1",
            "-g",
            "2",
            "-crf",
            &crf,
            "-preset",
            "12",
        ],
        VideoCodec::H264 => &["-c:v", "libx264", "-g", "2", "-crf", &crf],
        VideoCodec::None => &[],
    };
    args.iter().map(|a| a.to_string()).collect()
}

/// A video being written.
pub struct VideoEncoder {
    path: PathBuf,
    program: String,
    child: Child,
    feed: Option<SyncSender<Vec<u8>>>,
    writer: Option<JoinHandle<std::io::Result<()>>>,
    stderr: Option<JoinHandle<String>>,
    frame_bytes: usize,
    frames: u64,
}

impl VideoEncoder {
    /// Starts FFmpeg (`program`) writing `path` from `width` x `height` frames at
    /// `fps`, encoded as `codec` at rate factor `crf`.
    pub fn start(
        program: &str,
        path: &Path,
        (codec, crf): (VideoCodec, u8),
        width: usize,
        height: usize,
        fps: u32,
    ) -> Result<VideoEncoder, InteropError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| InteropError::io(dir, e))?;
        }
        let mut child = Command::new(program)
            .args(["-hide_banner", "-nostdin", "-loglevel", "error", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-video_size", &format!("{width}x{height}")])
            .args(["-framerate", &fps.to_string(), "-i", "pipe:0"])
            .args(codec_args(codec, crf, width, height))
            .args(["-pix_fmt", "yuv420p", "-f", "mp4"])
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| InteropError::Ffmpeg {
                path: path.to_path_buf(),
                program: program.to_string(),
                message: format!("cannot start it ({e}); `make setup` installs FFmpeg, RAIDSTORE_FFMPEG names another"),
            })?;
        let mut stdin = child.stdin.take().expect("piped stdin");
        let mut err = child.stderr.take().expect("piped stderr");
        let (tx, rx) = sync_channel::<Vec<u8>>(QUEUED);
        let writer = std::thread::spawn(move || {
            for frames in rx {
                stdin.write_all(&frames)?;
            }
            Ok(())
        });
        let stderr = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = err.read_to_string(&mut s);
            s
        });
        Ok(VideoEncoder {
            path: path.to_path_buf(),
            program: program.to_string(),
            child,
            feed: Some(tx),
            writer: Some(writer),
            stderr: Some(stderr),
            frame_bytes: width * height * 3,
            frames: 0,
        })
    }

    /// Frames sent so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Queues whole frames (`pixels.len()` a multiple of one frame) for the encoder.
    pub fn send(&mut self, pixels: Vec<u8>) -> Result<(), InteropError> {
        debug_assert_eq!(pixels.len() % self.frame_bytes, 0);
        self.frames += (pixels.len() / self.frame_bytes) as u64;
        let sent = self.feed.as_ref().map(|f| f.send(pixels).is_ok());
        if sent != Some(true) {
            // The pipe's thread stopped: FFmpeg exited early; say why.
            return Err(self.failure("it stopped reading frames"));
        }
        Ok(())
    }

    /// Closes the pipe and waits for FFmpeg to finish the file.
    pub fn finish(mut self) -> Result<(), InteropError> {
        self.feed = None;
        let wrote = self.writer.take().map(|w| w.join());
        let status = self
            .child
            .wait()
            .map_err(|e| InteropError::io(&self.path, e))?;
        let words = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let fail = |message: String| InteropError::Ffmpeg {
            path: self.path.clone(),
            program: self.program.clone(),
            message,
        };
        if !status.success() {
            return Err(fail(format!("{status}: {}", words.trim())));
        }
        match wrote {
            Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(fail(format!("writing frames to it: {e}"))),
            _ => Err(fail("the thread feeding it died".into())),
        }
    }

    /// The error for FFmpeg having failed while frames were still coming: its status
    /// and words, once it is gone.
    fn failure(&mut self, what: &str) -> InteropError {
        self.feed = None;
        let status = self.child.wait().map(|s| s.to_string()).unwrap_or_default();
        let words = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        InteropError::Ffmpeg {
            path: self.path.clone(),
            program: self.program.clone(),
            message: format!("{what} ({status}): {}", words.trim()),
        }
    }
}

impl Drop for VideoEncoder {
    /// An encoder dropped unfinished (an export that failed) is killed.
    fn drop(&mut self) {
        if self.feed.take().is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_program_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v/file-000.mp4");
        let err = VideoEncoder::start(
            "/nonexistent/ffmpeg",
            &path,
            (VideoCodec::Av1, 30),
            4,
            4,
            10,
        )
        .err()
        .unwrap()
        .to_string();
        assert!(
            err.contains("/nonexistent/ffmpeg") && err.contains("cannot start it"),
            "{err}"
        );
    }

    #[test]
    fn a_failing_program_reports_its_status() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("file-000.mp4");
        // `false` reads nothing and exits 1.
        let enc = VideoEncoder::start("false", &path, (VideoCodec::H264, 30), 4, 4, 10).unwrap();
        let err = enc.finish().unwrap_err().to_string();
        assert!(
            err.contains("encoding with `false`") && err.contains("exit status: 1"),
            "{err}"
        );
    }
}
