//! Frames of an MP4 decoded by the `ffmpeg` binary through a pipe: every frame
//! exactly once, in presentation order, as packed RGB. FFmpeg's own conversion
//! (swscale) makes the RGB, so frames come out as lerobot's `pyav` backend gives
//! them (both convert with FFmpeg's defaults for the stream's colour tags).

use crate::bounds::rgb_frame_bytes;
use crate::error::IngestError;
use std::io::Read;
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};

/// The program that decodes, `ffmpeg` on the `PATH` unless `RAIDSTORE_FFMPEG` names
/// another (`make setup` installs Debian's).
pub fn ffmpeg_program() -> String {
    std::env::var("RAIDSTORE_FFMPEG").unwrap_or_else(|_| "ffmpeg".into())
}

/// The program that reads a video's header: `RAIDSTORE_FFPROBE`, else the
/// `ffprobe` beside the decoding program when `RAIDSTORE_FFMPEG` names one by
/// path, else `ffprobe` on the `PATH` (Debian's `ffmpeg` package has both).
pub fn ffprobe_program() -> String {
    if let Ok(p) = std::env::var("RAIDSTORE_FFPROBE") {
        return p;
    }
    match std::env::var("RAIDSTORE_FFMPEG") {
        Ok(ffmpeg)
            if Path::new(&ffmpeg)
                .parent()
                .is_some_and(|d| !d.as_os_str().is_empty()) =>
        {
            Path::new(&ffmpeg)
                .with_file_name("ffprobe")
                .display()
                .to_string()
        }
        _ => "ffprobe".into(),
    }
}

/// What a video's first stream says of itself, read from its header before any
/// frame is decoded or any buffer sized.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamInfo {
    /// Frame width in pixels.
    pub width: u64,
    /// Frame height in pixels.
    pub height: u64,
    /// Pixel format, e.g. `yuv420p`.
    pub pix_fmt: String,
    /// Frames per second (its base rate; its average where none is given).
    pub fps: f64,
}

/// Reads the header of the video at `path` with [`ffprobe_program`].
pub fn probe(path: &Path) -> Result<StreamInfo, IngestError> {
    let file = path.display().to_string();
    let program = ffprobe_program();
    let out = Command::new(&program)
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .arg("stream=width,height,pix_fmt,avg_frame_rate,r_frame_rate")
        .args(["-of", "json"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|error| IngestError::Unreadable {
            file: file.clone(),
            message: format!(
                "cannot run {program} to read its header ({error}); `make setup` installs FFmpeg"
            ),
        })?;
    let unreadable = |why: String| IngestError::invalid(&file, "(the video stream)", why);
    if !out.status.success() {
        let words = ffmpeg_words(&String::from_utf8_lossy(&out.stderr));
        return Err(unreadable(format!(
            "FFmpeg cannot read its header: {words}"
        )));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| unreadable(format!("{program} printed no JSON: {e}")))?;
    let stream = v
        .pointer("/streams/0")
        .ok_or_else(|| unreadable("the file has no video stream".into()))?;
    let int = |k: &str| {
        stream[k]
            .as_u64()
            .ok_or_else(|| unreadable(format!("its header gives no {k}")))
    };
    // The base rate first: an edit list can pull the average off a constant rate.
    let fps = [&stream["r_frame_rate"], &stream["avg_frame_rate"]]
        .into_iter()
        .filter_map(|r| rate(r.as_str()?))
        .next()
        .ok_or_else(|| unreadable("its header gives no frame rate".into()))?;
    Ok(StreamInfo {
        width: int("width")?,
        height: int("height")?,
        pix_fmt: stream["pix_fmt"].as_str().unwrap_or_default().to_string(),
        fps,
    })
}

/// A rate as FFmpeg writes it (`20/1`, `30000/1001`); `None` for `0/0`.
fn rate(text: &str) -> Option<f64> {
    let (num, den) = text.split_once('/')?;
    let (num, den): (f64, f64) = (num.parse().ok()?, den.parse().ok()?);
    Some(num / den).filter(|r| r.is_finite() && *r > 0.0)
}

/// An MP4 being decoded: its frames, `width` x `height` RGB, read one at a time.
pub struct VideoFrames {
    file: String,
    child: Child,
    stdout: ChildStdout,
    frame_bytes: usize,
    decoded: usize,
}

impl VideoFrames {
    /// Starts decoding `path`, whose frames are `width` x `height` (as its header
    /// says: [`probe`] first; frames are not rescaled).
    pub fn open(path: &Path, width: u64, height: u64) -> Result<VideoFrames, IngestError> {
        let file = path.display().to_string();
        let frame_bytes = rgb_frame_bytes(height, width)
            .map_err(|e| IngestError::invalid(&file, "(the video stream)", e.to_string()))?;
        let mut child = Command::new(ffmpeg_program())
            .args(["-nostdin", "-v", "error", "-i"])
            .arg(path)
            .args([
                "-map",
                "0:v:0",
                "-vsync",
                "passthrough",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "rgb24",
            ])
            .arg("-")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|error| IngestError::Unreadable {
                file: file.clone(),
                message: format!(
                    "cannot run {} to decode it ({error}); `make setup` installs FFmpeg",
                    ffmpeg_program()
                ),
            })?;
        let stdout = child.stdout.take().expect("piped stdout");
        Ok(VideoFrames {
            file,
            child,
            stdout,
            frame_bytes,
            decoded: 0,
        })
    }

    /// Frames decoded so far.
    pub fn decoded(&self) -> usize {
        self.decoded
    }

    /// The next frame, `None` at the end of the stream; a stream FFmpeg cannot
    /// decode (a corrupt MP4) is an error naming the file and FFmpeg's words.
    pub fn next_frame(&mut self) -> Result<Option<Vec<u8>>, IngestError> {
        let mut frame = vec![0u8; self.frame_bytes];
        let mut filled = 0;
        while filled < frame.len() {
            match self.stdout.read(&mut frame[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(error) => {
                    return Err(IngestError::Io {
                        file: self.file.clone(),
                        error,
                    })
                }
            }
        }
        if filled == frame.len() {
            self.decoded += 1;
            return Ok(Some(frame));
        }
        let status = self.child.wait().map_err(|error| IngestError::Io {
            file: self.file.clone(),
            error,
        })?;
        let mut stderr = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_string(&mut stderr);
        }
        if !status.success() || !stderr.trim().is_empty() {
            let words = ffmpeg_words(&stderr);
            return Err(IngestError::invalid(
                &self.file,
                format!("frame {}", self.decoded),
                format!("FFmpeg cannot decode the video: {words}"),
            ));
        }
        if filled > 0 {
            return Err(IngestError::invalid(
                &self.file,
                format!("frame {}", self.decoded),
                "the stream ends inside a frame",
            ));
        }
        Ok(None)
    }
}

