//! The episodes metadata, `meta/episodes/chunk-000/file-000.parquet`: per episode
//! its task, length, data file and index range, each video's file and time span,
//! and its statistics (`stats/<feature>/<stat>`), in lerobot 0.4.4's columns.

use super::data::write_parquet;
use super::layout::{FileSlot, Layout, StatKind};
use super::stats::{FeatureStats, Summary, QUANTILE_KEYS};
use crate::error::InteropError;
use deltalake::arrow::array::{ArrayRef, Float64Array, Int64Array, ListArray, StringArray};
use deltalake::arrow::buffer::OffsetBuffer;
use deltalake::arrow::datatypes::{Field, Schema};
use deltalake::arrow::record_batch::RecordBatch;
use std::path::Path;
use std::sync::Arc;

/// Where one camera's frames of an episode are: a video file and a time span.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoSpan {
    /// The video file.
    pub slot: FileSlot,
    /// The episode's first frame's time in the file, in seconds.
    pub from_timestamp: f64,
    /// The end of its last frame (`from + length / fps`).
    pub to_timestamp: f64,
}

/// One episode's metadata row.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    /// Its LeRobot episode index.
    pub episode_index: i64,
    /// Its task text.
    pub task: String,
    /// Frames.
    pub length: i64,
    /// The data file holding its rows.
    pub data: FileSlot,
    /// The dataset-wide index of its first frame.
    pub from_index: i64,
    /// One past its last frame's.
    pub to_index: i64,
    /// Per camera (layout order), where its frames are; empty without video.
    pub videos: Vec<VideoSpan>,
    /// Its statistics, one per [`Layout::stat_keys`] entry.
    pub stats: Vec<FeatureStats>,
}

/// `values` wrapped in a list column whose rows hold `lens` items each.
fn nest(values: ArrayRef, lens: impl IntoIterator<Item = usize>) -> ArrayRef {
    let field = Arc::new(Field::new("element", values.data_type().clone(), true));
    Arc::new(ListArray::new(
        field,
        OffsetBuffer::from_lengths(lens),
        values,
        None,
    ))
}

/// One statistic's column over all episodes: a list per episode (of `[[v]]` per
/// channel for images), integers for the min and max of integer features.
fn stat_column(kind: StatKind, rows: &[&[f64]], integral: bool) -> ArrayRef {
    let flat: Vec<f64> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    let lens = rows.iter().map(|r| r.len());
    let values: ArrayRef = if integral && kind == StatKind::Int {
        Arc::new(Int64Array::from_iter_values(
            flat.iter().map(|v| v.round() as i64),
        ))
    } else {
        Arc::new(Float64Array::from(flat.clone()))
    };
    match kind {
        StatKind::Image => {
            let inner = nest(nest(values, vec![1; flat.len()]), vec![1; flat.len()]);
            nest(inner, lens)
        }
        _ => nest(values, lens),
    }
}

/// The `stats/<key>/...` columns of one feature.
fn stat_columns(key: &str, kind: StatKind, sums: &[Summary]) -> Vec<(String, ArrayRef)> {
    let col = |pick: &dyn Fn(&Summary) -> &[f64], integral: bool| {
        let rows: Vec<&[f64]> = sums.iter().map(pick).collect();
        stat_column(kind, &rows, integral)
    };
    let mut out = vec![
        (format!("stats/{key}/min"), col(&|s| &s.min, true)),
        (format!("stats/{key}/max"), col(&|s| &s.max, true)),
        (format!("stats/{key}/mean"), col(&|s| &s.mean, false)),
        (format!("stats/{key}/std"), col(&|s| &s.std, false)),
        (
            format!("stats/{key}/count"),
            nest(
                Arc::new(Int64Array::from_iter_values(
                    sums.iter().map(|s| s.count as i64),
                )),
                vec![1; sums.len()],
            ),
        ),
    ];
    for (q, name) in QUANTILE_KEYS.iter().enumerate() {
        out.push((
            format!("stats/{key}/{name}"),
            col(&|s| &s.quantiles[q], false),
        ));
    }
    out
}

/// Writes the episodes metadata file at `path`.
pub fn write_episodes(
    path: &Path,
    layout: &Layout,
    records: &[EpisodeRecord],
) -> Result<(), InteropError> {
    let ints = |f: &dyn Fn(&EpisodeRecord) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(records.iter().map(f)))
    };
    let mut cols: Vec<(String, ArrayRef)> = vec![
        ("episode_index".into(), ints(&|r| r.episode_index)),
        (
            "tasks".into(),
            nest(
                Arc::new(StringArray::from_iter_values(
                    records.iter().map(|r| &r.task),
                )),
                vec![1; records.len()],
            ),
        ),
        ("length".into(), ints(&|r| r.length)),
        ("data/chunk_index".into(), ints(&|r| r.data.chunk as i64)),
        ("data/file_index".into(), ints(&|r| r.data.file as i64)),
        ("dataset_from_index".into(), ints(&|r| r.from_index)),
        ("dataset_to_index".into(), ints(&|r| r.to_index)),
    ];
    if layout.has_video() {
        for (c, cam) in layout.cameras.iter().enumerate() {
            let span = |r: &EpisodeRecord| r.videos[c];
            let k = &cam.key;
            cols.push((
                format!("videos/{k}/chunk_index"),
                ints(&|r| span(r).slot.chunk as i64),
            ));
            cols.push((
                format!("videos/{k}/file_index"),
                ints(&|r| span(r).slot.file as i64),
            ));
            for (name, f) in [
                (
                    "from_timestamp",
                    &(|s: VideoSpan| s.from_timestamp) as &dyn Fn(VideoSpan) -> f64,
                ),
                ("to_timestamp", &|s: VideoSpan| s.to_timestamp),
            ] {
                let v = Float64Array::from_iter_values(records.iter().map(|r| f(span(r))));
                cols.push((format!("videos/{k}/{name}"), Arc::new(v)));
            }
        }
    }
    for (i, (key, kind)) in layout.stat_keys().into_iter().enumerate() {
        let sums: Vec<Summary> = records.iter().map(|r| r.stats[i].summary(kind)).collect();
        cols.extend(stat_columns(&key, kind, &sums));
    }
    cols.push(("meta/episodes/chunk_index".into(), ints(&|_| 0)));
    cols.push(("meta/episodes/file_index".into(), ints(&|_| 0)));
    let schema = Schema::new(
        cols.iter()
            .map(|(name, a)| Field::new(name, a.data_type().clone(), true))
            .collect::<Vec<_>>(),
    );
    let batch = RecordBatch::try_new(Arc::new(schema), cols.into_iter().map(|c| c.1).collect())
        .map_err(|e| InteropError::arrow("the episodes metadata", e))?;
    write_parquet(path, &batch)
}
