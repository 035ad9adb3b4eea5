//! Writing episodes one after another: each is checked against the layout the
//! first one fixed, its statistics computed, its frames sent to the videos (or
//! encoded as PNG), its rows written to the data file, its metadata row kept.

use super::data::{data_schema, episode_batch, DataWriter, EpisodeRows};
use super::episodes::{EpisodeRecord, VideoSpan};
use super::layout::{CameraSpec, FeatSpec, FileSlot, Layout, CAMERA_KEYS, VIDEO_FILES_SIZE_IN_MB};
use super::options::VideoCodec;
use super::png::encode_all;
use super::read::{EpisodeData, Frames};
use super::select::EpisodeMeta;
use super::stats::{FeatureStats, ImageHist};
use super::tasks::Tasks;
use super::video::VideoEncoder;
use crate::error::InteropError;
use deltalake::arrow::datatypes::SchemaRef;
use std::path::{Path, PathBuf};

/// `meta`'s fps as the whole number LeRobot needs.
pub fn whole_fps(meta: &EpisodeMeta) -> Result<u32, InteropError> {
    let fps = meta.fps;
    if !(fps >= 1.0 && (fps - fps.round()).abs() < 1e-9 && fps <= u32::MAX as f64) {
        return Err(InteropError::Fps {
            episode: meta.episode_id.clone(),
            fps,
        });
    }
    Ok(fps.round() as u32)
}

/// The layout the first episode `first` fixes: its fps, cameras and frame sizes,
/// image convention, and the widths of the feature columns `feats`.
pub fn layout_of(
    first: &EpisodeData,
    video: VideoCodec,
    feats: &[FeatSpec],
) -> Result<Layout, InteropError> {
    let cameras: Vec<CameraSpec> = first
        .cameras
        .iter()
        .map(|f| CameraSpec {
            key: CAMERA_KEYS
                .iter()
                .find(|(c, _)| *c == f.column)
                .map(|(_, k)| k.to_string())
                .expect("a camera of CAMERA_KEYS"),
            column: f.column,
            height: f.height,
            width: f.width,
        })
        .collect();
    if video != VideoCodec::None {
        if let Some(c) = cameras
            .iter()
            .find(|c| c.width % 2 == 1 || c.height % 2 == 1)
        {
            return Err(InteropError::FrameSize {
                camera: c.column.to_string(),
                width: c.width,
                height: c.height,
                codec: video.as_str(),
            });
        }
    }
    let features = feats
        .iter()
        .zip(&first.features)
        .map(|(f, v)| FeatSpec {
            dim: v.len() / first.n.max(1),
            ..f.clone()
        })
        .collect();
    Ok(Layout {
        fps: whole_fps(&first.meta)?,
        video,
        cameras,
        features,
        image_convention: first.meta.image_convention.clone(),
    })
}

/// One camera's current video file.
struct VideoFile {
    slot: FileSlot,
    encoder: Option<VideoEncoder>,
}

/// What the written episodes add up to.
pub struct Written {
    /// The metadata rows, by episode index.
    pub records: Vec<EpisodeRecord>,
    /// The tasks.
    pub tasks: Tasks,
    /// Statistics merged over every episode, one per [`Layout::stat_keys`] entry.
    pub stats: Vec<FeatureStats>,
    /// Frames written.
    pub frames: usize,
}

/// The export being written.
pub struct Sink {
    root: PathBuf,
    layout: Layout,
    program: String,
    crf: u8,
    schema: SchemaRef,
    data: DataWriter,
    videos: Vec<VideoFile>,
    first: String,
    written: Written,
}

impl Sink {
    /// Writes under `root` with `layout`, fixed by episode `first`; videos are
    /// encoded by FFmpeg `program` at rate factor `crf`.
    pub fn open(root: &Path, layout: Layout, (program, crf): (String, u8), first: &str) -> Sink {
        let schema = data_schema(&layout);
        Sink {
            root: root.to_path_buf(),
            data: DataWriter::new(root, schema.clone()),
            videos: (0..layout.cameras.len())
                .map(|_| VideoFile {
                    slot: FileSlot::default(),
                    encoder: None,
                })
                .collect(),
            schema,
            layout,
            program,
            crf,
            first: first.to_string(),
            written: Written {
                records: Vec::new(),
                tasks: Tasks::default(),
                stats: Vec::new(),
                frames: 0,
            },
        }
    }

    /// Writes episode `ep`, the next episode index.
    pub fn write(&mut self, ep: EpisodeData) -> Result<(), InteropError> {
        self.check(&ep)?;
        let (n, index) = (ep.n, self.written.records.len() as i64);
        let task = self.written.tasks.index_of(&ep.meta.language);
        let first_index = self.written.frames as i64;
        let stats = episode_stats(&self.layout, &ep, index, task, first_index);
        let (mut ep, mut videos, mut pngs) = (ep, Vec::new(), Vec::new());
        let cameras = std::mem::take(&mut ep.cameras);
        if self.layout.has_video() {
            for (c, frames) in cameras.into_iter().enumerate() {
                videos.push(self.append_video(c, frames)?);
            }
        } else {
            for frames in &cameras {
                pngs.push(encode_all(&ep.meta.episode_id, frames, n)?);
            }
        }
        let rows = EpisodeRows {
            data: &ep,
            pngs,
            episode_index: index,
            task_index: task,
            first_index,
        };
        let batch = episode_batch(&self.schema, &self.layout, &rows)?;
        let data = self.data.write(&batch)?;
        if self.written.stats.is_empty() {
            self.written.stats = stats.clone();
        } else {
            for (m, s) in self.written.stats.iter_mut().zip(&stats) {
                m.merge(s);
            }
        }
        self.written.records.push(EpisodeRecord {
            episode_index: index,
            task: ep.meta.language.clone(),
            length: n as i64,
            data,
            from_index: first_index,
            to_index: first_index + n as i64,
            videos,
            stats,
        });
        self.written.frames += n;
        Ok(())
    }