/// FFmpeg's first line of complaint, without its `[decoder @ 0x...]` prefix.
fn ffmpeg_words(stderr: &str) -> String {
    let line = stderr.lines().next().unwrap_or("no message").trim();
    match line.strip_prefix('[').and_then(|l| l.split_once("] ")) {
        Some((context, rest)) if context.contains(" @ 0x") => rest.to_string(),
        _ => line.to_string(),
    }
}

impl Drop for VideoFrames {
    fn drop(&mut self) {
        // A reader that stops early does not leave FFmpeg running.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Encodes `n` frames of FFmpeg's test pattern, `size` px, losslessly (x264 at
    /// qp 0 in RGB) into `path`.
    fn encode_test_pattern(path: &Path, n: usize, size: usize) {
        let status = Command::new(ffmpeg_program())
            .args(["-nostdin", "-v", "error", "-y", "-f", "lavfi", "-i"])
            .arg(format!("testsrc=size={size}x{size}:rate=20"))
            .args([
                "-frames:v",
                &n.to_string(),
                "-c:v",
                "libx264rgb",
                "-qp",
                "0",
            ])
            .arg(path)
            .status()
            .expect("ffmpeg runs (make setup installs it)");
        assert!(status.success());
    }

    #[test]
    fn every_frame_is_decoded_once_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v.mp4");
        encode_test_pattern(&path, 12, 32);
        let header = probe(&path).unwrap();
        assert_eq!((header.width, header.height, header.fps), (32, 32, 20.0));
        assert_eq!(header.pix_fmt, "gbrp");
        let mut frames = VideoFrames::open(&path, 32, 32).unwrap();
        let mut all = Vec::new();
        while let Some(f) = frames.next_frame().unwrap() {
            assert_eq!(f.len(), 32 * 32 * 3);
            all.push(f);
        }
        assert_eq!(all.len(), 12);
        assert_eq!(frames.decoded(), 12);
        assert_ne!(all[0], all[11], "the pattern moves");
    }

    #[test]
    fn a_corrupt_video_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v.mp4");
        encode_test_pattern(&path, 12, 32);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 3]).unwrap();
        let mut frames = VideoFrames::open(&path, 32, 32).unwrap();
        let err = loop {
            match frames.next_frame() {
                Ok(Some(_)) => continue,
                Ok(None) => panic!("a truncated MP4 decoded to its end"),
                Err(e) => break e.to_string(),
            }
        };
        assert!(
            err.contains("v.mp4") && err.contains("FFmpeg cannot decode the video"),
            "{err}"
        );
    }
}