    /// Checks that `ep` fits the layout: fps, image convention, cameras, frame sizes.
    fn check(&self, ep: &EpisodeData) -> Result<(), InteropError> {
        let differs =
            |what: &'static str, found: String, expected: String| InteropError::Mismatch {
                episode: ep.meta.episode_id.clone(),
                first: self.first.clone(),
                what,
                found,
                expected,
            };
        let fps = whole_fps(&ep.meta)?;
        if fps != self.layout.fps {
            return Err(differs("fps", fps.to_string(), self.layout.fps.to_string()));
        }
        if ep.meta.image_convention != self.layout.image_convention {
            return Err(differs(
                "the image convention",
                ep.meta.image_convention.clone(),
                self.layout.image_convention.clone(),
            ));
        }
        let shape = |cams: Vec<(&str, usize, usize)>| {
            cams.iter()
                .map(|(c, h, w)| format!("{c} {h}x{w}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mine = shape(
            ep.cameras
                .iter()
                .map(|f| (f.column, f.height, f.width))
                .collect(),
        );
        let want = shape(
            self.layout
                .cameras
                .iter()
                .map(|c| (c.column, c.height, c.width))
                .collect(),
        );
        if mine != want {
            return Err(differs("the cameras", mine, want));
        }
        for (spec, v) in self.layout.features.iter().zip(&ep.features) {
            if v.len() != ep.n * spec.dim {
                let found = (v.len() / ep.n.max(1)).to_string();
                return Err(differs(
                    "a feature column's width",
                    format!("{} {found}", spec.key),
                    format!("{}", spec.dim),
                ));
            }
        }
        Ok(())
    }

    /// Sends camera `c`'s frames to its video, starting a new file once the
    /// current one holds [`VIDEO_FILES_SIZE_IN_MB`]; returns where they went.
    fn append_video(&mut self, c: usize, frames: Frames) -> Result<VideoSpan, InteropError> {
        let cam = &self.layout.cameras[c];
        let file = &mut self.videos[c];
        if let Some(enc) = &file.encoder {
            let size = std::fs::metadata(enc.path()).map_or(0, |m| m.len());
            if size >= VIDEO_FILES_SIZE_IN_MB * 1024 * 1024 {
                file.encoder.take().expect("checked").finish()?;
                file.slot = file.slot.next();
            }
        }
        if file.encoder.is_none() {
            let path = file.slot.video_path(&self.root, &cam.key);
            let enc = VideoEncoder::start(
                &self.program,
                &path,
                (self.layout.video, self.crf),
                cam.width,
                cam.height,
                self.layout.fps,
            )?;
            file.encoder = Some(enc);
        }
        let enc = file.encoder.as_mut().expect("started above");
        let fps = self.layout.fps as f64;
        let from = enc.frames() as f64 / fps;
        enc.send(frames.pixels)?;
        Ok(VideoSpan {
            slot: file.slot,
            from_timestamp: from,
            to_timestamp: enc.frames() as f64 / fps,
        })
    }

    /// Finishes the videos and the data file.
    pub fn finish(self) -> Result<Written, InteropError> {
        for v in self.videos {
            if let Some(enc) = v.encoder {
                enc.finish()?;
            }
        }
        self.data.finish()?;
        Ok(self.written)
    }
}

/// The statistics of episode `ep`, one per [`Layout::stat_keys`] entry.
fn episode_stats(
    layout: &Layout,
    ep: &EpisodeData,
    index: i64,
    task: i64,
    first_index: i64,
) -> Vec<FeatureStats> {
    let n = ep.n;
    let mut out: Vec<FeatureStats> = ep
        .cameras
        .iter()
        .map(|f| FeatureStats::Image(ImageHist::of(&f.pixels, n as u64)))
        .collect();
    let mut vectors: Vec<&[f32]> = vec![&ep.state, &ep.action];
    vectors.extend(ep.features.iter().map(Vec::as_slice));
    for (spec, v) in layout.vectors().iter().zip(vectors) {
        out.push(FeatureStats::of_rows(v, spec.dim));
    }
    let fps = layout.fps as f64;
    out.push(FeatureStats::of_values(
        (0..n).map(|i| (i as f64 / fps) as f32 as f64),
    ));
    out.push(FeatureStats::of_values((0..n).map(|i| i as f64)));
    out.push(FeatureStats::of_values((0..n).map(|_| index as f64)));
    out.push(FeatureStats::of_values(
        (0..n).map(|i| (first_index + i as i64) as f64),
    ));
    out.push(FeatureStats::of_values((0..n).map(|_| task as f64)));
    out
}
